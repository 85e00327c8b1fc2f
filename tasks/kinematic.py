"""The whole-body tasks: CoG, foot contact, posture (imitation θ_K), frame pose."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from tasks import kernels
from tasks.base import ParamGain, ParamView, Task, bump_layout_epoch, param_array
from wbc.errors import ConfigError
from wbc.model import RobotModel
from wbc.state import KinematicState

LOCAL = pin.ReferenceFrame.LOCAL


class CoGTask(Task):
    """CoG tracking (Eqs. 2, 8-9): e = p_world_com − p_des [m], J = J_com (3, nv); b = v_des − gain·e.

    `axes` selects rows (e.g. (0, 1) for the horizontal CoG only). `v_des` [m/s] is the balance
    reference's desired CoG velocity (Eqs. 3-7), fed forward. `joints` (indices into the joint arrays)
    restricts J to those joints' columns (base and other joints zero): the upper-body CoG Jacobian of
    Eq. 14, "with pelvis as the base link", which equals Eq. 9's columns for joints that do not move the feet.
    """

    def __init__(
        self,
        gain: float = 10.0,
        axes: tuple[int, ...] = (0, 1, 2),
        name: str = "cog",
        joints: np.ndarray | None = None,
    ):
        # [gain, p_des (3), v_des (3)], kept in place (a compiled row program reads it: `tasks.program`)
        self._params = param_array(7)
        self._p_des, self._v_des = self._params[1:4], self._params[4:7]
        self.name, self.gain, self.axes = name, gain, np.asarray(axes, dtype=int)
        self.columns = None if joints is None else 6 + np.asarray(joints, dtype=int)
        self.acts_on_base = joints is None
        self._all_axes = tuple(axes) == (0, 1, 2)
        # the kept rows of J_com, as a slice (a view) when contiguous
        self._rows: slice | np.ndarray = self.axes
        a = self.axes
        if len(a) and np.array_equal(a, np.arange(a[0], a[0] + len(a))):
            self._rows = slice(int(a[0]), int(a[0]) + len(a))
        self._mask: np.ndarray | None = None  # (1, nv): 1 on the kept columns, built on first use

    gain = ParamGain()
    p_des = ParamView()  # the CoG target (3,) [m]
    v_des = ParamView()  # its velocity (3,) [m/s], fed forward

    def set_target(self, p_des: np.ndarray, v_des: np.ndarray | None = None) -> None:
        self._p_des[:] = p_des
        self._v_des[:] = 0.0 if v_des is None else v_des

    def error(self, state: KinematicState) -> np.ndarray:
        e = state.p_world_com - self.p_des
        return e if self._all_axes else e[self._rows]

    def jacobian(self, state: KinematicState) -> np.ndarray:
        J = state.J_com if self._all_axes else state.J_com[self._rows]
        if self.columns is None:
            return J
        nv = J.shape[1]
        if self._mask is None or self._mask.shape[1] != nv:
            self._mask = np.zeros((1, nv))
            self._mask[0, self.columns] = 1.0
        return J * self._mask  # (a new array; the other columns exactly 0)

    def feedforward(self, state: KinematicState) -> np.ndarray:
        return self.v_des if self._all_axes else self.v_des[self._rows]

    def residual(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        b = self.p_des - state.p_world_com  # v_des − gain·e in 3 operations (the same numbers)
        b *= self.gain
        b += self.v_des
        return self.jacobian(state), (b if self._all_axes else b[self._rows])

    def program(self) -> dict | None:
        from tasks.program import COG

        return {
            "kind": COG,
            "rows": len(self.axes),
            "params": self._params,
            "index": self.axes,
            "columns": self.columns,
        }

    def follow(self, other: CoGTask) -> None:
        """Take another CoG task's target (the upper-body CoG task follows the balance task)."""
        self._params[1:] = other._params[1:]


