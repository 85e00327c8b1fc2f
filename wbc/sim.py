"""The simulated plant: a MuJoCo scene generated from the robot's URDF and config with `mujoco.MjSpec`.

The scene has a floor, a free joint on the root link, one position servo per joint (kp, kd, armature and
damping from the config, torque limited by the URDF effort), and per sole four contact spheres, each with
a touch sensor: the four pressure sensors of paper Eq. 1. The URDF's own collision geometry is dropped, so
the feet touch the floor only at the sensors, as on a robot whose soles carry four load cells.

`StateMap` is the one place where pinocchio's q/v and MuJoCo's qpos/qvel are converted
(quaternion x, y, z, w vs w, x, y, z; base linear velocity in the base frame vs the world frame;
URDF joint order vs MuJoCo's joint order).
"""

from __future__ import annotations

import logging
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from wbc.balance import SupportPolygon
from wbc.config import SIDES
from wbc.errors import ModelError
from wbc.model import RobotModel
from wbc.state import FootReading

log = logging.getLogger(__name__)

GRAVITY = 9.81
# Collision bits: robot contact spheres (2) touch only the floor (1), never each other.
_FLOOR_BITS = (1, 2)
_SPHERE_BITS = (2, 1)


def _resolve_package(filename: str, package_dirs: tuple[Path, ...], urdf_dir: Path) -> str:
    m = re.match(r"package://([^/]+)/(.*)", filename)
    if m is None:
        path = Path(filename)
        return str(path if path.is_absolute() else urdf_dir / path)
    for base in package_dirs:
        candidate = base / m.group(1) / m.group(2)
        if candidate.exists():
            return str(candidate)
    raise ModelError(
        f"cannot resolve mesh {filename!r}: no folder {m.group(1)!r} in {list(map(str, package_dirs))}"
    )


def urdf_for_mujoco(robot: RobotModel, visual: bool) -> str:
    """The URDF text prepared for MuJoCo: collision geometry and transmissions dropped, mesh paths absolute."""
    cfg = robot.config
    tree = ET.parse(cfg.urdf_path)
    root = tree.getroot()
    for tag in ("transmission", "gazebo"):
        for el in root.findall(tag):
            root.remove(el)
    for link in root.findall("link"):
        for el in link.findall("collision"):
            link.remove(el)
        for el in link.findall("visual"):
            mesh = el.find("geometry/mesh")
            if not visual:
                link.remove(el)
            elif mesh is not None:
                mesh.set(
                    "filename",
                    _resolve_package(mesh.get("filename", ""), cfg.package_dirs, cfg.urdf_path.parent),
                )
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(
        ext,
        "compiler",
        strippath="false",
        fusestatic="false",
        discardvisual="false",
        balanceinertia="false",
        inertiafromgeom="false",
        angle="radian",
    )
    return ET.tostring(root, encoding="unicode")


