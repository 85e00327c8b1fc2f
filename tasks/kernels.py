"""Compiled row kernels over pinocchio's data (numba, `wbc.jit`): the frame task's rows (log6, Jlog6, the
local frame Jacobian) in one call, without a pinocchio object made per tick. Each kernel is checked against pinocchio's own functions (`tests/test_task_kernels.py`)."""

from __future__ import annotations

import math

import numpy as np

from wbc.jit import AVAILABLE, njit

_EPS = 1e-8  # [rad] below this angle the series of log3/log6 replace their closed forms


@njit
def _log3(R: np.ndarray, w: np.ndarray) -> float:
    """log3 of a rotation matrix into w (3,) [rad] (θ·axis); returns θ. Beyond 2 rad the axis comes from R's
    symmetric part (accurate up to θ = π, where the skew part vanishes)."""
    cos_t = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    vx, vy, vz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    sin_t = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    t = math.atan2(sin_t, cos_t)
    if t < _EPS:  # θ/(2 sin θ) → 1/2 + θ²/12
        s = 0.5 + t * t / 12.0
    elif t < 2.0:
        s = 0.5 * t / sin_t
    else:  # towards π the skew part vanishes: (R + Rᵀ)/2 − cos θ I = (1 − cos θ) a aᵀ gives the axis a, the
        # skew part its sign
        k, best = 0, -1.0
        for i in range(3):
            if R[i, i] - cos_t > best:
                k, best = i, R[i, i] - cos_t
        for i in range(3):
            w[i] = 0.5 * (R[i, k] + R[k, i]) - (cos_t if i == k else 0.0)
        n = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if w[0] * vx + w[1] * vy + w[2] * vz < 0.0:
            n = -n
        for i in range(3):
            w[i] *= t / n
        return t
    w[0], w[1], w[2] = s * vx, s * vy, s * vz
    return t


# the series of β and β'/θ in θ² (Taylor coefficients of θ⁰ … θ¹²)
_BETA_SERIES = (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160, 691 / 1307674368000, 1 / 74724249600)
_BETA_DOT_SERIES = (
    1 / 360,
    1 / 7560,
    1 / 201600,
    1 / 5987520,
    691 / 130767436800,
    1 / 6227020800,
    3617 / 762187345920000,
)


@njit
def _beta(t: float) -> tuple[float, float]:
    """(β, β'/θ) of log6 and Jlog6: β = 1/θ² − sin θ / (2θ (1 − cos θ)), β' = dβ/dθ. Their closed forms cancel
    badly at small θ (β'/θ by ~720 ε/θ⁴), so below 0.7 rad their series to θ¹² (the next terms < 1e-13 of them)."""
    t2 = t * t
    if t < 0.7:
        beta = bdot = 0.0
        for i in range(len(_BETA_SERIES) - 1, -1, -1):
            beta = beta * t2 + _BETA_SERIES[i]
            bdot = bdot * t2 + _BETA_DOT_SERIES[i]
        return beta, bdot
    st, ct = math.sin(t), math.cos(t)
    inv = 1.0 / (2.0 * (1.0 - ct))
    return 1.0 / t2 - st / t * inv, -2.0 / (t2 * t2) + (1.0 + st / t) / t2 * inv


@njit
def _jlog6(t: float, w: np.ndarray, pe: np.ndarray, out: np.ndarray) -> None:
    """Jlog6 (6, 6) of T = (exp3(w), pe) into `out`, rows and columns [linear; angular]: [[A, B], [0, A]] with
    A = Jlog3 = I + ½[w]× + β [w]×² (the inverse of SO(3)'s right Jacobian; β = 1/θ² − (1 + cos θ)/(2θ sin θ),
    as in `_beta`) and B = C A, C = ½[p]× + β (w pᵀ + (w·p) I) + (β'/θ (w·p) w − (θ² β'/θ + 2β) p) wᵀ."""
    t2 = t * t
    a2, bdot = _beta(t)  # Jlog3's coefficient of [w]×² is β too
    W = np.empty((3, 3))  # [w]×
    W[0, 0], W[0, 1], W[0, 2] = 0.0, -w[2], w[1]
    W[1, 0], W[1, 1], W[1, 2] = w[2], 0.0, -w[0]
    W[2, 0], W[2, 1], W[2, 2] = -w[1], w[0], 0.0
    A = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            A[i, j] = (1.0 if i == j else 0.0) + 0.5 * W[i, j] + a2 * (w[i] * w[j] - (t2 if i == j else 0.0))
    wp = w[0] * pe[0] + w[1] * pe[1] + w[2] * pe[2]
    C = np.empty((3, 3))
    for i in range(3):
        u = bdot * wp * w[i] - (t2 * bdot + 2.0 * a2) * pe[i]
        for j in range(3):
            C[i, j] = u * w[j] + a2 * w[i] * pe[j] + (a2 * wp if i == j else 0.0)
    C[0, 1] -= 0.5 * pe[2]
    C[0, 2] += 0.5 * pe[1]
    C[1, 0] += 0.5 * pe[2]
    C[1, 2] -= 0.5 * pe[0]
    C[2, 0] -= 0.5 * pe[1]
    C[2, 1] += 0.5 * pe[0]
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, j]
            out[3 + i, 3 + j] = A[i, j]
            out[3 + i, j] = 0.0
            out[i, 3 + j] = C[i, 0] * A[0, j] + C[i, 1] * A[1, j] + C[i, 2] * A[2, j]


