"""DMPSequence: a chain of DMPs (each exactly Eqs. 20-23 with M basis functions) on a synthetic 10-s
trajectory: segmentation, chaining from the previous primitive's rollout, superposition for PoWER,
continuity after a weight change, tau rescaling, I/O of both kinds and input errors."""

from __future__ import annotations

import numpy as np
import pytest
from test_learning_dmp import DT, TAU, rms_per_dof, smooth_trajectory

from wbc.errors import LearningError
from wbc.learning import DMP, DMPSequence, dmp_from_dict, load_dmp

M = 30
SEG = 2.0  # s -> 5 primitives of 2 s on the 10-s trajectory


@pytest.fixture(scope="module")
def demo() -> tuple[np.ndarray, np.ndarray]:
    return smooth_trajectory()


@pytest.fixture(scope="module")
def goal(demo) -> np.ndarray:
    return demo[1][-1] + np.array([0.2, -0.15, 0.1, 0.05, -0.25])  # the human's final pose


@pytest.fixture(scope="module")
def seq(demo, goal) -> DMPSequence:
    t, y = demo
    return DMPSequence.fit(t, y, goal, M, segment_seconds=SEG)


def test_segments_goals_and_reproduction(demo, goal, seq: DMPSequence) -> None:
    t, y = demo
    assert seq.n_segments == 5 and seq.n_basis == M and seq.n_dofs == 5 and seq.n_weights == 5 * M
    np.testing.assert_allclose(seq.durations, SEG, atol=1e-9)
    np.testing.assert_allclose(seq.starts, np.arange(5) * SEG, atol=1e-9)
    assert seq.tau == pytest.approx(TAU)
    assert seq.weights.shape == (5, 5 * M) and seq.theta().shape == (5 * 5 * M,)
    assert seq.centers.shape == (5 * M,)
    bounds = np.round(seq.starts[1:] / DT).astype(int)
    for k in range(4):  # inner goals: the demonstration at the end of the segment; the last: the given goal
        np.testing.assert_array_equal(seq.primitives[k].goal, y[bounds[k]])
    np.testing.assert_array_equal(seq.goal, goal)
    tt, yy, yd, ydd = seq.rollout(DT)
    single = DMP.fit(t, y, goal, M, regression="trajectory")
    np.testing.assert_array_equal(tt, single.rollout(DT)[0])  # the grid of a single DMP's rollout
    assert yy.shape == yd.shape == ydd.shape == y.shape
    rms = rms_per_dof(yy, y)
    assert np.all(rms < 1e-4), rms
    # the first primitive is the plain fit of the first segment
    first = DMP.fit(t[: bounds[0] + 1], y[: bounds[0] + 1], y[bounds[0]], M, regression="trajectory")
    np.testing.assert_array_equal(seq.primitives[0].weights, first.weights)


def test_segments_are_equal_and_at_most_segment_seconds(demo) -> None:
    t, y = demo
    s = DMPSequence.fit(t, y, None, 10, segment_seconds=3.0)  # 10 s -> 4 segments of 2.5 s
    assert s.n_segments == 4
    np.testing.assert_allclose(s.durations, 2.5, atol=1e-9)
    s = DMPSequence.fit(t[:-3], y[:-3], None, 10, segment_seconds=3.0)  # 997 intervals: 249 or 250 each
    assert s.n_segments == 4 and np.all(s.durations <= 3.0)
    assert np.ptp(np.round(s.durations / DT)) <= 1
    one = DMPSequence.fit(t, y, None, 10, segment_seconds=20.0)  # longer than the data: one primitive
    assert one.n_segments == 1
    np.testing.assert_array_equal(
        one.primitives[0].weights, DMP.fit(t, y, None, 10, regression="trajectory").weights
    )


def test_each_primitive_starts_from_the_previous_rollout(seq: DMPSequence) -> None:
    _, yy, yd, _ = seq.rollout(DT)
    for k in range(1, seq.n_segments):
        j = int(round(seq.starts[k] / DT))
        p = seq.primitives[k]
        np.testing.assert_array_equal(p.y0, yy[j])  # fitted from the chain's own end state
        np.testing.assert_allclose(p.z0, p.tau * yd[j], rtol=0, atol=1e-12)
        # primitive k-1 played on its own ends exactly where k starts (position and velocity)
        prev = seq.primitives[k - 1]
        _, y_prev, yd_prev, _ = prev.rollout(DT, t_end=prev.tau)
        np.testing.assert_allclose(y_prev[-1], p.y0, atol=1e-12)
        np.testing.assert_allclose(yd_prev[-1], p.z0 / p.tau, atol=1e-12)


