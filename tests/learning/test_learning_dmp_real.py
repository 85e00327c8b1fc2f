"""Issue #7 on a real recording: the initial DMP (Eqs. 20-23, M = 30) fitted to a stabilized `wbc imitate`
run of the shared waving clip (cmu-13_26, QP controller, commanded targets of the 17 upper-body DoFs)
reproduces it to < 1e-2 rad RMS per DoF, converges to g and rescales with tau.

Two runs: the stable prefix of `stable_prefix_run(longest=0.75)` (0.65 s; the learning tests take up to 2.5 s of it, 2.4 s since
the CoG stabilizer is engaged on both feet) and the first 2 s of the clip. With M = 30 the paper's LWR meets 1e-2 on the first only; the least-squares fit of the
integrated output (``regression="trajectory"``, the default of :func:`fit_initial_dmp`) meets it on both.

The whole clip (25.2 s, imitated once per module, about 20 s of wall time): one M = 30 DMP cannot follow it
(0.44 rad worst DoF), a :class:`~wbc.learning.sequence.DMPSequence` of 1-s primitives with M = 30 each does
(K = 26 primitives, 0.0035 rad worst DoF), continuously at the boundaries, and converges to the human's final
pose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import mocap_file
from test_learning_run import stable_prefix_run

from wbc.learning.learn import DEFAULT_REGRESSION, fit_initial_dmp, resolve_dofs
from wbc.learning.rollout import RunData, load_run
from wbc.learning.sequence import DMPSequence
from wbc.model import RobotModel

CLIP = "cmu-13_26.bvh"
M = 30
#: [s] primitive length on the whole clip: 20-30 Gaussians per second leave a margin of ~3 below 1e-2 rad
#: (2 s, i.e. 15 per second, gives 0.0108 rad; 1.5 s 0.0057).
SEGMENT_SECONDS = 1.0


@pytest.fixture(scope="module")
def waving_runs(g1: RobotModel, tmp_path_factory: pytest.TempPathFactory) -> dict[str, RunData]:
    from wbc.pipeline import ImitationConfig, imitate, load_reference

    base: Path = tmp_path_factory.mktemp("waving_dmp")
    stable_prefix_run(g1, CLIP, base / "segment", longest=0.75)
    motion = load_reference(g1, mocap_file(CLIP), 500.0)
    metrics = imitate(
        g1, motion, ImitationConfig(controller="qp", seconds=2.0, video=False), base / "2s", progress=False
    )
    assert not metrics["fell"]
    return {"segment": load_run(base / "segment"), "2s": load_run(base / "2s")}


def fit_rms(run: RunData, dofs: np.ndarray, regression: str) -> tuple[np.ndarray, object]:
    dmp = fit_initial_dmp(run, dofs, M, regression)
    y = run.q_cmd[:, dofs]
    y_dmp = dmp.rollout(run.dt)[1][: len(y)]
    return np.sqrt(np.mean((y_dmp - y) ** 2, axis=0)), dmp


@pytest.mark.parametrize("name", ["segment", "2s"])
def test_initial_dmp_reproduces_the_waving_run(g1: RobotModel, waving_runs, name: str) -> None:
    run = waving_runs[name]
    dofs = resolve_dofs(g1, "upper")
    rms = {reg: fit_rms(run, dofs, reg)[0] for reg in ("trajectory", "ls", "lwr")}
    print(
        f"{CLIP} {run.duration:.3f} s, M = {M}, worst / mean per-DoF RMS [rad]: "
        + ", ".join(f"{reg} {r.max():.4f} / {r.mean():.4f}" for reg, r in rms.items())
    )
    assert DEFAULT_REGRESSION == "trajectory"
    assert np.all(rms["trajectory"] < 1e-2), rms["trajectory"]
    assert np.all(rms["trajectory"] <= rms["ls"] + 1e-12) and np.all(rms["trajectory"] <= rms["lwr"] + 1e-12)
    if name == "segment":
        assert np.all(rms["lwr"] < 1e-2), rms["lwr"]  # the paper's fit suffices on the learning segment


def test_real_fit_converges_to_goal_and_rescales_with_tau(g1: RobotModel, waving_runs) -> None:
    run = waving_runs["2s"]
    dofs = resolve_dofs(g1, "upper")
    _, dmp = fit_rms(run, dofs, "trajectory")
    tau = dmp.tau
    _, yy, yd, _ = dmp.rollout(run.dt, t_end=4 * tau)
    np.testing.assert_allclose(yy[-1], dmp.goal, atol=1e-3)  # g: the human's pose at the segment's end
    np.testing.assert_allclose(yd[-1], 0.0, atol=1e-2)
    _, y1, _, _ = dmp.rollout(run.dt)
    _, y2, _, _ = dmp.rollout(run.dt, tau=2 * tau)
    np.testing.assert_allclose(y2[::2], y1, atol=1e-6)


# ---------------------------------------------------------------------------- the whole clip
@pytest.fixture(scope="module")
def full_run(g1: RobotModel, tmp_path_factory: pytest.TempPathFactory) -> RunData:
    """The stabilized imitation of the whole waving clip (QP controller)."""
    from wbc.pipeline import ImitationConfig, imitate, load_reference

    out = tmp_path_factory.mktemp("waving_full") / "full"
    motion = load_reference(g1, mocap_file(CLIP), 500.0)
    metrics = imitate(g1, motion, ImitationConfig(controller="qp", video=False), out, progress=False)
    assert not metrics["fell"], f"the imitation of the whole {CLIP} fell at {metrics['fall_time_s']} s"
    run = load_run(out)
    assert run.t[-1] >= float(motion.t[-1]) - 0.05, "the run must cover the whole clip"
    return run


@pytest.fixture(scope="module")
def full_sequence(g1: RobotModel, full_run: RunData) -> DMPSequence:
    seq = fit_initial_dmp(full_run, resolve_dofs(g1, "upper"), M, segment_seconds=SEGMENT_SECONDS)
    assert isinstance(seq, DMPSequence)
    return seq


def test_dmp_sequence_reproduces_the_full_waving_run(
    g1: RobotModel, full_run: RunData, full_sequence: DMPSequence
) -> None:
    """Issue #7: M = 30 reproduces the stabilized trajectory to < 1e-2 rad RMS per DoF on the whole clip."""
    dofs = resolve_dofs(g1, "upper")
    assert dofs.size == 17
    seq = full_sequence
    assert seq.n_basis == M and all(p.n_basis == M for p in seq.primitives)
    assert np.all(seq.durations <= SEGMENT_SECONDS + 1e-9)
    y = full_run.q_cmd[:, dofs]
    t_seq, y_seq, _, _ = seq.rollout(full_run.dt)
    assert y_seq.shape == y.shape
    np.testing.assert_allclose(t_seq, full_run.t - full_run.t[0], atol=1e-9)
    rms = np.sqrt(np.mean((y_seq - y) ** 2, axis=0))
    single = fit_initial_dmp(full_run, dofs, M)  # one M = 30 DMP over the whole run, for comparison
    rms_single = np.sqrt(np.mean((single.rollout(full_run.dt)[1][: len(y)] - y) ** 2, axis=0))
    print(
        f"{CLIP} whole run {full_run.duration:.3f} s, 17 upper-body DoFs, M = {M}: sequence of "
        f"{seq.n_segments} primitives of {seq.durations.max():.3f} s: worst / mean per-DoF RMS "
        f"{rms.max():.4f} / {rms.mean():.4f} rad; one DMP: {rms_single.max():.4f} / {rms_single.mean():.4f} rad"
    )
    assert np.all(rms < 1e-2), rms
    assert rms_single.max() > 0.1  # why a sequence is needed: 30 Gaussians over 25 s cannot follow the waving


