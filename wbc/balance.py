"""Balance quantities on the ground plane: support polygon, its centre x_P and the distance d(x) (Eq. 16)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wbc.errors import WbcError


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (K, 2) of planar points (N, 2) (Andrew's monotone chain)."""
    pts = np.unique(np.asarray(points, dtype=float)[:, :2], axis=0)
    if len(pts) < 3:
        return pts

    def half(seq: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2:
                a, b = out[-2], out[-1]
                if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) > 1e-15:
                    break
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


@dataclass(frozen=True)
class SupportPolygon:
    """Convex support polygon on the ground: `vertices` (K, 2) counter-clockwise [m]."""

    vertices: np.ndarray

    @classmethod
    def from_points(cls, points: np.ndarray) -> SupportPolygon:
        hull = convex_hull(points)
        if len(hull) < 3:
            raise WbcError(f"a support polygon needs 3 non-collinear points, got {len(hull)} distinct")
        return cls(hull)

    @property
    def centre(self) -> np.ndarray:
        """x_P: the area centroid (2,) [m]."""
        v = self.vertices
        w = np.roll(v, -1, axis=0)
        cross = v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]
        area = cross.sum() / 2.0
        return ((v + w) * cross[:, None]).sum(axis=0) / (6.0 * area)

    def distance(self, x: np.ndarray) -> float:
        """d(x): signed distance [m] of x (2,) to the boundary, > 0 inside, < 0 outside."""
        return float(self.distances(np.asarray(x, dtype=float)[None, :2])[0])

    def distances(self, xs: np.ndarray) -> np.ndarray:
        """d(x) for many points (N, 2) -> (N,)."""
        v = self.vertices
        e = np.roll(v, -1, axis=0) - v  # edges (K, 2)
        length = np.linalg.norm(e, axis=1)
        n_in = np.stack([-e[:, 1], e[:, 0]], axis=1) / length[:, None]  # inward normals (ccw)
        rel = xs[:, None, :] - v[None, :, :]  # (N, K, 2)
        side = np.einsum("nkd,kd->nk", rel, n_in)
        inside = np.all(side >= 0.0, axis=1)
        # Outside: exact distance to the nearest edge segment.
        t = np.clip(np.einsum("nkd,kd->nk", rel, e) / length**2, 0.0, 1.0)
        nearest = v[None] + t[..., None] * e[None]
        seg = np.linalg.norm(xs[:, None, :] - nearest, axis=2).min(axis=1)
        return np.where(inside, side.min(axis=1), -seg)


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

    gamma: float = 2.0  # ZMP P-controller γ_x = γ_y (Eqs. 6-7)
    k_dcm: float = 3.0  # divergent-component feedback that keeps the integrated pendulum bounded
    k_height: float = 25.0  # height regulator stiffness
    d_height: float = 10.0  # height regulator damping
    zmp_margin: float = 0.01  # the commanded ZMP is kept this far inside the polygon
    g: float = 9.81


class BalanceReference:
    """Desired CoG motion from the ZMP (Eqs. 3-7).

    Each tick: the desired ZMP is moved towards the polygon centre x_P by the P-controller of Eqs. 6-7,
    driven by the measured ZMP (ż_des = γ (x_P − x_ZMP), integrated). The CoG reference is the inverted
    pendulum of Eqs. 3-4 integrated forward: c̈ = ω² (c − z_cmd), with ω from Eq. 5 using the height
    regulator's z̈ (the paper resolves ω this way). The pendulum is unstable; as in Sugihara's ZMP
    manipulation (the paper's [20]) the commanded ZMP z_cmd adds feedback on the divergent component
    ξ = c + ċ/ω, z_cmd = z_des + (1 + k_dcm/ω)(ξ − z_des), clamped inside the polygon, so ξ → z_des → x_P.
    z_CoG is held by a separate PD height regulator towards `height_target`.
    """

    def __init__(self, config: BalanceConfig | None = None):
        self.config = config or BalanceConfig()
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.z_des = np.zeros(2)
        self.z_cmd = np.zeros(2)
        self.height_target = 0.0
        self.initialized = False

    def reset(
        self, p_com: np.ndarray, zmp: np.ndarray | None = None, v_com: np.ndarray | None = None
    ) -> None:
        self.p = np.array(p_com, dtype=float)
        self.v = np.zeros(3) if v_com is None else np.array(v_com, dtype=float)
        self.z_des = self.p[:2].copy() if zmp is None else np.array(zmp, dtype=float)
        self.z_cmd = self.z_des.copy()
        self.height_target = float(self.p[2])
        self.initialized = True

    def step(
        self, dt: float, polygon: SupportPolygon, zmp_measured: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt [s]; returns the desired CoG position and velocity, each (3,) [m, m/s]."""
        cfg = self.config
        x_p = polygon.centre
        z_dot = cfg.gamma * (x_p - zmp_measured)  # Eqs. 6-7
        self.z_des = self._clamp(polygon, self.z_des + z_dot * dt, cfg.zmp_margin)
        a_z = cfg.k_height * (self.height_target - self.p[2]) - cfg.d_height * self.v[2]
        omega = np.sqrt((a_z + cfg.g) / max(self.p[2], 1e-3))  # Eq. 5 (ground at z = 0)
        xi = self.p[:2] + self.v[:2] / omega
        z_cmd = self.z_des + (1.0 + cfg.k_dcm / omega) * (xi - self.z_des)
        self.z_cmd = self._clamp(polygon, z_cmd, cfg.zmp_margin)
        a = np.empty(3)
        a[:2] = omega**2 * (self.p[:2] - self.z_cmd)  # Eqs. 3-4
        a[2] = a_z
        self.v = self.v + a * dt
        self.p = self.p + self.v * dt
        return self.p.copy(), self.v.copy()

    @staticmethod
    def _clamp(polygon: SupportPolygon, x: np.ndarray, margin: float) -> np.ndarray:
        """Project x into the polygon shrunk by `margin` (towards the centre if it is outside)."""
        if polygon.distance(x) >= margin:
            return x
        c = polygon.centre
        d_c = polygon.distance(c)
        if d_c <= margin:
            return c.copy()
        lo, hi = 0.0, 1.0  # bisection on the segment centre → x
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if polygon.distance(c + mid * (x - c)) >= margin:
                lo = mid
            else:
                hi = mid
        return c + lo * (x - c)
