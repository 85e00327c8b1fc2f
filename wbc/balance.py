"""Balance quantities on the ground plane: support polygon, its centre x_P and the distance d(x) (Eq. 16)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wbc.errors import WbcError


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

    def distance(self, x: np.ndarray) -> float:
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


def zmp_from_model(
    p_com: np.ndarray, a_com: np.ndarray, z_ground: float = 0.0, g: float = 9.81
) -> np.ndarray:
    """x_ZMP from the inverted pendulum, Eqs. 3-5 solved for the ZMP: x_ZMP = x_CoG − ẍ_CoG / ω² (2,) [m]."""
    omega2 = (a_com[2] + g) / (p_com[2] - z_ground)
    return p_com[:2] - a_com[:2] / omega2


@dataclass
class BalanceConfig:
    """Gains of the balance reference. Units: 1/s (γ, k_dcm), 1/s² and 1/s (height PD), m."""

    gamma: float = 0.3  # ZMP P-controller γ_x = γ_y (Eqs. 6-7); faster loops overshoot on fast arm motions
    k_dcm: float = 3.0  # divergent-component feedback that keeps the integrated pendulum bounded
    k_height: float = 25.0  # height regulator stiffness
    d_height: float = 10.0  # height regulator damping
    zmp_margin: float = 0.01  # the commanded ZMP is kept this far inside the polygon
    max_target_speed: float = 0.15  # [m/s] bound on how fast the CoG target moves (ZMP loop)
    # [m/s] the CoG target's speed in a weight shift onto one foot. A lift needs the CoG and its capture point
    # ξ = c + ċ/ω both inside the stance sole, so ċ ≤ ω (w − 2 m): 0.11 m/s for the G1 (ω ≈ 3.6 /s, sole
    # width w = 5 cm, margins m = 1 cm); at 0.15 m/s the CoG overshot the sole's outer edge (walk1_subject1).
    # With wbc.pipeline's stabilizer the real CoG follows the target (0.06 m/s before it: a shift across the
    # G1's 22-cm stance took longer than the lift timeout on 131_01 x2, measured)
    shift_speed: float = 0.1
    g: float = 9.81


class BalanceReference:
    """Desired CoG motion from the measured ZMP (Eqs. 3-7).

    ZMP P-controller (Eqs. 6-7): the desired ZMP moves towards the polygon centre x_P at the rate
    γ (x_P − x_ZMP) of the *measured* ZMP. In quasi-static balance the ZMP is the CoG's ground projection,
    so this rate moves the CoG target c* (integrated): a robot whose real CoG lies behind the model's (servo
    sag, model error) sees its ZMP near the heel, and the target moves forwards until the measured ZMP is
    back at x_P. The CoG reference reaches c* along the inverted pendulum of Eqs. 3-4, c̈ = ω² (c − z_cmd),
    integrated, with ω from Eq. 5 using the height regulator's z̈ (the paper resolves ω this way). The
    pendulum is unstable; as in Sugihara's ZMP manipulation (the paper's [20]) the commanded ZMP adds
    feedback on the divergent component ξ = c + ċ/ω, z_cmd = c* + (1 + k_dcm/ω)(ξ − c*), clamped inside the
    polygon, so ξ → c* and the commanded ZMP stays feasible. z_CoG follows `height_target` through a
    separate PD height regulator.
    """

    def __init__(self, config: BalanceConfig | None = None):
        self.config = config or BalanceConfig()
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.target = np.zeros(2)  # c*: the CoG ground target
        self.z_cmd = np.zeros(2)
        self.height_target = 0.0
        self.initialized = False

    def reset(
        self, p_com: np.ndarray, zmp: np.ndarray | None = None, v_com: np.ndarray | None = None
    ) -> None:
        self.p = np.array(p_com, dtype=float)
        self.v = np.zeros(3) if v_com is None else np.array(v_com, dtype=float)
        self.target = self.p[:2].copy()
        self.z_cmd = self.target.copy()
        self.height_target = float(self.p[2])
        self.initialized = True

    def step(
        self,
        dt: float,
        polygon: SupportPolygon,
        zmp_measured: np.ndarray,
        target_polygon: SupportPolygon | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt [s]; returns the desired CoG position and velocity, each (3,) [m, m/s].

        `polygon` is the support polygon (where the ZMP can be); `target_polygon`, if given, where the CoG
        should go (a weight shift onto one foot: x_P is that foot's centre), else `polygon`.
        """
        cfg = self.config
        # on Python floats: 2- and 3-vectors, where numpy's per-call cost dominates
        tx, ty = self.target.tolist()
        if target_polygon is None:
            # Eqs. 6-7: the target moves at γ (x_P − x_ZMP), clamped into the polygon
            gx, gy = polygon.centre.tolist()
            zx, zy = float(zmp_measured[0]), float(zmp_measured[1])
            mx, my = polygon.clamp_xy(
                tx + cfg.gamma * (gx - zx) * dt, ty + cfg.gamma * (gy - zy) * dt, cfg.zmp_margin
            )
            sx, sy = mx - tx, my - ty
            speed = cfg.max_target_speed
        else:
            # a weight shift: the target goes to the stance foot's centre x_P (a 5 cm wide G1 sole leaves no
            # room for the P-controller's slow approach, Eqs. 6-7: it stopped 1.5 cm inside the inner edge,
            # and the pendulum lifted the other foot with its DCM at the edge, measured on walk1_subject1)
            gx, gy = target_polygon.centre.tolist()
            sx, sy = gx - tx, gy - ty
            speed = cfg.shift_speed
        # every move of the target, the clamp into a new (e.g. one-foot) polygon included, at most
        # max_target_speed (shift_speed in a weight shift): a weight shift onto one foot is a ramp, not a step
        norm = math.hypot(sx, sy)
        limit = speed * dt
        if norm > limit:
            sx, sy = sx * limit / norm, sy * limit / norm
        tx, ty = tx + sx, ty + sy
        self.target = np.array((tx, ty))
        px, py, pz = self.p.tolist()
        vx, vy, vz = self.v.tolist()
        a_z = cfg.k_height * (self.height_target - pz) - cfg.d_height * vz
        omega = math.sqrt(max(a_z + cfg.g, 1e-9) / max(pz, 1e-3))  # Eq. 5 (ground at z = 0)
        k = 1.0 + cfg.k_dcm / omega
        zcx, zcy = polygon.clamp_xy(
            tx + k * (px + vx / omega - tx), ty + k * (py + vy / omega - ty), cfg.zmp_margin
        )
        self.z_cmd = np.array((zcx, zcy))
        w2 = omega * omega
        vx, vy, vz = vx + w2 * (px - zcx) * dt, vy + w2 * (py - zcy) * dt, vz + a_z * dt  # Eqs. 3-4
        self.v = np.array((vx, vy, vz))
        self.p = np.array((px + vx * dt, py + vy * dt, pz + vz * dt))
        return self.p.copy(), self.v.copy()
