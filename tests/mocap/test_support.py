"""Support-phase inference on a synthetic gait and on the real walking / standing recordings."""

from __future__ import annotations

import numpy as np
import pytest
from mocap_helpers import load_shared

from wbc.errors import MocapFormatError
from wbc.mocap import DOUBLE, JOINTS, LEFT, RIGHT, Skeleton, infer_support, neutral_pose


def _singles(phases, a: int = 0, b: int | None = None) -> list[tuple[int, int, int]]:
    b = phases.phase.size if b is None else b
    return [s for s in phases.segments() if s[2] > a and s[1] < b]


def _assert_alternating_gait(segs: list[tuple[int, int, int]], min_steps: int) -> None:
    singles = [s for s in segs if s[0] != DOUBLE]
    assert len(singles) >= min_steps
    for s1, s2 in zip(singles, singles[1:], strict=False):
        assert s1[0] != s2[0], segs  # left and right alternate
    for k in range(len(segs) - 1):
        if segs[k][0] != DOUBLE:  # between two single supports there is a double support
            nxt = segs[k + 1]
            assert nxt[0] == DOUBLE or k + 1 == len(segs) - 1, segs


def _synthetic_walk(rate: float = 100.0) -> tuple[Skeleton, np.ndarray]:
    """Steps of 0.4 s swing / 0.2 s double support, alternating feet, with true phase labels."""
    t = np.arange(0, 3.0, 1 / rate)
    base = neutral_pose().joint_positions[0]
    pos = np.repeat(base[None], t.size, axis=0)
    truth = np.full(t.size, DOUBLE)
    feet = {"left": ["left_ankle", "left_toe"], "right": ["right_ankle", "right_toe"]}
    x = {"left": 0.0, "right": 0.0}
    start, side = 0.4, "right"
    while start + 0.4 < t[-1]:
        sw = (t >= start) & (t < start + 0.4)
        s = (t[sw] - start) / 0.4
        for j in feet[side]:
            k = JOINTS.index(j)
            pos[sw, k, 0] = base[k, 0] + x[side] + 0.6 * (s - np.sin(2 * np.pi * s) / (2 * np.pi))
            pos[sw, k, 2] = base[k, 2] + 0.12 * np.sin(np.pi * s)
            pos[t >= start + 0.4, k, 0] = base[k, 0] + x[side] + 0.6
        x[side] += 0.6
        truth[sw] = LEFT if side == "right" else RIGHT
        start += 0.6
        side = "left" if side == "right" else "right"
    return Skeleton(JOINTS, pos, t, source="synthetic_walk"), truth


def test_synthetic_gait_phases_match_truth() -> None:
    sk, truth = _synthetic_walk()
    ph = infer_support(sk)
    assert np.mean(ph.phase == truth) > 0.8
    segs = ph.segments()
    _assert_alternating_gait(segs, min_steps=4)
    true_edges = np.flatnonzero(np.diff(truth)) + 1
    found_edges = np.array([a for _, a, _ in segs[1:]])
    assert found_edges.size == true_edges.size
    assert np.max(np.abs(sk.times[found_edges] - sk.times[true_edges])) <= 0.07  # lift-off/landing lag
    single = ph.phase != DOUBLE
    assert np.all(ph.support_foot[single] == ph.phase[single])
    assert set(np.unique(ph.support_foot)) <= {LEFT, RIGHT}


def test_standing_still_is_double_support() -> None:
    base = neutral_pose().joint_positions
    t = np.arange(200) / 100.0
    noise = np.random.default_rng(0).normal(0, 0.002, (200, len(JOINTS), 3))
    ph = infer_support(Skeleton(JOINTS, np.repeat(base, 200, axis=0) + noise, t))
    assert np.all(ph.phase == DOUBLE) and np.all(ph.support_foot == LEFT)


def test_131_01_walking_alternates_with_double_support() -> None:
    sk = load_shared("131_01.bvh")
    ph = infer_support(sk)
    segs = _singles(ph, 500, 760)
    _assert_alternating_gait(segs, min_steps=4)
    assert {s[0] for s in segs} == {DOUBLE, LEFT, RIGHT}
    # the main foot switches exactly at the single-support changes
    window = ph.support_foot[500:760]
    assert set(np.unique(window)) == {LEFT, RIGHT}


def test_walk1_subject1_alternates_with_double_support() -> None:
    ph = infer_support(load_shared("walk1_subject1.bvh"))
    segs = ph.segments()
    _assert_alternating_gait(segs, min_steps=3)
    assert segs[0][0] == DOUBLE and segs[-1][0] == DOUBLE


def test_cmu_13_26_is_essentially_double_support() -> None:
    """Standing and waving while turning on the spot.

    The subject turns through about 360 deg over the 25 s and repositions the feet to do it, so a
    handful of short single-support phases are real steps (the swing foot lands >= 5 cm away).
    """
    sk = load_shared("cmu-13_26.bvh")
    ph = infer_support(sk)
    assert np.mean(ph.phase == DOUBLE) > 0.9
    singles = [s for s in ph.segments() if s[0] != DOUBLE]
    assert len(singles) <= 12
    for p, a, b in singles:
        assert (b - a) / sk.rate < 0.35
        swing = "right_ankle" if p == LEFT else "left_ankle"
        moved = np.linalg.norm(
            sk.joint(swing)[min(b, sk.n_frames - 1), :2] - sk.joint(swing)[max(a - 1, 0), :2]
        )
        assert moved > 0.05, (p, a, b, moved)
    # long stretches of waving without a step
    assert np.all(ph.phase[1210:1680] == DOUBLE)
    assert np.all(ph.phase[1710:2380] == DOUBLE)


def test_bad_thresholds() -> None:
    with pytest.raises(MocapFormatError, match="height_off >= height_on"):
        infer_support(neutral_pose(), height_on=0.1, height_off=0.05)