def test_superposition_and_with_theta(seq: DMPSequence) -> None:
    rng = np.random.default_rng(0)
    theta = seq.theta() + rng.normal(0.0, 0.5, seq.theta().size)
    moved = seq.with_theta(theta)
    np.testing.assert_array_equal(moved.theta(), theta)
    for t_end in (None, seq.tau + 3.0):
        y_free = seq.rollout(DT, weights=np.zeros_like(seq.weights), t_end=t_end)[1]
        resp = seq.weight_response(DT, t_end=t_end)
        assert resp.shape == (y_free.shape[0], seq.n_weights)
        w = theta.reshape(seq.n_dofs, seq.n_weights)
        np.testing.assert_allclose(y_free + resp @ w.T, moved.rollout(DT, t_end=t_end)[1], atol=1e-12)
        np.testing.assert_allclose(
            seq.rollout(DT, weights=theta, t_end=t_end)[1], moved.rollout(DT, t_end=t_end)[1], atol=0
        )


def test_a_changed_early_primitive_moves_the_later_starts(seq: DMPSequence) -> None:
    w = seq.weights.copy()
    w[:, :M] += 20.0  # primitive 0 only
    moved = seq.with_theta(w.ravel())
    _, y0, _, _ = seq.rollout(DT)
    _, y1, yd1, _ = moved.rollout(DT)
    bounds = np.round(seq.starts[1:] / DT).astype(int)
    assert np.max(np.abs(y1[bounds[0]] - y0[bounds[0]])) > 1e-3  # the end of primitive 0 moved ...
    step = np.abs(np.diff(y1, axis=0))
    inner = np.ones(step.shape[0], dtype=bool)
    inner[bounds - 1] = inner[bounds] = False
    assert (
        step[bounds - 1].max() <= step[inner].max() and step[bounds].max() <= step[inner].max()
    )  # ... continuously
    chained = moved.chained(DT)  # stored start states refreshed to what the chain plays
    for k in range(1, seq.n_segments):
        np.testing.assert_array_equal(chained.primitives[k].y0, y1[bounds[k - 1]])
        np.testing.assert_allclose(
            chained.primitives[k].z0 / seq.durations[k], yd1[bounds[k - 1]], atol=1e-12
        )
    np.testing.assert_allclose(chained.rollout(DT)[1], y1, atol=0)


def test_tau_rescaling_and_convergence(seq: DMPSequence, goal) -> None:
    _, y1, _, _ = seq.rollout(DT)
    _, y2, _, _ = seq.rollout(DT, tau=2 * seq.tau)
    np.testing.assert_allclose(y2[::2], y1, atol=1e-6)
    _, yy, yd, _ = seq.rollout(DT, t_end=seq.tau + 4 * seq.durations[-1])
    np.testing.assert_allclose(yy[-1], goal, atol=1e-3)
    np.testing.assert_allclose(yd[-1], 0.0, atol=1e-2)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_save_load_round_trip(seq: DMPSequence, tmp_path, suffix: str) -> None:
    path = seq.save(tmp_path / f"seq{suffix}")
    for back in (DMPSequence.load(path), load_dmp(path)):
        assert isinstance(back, DMPSequence) and back.n_segments == seq.n_segments
        for a, b in zip(back.primitives, seq.primitives, strict=True):
            for f in ("weights", "goal", "y0", "z0", "centers", "widths"):
                np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
            assert a.tau == b.tau and a.alpha_z == b.alpha_z
        np.testing.assert_array_equal(back.rollout(DT)[1], seq.rollout(DT)[1])
    single = seq.primitives[0]
    single.save(tmp_path / f"one{suffix}")
    assert isinstance(load_dmp(tmp_path / f"one{suffix}"), DMP)
    with pytest.raises(LearningError, match=r"holds a single DMP, not a DMPSequence; read it with load_dmp"):
        DMPSequence.load(tmp_path / f"one{suffix}")
    if suffix == ".json":
        with pytest.raises(LearningError, match=r"format tag is 'wbc.learning.DMPSequence'.*load_dmp"):
            DMP.load(path)
    assert isinstance(dmp_from_dict(seq.to_dict()), DMPSequence) and isinstance(
        dmp_from_dict(single.to_dict()), DMP
    )


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("s", [0.0, -1.0, np.nan, np.inf])
def test_non_positive_segment_seconds_raise(demo, s: float) -> None:
    t, y = demo
    with pytest.raises(
        LearningError, match=rf"^segment_seconds must be a positive finite number \(> 0\), got {s}$"
    ):
        DMPSequence.fit(t, y, segment_seconds=s)


def test_non_finite_data_raise(demo) -> None:
    t, y = demo
    y_bad = y.copy()
    y_bad[10, 2] = np.nan
    with pytest.raises(
        LearningError,
        match=r"^y \(trajectory\) contains non-finite values \(NaN/inf\) at index \(10, 2\); all values must be finite$",
    ):
        DMPSequence.fit(t, y_bad)
    with pytest.raises(LearningError, match=r"^goal contains non-finite values \(NaN/inf\) at index \(1,\)"):
        DMPSequence.fit(t, y, goal=[0.0, np.nan, 0.0, 0.0, 0.0])


