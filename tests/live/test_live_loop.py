"""The live loop in one process: InProcessRobot with scripted mocap feeds and faulty robot links; the loop's
pieces (ticker, hold blend, extrapolation, command limits, config errors); the mocap worker process."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from conftest import chain_joint, xfail_on_talos

from wbc.closed_loop import CommandLimiter, ImitationConfig
from wbc.errors import ConfigError, StreamError
from wbc.live.inproc import InProcessRobot
from wbc.live.interface import RobotState, Ticker
from wbc.live.loop import (
    DelayedReference,
    HoldBlend,
    LiveConfig,
    LiveReference,
    MocapInput,
    MocapSample,
    parse_udp_url,
    plant_timestep,
    run_live,
    save_live,
)
from wbc.mocap.prepare import StandingHeight
from wbc.sim import Plant

pytestmark = pytest.mark.realtime

ELBOW = "left_elbow"  # the retarget chain whose joint the fake feed moves


class FakeFeed:
    """Mocap samples at `rate` Hz: the nominal pose with a sine on one joint; nothing inside `gaps` (s from
    the first poll)."""

    def __init__(self, robot, rate=60.0, gaps=(), amp=0.3, freq=0.5, offset=None):
        self.robot, self.rate, self.gaps, self.amp, self.freq = robot, rate, gaps, amp, freq
        self.j = chain_joint(robot, ELBOW)
        self.base = robot.q_nominal[7:].copy() if offset is None else offset
        self.height = StandingHeight(robot)
        self.t0: float | None = None
        self.next = 0.0
        self.n = 0

    def theta(self, e: float) -> tuple[np.ndarray, np.ndarray]:
        th, thd = self.base.copy(), np.zeros(self.robot.nj)
        th[self.j] += self.amp * math.sin(2 * math.pi * self.freq * e)
        thd[self.j] = self.amp * 2 * math.pi * self.freq * math.cos(2 * math.pi * self.freq * e)
        return th, thd

    def poll(self) -> list[MocapSample]:
        now = time.monotonic()
        if self.t0 is None:
            self.t0 = now
        e = now - self.t0
        if any(a <= e < b for a, b in self.gaps) or e < self.next:
            return []
        self.next = e + 1.0 / self.rate
        th, thd = self.theta(e)
        self.n += 1
        return [MocapSample(now, e, now, self.n, th, thd, self.height(th))]

    def alive(self) -> bool:
        return True

    def stats(self) -> dict:
        return {"samples": self.n}


class Recording(InProcessRobot):
    """InProcessRobot that records commands and can freeze (no new states from `freeze_after` commands on,
    for `freeze_for` commands or for good), report a gap, or report itself gone."""

    def __init__(
        self, plant, dt, freeze_after=None, gap_after=None, freeze_for=None, gone_after=None, stall_at=None
    ):
        super().__init__(plant, dt)
        self.commands: list[tuple[np.ndarray, np.ndarray]] = []
        self.freeze_after, self.gap_after, self.freeze_for = freeze_after, gap_after, freeze_for
        self.gone_after = gone_after
        self.stall_at = stall_at  # (n, s): after command n, the state arrives, then this process stalls s
        self.frozen_at: int | None = None
        self._frozen_state: RobotState | None = None
        self._arrived: float | None = None

    def read_state(self) -> RobotState:
        n = len(self.commands)
        if self.freeze_after is not None and n >= self.freeze_after:
            if self.freeze_for is None or n < self.freeze_after + self.freeze_for:
                if self._frozen_state is None:
                    self._frozen_state = super().read_state()
                    self.frozen_at = n
                return self._frozen_state
        s = super().read_state()
        s.lost = 2 if self.gap_after is not None and n == self.gap_after else 0
        if self._arrived is not None:
            s.recv_time, self._arrived = self._arrived, None
        return s

    def fault(self) -> str | None:
        if self.gone_after is not None and len(self.commands) >= self.gone_after:
            return "test robot: gone"
        return None

    def send_command(self, theta_target, theta_dot_target) -> None:
        self.commands.append((theta_target.copy(), theta_dot_target.copy()))
        super().send_command(theta_target, theta_dot_target)
        if self.stall_at is not None and len(self.commands) == self.stall_at[0]:
            self._arrived = self.clock()
            time.sleep(self.stall_at[1])


def _max_rate(res, x: np.ndarray) -> float:
    """Largest |Δx| between ticks over the time between them [1/s]: the larger of the start times' and the
    deadlines' spacing. The live reference moves with the start time and the hold blend per tick, so either
    clock alone reads a rate several times too high when a loaded machine starts two ticks 0.3 ms apart
    (one late, the next on time) or 3 ms apart; a real jump (0.3 rad in a tick: 150 rad/s) reads on both."""
    gap = np.maximum(np.diff(np.asarray(res.runlog.t)), np.diff(res.timing["deadline"]))
    return float(np.max(np.abs(np.diff(x, axis=0)) / gap[:, None]))


def _link(robot, cfg, **kw) -> Recording:
    return Recording(Plant(robot, timestep=plant_timestep(cfg.rate)), cfg.dt, **kw)


def test_tracks_holds_through_a_dropout_and_resumes(robot, tmp_path) -> None:
    cfg = LiveConfig(seconds=5.6, blend_seconds=0.3)  # (the last 0.6 s: the end's ramp to the start posture)
    feed = FakeFeed(robot, gaps=[(2.0, 3.5)])
    res = run_live(robot, _link(robot, cfg), cfg, feed)
    m = res.metrics
    assert res.reason == "completed" and res.exit_code == 0 and not m["fell"]
    t = np.asarray(res.runlog.t)
    w = res.timing["hold"]
    j = chain_joint(robot, ELBOW)
    th_K = np.asarray(res.runlog.theta_K)
    q = np.asarray(res.runlog.q)[:, 7 + j]
    assert w[0] < 1.0 and np.all(w[(t > 0.4) & (t < 2.0)] == 0.0)  # tracking
    assert np.all(w[(t > 2.55) & (t < 3.5)] == 1.0)  # mocap older than 0.2 s, blended to hold in 0.3 s
    # (by tick, not by time: a loaded machine skips periods, and the run is a number of ticks)
    n = len(t)
    live = np.arange(n) < n - 300
    assert np.all(w[(t > 3.9) & live] == 0.0) and m["hold_entries"] == 1  # frames back: tracking again
    # the run's end, its last 300 ticks: ramped over stop_seconds (250 ticks) to the start posture, then held
    # there with balance active
    assert w[n - 301] == 0.0 and np.all(np.diff(w[n - 301 : n - 52]) > 0) and np.all(w[n - 48 :] == 1.0)
    assert np.abs(th_K[-1] - th_K[0]).max() < 1e-3  # (the first tick: the start posture, 1e-5 into its blend)
    assert _max_rate(res, th_K) < 10.0  # θ_K continuous through both blends [rad/s]; a jump would be >> 10
    held = (t > 2.6) & (t < 3.5)
    assert np.ptp(th_K[held, j]) < 1e-9  # holding one posture
    for sel in ((t > 1.0) & (t < 2.0), (t > 4.2) & live):  # the joint follows the moving reference
        ref = np.array([feed.theta(x)[0][j] for x in t[sel]])
        assert np.ptp(q[sel]) > 0.2 and np.sqrt(np.mean((q[sel] - ref) ** 2)) < 0.08
    assert m["mocap_samples"] > 150 and m["latency_ms_p50"] is not None
    for key in ("period_jitter_us_p99", "deadline_miss_fraction", "latency_ms_p50", "latency_ms_p99"):
        assert m[key] is not None and m[key] >= 0
    save_live(tmp_path, robot, res, cfg)
    for f in ("metrics.json", "trajectories.npz", "reference.npz", "timing.npz"):
        assert (tmp_path / f).is_file()
    assert list(tmp_path.glob("*.png"))


def test_stale_robot_state_holds_then_the_lost_limit_stops_commanding(robot) -> None:
    cfg = LiveConfig(seconds=3.0)
    link = _link(robot, cfg, freeze_after=300)
    res = run_live(robot, link, cfg, FakeFeed(robot))
    m = res.metrics
    assert res.reason == "robot_state_lost" and res.exit_code == 3
    assert "no robot state for" in res.message and "the robot link is down; stopped commanding" in res.message
    # the first tick past state_lost_seconds: its state is older than 250 ms, the tick before it was not (a loaded
    # machine may start that tick late, so its age is not bounded above)
    assert m["fault"]["state_age_ms"] > 250.0 and res.timing["robot_age"][-1] * 1e3 <= 250.0
    assert m["ticks"] == len(link.commands)  # nothing sent after the fault
    # stale once the state is more than 3 periods old (the robot's share of its age: a late tick of this
    # process does not count, so a loaded machine can take a tick or two more): the last command again, zero
    # velocity, until the lost limit
    stale = res.timing["stale"] > 0
    first = int(np.argmax(stale))
    age, limit = res.timing["robot_age"], cfg.state_timeout_periods * cfg.dt
    assert first - link.frozen_at >= 3 and np.all(stale[first:])
    assert age[first] > limit and np.all(age[link.frozen_at : first] <= limit)
    assert m["robot_stale_events"] == 1 and m["robot_stale_ticks"] == stale.sum() > 115
    th = np.array([c[0] for c in link.commands[first:]])
    thd = np.array([c[1] for c in link.commands[first:]])
    np.testing.assert_array_equal(th, np.broadcast_to(link.commands[first - 1][0], th.shape))
    assert np.all(thd == 0.0)


def test_robot_stall_holds_and_resumes(robot) -> None:
    cfg = LiveConfig(seconds=4.0, blend_seconds=0.5)
    link = _link(robot, cfg, freeze_after=1000, freeze_for=25)  # 50 ms without a new state
    feed = FakeFeed(robot, freq=1.0)
    res = run_live(robot, link, cfg, feed)
    m = res.metrics
    assert res.reason == "completed" and not m["fell"] and m["ticks"] == 2000
    stale = res.timing["stale"] > 0
    # stale: the robot's share of the state's age over 3 periods, in the 25 frozen ticks only: 21-22 of them on
    # time; fewer by the periods this process itself was late for during the freeze (its hold-ups are not the
    # robot's, by design: 20 in one CI run on a loaded machine)
    frozen = np.arange(len(stale)) - link.frozen_at
    frozen = (frozen >= 0) & (frozen < 25)
    assert np.array_equal(stale, res.timing["robot_age"] > cfg.state_timeout_periods * cfg.dt)
    assert not stale[~frozen].any()
    start = res.timing["start"]
    late = np.maximum(np.diff(start, prepend=start[0]) - cfg.dt, 0.0)[frozen].sum()
    assert m["robot_stale_events"] == 1 and m["robot_stale_ticks"] == stale.sum()
    assert 21 - math.ceil(late / cfg.dt) <= stale.sum() <= 22, (stale.sum(), late)
    (ev,) = m["robot_stalls"]
    t_frozen = res.runlog.t[link.frozen_at]
    # the robot's share of the 50-ms gap: this process's own hold-ups during it are not counted (by design),
    # which a loaded machine adds (46.1 and 48.9 ms in one CI run beside another live loop); held from 3 periods
    # of the robot's on, so later on the wall clock by this process's own lateness (10.6 ms in one CI run)
    held_after = ev["t_s"] - t_frozen
    assert 35.0 < ev["gap_ms"] < 53.0 and 0.005 < held_after < 0.009 + late, (ev, held_after, late)
    assert 35.0 < m["robot_state_gap_ms_max"] < 53.0
    idx = np.flatnonzero(stale)
    th = np.array([c[0] for c in link.commands])
    assert np.all(th[idx] == th[idx[0] - 1]) and np.all(np.array([c[1] for c in link.commands])[idx] == 0)
    # resumed: eased from the held reference to the live one over 4 × 50 ms, then tracking
    t, w = np.asarray(res.runlog.t), res.timing["hold"]
    after = idx[-1] + 1
    assert w[after] > 0.99 and np.all(np.diff(w[after : after + 100]) <= 0)
    assert 0.18 < t[np.argmax((t > t[after]) & (w == 0.0))] - t[after] < 0.22
    th_K = np.asarray(res.runlog.theta_K)
    assert _max_rate(res, th_K) < 10.0  # no jump in the reference
    j = chain_joint(robot, ELBOW)
    sel = (t > t[after] + 0.5) & (np.arange(len(t)) < len(t) - 300)  # (then the end's ramp, 300 ticks)
    ref = np.array([feed.theta(x)[0][j] for x in t[sel]])
    q = np.asarray(res.runlog.q)[sel, 7 + j]
    assert np.sqrt(np.mean((q - ref) ** 2)) < 0.08
    assert m["hold_entries"] == 0  # not a mocap hold


def test_a_stall_of_this_process_is_not_the_robots(robot) -> None:
    """The state came, then this process (or the whole computer) stalled 40 ms: the state is old when the
    tick reads it, but the robot is not answerable for that: no hold."""
    cfg = LiveConfig(seconds=1.5)
    link = _link(robot, cfg, stall_at=(300, 0.04))
    res = run_live(robot, link, cfg, FakeFeed(robot))
    m = res.metrics
    assert res.reason == "completed" and m["skipped_ticks"] >= 15
    assert m["robot_stale_events"] == 0 and m["robot_state_gap_ms_max"] < 10.0  # not the 40 ms
    assert res.timing["state_age"].max() > 0.039 and res.timing["robot_age"].max() < 0.003


def test_robot_gone_stops_commanding_at_once(robot) -> None:
    cfg = LiveConfig(seconds=3.0)
    link = _link(robot, cfg, gone_after=200)
    res = run_live(robot, link, cfg, None)
    assert res.reason == "robot_gone" and res.exit_code == 3
    assert res.message == "test robot: gone: the robot link is down; stopped commanding"
    assert len(link.commands) == 200 == res.metrics["ticks"]


def test_sequence_gap_stops_commanding(robot) -> None:
    cfg = LiveConfig(seconds=2.0)
    link = _link(robot, cfg, gap_after=100)
    res = run_live(robot, link, cfg, None)
    assert res.reason == "robot_seq_gap" and res.exit_code == 3 and "2 state(s) lost" in res.message
    assert len(link.commands) == 100


def test_every_command_within_position_and_velocity_limits(robot) -> None:
    cfg = LiveConfig(seconds=1.5, controller="direct", blend_seconds=0.1)
    far = robot.q_upper + 0.5  # beyond every upper limit; the direct controller asks for huge rates
    link = _link(robot, cfg)
    res = run_live(robot, link, cfg, FakeFeed(robot, offset=far, amp=0.0))
    lim = CommandLimiter(robot, cfg.dt)
    th = np.array([c[0] for c in link.commands])
    thd = np.array([c[1] for c in link.commands])
    assert np.all(th >= robot.q_lower - 1e-12) and np.all(th <= robot.q_upper + 1e-12)
    assert np.all(np.abs(np.diff(th, axis=0)) <= lim.v_max * cfg.dt + 1e-9)
    assert np.all(np.abs(thd) <= lim.v_max + 1e-9)
    assert res.metrics["commands_clamped"]["velocity"] > 0 and res.metrics["commands_clamped"]["step"] > 0


def test_interrupt_ramps_to_hold_then_stops(robot) -> None:
    cfg = LiveConfig(seconds=6.0, stop_seconds=0.4, blend_seconds=0.2)
    stop = threading.Event()
    feed = FakeFeed(robot, freq=1.0)
    poll = feed.poll

    def poll_then_interrupt() -> list[MocapSample]:  # Ctrl-C 1.5 s after the first tick (not the set-up)
        out = poll()
        if feed.t0 is not None and time.monotonic() - feed.t0 >= 1.5:
            stop.set()
        return out

    feed.poll = poll_then_interrupt  # type: ignore[method-assign]
    res = run_live(robot, _link(robot, cfg), cfg, feed, interrupt=stop)
    assert res.reason == "interrupted" and res.exit_code == 0
    t, w = np.asarray(res.runlog.t), res.timing["hold"]
    assert 1.9 < t[-1] < 2.3  # 1.5 s + 0.4 s ramp + 0.1 s held
    ramp = (t > 1.5) & (w > 0) & (w < 1)
    assert 0.3 < np.ptp(t[ramp]) < 0.45 and w[-1] == 1.0
    assert _max_rate(res, np.asarray(res.runlog.theta_K)) < 10.0


def test_abort_stops_at_once(robot) -> None:
    cfg = LiveConfig(seconds=3.0)
    abort = threading.Event()
    abort.set()
    res = run_live(robot, _link(robot, cfg), cfg, None, abort=abort)
    assert res.reason == "aborted" and res.exit_code == 130 and res.metrics["ticks"] == 0


def test_ticker_absolute_deadlines_and_skips() -> None:
    tk = Ticker(0.001, spin=100e-6)
    starts, deadlines = [], []
    for k in range(200):
        d = tk.wait()
        starts.append(time.monotonic())
        deadlines.append(d)
        if k == 100:
            time.sleep(0.0055)  # a stall of 5.5 periods
    d = np.asarray(deadlines)
    assert np.all(np.asarray(starts) >= d)
    assert tk.skipped >= 4
    steps = np.round(np.diff(d - tk.t0) / 0.001)
    assert np.allclose(np.diff(d), steps * 0.001, atol=1e-9)  # on the grid: no drift
    late = np.asarray(starts) - d
    assert np.median(late) < 200e-6
    with pytest.raises(ValueError, match="positive"):
        Ticker(0.0)


def test_hold_blend_is_smooth_and_bounded() -> None:
    b = HoldBlend()
    dt, seconds = 0.002, 0.5
    ws = [b.step(False, dt, seconds)[0] for _ in range(400)] + [
        b.step(True, dt, seconds)[0] for _ in range(400)
    ]
    w = np.asarray(ws)
    assert w.min() == 0.0 and w.max() == 1.0 and w[-1] == 1.0
    assert np.max(np.abs(np.diff(w))) < 1.6 * dt / seconds * math.pi / 2
    assert int(np.argmax(w[:400] == 0.0)) == 249  # released after 0.5 s (250 steps)


def test_live_reference_extrapolates_then_holds(robot) -> None:
    ref = LiveReference(robot, max_extrapolation=0.05)
    with pytest.raises(StreamError, match="no mocap sample"):
        ref.at(0.0)
    th = robot.q_nominal[7:].copy()
    thd = np.zeros(robot.nj)
    thd[3] = 1.0
    ref.add(MocapSample(10.0, 0.0, 10.0, 0, th, thd, 0.6))
    a, ad, h = ref.at(10.02)
    assert a[3] == pytest.approx(th[3] + 0.02) and ad[3] == 1.0 and h == 0.6
    b, bd, _ = ref.at(10.5)
    assert b[3] == pytest.approx(th[3] + 0.05) and bd[3] == 0.0
    assert ref.age(10.5) == pytest.approx(0.5)


def test_live_reference_blends_a_new_samples_step_out_c1(robot) -> None:
    """A new sample off the extrapolation of the one before: with smoothing T the reference's angle and rate
    are continuous at its arrival and equal the new sample's extrapolation from T after it on; without, it
    steps."""
    th = robot.q_nominal[7:].copy()
    thd = np.zeros(robot.nj)
    thd[3] = 1.0
    new_th, new_thd = th.copy(), np.zeros(robot.nj)
    new_th[3] += 0.05  # 0.04 rad ahead of where the first sample's extrapolation is at 10.01 s
    new_thd[3] = 2.0
    for T in (0.0, 0.02):
        ref = LiveReference(robot, max_extrapolation=0.05, smoothing=T)
        ref.add(MocapSample(10.0, 0.0, 10.0, 0, th, thd, 0.6))
        before, before_rate, _ = ref.at(10.01)
        ref.add(MocapSample(10.01, 0.01, 10.01, 1, new_th, new_thd, 0.6))
        at, at_rate, _ = ref.at(10.01)
        if T == 0.0:
            assert at[3] - before[3] == pytest.approx(0.04)
            continue
        assert at[3] == pytest.approx(before[3]) and at_rate[3] == pytest.approx(before_rate[3])
        ts = 10.01 + np.linspace(0.0, T, 201)
        angles = np.array([ref.at(t)[0][3] for t in ts])
        rates = np.array([ref.at(t)[1][3] for t in ts])
        assert np.max(np.abs(np.diff(angles))) < 0.005  # no step on the way
        assert np.allclose(
            np.diff(angles) / np.diff(ts), 0.5 * (rates[1:] + rates[:-1]), atol=0.05
        )  # rate = d/dt
        after, after_rate, _ = ref.at(10.01 + T + 0.005)
        assert after[3] == pytest.approx(new_th[3] + 2.0 * (T + 0.005)) and after_rate[3] == 2.0


def test_delayed_reference_is_c1_through_the_samples(robot) -> None:
    """The look-ahead's reference passes through every sample, its rate is the derivative of its angle and
    continuous across samples (Catmull-Rom), and it holds the first before and the newest after."""
    ref = DelayedReference(robot)
    with pytest.raises(StreamError, match="no mocap sample"):
        ref.at(0.0)
    j, th0 = 3, robot.q_nominal[7:].copy()
    ts = np.arange(0.0, 1.0, 1 / 30)
    for k, t in enumerate(ts):
        th = th0.copy()
        th[j] += 0.2 * math.sin(2 * math.pi * t)
        ref.add(MocapSample(100.0 + t, t, 100.0 + t, k, th, np.zeros(robot.nj), 0.6 + 0.1 * t))
    for t in ts[2:-2]:
        assert ref.at(t)[0][j] == pytest.approx(th0[j] + 0.2 * math.sin(2 * math.pi * t), abs=1e-12)
    fine = np.linspace(ts[1], ts[-3], 3001)
    out = [ref.at(t) for t in fine]
    angle, rate = np.array([o[0][j] for o in out]), np.array([o[1][j] for o in out])
    assert np.allclose(np.diff(angle) / np.diff(fine), 0.5 * (rate[1:] + rate[:-1]), atol=2e-3)
    assert np.max(np.abs(np.diff(rate))) < 0.02  # no step in the rate at a sample
    assert np.max(np.abs(rate - 0.4 * math.pi * np.cos(2 * math.pi * fine))) < 0.05
    last, last_rate, h = ref.at(5.0)
    assert last[j] == pytest.approx(th0[j] + 0.2 * math.sin(2 * math.pi * ts[-1])) and not last_rate.any()
    assert h == pytest.approx(0.6 + 0.1 * ts[-1])


def test_config_and_url_errors() -> None:
    with pytest.raises(ConfigError, match=r"expected udp://HOST:PORT"):
        parse_udp_url("tcp://1.2.3.4:5", "--source")
    with pytest.raises(ConfigError, match=r"expected udp://HOST:PORT"):
        parse_udp_url("udp://host", "--robot-link")
    with pytest.raises(ConfigError, match="unknown controller"):
        LiveConfig(controller="magic")
    with pytest.raises(ConfigError, match="rate must be in"):
        LiveConfig(rate=0.0)
    with pytest.raises(ConfigError, match="mocap_timeout must be a positive"):
        LiveConfig(mocap_timeout=-1.0)
    with pytest.raises(ConfigError, match=r"state_lost_seconds \(0.005 s\) must exceed the stale limit"):
        LiveConfig(state_lost_seconds=0.005)
    with pytest.raises(ConfigError, match="max_lost_states must be an integer >= 0"):
        LiveConfig(max_lost_states=-1)
    with pytest.raises(
        ConfigError,
        match=r"live: lookahead must be 0 \(off: double support throughout\) or >= 0.8 s \(the support phases' "
        r"decision lag 0.3 s plus the shortest single support stepped, 0.5 s, so that a step is planned before "
        r"it begins\), got 0.5",
    ):
        LiveConfig(lookahead=0.5)
    with pytest.raises(ConfigError, match="support_lag must be a positive number"):
        LiveConfig(support_lag=0.0)
    assert plant_timestep(500.0) == 0.002 and plant_timestep(1000.0) == 0.001
    assert plant_timestep(300.0) == pytest.approx(1 / 600)


def test_mocap_worker_process(request, robot) -> None:
    xfail_on_talos(request, robot, "the left elbow's θ_K does not move as the wrist rises (ptp 0.0 rad)")
    """The worker retargets a (synthetic) stream causally; no shared files needed."""
    from wbc.mocap import neutral_pose, replay

    sk = neutral_pose()
    n = 45
    pos = np.repeat(sk.joint_positions, n, axis=0)
    pos[:, sk.joint_names.index("left_wrist"), 2] += np.linspace(0.0, 0.3, n)  # raise the left forearm
    from wbc.mocap import Skeleton

    clip = Skeleton(sk.joint_names, pos, np.arange(n) / 30.0, source="synthetic")
    mi = MocapInput(robot, LiveConfig(source="udp://127.0.0.1:0", calibrate_seconds=0.3))
    try:
        mi.start(timeout=60.0)
        assert mi.port > 0
        sender = threading.Thread(target=replay, args=(clip, mi.port))
        sender.start()
        samples: list[MocapSample] = []
        deadline = time.monotonic() + 10.0
        quiet_since = time.monotonic()
        while time.monotonic() < deadline and (sender.is_alive() or time.monotonic() - quiet_since < 0.5):
            new = mi.poll()
            if new:
                samples += new
                quiet_since = time.monotonic()
            time.sleep(0.005)
        sender.join()
        assert mi.alive()
    finally:
        mi.stop()
    assert not mi.alive()
    assert mi.calibration is not None and "stature_scale" in mi.calibration
    st = mi.stats()
    assert st["frames"] == n and st["source"]["good"] == n and n - 12 <= st["samples"] == len(samples) < n
    th = np.array([s.theta for s in samples])
    assert (
        np.all(np.isfinite(th)) and np.all(th >= robot.q_lower - 1e-9) and np.all(th <= robot.q_upper + 1e-9)
    )
    assert np.all(np.diff([s.t for s in samples]) > 0)
    assert all(s.recv_time <= s.done_time for s in samples) and all(0.3 < s.height < 1.0 for s in samples)
    assert np.ptp(th[:, chain_joint(robot, ELBOW)]) > 0.05  # the elbow bends as the wrist rises


def test_mocap_worker_bind_error_is_clear(robot) -> None:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        mi = MocapInput(robot, LiveConfig(source=f"udp://127.0.0.1:{s.getsockname()[1]}"))
        with pytest.raises(StreamError, match="cannot bind UDP"):
            mi.start(timeout=60.0)
        assert not mi.alive()
    finally:
        s.close()


def test_lookahead_steps_a_streamed_kick(robot) -> None:
    """`lookahead`: a real kick (MSR a14, forward kick) streamed twice in a row, then the stream ends, through
    the mocap worker, played 2 s behind on the support plan its frames give: the kicking foot is lifted
    (every planned step, at least 2), the robot does not fall, the delay is in the latency (≥ the
    look-ahead), and the frames in hand are played out after the stream ends before the loop holds."""
    from conftest import mocap_file

    from wbc.mocap import Skeleton, load_motion, replay

    cfg = LiveConfig(source="udp://127.0.0.1:0", seconds=10.0, lookahead=2.0)
    sk = load_motion(mocap_file("a14_s01_e01_skeleton3D.txt"))
    t = sk.times - sk.times[0]
    period = float(t[-1] + np.median(np.diff(t)))
    twice = Skeleton(
        sk.joint_names, np.concatenate([sk.joint_positions] * 2), np.r_[t, t + period], source="a14 twice"
    )
    mi = MocapInput(robot, cfg)
    try:
        mi.start(timeout=60.0)
        sender = threading.Thread(target=replay, args=(twice, mi.port))
        sender.start()
        res = run_live(robot, _link(robot, cfg), cfg, mi)
        sender.join()
    finally:
        mi.stop()
    m = res.metrics
    assert res.reason == "completed" and not m["fell"], res.message
    assert m["steps_planned"] >= 2 and m["steps_lifted"] == m["steps_planned"], res.runlog.steps
    assert m["lookahead_phases_decided"] > 70
    assert m["latency_ms_p50"] >= 2000.0 and m["motion_delay_ms_p50"] >= 2000.0
    assert m["human_single_supports"] >= 2
    # the reference's apex where the kick was played (3.3 on the G1 when taken on the run clock: its first lift
    # waits 1.5 s, longer than the single support, so the window held the foot on the floor); the G1: the
    # stepper's 7-cm swing against the human's 43-cm kick, ~0.12-0.15 (offline 0.135); TALOS's swing follows
    # the human's (its default), from each tick's θ_K on a stream: min / median 0.38 / 0.56 (0.125 / 0.13
    # when only offline runs followed it)
    assert 0.05 < m["swing_apex_ratio"] <= m["swing_apex_ratio_median"] < 1.0
    if ImitationConfig().stepping.follows_human(robot):
        assert m["swing_apex_ratio"] > 0.25 and m["swing_apex_ratio_median"] > 0.4
    # played to the last frame decided (the first second calibrates; phases lag 0.3 s), then held
    t_motion = np.asarray(res.runlog.t_motion)
    assert t_motion.max() >= 2 * period - cfg.calibrate_seconds - cfg.support_lag - 0.2
    t_near_end = np.asarray(res.runlog.t)[np.argmax(t_motion >= t_motion.max() - 0.3)]
    assert res.timing["hold"][np.searchsorted(res.timing["start"], t_near_end)] == 0.0  # not held yet
    assert m["lookahead_starved_ticks"] > 0 and res.timing["hold"][-1] == 1.0
