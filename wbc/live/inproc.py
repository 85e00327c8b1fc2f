"""`InProcessRobot`: a MuJoCo plant in the controller's process, stepped one control period per command."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from robots import SIDES
from wbc.errors import ConfigError
from wbc.live.interface import RobotInterface, RobotState
from wbc.sim import Plant


class InProcessRobot(RobotInterface):
    """The `RobotInterface` of a `wbc.sim.Plant` in this process.

    `send_command` sets the servo targets (positions; MuJoCo's position servos take no velocity
    feed-forward) and advances the physics by one control period `control_dt` [s] (a whole number of
    plant steps); `read_state` returns the sample taken after that step, with the simulator's base
    position as `p_world_base`, stamped with the time of the read (the plant is never behind: the state
    watchdog of the loop cannot trip on it).
    """

    def __init__(self, plant: Plant, control_dt: float, clock: Callable[[], float] = time.monotonic) -> None:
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
        self._seq = 0
        self._commands = 0
        self._state = self._sample()

    def _sample(self) -> RobotState:
        p = self.plant
        v = p.v()
        forces = np.stack([p.data.sensordata[p.sensor_adr[s]] for s in SIDES])
        state = RobotState(
            t=p.time,
            seq=self._seq,
            recv_time=self.clock(),
            theta=p.q()[7:],
            theta_dot=v[6:].copy(),
            quat_wxyz=p.data.qpos[3:7].copy(),
            gyro=v[3:6].copy(),
            forces=forces,
            p_world_base=p.data.qpos[:3].copy(),
        )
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
