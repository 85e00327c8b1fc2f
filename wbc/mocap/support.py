"""Support-phase inference: per frame double / left single / right single support and the main foot.

Method (all heights in metres, speeds in m/s, durations in s):

1. Per foot the points are the ankle and, if present, the toe.  Each point's height is taken
   above a baseline: the `baseline_percentile` of that point type's z over both feet and all
   frames (so a joint sitting above the sole does not matter).  Positions are smoothed with a
   centred moving average of `smooth` s before the 3-D speed is differentiated.
2. Hysteresis per foot, with a speed limit that shrinks linearly with height (a foot rolling
   over its heel moves fast while still on the floor, a swinging foot is fast *and* high): a
   foot *lands* when one of its points has ``speed < speed_on * (1 - h / height_on)`` and stays in
   contact while one of its points has ``speed < speed_off * (1 - h / height_off)``
   (``height_off >= height_on``, ``speed_off >= speed_on``).  The defaults (0.08 m, 1.5 m/s;
   0.12 m, 1.8 m/s) were checked on the CMU 131_01 and LAFAN1 walks and on CMU 13_26 (directing
   traffic while turning on the spot).  That subject really steps: 36 foot moves of 6-60 cm with
   heel and ball both up by a median 2.4 cm (at most 4.8 cm).  The defaults mark single support
   in 9 of the 11 moves of 35-60 cm, in none of the smaller ones and never while both feet are
   still.
3. Contact or swing intervals shorter than `min_duration` are flipped (shortest first).
4. Phase: both in contact -> DOUBLE (0); only left -> LEFT (1); only right -> RIGHT (2).  With no
   foot in contact (a jump, a run's flight) the lower foot is taken as the single support, so the
   controller always has a support foot; `contact` tells the two cases apart.  A flight longer than
   `max_flight` is no flight a human makes but feet the tracker lost (out of view, occluded, a floor
   that drifts with depth): those frames are DOUBLE, with a `MocapWarning` giving their count and
   time.  Measured: the UTKinect take `joints_s01_e01.txt` has both feet > 8 cm up for 217 of its
   545 frames, in runs of up to 9.5 s (the feet frozen 10-30 cm above the floor once the subject is
   near the sensor), which planned the robot onto one foot for 22 s; no BVH or other Kinect clip
   here has a flight frame.  Phase runs shorter than `min_phase` are merged into the previous phase.
5. Main support foot (LEFT=1 / RIGHT=2): the support foot in single support; in double support the
   foot of the preceding single-support phase (or the following one at the start, LEFT if none).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from wbc.errors import MocapFormatError
from wbc.mocap._text import MocapWarning
from wbc.mocap.skeleton import Skeleton

DOUBLE, LEFT, RIGHT = 0, 1, 2
PHASE_NAMES = {DOUBLE: "double", LEFT: "left", RIGHT: "right"}


@dataclass
class SupportPhases:
    """Result of `infer_support`: arrays over the T frames of the Skeleton.

    phase: (T,) int8, DOUBLE / LEFT / RIGHT (single support on that foot).
    support_foot: (T,) int8, LEFT or RIGHT, the main support foot.
    contact: (T, 2) bool, [left, right] foot contact after hysteresis and minimum durations.
    times: (T,) s.
    """

    phase: np.ndarray
    support_foot: np.ndarray
    contact: np.ndarray
    times: np.ndarray

    def segments(self) -> list[tuple[int, int, int]]:
        """Runs of equal phase as (phase, first frame, last frame + 1)."""
        return [(int(self.phase[a]), a, b) for a, b in _runs(self.phase)]


def _runs(x: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index pairs of runs of equal values in the 1-D array x."""
    if x.size == 0:
        return []
    edges = np.flatnonzero(x[1:] != x[:-1]) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [x.size]])
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def _remove_short_runs(state: np.ndarray, times: np.ndarray, min_duration: float) -> np.ndarray:
    """Flip boolean runs shorter than min_duration (shortest first) into their neighbours' value."""
    s = state.copy()
    if min_duration <= 0 or s.size < 2:
        return s
    dt = np.median(np.diff(times))
    while True:
        runs = _runs(s)
        if len(runs) < 2:
            return s
        lengths = [times[b - 1] - times[a] + dt for a, b in runs]
        k = int(np.argmin(lengths))
        if lengths[k] >= min_duration:
            return s
        a, b = runs[k]
        s[a:b] = not s[a]


