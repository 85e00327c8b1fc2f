"""Retargeting (paper Sec. II): human body-part orientations -> robot joint angles θ_K, and the motion
reference at the control rate.

"To transfer this motion to a humanoid robot that consists of sequential rotational joints it is only
necessary to transform the relative positions and orientations of successive body parts into the
appropriate sequences of Euler angles."  This module does exactly that, per robot, from the robot's
``[retarget]`` config section (see ``robots/g1.toml`` for the format).

Method
------
1. Human side: the Skeleton's part frames ``P_p`` (world from part, ``wbc.mocap.skeleton`` convention:
   identity in the neutral pose).  Each chain has a parent part A and a child part B; their relative
   orientation is ``H = P_Aᵀ P_B`` (identity in the neutral pose).
2. Robot side: the config gives the robot points of the human joints at the robot's zero pose (hip and
   shoulder centres, knees, ...).  The same part convention applied to them gives the robot's own part
   frames ``P0_p`` at its zero pose.  With the product-of-exponentials form of the chain (joint axes ``a_i``
   in world coordinates at the zero pose), the chain's joint rotations must satisfy

       Rot(a_1, θ_1) Rot(a_2, θ_2) Rot(a_3, θ_3) = P0_A · H · P0_Bᵀ,

   so the human neutral pose (H = I) maps to the robot pose in which its body parts are in the human
   neutral posture (e.g. G1's elbows, bent 90 degrees at zero, come out straight), whatever its zero pose.
3. Decomposition (closed form, batched over frames): three free joints with successive axes
   perpendicular (a_1 ⊥ a_2 ⊥ a_3; Tait-Bryan or proper Euler, tilted axes allowed) by Davenport's
   generalised Euler angles; two free joints by adding a virtual third axis a_1 × a_2 whose angle is
   dropped; one free joint by the twist angle about its axis.  Near a three-axis sequence's
   singularity (a_3 turned onto a_1: TALOS's arm hanging, G1's arm raised sideways 16 degrees above
   horizontal) θ_1 is eased smoothly towards 0 within ``singular_deg`` (default 15) of it and θ_3
   takes the rest, so the angles stay continuous (the pose error there is at most about
   ``sin(singular_deg)`` times the eased angle).
4. Joint limits: a sequence's angles are limited in order, each later one re-solved given the clamped
   earlier ones (θ_2 as the rotation about a_2 that brings a_3 closest to its target, θ_3 from what is
   left), which equals the exact solution within the limits and stays continuous outside them.  Of the
   two solutions of a sequence the one whose limited angles reproduce the human rotation better
   (geodesic error) is kept; switching needs an advantage of ``BRANCH_HYSTERESIS`` rad (a Schmitt
   trigger, vectorised as "the last decisive frame wins", identical frame by frame).  The number of
   samples clamped per joint is reported.
5. Chain joints listed in ``fixed`` (and joints in no chain) hold their nominal value; fixed joints
   must lead or trail their chain and are factored out before the decomposition.
6. Mirroring (optional) swaps left and right and reflects y: ``P'_p = S P_mirror(p) D`` with
   ``S = D = diag(1, -1, 1)`` (the same as mirroring the joint positions).
7. Calibration (`Calibration`): heading is normalised by the Skeleton already (and relative
   orientations do not depend on it); each foot's pitch when flat on the floor (toe joints sit below the
   ankle on real data) is estimated and removed, so a flat human foot maps to a flat robot foot;
   ``stature_scale`` (robot / human stature) and ``leg_scale`` (robot / human leg length) are reported,
   and ``leg_scale`` scales the human pelvis trajectory into ``RetargetResult.p_world_pelvis``, a first
   guess for root / CoG-height quantities (the balance controller decides the real base motion).
8. A causal per-joint filter: the one-euro filter (Casiez et al. 2012; speed from raw samples as in
   the reference C++ implementation), a first-order low-pass, or none.  Both are linear recursions with
   time-varying gains, evaluated over a whole clip with a parallel prefix scan (no per-frame Python
   loop) and sample by sample by `Retargeter.step` for live input, with the same result.  Filtered
   values are convex combinations of limited ones, so they stay within the limits.

What positions cannot tell (see the configs' ``fixed`` lists): the twist of a foot about its
heel-to-toe axis, of a hand about the forearm, head yaw; the twist of an upper arm / thigh when the
elbow / knee is nearly straight (the Skeleton then takes it from the torso / pelvis); and a limb bend
turned more than 90 degrees away from the Skeleton's reference direction reads as the mirror-image
bend (the Skeleton folds hyper-extensions onto flexion).

Throughput (benchmarks/retarget.py, one core): about 50,000 frames/s for G1 on the shared clips;
`step` takes about 0.1 ms per frame (a scalar path; `benchmarks/live_frame.py`).

Angles are in (-pi, pi] (no 2 pi alternatives are tried).  Units: rad, s, m.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from wbc.choices import FILTERS
from wbc.errors import ConfigError, RetargetError
from wbc.mocap.resample import resample, resample_labels
from wbc.mocap.skeleton import JOINTS, PARTS, Skeleton, part_orientations

if TYPE_CHECKING:
    from wbc.mocap.support import SupportPhases
    from wbc.model import RobotModel

log = logging.getLogger(__name__)

FILTER_PARAMS: dict[str, dict[str, float]] = {
    "one_euro": {"min_cutoff": 1.0, "beta": 0.5, "d_cutoff": 1.0},
    "lowpass": {"cutoff": 4.0},
    "none": {},
}
SINGULAR_DEG = 15.0
BRANCH_HYSTERESIS = 0.05  # [rad] pose-error advantage needed to switch Euler branch
_AXES = {"x": 0, "y": 1, "z": 2}
_JOINT_AXIS = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}
_MIRROR = np.diag([1.0, -1.0, 1.0])
_EYE = np.eye(3)

#: For each canonical joint: (the joint its bone starts from, the part whose rotation carries the bone).
BONES: dict[str, tuple[str, str]] = {
    "spine": ("pelvis", "pelvis"),
    "neck": ("spine", "torso"),
    "head": ("neck", "head"),
    "left_hip": ("pelvis", "pelvis"),
    "right_hip": ("pelvis", "pelvis"),
    "left_shoulder": ("neck", "torso"),
    "right_shoulder": ("neck", "torso"),
}
for _s in ("left", "right"):
    BONES.update(
        {
            f"{_s}_elbow": (f"{_s}_shoulder", f"{_s}_upper_arm"),
            f"{_s}_wrist": (f"{_s}_elbow", f"{_s}_lower_arm"),
            f"{_s}_hand": (f"{_s}_wrist", f"{_s}_hand"),
            f"{_s}_knee": (f"{_s}_hip", f"{_s}_upper_leg"),
            f"{_s}_ankle": (f"{_s}_knee", f"{_s}_lower_leg"),
            f"{_s}_toe": (f"{_s}_ankle", f"{_s}_foot"),
        }
    )
#: The part each part hangs from in the human skeleton (for parts no chain drives).
PART_PARENT: dict[str, str] = {"torso": "pelvis", "head": "torso"}
for _s in ("left", "right"):
    PART_PARENT.update(
        {
            f"{_s}_upper_arm": "torso",
            f"{_s}_lower_arm": f"{_s}_upper_arm",
            f"{_s}_hand": f"{_s}_lower_arm",
            f"{_s}_upper_leg": "pelvis",
            f"{_s}_lower_leg": f"{_s}_upper_leg",
            f"{_s}_foot": f"{_s}_lower_leg",
        }
    )


def _mirror_name(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


_MIRROR_PERM = np.array([PARTS.index(_mirror_name(p)) for p in PARTS])


# --------------------------------------------------------------------------- batched rotation maths
def _skew(a: np.ndarray) -> np.ndarray:
    """Skew matrices (..., 3, 3) of vectors (..., 3)."""
    z = np.zeros(a.shape[:-1])
    x, y, w = a[..., 0], a[..., 1], a[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _rot(axis: np.ndarray, angle: np.ndarray, kk: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Rodrigues: rotations (..., 3, 3) about unit axes (C, 3) (or (3,)) by angles (..., C) [rad];
    `kk` = (K, K²) of the axes, precomputed (see `_skews`)."""
    k, k2 = _skews(axis) if kk is None else kk
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    out = k2 * (1.0 - c)
    out += s * k
    out += _EYE
    return out