@njit
def frame_rows_local(
    R_world_frame: np.ndarray,
    p_world_frame: np.ndarray,
    R_des: np.ndarray,
    p_des: np.ndarray,
    J_world: np.ndarray,
    columns: np.ndarray,
    gain: float,
    log_jacobian: bool,
    J: np.ndarray,
    b: np.ndarray,
) -> None:
    """The frame task's rows (`FrameTask.residual`), written into J (6, nv) and b (6,): J = Jlog6(T_des⁻¹ T) ·
    Ad(T)⁻¹ J_world with `log_jacobian`, else Ad(T)⁻¹ J_world (the local frame Jacobian), on `columns` (the
    frame's supporting joints' velocity indices), 0 elsewhere; b = −gain·log6(T_des⁻¹ T) [m, rad],
    T = T_world_frame. `J_world` is pinocchio's `data.J` (the joint Jacobians in the world frame at its
    origin). Into the caller's arrays: numba's boxing of two returned arrays costs more than the rows."""
    R, p = R_world_frame, p_world_frame
    # the error T_des⁻¹ T: R_e = R_desᵀ R, p_e = R_desᵀ (p − p_des)
    Re = np.empty((3, 3))
    pe = np.empty(3)
    for i in range(3):
        for j in range(3):
            Re[i, j] = R_des[0, i] * R[0, j] + R_des[1, i] * R[1, j] + R_des[2, i] * R[2, j]
        pe[i] = (
            R_des[0, i] * (p[0] - p_des[0])
            + R_des[1, i] * (p[1] - p_des[1])
            + R_des[2, i] * (p[2] - p_des[2])
        )
    w = np.empty(3)
    t = _log3(Re, w)
    # log6's linear part: v = α p − ½ w × p + β (w·p) w, with α = θ sin θ / (2 (1 − cos θ)) = (θ/2) / tan(θ/2)
    t2 = t * t
    alpha = 1.0 - t2 / 12.0 - t2 * t2 / 720.0 if t < 1e-4 else 0.5 * t / math.tan(0.5 * t)
    beta = _beta(t)[0]
    wp = w[0] * pe[0] + w[1] * pe[1] + w[2] * pe[2]
    b[0] = -gain * (alpha * pe[0] - 0.5 * (w[1] * pe[2] - w[2] * pe[1]) + beta * wp * w[0])
    b[1] = -gain * (alpha * pe[1] - 0.5 * (w[2] * pe[0] - w[0] * pe[2]) + beta * wp * w[1])
    b[2] = -gain * (alpha * pe[2] - 0.5 * (w[0] * pe[1] - w[1] * pe[0]) + beta * wp * w[2])
    b[3], b[4], b[5] = -gain * w[0], -gain * w[1], -gain * w[2]
    L = np.empty((6, 6))
    if log_jacobian:
        _jlog6(t, w, pe, L)
    # the local Jacobian: linear Rᵀ (v_o + ω × p) = Rᵀ (v_o − p × ω), angular Rᵀ ω; then Jlog6 on the left
    J[:, :] = 0.0
    col = np.empty(6)
    for c in columns:
        vx = J_world[0, c] - (p[1] * J_world[5, c] - p[2] * J_world[4, c])
        vy = J_world[1, c] - (p[2] * J_world[3, c] - p[0] * J_world[5, c])
        vz = J_world[2, c] - (p[0] * J_world[4, c] - p[1] * J_world[3, c])
        ox, oy, oz = J_world[3, c], J_world[4, c], J_world[5, c]
        for i in range(3):
            col[i] = R[0, i] * vx + R[1, i] * vy + R[2, i] * vz
            col[3 + i] = R[0, i] * ox + R[1, i] * oy + R[2, i] * oz
        if log_jacobian:
            for i in range(6):
                acc = 0.0
                for k in range(6):
                    acc += L[i, k] * col[k]
                J[i, c] = acc
        else:
            for i in range(6):
                J[i, c] = col[i]


_WARM = [False]


def warm_up() -> None:
    """Load `frame_rows_local` from numba's cache (compiled on a machine's first run) for the argument types
    `FrameTask.residual` passes (pinocchio's column-major rotation and `data.J`), on scratch arrays: a frame
    task's construction calls it, so that no control tick pays for it."""
    if _WARM[0] or not AVAILABLE:
        return
    nv = 7
    frame_rows_local(
        np.eye(3, order="F"), np.zeros(3), np.eye(3), np.zeros(3), np.zeros((6, nv), order="F"),
        np.arange(nv, dtype=np.int64), 1.0, True, np.empty((6, nv)), np.empty(6),
    )  # fmt: skip
    _WARM[0] = True


def supporting_columns(model, joint_id: int) -> np.ndarray:
    """The velocity indices (int64, ascending) of the joints from the root to `joint_id`: the only nonzero
    columns of a frame Jacobian on that joint."""
    cols = [
        j.idx_v + k
        for i in model.supports[joint_id]
        if i > 0
        for j in (model.joints[i],)
        for k in range(j.nv)
    ]
    return np.array(sorted(cols), dtype=np.int64)


__all__ = ["AVAILABLE", "frame_rows_local", "supporting_columns", "warm_up"]
