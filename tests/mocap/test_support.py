"""Support-phase inference on a synthetic gait and on the real walking / standing recordings."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from mocap_helpers import load_shared

from wbc.errors import MocapFormatError
from wbc.mocap import DOUBLE, JOINTS, LEFT, RIGHT, MocapWarning, Skeleton, infer_support, neutral_pose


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


def _true_runs(x: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) frame pairs of the True runs of the 1-D bool array x."""
    edges = np.flatnonzero(np.diff(np.r_[0, x.astype(np.int8), 0]))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _foot_speed(sk: Skeleton, side: str) -> np.ndarray:
    """(T,) horizontal speed [m/s] of the ankle-ball midpoint, 50 ms moving average."""
    mid = 0.5 * (sk.joint(f"{side}_ankle") + sk.joint(f"{side}_toe"))
    k = max(1, round(0.05 * sk.rate))
    v = np.linalg.norm(np.gradient(mid[:, :2], sk.times, axis=0), axis=1)
    return np.convolve(np.pad(v, k, mode="edge"), np.ones(k) / k, mode="same")[k:-k]


def _foot_moves(sk: Skeleton, side: str) -> list[tuple[int, int, float, float, float]]:
    """Horizontal moves of one foot, found without using heights.

    A move is where `_foot_speed` exceeds 0.1 m/s and peaks above 0.25 m/s, and the ankle or the ball lands >= 5 cm away.  Returns
    (first frame, stop frame, ankle displacement [m], ankle lift [m], sole lift [m]); lifts are above
    the joint's median height in the 0.2 s before the move (the file's floor under a planted foot
    drifts by about 3 cm over cmu-13_26), and the sole lift is the lower of the ankle and ball lifts,
    so it is > 0 only when the heel side and the ball are both up.
    """
    ankle, ball = sk.joint(f"{side}_ankle"), sk.joint(f"{side}_toe")
    v = _foot_speed(sk, side)
    moves = []
    n = sk.n_frames
    for a, b in _true_runs(v > 0.1):
        i0, i1 = max(a - 1, 0), min(b, n - 1)
        d_ankle = float(np.linalg.norm(ankle[i1, :2] - ankle[i0, :2]))
        d_ball = float(np.linalg.norm(ball[i1, :2] - ball[i0, :2]))
        if v[a:b].max() <= 0.25 or max(d_ankle, d_ball) < 0.05:
            continue
        pre = slice(max(0, a - round(0.2 * sk.rate)), max(a, 1))
        lift_ankle = ankle[a:b, 2] - np.median(ankle[pre, 2])
        lift_ball = ball[a:b, 2] - np.median(ball[pre, 2])
        sole = float(np.minimum(lift_ankle, lift_ball).max())
        moves.append((a, b, d_ankle, float(lift_ankle.max()), sole))
    return moves


def test_cmu_13_26_single_supports_are_real_turning_steps() -> None:
    """Directing traffic and waving, turning on the spot: the subject does step.

    Found from horizontal foot motion alone, the clip has 36 foot moves of >= 5 cm (median 21 cm,
    0.45 s; in 34 of them the other foot stays below 0.35 m/s), the ankle up by a median 5.2 cm,
    heel and ball both up by >= 2 cm in 23 of them; a planted foot's height jitters by 0.2-0.4 cm
    (std).  The detector marks single support only inside 9 of the 11 moves of 35-60 cm (0.16-0.26 s
    of each); the shorter, lower steps stay double support (a recall limit, not a claim that the
    feet are planted).  So this checks that every single support is a real step (>= 10 cm, heel and
    ball >= 1 cm up) and that none is found while both feet are still, not a double-support
    percentage.  The robot's plan (`wbc.balance.plan_support`, 0.5 s minimum) is all double support.
    """
    sk = load_shared("cmu-13_26.bvh")
    ph = infer_support(sk)
    moves = {side: _foot_moves(sk, side) for side in ("left", "right")}
    singles = [s for s in ph.segments() if s[0] != DOUBLE]
    assert singles
    for p, a, b in singles:  # each lies inside a real step of the other foot
        swing = "right" if p == LEFT else "left"
        inside = [m for m in moves[swing] if m[0] <= a and b <= m[1]]
        assert len(inside) == 1, (p, a, b)
        _, _, moved, _, lift_sole = inside[0]
        assert moved > 0.1 and lift_sole > 0.01, (p, a, b, inside[0])
    # no single support while both feet are still (31.8 % of the frames)
    still = (_foot_speed(sk, "left") < 0.1) & (_foot_speed(sk, "right") < 0.1)
    assert still.sum() > 0.25 * sk.n_frames
    assert np.all(ph.phase[still] == DOUBLE)
    # the long, high steps (>= 40 cm, heel and ball >= 3 cm up; 6 in the clip) are all detected
    for side, code in (("left", RIGHT), ("right", LEFT)):
        for a, b, moved, _, lift_sole in moves[side]:
            if moved >= 0.4 and lift_sole >= 0.03:
                assert np.any(ph.phase[a:b] == code), (side, a, b, moved, lift_sole)


