"""The robot interface of the live loop: what the controller reads from and sends to a robot.

Writing a backend for a real robot's SDK
========================================

`wbc live` talks to a robot only through `RobotInterface`; the two backends shipped are
`InProcessRobot` (a MuJoCo plant stepped by the loop) and `UdpRobot` (a robot process speaking the
binary protocol of `wbc.live.protocol`, e.g. ``wbc sim-robot``). A backend for real hardware is one
subclass with three methods::

    from wbc.live import RobotInterface, RobotState

    class MyRobot(RobotInterface):
        def __init__(self, robot_model):
            self.joint_names = robot_model.joint_names   # the controller's joint order
            self.sdk = my_sdk.connect(...)                # low-level (servo-rate) mode
            self._map = [...]                             # SDK motor index of each joint_names[i]
            self._last_tick, self._arrival = None, 0.0

        def read_state(self) -> RobotState:
            s = self.sdk.latest_state()                   # never block for long: newest sample
            if s.tick != self._last_tick:                 # a new sample: stamp its arrival once
                self._last_tick, self._arrival = s.tick, time.monotonic()
            return RobotState(
                t=s.tick * 1e-3,                          # robot clock [s]
                seq=s.tick,                               # increases by 1 per robot sample
                recv_time=self._arrival,                  # when *this* process got it [s]
                theta=s.q[self._map], theta_dot=s.dq[self._map],        # (nj,) [rad], [rad/s]
                quat_wxyz=s.imu.quaternion,               # (4,) w, x, y, z; world from base
                gyro=s.imu.gyroscope,                     # (3,) [rad/s], base frame
                forces=foot_sensor_forces(s),              # (2, 4) [N]: left, right; 4 sensors each
                lost=lost_since_last_read,                # samples this read skipped (0 normally)
            )

        def send_command(self, theta_target, theta_dot_target) -> None:
            self.sdk.send(q=theta_target[inverse_map], dq=theta_dot_target[inverse_map],
                          kp=..., kd=...)                 # position servo with velocity feed-forward

        def close(self) -> None:
            self.sdk.release()                            # leave the robot in a safe mode

Rules the loop relies on:

* `read_state` returns the newest sample at once (no waiting for a new one). If nothing new came
  since the last call, return the same sample again (same `seq`, same `recv_time`): the loop measures
  the state's age from `recv_time`; older than 3 control periods it holds (re-sends the last position
  targets with zero velocity, computes nothing new) until a fresh sample comes, and with no sample for
  `state_lost_seconds` (0.25 s) it stops commanding and exits with an error.
* `fault()` (optional override) returns a message once the backend knows for certain that the robot is
  gone (its process ended, the SDK reports the connection closed); the loop then stops commanding at
  once, without waiting for the silence limit. Return None while merely nothing new came.
* `recv_time` is `time.monotonic()` of this process when the sample arrived (or was read from the
  SDK's buffer); `t` is the robot's own clock, used only for logs.
* `seq` increases by one per robot sample; report samples your SDK dropped between two reads in
  `lost` (the loop treats a gap as a broken link: it stops commanding and exits with an error).
* Joint arrays are in `RobotModel.joint_names` order; the sensor forces are the 4 sole load cells per
  foot in the order of the robot config's ``sensors`` for that sole (`RobotModel.sole_sensors_world`
  gives their positions; the loop computes the ZMP of paper Eq. 1 from them).
* `send_command` must not block. Targets are already clamped to the joint position and velocity
  limits. If your robot needs a heartbeat or its own watchdog, keep it: when the loop stops commanding
  (a fault, Ctrl-C), the robot must hold its last targets or go to its damping mode.
* `connect(timeout)` (optional override) waits for the first sample; the default polls `read_state`.
* `wait_readable(timeout)` (optional override) blocks until new data arrives or the timeout passes and
  takes the data in, so that `recv_time` is the arrival time; the default sleeps.

Then run the live loop from Python with your backend (``wbc live`` does the same with `UdpRobot` or
`InProcessRobot`)::

    from wbc.live.loop import LiveConfig, MocapInput, run_live, save_live
    from wbc.model import RobotModel

    robot = RobotModel("g1")
    cfg = LiveConfig(source="udp://127.0.0.1:9870", rate=500.0)
    mocap = MocapInput(robot, cfg)
    mocap.start()                                         # the retargeting worker process
    try:
        result = run_live(robot, MyRobot(robot), cfg, mocap)   # until cfg.seconds, a fault or `interrupt`
    finally:
        mocap.stop()
    save_live(Path("runs/live"), robot, result, cfg)      # metrics.json, trajectories, timing, plots

Test the backend first against the simulator's numbers: ``InProcessRobot`` is the reference for what
`read_state` must return (same units, frames and order), and ``wbc sim-robot`` plus `UdpRobot` show the
loop running in a process of its own, as it will against the robot.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np

from wbc.errors import StreamError
from wbc.state import RobotState

__all__ = ["RobotInterface", "RobotState", "Ticker"]


class RobotInterface(ABC):
    """A robot as the live loop sees it (see the module docstring for writing one)."""

    joint_names: tuple[str, ...]

    @abstractmethod
    def read_state(self) -> RobotState:
        """The newest robot sample (the same one again if nothing new came); raises StreamError if the
        robot has never sent one."""

    @abstractmethod
    def send_command(self, theta_target: np.ndarray, theta_dot_target: np.ndarray) -> None:
        """Joint position targets (nj,) [rad] and velocity targets (nj,) [rad/s]; must not block."""

    def connect(self, timeout: float = 5.0) -> RobotState:
        """Wait up to `timeout` [s] for the first sample; raises StreamError if none comes."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                return self.read_state()
            except StreamError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.01)

    def wait_readable(self, timeout: float) -> None:
        """Block for at most `timeout` [s], returning early when new robot data arrived (and taking it in,
        so that its `recv_time` is its arrival). The loop calls this while it waits for a deadline; the
        default just sleeps."""
        time.sleep(max(0.0, timeout))

    def fault(self) -> str | None:
        """A message once the robot is known to be gone (not merely silent), else None; the loop stops
        commanding when it is set. The default never reports one (silence is then the only sign)."""
        return None

    @property
    def stats(self) -> dict[str, int]:
        """Link counters (messages sent, received, dropped by reason); empty if the backend has none."""
        return {}

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the robot (idempotent)."""

    def __enter__(self) -> RobotInterface:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Ticker:
    """Fixed-rate schedule with absolute deadlines ``t0 + k * period`` (no drift accumulates).

    `wait()` sleeps until `spin` [s] before the next deadline and busy-waits the rest, so the tick starts
    within microseconds of it. With `idle`, `idle(budget)` is called instead of sleeping, repeatedly until
    the deadline is `spin` away; it must return within `budget` [s] (sleep, wait for data, short work). A
    tick that starts more than one whole period late skips the missed deadlines (they are counted in
    `skipped`) instead of running a burst of late ticks.
    """

    def __init__(
        self,
        period: float,
        spin: float = 200e-6,
        clock: Callable[[], float] = time.monotonic,
        t0: float | None = None,
    ) -> None:
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be a positive number of seconds, got {period}")
        self.period = float(period)
        self.spin = float(spin)
        self.clock = clock
        self.t0 = clock() if t0 is None else float(t0)
        self.k = 0  # index of the next deadline
        self.skipped = 0

    @property
    def deadline(self) -> float:
        """The next deadline [s] (clock time)."""
        return self.t0 + self.k * self.period

    def wait(self, idle: Callable[[float], None] | None = None) -> float:
        """Wait for the next deadline; returns it [s] and advances the schedule by one period."""
        clock = self.clock
        deadline = self.t0 + self.k * self.period
        now = clock()
        if now > deadline + self.period:  # more than a period late: skip to the next deadline
            k_next = math.floor((now - self.t0) / self.period) + 1
            self.skipped += k_next - self.k
            self.k = k_next
            deadline = self.t0 + self.k * self.period
        while True:
            budget = deadline - clock() - self.spin
            if budget <= 0.0:
                break
            if idle is not None:
                idle(budget)
            else:
                time.sleep(budget)
        while clock() < deadline:
            pass
        self.k += 1
        return deadline