def _long_runs(x: np.ndarray, times: np.ndarray, min_duration: float) -> np.ndarray:
    """The True runs of the boolean array x that last longer than min_duration [s] (frames x period)."""
    out = np.zeros_like(x)
    if x.size == 0:
        return out
    dt = float(np.median(np.diff(times))) if x.size > 1 else 0.0
    for a, b in _runs(x):
        if x[a] and times[b - 1] - times[a] + dt > min_duration:
            out[a:b] = True
    return out


def _smooth(x: np.ndarray, times: np.ndarray, window: float) -> np.ndarray:
    """Centred moving average along axis 0 over about `window` s (edge samples replicate)."""
    if window <= 0 or x.shape[0] < 3:
        return x
    dt = float(np.median(np.diff(times)))
    half = int(round(0.5 * window / dt))
    if half < 1:
        return x
    pad = np.concatenate([np.repeat(x[:1], half, 0), x, np.repeat(x[-1:], half, 0)], axis=0)
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), pad], axis=0), axis=0)
    n = 2 * half + 1
    return (c[n:] - c[:-n]) / n


def infer_support(skeleton: Skeleton, **thresholds: float) -> SupportPhases:
    """Per-frame support phase and main support foot from foot heights and speeds (see module doc), of the
    skeleton's ankles and toes; `thresholds` (height_on, height_off, speed_on, speed_off, min_duration,
    min_phase, smooth, baseline_percentile, max_flight) as `support_from_points` takes them."""
    kinds = ["ankle"] + (
        ["toe"] if "left_toe" in skeleton.joint_names and "right_toe" in skeleton.joint_names else []
    )
    points = {side: {kind: skeleton.joint(f"{side}_{kind}") for kind in kinds} for side in ("left", "right")}
    return support_from_points(skeleton.times, points, skeleton.source, **thresholds)


def support_from_points(
    times: np.ndarray,
    points: dict[str, dict[str, np.ndarray]],
    source: str = "",
    *,
    height_on: float = 0.08,
    height_off: float = 0.12,
    speed_on: float = 1.5,
    speed_off: float = 1.8,
    min_duration: float = 0.1,
    min_phase: float = 0.03,
    smooth: float = 0.05,
    baseline_percentile: float = 5.0,
    max_flight: float = 0.5,
) -> SupportPhases:
    """`infer_support` on foot points: ``points[side][kind]`` (T, 3) [m] world positions (Z up) of each foot's
    points of the same kinds ("ankle", "toe"; a robot's heel and toe), at `times` (T,) [s]."""
    if not (height_off >= height_on > 0 and speed_off >= speed_on > 0):
        raise MocapFormatError(
            "infer_support: need height_off >= height_on > 0 and speed_off >= speed_on > 0, got "
            f"{height_on}, {height_off}, {speed_on}, {speed_off}"
        )
    if not max_flight > 0:  # (also refuses NaN)
        raise MocapFormatError(f"infer_support: need max_flight > 0 [s], got {max_flight}")
    t = times.size
    kinds = list(points["left"])
    contact = np.zeros((t, 2), dtype=bool)
    heights = np.zeros((t, 2))
    for f, side in enumerate(("left", "right")):
        land = np.zeros(t, dtype=bool)
        stay = np.zeros(t, dtype=bool)
        low = np.full(t, np.inf)
        for kind in kinds:
            pooled = np.concatenate([points["left"][kind][:, 2], points["right"][kind][:, 2]])
            base = np.percentile(pooled, baseline_percentile)
            pos = points[side][kind]
            h = pos[:, 2] - base
            if t > 1:
                vel = np.gradient(_smooth(pos, times, smooth), times, axis=0)
                speed = np.linalg.norm(vel, axis=1)
            else:
                speed = np.zeros(t)
            land |= speed < speed_on * (1.0 - h / height_on)
            stay |= speed < speed_off * (1.0 - h / height_off)
            low = np.minimum(low, h)
        heights[:, f] = low
        state = False
        c = np.zeros(t, dtype=bool)
        for i in range(t):
            state = bool(stay[i]) if state else bool(land[i])
            c[i] = state
        contact[:, f] = _remove_short_runs(c, times, min_duration)

    phase = np.where(contact[:, 0] & contact[:, 1], DOUBLE, np.where(contact[:, 0], LEFT, RIGHT)).astype(
        np.int8
    )
    flight = ~contact[:, 0] & ~contact[:, 1]
    phase[flight] = np.where(heights[flight, 0] <= heights[flight, 1], LEFT, RIGHT)
    lost = _long_runs(flight, times, max_flight)
    if lost.any():
        phase[lost] = DOUBLE
        warnings.warn(
            f"{source or '<skeleton>'}: both feet off the floor for longer than {max_flight} s in "
            f"{int(lost.sum())} of {t} frames "
            f"(from t = {float(times[np.argmax(lost)] - times[0]):.2f} s): feet the tracker lost, taken as "
            "double support",
            MocapWarning,
            stacklevel=3,
        )
    phase = _merge_short_phases(phase, times, min_phase)

    support = np.zeros(t, dtype=np.int8)
    single = phase != DOUBLE
    support[single] = phase[single]
    if single.any():
        idx = np.where(single, np.arange(t), -1)
        prev = np.maximum.accumulate(idx)
        nxt_idx = np.where(single, np.arange(t), t)
        nxt = np.minimum.accumulate(nxt_idx[::-1])[::-1]
        fill = np.where(prev >= 0, prev, nxt)
        support = phase[fill].astype(np.int8)
    else:
        support[:] = LEFT
    return SupportPhases(phase=phase, support_foot=support, contact=contact, times=times.copy())