def test_bad_thresholds() -> None:
    with pytest.raises(MocapFormatError, match="height_off >= height_on"):
        infer_support(neutral_pose(), height_on=0.1, height_off=0.05)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(MocapFormatError, match=r"need max_flight > 0 \[s\], got"):
            infer_support(neutral_pose(), max_flight=bad)


def _feet_up(start: float, seconds: float, rate: float = 100.0) -> Skeleton:
    """Standing 4 s, both feet held still off the floor (left 20 cm, right 25 cm) from `start` for `seconds`."""
    t = np.arange(0.0, 4.0, 1.0 / rate)
    pos = np.repeat(neutral_pose().joint_positions, t.size, axis=0)
    up = (t >= start - 1e-9) & (t < start + seconds - 1e-9)
    for side, h in (("left", 0.20), ("right", 0.25)):
        for kind in ("ankle", "toe"):
            pos[up, JOINTS.index(f"{side}_{kind}"), 2] += h
    return Skeleton(JOINTS, pos, t, source="feet_up")


def test_a_long_flight_is_lost_feet_taken_as_double_support() -> None:
    with pytest.warns(MocapWarning) as record:
        ph = infer_support(_feet_up(1.0, 1.0))
    flight = ~ph.contact[:, 0] & ~ph.contact[:, 1]
    n, first = int(flight.sum()), int(np.argmax(flight))
    # (the 50-ms smoothing of the speeds loses contact up to 3 frames before the 20-cm jump)
    assert 100 <= n <= 106 and 97 <= first <= 100 and flight[first : first + n].all()
    assert [str(w.message) for w in record] == [
        f"feet_up: both feet off the floor for longer than 0.5 s in {n} of 400 frames (from t = "
        f"{first / 100:.2f} s): feet the tracker lost, taken as double support"
    ]
    assert np.all(ph.phase == DOUBLE)


def test_a_short_flight_stays_on_the_lower_foot() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no MocapWarning for a jump's flight
        ph = infer_support(_feet_up(1.0, 0.3))
    assert np.all(ph.phase[100:130] == LEFT)  # the left foot is the lower one
    assert np.all(ph.phase[:95] == DOUBLE) and np.all(ph.phase[135:] == DOUBLE)  # (smoothing: ±3 frames)


def test_utkinect_lost_feet_are_not_a_long_single_support() -> None:
    """The UTKinect take loses the feet once the subject is near the sensor (both 10-30 cm up and frozen for
    seconds): those frames are double support, not 22 s of single support on the lower foot."""
    with pytest.warns(
        MocapWarning, match=r"both feet off the floor for longer than 0.5 s in \d+ of 545 frames"
    ):
        ph = infer_support(load_shared("joints_s01_e01.txt"))
    flight = ~ph.contact[:, 0] & ~ph.contact[:, 1]
    assert flight.sum() > 150  # 217 frames, in runs of up to 9.5 s
    t, dt = ph.times, float(np.median(np.diff(ph.times)))
    for code, a, b in ph.segments():  # a single support holds no flight longer than 0.5 s
        if code != DOUBLE:
            runs = np.flatnonzero(np.diff(np.r_[0, flight[a:b].astype(int), 0]))
            longest = max(
                (t[a + j - 1] - t[a + i] + dt for i, j in zip(runs[::2], runs[1::2], strict=True)),
                default=0.0,
            )
            assert longest <= 0.5, (code, t[a], t[b - 1], longest)


@pytest.mark.parametrize(
    "name", ["a14_s01_e01_skeleton3D.txt", "a15_s01_e01_skeleton3D.txt", "131_01.bvh", "cmu-13_26.bvh"]
)
def test_streaming_support_agrees_with_the_whole_recording(name: str) -> None:
    """StreamingSupport, pushed one frame at a time, decides every frame once, in order, `lag` after it, as
    `infer_support` does on the whole recording: ≥ 97 % of the frames alike (measured 97.6-100 %), the single
    supports within 15 % in count of frames."""
    from wbc.mocap.support import StreamingSupport

    sk = load_shared(name)
    whole = infer_support(sk).phase
    kinds = ["ankle"] + (["toe"] if "left_toe" in sk.joint_names else [])
    pts = {s: {k: sk.joint(f"{s}_{k}") for k in kinds} for s in ("left", "right")}
    stream = StreamingSupport(lag=0.3)
    decided: list[tuple[float, int, float]] = []
    for i, t in enumerate(sk.times):
        frame = {s: {k: pts[s][k][i] for k in kinds} for s in pts}
        decided += [(td, code, float(t)) for td, code in stream.push(float(t), frame)]
    times = [d[0] for d in decided]
    assert times == sorted(set(times)) and all(t_new - td >= 0.3 - 1e-9 for td, _, t_new in decided)
    assert times[0] == float(sk.times[0]) and times[-1] >= float(sk.times[-1]) - 0.3 - 0.04
    idx = np.searchsorted(sk.times, times)
    live = np.array([d[1] for d in decided])
    assert np.mean(live == whole[idx]) >= 0.97
    n_whole, n_live = int(np.sum(whole[idx] != DOUBLE)), int(np.sum(live != DOUBLE))
    assert abs(n_live - n_whole) <= 0.15 * max(n_whole, 1)