class FrameTask(Task):
    """6-D pose of a frame: e = log6(T_des⁻¹ T) in the frame (local) [m, rad]; J = Jlog6 · J_local."""

    def __init__(
        self,
        robot: RobotModel,
        frame: str | int,
        gain: float = 100.0,
        name: str | None = None,
        log_jacobian: bool = True,
    ):
        if isinstance(frame, str):
            if not robot.model.existFrame(frame):
                raise ConfigError(f"unknown frame {frame!r} for robot {robot.config.name}")
            frame = robot.model.getFrameId(frame)
        self.frame_id = int(frame)
        self.name = name or robot.model.frames[self.frame_id].name
        # [gain, R_des row by row (9), p_des (3)], kept in place (a compiled row program reads it)
        self._params = param_array(13)
        self._R_des, self._p_des = self._params[1:10].reshape(3, 3), self._params[10:13]
        self.gain = gain
        # Jlog6 makes J the exact derivative of the log6 error; at zero error Jlog6 = I, so a task held at
        # its target (a contact) may skip it (log_jacobian=False) and use the local frame Jacobian.
        self.log_jacobian = log_jacobian
        # the rows come from one compiled kernel over data.J (`tasks.kernels`), loaded now rather than at a tick
        self._columns = kernels.supporting_columns(robot.model, robot.model.frames[self.frame_id].parentJoint)
        kernels.warm_up()
        self.set_target(pin.SE3.Identity())
        self.set_mask(np.ones(6, dtype=bool))

    gain = ParamGain()

    def set_target(self, T_des: pin.SE3) -> None:
        self.T_des = pin.SE3(T_des)
        self._R_des[:] = self.T_des.rotation
        self._p_des[:] = self.T_des.translation

    def hold(self, state: KinematicState) -> None:
        """Target = where the frame is now."""
        self.set_target(state.T_world_frame(self.frame_id))

    def target_views(self) -> tuple[np.ndarray, np.ndarray]:
        """(R_des (3, 3), p_des (3,) [m]): views of the target, current after every `set_target`."""
        return self._R_des, self._p_des

    def _delta(self, state: KinematicState) -> pin.SE3:
        return self.T_des.actInv(state.oMf[self.frame_id])

    def error(self, state: KinematicState) -> np.ndarray:
        e = pin.log6(self._delta(state)).vector
        return e if self._all else e[self.mask]

    def jacobian(self, state: KinematicState) -> np.ndarray:
        J = pin.getFrameJacobian(state.model, state.data, self.frame_id, LOCAL)
        if self.log_jacobian:
            J = pin.Jlog6(self._delta(state)) @ J
        return J if self._all else J[self.mask]

    def residual(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        fid = self.frame_id
        if kernels.AVAILABLE:
            R, p = state.frame_views(fid)
            J, b = np.empty((6, state.J_world.shape[1])), np.empty(6)
            kernels.frame_rows_local(
                R,
                p,
                self._R_des,
                self._p_des,
                state.J_world,
                self._columns,
                self.gain,
                self.log_jacobian,
                J,
                b,
            )
            return (J, b) if self._all else (J[self._rows], b[self._rows])
        delta = self.T_des.actInv(state.oMf[fid])  # (`_delta`, inlined) once for both e and J
        J = pin.getFrameJacobian(state.model, state.data, fid, LOCAL)
        if self.log_jacobian:
            J = pin.Jlog6(delta) @ J
        b = pin.log6(delta).vector
        b *= -self.gain
        return (J, b) if self._all else (J[self._rows], b[self._rows])

    def program(self) -> dict | None:
        from tasks.program import FRAME

        rows = np.flatnonzero(self.mask)
        return {
            "kind": FRAME,
            "rows": len(rows),
            "params": self._params,
            "frame": self.frame_id,
            "log_jacobian": self.log_jacobian,
            "index": self._columns,
            "index2": rows,
        }

    def set_mask(self, mask: np.ndarray) -> None:
        """Rows kept, [linear xyz, angular xyz] (e.g. orientation only: [0, 0, 0, 1, 1, 1])."""
        bump_layout_epoch()
        self.mask = np.asarray(mask, dtype=bool)
        self._all = bool(self.mask.all())
        rows = np.flatnonzero(self.mask)
        # the kept rows as a slice when contiguous (a view, cheaper than boolean indexing)
        contiguous = len(rows) and np.array_equal(rows, np.arange(rows[0], rows[0] + len(rows)))
        self._rows: slice | np.ndarray = slice(int(rows[0]), int(rows[-1]) + 1) if contiguous else rows


class FootContactTask(FrameTask):
    """A sole held still where it touches the ground (Eq. 10: J_F v = 0, with drift feedback).

    Held at (near) zero error, so by default it uses the local frame Jacobian without Jlog6
    (`log_jacobian=False`); the difference is of the order of the drift error (~1e-8).
    """

    def __init__(self, robot: RobotModel, side: str, gain: float = 100.0, log_jacobian: bool = False):
        if side not in robot.sole_frame_id:
            raise ConfigError(f"unknown side {side!r}; valid: {sorted(robot.sole_frame_id)}")
        super().__init__(
            robot, robot.sole_frame_id[side], gain=gain, name=f"contact_{side}", log_jacobian=log_jacobian
        )
        self.side = side


class PostureTask(Task):
    """Imitation θ_K over a joint subset: e = θ − θ_K [rad], J = selection (m, nv), b = θ̇_K,ref − gain·e.

    This is the paper's feedback imitation θ̇_K = K(θ_K − θ) + θ̇_K,ref with K = `gain` [1/s].
    """

    def __init__(
        self,
        robot: RobotModel,
        joints: list[str] | tuple[str, ...] | None = None,
        gain: float = 10.0,
        name: str = "posture",
    ):
        names = robot.joint_names if joints is None else tuple(joints)
        self.joint_ids = robot.indices(names)  # into the joint arrays (nj,)
        m = len(self.joint_ids)
        # [gain, θ_des (m), θ̇_des (m)], kept in place (a compiled row program reads it)
        self._params = param_array(1 + 2 * m)
        self._theta_des, self._theta_dot_des = self._params[1 : 1 + m], self._params[1 + m :]
        self.name, self.gain = name, gain
        self.nv = robot.nv
        self._J = np.zeros((len(self.joint_ids), robot.nv))
        self._J[np.arange(len(self.joint_ids)), 6 + self.joint_ids] = 1.0
        self.selection = self.joint_ids  # a pure selection task: the solver adds it as a diagonal
        self._q_index: np.ndarray | slice = 7 + self.joint_ids
        self._pick: np.ndarray | slice = self.joint_ids
        ids = self.joint_ids
        if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):  # a slice is cheaper
            self._pick = slice(int(ids[0]), int(ids[0]) + len(ids))
            self._q_index = slice(7 + int(ids[0]), 7 + int(ids[0]) + len(ids))
        self._theta_des[:] = robot.q_nominal[7:][self.joint_ids]

    gain = ParamGain()
    theta_des = ParamView()  # θ_K over the task's joints (m,) [rad]
    theta_dot_des = ParamView()  # θ̇_K,ref over them (m,) [rad/s]

    def set_target(self, theta_all: np.ndarray, theta_dot_all: np.ndarray | None = None) -> None:
        """Targets given for all joints (nj,), the task keeps its subset."""
        self._theta_des[:] = np.asarray(theta_all, dtype=float)[self._pick]
        self._theta_dot_des[:] = 0.0 if theta_dot_all is None else np.asarray(theta_dot_all)[self._pick]

    def error(self, state: KinematicState) -> np.ndarray:
        return state.q[self._q_index] - self.theta_des

    def jacobian(self, state: KinematicState) -> np.ndarray:
        return self._J

    def residual(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        b = state.q[self._q_index] - self.theta_des
        b *= -self.gain
        b += self.theta_dot_des
        return self._J, b

    def feedforward(self, state: KinematicState) -> np.ndarray:
        return self.theta_dot_des

    def program(self) -> dict | None:
        from tasks.program import SELECTION

        return {
            "kind": SELECTION,
            "rows": len(self.joint_ids),
            "params": self._params,
            "index": 7 + self.joint_ids,
        }


class AngularMomentumTask(Task):
    """The body's centroidal angular momentum as an angular velocity: ω_G = L / (M h²) [rad/s], driven to
    `omega_des` (default 0). L = (A_G v)_angular, the angular rows of the centroidal momentum matrix (Orin &
    Goswami, "Centroidal momentum matrix of a humanoid robot", 2008; `pin.computeCentroidalMap`), M the
    robot's mass and h its nominal CoG height above the soles, so that one weight means the same on robots
    of different sizes; J = A_G[3:6] / (M h²) (3, nv).

    Why: the ZMP is p = c − (z_c/g) c̈ − L̇_⊥/(M g) (the inverted pendulum of Eqs. 3-5 with the angular
    momentum's rate), and the CoG task leaves the joints free to spin the body about the CoG: a fast torso or
    arm swing moves the ZMP as far as the CoG's own motion does. A rate task: no configuration error, no gain."""

    def __init__(self, robot: RobotModel, name: str = "angular_momentum"):
        self.name = name
        model = robot.model
        data = model.createData()
        p_com = pin.centerOfMass(model, data, robot.q_nominal)
        pin.framesForwardKinematics(model, data, robot.q_nominal)
        z_sole = min(float(data.oMf[f].translation[2]) for f in robot.sole_frame_id.values())
        self.mass = float(pin.computeTotalMass(model))
        self.height = float(p_com[2]) - z_sole
        self._scale = 1.0 / (self.mass * self.height**2)
        # [1 / (M h²), omega_des (3)], kept in place (a compiled row program reads it)
        self._params = param_array(4)
        self._params[0] = self._scale
        self._omega_des = self._params[1:4]

    omega_des = ParamView()  # the target ω_G (3,) [rad/s]

    def set_target(self, omega_des: np.ndarray) -> None:
        self._omega_des[:] = omega_des

    def error(self, state: KinematicState) -> np.ndarray:
        raise NotImplementedError(
            "AngularMomentumTask is a rate task: it has rows, not a configuration error"
        )

    def jacobian(self, state: KinematicState) -> np.ndarray:
        return state.A_G[3:6] * self._scale

    def program(self) -> dict | None:
        from tasks.program import CENTROIDAL

        return {"kind": CENTROIDAL, "rows": 3, "params": self._params}

    def residual(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        return self.jacobian(state), self.omega_des.copy()
