"""Support polygon, its centre x_P, the distance d(x) and λ (Eq. 16)."""

from __future__ import annotations

import math

import numpy as np

from wbc.errors import ConfigError, WbcError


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

    __slots__ = ("vertices", "_arrays", "_centre", "_rows", "_segments", "_lengths", "_depth", "_last")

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
    read-out; the imitation pipeline and the live loop both use this."""

    def __init__(self, tol: float = 5e-4, edge: float = 2e-3):
        self.tol, self.edge = tol, edge
        self.key: tuple = ()
        self.points: np.ndarray | None = None
        self.value: SupportPolygon | None = None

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
        self._prev: tuple[float, float] | None = None
        self._rate = (0.0, 0.0)

    def forget(self) -> None:
        self._prev = None
        self._rate = (0.0, 0.0)

    def update(self, p_world_zmp: np.ndarray) -> tuple[float, float]:
        """This tick's measured ZMP (2,) [m] in, the point `lead` ahead (x, y) [m] out."""
        x, y = float(p_world_zmp[0]), float(p_world_zmp[1])
        rx, ry = self._rate
        if self._prev is not None:
            a, dt = self.alpha, self.dt
            rx += a * ((x - self._prev[0]) / dt - rx)
            ry += a * ((y - self._prev[1]) / dt - ry)
            self._rate = (rx, ry)
        self._prev = (x, y)
        return x + self.lead * rx, y + self.lead * ry