def _skews(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = _skew(axis)
    return k, k @ k


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products of (..., 3) arrays (broadcast), lighter than numpy.cross on small arrays."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def _twist(m: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Angle (...,) of rotations m (..., 3, 3) about unit axes a (..., 3): exact for pure rotations."""
    sin2 = (
        (m[..., 2, 1] - m[..., 1, 2]) * a[..., 0]
        + (m[..., 0, 2] - m[..., 2, 0]) * a[..., 1]
        + (m[..., 1, 0] - m[..., 0, 1]) * a[..., 2]
    )
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    ama = np.einsum("...i,...ij,...j->...", a, m, a)
    return np.arctan2(sin2, tr - ama)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _angle_about(a: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle (...,) of the rotation about unit axes a (..., 3) that takes u (..., 3) closest to v (...,3)."""
    au = np.sum(a * u, -1)
    av = np.sum(a * v, -1)
    return np.arctan2(np.sum(_cross(a, u) * v, -1), np.sum(u * v, -1) - au * av)


def _euler3(
    m: np.ndarray,
    a1: np.ndarray,
    a2: np.ndarray,
    a3: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    s0: float,
    kk: tuple[tuple[np.ndarray, np.ndarray], ...] | None = None,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Generalised (Davenport) Euler angles: m (N, C, 3, 3) = Rot(a1, θ1) Rot(a2, θ2) Rot(a3, θ3).

    Axes (C, 3) unit with a1 ⊥ a2 ⊥ a3; limits lo, hi (C, 3) [rad].  For each of the two solutions
    (the principal one, θ2 = 0 at m = I, first) returns (exact angles, limited angles, clamped flags),
    each (N, C, 3).  Within `s0` (sine of the angle) of the singularity θ1 is eased towards 0.  The
    limited angles clamp θ1, then re-solve θ2 given θ1 (the rotation about a2 that brings a3 closest
    to where m puts it) and clamp it, then take θ3 from the remaining rotation and clamp it: equal to
    the exact angles when those are within the limits, continuous otherwise.  `kk`: the axes' (K, K²).
    """
    k1, k2, _ = kk if kk is not None else (_skews(a1), _skews(a2), _skews(a3))
    a23 = np.cross(a2, a3)
    c = np.sum(a1 * a2, -1) * np.sum(a2 * a3, -1)
    big_a = np.sum(a1 * a3, -1) - c
    big_b = np.sum(a1 * a23, -1)
    rho = np.hypot(big_a, big_b)
    phi = np.arctan2(big_b, big_a)
    x = np.einsum("ci,ncij,cj->nc", a1, m, a3)
    delta = np.arccos(np.clip((x - c) / rho, -1.0, 1.0))
    sgn = np.where(phi > 0.0, -1.0, 1.0)  # principal branch: θ2 = 0 at m = I
    w = np.einsum("ncij,cj->nci", m, a3)  # where m puts a3
    d23 = np.sum(a2 * a3, -1)[:, None]
    a1b = np.broadcast_to(a1, w.shape)
    a2b = np.broadcast_to(a2, w.shape)
    a3b = np.broadcast_to(a3, w.shape)
    out = []
    for branch in (1.0, -1.0):
        th2 = _wrap(phi + branch * sgn * delta)
        c2, s2 = np.cos(th2)[..., None], np.sin(th2)[..., None]
        v = a3 * c2 + a23 * s2 + a2 * d23 * (1.0 - c2)  # Rot(a2, θ2) a3
        th1 = _angle_about(a1b, v, w)
        if s0 > 0:
            a1v = np.sum(a1 * v, -1)
            th1 = _smoothstep(np.sqrt(np.maximum(1.0 - a1v * a1v, 0.0)) / s0) * th1
        q = np.swapaxes(_rot(a2, th2, k2), -1, -2) @ np.swapaxes(_rot(a1, th1, k1), -1, -2) @ m
        exact = _wrap(np.stack([th1, th2, _twist(q, a3b)], axis=-1))
        # limited: clamp θ1, re-solve and clamp θ2, then θ3
        l1 = np.clip(exact[..., 0], lo[:, 0], hi[:, 0])
        r1t = np.swapaxes(_rot(a1, l1, k1), -1, -2)
        t2 = np.where(
            l1 == exact[..., 0], exact[..., 1], _angle_about(a2b, a3b, np.einsum("ncij,ncj->nci", r1t, w))
        )
        l2 = np.clip(t2, lo[:, 1], hi[:, 1])
        q = np.swapaxes(_rot(a2, l2, k2), -1, -2) @ r1t @ m
        t3 = _twist(q, a3b)
        l3 = np.clip(t3, lo[:, 2], hi[:, 2])
        flags = np.stack([l1 != exact[..., 0], l2 != t2, l3 != t3], axis=-1)
        out.append((exact, np.stack([l1, l2, l3], axis=-1), flags))
    return out


def _pose_error(
    th: np.ndarray,
    m: np.ndarray,
    a1: np.ndarray,
    a2: np.ndarray,
    a3: np.ndarray,
    kk: tuple[tuple[np.ndarray, np.ndarray], ...] | None = None,
) -> np.ndarray:
    """Geodesic angle (N, C) [rad] between Rot(a1, θ1) Rot(a2, θ2) Rot(a3, θ3) and m (N, C, 3, 3)."""
    k1, k2, k3 = kk if kk is not None else (_skews(a1), _skews(a2), _skews(a3))
    r = _rot(a1, th[..., 0], k1) @ _rot(a2, th[..., 1], k2) @ _rot(a3, th[..., 2], k3)
    tr = np.einsum("ncij,ncij->nc", r, m)  # trace(rᵀ m)
    return np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))


def _schmitt(choice: np.ndarray, undecided: np.ndarray, init: np.ndarray) -> np.ndarray:
    """Hysteresis along axis 0: the last decided `choice` (N, C) holds through `undecided` samples;
    before the first decision per column, `init` (C,).  Same as the sample-by-sample rule."""
    n = choice.shape[0]
    idx = np.where(undecided, -1, np.arange(n)[:, None])
    last = np.maximum.accumulate(idx, axis=0)
    picked = np.take_along_axis(choice, np.maximum(last, 0), axis=0)
    return np.where(last >= 0, picked, init[None, :])


# --------------------------------------------------------------------------- one frame, scalar (live)
# `Retargeter.step` decomposes one frame with `math` on floats (3x3 matrices as row-major 9-tuples): numpy
# costs about a microsecond per call on tiny arrays, which made one live frame take ~0.7 ms.  The functions
# mirror `_rot`, `_twist`, `_angle_about` and `_euler3` above; a test checks `step` against the batch.
M9 = tuple[float, float, float, float, float, float, float, float, float]


def _mm9(a: M9, b: M9) -> M9:
    """a @ b."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (
        a0 * b0 + a1 * b3 + a2 * b6,
        a0 * b1 + a1 * b4 + a2 * b7,
        a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6,
        a3 * b1 + a4 * b4 + a5 * b7,
        a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6,
        a6 * b1 + a7 * b4 + a8 * b7,
        a6 * b2 + a7 * b5 + a8 * b8,
    )


def _rot9t(k: M9, k2: M9, angle: float) -> M9:
    """Rot(a, angle)ᵀ (`_rot` transposed) from the axis' skew matrix K and K² (diagonal of K is 0)."""
    c, s = math.cos(angle), math.sin(angle)
    d = 1.0 - c
    return (
        k2[0] * d + 1.0,
        k2[3] * d + s * k[3],
        k2[6] * d + s * k[6],
        k2[1] * d + s * k[1],
        k2[4] * d + 1.0,
        k2[7] * d + s * k[7],
        k2[2] * d + s * k[2],
        k2[5] * d + s * k[5],
        k2[8] * d + 1.0,
    )


def _twist_parts(m: M9, a: tuple[float, float, float]) -> tuple[float, float, float]:
    """(<K(a), m>, trace m, aᵀ m a) of a 3x3 matrix m and a unit axis a (what `_twist` combines)."""
    m0, m1, m2, m3, m4, m5, m6, m7, m8 = m
    a0, a1, a2 = a
    sk = (m7 - m5) * a0 + (m2 - m6) * a1 + (m3 - m1) * a2
    ama = (
        a0 * (m0 * a0 + m1 * a1 + m2 * a2)
        + a1 * (m3 * a0 + m4 * a1 + m5 * a2)
        + a2 * (m6 * a0 + m7 * a1 + m8 * a2)
    )
    return sk, m0 + m4 + m8, ama


def _twist9(m: M9, a: tuple[float, float, float]) -> float:
    """`_twist` of one rotation m about the unit axis a."""
    sk, tr, ama = _twist_parts(m, a)
    return math.atan2(sk, tr - ama)


