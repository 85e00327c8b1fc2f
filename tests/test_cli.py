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


def test_imitate_plays_a_part_of_the_recording(tmp_path, capsys):
    """--start/--stop [s of the recording]: 0.5 s of the walk in 131_01 (from 4.13 s)."""
    from conftest import mocap_file

    out = tmp_path / "part"
    args = ["imitate", "--robot", "g1", "--motion", str(mocap_file("131_01.bvh")), "--controller", "qp"]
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
    """--qp-stack reaches the controller's config (metrics.json) and only takes the two stacks."""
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
    with pytest.raises(SystemExit):
        main([*args, "--qp-stack", "eq15", "--no-video", "--out", str(tmp_path / "x")])
    assert "invalid choice: 'eq15' (choose from 'eq19', 'eq13')" in capsys.readouterr().err


def test_imitate_steps_the_131_01_walk_at_its_recorded_speed(tmp_path, capsys):
    """--min-single-support 0.25: the walk of 131_01 (4.13-6.9 s) at x1, every step lifted and landed, each foot
    lifted twice, no fall (with the default 0.5 s only its longest single support is stepped)."""
    from conftest import mocap_file

    args = [
        "imitate",
        "--robot",
        "g1",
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
    assert main([*args, "6.9", "--min-single-support", "0", "--no-video", "--out", str(tmp_path / "x")]) == 2
    assert "min_single_support must be > 0 [s], got 0.0" in capsys.readouterr().err
