"""The controller's robot model over pinocchio: a free-flyer model built once from the URDF and its config.

Conventions (pinocchio's): q = [p_world_base (3), quat_world_base (x, y, z, w), joints (nj)] (nq = nj + 7);
v = [v_base in the base frame (3), ω_base in the base frame (3), joint rates (nj)] (nv = nj + 6).
Joint order is the config's `joints`, which must equal the URDF (pinocchio) order.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pinocchio as pin

from wbc.config import SIDES, RobotConfig, load_config
from wbc.errors import ConfigError, ModelError

log = logging.getLogger(__name__)

WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class RobotModel:
    """Constant model plus one scratch `data`. Set up once; the per-tick calls reuse `data`.

    Attributes: `model`, `data` (pinocchio), `config`, `joint_names` (nj,), `nq`, `nv`, `nj`,
    `q_lower`/`q_upper` (nj,) [rad], `v_max` (nj,) [rad/s], `tau_max` (nj,) [N·m], `mass` [kg],
    `sole_frame_id` {side: frame id}, `q_nominal` (nq,) (standing on the floor, z = 0).
    """

    def __init__(self, config: RobotConfig | str | Path):
        self.config = config if isinstance(config, RobotConfig) else load_config(config)
        cfg = self.config
        try:
            model = pin.buildModelFromUrdf(str(cfg.urdf_path), pin.JointModelFreeFlyer())
        except (RuntimeError, ValueError) as exc:
            raise ModelError(f"{cfg.urdf_path}: pinocchio could not build a model: {exc}") from exc
        urdf_joints = tuple(model.names[i] for i in range(2, model.njoints))
        missing = [j for j in cfg.joints if j not in urdf_joints]
        if missing:
            raise ConfigError(
                f"{cfg.source}: joints {missing} are not in the URDF {cfg.urdf_path.name}; "
                f"its actuated joints are: {list(urdf_joints)}"
            )
        if urdf_joints != cfg.joints:
            extra = [j for j in urdf_joints if j not in cfg.joints]
            raise ConfigError(
                f"{cfg.source}: `joints` must list every actuated URDF joint in URDF order; "
                f"missing {extra}; expected order: {list(urdf_joints)}"
            )
        for i in range(2, model.njoints):
            if model.joints[i].nq != 1 or model.joints[i].nv != 1:
                raise ModelError(f"{cfg.urdf_path}: joint {model.names[i]} is not a 1-DoF joint")
        if not model.existFrame(cfg.root_link):
            raise ConfigError(f"{cfg.source}: [urdf] root_link {cfg.root_link!r} is not a link of the URDF")

        self.sole_frame_id: dict[str, int] = {}
        for side in SIDES:
            sole = cfg.soles[side]
            if sole.parent is not None:
                if not model.existFrame(sole.parent):
                    raise ConfigError(
                        f"{cfg.source}: [soles.{side}] parent {sole.parent!r} is not a link of the URDF "
                        f"{cfg.urdf_path.name}"
                    )
                if model.existFrame(sole.frame):
                    raise ConfigError(
                        f"{cfg.source}: [soles.{side}] frame {sole.frame!r} already exists in the URDF; "
                        "drop `parent`/`offset` to use it as it is"
                    )
                parent = model.frames[model.getFrameId(sole.parent)]
                placement = parent.placement * pin.SE3(np.eye(3), sole.offset)
                fid = model.addFrame(
                    pin.Frame(
                        sole.frame,
                        parent.parentJoint,
                        model.getFrameId(sole.parent),
                        placement,
                        pin.FrameType.OP_FRAME,
                    )
                )
            else:
                if not model.existFrame(sole.frame):
                    raise ConfigError(
                        f"{cfg.source}: [soles.{side}] frame {sole.frame!r} is not in the URDF "
                        f"{cfg.urdf_path.name}; give `parent` and `offset` to add it"
                    )
                fid = model.getFrameId(sole.frame)
            self.sole_frame_id[side] = fid

        self.model = model
        self.data = model.createData()
        self.joint_names = cfg.joints
        self.nq, self.nv, self.nj = model.nq, model.nv, model.nq - 7
        self.q_lower = model.lowerPositionLimit[7:].copy()
        self.q_upper = model.upperPositionLimit[7:].copy()
        self.v_max = model.velocityLimit[6:].copy()
        self.tau_max = model.effortLimit[6:].copy()
        self.mass = float(pin.computeTotalMass(model))
        self.joint_index = {name: i for i, name in enumerate(self.joint_names)}  # index into joint arrays
        self.q_nominal = self._standing(self.joints_vector(cfg.nominal))

    # -- configuration helpers -------------------------------------------------------------------

    def joints_vector(self, values: dict[str, float], default: np.ndarray | None = None) -> np.ndarray:
        """A (nj,) vector from a {joint name: value} mapping; unknown names are an error."""
        out = np.zeros(self.nj) if default is None else np.array(default, dtype=float)
        for name, value in values.items():
            if name not in self.joint_index:
                raise ConfigError(
                    f"unknown joint {name!r}; joints of {self.config.name}: {list(self.joint_names)}"
                )
            out[self.joint_index[name]] = value
        return out

    def indices(self, names: tuple[str, ...] | list[str]) -> np.ndarray:
        """Indices into the joint arrays (nj,) of the given joint names."""
        unknown = [n for n in names if n not in self.joint_index]
        if unknown:
            raise ConfigError(
                f"unknown joints {unknown}; joints of {self.config.name}: {list(self.joint_names)}"
            )
        return np.array([self.joint_index[n] for n in names], dtype=int)

    def _standing(self, theta: np.ndarray) -> np.ndarray:
        """q with joints `theta`, base upright, lowered so the lower sole touches z = 0."""
        q = pin.neutral(self.model)
        q[7:] = theta
        pin.framesForwardKinematics(self.model, self.data, q)
        z = min(self.data.oMf[f].translation[2] for f in self.sole_frame_id.values())
        q[2] -= z
        return q

    def standing(self, theta: np.ndarray) -> np.ndarray:
        """Public form of `_standing`: q for joint angles `theta` (nj,) with the soles on the floor."""
        return self._standing(np.asarray(theta, dtype=float))

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.05) -> np.ndarray:
        """A random q: base anywhere within 1 m, random orientation, joints uniform within limits."""
        q = np.empty(self.nq)
        q[:3] = rng.uniform(-1.0, 1.0, 3)
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        span = self.q_upper - self.q_lower
        q[7:] = rng.uniform(self.q_lower + margin * span, self.q_upper - margin * span)
        return q

    # -- kinematics ------------------------------------------------------------------------------

    def update(self, q: np.ndarray) -> None:
        """Forward kinematics, frame placements, joint Jacobians and CoM at q, into `data`."""
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        pin.centerOfMass(self.model, self.data, q, False)

    def p_world_com(self) -> np.ndarray:
        """CoG position (Eq. 2) [m], (3,), after `update`."""
        return self.data.com[0].copy()

    def J_com(self, q: np.ndarray) -> np.ndarray:
        """World-frame CoG Jacobian of the free-flyer model, (3, nv) [m/rad]."""
        return pin.jacobianCenterOfMass(self.model, self.data, q, False).copy()

    def T_world_frame(self, frame_id: int) -> pin.SE3:
        """Frame placement after `update`."""
        return self.data.oMf[frame_id]

    def J_frame(self, frame_id: int, reference: pin.ReferenceFrame = WORLD_ALIGNED) -> np.ndarray:
        """Frame Jacobian (6, nv), [linear; angular], after `update` (default: origin at the frame, world axes)."""
        return pin.getFrameJacobian(self.model, self.data, frame_id, reference)

    def sole_sensors_world(self, side: str) -> np.ndarray:
        """World positions (4, 3) [m] of a sole's pressure-sensor points, after `update`."""
        T = self.data.oMf[self.sole_frame_id[side]]
        return (T.rotation @ self.config.soles[side].sensors.T).T + T.translation

    def integrate(self, q: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
        """q ⊕ v·dt on the configuration manifold."""
        return pin.integrate(self.model, q, v * dt)
