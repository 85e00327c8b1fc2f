"""The `placo` backend: the same weighted stack built in `placo.KinematicsSolver`, as a cross-check.

placo solves for the step dq = v·dt with tasks A dq = b where b is the full error to its target, a soft
task adding weight·‖A dq − b‖² (weight on the squared residual). Our tasks A v ≈ b_v with cost w²‖·‖² map
onto placo exactly by giving each placo task the target that makes its b equal dt·b_v, and weight w²:

- CoG: target = c + dt·b_v (world); posture: target = θ + dt·b_v;
- frame (position rows world-aligned, orientation rows world): target position p + dt·R b_v,lin and
  target rotation exp(dt·R b_v,ang)·R, valid for frame tasks whose Jacobian is the plain local one
  (`log_jacobian=False`, e.g. contacts);
- damping·‖v‖² is placo's `problem.regularization` (the dt² factor is common to every term);
- joint position limits over dt and velocity limits are placo's own.

Only the weighted mode exists in placo (no strict priorities); CoG tasks restricted to a joint subset and
general inequalities have no placo counterpart and are rejected with a clear error.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np
import pinocchio as pin

from tasks.kinematic import CoGTask, FrameTask, PostureTask
from tasks.limits import JointPositionLimits, JointVelocityLimits
from wbc.errors import SolverError
from wbc.model import RobotModel
from wbc.qp import QPInfo, TaskStack
from wbc.state import KinematicState


def _urdf_without_geometry(robot: RobotModel) -> str:
    """placo always loads visual meshes; the kinematics need none, so they are stripped."""
    root = ET.parse(robot.config.urdf_path).getroot()
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    return re.sub(r"<\?xml[^>]*\?>", "", ET.tostring(root, encoding="unicode"))


class PlacoSolver:
    """`solve(state) -> v` (nv,) for a weighted `TaskStack`, computed by placo."""

    def __init__(self, robot: RobotModel, stack: TaskStack, dt: float, damping: float):
        try:
            import placo
        except ImportError as exc:  # pragma: no cover - placo is a dependency
            raise SolverError("the 'placo' backend needs the placo package (pip install placo)") from exc
        self.placo, self.robot, self.stack, self.dt = placo, robot, stack, dt
        self.wrapper = placo.RobotWrapper(
            str(robot.config.urdf_path), placo.Flags.ignore_collisions, _urdf_without_geometry(robot)
        )
        names = tuple(self.wrapper.model.names[2:])
        if names != robot.joint_names:
            raise SolverError(f"placo's joint order {names} differs from the model's {robot.joint_names}")
        self.solver = placo.KinematicsSolver(self.wrapper)
        self.solver.mask_fbase(False)
        self.solver.dt = dt
        self.solver.problem.regularization = damping
        self._tasks: dict[int, Any] = {}
        self.info = QPInfo()
        for b in stack.bounds:
            if isinstance(b, JointPositionLimits):
                self.solver.enable_joint_limits(True)
            elif isinstance(b, JointVelocityLimits):
                self.solver.enable_velocity_limits(True)
                for name, v in zip(robot.joint_names, b.v_max, strict=True):
                    self.wrapper.set_velocity_limit(name, float(v))
            else:
                raise SolverError(f"the placo backend cannot express the bounds {type(b).__name__}")
        if stack.inequalities:
            raise SolverError("the placo backend cannot express general inequalities (e.g. CoG in polygon)")
        if not any(isinstance(b, JointPositionLimits) for b in stack.bounds):
            self.solver.enable_joint_limits(False)

    def _placo_frame(self, frame_id: int) -> tuple[str, pin.SE3]:
        """The placo frame for one of our frames and the placement of ours in it (frames we added to the
        model, like G1's soles, are not in placo's model: their parent link is used with the offset)."""
        frame = self.robot.model.frames[frame_id]
        if frame.name in self.wrapper.frame_names():
            return frame.name, pin.SE3.Identity()
        parent = self.robot.model.frames[frame.parentFrame]
        return parent.name, parent.placement.actInv(frame.placement)

    def _placo_task(self, task, hard: bool, weight: float):
        key = id(task)
        t = self._tasks.get(key)
        if t is None:
            if isinstance(task, CoGTask):
                if task.columns is not None or len(task.axes) != 3:
                    raise SolverError(
                        f"the placo backend has no CoG task over a joint subset or axes ({task.name})"
                    )
                t = self.solver.add_com_task(np.zeros(3))
            elif isinstance(task, FrameTask):
                if task.log_jacobian or not task._all:
                    raise SolverError(
                        f"the placo backend needs frame task {task.name} with log_jacobian=False and all rows"
                    )
                t = self.solver.add_frame_task(self._placo_frame(task.frame_id)[0], np.eye(4))
            elif isinstance(task, PostureTask):
                t = self.solver.add_joints_task()
            else:
                raise SolverError(
                    f"the placo backend cannot express task {task.name} ({type(task).__name__})"
                )
            self._tasks[key] = t
        priority = "hard" if hard else "soft"
        if isinstance(task, FrameTask):
            t.configure(task.name, priority, weight, weight)
        else:
            t.configure(task.name, priority, weight)
        return t

    def solve(self, state: KinematicState) -> np.ndarray:
        dt = self.dt
        self.wrapper.state.q = state.q
        self.wrapper.update_kinematics()
        seen = set()
        items: list[tuple[Any, bool, float]] = [(c, True, 1.0) for c in self.stack.hard_contacts]
        items += [(e.task, False, e.weight**2) for e in self.stack.entries if e.weight > 0]
        for task, hard, weight in items:
            t = self._placo_task(task, hard, weight)
            seen.add(id(task))
            _, b = task.residual(state)
            if isinstance(task, CoGTask):
                t.target_world = state.p_world_com + dt * b
            elif isinstance(task, PostureTask):
                theta = state.q[7 + task.joint_ids] + dt * b
                t.set_joints(
                    {self.robot.joint_names[j]: float(v) for j, v in zip(task.joint_ids, theta, strict=True)}
                )
            else:
                T = state.data.oMf[task.frame_id]
                R = T.rotation
                target = pin.SE3(pin.exp3(dt * (R @ b[3:])) @ R, T.translation + dt * (R @ b[:3]))
                t.T_world_frame = (target * self._placo_frame(task.frame_id)[1].inverse()).homogeneous
        for key, t in list(self._tasks.items()):
            if key not in seen:  # a task with zero weight this tick
                self.solver.remove_task(t)
                del self._tasks[key]
        try:
            dq = self.solver.solve(False)
        except RuntimeError as exc:
            raise SolverError(f"placo could not solve the QP: {exc}") from exc
        self.info = QPInfo(backend_calls=1)
        return np.asarray(dq) / dt
