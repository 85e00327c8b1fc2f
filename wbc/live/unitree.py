"""`UnitreeG1`: the live loop's robot interface to a Unitree G1 over its low-level DDS messages (unitree_hg).

    wbc live --robot g1 --robot-link dds://eth0?domain=0 --source udp://127.0.0.1:9870 --out runs/g1
    wbc live --robot g1 --robot-link dds://lo?domain=1 ...          # against `wbc sim-robot --link dds`

Commands go out on ``rt/lowcmd`` (``LowCmd_``), states come in on ``rt/lowstate`` (``LowState_``); both carry
the CRC of `wbc.live.unitree_wire`, computed on send and checked on receive (a state with a wrong CRC is
counted under ``bad_crc`` and never used). The motor slots, gains and effort limits are the robot config's
``[unitree]`` table (`wbc.config.UnitreeConfig`); every command carries the robot's own ``mode_machine``
(read from its states), the table's kp and kd, the controller's position and velocity targets, and as
feed-forward the joint torques that hold the commanded posture on both feet (`StaticTorques`), which the
robot's soft gains need to stand. The G1 reports no foot force: its state's ``forces`` are zeros and its
``tau_est``, ``ddq`` and IMU feed the torque ZMP (`wbc.balance.contact_wrench`).

Start-up and stop (``wbc live`` does them in this order): `connect` (the first state, or a clear error),
`check_start` (refuses a joint outside its limits or a tilted base), `ramp` (from the measured pose to the
nominal one), the live loop, then `damp` (kp 0, kd > 0) for a second whatever ended the loop.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from threading import Event

import numpy as np

from wbc.balance.contact_wrench import StaticTorques
from wbc.errors import ConfigError, SafetyError, StreamError
from wbc.live.dds import TOPIC_LOWCMD, TOPIC_LOWSTATE, DdsLink, LowCmd_, LowState_, RawTopic
from wbc.live.interface import RobotInterface, RobotState, Ticker
from wbc.live.unitree_wire import LOW_CMD, LOW_CMD_LAYOUT, LOW_STATE_LAYOUT, message_crc, received
from wbc.model import RobotModel

log = logging.getLogger(__name__)

#: unitree_hg's ``tick`` counts milliseconds of the robot's clock.
TICK_SECONDS = 1e-3


class MotorMap:
    """The robot config's ``[unitree]`` table as arrays: the joint of each motor slot, the gains, the
    feed-forward. Joint-order arrays (nj,) ↔ slot arrays (n used slots, in slot order)."""

    def __init__(self, robot: RobotModel) -> None:
        cfg = robot.config.unitree
        if cfg is None:
            raise ConfigError(
                f"robot {robot.config.name!r} has no [unitree] table in {robot.config.source}: the unitree_hg "
                "DDS link needs its motor order and gains (see robots/g1.toml)"
            )
        self.cfg = cfg
        self.robot = robot
        self.n = len(cfg.motors)
        self.joint_of_slot = np.array([robot.joint_index[m] for m in cfg.motors], dtype=int)
        self.kp = cfg.kp.astype(np.float32)
        self.kd = cfg.kd.astype(np.float32)
        urdf = robot.tau_max[self.joint_of_slot]
        above = [
            f"{m} {e:g} > {u:g}"
            for m, e, u in zip(cfg.motors, cfg.effort, urdf, strict=True)
            if u > 0 and np.isfinite(e) and e > u
        ]
        if above:
            raise ConfigError(
                f"{robot.config.source}: [[unitree.gain]] effort above the URDF's limit: {', '.join(above)}"
            )
        self.effort = np.where(np.isfinite(cfg.effort), cfg.effort, urdf)  # (the URDF's where none is given)
        self.static = StaticTorques(robot) if cfg.feedforward == "static" else None

    def to_joints(self, slots: np.ndarray) -> np.ndarray:
        out = np.empty(self.robot.nj)
        out[self.joint_of_slot] = slots[: self.n]
        return out

    def to_slots(self, joints: np.ndarray) -> np.ndarray:
        return joints[self.joint_of_slot]

    def feedforward(self, theta: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
        """Feed-forward torques (nj,) [N·m] for joint targets at the measured base orientation."""
        if self.static is None:
            return np.zeros(self.robot.nj)
        return self.static(theta, quat_wxyz)


class UnitreeG1(RobotInterface):
    """A robot speaking unitree_hg over DDS (see the module docstring).

    Args:
        robot: the robot model (its config needs a ``[unitree]`` table).
        link: DDS domain and network interface.
        clock: time source of `recv_time` (default time.monotonic).
    """

    reports_torques = True
    has_sole_sensors = False

    def __init__(self, robot: RobotModel, link: DdsLink, clock: Callable[[], float] = time.monotonic) -> None:
        self.robot = robot
        self.link = link
        self.clock = clock
        self.motors = MotorMap(robot)
        self.joint_names = tuple(robot.joint_names)
        self.nj = robot.nj
        participant = link.participant()
        self._participant = participant
        self._cmd = RawTopic(participant, TOPIC_LOWCMD, LowCmd_, write=True, read=False)
        self._state_topic = RawTopic(participant, TOPIC_LOWSTATE, LowState_, write=False, read=True, depth=16)
        self._record = np.zeros((), LOW_CMD)
        motors = self._record["motor_cmd"]
        motors["mode"][: self.motors.n] = 1
        self._record["mode_pr"] = self.motors.cfg.mode_pr
        self._state: RobotState | None = None
        self._last_tick: int | None = None
        self._seq = 0
        self.mode_machine: int | None = None
        self._closed = False
        self._ever_matched = False
        self._reads = 0
        self._stats = {
            "received": 0,
            "good": 0,
            "bad_crc": 0,
            "malformed": 0,
            "non_finite": 0,
            "stale": 0,
            "commands_sent": 0,
            "damping_commands": 0,
        }

    @property
    def url(self) -> str:
        return self.link.url

    @property
    def stats(self) -> dict[str, int]:
        return dict(self._stats)

    # -- state ------------------------------------------------------------------------------------------

    def _drain(self) -> bool:
        newest = None
        for rec in received(LOW_STATE_LAYOUT, self._state_topic.take(), self._stats):
            tick = int(rec["tick"])
            if self._last_tick is not None and not 0 < (tick - self._last_tick) % (1 << 32) < (1 << 31):
                self._stats["stale"] += 1  # not newer than the last state taken (wraps at 2**32)
                continue
            ms = rec["motor_state"][: self.motors.n]
            imu = rec["imu_state"]
            if not (
                np.isfinite(ms["q"]).all()
                and np.isfinite(ms["dq"]).all()
                and np.isfinite(ms["tau_est"]).all()
                and np.isfinite(imu["quaternion"]).all()
                and np.isfinite(imu["gyroscope"]).all()
            ):
                self._stats["non_finite"] += 1
                continue
            self._last_tick = tick
            self._stats["good"] += 1
            newest = rec
        if newest is None:
            return False
        m = self.motors
        ms = newest["motor_state"]
        imu = newest["imu_state"]
        quat = imu["quaternion"].astype(float)
        norm = float(np.linalg.norm(quat))
        ddq = ms["ddq"][: m.n]
        acc = imu["accelerometer"]
        self.mode_machine = int(newest["mode_machine"])
        self._state = RobotState(
            t=int(newest["tick"]) * TICK_SECONDS,
            seq=self._seq,
            recv_time=self.clock(),
            theta=m.to_joints(ms["q"]),
            theta_dot=m.to_joints(ms["dq"]),
            quat_wxyz=quat / norm if norm > 0 else np.array([1.0, 0.0, 0.0, 0.0]),
            gyro=imu["gyroscope"].astype(float),
            forces=np.zeros((2, 4)),
            tau=m.to_joints(ms["tau_est"]),
            theta_ddot=m.to_joints(ddq) if np.isfinite(ddq).all() else None,
            accel=acc.astype(float) if np.isfinite(acc).all() else None,
        )
        self._seq += 1
        return True

    def read_state(self) -> RobotState:
        self._drain()
        if self._state is None:
            raise StreamError(f"robot link {self.url}: no state received on {TOPIC_LOWSTATE} yet")
        return self._state

    def wait_readable(self, timeout: float) -> None:
        if self._state_topic.wait(timeout):
            self._drain()

    def connect(self, timeout: float = 5.0) -> RobotState:
        deadline = self.clock() + timeout
        while self._state is None:
            if self.clock() >= deadline:
                bad = {k: self._stats[k] for k in ("bad_crc", "malformed", "non_finite") if self._stats[k]}
                raise StreamError(
                    f"robot link {self.url}: no valid {TOPIC_LOWSTATE} state within {timeout:g} s (is the robot "
                    "on and its network interface this one, or `wbc sim-robot --link dds` running on this "
                    f"domain?{'; rejected: ' + str(bad) if bad else ''})"
                )
            self.wait_readable(min(0.05, max(0.0, deadline - self.clock())))
        return self._state

    def fault(self) -> str | None:
        # (a robot whose participant left cleanly unmatches at once; a killed one only by silence)
        self._reads += 1
        if self._reads % 25:
            return None
        matched = self._state_topic.matched()
        if matched:
            self._ever_matched = True
            return None
        if self._ever_matched:
            return f"robot link {self.url}: the {TOPIC_LOWSTATE} publisher left"
        return None

    # -- commands ---------------------------------------------------------------------------------------

    def _send(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, kp: np.ndarray, kd: np.ndarray) -> None:
        if not (np.isfinite(q).all() and np.isfinite(dq).all() and np.isfinite(tau).all()):
            raise StreamError(f"robot link {self.url}: refusing to send a non-finite command")
        if self.mode_machine is None:
            raise StreamError(
                f"robot link {self.url}: no state yet, so no mode_machine to echo; connect first"
            )
        rec = self._record
        m = self.motors
        motors = rec["motor_cmd"]
        motors["q"][: m.n] = m.to_slots(q)
        motors["dq"][: m.n] = m.to_slots(dq)
        motors["tau"][: m.n] = np.clip(m.to_slots(tau), -m.effort, m.effort)
        motors["kp"][: m.n] = kp
        motors["kd"][: m.n] = kd
        rec["mode_machine"] = self.mode_machine
        rec["crc"] = message_crc(rec)
        self._cmd.write(LOW_CMD_LAYOUT.to_cdr(rec))

    def send_command(self, theta_target: np.ndarray, theta_dot_target: np.ndarray) -> None:
        m = self.motors
        quat = self._state.quat_wxyz if self._state is not None else np.array([1.0, 0.0, 0.0, 0.0])
        self._send(theta_target, theta_dot_target, m.feedforward(theta_target, quat), m.kp, m.kd)
        self._stats["commands_sent"] += 1

    def damp(self, seconds: float = 1.0, rate: float = 500.0) -> int:
        """Damping (kp 0, kd = the table's damping_kd, no feed-forward) at `rate` for `seconds`; returns the
        commands sent. Needs no fresh state (the link may be gone)."""
        if self._state is None or self.mode_machine is None:
            return 0
        m = self.motors
        q = self._state.theta
        zero = np.zeros(self.nj)
        kp = np.zeros(m.n, dtype=np.float32)
        kd = np.full(m.n, m.cfg.damping_kd, dtype=np.float32)
        ticker = Ticker(1.0 / rate, clock=self.clock)
        n = max(1, int(round(seconds * rate)))
        for _ in range(n):
            ticker.wait()
            self._drain()
            self._send(q, zero, zero, kp, kd)
            self._stats["damping_commands"] += 1
        return n

    # -- start-up ---------------------------------------------------------------------------------------

    def check_start(self, state: RobotState, max_tilt_deg: float = 15.0, limit_margin: float = 0.02) -> None:
        """Refuse to start (SafetyError) when a joint is outside its limits by more than `limit_margin` [rad]
        or the base is tilted more than `max_tilt_deg` [deg] (the robot is not standing or hanging upright)."""
        r = self.robot
        out = [
            f"{name} {q:+.3f} rad (limits {lo:+.3f}..{hi:+.3f})"
            for name, q, lo, hi in zip(r.joint_names, state.theta, r.q_lower, r.q_upper, strict=True)
            if not (lo - limit_margin <= q <= hi + limit_margin)
        ]
        if out:
            raise SafetyError(
                f"robot link {self.url}: refusing to start: {len(out)} joint(s) outside their limits: "
                + "; ".join(out)
            )
        tilt = state.tilt_deg()
        if tilt > max_tilt_deg:
            raise SafetyError(
                f"robot link {self.url}: refusing to start: the base is tilted {tilt:.1f} deg "
                f"(limit {max_tilt_deg:g} deg); stand the robot up (or hang it upright) first"
            )

    def ramp(
        self,
        theta_goal: np.ndarray,
        seconds: float = 3.0,
        rate: float = 500.0,
        stop: Event | None = None,
        state_lost_seconds: float = 0.25,
    ) -> bool:
        """From the measured pose to `theta_goal` (nj,) [rad] over `seconds` (a C¹ cosine blend), commanding at
        `rate`. Returns False if `stop` was set on the way (the caller damps); StreamError if the states stop
        for `state_lost_seconds`."""
        if seconds <= 0:
            return True
        state = self.read_state()
        theta0 = state.theta.copy()
        ticker = Ticker(1.0 / rate, clock=self.clock)
        n = max(1, int(round(seconds * rate)))
        zero = np.zeros(self.nj)
        for k in range(1, n + 1):
            if stop is not None and stop.is_set():
                return False
            ticker.wait()
            state = self.read_state()
            if self.clock() - state.recv_time > state_lost_seconds:
                raise StreamError(
                    f"robot link {self.url}: no state for {state_lost_seconds:g} s during the start-up ramp"
                )
            s = 0.5 - 0.5 * math.cos(math.pi * k / n)
            self.send_command(theta0 + s * (theta_goal - theta0), zero)
        return True

    def describe(self, state: RobotState) -> str:
        """A human-readable dump of a state (`wbc live --dry-run`)."""
        rpy = np.degrees(_rpy(state.quat_wxyz))
        lines = [
            f"robot link {self.url}: state tick {round(state.t / TICK_SECONDS)} (t = {state.t:.3f} s), "
            f"mode_machine {self.mode_machine}, mode_pr {self.motors.cfg.mode_pr}",
            f"IMU: roll {rpy[0]:+.1f} deg, pitch {rpy[1]:+.1f} deg, yaw {rpy[2]:+.1f} deg, tilt {state.tilt_deg():.1f} "
            f"deg; gyro {np.array2string(state.gyro, precision=3)} rad/s"
            + (
                f"; accelerometer {np.array2string(state.accel, precision=2)} m/s²"
                if state.accel is not None
                else ""
            ),
            f"{'slot':>4}  {'joint':<28} {'q [rad]':>9} {'dq [rad/s]':>11} {'tau_est [N·m]':>14}  limits",
        ]
        r = self.robot
        tau = state.tau if state.tau is not None else np.full(r.nj, np.nan)
        for slot, j in enumerate(self.motors.joint_of_slot):
            flag = "" if r.q_lower[j] <= state.theta[j] <= r.q_upper[j] else "  OUTSIDE"
            lines.append(
                f"{slot:>4}  {r.joint_names[j]:<28} {state.theta[j]:+9.3f} {state.theta_dot[j]:+11.3f} "
                f"{tau[j]:+14.2f}  {r.q_lower[j]:+.2f}..{r.q_upper[j]:+.2f}{flag}"
            )
        lines.append(f"link counters: {self.stats}")
        return "\n".join(lines)

    def close(self) -> None:
        self._closed = True


def _rpy(quat_wxyz: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw [rad] (Z-Y-X) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])
