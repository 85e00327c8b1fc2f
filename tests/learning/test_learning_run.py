"""PoWER learning runs end to end: reward improves, discards are counted, any worker count gives the same
result, SIGINT/SIGKILL + resume equals an uninterrupted run byte for byte, `play` writes the metrics."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import mocap_file
from test_learning_rollout import make_synthetic_run

from wbc.errors import LearningError
from wbc.learning import DMP, DMPSequence, load_dmp
from wbc.learning.cli import main as cli_main
from wbc.learning.learn import learn, play
from wbc.learning.rollout import load_run
from wbc.metrics import METRIC_KEYS
from wbc.model import RobotModel

REPO = Path(__file__).resolve().parents[2]
SMALL = {"iterations": 6, "rollouts": 4, "gamma": 0.5, "n_basis": 15}


@pytest.fixture(scope="module")
def run_dir(g1: RobotModel, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_synthetic_run(g1, tmp_path_factory.mktemp("learning_run") / "run", seconds=1.5)


@pytest.fixture(scope="module")
def reference(run_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted serial run with the SMALL settings (the byte-for-byte reference)."""
    out = tmp_path_factory.mktemp("learning_ref") / "out"
    learn(run_dir, out=out, progress=False, backend="serial", **SMALL)
    return out


def test_learning_raises_the_reward(g1: RobotModel, run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "learn"
    doc = learn(run_dir, iterations=5, rollouts=6, gamma=0.9, out=out, progress=False, n_basis=15)
    its = doc["iterations"]
    assert [e["iteration"] for e in its] == list(range(6))
    for e in its:
        assert {"iteration", "reward", "delta_kin", "delta_zmp", "discarded"} <= set(e)
    assert its[0]["reward"] == pytest.approx(0.5)  # scales balance both terms at the initial primitive
    assert doc["after"]["reward"] > doc["before"]["reward"] + 0.01
    assert doc["after"]["fell"] is False and doc["after"]["left_polygon"] is False
    assert doc["reduction_percent"]["delta_zmp"] > 10.0  # gamma = 0.9 favours the ZMP
    assert doc["rollouts_total"] == 1 + 5 * (6 + 1)  # initial + per iteration: candidates and the mean
    text = (out / "learning.json").read_text()
    assert "wall" not in text and "per_s" not in text  # timings live in timings.json only
    assert json.loads((out / "timings.json").read_text())["rollouts_per_s"] > 0
    dmp = DMP.load(out / "dmp.json")
    assert dmp.n_dofs == len(g1.config.upper_body) and dmp.n_basis == 15
    for fig in doc["figures"].values():
        assert (out / fig).stat().st_size > 10_000
    # play: the learned primitive replayed gives the metrics keys of `wbc imitate`
    metrics = play(out / "dmp.json", "g1", tmp_path / "play")
    saved = json.loads((tmp_path / "play" / "metrics.json").read_text())
    assert set(METRIC_KEYS) <= set(saved)
    assert saved["fell"] is False and saved["zmp_inside_fraction"] == 1.0
    assert saved["lambda_one_fraction"] is None and saved["fallback_count"] is None
    assert saved["tick_us_median"] is None and saved["real_time_factor"] > 0
    assert metrics["delta_kin_learned_dofs"] == pytest.approx(doc["after"]["delta_kin"])
    assert metrics["delta_zmp"] == pytest.approx(doc["after"]["delta_zmp"], rel=0.05)
    assert (
        cli_main(["play", "--dmp", str(out / "dmp.json"), "--robot", "g1", "--out", str(tmp_path / "p2")])
        == 0
    )


def test_unstable_candidates_are_discarded_and_counted(run_dir: Path, tmp_path: Path) -> None:
    doc = learn(
        run_dir, iterations=2, rollouts=4, gamma=0.5, out=tmp_path, progress=False, sigma=20.0, n_basis=10
    )
    per_iteration = sum(e["discarded"] for e in doc["iterations"])
    assert doc["discarded_total"] == per_iteration > 0
    assert doc["after"]["fell"] is False and doc["after"]["left_polygon"] is False


def test_same_result_for_one_and_two_workers(run_dir: Path, reference: Path, tmp_path: Path) -> None:
    learn(run_dir, out=tmp_path, progress=False, workers=2, backend="process", **SMALL)
    assert (tmp_path / "learning.json").read_bytes() == (reference / "learning.json").read_bytes()
    assert (tmp_path / "dmp.json").read_bytes() == (reference / "dmp.json").read_bytes()
    timings = json.loads((tmp_path / "timings.json").read_text())
    assert timings["sessions"][0]["workers"] == 2


def _cli(run_dir: Path, out: Path, *extra: str) -> list[str]:
    args = [sys.executable, "-m", "wbc.learning.cli", "learn", "--run", str(run_dir), "--out", str(out)]
    for k in ("iterations", "rollouts", "gamma"):
        args += [f"--{k}", str(SMALL[k])]
    return [*args, "--n-basis", str(SMALL["n_basis"]), "--no-progress", *extra]


def _checkpoint_iteration(out: Path) -> int:
    try:
        return int(json.loads((out / "checkpoint.json").read_text())["iteration"])
    except (OSError, ValueError, KeyError):
        return -1


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_interrupt_and_resume_equals_uninterrupted(
    run_dir: Path, reference: Path, tmp_path: Path, sig: signal.Signals
) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _cli(run_dir, out), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 60.0
    while _checkpoint_iteration(out) < 2:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"learning ended or stalled before iteration 2: {proc.communicate()}")
        time.sleep(0.01)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    stopped_at = _checkpoint_iteration(out)
    assert 2 <= stopped_at < SMALL["iterations"], "the run finished before it was interrupted"
    assert not (out / "learning.json").exists()
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        assert "interrupted" in err and "--resume" in err
    else:
        assert proc.returncode == -signal.SIGKILL
    done = subprocess.run(
        _cli(run_dir, out, "--resume"), env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert (out / "learning.json").read_bytes() == (reference / "learning.json").read_bytes()
    assert (out / "dmp.json").read_bytes() == (reference / "dmp.json").read_bytes()
    sessions = json.loads((out / "timings.json").read_text())["sessions"]
    assert sessions[-1]["start_iteration"] == stopped_at + 1  # no iteration lost or repeated


def test_resume_checks_settings_and_refuses_to_overwrite(
    run_dir: Path, reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "copy"
    out.mkdir()
    (out / "checkpoint.json").write_bytes((reference / "checkpoint.json").read_bytes())
    with pytest.raises(LearningError, match="already holds a learning checkpoint"):
        learn(run_dir, out=out, progress=False, **SMALL)
    with pytest.raises(LearningError, match="gamma: checkpoint 0.5 vs now 0.7"):
        learn(run_dir, out=out, progress=False, resume=True, **{**SMALL, "gamma": 0.7})
    # resuming a finished checkpoint only rewrites the outputs, identically
    learn(run_dir, out=out, progress=False, resume=True, **SMALL)
    assert (out / "learning.json").read_bytes() == (reference / "learning.json").read_bytes()


def test_bad_arguments(run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(LearningError, match=r"gamma must be in \[0, 1\]"):
        learn(run_dir, iterations=1, rollouts=2, gamma=1.5, out=tmp_path)
    with pytest.raises(LearningError, match="unknown backend 'mpi'; valid choices: process, serial, ray"):
        learn(run_dir, iterations=1, rollouts=2, gamma=0.5, out=tmp_path, backend="mpi")
    with pytest.raises(LearningError, match="unknown regression 'gp'; valid choices: lwr, ls, trajectory"):
        learn(run_dir, iterations=1, rollouts=2, gamma=0.5, out=tmp_path, regression="gp")
    rc = cli_main(
        ["learn", "--run", str(tmp_path / "none"), "--iterations", "1", "--rollouts", "2"]
        + ["--gamma", "0.5", "--out", str(tmp_path / "o")]
    )
    assert rc == 1 and "does not exist" in capsys.readouterr().err


def test_unstable_initial_primitive_fails_fast(run_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(
        LearningError, match=r"initial primitive .* not stable .* support-polygon edge at t = "
    ):
        learn(run_dir, iterations=2, rollouts=2, gamma=0.5, out=tmp_path, progress=False, min_margin=0.5)
    assert not (tmp_path / "checkpoint.json").exists()


def test_ray_backend_needs_ray(run_dir: Path, tmp_path: Path) -> None:
    try:
        import ray  # noqa: F401

        pytest.skip("ray is installed")
    except ImportError:
        pass
    with pytest.raises(LearningError, match=r"needs the optional dependency ray"):
        learn(
            run_dir,
            iterations=1,
            rollouts=2,
            gamma=0.5,
            out=tmp_path,
            backend="ray",
            workers=2,
            progress=False,
        )


def stable_prefix_run(robot: RobotModel, clip: str, out: Path, longest: float = 2.5) -> float:
    """Imitate the longest prefix (<= `longest` s) of a real clip over which the imitation keeps the measured
    ZMP at least 5 mm inside the support polygon (learning starts from a stable motion, as in the paper);
    returns its length [s]. Must be at least 0.5 s."""
    from wbc.pipeline import ImitationConfig, imitate, load_reference, run_imitation

    motion = load_reference(robot, mocap_file(clip), 500.0)
    metrics, runlog = run_imitation(robot, motion, ImitationConfig(controller="qp", seconds=longest))
    t, margin = np.asarray(runlog.t), np.asarray(runlog.margin)
    bad = np.flatnonzero(margin < 0.005)
    end = float(t[bad[0]]) - 0.1 if bad.size else (metrics["fall_time_s"] or longest) - 0.1
    seconds = min(longest, end)
    assert seconds >= 0.5, f"the imitation of {clip} keeps the ZMP inside the polygon for only {end:.2f} s"
    metrics = imitate(
        robot, motion, ImitationConfig(controller="qp", seconds=seconds, video=False), out, progress=False
    )
    assert not metrics["fell"], f"the imitation of the first {seconds:.2f} s of {clip} fell"
    return seconds


@pytest.mark.parametrize(("clip", "gamma"), [("cmu-13_26.bvh", 0.9), ("Boxing_Toes.bvh", 0.1)])
def test_learning_on_real_clips(g1: RobotModel, tmp_path: Path, clip: str, gamma: float) -> None:
    """A short segment of a real recording (waving: stability favoured; boxing: fidelity favoured)."""
    stable_prefix_run(g1, clip, tmp_path / "run")
    doc = learn(
        tmp_path / "run",
        iterations=10,
        rollouts=6,
        gamma=gamma,
        out=tmp_path / "learn",
        progress=False,
        n_basis=20,
    )
    assert doc["before"]["fell"] is False and doc["before"]["left_polygon"] is False
    assert doc["after"]["reward"] > doc["before"]["reward"]
    assert doc["after"]["fell"] is False and doc["after"]["left_polygon"] is False
    favoured = "delta_zmp" if gamma > 0.5 else "delta_kin"
    assert doc["reduction_percent"][favoured] > 0.0


def test_learning_a_dmp_sequence_resumes_and_plays(run_dir: Path, tmp_path: Path) -> None:
    """`--segment-seconds`: PoWER over all primitives' weights, resume equality, `wbc play` of the sequence."""
    settings = {"iterations": 2, "rollouts": 2, "gamma": 0.5, "n_basis": 10, "segment_seconds": 0.5}
    full = tmp_path / "full"
    doc = learn(run_dir, out=full, progress=False, backend="serial", **settings)
    assert doc["config"]["segment_seconds"] == 0.5
    seq = load_dmp(full / "dmp.json")
    run = load_run(run_dir)
    assert isinstance(seq, DMPSequence) and seq.n_basis == 10
    assert seq.n_segments == math.ceil(run.duration / 0.5 - 1e-9) and seq.tau == pytest.approx(run.duration)
    assert doc["after"]["fell"] is False and doc["after"]["left_polygon"] is False
    part = tmp_path / "part"
    learn(run_dir, out=part, progress=False, backend="serial", **{**settings, "iterations": 1})
    with pytest.raises(LearningError, match=r"segment_seconds: checkpoint 0.5 vs now 0.75"):
        learn(run_dir, out=part, progress=False, resume=True, **{**settings, "segment_seconds": 0.75})
    with pytest.raises(LearningError, match=r"segment_seconds: checkpoint 0.5 vs now None"):
        learn(run_dir, out=part, progress=False, resume=True, **{**settings, "segment_seconds": 0})
    args = ["learn", "--run", str(run_dir), "--out", str(part), "--no-progress", "--resume"]
    args += [
        "--iterations",
        "2",
        "--rollouts",
        "2",
        "--gamma",
        "0.5",
        "--n-basis",
        "10",
        "--segment-seconds",
        "0.5",
    ]
    assert cli_main(args) == 0
    assert (part / "learning.json").read_bytes() == (full / "learning.json").read_bytes()
    assert (part / "dmp.json").read_bytes() == (full / "dmp.json").read_bytes()
    metrics = play(full / "dmp.json", "g1", tmp_path / "play")
    assert metrics["fell"] is False
    assert metrics["delta_kin_learned_dofs"] == pytest.approx(doc["after"]["delta_kin"])
    assert (
        cli_main(["play", "--dmp", str(full / "dmp.json"), "--robot", "g1", "--out", str(tmp_path / "p2")])
        == 0
    )
