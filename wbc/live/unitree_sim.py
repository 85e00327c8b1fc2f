"""`wbc sim-robot --link dds`: the MuJoCo robot behind the Unitree G1's low-level DDS topics and types.

It stands in for the robot where `UnitreeG1` (``wbc live --robot-link dds://…``) expects it: it takes
``LowCmd_`` on ``rt/lowcmd`` and publishes ``LowState_`` on ``rt/lowstate`` every period, in real time
(`SimRobotServer`'s schedule). Each period it applies the newest command with a valid CRC through the
robot's motor law, per motor slot of the config's ``[unitree]`` table,

    τ = kp (q_cmd − q) + kd (dq_cmd − dq) + tau,   clamped to the URDF effort limits,

with the command's own kp, kd and tau (a slot with mode 0 gets no torque). Commands with a wrong CRC are
counted (``bad_crc``) and ignored. Before the first command it holds the nominal pose with the config's stiff
servo gains (``[[servo]]``), as the robot's own controller or a gantry holds a robot before low-level
control takes over: the table's soft gains alone do not hold a standing robot upright (two G1 ankles at kp
80 are below m·g·h ≈ 195 N·m/rad, and it topples within 4 s). The state it publishes is what the
G1 reports: joint angles, rates, accelerations (the rates' change over the period), torque estimates (the
actuators' torques), the IMU (orientation, gyro, specific force, roll-pitch-yaw); no foot force.
``mode_machine`` is the table's ``sim_mode_machine``, ``tick`` the simulated milliseconds.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np

from wbc.live.dds import TOPIC_LOWCMD, TOPIC_LOWSTATE, DdsLink, LowCmd_, LowState_, RawTopic
from wbc.live.sim_robot import SimRobotServer
from wbc.live.unitree import TICK_SECONDS, MotorMap, _rpy
from wbc.live.unitree_wire import LOW_CMD_LAYOUT, LOW_STATE, LOW_STATE_LAYOUT, message_crc, received
from wbc.model import RobotModel
from wbc.sim import GRAVITY

log = logging.getLogger(__name__)


class DdsSimRobotServer(SimRobotServer):
    """A simulated robot behind the unitree_hg DDS topics (see the module docstring).

    Args:
        robot: the robot model (its config needs a ``[unitree]`` table).
        link: DDS domain and network interface.
        rate: state rate [Hz]; timestep: physics step [s]; the fall criterion and clock as `SimRobotServer`.
    """

    def __init__(
        self,
        robot: RobotModel,
        link: DdsLink,
        rate: float = 500.0,
        timestep: float | None = None,
        *,
        fall_height_fraction: float = 0.6,
        fall_tilt_deg: float = 45.0,
        spin: float = 200e-6,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.motors = MotorMap(robot)
        self._setup(robot, rate, timestep, fall_height_fraction, fall_tilt_deg, spin, clock, motor_law=True)
        self.link = link
        participant = link.participant()
        self._participant = participant
        self._cmd_topic = RawTopic(participant, TOPIC_LOWCMD, LowCmd_, write=False, read=True, depth=16)
        self._state_topic = RawTopic(participant, TOPIC_LOWSTATE, LowState_, write=True, read=False)
        self.stats.update({"received": 0, "commands": 0, "bad_crc": 0, "malformed": 0, "non_finite": 0})
        self.stats.update({"states_sent": 0})
        self._state = np.zeros((), LOW_STATE)
        self._state["version"] = (1, 0)
        self._state["mode_machine"] = self.motors.cfg.sim_mode_machine
        self._state["mode_pr"] = self.motors.cfg.mode_pr
        self._state["motor_state"]["mode"][: self.motors.n] = 1
        self._qvel_prev: np.ndarray | None = None
        self._t_prev = 0.0
        self._hold_nominal()

    @property
    def url(self) -> str:
        return self.link.url

    def _hold_nominal(self) -> None:
        self.plant.set_targets(self.robot.q_nominal[7:])  # (the config's servo gains)

    def _receive(self) -> None:
        newest = None
        for rec in received(LOW_CMD_LAYOUT, self._cmd_topic.take(), self.stats):
            mc = rec["motor_cmd"][: self.motors.n]
            if not all(np.isfinite(mc[f]).all() for f in ("q", "dq", "tau", "kp", "kd")):
                self.stats["non_finite"] += 1
                continue
            newest = mc
            self.stats["commands"] += 1
        if newest is None:
            return
        m = self.motors
        on = newest["mode"] == 1  # a disabled motor (mode 0) applies no torque
        q = m.to_joints(newest["q"].astype(float))
        dq = m.to_joints(newest["dq"].astype(float))
        tau = m.to_joints(np.where(on, newest["tau"], 0.0))
        kp = m.to_joints(np.where(on, newest["kp"], 0.0))
        kd = m.to_joints(np.where(on, newest["kd"], 0.0))
        self.plant.set_motor_commands(q, dq, tau, kp, kd)

    def _send_state(self, now: float) -> None:
        plant, m, st = self.plant, self.motors, self._state
        d = plant.data
        qvel = d.qvel.copy()
        elapsed = plant.time - self._t_prev
        acc = (
            np.zeros_like(qvel)
            if self._qvel_prev is None or elapsed <= 0
            else (qvel - self._qvel_prev) / elapsed
        )
        self._qvel_prev, self._t_prev = qvel, plant.time
        quat = d.qpos[3:7]
        R = d.xmat[plant.root_body].reshape(3, 3)
        lin = acc[:3].copy()
        lin[2] += GRAVITY
        ms = st["motor_state"]
        idx = plant.map
        ms["q"][: m.n] = m.to_slots(d.qpos[idx.qpos_index])
        ms["dq"][: m.n] = m.to_slots(qvel[idx.qvel_index])
        ms["ddq"][: m.n] = m.to_slots(acc[idx.qvel_index])
        ms["tau_est"][: m.n] = m.to_slots(d.actuator_force[idx.ctrl_index])
        imu = st["imu_state"]
        imu["quaternion"] = quat
        imu["gyroscope"] = qvel[3:6]
        imu["accelerometer"] = R.T @ lin
        imu["rpy"] = _rpy(quat)
        st["tick"] = int(round(plant.time / TICK_SECONDS)) & 0xFFFFFFFF
        st["crc"] = message_crc(st)
        try:
            self._state_topic.write(LOW_STATE_LAYOUT.to_cdr(st))
            self.stats["states_sent"] += 1
        except Exception:  # noqa: BLE001 - a failed publish is counted, the physics goes on
            self.stats["send_errors"] += 1

    def close(self) -> None:
        pass