def test_too_few_samples_per_segment_raise(demo) -> None:
    t, y = demo
    with pytest.raises(
        LearningError,
        match=r"^too few samples per segment: segment_seconds = 0.2 s splits the 10-s trajectory \(1001 samples "
        r"at 0.01 s\) into 50 segment\(s\) of 21 samples or more, but fitting M = 30 weights needs at least "
        r"M \+ 1 = 31; use segment_seconds >= 0.3 s \(and a trajectory at least that long\), or fewer basis "
        r"functions$",
    ):
        DMPSequence.fit(t, y, n_basis=30, segment_seconds=0.2)
    with pytest.raises(
        LearningError, match=r"too few samples per segment: .* into 1 segment\(s\) of 11 samples"
    ):
        DMPSequence.fit(t[:11], y[:11], n_basis=30)
    with pytest.raises(
        LearningError, match=r"^segment_seconds = 0.005 s is shorter than the sample period 0.01 s"
    ):
        DMPSequence.fit(t, y, segment_seconds=0.005)


def test_other_bad_inputs(demo, seq: DMPSequence) -> None:
    t, y = demo
    t_bad = t.copy()
    t_bad[5:] += 0.003
    with pytest.raises(LearningError, match=r"^DMPSequence.fit needs uniformly sampled t"):
        DMPSequence.fit(t_bad, y)
    with pytest.raises(LearningError, match=r"^unknown regression 'gp'; valid choices: lwr, ls, trajectory$"):
        DMPSequence.fit(t, y, regression="gp")
    with pytest.raises(LearningError, match=r"^unknown DMPSequence.fit argument\(s\) \['tau'\]"):
        DMPSequence.fit(t, y, tau=3.0)
    with pytest.raises(LearningError, match=r"shape mismatch: t has 1000 samples but y has 1001 rows"):
        DMPSequence.fit(t[:-1], y)
    with pytest.raises(
        LearningError, match=r"^the start of primitive 1 at 2 s is not on the rollout grid of dt = 0.003 s"
    ):
        seq.rollout(0.003)
    with pytest.raises(
        LearningError,
        match=r"^weights has shape \(5, 30\), expected \(D, K\*M\) = \(5, 150\) \(5 primitives of M = 30\)",
    ):
        seq.with_theta(np.zeros((5, 30)))
    with pytest.raises(LearningError, match=r"^a DMPSequence needs a non-empty list of DMP primitives"):
        DMPSequence([])
    other = DMP.fit(t, y[:, :2], n_basis=M)
    with pytest.raises(
        LearningError, match=r"^primitive 1 has 2 DoFs and M = 30 basis functions, expected the 5"
    ):
        DMPSequence([seq.primitives[0], other])
    bad = seq.to_dict()
    bad["starts"] = [0.0, 1.0, 2.0, 3.0, 4.0]
    with pytest.raises(LearningError, match=r"'starts' .* do not match the primitives' durations"):
        DMPSequence.from_dict(bad)
    with pytest.raises(LearningError, match=r"^unknown DMP format tag 'x'; valid choices"):
        dmp_from_dict({"format": "x"})


def test_fit_initial_dmp_and_exploration_on_a_sequence(demo, tmp_path) -> None:
    from wbc.learning.learn import exploration_profile, fit_initial_dmp, learn
    from wbc.learning.rollout import RunData

    t, y = demo
    run = RunData(
        path=tmp_path,
        robot="g1",
        t=t,
        q_cmd=y,
        q=y,
        t_mocap=t,
        theta_mocap=y,
        joint_names=tuple(f"j{i}" for i in range(5)),
        metrics={},
    )
    dofs = np.arange(5)
    for off in (None, 0, 0.0):
        assert isinstance(fit_initial_dmp(run, dofs, M, segment_seconds=off), DMP)
    seq = fit_initial_dmp(run, dofs, M, segment_seconds=SEG)
    assert isinstance(seq, DMPSequence) and seq.n_segments == 5
    np.testing.assert_array_equal(seq.goal, y[-1])  # the human's pose at the end (theta_mocap here)
    for bad, shown in ((-1.0, "-1.0"), (np.nan, "nan")):
        msg = rf"^segment_seconds must be > 0 \(or 0 / None: one DMP over the whole run\), got {shown}$"
        with pytest.raises(LearningError, match=msg):
            fit_initial_dmp(run, dofs, M, segment_seconds=bad)
        with pytest.raises(LearningError, match=msg):  # checked before the run is read
            learn(
                tmp_path / "no-run",
                iterations=1,
                rollouts=1,
                gamma=0.5,
                out=tmp_path / "o",
                segment_seconds=bad,
            )
    with pytest.raises(LearningError, match=r"^segment_seconds must be a number of seconds .* got 'x'$"):
        fit_initial_dmp(run, dofs, M, segment_seconds="x")
    # PoWER's exploration: one factor per weight (K*M), 1 rad RMS induced over the whole chain
    p = exploration_profile(seq, DT, seq.tau)
    assert p.shape == (seq.n_weights,)
    resp = seq.weight_response(DT)
    assert np.sqrt(np.mean((resp**2) @ (p**2))) == pytest.approx(1.0)
    np.testing.assert_allclose(p[:M] * seq.centers[:M], p[M : 2 * M] * seq.centers[M : 2 * M])
