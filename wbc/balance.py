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