def read_stl(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (F, 3) of a binary or ASCII STL file, shared corners merged."""
    data = Path(path).read_bytes()
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if n >= 0 and len(data) == 84 + 50 * n:  # binary: normal, 3 corners, attribute per triangle
        rec = np.frombuffer(
            data, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), count=n, offset=84
        )
        corners = rec["v"].reshape(-1, 3).astype(np.float64)
    else:
        text = data.decode("ascii", errors="replace").split()
        values = [text[i + 1 : i + 4] for i, w in enumerate(text) if w == "vertex"]
        corners = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    verts, inverse = np.unique(corners, axis=0, return_inverse=True)
    return verts, inverse.reshape(-1, 3).astype(np.int32)


def simplify_meshes(spec: mujoco.MjSpec, fraction: float) -> int:
    """Replace the spec's STL meshes by decimated copies keeping about `fraction` of their triangles (the
    `fast-simplification` package, quadric edge collapse), in their own frames and scales. For rendering only:
    software OpenGL spends its time on the faces (the G1's 290k). Returns the triangles kept in all."""
    try:
        import fast_simplification
    except ImportError:  # (a dependency; without it the full meshes are rendered)
        log.info("fast-simplification is not installed: the video renders the full meshes")
        return -1
    kept = 0
    for mesh in spec.meshes:
        if not mesh.file.lower().endswith(".stl") or not Path(mesh.file).is_file():
            continue
        verts, faces = read_stl(mesh.file)
        if len(faces) > 200:
            verts, faces = fast_simplification.simplify(verts, faces, target_reduction=1.0 - fraction)
        mesh.file = ""
        mesh.uservert = np.asarray(verts, dtype=np.float64).ravel().tolist()
        mesh.userface = np.asarray(faces, dtype=np.int32).ravel().tolist()
        kept += len(faces)
    return kept


def build_spec(
    robot: RobotModel,
    visual: bool = False,
    timestep: float = 0.002,
    mesh_fraction: float = 1.0,
    motor_law: bool = False,
) -> mujoco.MjSpec:
    """The MuJoCo scene (floor, free joint, servos, sole contact spheres and pressure sensors) as an MjSpec.

    `motor_law`: the actuators apply a motor's PD law with per-command gains (`Plant.set_motor_commands`)
    instead of position servos with the config's fixed gains."""
    cfg = robot.config
    try:
        spec = mujoco.MjSpec.from_string(urdf_for_mujoco(robot, visual))
    except ValueError as exc:
        raise ModelError(f"{cfg.urdf_path}: MuJoCo could not load the URDF: {exc}") from exc
    if visual and mesh_fraction < 1.0:
        simplify_meshes(spec, mesh_fraction)
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    for geom in spec.geoms:  # what is left from the URDF is visual only
        geom.contype, geom.conaffinity, geom.group = 0, 0, 2

    spec.body(cfg.root_link).add_freejoint(name="root")
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0.0, 0.0, 0.05],
        contype=_FLOOR_BITS[0],
        conaffinity=_FLOOR_BITS[1],
        friction=[1.0, 0.005, 0.0001],
        rgba=[0.55, 0.6, 0.65, 1.0],
    )
    spec.worldbody.add_light(pos=[0, 0, 3.0], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])

    for side in SIDES:
        sole = cfg.soles[side]
        if sole.parent is not None:
            body_name, offset = sole.parent, sole.offset
        else:
            body_name, offset = sole.frame, np.zeros(3)
        body = spec.body(body_name)
        if body is None:
            raise ModelError(
                f"{cfg.source}: [soles.{side}] frame {sole.frame!r} must be a URDF link or have a `parent` link"
            )
        body.add_site(name=f"{side}_sole", pos=offset.tolist(), size=[0.005, 0.005, 0.005], group=3)
        r = sole.sensor_radius
        for k, p in enumerate(sole.sensors):
            centre = (offset + p + np.array([0.0, 0.0, r])).tolist()
            body.add_geom(
                name=f"{side}_sensor_{k}",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[r, 0, 0],
                pos=centre,
                contype=_SPHERE_BITS[0],
                conaffinity=_SPHERE_BITS[1],
                condim=3,
                friction=[1.0, 0.005, 0.0001],
                rgba=[0.9, 0.3, 0.2, 1.0],
                group=1,
            )
            body.add_site(name=f"{side}_sensor_{k}", pos=centre, size=[1.6 * r, 0, 0], group=3)
            spec.add_sensor(
                name=f"{side}_pressure_{k}",
                type=mujoco.mjtSensor.mjSENS_TOUCH,
                objtype=mujoco.mjtObj.mjOBJ_SITE,
                objname=f"{side}_sensor_{k}",
            )

    for name in robot.joint_names:
        servo = cfg.servos[name]
        joint = spec.joint(name)
        joint.armature = servo.armature
        joint.damping = [servo.damping, 0.0, 0.0]  # MuJoCo 4: linear coefficient first
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        i = robot.joint_index[name]
        if (
            motor_law
        ):  # force = ctrl − kp q − kd q̇, ctrl = kp q_cmd + kd q̇_cmd + τ_ff (the velocity term implicit)
            act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
            act.gainprm = [1.0] + [0.0] * 9
            act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            act.biasprm = [0.0, -servo.kp, -servo.kd] + [0.0] * 7
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        else:
            act.set_to_position(kp=servo.kp, kv=servo.kd)
            act.ctrlrange = [robot.q_lower[i], robot.q_upper[i]]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        if robot.tau_max[i] > 0:
            act.forcerange = [-robot.tau_max[i], robot.tau_max[i]]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return spec


