"""ZMP preview control on the cart-table model (Kajita et al., "Biped walking pattern generation by using
preview control of zero-moment point", ICRA 2003; the paper's ref. [4]).

The CoG at constant height z_c moves as the linear inverted pendulum (Eqs. 3-5): its ZMP is
p = c − (z_c / g) c̈ per horizontal axis. With the jerk u as input and the state x = (c, ċ, c̈), sampled at dt:

    x(k+1) = A x(k) + B u(k),   p(k) = C x(k),
    A = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]],  B = [dt³/6, dt²/2, dt]ᵀ,  C = [1, 0, −z_c/g].

Preview control minimizes Σ Qe e² + R Δu² over an infinite horizon (e = p − p_ref, Δ the increments, the
integral form of Katayama et al.), knowing p_ref for the next N samples:

    u(k) = −G_I Σ_{i≤k} e(i) − G_x x(k) − Σ_{j=1..N} G_p(j) p_ref(k+j),

with G_I, G_x and the preview gains G_p from the discrete Riccati equation (computed once, `scipy`). The CoG
starts moving before a change of the reference ZMP (a weight shift begins before the lift), by as much as
the preview window lets it; the gains G_p decay within ~2/ω of look-ahead.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from scipy.linalg import solve_discrete_are

from wbc.balance.support import PHASES, runs_bounds
from wbc.config import SIDES
from wbc.errors import ConfigError


class ZMPPreview:
    """Preview controller of both horizontal axes (see the module doc).

    `dt` [s] the period, `z_c` [m] the CoG height, `preview_seconds` [s] the look-ahead, `q_e` and `r` the
    weights of the ZMP error and of the jerk increments. `step(p_ref_future)` advances one period given the
    reference ZMP at this sample and the next N = round(preview_seconds / dt), (N + 1, 2) [m] (shorter: the
    last value is held), and returns the CoG position, velocity, acceleration (2,) each and the model's ZMP (2,).
    """

    def __init__(
        self,
        dt: float,
        z_c: float,
        preview_seconds: float = 1.6,
        q_e: float = 1.0,
        r: float = 1e-6,
        g: float = 9.81,
    ) -> None:
        if not (dt > 0 and z_c > 0 and preview_seconds > 0 and q_e > 0 and r > 0):
            raise ConfigError(
                f"ZMPPreview: need dt, z_c, preview_seconds, q_e, r > 0, got {dt}, {z_c}, {preview_seconds}, {q_e}, {r}"
            )
        self.dt, self.z_c, self.g = dt, z_c, g
        self.n = max(1, int(round(preview_seconds / dt)))
        A = np.array([[1.0, dt, dt * dt / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        B = np.array([[dt**3 / 6.0], [dt * dt / 2.0], [dt]])
        C = np.array([[1.0, 0.0, -z_c / g]])
        # the incremental system: (Σe, Δx) with x̃(k+1) = Ã x̃(k) + B̃ Δu(k)
        At = np.block([[np.eye(1), C @ A], [np.zeros((3, 1)), A]])
        Bt = np.vstack([C @ B, B])
        It = np.array([[1.0], [0.0], [0.0], [0.0]])
        Qt = np.zeros((4, 4))
        Qt[0, 0] = q_e
        P = solve_discrete_are(At, Bt, Qt, np.array([[r]]))
        S = float(r + (Bt.T @ P @ Bt)[0, 0])
        K = (Bt.T @ P @ At) / S  # (1, 4)
        self.G_I = float(K[0, 0])
        self.G_x = K[0, 1:].copy()  # (3,)
        Ac = At - Bt @ K
        X = -Ac.T @ P @ It
        gp = np.empty(self.n)
        gp[0] = -self.G_I
        for j in range(1, self.n):
            gp[j] = float((Bt.T @ X)[0, 0]) / S
            X = Ac.T @ X
        self.G_p = gp  # preview gains G_p(1..N)
        self.A, self.B, self.C = A, B[:, 0], C[0]
        self.x = np.zeros((3, 2))  # (c, ċ, c̈) per axis
        self.e_sum = np.zeros(2)

    def reset(self, c: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start at rest (or at velocity `v`) at CoG position `c` (2,) [m], the integral of the error cleared."""
        self.x = np.zeros((3, 2))
        self.x[0] = np.asarray(c, dtype=float)[:2]
        if v is not None:
            self.x[1] = np.asarray(v, dtype=float)[:2]
        self.e_sum = np.zeros(2)

    def zmp(self) -> np.ndarray:
        """The model's ZMP p = c − (z_c/g) c̈ (2,) [m] (Eqs. 3-5)."""
        return self.C @ self.x

    def step(self, p_ref_future: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Advance one period (see the class doc); returns (c, ċ, c̈, p), each (2,)."""
        ref = np.asarray(p_ref_future, dtype=float).reshape(-1, 2)
        if len(ref) == 0:
            raise ConfigError("ZMPPreview.step: the reference ZMP needs at least the next sample")
        if len(ref) < self.n + 1:
            ref = np.vstack([ref, np.repeat(ref[-1:], self.n + 1 - len(ref), axis=0)])
        self.e_sum += self.zmp() - ref[0]
        u = -self.G_I * self.e_sum - self.G_x @ self.x - self.G_p @ ref[1 : self.n + 1]
        self.x = self.A @ self.x + np.outer(self.B, u)
        return self.x[0].copy(), self.x[1].copy(), self.x[2].copy(), self.zmp()


LANDING_SETTLE_SECONDS = 0.2


def _planar(T: pin.SE3) -> tuple[float, float, float]:
    """(x, y, yaw) of a pose [m, m, rad]."""
    R = T.rotation
    return float(T.translation[0]), float(T.translation[1]), float(math.atan2(R[1, 0], R[0, 0]))


def human_swing(
    robot, planned: np.ndarray, theta_K: np.ndarray, samples=None, at=None, data=None
) -> np.ndarray:
    """The human's swing sole in the stance sole's frame, (x, y, z, yaw) [m, rad], by forward kinematics of θ_K
    (N, nj): for every sample of a planned single support (`planned` (N,) `plan_support` codes; NaN elsewhere),
    or only at `samples` with θ_K taken at `at` (same length: e.g. the landings after each single support).
    `data`: pinocchio data of `robot.model` to work in (made here if None)."""
    planned = np.asarray(planned, dtype=int)
    out = np.full((len(planned), 4), np.nan)
    theta = np.asarray(theta_K, dtype=float)
    if not len(theta):
        return out
    model = robot.model
    data = model.createData() if data is None else data
    q = pin.neutral(model)
    rows = np.flatnonzero(planned != 0) if samples is None else np.asarray(samples, dtype=int)
    cols = rows if at is None else np.asarray(at, dtype=int)
    for i, k in zip(rows.tolist(), cols.tolist(), strict=True):
        stance, swing = PHASES[int(planned[i])], SIDES[2 - int(planned[i])]
        q[7:] = theta[min(k, len(theta) - 1)]
        pin.forwardKinematics(model, data, q)
        f_stance, f_swing = robot.sole_frame_id[stance], robot.sole_frame_id[swing]
        rel = pin.updateFramePlacement(model, data, f_stance).actInv(
            pin.updateFramePlacement(model, data, f_swing)
        )
        x, y, yaw = _planar(rel)
        out[i] = (x, y, float(rel.translation[2]), yaw)
    return out


def kick_supports(
    robot,
    planned: np.ndarray,
    theta_K: np.ndarray,
    rate: float,
    swing_height: float,
    max_step: float,
    swing: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) bool: the samples of the planned single supports that are kicks, not steps
    (`SteppingConfig` "Kicks"): the human's swing sole rises above `swing_height` [m] and lands,
    `LANDING_SETTLE_SECONDS` after the single support, within `max_step` [m] of where it lifted (in the stance
    sole's frame, x and y, by forward kinematics of θ_K (N, nj) at `rate` [Hz], as `human_swing`). `swing`:
    `human_swing(robot, planned, theta_K)` if the caller has it."""
    planned = np.asarray(planned, dtype=int)
    out = np.zeros(len(planned), dtype=bool)
    single = np.flatnonzero(planned != 0)
    if not single.size or not len(theta_K):
        return out
    first, last = runs_bounds(planned)
    starts = np.unique(first[single])
    ends = last[starts]
    settle = int(round(LANDING_SETTLE_SECONDS * rate))
    data = robot.model.createData()
    if swing is None:
        swing = human_swing(robot, planned, theta_K, data=data)
    lift = human_swing(robot, planned, theta_K, samples=starts, at=starts, data=data)
    land = human_swing(
        robot, planned, theta_K, samples=starts, at=np.minimum(ends + settle, len(planned) - 1), data=data
    )
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        rises = float(np.nanmax(swing[a : b + 1, 2])) > swing_height
        back = float(np.hypot(*(land[a, :2] - lift[a, :2]))) <= max_step
        out[a : b + 1] = rises and back
    return out


class SupportPreview:
    """The reference ZMP over the coming support phases, for `ZMPPreview` (Kajita et al. 2003).

    `planned` (N,): the robot's support plan (`plan_support` codes) at the control `rate` [Hz]; `theta_K`
    (N, nj): the motion, for where each swing sole will land (forward kinematics of θ_K
    `LANDING_SETTLE_SECONDS` after the end of its single support, in the stance sole's frame: the human's
    step, x, y and yaw) and how high it swings. The reference ZMP is the
    stance sole's centre (its pressure sensors' centre, the point deepest inside it) in single support and the
    middle of both soles in double support, reached by cosine transitions of `transition_seconds` (shorter
    double supports: one transition from one stance centre to the next). A swing sole lands the human's step
    ahead (at most `max_step` [m] forwards or backwards) and as far to the side of the stance sole as it was
    (the human's sideways motion outwards added, at most `max_out` [m]; `_landing`); `swing_target` is the
    swing task's goal on the way there. `anchor(i, soles)` builds the reference from
    sample i on, from where the soles are held now (at the start and at each touch-down); `window(i)` is
    the reference at samples i … i + n.
    """

    def __init__(
        self,
        robot,
        planned: np.ndarray,
        theta_K: np.ndarray,
        rate: float,
        n: int,
        transition_seconds: float = 0.3,
        max_step: float = 0.3,
        max_out: float = 0.1,
    ) -> None:
        self.robot, self.rate, self.n = robot, rate, n
        self.planned = np.asarray(planned, dtype=int)
        self.first, self.last = runs_bounds(self.planned)
        self.n_trans = max(1, int(round(transition_seconds * rate)))
        self.max_step, self.max_out = max_step, max_out
        self.centre_local = {s: robot.config.soles[s].sensors.mean(axis=0) for s in SIDES}
        theta = np.asarray(theta_K, dtype=float)
        # the human's swing: the swing sole in the stance sole's frame, (x, y, z, yaw) [m, rad] per sample of a
        # single support (NaN elsewhere), forward kinematics of θ_K
        self.swing_rel = human_swing(robot, self.planned, theta)
        # where each swing sole lands: the human's sole `settle` after the single support's end (MSR kicks end
        # their single supports with the foot still moving back; planted by then), per single support's start
        settle = int(round(LANDING_SETTLE_SECONDS * rate))
        starts = [int(i) for i in np.flatnonzero(self.planned != 0) if i == self.first[i]]
        ends = [min(int(self.last[i]) + settle, len(self.planned) - 1) for i in starts]
        self.landing_rel = human_swing(robot, self.planned, theta, starts, ends)
        self.p_ref = np.zeros((len(self.planned), 2))

    def _centre(self, side: str, pose: tuple[float, float, float]) -> np.ndarray:
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = float(self.centre_local[side][0]), float(self.centre_local[side][1])
        return np.array((x + c * lx - s * ly, y + s * lx + c * ly))

    def anchor(self, i0: int, soles: dict[str, pin.SE3]) -> None:
        """Build the reference from sample `i0` on, the soles held at `soles` ({side: pose}) now."""
        N = len(self.planned)
        if N == 0:
            return
        now = min(max(int(i0), 0), N - 1)
        i0 = int(self.first[now])  # (the run of samples i0 is in, from its start)
        pose = {s: _planar(T) for s, T in soles.items()}
        # the soles' centres over the samples from i0 (a swing sole's from its predicted landing on)
        cen = {s: np.empty((N - i0, 2)) for s in SIDES}
        stance_c = np.empty((N - i0, 2))
        i = i0
        while i < N:
            a, b = i, int(self.last[i])
            for s in SIDES:
                cen[s][a - i0 : b + 1 - i0] = self._centre(s, pose[s])
            code = int(self.planned[a])
            if code != 0:
                stance, swing = PHASES[code], SIDES[2 - code]
                stance_c[a - i0 : b + 1 - i0] = cen[stance][a - i0]
                # where the swing sole lands: the human's step from the stance sole (not for the single support
                # in progress: its sole has landed where it did)
                if a != i0 and np.isfinite(self.swing_rel[a, 0]):
                    x, y, yaw = pose[stance]
                    c, s_ = math.cos(yaw), math.sin(yaw)
                    lateral = -s_ * (pose[swing][0] - x) + c * (pose[swing][1] - y)
                    dx, dy, dyaw = self._landing(a, lateral)
                    pose[swing] = (x + c * dx - s_ * dy, y + s_ * dx + c * dy, yaw + dyaw)
            i = b + 1
        mid = 0.5 * (cen["left"] + cen["right"])
        p = mid.copy()
        single = self.planned[i0:] != 0
        p[single] = stance_c[single]
        i = i0
        while i < N:  # double supports: transitions from the previous stance centre and to the next one
            a, b = i, int(self.last[i])
            if self.planned[a] == 0:
                length = b - a + 1
                ramp = min(self.n_trans, length // 2) if length > 1 else 0
                s = 0.5 - 0.5 * np.cos(np.pi * (np.arange(ramp) + 1) / (ramp + 1))  # (cosine, 0 to 1)
                if a > 0 and self.planned[a - 1] != 0 and ramp > 0:
                    start = stance_c[a - 1 - i0] if a > i0 else self.p_ref[a - 1]
                    seg = slice(a - i0, a - i0 + ramp)
                    p[seg] = start + s[:, None] * (mid[seg] - start)
                if b + 1 < N and self.planned[b + 1] != 0 and ramp > 0:
                    goal = stance_c[b + 1 - i0]
                    seg = slice(b + 1 - ramp - i0, b + 1 - i0)
                    p[seg] = mid[seg] + s[:, None] * (goal - mid[seg])
            i = b + 1
        self.p_ref[i0:] = p

    def _landing(self, a: int, lateral: float) -> tuple[float, float, float]:
        """The swing sole's planned landing (x, y, yaw) in the stance sole's frame for the single support
        starting at a: the human's (`landing_rel`) x, at most `max_step`, and yaw; its lift `lateral` offset
        [m] kept, plus of the human's sideways displacement since the lift only what goes outwards, at most
        `max_out` (the copied hip angles of a robot with wider hips swing its sole under the body: to 1 cm from
        the stance sole's line on walk1_subject1, measured)."""
        r, r0 = self.landing_rel[a], self.swing_rel[a]
        out = math.copysign(1.0, lateral) * (float(r[1]) - float(r0[1]))
        out = min(max(out, 0.0), self.max_out)
        dx = min(max(float(r[0]), -self.max_step), self.max_step)
        return dx, lateral + math.copysign(out, lateral), float(r[3])

    def swing_target(self, i: int, T_stance: pin.SE3, T_lift: pin.SE3, progress: float) -> pin.SE3 | None:
        """The swing sole's pose at sample i of a single support: x, y and yaw in the stance sole's frame
        blended from the pose `T_lift` it lifted at (`progress` 0) to its planned landing (`_landing`, 1), z
        the human's sole height above the stance sole at i; flat. None outside a planned single support."""
        i = min(max(int(i), 0), len(self.planned) - 1)
        a = int(self.first[i])
        if self.planned[i] == 0 or not np.isfinite(self.swing_rel[i, 0]):
            return None
        xs, ys, yaws = _planar(T_stance)
        c, s_ = math.cos(yaws), math.sin(yaws)
        lx = c * (T_lift.translation[0] - xs) + s_ * (T_lift.translation[1] - ys)
        ly = -s_ * (T_lift.translation[0] - xs) + c * (T_lift.translation[1] - ys)
        lyaw = _planar(T_lift)[2] - yaws
        x, y, yaw = self._landing(a, ly)
        u = min(max(progress, 0.0), 1.0)
        x = lx + u * (x - lx)
        y = ly + u * (y - ly)
        yaw = lyaw + u * math.remainder(yaw - lyaw, 2.0 * math.pi)
        z = float(T_stance.translation[2]) + max(float(self.swing_rel[i, 2]), 0.0)
        p = np.array((xs + c * x - s_ * y, ys + s_ * x + c * y, z))
        return pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, yaws + yaw), p)

    def window(self, i: int) -> np.ndarray:
        """The reference ZMP at samples i … i + n (fewer at the end: `ZMPPreview.step` holds the last) (·, 2)."""
        i = min(max(int(i), 0), len(self.p_ref) - 1)
        return self.p_ref[i : i + self.n + 1]