def _clip1(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


@dataclass(frozen=True)
class _Euler1:
    """The constants of one Euler chain for `_euler3_one` (the same numbers `_euler3` computes)."""

    a1: tuple[float, float, float]
    a2: tuple[float, float, float]
    a3: tuple[float, float, float]
    a23: tuple[float, float, float]
    a2d23: tuple[float, float, float]  # a2 (a2 · a3)
    k1: M9
    k1k1: M9
    k2: M9
    k2k2: M9
    c: float
    rho: float
    phi: float
    sgn: float
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


def _euler1_constants(
    g: Mapping[str, np.ndarray], kk: tuple[tuple[np.ndarray, np.ndarray], ...]
) -> list[_Euler1]:
    """Per-chain constants of an Euler group (arrays (C, ...)), computed as `_euler3` computes them."""
    a1, a2, a3 = g["a1"], g["a2"], g["a3"]
    a23 = np.cross(a2, a3)
    c = np.sum(a1 * a2, -1) * np.sum(a2 * a3, -1)
    big_a = np.sum(a1 * a3, -1) - c
    big_b = np.sum(a1 * a23, -1)
    rho = np.hypot(big_a, big_b)
    phi = np.arctan2(big_b, big_a)
    sgn = np.where(phi > 0.0, -1.0, 1.0)
    d23 = np.sum(a2 * a3, -1)[:, None]
    a2d23 = a2 * d23

    def v3(x: np.ndarray) -> tuple[float, float, float]:
        return (float(x[0]), float(x[1]), float(x[2]))

    def m9(x: np.ndarray) -> M9:
        return tuple(float(v) for v in x.reshape(9))  # type: ignore[return-value]

    (k1, k1k1), (k2, k2k2), _ = kk
    return [
        _Euler1(
            v3(a1[i]),
            v3(a2[i]),
            v3(a3[i]),
            v3(a23[i]),
            v3(a2d23[i]),
            m9(k1[i]),
            m9(k1k1[i]),
            m9(k2[i]),
            m9(k2k2[i]),
            float(c[i]),
            float(rho[i]),
            float(phi[i]),
            float(sgn[i]),
            v3(g["lo"][i]),
            v3(g["hi"][i]),
        )
        for i in range(a1.shape[0])
    ]


def _euler3_one(
    m: M9, e: _Euler1, s0: float
) -> list[tuple[tuple[float, float, float], tuple[float, float, float], tuple[bool, bool, bool], float]]:
    """`_euler3` and `_pose_error` for one rotation m: for each of the two solutions (principal first),
    (exact angles, limited angles, clamped flags, geodesic error of the limited angles [rad]).

    Written out on floats (the hot loop of `Retargeter.step`).  With q = Rot(a2, θ2)ᵀ Rot(a1, θ1)ᵀ m and
    Rot(a, θ) = cos θ I + sin θ K + (1 - cos θ) a aᵀ: a3ᵀ q a3 = (Rot(a1, θ1) v) · w with v = Rot(a2, θ2) a3
    and w = m a3 (scalars already at hand), and the pose error's trace((R1 R2 R3)ᵀ m) = <R3, q> =
    cos θ3 tr q + sin θ3 <K3, q> + (1 - cos θ3) a3ᵀ q a3.  When no angle is clamped the limited angles
    reuse the exact ones' q.  All equal the batched values to rounding.
    """
    cos, sin, atan2, pi, tau = math.cos, math.sin, math.atan2, math.pi, 2.0 * math.pi
    a1x, a1y, a1z = e.a1
    a3x, a3y, a3z = e.a3
    bx, by, bz = e.a23
    cx, cy, cz = e.a2d23
    p0, p1, p2, p3, p4, p5, p6, p7, p8 = e.k1k1
    _, k1, k2, k3, _, k5, k6, k7, _ = e.k1
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = e.k2k2
    _, j1, j2, j3, _, j5, j6, j7, _ = e.k2
    lo1, lo2, lo3 = e.lo
    hi1, hi2, hi3 = e.hi
    m0, m1, m2, m3, m4, m5, m6, m7, m8 = m
    w0 = m0 * a3x + m1 * a3y + m2 * a3z  # where m puts a3
    w1 = m3 * a3x + m4 * a3y + m5 * a3z
    w2 = m6 * a3x + m7 * a3y + m8 * a3z
    a1w = a1x * w0 + a1y * w1 + a1z * w2
    x = (a1w - e.c) / e.rho
    delta = math.acos(-1.0 if x < -1.0 else 1.0 if x > 1.0 else x)
    out = []
    for branch in (1.0, -1.0):
        th2 = pi - (pi - (e.phi + branch * e.sgn * delta)) % tau
        c2, s2 = cos(th2), sin(th2)
        d2 = 1.0 - c2
        v0 = a3x * c2 + bx * s2 + cx * d2  # v = Rot(a2, θ2) a3
        v1 = a3y * c2 + by * s2 + cy * d2
        v2 = a3z * c2 + bz * s2 + cz * d2
        a1v = a1x * v0 + a1y * v1 + a1z * v2
        num = (a1y * v2 - a1z * v1) * w0 + (a1z * v0 - a1x * v2) * w1 + (a1x * v1 - a1y * v0) * w2
        vw = v0 * w0 + v1 * w1 + v2 * w2
        th1 = atan2(num, vw - a1v * a1w)
        if s0 > 0:
            x = math.sqrt(max(1.0 - a1v * a1v, 0.0)) / s0
            x = 0.0 if x < 0.0 else 1.0 if x > 1.0 else x
            th1 = x * x * (3.0 - 2.0 * x) * th1
        c1, s1 = cos(th1), sin(th1)
        d1 = 1.0 - c1
        # u = Rot(a1, θ1)ᵀ, t = Rot(a2, θ2)ᵀ, q = t u m
        u0, u1, u2 = p0 * d1 + 1.0, p3 * d1 + s1 * k3, p6 * d1 + s1 * k6
        u3, u4, u5 = p1 * d1 + s1 * k1, p4 * d1 + 1.0, p7 * d1 + s1 * k7
        u6, u7, u8 = p2 * d1 + s1 * k2, p5 * d1 + s1 * k5, p8 * d1 + 1.0
        t0, t1, t2 = r0 * d2 + 1.0, r3 * d2 + s2 * j3, r6 * d2 + s2 * j6
        t3, t4, t5 = r1 * d2 + s2 * j1, r4 * d2 + 1.0, r7 * d2 + s2 * j7
        t6, t7, t8 = r2 * d2 + s2 * j2, r5 * d2 + s2 * j5, r8 * d2 + 1.0
        n0, n1, n2 = t0 * u0 + t1 * u3 + t2 * u6, t0 * u1 + t1 * u4 + t2 * u7, t0 * u2 + t1 * u5 + t2 * u8
        n3, n4, n5 = t3 * u0 + t4 * u3 + t5 * u6, t3 * u1 + t4 * u4 + t5 * u7, t3 * u2 + t4 * u5 + t5 * u8
        n6, n7, n8 = t6 * u0 + t7 * u3 + t8 * u6, t6 * u1 + t7 * u4 + t8 * u7, t6 * u2 + t7 * u5 + t8 * u8
        q1 = n0 * m1 + n1 * m4 + n2 * m7
        q2 = n0 * m2 + n1 * m5 + n2 * m8
        q3 = n3 * m0 + n4 * m3 + n5 * m6
        q5 = n3 * m2 + n4 * m5 + n5 * m8
        q6 = n6 * m0 + n7 * m3 + n8 * m6
        q7 = n6 * m1 + n7 * m4 + n8 * m7
        tr = (n0 * m0 + n1 * m3 + n2 * m6) + (n3 * m1 + n4 * m4 + n5 * m7) + (n6 * m2 + n7 * m5 + n8 * m8)
        sk = (q7 - q5) * a3x + (q2 - q6) * a3y + (q3 - q1) * a3z  # <K3, q>
        ama = c1 * vw + s1 * num + d1 * a1v * a1w  # a3ᵀ q a3
        t3_ = atan2(sk, tr - ama)
        e1, e2, e3 = pi - (pi - th1) % tau, pi - (pi - th2) % tau, pi - (pi - t3_) % tau
        # limited: clamp θ1, re-solve and clamp θ2, then θ3
        l1 = lo1 if e1 < lo1 else hi1 if e1 > hi1 else e1
        t2_ = e2 if l1 == e1 else _angle_about_one(e, _rot9t(e.k1, e.k1k1, l1), w0, w1, w2)
        l2 = lo2 if t2_ < lo2 else hi2 if t2_ > hi2 else t2_
        if l1 != e1 or l2 != e2:
            q = _mm9(_mm9(_rot9t(e.k2, e.k2k2, l2), _rot9t(e.k1, e.k1k1, l1)), m)
            sk, tr, ama = _twist_parts(q, e.a3)
            t3_ = atan2(sk, tr - ama)
        l3 = lo3 if t3_ < lo3 else hi3 if t3_ > hi3 else t3_
        c3 = cos(l3)
        x = 0.5 * (c3 * tr + sin(l3) * sk + (1.0 - c3) * ama - 1.0)
        err = math.acos(-1.0 if x < -1.0 else 1.0 if x > 1.0 else x)
        out.append(((e1, e2, e3), (l1, l2, l3), (l1 != e1, l2 != t2_, l3 != t3_), err))
    return out


def _angle_about_one(e: _Euler1, r1t: M9, w0: float, w1: float, w2: float) -> float:
    """`_angle_about(a2, a3, r1t w)`: the angle about a2 that takes a3 closest to r1t w."""
    u0 = r1t[0] * w0 + r1t[1] * w1 + r1t[2] * w2
    u1 = r1t[3] * w0 + r1t[4] * w1 + r1t[5] * w2
    u2 = r1t[6] * w0 + r1t[7] * w1 + r1t[8] * w2
    b0, b1, b2 = e.a2
    a0, a1, a2 = e.a3
    au = b0 * a0 + b1 * a1 + b2 * a2
    av = b0 * u0 + b1 * u1 + b2 * u2
    cr = (b1 * a2 - b2 * a1) * u0 + (b2 * a0 - b0 * a2) * u1 + (b0 * a1 - b1 * a0) * u2
    return math.atan2(cr, a0 * u0 + a1 * u1 + a2 * u2 - au * av)


# --------------------------------------------------------------------------- causal filters
def _affine_scan(a: np.ndarray, b: np.ndarray, y0: np.ndarray) -> np.ndarray:
    """y_t = a_t y_{t-1} + b_t for t = 0..T-1 with y_{-1} = y0; a, b (T, n); log2(T) vectorised passes."""
    a = a.copy()
    b = b.copy()
    k = 1
    n = a.shape[0]
    while k < n:
        b[k:] = a[k:] * b[:-k] + b[k:]
        a[k:] = a[k:] * a[:-k]
        k *= 2
    return a * y0 + b


def _alpha(dt: np.ndarray, cutoff: np.ndarray | float) -> np.ndarray:
    """Exponential-smoothing gain of a first-order low-pass with cut-off [Hz] over steps dt [s]."""
    r = 2.0 * np.pi * np.asarray(cutoff) * dt
    return r / (r + 1.0)


@dataclass
class FilterState:
    """State of the causal filter after the last sample: time [s], raw and filtered angles and the
    filtered speed (n,) [rad, rad/s]; `t` is None before the first sample."""

    t: float | None = None
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    dy: np.ndarray | None = None


@dataclass
class LiveState:
    """Everything a causal run carries from one frame to the next: the filter state and the Euler
    branch (0 principal, 1 other) chosen per chain of two or three free joints (None before the first
    frame)."""

    filter: FilterState = field(default_factory=FilterState)
    branch: np.ndarray | None = None


def _run_filter(
    kind: str, params: Mapping[str, float], t: np.ndarray, x: np.ndarray, state: FilterState
) -> tuple[np.ndarray, FilterState]:
    """Filter samples x (T, n) at times t (T,) continuing from `state`; returns (y (T, n), new state)."""
    if kind == "none" or x.shape[0] == 0:
        last = (
            FilterState(float(t[-1]), x[-1].copy(), x[-1].copy(), np.zeros(x.shape[1])) if len(t) else state
        )
        return x.copy(), last
    n = x.shape[1]
    if state.t is None:
        t_prev = np.concatenate([[t[0]], t[:-1]])
        x_prev = np.concatenate([x[:1], x[:-1]], axis=0)
        fresh = True
    else:
        t_prev = np.concatenate([[state.t], t[:-1]])
        x_prev = np.concatenate([state.x[None], x[:-1]], axis=0)  # type: ignore[index]
        fresh = False
    dt = (t - t_prev)[:, None]
    y0 = np.zeros(n) if fresh else np.asarray(state.y)
    if kind == "lowpass":
        gain = np.broadcast_to(_alpha(dt, params["cutoff"]), x.shape).copy()
        dy_last = np.zeros(n) if fresh else np.asarray(state.dy)
    else:  # one_euro
        safe_dt = np.where(dt > 0, dt, 1.0)
        dx = np.where(dt > 0, (x - x_prev) / safe_dt, 0.0)
        a_d = np.broadcast_to(_alpha(dt, params["d_cutoff"]), x.shape).copy()
        if fresh:
            a_d[0] = 1.0  # the speed estimate starts at the first difference (0)
        dy = _affine_scan(1.0 - a_d, a_d * dx, np.zeros(n) if fresh else np.asarray(state.dy))
        cutoff = params["min_cutoff"] + params["beta"] * np.abs(dy)
        gain = _alpha(dt, cutoff)
        dy_last = dy[-1]
    if fresh:
        gain[0] = 1.0  # the output starts at the first sample
    y = _affine_scan(1.0 - gain, gain * x, y0)
    return y, FilterState(float(t[-1]), x[-1].copy(), y[-1].copy(), np.array(dy_last, dtype=float))


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class Chain:
    """One chain of successive robot joints reproducing the child part's orientation relative to the parent.

    `joints` (k,) robot joint names in kinematic order; `free` (k,) bool (False = fixed at nominal);
    `axes_world` (k, 3) unit joint axes at the robot's zero pose, world frame; `index` (k,) joint indices.
    """

    name: str
    parent: str
    child: str
    joints: tuple[str, ...]
    free: tuple[bool, ...]
    axes_world: np.ndarray
    index: np.ndarray

    @property
    def free_joints(self) -> tuple[str, ...]:
        return tuple(j for j, f in zip(self.joints, self.free, strict=True) if f)


def _err(source: Path, msg: str) -> ConfigError:
    return ConfigError(f"{source}: [retarget] {msg}")


def _as_str_list(value: Any, source: Path, where: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise _err(source, f"{where} must be a list of names, got {value!r}")
    return list(value)


# --------------------------------------------------------------------------- results
@dataclass
class Calibration:
    """Per-subject calibration (see the module doc, step 7).

    foot_pitch: (2,) [rad] left, right: pitch of the heel-to-toe axis below horizontal when the foot is
        flat on the floor (removed from the foot part frames).
    stature_scale: robot stature / human stature (both as `Skeleton.stature` measures them).
    leg_scale: robot leg length / human leg length (thigh + shank + ankle height) [m/m].
    """

    foot_pitch: np.ndarray = field(default_factory=lambda: np.zeros(2))
    stature_scale: float = 1.0
    leg_scale: float = 1.0
    human_stature: float = float("nan")
    robot_stature: float = float("nan")

    def as_dict(self) -> dict[str, Any]:
        return {
            "foot_pitch_rad": [float(v) for v in self.foot_pitch],
            "stature_scale": self.stature_scale,
            "leg_scale": self.leg_scale,
            "human_stature_m": self.human_stature,
            "robot_stature_m": self.robot_stature,
        }


@dataclass
class RetargetResult:
    """θ_K at the mocap sample times.

    times: (T,) [s] the source clock.  theta: (T, nj) [rad] in the robot's joint order, within limits,
    filtered.  theta_raw: (T, nj) [rad] clamped, before the filter.  observed_mask: (nj,) bool, True
    for joints the source drives (the others hold their nominal value).  clamped_counts: {joint: number
    of samples clamped to a limit} for every joint.  p_world_pelvis: (T, 3) [m] the human pelvis
    scaled by `calibration.leg_scale` (None without positions).  valid: (T,) bool from the Skeleton.
    """

    times: np.ndarray
    theta: np.ndarray
    theta_raw: np.ndarray
    joint_names: tuple[str, ...]
    observed_mask: np.ndarray
    clamped_counts: dict[str, int]
    calibration: Calibration
    source: str = ""
    robot: str = ""
    mirrored: bool = False
    p_world_pelvis: np.ndarray | None = None
    valid: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(self.times.shape[0])


# --------------------------------------------------------------------------- the retargeter
class Retargeter:
    """Human part orientations -> robot joint angles for one robot (see the module doc).

    Args:
        robot: the robot model (its config must have a ``[retarget]`` section) or a robot name/path.
        mirror: swap left and right and reflect (a mirrored display).
        filter: "one_euro", "lowpass" or "none"; default the config's ``[retarget.filter] kind``
            (one_euro if absent).
        filter_params: overrides of the filter's parameters (one_euro: min_cutoff [Hz], beta
            [Hz/(rad/s)], d_cutoff [Hz]; lowpass: cutoff [Hz]).
        clamp: clamp to the joint limits (default True).
        calibration: used by `step` and by `retarget` when it is not given one (default: estimated
            per clip by `retarget`, neutral for `step`).
        singular_deg: width [deg] of the zone around a chain's singularity where its first angle is
            eased towards 0 (default the config's ``singular_deg`` or 15).

    Attributes: `chains`, `joint_names`, `observed_mask` (nj,), `nominal` (nj,), `zero_points`
    {joint: (3,)} and `zero_parts` (P, 3, 3) (the robot's points and part frames at its zero pose,
    world frame), `part_links` {part: pinocchio joint id of the link that carries it}.
    """

    def __init__(
        self,
        robot: RobotModel | str | Path,
        *,
        mirror: bool = False,
        filter: str | None = None,
        filter_params: Mapping[str, float] | None = None,
        clamp: bool = True,
        calibration: Calibration | None = None,
        singular_deg: float | None = None,
    ) -> None:
        if not hasattr(robot, "model"):
            from wbc.model import RobotModel as _RobotModel

            robot = _RobotModel(robot)  # type: ignore[arg-type]
        self.robot: RobotModel = robot  # type: ignore[assignment]
        cfg = self.robot.config
        self.source = Path(cfg.source)
        raw = cfg.raw.get("retarget")
        if not isinstance(raw, dict):
            raise ConfigError(
                f"{self.source}: no [retarget] section; add one with [[retarget.chains]] and "
                "[retarget.points] (see robots/g1.toml)"
            )
        self.mirror = bool(mirror)
        self.clamp = bool(clamp)
        self.joint_names: tuple[str, ...] = tuple(self.robot.joint_names)
        self.nominal = np.asarray(self.robot.q_nominal[7:], dtype=float).copy()
        self.lower = np.asarray(self.robot.q_lower, dtype=float)
        self.upper = np.asarray(self.robot.q_upper, dtype=float)
        self._setup_filter(raw, filter, filter_params)
        sdeg = raw.get("singular_deg", SINGULAR_DEG) if singular_deg is None else singular_deg
        if not (isinstance(sdeg, int | float) and 0.0 <= float(sdeg) < 90.0):
            raise _err(self.source, f"singular_deg must be a number of degrees in [0, 90), got {sdeg!r}")
        self.singular_deg = float(sdeg)
        self._s0 = float(np.sin(np.deg2rad(self.singular_deg)))
        self._build(raw)
        self.calibration = calibration
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _setup_filter(
        self, raw: dict[str, Any], kind: str | None, overrides: Mapping[str, float] | None
    ) -> None:
        table = raw.get("filter", {})
        if not isinstance(table, dict):
            raise _err(self.source, f"[retarget.filter] must be a table, got {table!r}")
        kind = str(table.get("kind", "one_euro")) if kind is None else str(kind)
        if kind not in FILTERS:
            raise ConfigError(f"unknown retarget filter {kind!r}; valid filters: {', '.join(FILTERS)}")
        params = dict(FILTER_PARAMS[kind])
        for key in params:
            if key in table:
                params[key] = float(table[key])
        for key, value in (overrides or {}).items():
            if key not in params:
                raise ConfigError(
                    f"unknown parameter {key!r} for the {kind!r} filter; valid: {sorted(params) or 'none'}"
                )
            params[key] = float(value)
        for key, value in params.items():
            if not (np.isfinite(value) and (value > 0 or (key == "beta" and value >= 0))):
                raise ConfigError(f"retarget filter parameter {key} must be positive, got {value}")
        self.filter = kind
        self.filter_params = params

    def _build(self, raw: dict[str, Any]) -> None:
        import pinocchio as pin

        model = self.robot.model
        src = self.source
        data = model.createData()
        pin.framesForwardKinematics(model, data, pin.neutral(model))
        jid = {model.names[i]: i for i in range(2, model.njoints)}

        def joint_id(name: str, where: str) -> int:
            if name not in jid:
                raise _err(
                    src, f"{where}: unknown joint {name!r}; joints of {self.robot.config.name}: {list(jid)}"
                )
            return jid[name]

        def axis_of(i: int, where: str) -> tuple[int, np.ndarray, np.ndarray]:
            short = model.joints[i].shortname()
            if short not in _JOINT_AXIS:
                raise _err(
                    src, f"{where}: joint {model.names[i]!r} is a {short}; only RX/RY/RZ are supported"
                )
            k = _JOINT_AXIS[short]
            return k, data.oMi[i].rotation[:, k].copy(), data.oMi[i].translation.copy()

        fixed_names = _as_str_list(raw.get("fixed", []), src, "fixed")
        for name in fixed_names:
            joint_id(name, "fixed")
        chains_raw = raw.get("chains")
        if not isinstance(chains_raw, list) or not chains_raw:
            raise _err(src, "needs at least one [[retarget.chains]] table")
        chains: list[Chain] = []
        used: dict[str, str] = {}
        part_links: dict[str, int] = {"pelvis": 1}
        for k, ch in enumerate(chains_raw):
            if not isinstance(ch, dict):
                raise _err(src, f"chains[{k}] must be a table")
            name = str(ch.get("name", f"chains[{k}]"))
            where = f"chain {name!r}"
            for key in ("parent", "child", "joints"):
                if key not in ch:
                    raise _err(src, f"{where}: missing key {key!r}")
            parent, child = str(ch["parent"]), str(ch["child"])
            for role, part in (("parent", parent), ("child", child)):
                if part not in PARTS:
                    raise _err(src, f"{where}: unknown {role} part {part!r}; valid parts: {list(PARTS)}")
            joints = _as_str_list(ch["joints"], src, f"{where} joints")
            if not joints:
                raise _err(src, f"{where}: joints is empty")
            ids = [joint_id(j, where) for j in joints]
            for a, b in zip(ids, ids[1:], strict=False):
                if model.parents[b] != a:
                    raise _err(
                        src,
                        f"{where}: joints must be successive in the model; the parent of "
                        f"{model.names[b]!r} is {model.names[model.parents[b]]!r}, not {model.names[a]!r}",
                    )
            axes_cfg = ch.get("axes")
            if axes_cfg is not None:
                axes_cfg = _as_str_list(axes_cfg, src, f"{where} axes")
                if len(axes_cfg) != len(joints):
                    raise _err(src, f"{where}: {len(axes_cfg)} axes for {len(joints)} joints")
            axes = []
            for n, (j, i) in enumerate(zip(joints, ids, strict=True)):
                if j in used:
                    raise _err(src, f"{where}: joint {j!r} is already in chain {used[j]!r}")
                used[j] = name
                kk, ax, _ = axis_of(i, where)
                if axes_cfg is not None:
                    letter = axes_cfg[n].lower()
                    if letter not in _AXES:
                        raise _err(src, f"{where}: axis {axes_cfg[n]!r} of {j!r} must be 'x', 'y' or 'z'")
                    if _AXES[letter] != kk:
                        raise _err(
                            src,
                            f"{where}: joint {j!r} turns about its {'xyz'[kk]} axis in the model "
                            f"({model.joints[i].shortname()}), but the config says {letter!r}",
                        )
                axes.append(ax)
            free = tuple(j not in fixed_names for j in joints)
            nfree = sum(free)
            if nfree == 0:
                raise _err(src, f"{where}: every joint is fixed; drop the chain instead")
            if nfree > 3:
                raise _err(src, f"{where}: {nfree} free joints; at most 3 per chain (split it)")
            first = free.index(True)
            last = len(free) - 1 - free[::-1].index(True)
            if not all(free[first : last + 1]):
                raise _err(
                    src, f"{where}: fixed joints must lead or trail the chain, not sit between free ones"
                )
            aw = np.array(axes)
            fa = aw[[i for i in range(len(free)) if free[i]]]
            for a, b in zip(fa, fa[1:], strict=False):
                if abs(float(a @ b)) > 1e-6:
                    raise _err(src, f"{where}: successive free joint axes must be perpendicular")
            for role, part, link in (("parent", parent, model.parents[ids[0]]), ("child", child, ids[-1])):
                if part in part_links and part_links[part] != link:
                    raise _err(
                        src,
                        f"{where}: part {part!r} is carried by link of {model.names[part_links[part]]!r} "
                        f"in another chain but by that of {model.names[link]!r} here ({role})",
                    )
                part_links[part] = link
            chains.append(
                Chain(name, parent, child, tuple(joints), free, aw, self.robot.indices(tuple(joints)))
            )
        for part in PARTS:  # parts no chain drives ride on their parent's link
            if part not in part_links:
                p = part
                while p not in part_links:
                    p = PART_PARENT[p]
                part_links[part] = part_links[p]
        self.chains = tuple(chains)
        self.part_links = part_links

        # robot points at the zero pose -> the robot's own part frames
        self.zero_points = self._zero_points(raw, data, joint_id, axis_of)
        zpos = np.stack([self.zero_points[j] for j in JOINTS])[None]
        self.zero_parts = part_orientations(zpos, JOINTS)[0]
        sole_z = min(float(data.oMf[f].translation[2]) for f in self.robot.sole_frame_id.values())
        zp = self.zero_points
        feet_z = min(zp[j][2] for j in ("left_ankle", "right_ankle", "left_toe", "right_toe"))
        self.robot_stature = float(zp["head"][2] - feet_z + 0.10)
        legs = [
            np.linalg.norm(zp[f"{s}_hip"] - zp[f"{s}_knee"])
            + np.linalg.norm(zp[f"{s}_knee"] - zp[f"{s}_ankle"])
            + zp[f"{s}_ankle"][2]
            - sole_z
            for s in ("left", "right")
        ]
        self.robot_leg_length = float(np.mean(legs))

        # per-chain constants: M_free = L · (P_Aᵀ P_B) · R, decomposed about the free axes
        pidx = {p: i for i, p in enumerate(PARTS)}
        observed = np.zeros(self.robot.nj, dtype=bool)
        groups: dict[str, dict[str, list[Any]]] = {"euler": {}, "twist": {}}
        for g in groups.values():
            for key in ("parent", "child", "left", "right", "a1", "a2", "a3", "lo", "hi", "out", "nout"):
                g[key] = []
        for ch in self.chains:
            free_i = [i for i, f in enumerate(ch.free) if f]
            lead = np.eye(3)
            for i in range(free_i[0]):
                lead = lead @ _rot(ch.axes_world[i], np.array(self.nominal[ch.index[i]]))
            trail = np.eye(3)
            for i in range(free_i[-1] + 1, len(ch.free)):
                trail = trail @ _rot(ch.axes_world[i], np.array(self.nominal[ch.index[i]]))
            left = lead.T @ self.zero_parts[pidx[ch.parent]]
            right = self.zero_parts[pidx[ch.child]].T @ trail.T
            idx = ch.index[free_i]
            observed[idx] = True
            fa = ch.axes_world[free_i]
            g = groups["twist" if len(free_i) == 1 else "euler"]
            g["parent"].append(pidx[ch.parent])
            g["child"].append(pidx[ch.child])
            g["left"].append(left)
            g["right"].append(right)
            lo = np.full(3, -np.inf)
            hi = np.full(3, np.inf)
            lo[: len(idx)] = self.lower[idx]
            hi[: len(idx)] = self.upper[idx]
            out = np.zeros(3, dtype=int)
            out[: len(idx)] = idx
            g["a1"].append(fa[0])
            g["a2"].append(fa[1] if len(fa) > 1 else fa[0])
            if len(fa) == 3:
                g["a3"].append(fa[2])
            elif len(fa) == 2:
                g["a3"].append(np.cross(fa[0], fa[1]) / np.linalg.norm(np.cross(fa[0], fa[1])))
            else:
                g["a3"].append(fa[0])
            g["lo"].append(lo)
            g["hi"].append(hi)
            g["out"].append(out)
            g["nout"].append(len(idx))
        self._groups = {
            k: {kk: np.array(vv) for kk, vv in g.items()} for k, g in groups.items() if g["parent"]
        }
        self.observed_mask = observed
        self._obs_idx = np.flatnonzero(observed)
        eg = self._groups.get("euler")
        self._skews = tuple(_skews(eg[k]) for k in ("a1", "a2", "a3")) if eg is not None else None
        self._setup_step()

    def _setup_step(self) -> None:
        """Constants of `step`'s one-frame path: every chain's (left, parent, child, right) stacked, Euler
        chains first, and the Euler / twist constants as Python floats."""
        groups = [self._groups[k] for k in ("euler", "twist") if k in self._groups]
        self._one_parent = np.concatenate([g["parent"] for g in groups])
        self._one_child = np.concatenate([g["child"] for g in groups])
        self._one_left = np.concatenate([g["left"] for g in groups])
        self._one_right = np.concatenate([g["right"] for g in groups])
        eg, tg = self._groups.get("euler"), self._groups.get("twist")
        self._one_euler = _euler1_constants(eg, self._skews) if eg is not None and self._skews else []
        self._one_euler_out = (
            [[int(c) for c in eg["out"][k][: eg["nout"][k]]] for k in range(len(eg["nout"]))]
            if eg is not None
            else []
        )
        self._one_twist = (
            [
                ((float(a[0]), float(a[1]), float(a[2])), int(c), float(self.lower[c]), float(self.upper[c]))
                for a, c in zip(tg["a1"], tg["out"][:, 0], strict=True)
            ]
            if tg is not None
            else []
        )
        self._one_obs = [int(i) for i in self._obs_idx]
        self._one_nominal = [float(v) for v in self.nominal]

    def _zero_points(
        self, raw: dict[str, Any], data: Any, joint_id: Any, axis_of: Any
    ) -> dict[str, np.ndarray]:
        """Robot points (3,) [m], world frame, at the zero pose for every canonical joint (config points)."""
        model = self.robot.model
        src = self.source
        spec = raw.get("points")
        if not isinstance(spec, dict):
            raise _err(src, "needs a [retarget.points] table with a robot point for every human joint")
        unknown = [k for k in spec if k not in JOINTS]
        if unknown:
            raise _err(src, f"points: unknown human joints {unknown}; valid: {list(JOINTS)}")
        missing = [j for j in JOINTS if j not in spec]
        if missing:
            raise _err(src, f"points: missing robot points for {missing}")
        out: dict[str, np.ndarray] = {}
        busy: set[str] = set()

        def frame_rot(name: str, where: str) -> tuple[np.ndarray, np.ndarray]:
            if not model.existFrame(name):
                raise _err(src, f"{where}: unknown frame {name!r} (a link or joint name of the URDF)")
            m = data.oMf[model.getFrameId(name)]
            return m.rotation.copy(), m.translation.copy()

        def resolve(name: str) -> np.ndarray:
            if name in out:
                return out[name]
            if name in busy:
                raise _err(src, f"points: {name!r} depends on itself")
            busy.add(name)
            s = spec[name]
            where = f"points.{name}"
            if not isinstance(s, dict):
                raise _err(src, f"{where} must be an inline table, got {s!r}")
            offset = np.asarray(s.get("offset", [0.0, 0.0, 0.0]), dtype=float)
            if offset.shape != (3,) or not np.all(np.isfinite(offset)):
                raise _err(src, f"{where}: offset must be 3 finite numbers [m], got {s.get('offset')!r}")
            if "centre" in s:
                names = _as_str_list(s["centre"], src, f"{where} centre")
                lines = [axis_of(joint_id(j, where), where)[1:] for j in names]
                a = np.zeros((3, 3))
                b = np.zeros(3)
                for d, p in lines:
                    proj = np.eye(3) - np.outer(d, d)
                    a += proj
                    b += proj @ p
                mean = np.mean([p for _, p in lines], axis=0)
                p = np.linalg.solve(a + 1e-9 * np.eye(3), b + 1e-9 * mean)
            elif "mid" in s:
                pair = _as_str_list(s["mid"], src, f"{where} mid")
                if len(pair) != 2 or any(q not in JOINTS for q in pair):
                    raise _err(src, f"{where}: mid must name two human joints, got {pair!r}")
                p = 0.5 * (resolve(pair[0]) + resolve(pair[1]))
            elif "frame" in s:
                rot, origin = frame_rot(str(s["frame"]), where)
                if "from" in s:
                    base = str(s["from"])
                    if base not in JOINTS:
                        raise _err(src, f"{where}: from must name a human joint, got {base!r}")
                    origin = resolve(base)
                p = origin + rot @ offset
            else:
                raise _err(src, f"{where}: give one of frame, centre or mid")
            if "hinge" in s:
                _, d, o = axis_of(joint_id(str(s["hinge"]), where), where)
                p = p - float((p - o) @ d) * d
            busy.discard(name)
            out[name] = np.asarray(p, dtype=float)
            return out[name]

        for j in JOINTS:
            resolve(j)
        return out

    # ------------------------------------------------------------------ calibration
    def neutral_calibration(self) -> Calibration:
        """No foot-pitch correction, unit scales (for live use before a calibration is known)."""
        return Calibration(robot_stature=self.robot_stature)

    def calibrate(self, skeleton: Skeleton) -> Calibration:
        """Estimate the calibration from a clip: flat-foot pitch per foot (median over the frames where
        the foot is within 3 cm of its lowest), stature and leg-length scales (module doc, step 6)."""
        pitch = np.zeros(2)
        names = skeleton.joint_names
        for k, side in enumerate(("left", "right")):
            if f"{side}_toe" not in names:
                continue
            ankle, toe = skeleton.joint(f"{side}_ankle"), skeleton.joint(f"{side}_toe")
            d = toe - ankle
            elev = np.arctan2(-d[:, 2], np.hypot(d[:, 0], d[:, 1]))
            low = np.minimum(ankle[:, 2], toe[:, 2])
            flat = low <= np.percentile(low, 5.0) + 0.03
            pitch[k] = float(np.clip(np.median(elev[flat]), -np.pi / 4, np.pi / 4))
        stature = skeleton.stature()

        def med(a: str, b: str) -> float:
            return float(np.median(np.linalg.norm(skeleton.joint(a) - skeleton.joint(b), axis=1)))

        ankle_h = max(
            0.0,
            float(
                np.percentile(
                    np.concatenate([skeleton.joint(f"{s}_ankle")[:, 2] for s in ("left", "right")]), 5
                )
            ),
        )
        leg = 0.5 * sum(
            med(f"{s}_hip", f"{s}_knee") + med(f"{s}_knee", f"{s}_ankle") for s in ("left", "right")
        )
        leg += ankle_h
        return Calibration(
            foot_pitch=pitch,
            stature_scale=float(self.robot_stature / stature) if stature > 0 else 1.0,
            leg_scale=float(self.robot_leg_length / leg) if leg > 0 else 1.0,
            human_stature=float(stature),
            robot_stature=self.robot_stature,
        )

    # ------------------------------------------------------------------ the per-frame maths (batched)
    @staticmethod
    def _foot_rotations(cal: Calibration) -> list[tuple[int, np.ndarray]]:
        """(part index, rotation (3, 3)) per foot that removes its flat-foot pitch; [] if none."""
        if not np.any(cal.foot_pitch != 0.0):
            return []
        return [
            (PARTS.index(f"{side}_foot"), _rot(np.array([0.0, 1.0, 0.0]), np.array(-cal.foot_pitch[k])))
            for k, side in enumerate(("left", "right"))
        ]

    def _prepare(
        self, parts: np.ndarray, cal: Calibration, feet: list[tuple[int, np.ndarray]] | None = None
    ) -> np.ndarray:
        """Calibrated (and mirrored) part frames (N, P, 3, 3); `feet`: `_foot_rotations(cal)` if known."""
        p = parts
        feet = self._foot_rotations(cal) if feet is None else feet
        if feet:
            p = p.copy()
            for i, rot in feet:
                p[:, i] = p[:, i] @ rot
        if self.mirror:
            p = _MIRROR @ p[:, _MIRROR_PERM] @ _MIRROR
        return p

    def _angles(
        self, parts: np.ndarray, branch: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Joint angles (N, nj) [rad] (limited if `clamp`, unfiltered) from prepared part frames (N, P, 3, 3).

        `branch` (C,) is the Euler branch per Euler chain after the previous frame (None at the start);
        returns (angles, clamped flags (N, nj), branch after the last frame).  Of a chain's two
        solutions the one whose limited angles reproduce the human rotation better is kept; a switch
        needs an advantage of `BRANCH_HYSTERESIS` rad (module doc, step 3).
        """
        n = parts.shape[0]
        theta = np.broadcast_to(self.nominal, (n, self.robot.nj)).copy()
        clamped = np.zeros((n, self.robot.nj), dtype=bool)
        new_branch = branch
        for kind, g in self._groups.items():
            pa = np.swapaxes(parts[:, g["parent"]], -1, -2)
            m = g["left"] @ pa @ parts[:, g["child"]] @ g["right"]
            if kind == "euler":
                a1, a2, a3 = g["a1"], g["a2"], g["a3"]
                kk = self._skews
                (ex_a, li_a, fl_a), (ex_b, li_b, fl_b) = _euler3(
                    m, a1, a2, a3, g["lo"], g["hi"], self._s0, kk
                )
                e_a = _pose_error(li_a, m, a1, a2, a3, kk)
                e_b = _pose_error(li_b, m, a1, a2, a3, kk)
                choice = (e_b < e_a).astype(np.int8)
                undecided = np.abs(e_b - e_a) <= BRANCH_HYSTERESIS
                init = choice[0] if branch is None else branch
                pick = _schmitt(choice, undecided, init)[..., None] == 1
                new_branch = pick[-1, :, 0].astype(np.int8)
                th = np.where(pick, li_b, li_a) if self.clamp else np.where(pick, ex_b, ex_a)
                fl = np.where(pick, fl_b, fl_a)
                for k in range(len(g["nout"])):
                    cols = g["out"][k][: g["nout"][k]]
                    theta[:, cols] = th[:, k, : g["nout"][k]]
                    clamped[:, cols] = fl[:, k, : g["nout"][k]]
            else:
                th1 = _twist(m, np.broadcast_to(g["a1"], m.shape[:-1]))
                cols = g["out"][:, 0]
                lim = np.clip(th1, self.lower[cols], self.upper[cols])
                clamped[:, cols] = lim != th1
                theta[:, cols] = lim if self.clamp else th1
        return theta, clamped, new_branch

    def _check(self, times: np.ndarray, parts: np.ndarray, source: str) -> None:
        if parts.ndim != 4 or parts.shape[1:] != (len(PARTS), 3, 3):
            raise RetargetError(
                f"{source}: part orientations must be (T, {len(PARTS)}, 3, 3) in wbc.mocap.PARTS order, "
                f"got {parts.shape}"
            )
        if times.shape != (parts.shape[0],):
            raise RetargetError(f"{source}: times must be ({parts.shape[0]},), got {times.shape}")
        finite = np.isfinite(parts).all(axis=(2, 3))
        if not finite.all():
            k, j = np.argwhere(~finite)[0]
            bad = [PARTS[i] for i in np.flatnonzero(~finite[k])]
            raise RetargetError(
                f"{source}: frame {k} (t = {times[k]:.4f} s): non-finite orientation of part(s) {bad}; "
                "fill or drop the frame before retargeting"
            )
        if not np.all(np.isfinite(times)) or (times.size > 1 and not np.all(np.diff(times) > 0)):
            raise RetargetError(f"{source}: times must be finite and strictly increasing")

    # ------------------------------------------------------------------ public API
    def retarget(
        self,
        skeleton: Skeleton,
        *,
        calibration: Calibration | None = None,
        progress: bool = False,
        chunk_frames: int = 8192,
    ) -> RetargetResult:
        """θ_K (T, nj) for every frame of a Skeleton (batched; see the module doc).

        `calibration`: default the one given at construction, else estimated from this clip.
        `progress`: show a tqdm bar over chunks of `chunk_frames` frames (long clips only).
        """
        cal = calibration or self.calibration or self.calibrate(skeleton)
        parts = skeleton.part_orientations
        if parts is None:  # pragma: no cover - Skeleton always computes them
            raise RetargetError(f"{skeleton.source}: the skeleton has no part orientations")
        result = self.retarget_orientations(
            skeleton.times,
            parts,
            calibration=cal,
            source=skeleton.source,
            progress=progress,
            chunk_frames=chunk_frames,
        )
        pelvis = skeleton.joint("pelvis") * cal.leg_scale
        if self.mirror:
            pelvis = pelvis * np.array([1.0, -1.0, 1.0])
        result.p_world_pelvis = pelvis
        result.valid = None if skeleton.valid is None else skeleton.valid.copy()
        return result

    def retarget_orientations(
        self,
        times: np.ndarray,
        part_orientations: np.ndarray,
        *,
        calibration: Calibration | None = None,
        source: str = "<orientations>",
        progress: bool = False,
        chunk_frames: int = 8192,
    ) -> RetargetResult:
        """θ_K from part frames (T, P, 3, 3) (wbc.mocap.PARTS order, world from part) at times (T,) [s]."""
        t = np.asarray(times, dtype=float).reshape(-1)
        parts = np.asarray(part_orientations, dtype=float)
        self._check(t, parts, source)
        cal = calibration or self.calibration or self.neutral_calibration()
        n = t.size
        chunk = max(int(chunk_frames), 1)
        starts = list(range(0, n, chunk))
        bar = None
        if progress and len(starts) > 1:
            from tqdm import tqdm

            bar = tqdm(total=n, desc=f"retarget {Path(source).name}", unit="frame", leave=False)
        raw = np.empty((n, self.robot.nj))
        out = np.empty((n, self.robot.nj))
        counts = np.zeros(self.robot.nj, dtype=int)
        state = LiveState()
        for s in starts:
            e = min(s + chunk, n)
            state = self._run(t[s:e], parts[s:e], cal, state, raw[s:e], out[s:e], counts)
            if bar is not None:
                bar.update(e - s)
        if bar is not None:
            bar.close()
        clamped = {name: int(counts[i]) for i, name in enumerate(self.joint_names)}
        hit = {k: v for k, v in clamped.items() if v}
        if hit:
            log.warning(
                "%s: clamped to the %s joint limits (samples of %d): %s",
                source,
                self.robot.config.name,
                n,
                ", ".join(f"{k} {v}" for k, v in sorted(hit.items(), key=lambda kv: -kv[1])),
            )
        return RetargetResult(
            times=t.copy(),
            theta=out,
            theta_raw=raw,
            joint_names=self.joint_names,
            observed_mask=self.observed_mask.copy(),
            clamped_counts=clamped,
            calibration=cal,
            source=source,
            robot=self.robot.config.name,
            mirrored=self.mirror,
        )

    def _run(
        self,
        t: np.ndarray,
        parts: np.ndarray,
        cal: Calibration,
        state: LiveState,
        raw: np.ndarray,
        out: np.ndarray,
        counts: np.ndarray,
    ) -> LiveState:
        """Frames (N,) from `state` on: fills raw and out (N, nj), adds to counts (nj,); returns the new state."""
        th, flags, branch = self._angles(self._prepare(parts, cal), state.branch)
        counts += np.sum(flags, axis=0)
        raw[:] = th
        out[:] = th
        obs = self._obs_idx
        out[:, obs], fstate = _run_filter(self.filter, self.filter_params, t, th[:, obs], state.filter)
        return LiveState(fstate, branch)

    def reset(self, calibration: Calibration | None = None) -> None:
        """Start a new live sequence for `step` (filter state cleared, clamp counts zeroed)."""
        self._live_cal = calibration or self.calibration or self.neutral_calibration()
        self._live_feet = self._foot_rotations(self._live_cal)
        self._live_t: float | None = None  # the one-frame filter state: last time [s], raw, filtered, speed
        self._live_x: list[float] = []
        self._live_y: list[float] = []
        self._live_dy: list[float] = []
        self._live_branch: list[int] | None = None
        self.live_clamped_counts = {n: 0 for n in self.joint_names}

    def step(self, t: float, part_orientations: np.ndarray) -> np.ndarray:
        """Live, causal: θ_K (nj,) [rad] for one frame of part frames (P, 3, 3) at time t [s].

        Gives the same angles as `retarget_orientations` on the same frames with the same calibration
        (set it with `reset(calibration=...)`), to rounding: the decomposition and the filter run on
        Python floats (about 0.1 ms a frame; the batched numpy path costs ~0.7 ms on one frame).  Raises
        RetargetError on non-finite input or a time that does not increase.
        """
        parts = np.asarray(part_orientations, dtype=float)
        if parts.shape != (len(PARTS), 3, 3):
            raise RetargetError(
                f"step: part orientations must be ({len(PARTS)}, 3, 3) in wbc.mocap.PARTS order, got {parts.shape}"
            )
        t = float(t)
        last = self._live_t
        if last is not None and not t > last:
            raise RetargetError(f"step: time {t} s does not increase (last frame at {last} s)")
        if not (math.isfinite(t) and np.isfinite(parts).all()):
            self._check(np.array([t]), parts[None], "step")  # raises, naming the parts
        p = self._prepare(parts[None], self._live_cal, self._live_feet)[0]
        m = self._one_left @ np.swapaxes(p[self._one_parent], -1, -2) @ p[self._one_child] @ self._one_right
        ms: list[Any] = m.reshape(-1, 9).tolist()
        theta = list(self._one_nominal)
        clamped: list[int] = []
        branch, new_branch = self._live_branch, []
        for i, e in enumerate(self._one_euler):
            (ex_a, li_a, fl_a, err_a), (ex_b, li_b, fl_b, err_b) = _euler3_one(ms[i], e, self._s0)
            pick = (
                int(err_b < err_a)
                if branch is None or not abs(err_b - err_a) <= BRANCH_HYSTERESIS
                else branch[i]
            )
            new_branch.append(pick)
            th = (li_b if pick else li_a) if self.clamp else (ex_b if pick else ex_a)
            fl = fl_b if pick else fl_a
            for k, col in enumerate(self._one_euler_out[i]):
                theta[col] = th[k]
                if fl[k]:
                    clamped.append(col)
        self._live_branch = new_branch
        for j, (a, col, lo, hi) in enumerate(self._one_twist, start=len(self._one_euler)):
            th1 = _twist9(ms[j], a)
            lim = _clip1(th1, lo, hi)
            if lim != th1:
                clamped.append(col)
            theta[col] = lim if self.clamp else th1
        for col in clamped:
            self.live_clamped_counts[self.joint_names[col]] += 1
        x = [theta[i] for i in self._one_obs]
        y, dy = self._filter_one(t, x)
        self._live_t, self._live_x, self._live_y, self._live_dy = t, x, y, dy
        for i, v in zip(self._one_obs, y, strict=True):
            theta[i] = v
        return np.array(theta)

    def _filter_one(self, t: float, x: list[float]) -> tuple[list[float], list[float]]:
        """One sample of the causal filter (`_run_filter` for one frame): (filtered x, filtered speed)."""
        if self.filter == "none" or self._live_t is None:  # the output starts at the first sample
            return list(x), [0.0] * len(x)
        dt = t - self._live_t
        prm = self.filter_params
        if self.filter == "lowpass":
            r = 2.0 * math.pi * prm["cutoff"] * dt
            g = r / (r + 1.0)
            return [(1.0 - g) * yp + g * xi for xi, yp in zip(x, self._live_y, strict=True)], self._live_dy
        r = 2.0 * math.pi * prm["d_cutoff"] * dt
        a_d = r / (r + 1.0)
        y, dy = [], []
        for xi, xp, yp, dp in zip(x, self._live_x, self._live_y, self._live_dy, strict=True):
            d = (1.0 - a_d) * dp + a_d * ((xi - xp) / dt)
            r = 2.0 * math.pi * (prm["min_cutoff"] + prm["beta"] * abs(d)) * dt
            g = r / (r + 1.0)
            y.append((1.0 - g) * yp + g * xi)
            dy.append(d)
        return y, dy


# --------------------------------------------------------------------------- the motion reference
REFERENCE_KEYS = (
    "theta_K",
    "theta_dot_K",
    "time",
    "joint_names",
    "phase",
    "main_foot",
    "t_mocap",
    "theta_mocap",
)


@dataclass
class MotionReference:
    """θ_K and θ̇_K at the control rate with support phases, plus θ_K at the mocap sample times (Eq. 26).

    t: (N,) [s] control times on the source clock.  theta, theta_dot: (N, nj) [rad, rad/s].  phase: (N,)
    int8 wbc.mocap.support codes (DOUBLE=0, LEFT=1, RIGHT=2).  main_foot: (N,) int8 LEFT=1 / RIGHT=2.
    t_mocap: (T,) [s], theta_mocap: (T, nj) [rad].  joint_names: (nj,).  rate: control rate [Hz].
    """

    t: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    phase: np.ndarray
    main_foot: np.ndarray
    t_mocap: np.ndarray
    theta_mocap: np.ndarray
    joint_names: tuple[str, ...]
    source: str = ""
    rate: float = float("nan")
    # the human skeleton the motion was retargeted from, for drawing (None for a robot-space motion):
    # skeleton_t (S,) [s] on the clock of `t`, skeleton_points (S, J, 3) [m] world, skeleton_names (J,)
    skeleton_t: np.ndarray | None = None
    skeleton_points: np.ndarray | None = None
    skeleton_names: tuple[str, ...] = ()

    def save(self, path: str | Path) -> None:
        """Write an NPZ with the keys of `REFERENCE_KEYS` (plus source and rate)."""
        np.savez(
            path,
            theta_K=self.theta,
            theta_dot_K=self.theta_dot,
            time=self.t,
            joint_names=np.array(self.joint_names),
            phase=self.phase,
            main_foot=self.main_foot,
            t_mocap=self.t_mocap,
            theta_mocap=self.theta_mocap,
            source=np.array(self.source),
            rate=np.array(self.rate),
        )

    @classmethod
    def load(cls, path: str | Path) -> MotionReference:
        """Read a reference written by `save`."""
        p = Path(path)
        if not p.is_file():
            raise RetargetError(f"{p}: motion reference file not found")
        try:
            with np.load(p, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as exc:
            raise RetargetError(f"{p.name}: not a readable NPZ archive ({exc})") from None
        missing = [k for k in REFERENCE_KEYS if k not in arrays]
        if missing:
            raise RetargetError(
                f"{p.name}: missing arrays {missing}; a motion reference has {list(REFERENCE_KEYS)}"
            )
        return cls(
            t=arrays["time"],
            theta=arrays["theta_K"],
            theta_dot=arrays["theta_dot_K"],
            phase=arrays["phase"],
            main_foot=arrays["main_foot"],
            t_mocap=arrays["t_mocap"],
            theta_mocap=arrays["theta_mocap"],
            joint_names=tuple(str(n) for n in arrays["joint_names"]),
            source=str(arrays["source"]) if "source" in arrays else p.name,
            rate=float(arrays["rate"]) if "rate" in arrays else float("nan"),
        )


def make_reference(
    result: RetargetResult, support: SupportPhases, rate: float = 500.0, *, method: str = "pchip"
) -> MotionReference:
    """Resample θ_K to the control `rate` [Hz] with θ̇_K (`wbc.mocap.resample`; default monotone
    "pchip", which never leaves the range of the samples, hence the joint limits), and the support
    phases and main foot by previous sample."""
    t = result.times
    if support.phase.shape != t.shape or not np.allclose(support.times, t, rtol=0.0, atol=1e-9):
        raise RetargetError(
            f"{result.source}: the support phases ({support.phase.shape[0]} frames) are not on the "
            f"retargeted clip's times ({t.shape[0]} frames); infer them from the same Skeleton"
        )
    return reference_from_samples(t, result.theta, support, result.joint_names, result.source, rate, method)


def reference_from_samples(
    t: np.ndarray,
    theta: np.ndarray,
    support: SupportPhases,
    joint_names: tuple[str, ...] | list[str],
    source: str = "",
    rate: float = 500.0,
    method: str = "pchip",
) -> MotionReference:
    """The motion reference of joint angles θ (T, nj) [rad] at times t (T,) [s] and their support phases
    (on the same times): θ resampled to `rate` [Hz] with θ̇, the phases and main foot by previous sample."""
    if t.size < 2:
        raise RetargetError(f"{source}: a motion reference needs at least 2 frames, got {t.size}")
    rs = resample(t, theta, rate=rate, method=method)
    return MotionReference(
        t=rs.times,
        theta=rs.values,
        theta_dot=rs.derivatives,
        phase=resample_labels(t, support.phase, rs.times, "previous").astype(np.int8),
        main_foot=resample_labels(t, support.support_foot, rs.times, "previous").astype(np.int8),
        t_mocap=t.copy(),
        theta_mocap=np.array(theta, copy=True),
        joint_names=tuple(joint_names),
        source=source,
        rate=float(rate),
    )