class StateMap:
    """The one place that converts pinocchio q/v to MuJoCo qpos/qvel and back, and joint order for ctrl."""

    def __init__(self, robot: RobotModel, mj_model: mujoco.MjModel):
        root = mj_model.joint("root")
        if root.type[0] != mujoco.mjtJoint.mjJNT_FREE or mj_model.jnt_qposadr[root.id] != 0:
            raise ModelError("the MuJoCo scene must have the free joint 'root' first")
        ids = [mj_model.joint(name).id for name in robot.joint_names]
        self.qpos_index = mj_model.jnt_qposadr[ids].copy()  # qpos[qpos_index[i]] is pinocchio joint i
        self.qvel_index = mj_model.jnt_dofadr[ids].copy()
        act = [mj_model.actuator(name).id for name in robot.joint_names]
        self.ctrl_index = np.array(act, dtype=int)
        self.nq_mj, self.nv_mj = mj_model.nq, mj_model.nv

    def qpos_from_q(self, q: np.ndarray) -> np.ndarray:
        qpos = np.empty(self.nq_mj)
        qpos[:3] = q[:3]
        qpos[3] = q[6]
        qpos[4:7] = q[3:6]
        qpos[self.qpos_index] = q[7:]
        return qpos

    def q_from_qpos(self, qpos: np.ndarray) -> np.ndarray:
        """pinocchio q from MuJoCo qpos; also for a stack of them (..., nq_mj) -> (..., nq)."""
        q = np.empty((*qpos.shape[:-1], len(self.qpos_index) + 7))
        q[..., :3] = qpos[..., :3]
        q[..., 3:6] = qpos[..., 4:7]
        q[..., 6] = qpos[..., 3]
        q[..., 7:] = qpos[..., self.qpos_index]
        return q

    @staticmethod
    def _R_world_base(quat_wxyz: np.ndarray) -> np.ndarray:
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, quat_wxyz)
        return R.reshape(3, 3)

    def qvel_from_v(self, qpos: np.ndarray, v: np.ndarray) -> np.ndarray:
        qvel = np.empty(self.nv_mj)
        qvel[:3] = self._R_world_base(qpos[3:7]) @ v[:3]  # MuJoCo: world-frame linear velocity
        qvel[3:6] = v[3:6]  # both: angular velocity in the base frame
        qvel[self.qvel_index] = v[6:]
        return qvel

    def v_from_qvel(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        v = np.empty(len(self.qvel_index) + 6)
        v[:3] = self._R_world_base(qpos[3:7]).T @ qvel[:3]
        v[3:6] = qvel[3:6]
        v[6:] = qvel[self.qvel_index]
        return v


class Plant:
    """MuJoCo simulation of one robot, stepped at `timestep` [s], commanded with joint position targets."""

    def __init__(
        self,
        robot: RobotModel,
        visual: bool = False,
        timestep: float = 0.002,
        mesh_fraction: float = 1.0,
        motor_law: bool = False,
    ):
        """`visual`: with the URDF's visual meshes (for video), decimated to `mesh_fraction` of their faces.
        `motor_law`: actuators as motors with per-command gains (`set_motor_commands`), see `build_spec`."""
        self.robot = robot
        self.motor_law = motor_law
        self.spec = build_spec(
            robot, visual=visual, timestep=timestep, mesh_fraction=mesh_fraction, motor_law=motor_law
        )
        try:
            self.model = self.spec.compile()
        except ValueError as exc:
            raise ModelError(f"MuJoCo could not compile the scene for {robot.config.name}: {exc}") from exc
        self.data = mujoco.MjData(self.model)
        self.map = StateMap(robot, self.model)
        self.dt = timestep
        m = self.model
        self.sensor_adr = {
            s: np.array([m.sensor_adr[m.sensor(f"{s}_pressure_{k}").id] for k in range(4)]) for s in SIDES
        }
        self.sensor_site = {s: np.array([m.site(f"{s}_sensor_{k}").id for k in range(4)]) for s in SIDES}
        self.sole_site = {s: m.site(f"{s}_sole").id for s in SIDES}
        self.foot_geoms = {s: {m.geom(f"{s}_sensor_{k}").id for k in range(4)} for s in SIDES}
        self._all_adr = np.concatenate([self.sensor_adr[s] for s in SIDES])  # (8,) left then right
        self._all_site = np.concatenate([self.sensor_site[s] for s in SIDES])
        self.root_body = m.body(robot.config.root_link).id
        self.reset()

    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self, q: np.ndarray | None = None) -> None:
        """Put the robot at q (default: nominal standing pose) at rest, servos holding its joint angles."""
        q = self.robot.q_nominal if q is None else q
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.map.qpos_from_q(q)
        self.set_targets(q[7:])
        mujoco.mj_forward(self.model, self.data)

    def set_targets(self, theta: np.ndarray) -> None:
        """Servo position targets (nj,) [rad] in the robot's joint order (with `motor_law`: the config's
        servo gains, no velocity target)."""
        if self.motor_law:
            servos = [self.robot.config.servos[n] for n in self.robot.joint_names]
            kp = np.array([s.kp for s in servos])
            kd = np.array([s.kd for s in servos])
            zero = np.zeros(self.robot.nj)
            self.set_motor_commands(theta, zero, zero, kp, kd)
            return
        self.data.ctrl[self.map.ctrl_index] = theta

    def set_motor_commands(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, kp: np.ndarray, kd: np.ndarray
    ) -> None:
        """The motor law τ = kp (q − θ) + kd (dq − θ̇) + tau per joint (nj,) [rad, rad/s, N·m, N·m/rad,
        N·m·s/rad], clamped to the URDF effort limits (a `motor_law` plant only)."""
        if not self.motor_law:
            raise ModelError("set_motor_commands needs a Plant built with motor_law=True")
        idx = self.map.ctrl_index
        self.model.actuator_biasprm[idx, 1] = -kp
        self.model.actuator_biasprm[idx, 2] = -kd
        self.data.ctrl[idx] = kp * q + kd * dq + tau

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    def q(self) -> np.ndarray:
        return self.map.q_from_qpos(self.data.qpos)

    def v(self) -> np.ndarray:
        return self.map.v_from_qvel(self.data.qpos, self.data.qvel)

    def p_world_com(self) -> np.ndarray:
        return self.data.subtree_com[self.root_body].copy()

    def base_height(self) -> float:
        return float(self.data.qpos[2])

    # -- pressure sensors (paper Eq. 1) ---------------------------------------------------------

    def foot(self, side: str) -> FootReading:
        return FootReading(
            forces=self.data.sensordata[self.sensor_adr[side]].copy(),
            points=self.data.site_xpos[self.sensor_site[side]].copy(),
        )

    def feet(self) -> list[FootReading]:
        """Both soles' sensor read-outs, [left, right] (one read of the 8 sensors and their points)."""
        forces = self.data.sensordata[self._all_adr]
        points = self.data.site_xpos[self._all_site]
        return [FootReading(forces[:4], points[:4]), FootReading(forces[4:], points[4:])]

    def read_soles(
        self, threshold: float = 1e-6, min_force: float | None = None
    ) -> tuple[list[FootReading], np.ndarray | None, list[str]]:
        """`feet()`, `cop(threshold)` and `feet_in_contact(min_force)` from one read of the sensors."""
        if min_force is None:
            min_force = 0.02 * self.robot.mass * GRAVITY
        forces = self.data.sensordata[self._all_adr]
        points = self.data.site_xpos[self._all_site]
        f = forces.tolist()
        loads = (f[0] + f[1] + f[2] + f[3], f[4] + f[5] + f[6] + f[7])
        total = loads[0] + loads[1]
        zmp = None if total <= threshold else forces @ points[:, :2] / total
        loaded = [s for s, load in zip(SIDES, loads, strict=True) if load > min_force]
        return [FootReading(forces[:4], points[:4]), FootReading(forces[4:], points[4:])], zmp, loaded

    def cop(self, threshold: float = 1e-6, feet: list[FootReading] | None = None) -> np.ndarray | None:
        """CoP of both feet together (Eq. 1) (2,) [m], or None in flight."""
        feet = self.feet() if feet is None else feet
        forces = np.concatenate([f.forces for f in feet])
        total = float(forces.sum())
        if total <= threshold:
            return None
        return forces @ np.concatenate([f.points[:, :2] for f in feet]) / total

    def feet_in_contact(
        self, min_force: float | None = None, feet: list[FootReading] | None = None
    ) -> list[str]:
        """Sides whose sensors carry more than `min_force` [N] (default 2 % of the robot's weight)."""
        if min_force is None:
            min_force = 0.02 * self.robot.mass * GRAVITY
        feet = self.feet() if feet is None else feet
        return [s for s, f in zip(SIDES, feet, strict=True) if f.total > min_force]

    def support_polygon(self, sides: list[str] | None = None) -> SupportPolygon | None:
        """Convex hull of the sensor points of the feet in contact (or of `sides`), or None if none."""
        sides = self.feet_in_contact() if sides is None else sides
        if not sides:
            return None
        return SupportPolygon.from_points(np.vstack([self.foot(s).points[:, :2] for s in sides]))

    def contact_wrench_cop(self, side: str) -> np.ndarray | None:
        """CoP of one foot (2,) [m] from MuJoCo's full contact wrench (all contacts, forces and moments)."""
        force, moment = np.zeros(3), np.zeros(3)
        f6 = np.zeros(6)
        geoms = self.foot_geoms[side]
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if c.geom1 in geoms:
                sign = -1.0  # the contact force acts on geom2; the foot is geom1
            elif c.geom2 in geoms:
                sign = 1.0
            else:
                continue
            mujoco.mj_contactForce(self.model, self.data, i, f6)
            frame = c.frame.reshape(3, 3)
            f_world = sign * frame.T @ f6[:3]
            force += f_world
            moment += np.cross(c.pos, f_world) + sign * frame.T @ f6[3:]
        if force[2] <= 1e-9:
            return None
        # Point on z = 0 where the horizontal moment vanishes.
        return np.array([-moment[1] / force[2], moment[0] / force[2]])

    def push(self, force: np.ndarray, body: str | None = None) -> None:
        """Apply an external force [N] at a body's CoM (default the root) until changed; zeros to release."""
        bid = self.root_body if body is None else self.model.body(body).id
        self.data.xfrc_applied[bid, :3] = force
