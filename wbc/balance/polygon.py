"""Support polygon, its centre x_P, the distance d(x) and λ (Eq. 16)."""

from __future__ import annotations

import math

import numpy as np

from wbc.config import SIDES
from wbc.errors import ConfigError, WbcError
from wbc.jit import AVAILABLE, njit


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (K, 2) of planar points (N, 2) (Andrew's monotone chain).

    On Python floats: a support polygon has a handful of points, where numpy's per-call cost dominates."""
    pts = sorted(set(map(tuple, np.asarray(points, dtype=float)[:, :2].tolist())))
    if len(pts) < 3:
        return np.array(pts, dtype=float).reshape(-1, 2)

    def half(seq: list) -> list:
        out: list = []
        for p in seq:
            while len(out) >= 2:
                a, b = out[-2], out[-1]
                if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) > 1e-15:
                    break
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1], dtype=float)


class SupportPolygon:
    """Convex support polygon on the ground: `vertices` (K, 2) counter-clockwise [m].

    Edge normals and offsets are computed once, so d(x) of one point is a handful of operations.
    """

    __slots__ = (
        "vertices",
        "_arrays",
        "_centre",
        "_rows",
        "_segments",
        "_lengths",
        "_depth",
        "_last",
        "_kernel",
    )

    def __init__(self, vertices: np.ndarray):
        v = np.asarray(vertices, dtype=float)
        self.vertices = v
        # on Python floats: a support polygon has a handful of vertices, where numpy's per-call cost dominates
        pts = v.tolist()
        nxt = pts[1:] + pts[:1]  # the next vertex of each
        edges, lengths, rows = [], [], []
        cross = cx = cy = 0.0
        for (x0, y0), (x1, y1) in zip(pts, nxt, strict=True):
            ex, ey = x1 - x0, y1 - y0
            length = math.hypot(ex, ey)
            nx, ny = -ey / length, ex / length  # inward (ccw): (-e_y, e_x) / |e|
            edges.append((ex, ey))
            lengths.append(length)
            rows.append((nx, ny, nx * x0 + ny * y0))
            c = x0 * y1 - x1 * y0
            cross += c
            cx += (x0 + x1) * c
            cy += (y0 + y1) * c
        self._arrays: tuple[np.ndarray, ...] | None = None  # (normals, offsets, edges, lengths), on demand
        self._kernel: tuple[np.ndarray, np.ndarray] | None = None  # (rows, segments) as arrays, on demand
        self._centre = np.array((cx / (3.0 * cross), cy / (3.0 * cross)))
        # (n_x, n_y, offset) per edge: d(x) and the clamp of one point loop over a few edges
        self._rows = rows
        self._lengths = lengths
        # (vertex x, y, edge x, y, |edge|²) per edge: d(x) of one point outside
        self._segments = [
            (p[0], p[1], e[0], e[1], e[0] * e[0] + e[1] * e[1]) for p, e in zip(pts, edges, strict=True)
        ]
        self._depth: float | None = None
        self._last = (math.nan, math.nan, 0.0)  # (x, y, d(x)) of the last call: a tick asks 3 times

    @classmethod
    def from_points(cls, points: np.ndarray) -> SupportPolygon:
        hull = convex_hull(points)
        if len(hull) < 3:
            raise WbcError(f"a support polygon needs 3 non-collinear points, got {len(hull)} distinct")
        return cls(hull)

    def _edge_arrays(self) -> tuple[np.ndarray, ...]:
        """(normals (K, 2), offsets (K,), edges (K, 2), lengths (K,)) as arrays, built on first use: the
        per-tick calls (d(x), the clamp) work on floats, and a measured polygon is rebuilt many times."""
        if self._arrays is None:
            rows = np.array(self._rows)
            seg = np.array(self._segments)
            self._arrays = (rows[:, :2], rows[:, 2], seg[:, 2:4], np.array(self._lengths))
        return self._arrays

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows (K, 3): n_x, n_y, offset; segments (K, 5): vertex x, y, edge x, y, |edge|²) for the compiled
        kernels (`distance_xy`, `clamp_xy`), the same floats as the per-tick Python calls use; built once."""
        if self._kernel is None:
            self._kernel = (np.array(self._rows), np.array(self._segments))
        return self._kernel

    @property
    def normals(self) -> np.ndarray:
        """Inward unit edge normals (K, 2)."""
        return self._edge_arrays()[0]

    @property
    def offsets(self) -> np.ndarray:
        """Edge offsets (K,) [m]: n_k · x = offset_k on edge k."""
        return self._edge_arrays()[1]

    @property
    def centre(self) -> np.ndarray:
        """x_P: the area centroid (2,) [m]."""
        return self._centre

    def distance(self, x: np.ndarray | tuple[float, float]) -> float:
        """d(x): signed distance [m] of x (2,) to the boundary, > 0 inside, < 0 outside."""
        x0, x1 = float(x[0]), float(x[1])
        last = self._last
        if x0 == last[0] and x1 == last[1]:
            return last[2]
        rows = self._rows
        nx, ny, o = rows[0]
        d = nx * x0 + ny * x1 - o
        for nx, ny, o in rows[1:]:  # min() as a loop (a generator expression costs twice as much)
            s = nx * x0 + ny * x1 - o
            if s < d:
                d = s
        if d < 0.0:  # outside: minus the distance to the nearest edge segment
            best = math.inf
            for vx, vy, ex, ey, ee in self._segments:
                rx, ry = x0 - vx, x1 - vy
                t = min(max((rx * ex + ry * ey) / ee, 0.0), 1.0)
                dx, dy = rx - t * ex, ry - t * ey
                best = min(best, dx * dx + dy * dy)
            d = -math.sqrt(best)
        self._last = (x0, x1, d)
        return d

    @property
    def centre_depth(self) -> float:
        """d(x_P) [m], computed once (λ of Eq. 16 needs it every tick)."""
        if self._depth is None:
            self._depth = self.distance(self._centre)
        return self._depth

    def distances(self, xs: np.ndarray) -> np.ndarray:
        """d(x) for many points (N, 2) -> (N,)."""
        normals, offsets, e, lengths = self._edge_arrays()
        v = self.vertices
        side = xs @ normals.T - offsets  # (N, K)
        inside = np.all(side >= 0.0, axis=1)
        rel = xs[:, None, :] - v[None, :, :]
        t = np.clip(np.einsum("nkd,kd->nk", rel, e) / lengths**2, 0.0, 1.0)
        nearest = v[None] + t[..., None] * e[None]
        seg = np.linalg.norm(xs[:, None, :] - nearest, axis=2).min(axis=1)
        return np.where(inside, side.min(axis=1), -seg)

    def clamp(self, x: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """The point of the segment x_P → x closest to x inside the polygon shrunk by `margin`."""
        x0, x1 = float(x[0]), float(x[1])
        y0, y1 = self.clamp_xy(x0, x1, margin)
        if y0 == x0 and y1 == x1:
            return x
        return np.array((y0, y1))

    def clamp_xy(self, x0: float, x1: float, margin: float = 0.0) -> tuple[float, float]:
        """`clamp` of the point (x0, x1) on floats (the balance reference's per-tick use)."""
        for nx, ny, o in self._rows:
            if not nx * x0 + ny * x1 - o - margin >= 0.0:  # (NaN: not inside)
                break
        else:  # inside the shrunk polygon
            return x0, x1
        c0, c1 = self._centre.tolist()
        d0, d1 = x0 - c0, x1 - c1
        reach = 1.0  # the fraction of the segment x_P → x inside
        for nx, ny, o in self._rows:
            slack = nx * c0 + ny * c1 - o - margin
            if slack <= 0.0:  # the shrunk polygon is empty at x_P
                return c0, c1
            rate = nx * d0 + ny * d1  # change of the edge's slack along the segment
            if rate < 0.0:
                reach = min(reach, slack / -rate)
        return c0 + reach * d0, c1 + reach * d1


class MeasuredPolygon:
    """The measured support polygon of the loaded feet, recomputed only when the loaded feet change, a
    sensor point moved by more than `tol` [m], or the ZMP is within `edge` [m] of the cached polygon's
    boundary (so margins near the edge are exact). The convex hull is the costly part of a tick's
    read-out; the imitation pipeline and the live loop both use this.

    `update_sides` (both soles' points as one array, the loaded sides) checks a cached polygon in one compiled
    call (`_holds`, with numba): the same decision as `update`'s."""

    def __init__(self, tol: float = 5e-4, edge: float = 2e-3, compiled: bool = True):
        self.tol, self.edge = tol, edge
        self.key: tuple = ()
        self.points: np.ndarray | None = None
        self.value: SupportPolygon | None = None
        self.compiled = compiled and AVAILABLE
        self._sides: dict[tuple, np.ndarray] = {}  # the loaded sides' indices in SIDES, per key
        self._no_zmp = np.zeros(2)

    def update(self, key: tuple, points: np.ndarray, zmp: np.ndarray | None) -> SupportPolygon | None:
        """`key` names the loaded feet (empty: none, returns None); `points` (N, ≥2) their sensor points."""
        if not key:
            return None
        pts = points[:, :2]
        stale = key != self.key or self.points is None or self.points.shape != pts.shape
        if not stale:
            stale = float(np.abs(pts - self.points).max()) > self.tol  # type: ignore[operator]
        if not stale and zmp is not None and self.value is not None and self.value.distance(zmp) < self.edge:
            stale = True
        if stale:
            self.key, self.points, self.value = key, pts.copy(), SupportPolygon.from_points(pts)
        return self.value

    def update_sides(
        self, loaded: list[str], points: np.ndarray, zmp: np.ndarray | None
    ) -> SupportPolygon | None:
        """`update` for the loaded sides (names from `SIDES`, in its order) and both soles' sensor points
        (2, P, 3) [m], left then right."""
        if not loaded:
            return None
        key = tuple(loaded)
        sides = self._sides.get(key)
        if sides is None:
            sides = self._sides[key] = np.array([SIDES.index(s) for s in key], dtype=np.int64)
        value = self.value
        if self.compiled and key == self.key and value is not None and self.points is not None:
            rows, segments = value.kernel_arrays()
            z = self._no_zmp if zmp is None else zmp
            d = _holds(points, sides, self.points, self.tol, z, zmp is not None, rows, segments, self.edge)
            if d == d:  # kept
                if zmp is not None:  # (d(x_ZMP) cached in the polygon: a tick asks it again)
                    value._last = (float(zmp[0]), float(zmp[1]), d)
                return value
        pts = points[sides[0]] if len(sides) == 1 else points[sides].reshape(-1, points.shape[2])
        return self.update(key, pts, zmp)


@njit
def _holds(points, sides, cached, tol, zmp, has_zmp, rows, segments, edge) -> float:
    """Whether `MeasuredPolygon.update` keeps its cached polygon: the loaded sides' points (2, P, 3) within
    `tol` of the cached (N, 2) (a NaN difference keeps it, as numpy's NaN maximum compares false) and the ZMP
    not within `edge` of its boundary. Kept: d(x_ZMP) [m] (0 without a ZMP); else NaN (also for a NaN
    d(x_ZMP), which `update` then decides)."""
    worst, nan, k = 0.0, False, 0
    for s in sides:
        for i in range(points.shape[1]):
            for c in range(2):
                diff = abs(points[s, i, c] - cached[k, c])
                if diff != diff:
                    nan = True
                elif diff > worst:
                    worst = diff
            k += 1
    if not nan and worst > tol:
        return math.nan
    if not has_zmp:
        return 0.0
    d = distance_xy(zmp[0], zmp[1], rows, segments)
    return math.nan if d < edge else d


@njit
def distance_xy(x0: float, x1: float, rows: np.ndarray, segments: np.ndarray) -> float:
    """`SupportPolygon.distance` of (x0, x1) [m] on its `kernel_arrays`, compiled (the same operations in the
    same order)."""
    d = rows[0, 0] * x0 + rows[0, 1] * x1 - rows[0, 2]
    for k in range(1, rows.shape[0]):
        s = rows[k, 0] * x0 + rows[k, 1] * x1 - rows[k, 2]
        if s < d:
            d = s
    if d < 0.0:
        best = math.inf
        for k in range(segments.shape[0]):
            rx, ry = x0 - segments[k, 0], x1 - segments[k, 1]
            ex, ey = segments[k, 2], segments[k, 3]
            t = (rx * ex + ry * ey) / segments[k, 4]
            if 0.0 > t:  # (min(max(t, 0), 1) as Python's min and max take their arguments, NaN included)
                t = 0.0
            if 1.0 < t:
                t = 1.0
            dx, dy = rx - t * ex, ry - t * ey
            q = dx * dx + dy * dy
            if q < best:
                best = q
        d = -math.sqrt(best)
    return d


@njit
def clamp_xy(
    x0: float, x1: float, rows: np.ndarray, centre: np.ndarray, margin: float
) -> tuple[float, float]:
    """`SupportPolygon.clamp_xy` on its `kernel_arrays` rows and centre, compiled (the same operations)."""
    n = rows.shape[0]
    k = 0
    while k < n and rows[k, 0] * x0 + rows[k, 1] * x1 - rows[k, 2] - margin >= 0.0:
        k += 1
    if k == n:  # inside the shrunk polygon
        return x0, x1
    c0, c1 = centre[0], centre[1]
    d0, d1 = x0 - c0, x1 - c1
    reach = 1.0
    for k in range(n):
        slack = rows[k, 0] * c0 + rows[k, 1] * c1 - rows[k, 2] - margin
        if slack <= 0.0:
            return c0, c1
        rate = rows[k, 0] * d0 + rows[k, 1] * d1
        if rate < 0.0:
            r = slack / -rate
            if r < reach:
                reach = r
    return c0 + reach * d0, c1 + reach * d1


@njit
def _blend(d: float, d_center: float, d_min: float) -> float:
    """`blend_lambda`, compiled."""
    if d <= d_min or d_center <= d_min:
        return 1.0
    lam = (d_center - d) / (d_center - d_min)
    if 0.0 > lam:
        lam = 0.0
    if 1.0 < lam:
        lam = 1.0
    return lam


@njit
def lambda_tick(
    zmp: np.ndarray,
    rows: np.ndarray,
    segments: np.ndarray,
    d_center: float,
    d_min: float,
    lead: float,
    alpha: float,
    dt: float,
    lead_state: np.ndarray,
) -> tuple[float, float, float]:
    """A tick's λ (Eq. 16) in one compiled call: (d(x_ZMP) [m], λ at the measured ZMP, λ at the nearer of it
    and its `ZMPLead` point); `lead` 0: no lead (the last two equal). `lead_state` is the lead's
    (`ZMPLead.state`), advanced here as `ZMPLead.update` does."""
    zx, zy = zmp[0], zmp[1]
    d = distance_xy(zx, zy, rows, segments)
    lam_zmp = _blend(d, d_center, d_min)
    if lead <= 0.0:
        return d, lam_zmp, lam_zmp
    rx, ry = lead_state[3], lead_state[4]
    if lead_state[0] != 0.0:
        rx += alpha * ((zx - lead_state[1]) / dt - rx)
        ry += alpha * ((zy - lead_state[2]) / dt - ry)
    lead_state[0], lead_state[1], lead_state[2], lead_state[3], lead_state[4] = 1.0, zx, zy, rx, ry
    lam = _blend(distance_xy(zx + lead * rx, zy + lead * ry, rows, segments), d_center, d_min)
    return d, lam_zmp, (lam if lam > lam_zmp else lam_zmp)


_WARM: list[bool] = [False]


def warm_up() -> None:
    """Load `lambda_tick` and `_holds` from numba's cache (compiled on a machine's first run) for the argument
    types a tick passes, on a scratch polygon: a controller's and a closed loop's construction call it, so that
    no control tick pays for it."""
    if _WARM[0]:
        return
    rows, segments = SupportPolygon(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])).kernel_arrays()
    lambda_tick(np.zeros(2), rows, segments, 0.1, 0.02, 0.05, 0.5, 0.002, np.zeros(5))
    _holds(np.zeros((2, 4, 3)), np.zeros(1, dtype=np.int64), np.zeros((4, 2)), 5e-4, np.zeros(2), True, rows,
           segments, 2e-3)  # fmt: skip
    _WARM[0] = True


