"""`InProcessRobot`: a MuJoCo plant in the controller's process, stepped one control period per command."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from wbc.config import SIDES
from wbc.errors import ConfigError
from wbc.live.interface import RobotInterface, RobotState
from wbc.sim import GRAVITY, Plant


class InProcessRobot(RobotInterface):
    """The `RobotInterface` of a `wbc.sim.Plant` in this process.

    `send_command` sets the servo targets (positions; MuJoCo's position servos take no velocity
    feed-forward) and advances the physics by one control period `control_dt` [s] (a whole number of
    plant steps); `read_state` returns the sample taken after that step, with the simulator's base
    position as `p_world_base`, the sensor points' world positions and the CoG (what only a simulator
    knows) and the actuators' torques as `tau`, stamped with the time of the read (the plant is never behind: the state
    watchdog of the loop cannot trip on it).
    """

    def __init__(
        self,
        plant: Plant,
        control_dt: float,
        clock: Callable[[], float] = time.monotonic,
        accelerations: bool = True,
    ) -> None:
        """`accelerations`: report `theta_ddot` and `accel` (what the torque ZMP needs; a few µs a tick)."""
        n = round(control_dt / plant.dt)
        if n < 1 or abs(n * plant.dt - control_dt) > 1e-9:
            raise ConfigError(
                f"the control period {control_dt} s must be a whole number of plant steps of {plant.dt} s"
            )
        self.plant = plant
        self.n_sub = n
        self.clock = clock
        self.joint_names = tuple(plant.robot.joint_names)
        self.nj = len(self.joint_names)
        self._adr = np.stack([plant.sensor_adr[s] for s in SIDES])  # (2, 4)
        self._sites = np.stack([plant.sensor_site[s] for s in SIDES])  # (2, 4)
        d = plant.data
        self._data, self._qpos, self._qvel = d, d.qpos, d.qvel
        self._sensordata, self._site_xpos, self._subtree_com = d.sensordata, d.site_xpos, d.subtree_com
        self._qpos_index, self._qvel_index = plant.map.qpos_index, plant.map.qvel_index
        self._root = plant.root_body
        self._actuator_force, self._ctrl_index, self._xmat = d.actuator_force, plant.map.ctrl_index, d.xmat
        self.control_dt = n * plant.dt
        self._qvel_prev: np.ndarray | None = None
        self.accelerations = accelerations
        self._seq = 0
        self._commands = 0
        self._state = self._sample()

    def _sample(self) -> RobotState:
        # (the MjData arrays as views cached once, read with `take`: an attribute access of MjData and a
        # fancy index cost about a microsecond each, and this runs every tick)
        qpos, qvel = self._qpos, self._qvel
        state = RobotState(
            t=self._data.time,
            seq=self._seq,
            recv_time=self.clock(),
            theta=qpos.take(self._qpos_index),
            theta_dot=qvel.take(self._qvel_index),
            quat_wxyz=qpos[3:7].copy(),
            gyro=qvel[3:6].copy(),  # (MuJoCo's free joint: angular velocity in the base frame)
            forces=self._sensordata.take(self._adr),
            p_world_base=qpos[:3].copy(),
            sensor_points=self._site_xpos.take(self._sites, axis=0),
            p_world_com=self._subtree_com[self._root].copy(),
            tau=self._actuator_force.take(self._ctrl_index),
        )
        # accelerations as a robot's encoders and IMU give them: the change of the rates over the period
        # (MuJoCo's qacc is the acceleration before the implicit integrator's damping correction, which the
        # velocities do not follow)
        if not self.accelerations:
            self._seq += 1
            return state
        qvel_now = qvel.copy()
        if self._qvel_prev is not None:
            acc = (qvel_now - self._qvel_prev) / self.control_dt
            state.theta_ddot = acc.take(self._qvel_index)
            R = self._xmat[self._root].reshape(3, 3)
            acc[2] += GRAVITY
            state.accel = R.T @ acc[:3]
        self._qvel_prev = qvel_now
        self._seq += 1
        return state

    def read_state(self) -> RobotState:
        self._state.recv_time = self.clock()
        return self._state

    def send_command(self, theta_target: np.ndarray, theta_dot_target: np.ndarray) -> None:
        self.plant.set_targets(theta_target)
        self.plant.step(self.n_sub)
        self._commands += 1
        self._state = self._sample()

    @property
    def stats(self) -> dict[str, int]:
        return {"commands_sent": self._commands, "states_received": self._seq}
