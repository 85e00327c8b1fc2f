"""The `wbc` command line."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from wbc.cli import main


def test_robots_json(capsys):
    assert main(["robots", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["g1"]["joints"] == 29 and rows["talos"]["joints"] == 32
    assert rows["g1"]["mass_kg"] == pytest.approx(33.34, abs=0.01)


def test_stand_json(capsys):
    assert main(["stand", "--robot", "g1", "--seconds", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("base_height_drop_m", "min_cop_margin_m", "force_balance_error", "real_time_factor"):
        assert key in out
    assert out["real_time_factor"] > 1.0


def test_unknown_robot_is_a_clean_error(capsys):
    assert main(["stand", "--robot", "nao", "--seconds", "1"]) == 2
    assert "unknown robot 'nao'; known robots: g1, talos" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("wbc") is None, reason="console script not installed")
def test_console_script_help():
    for args in (["--help"], ["robots", "--help"], ["stand", "--help"]):
        out = subprocess.run(["wbc", *args], capture_output=True, text=True, check=True).stdout
        assert "usage: wbc" in out


@pytest.mark.parametrize("name", ["g1", "talos"])
def test_imitate_plays_a_part_of_the_recording(tmp_path, capsys, name):
    """--start/--stop [s of the recording]: 0.5 s of the walk in 131_01 (from 4.13 s)."""
    from conftest import mocap_file

    out = tmp_path / "part"
    args = ["imitate", "--robot", name, "--motion", str(mocap_file("131_01.bvh")), "--controller", "qp"]
    rc = main([*args, "--start", "4.13", "--stop", "4.63", "--no-video", "--out", str(out)])
    assert rc == 0, capsys.readouterr()
    t = np.load(out / "trajectories.npz")["time"]
    assert t[-1] - t[0] == pytest.approx(0.5, abs=0.01)


@pytest.mark.parametrize(("start", "stop"), [("5", "4"), ("-1", "4"), ("nan", "4")])
def test_imitate_refuses_a_bad_part(tmp_path, capsys, start, stop):
    from conftest import mocap_file

    args = ["imitate", "--robot", "g1", "--motion", str(mocap_file("131_01.bvh")), "--controller", "qp"]
    assert main([*args, "--start", start, "--stop", stop, "--no-video", "--out", str(tmp_path / "x")]) == 2
    assert (
        "expected 0 <= start < stop (seconds of the recording from its first frame" in capsys.readouterr().err
    )


def test_imitate_qp_stack(tmp_path, capsys):
    """--qp-stack reaches the controller's config (metrics.json) and only takes the two stacks; without it
    qp-strict runs eq13, the stack that stands."""
    from conftest import mocap_file

    args = [
        "imitate",
        "--robot",
        "g1",
        "--motion",
        str(mocap_file("cmu-13_26.bvh")),
        "--controller",
        "qp-strict",
    ]
    out = tmp_path / "eq13"
    assert main([*args, "--seconds", "0.2", "--qp-stack", "eq13", "--no-video", "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["config"]["qp_stack"] == "eq13"
    out = tmp_path / "default"
    assert main([*args, "--seconds", "0.2", "--qp-stack", "eq19", "--no-video", "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["config"]["qp_stack"] == "eq19"
    assert main([*args, "--seconds", "0.2", "--no-video", "--out", str(out), "--overwrite"]) == 0
    assert json.loads((out / "metrics.json").read_text())["config"]["qp_stack"] == "eq13"
    with pytest.raises(SystemExit):
        main([*args, "--qp-stack", "eq15", "--no-video", "--out", str(tmp_path / "x")])
    assert "invalid choice: 'eq15' (choose from 'eq19', 'eq13')" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["g1", "talos"])
def test_imitate_swing_follow_human_reaches_the_stepping_config(tmp_path, name):
    """--swing-follow-human / --no-swing-follow-human reach the run's stepping config (metrics.json), for the
    steps and the kicks; without either, the robot's TOML choices ([stepping]: steps off for the G1, on for
    TALOS; kicks on for the G1, and TALOS's follow as its steps do). The G1's kick then follows the human's
    at a third of the pace (it did not when the command line made the steps' choice explicit for kicks too)."""
    from conftest import mocap_file

    args = ["imitate", "--robot", name, "--motion", str(mocap_file("a15_s01_e01_skeleton3D.txt"))]
    default = name == "talos"
    other = "--no-swing-follow-human" if default else "--swing-follow-human"
    for k, (flag, want) in enumerate((([], default), ([other], not default))):
        out = tmp_path / str(k)
        assert main([*args, "--seconds", "0.2", *flag, "--no-video", "--out", str(out)]) == 0
        stepping = json.loads((out / "metrics.json").read_text())["config"]["stepping"]
        assert stepping["swing_follow_human"] is want
        assert stepping["kick_follow_human"] is (want if flag else name == "g1")
    out = tmp_path / "kick"
    assert main([*args, "--no-video", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["swing_apex_ratio"] >= 0.6 and not metrics["fell"]
    if name == "g1":
        assert metrics["tempo_ratio"] > 2.0  # (the side kick at a third of the human's pace)


@pytest.mark.parametrize("name", ["g1", "talos"])
def test_imitate_steps_the_131_01_walk_at_its_recorded_speed(tmp_path, capsys, name):
    """--min-single-support 0.25: the walk of 131_01 (4.13-6.9 s) at x1, every step lifted and landed, each foot
    lifted twice, no fall (with the default 0.5 s only its longest single support is stepped). On TALOS this
    stopped before the run (the foot damping named G1's ankle joints)."""
    from conftest import mocap_file

    args = [
        "imitate",
        "--robot",
        name,
        "--motion",
        str(mocap_file("131_01.bvh")),
        "--start",
        "4.13",
        "--stop",
    ]
    out = tmp_path / "walk"
    rc = main([*args, "6.9", "--min-single-support", "0.25", "--no-video", "--out", str(out)])
    assert rc == 0, capsys.readouterr()
    metrics = json.loads((out / "metrics.json").read_text())
    assert not metrics["fell"]
    assert metrics["steps_planned"] == metrics["steps_lifted"] == 4
    assert metrics["foot_lifts"] == [2, 2]
    with pytest.raises(SystemExit) as exc:
        main([*args, "6.9", "--min-single-support", "0", "--no-video", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    assert "argument --min-single-support: expected a finite number > 0, got '0'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([*args, "6.9", "--balance-plan", "dcm", "--no-video", "--out", str(tmp_path / "y")])
    assert exc.value.code == 2
    assert "argument --balance-plan: invalid choice: 'dcm' (choose from" in capsys.readouterr().err


def _strict_json(text: str):
    """json.loads that refuses NaN and ±Infinity (RFC 8259; JSON.parse and jq do)."""

    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_numeric_scale_reaches_the_reader(tmp_path, capsys):
    """--scale as metres per file unit: walk1_subject1 is in cm, so 0.01 gives the detected reference."""
    from conftest import mocap_file

    base = ["imitate", "--robot", "g1", "--motion", str(mocap_file("walk1_subject1.bvh")), "--seconds", "0.1"]
    assert main([*base, "--no-video", "--out", str(tmp_path / "auto")]) == 0, capsys.readouterr()
    assert main([*base, "--scale", "0.01", "--no-video", "--out", str(tmp_path / "cm")]) == 0, (
        capsys.readouterr()
    )
    auto, cm = (np.load(tmp_path / d / "reference.npz") for d in ("auto", "cm"))
    np.testing.assert_allclose(cm["theta_K"], auto["theta_K"], atol=1e-9)
    _strict_json((tmp_path / "cm" / "metrics.json").read_text())


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["imitate", "--robot", "g1", "--seconds", "-1"],
            "argument --seconds: expected a finite number > 0, got '-1'",
        ),
        (
            ["imitate", "--robot", "g1", "--seconds", "nan"],
            "argument --seconds: expected a finite number > 0, got 'nan'",
        ),
        (
            ["imitate", "--robot", "g1", "--seconds", "0"],
            "argument --seconds: expected a finite number > 0, got '0'",
        ),
        (
            ["compare", "--robot", "g1", "--time-scale", "inf"],
            "argument --time-scale: expected a finite number > 0, got 'inf'",
        ),
        (
            ["imitate", "--robot", "g1", "--rate", "x"],
            "argument --rate: expected a finite number > 0, got 'x'",
        ),
        (
            ["imitate", "--robot", "g1", "--scale", "0"],
            "argument --scale: expected a finite number > 0 (metres per file unit) or a unit, got '0'",
        ),
        (
            ["stand", "--robot", "g1", "--seconds", "0"],
            "argument --seconds: expected a finite number > 0, got '0'",
        ),
        (
            ["stand", "--robot", "g1", "--timestep", "nan"],
            "argument --timestep: expected a finite number > 0, got 'nan'",
        ),
        (
            ["sim-robot", "--robot", "g1", "--port", "0", "--timestep", "0"],
            "argument --timestep: expected a finite number > 0, got '0'",
        ),
        (
            ["sim-robot", "--robot", "g1", "--port", "0", "--seconds", "nan"],
            "argument --seconds: expected a finite number > 0, got 'nan'",
        ),
        (
            ["imitate", "--robot", "g1", "--single-support-pace", "0"],
            "argument --single-support-pace: expected a number in (0, 1] (1: the human's pace), got '0'",
        ),
        (
            ["compare", "--robot", "g1", "--single-support-pace", "1.5"],
            "argument --single-support-pace: expected a number in (0, 1] (1: the human's pace), got '1.5'",
        ),
        (
            ["imitate", "--robot", "g1", "--set", "qp.w_balance"],
            "argument --set: expected FIELD=VALUE (e.g. qp.w_balance=300), got 'qp.w_balance'",
        ),
        (
            ["imitate", "--robot", "g1", "--set", "qp.w_balance=abc"],
            'argument --set: qp.w_balance: expected a JSON value (a number, true/false, null or a "string"), '
            "got 'abc'",
        ),
        (
            ["stream-replay", "x.bvh", "--port", "70000"],
            "argument --port: expected a UDP port 1-65535, got '70000'",
        ),
        (
            ["stream-replay", "x.bvh", "--port", "-1"],
            "argument --port: expected a UDP port 1-65535, got '-1'",
        ),
        (
            ["stream-replay", "x.bvh", "--port", "9870", "--rate-scale", "0"],
            "argument --rate-scale: expected a finite number > 0, got '0'",
        ),
    ],
)
def test_bad_numbers_are_refused_by_the_parser(tmp_path, capsys, args, message):
    needs_out = args[0] in ("imitate", "compare")
    with pytest.raises(SystemExit) as exc:
        main([*args, *(["--out", str(tmp_path / "x")] if needs_out else [])])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_imitate_set_and_single_support_pace_reach_the_run(tmp_path, capsys):
    """`--set FIELD=VALUE` and `--single-support-pace` are applied to the run's config (metrics.json records
    them); an unknown field is refused before the run, naming the valid ones."""
    out = tmp_path / "run"
    args = ["imitate", "--robot", "g1", "--seconds", "0.1", "--no-video", "--out", str(out)]
    assert main([*args, "--single-support-pace", "0.5", "--set", "qp.w_balance=300"]) == 0
    config = json.loads((out / "metrics.json").read_text())["config"]
    assert config["stepping"]["single_support_pace"] == 0.5
    assert config["qp"]["w_balance"] == 300
    capsys.readouterr()
    assert main([*args, "--overwrite", "--set", "qp.nope=1"]) == 2
    err = capsys.readouterr().err
    assert "wbc: error: unknown option 'qp.nope'; valid qp.*: backend, balance," in err
    assert "imitate (qp)" not in err  # (no progress bar: refused before the simulation)


def test_an_output_path_that_cannot_be_a_folder_fails_before_the_run(tmp_path, capsys):
    blocker = tmp_path / "afile"
    blocker.write_text("")
    assert (
        main(["imitate", "--robot", "g1", "--seconds", "0.1", "--no-video", "--out", str(blocker / "run")])
        == 2
    )
    captured = capsys.readouterr()
    assert captured.err.startswith("wbc: error: [Errno 20] Not a directory:") and str(blocker) in captured.err
    assert "imitate (qp)" not in captured.err  # refused before the simulation (no progress bar)


def test_compare_needs_a_controller(tmp_path, capsys):
    assert main(["compare", "--robot", "g1", "--controllers", " , ", "--out", str(tmp_path / "c")]) == 2
    assert capsys.readouterr().err == (
        "wbc: error: no controller to compare; give one or more of: qp, qp-strict, analytic, analytic-eq19, direct\n"
    )


def test_retarget_out_must_be_a_file(tmp_path, capsys):
    assert main(["retarget", "--robot", "g1", "--motion", "default", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (
        f"wbc: error: --out {tmp_path} is a folder; expected the output file, e.g. {tmp_path / 'reference.npz'}\n"
    )


def test_the_parsers_and_stream_replay_import_no_controller():
    """`wbc`'s parsers and what `wbc stream-replay` runs import neither pinocchio, MuJoCo nor scipy (a streamer
    on a mocap computer starts in a fraction of a second: 0.4 s to its first frame here, 1.2-1.4 s when they
    imported the controller)."""
    import sys

    code = (
        "import sys\n"
        "from wbc.cli import build_parser\n"
        "build_parser().parse_args(['stream-replay', 'x.bvh', '--port', '9'])\n"
        "from wbc.mocap import load_motion\n"
        "from wbc.mocap.stream import replay\n"
        "print(' '.join(m for m in ('pinocchio', 'mujoco', 'scipy', 'wbc.closed_loop') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == ""
