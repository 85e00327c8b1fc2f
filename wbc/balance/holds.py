"""The held soles follow the measured ones: when a loaded, flat sole slides or turns on the floor, its contact
task's target (where the controller holds it) moves after it, in yaw and in x, y.

Without it the commanded model keeps its soles where they were put while the robot's turn away: TALOS's feet
turned 15° and slid 6 cm together over the first lap of cmu-13_26 (yaw slip, both feet at once), and the
controller then balanced a commanded robot whose support polygon was no longer where the sensors put the ZMP
(the fall in the second lap; CHANGELOG). It needs the soles' world placement measured, i.e. a robot state with
the base position (a simulator's; `RobotState.p_world_base`): from the encoders and the IMU alone the sole's
x, y is the commanded base's, and following it would move the commanded robot without end.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from wbc.config import SIDES
from wbc.jit import njit
from wbc.model import RobotModel


@njit
def _common(a, b):
    """The part of two displacements both share: the smaller in magnitude if of one sign, else 0."""
    if a > 0.0 and b > 0.0:
        return min(a, b)
    if a < 0.0 and b < 0.0:
        return max(a, b)
    return 0.0


@njit
def _support_slip(Rm_l, pm_l, Rm_r, pm_r, Rh_l, ph_l, Rh_r, ph_r, load_l, load_r, params, base, out):
    """The rigid motion both soles made on the floor since `base` was taken, measured against their holds:
    into `out` (5,) the yaw [rad] and the x, y [m] the holds move by this tick, about the holds' midpoint
    (x, y [m]); returns whether they move. `base` (7,): [taken, each sole's yaw offset from its hold (2) [rad],
    x, y offsets (4) [m]], taken on the first call (with both soles down) after it was cleared: a sole that
    landed off its hold keeps that offset, only what changes after is slip. Only what both soles share counts;
    both must carry the least share of the weight and be flat. params: the
    follow's share of the excess per tick, the least load share, cos(the largest tilt), the dead bands [m,
    rad]."""
    a, share, cos_tilt, band, band_yaw = params[0], params[1], params[2], params[3], params[4]
    total = load_l + load_r
    if total <= 1e-6 or min(load_l, load_r) < share * total or min(Rm_l[2, 2], Rm_r[2, 2]) < cos_tilt:
        return False
    two_pi = 2.0 * math.pi
    y_l = (
        math.atan2(Rm_l[1, 0], Rm_l[0, 0]) - math.atan2(Rh_l[1, 0], Rh_l[0, 0]) + math.pi
    ) % two_pi - math.pi
    y_r = (
        math.atan2(Rm_r[1, 0], Rm_r[0, 0]) - math.atan2(Rh_r[1, 0], Rh_r[0, 0]) + math.pi
    ) % two_pi - math.pi
    if base[0] == 0.0:
        base[0], base[1], base[2] = 1.0, y_l, y_r
        base[3], base[4], base[5], base[6] = (
            pm_l[0] - ph_l[0],
            pm_l[1] - ph_l[1],
            pm_r[0] - ph_r[0],
            pm_r[1] - ph_r[1],
        )
        return False
    d_yaw = _common(y_l - base[1], y_r - base[2])
    # (an excess under a tenth of its band is none: the holds come to rest instead of creeping on for ever)
    e_yaw = abs(d_yaw) - band_yaw
    e_yaw = math.copysign(e_yaw, d_yaw) if e_yaw > max(0.1 * band_yaw, 1e-5) else 0.0
    # each sole's change of offset less the shared yaw's turn of its hold about the holds' midpoint; their
    # shared part
    cx, cy = 0.5 * (ph_l[0] + ph_r[0]), 0.5 * (ph_l[1] + ph_r[1])
    c, s = math.cos(d_yaw) - 1.0, math.sin(d_yaw)
    rx, ry = ph_l[0] - cx, ph_l[1] - cy
    lx = pm_l[0] - ph_l[0] - base[3] - (c * rx - s * ry)
    ly = pm_l[1] - ph_l[1] - base[4] - (s * rx + c * ry)
    rx, ry = ph_r[0] - cx, ph_r[1] - cy
    qx = pm_r[0] - ph_r[0] - base[5] - (c * rx - s * ry)
    qy = pm_r[1] - ph_r[1] - base[6] - (s * rx + c * ry)
    dx, dy = _common(lx, qx), _common(ly, qy)
    n = math.hypot(dx, dy)
    f = 1.0 - band / n if n - band > max(0.1 * band, 1e-5) else 0.0
    if e_yaw == 0.0 and f == 0.0:
        return False
    out[0], out[1], out[2], out[3], out[4] = a * e_yaw, a * f * dx, a * f * dy, cx, cy
    return True


class SoleFollower:
    """Moves the held soles after the measured ones (module docstring), in double support: while both soles
    carry at least `share` of the weight and are flat (tilt ≤ `tilt_deg`), both holds move together, every
    `period` [s] by period/`tau` of the rigid motion both soles share (in yaw, and in x, y about the holds' midpoint) since the
    double support began, beyond the dead bands (`deadband` [m], `deadband_deg`); z, roll and pitch stay the
    holds'. Moved rigidly, the holds take the commanded robot along by its base, its joints left as they
    are: a hold that turned alone would turn its leg's servos, and the foot on the floor with them. A sole
    that landed off its hold is no slip: the G1's soles land 0.6-3.6 cm short of theirs in the 131_01 walk
    played 4x slower, and following that made it fall (all measured: CHANGELOG)."""

    def __init__(
        self,
        robot: RobotModel,
        dt: float,
        tau: float,
        share: float = 0.2,
        tilt_deg: float = 1.0,
        deadband: float = 0.01,
        deadband_deg: float = 1.0,
        period: float = 0.02,
    ):
        self.robot = robot
        # (the holds move every `period` [s], by period/τ: their polygon is remade then, not every tick)
        self.every = max(1, round(period / dt))
        self.data = robot.model.createData()  # (its own, when no stabilizer measured the soles this tick)
        self.frames = [robot.sole_frame_id[s] for s in SIDES]
        self.params = np.array(
            [
                min(self.every * dt / tau, 1.0),
                share,
                math.cos(math.radians(tilt_deg)),
                deadband,
                math.radians(deadband_deg),
            ]
        )
        self._out = np.zeros(5)
        self._base = np.zeros(7)  # (`_support_slip`'s: the soles' offsets from their holds when it was taken)
        self._own = [(self.data.oMf[f].rotation, self.data.oMf[f].translation) for f in self.frames]
        self.moves = 0  # ticks that moved the holds
        self._wait = 0  # ticks since the last check

    def forget(self) -> None:
        """A tick out of double support (or with a hold moved otherwise): the next `update` takes the soles'
        offsets from their holds as they are then, and follows only how they change after."""
        self._base[0] = 0.0
        self._wait = 0

    def measure(self, q_meas: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The soles' placements (R (3, 3), p (3,) [m]) at the measured configuration (nq,), [left, right]."""
        model, data = self.robot.model, self.data
        pin.forwardKinematics(model, data, q_meas)
        for f in self.frames:
            pin.updateFramePlacement(model, data, f)
        return self._own

    def update(
        self,
        q_meas: np.ndarray,
        measured: list[tuple[np.ndarray, np.ndarray]] | None,
        holds: tuple[tuple[np.ndarray, np.ndarray], ...],
        loads: tuple[float, float],
    ) -> tuple[tuple[str, pin.SE3], ...] | None:
        """Both soles' new holds ((side, pose), ...) for this tick of double support, or None: `q_meas` (nq,)
        the measured configuration, `measured` the soles' placements at it [left, right] if known (else they
        are computed when needed), `holds` the held ones ((R, p) per side, the controller's contact targets),
        `loads` [N] the soles' normal forces."""
        if self._base[0] != 0.0:  # (the offsets taken: a check every `every` ticks)
            self._wait += 1
            if self._wait < self.every:
                return None
        self._wait = 0
        (Rm_l, pm_l), (Rm_r, pm_r) = self.measure(q_meas) if measured is None else measured
        (Rh_l, ph_l), (Rh_r, ph_r) = holds
        out = self._out
        if not _support_slip(
            Rm_l, pm_l, Rm_r, pm_r, Rh_l, ph_l, Rh_r, ph_r, loads[0], loads[1], self.params, self._base, out
        ):
            return None
        self.moves += 1
        yaw, dx, dy, cx, cy = out.tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        Rz = np.array(((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0)))
        new = []
        for side, (Rh, ph) in zip(SIDES, holds, strict=True):
            rx, ry = float(ph[0]) - cx, float(ph[1]) - cy
            p = np.array((cx + dx + c * rx - s * ry, cy + dy + s * rx + c * ry, float(ph[2])))
            new.append((side, pin.SE3(Rz @ Rh, p)))
        return tuple(new)