def blend_lambda(d: float, d_center: float, d_min: float) -> float:
    """λ(x) of Eq. 16: 0 at the polygon centre x_P, rising linearly to 1 at distance d_min from the edge.

    d = d(x_ZMP), d_center = d(x_P) [m]. Outside the polygon (d < 0) λ = 1. Clipped to [0, 1], which only
    acts when d > d(x_P) (a point deeper inside than the centroid: the centroid is not the deepest point).
    """
    if d <= d_min:
        return 1.0
    if d_center <= d_min:
        return 1.0
    return float(min(max((d_center - d) / (d_center - d_min), 0.0), 1.0))


class ZMPLead:
    """The measured ZMP `lead` seconds ahead, x + τ ẋ, its rate ẋ low-passed at `cutoff` [Hz] (first order,
    period `dt` [s]): λ (Eq. 16) taken at the nearer of x and this point yields imitation while the ZMP is on
    its way to the edge, before the sole starts to roll. `forget()` at a support change (the measured ZMP
    jumps between the soles there) or a tick without a measured ZMP; the next tick starts at rate 0.

    On Python floats (a tick's hot path: numpy's per-call cost is most of a 2-vector's arithmetic)."""

    def __init__(self, lead: float, cutoff: float, dt: float):
        if not (math.isfinite(lead) and lead > 0.0 and math.isfinite(cutoff) and cutoff > 0.0 and dt > 0.0):
            raise ConfigError(
                f"ZMPLead needs lead > 0 [s], cutoff > 0 [Hz], dt > 0 [s]; got {lead}, {cutoff}, {dt}"
            )
        self.lead, self.dt = lead, dt
        self.alpha = dt / (dt + 1.0 / (2.0 * math.pi * cutoff))
        # (known: 1 after the first update, the last point x, y [m], the rate x, y [m/s]), as `lambda_tick`
        # advances it too
        self.state = np.zeros(5)

    def forget(self) -> None:
        self.state[:] = 0.0

    def update(self, p_world_zmp: np.ndarray) -> tuple[float, float]:
        """This tick's measured ZMP (2,) [m] in, the point `lead` ahead (x, y) [m] out."""
        x, y = float(p_world_zmp[0]), float(p_world_zmp[1])
        known, px, py, rx, ry = self.state.tolist()
        if known:
            a, dt = self.alpha, self.dt
            rx += a * ((x - px) / dt - rx)
            ry += a * ((y - py) / dt - ry)
        self.state[:] = (1.0, x, y, rx, ry)
        return x + self.lead * rx, y + self.lead * ry