def _merge_short_phases(phase: np.ndarray, times: np.ndarray, min_phase: float) -> np.ndarray:
    """Replace phase runs shorter than min_phase by the previous run's phase (the next one at the start)."""
    out = phase.copy()
    if min_phase <= 0 or out.size < 2:
        return out
    dt = np.median(np.diff(times))
    changed = True
    while changed:
        changed = False
        runs = _runs(out)
        if len(runs) < 2:
            break
        for k, (a, b) in enumerate(runs):
            if times[b - 1] - times[a] + dt < min_phase:
                out[a:b] = out[runs[k - 1][0]] if k > 0 else out[runs[k + 1][0]]
                changed = True
                break
    return out


class StreamingSupport:
    """`support_from_points` on a stream: push frames one by one; each frame's phase is given once, final,
    when the newest frame is `lag` [s] past it.

    The phases come from the window of the last `window` [s] of frames (the baseline percentile too), so
    a frame is decided with `lag` of its future: the centred smoothing (`smooth` / 2), the shortest contact
    or swing kept (`min_duration`) and phase (`min_phase`) must fit in it. Flights longer than `max_flight`
    [s] (feet the tracker lost) need that much more: a decision inside such a flight taken earlier stays a
    single support (`flights` counts the decisions whose window had such a flight). Frames are decided in
    batches at most every `every` [s] (a 120-Hz stream costs a quarter of deciding each frame).
    `thresholds`: as `support_from_points` takes them."""

    def __init__(
        self, lag: float = 0.3, window: float = 6.0, every: float = 1.0 / 30.0, **thresholds: float
    ) -> None:
        if not (math.isfinite(lag) and lag > 0.0 and math.isfinite(window) and window > 2.0 * lag):
            raise MocapFormatError(
                f"streaming support: need lag > 0 and window > 2 lag [s], got lag={lag}, window={window}"
            )
        self.lag, self.window, self.every, self.thresholds = lag, window, every, thresholds
        self._t: list[float] = []
        self._pts: list[np.ndarray] = []  # (2 sides, K kinds, 3) per frame
        self._kinds: tuple[str, ...] | None = None
        self._given = -math.inf  # the newest frame time whose phase was given [s]
        self.flights = 0

    def push(self, t: float, points: dict[str, dict[str, np.ndarray]]) -> list[tuple[float, int]]:
        """Add the frame at time `t` [s] with ``points[side][kind]`` (3,) [m] (as `support_from_points`);
        returns the (time [s], phase) of the frames decided by it, oldest first (often none or one)."""
        kinds = tuple(points["left"])
        if self._kinds is not None and kinds != self._kinds:  # other points: a new stream
            self.reset()
        if self._t and t <= self._t[-1]:  # a restarted sender
            self.reset()
        self._kinds = kinds
        self._t.append(float(t))
        self._pts.append(
            np.array([[points[side][k] for k in kinds] for side in ("left", "right")], dtype=float)
        )
        while self._t[-1] - self._t[0] > self.window:
            del self._t[0], self._pts[0]
        if t - self.lag - self._given < self.every or len(self._t) < 3:
            return []
        times = np.asarray(self._t)
        due = (times > self._given) & (times <= t - self.lag)
        if not due.any():
            return []
        arr = np.stack(self._pts)
        pts = {
            side: {k: arr[:, f, j] for j, k in enumerate(kinds)} for f, side in enumerate(("left", "right"))
        }
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MocapWarning)
            phases = support_from_points(times, pts, "stream", **self.thresholds)
        if caught:
            self.flights += 1
        idx = np.flatnonzero(due)
        self._given = float(times[idx[-1]])
        return [(float(times[i]), int(phases.phase[i])) for i in idx]

    def reset(self) -> None:
        self._t, self._pts, self._kinds, self._given = [], [], None, -math.inf