def test_full_sequence_is_continuous_at_the_boundaries(
    g1: RobotModel, full_run: RunData, full_sequence: DMPSequence
) -> None:
    seq, dt = full_sequence, full_run.dt
    _, y, yd, _ = seq.rollout(dt)
    j = np.round(seq.starts[1:] / dt).astype(int)  # boundary samples
    # the state at a boundary: primitive k-1 played on its own ends where primitive k starts
    chained = seq.chained(dt)
    for k in range(1, seq.n_segments):
        prev = chained.primitives[k - 1]
        _, y_prev, yd_prev, _ = prev.rollout(dt, t_end=prev.tau)
        np.testing.assert_allclose(y_prev[-1], y[j[k - 1]], atol=1e-12)
        np.testing.assert_allclose(yd_prev[-1], yd[j[k - 1]], atol=1e-9)
    # the steps between neighbouring samples across a boundary are no bigger than elsewhere
    dy, dyd = np.abs(np.diff(y, axis=0)), np.abs(np.diff(yd, axis=0))
    at = np.zeros(dy.shape[0], dtype=bool)
    at[j - 1] = at[j] = True
    demo = full_run.q_cmd[:, resolve_dofs(g1, "upper")]
    dyd_demo = np.abs(np.diff(np.gradient(demo, dt, axis=0), axis=0))
    print(
        f"largest step across a boundary / elsewhere: position {dy[at].max():.4f} / {dy[~at].max():.4f} rad, "
        f"velocity {dyd[at].max():.3f} / {dyd[~at].max():.3f} rad/s (stabilized run: {dyd_demo.max():.3f} rad/s)"
    )
    assert dy[at].max() <= dy[~at].max()
    # the velocity is continuous (above); its change over one sample is the acceleration, which jumps at a
    # boundary (Eq. 20's forcing term restarts at x = 1) but stays within what the stabilized run itself does
    assert dyd[at].max() <= dyd_demo.max()


def test_full_sequence_converges_to_the_human_final_pose(
    g1: RobotModel, full_run: RunData, full_sequence: DMPSequence
) -> None:
    dofs = resolve_dofs(g1, "upper")
    seq = full_sequence
    goal = np.array([np.interp(full_run.t[-1], full_run.t_mocap, full_run.theta_mocap[:, j]) for j in dofs])
    np.testing.assert_array_equal(seq.goal, goal)
    _, y, yd, _ = seq.rollout(full_run.dt, t_end=seq.tau + 4 * seq.durations[-1])
    np.testing.assert_allclose(y[-1], goal, atol=1e-3)
    np.testing.assert_allclose(yd[-1], 0.0, atol=1e-2)
