"""The Unitree low-level DDS link on loopback (`wbc.live.unitree`, `wbc.live.unitree_sim`), as separate processes:
a stand-in robot written from the contract alone (`unitree_peer.py`), ``wbc sim-robot --link dds`` (MuJoCo with
the robot's motor law), ``wbc stream-replay`` and ``wbc live --robot-link dds://lo?domain=N``. A random DDS
domain per test; every process is killed in teardown whatever happens.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, mocap_file
from live_procs import procs_fixture  # noqa: F401 - the fixture
from test_live_processes import RT

from wbc.balance.contact_wrench import StaticTorques
from wbc.errors import ConfigError, SafetyError, StreamError
from wbc.live.dds import DdsLink
from wbc.live.unitree import UnitreeG1
from wbc.model import RobotModel
from wbc.state import RobotState

pytestmark = pytest.mark.realtime

PEER = Path(__file__).with_name("unitree_peer.py")
TALOS_MOTOR_LAW = (
    "TALOS over the DDS link (the motor law with its servos' gains and the static feed-forward) may fall on the "
    "cmu-13_26 stream: 2 of 10 runs beside a busy loop fell (17.5, 19.8 s); the clip's arms-out posture needs the "
    "torso's effort limit (see the 3-process test's TALOS reason)"
)


def _domain() -> int:
    # cyclonedds binds UDP ports 7400 + 250·domain + small offsets: up to domain 99 they stay below Linux's
    # ephemeral range (32768-60999), where any socket of another process may hold one (a CI run failed to bind
    # 60900, domain 214); 0 and 1 are left to real robots
    return random.SystemRandom().randint(2, 99)


def _live(procs, tmp_path: Path, domain: int, *extra: str):
    return procs(
        "live",
        "live",
        "--robot",
        procs.robot,
        "--source",
        "udp://127.0.0.1:0",
        "--robot-link",
        f"dds://lo?domain={domain}",
        "--out",
        str(tmp_path / "out"),
        "--connect-timeout",
        "20",  # (DDS discovery on a loaded machine)
        *extra,
    )


def _metrics(tmp_path: Path) -> dict:
    return json.loads((tmp_path / "out" / "metrics.json").read_text())


class CommandWatch:
    """rt/lowcmd seen from the test process with the stand-in's own types: arrival time and damping flag."""

    def __init__(self, domain: int, n_motors: int) -> None:
        sys.path.insert(0, str(PEER.parent))
        import unitree_peer as peer
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.qos import Policy, Qos
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        DdsLink(domain, "lo").participant()  # (the domain on lo, as the processes use it)
        dp = DomainParticipant(domain)
        qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(2000))
        self.reader = DataReader(dp, Topic(dp, "rt/lowcmd", peer.LowCmd_), qos=qos)
        self.n = n_motors
        self.seen: list[tuple[float, bool]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.wait(0.005):
            for c in self.reader.take(N=2000):
                if not hasattr(c, "motor_cmd"):  # (an InvalidSample: a writer left)
                    continue
                self.seen.append((time.monotonic(), all(m.kp == 0.0 for m in c.motor_cmd[: self.n])))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


def test_stand_in_robot_checks_every_crc_and_wrong_crc_states_are_never_used(procs, tmp_path) -> None:
    """Interoperability both ways with independently written types and CRC: every LowCmd_ the stand-in takes
    has a valid CRC and echoes its mode_machine, and our backend runs on the LowState_ it publishes. Then its
    states carry a wrong CRC: counted, no command computed from them (only holds of the last targets, then
    damping), and the loop stops after the state-lost timeout (exit 3)."""
    domain = _domain()
    model = RobotModel(procs.robot)
    slots = [model.joint_index[m] for m in model.config.unitree.motors]
    theta = model.q_nominal[7:]
    tau = StaticTorques(model)(theta, np.array([1.0, 0.0, 0.0, 0.0]))
    report = tmp_path / "peer.json"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    peer = subprocess.Popen(
        [sys.executable, str(PEER), "--domain", str(domain), "--report", str(report),
         "--angles", json.dumps(theta[slots].tolist()), "--torques", json.dumps(tau[slots].tolist()),
         "--good-commands", "400", "--bad-seconds", "1.5"],
        env=env, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert "publishing" in (peer.stdout.readline() if peer.stdout else "")
        live = _live(
            procs, tmp_path, domain, "--seconds", "30", "--ramp-seconds", "0.5", "--damp-seconds", "0.3"
        )
        rc = live.wait(timeout=60)
        peer.wait(timeout=30)
    finally:
        if peer.poll() is None:
            peer.kill()
    m = _metrics(tmp_path)
    got = json.loads(report.read_text())
    cmds = got["commands"]
    print(
        f"{procs.robot}: stand-in took {len(cmds)} commands, {got['crc_failures']} CRC failures; our side: "
        f"{m['robot_link']}; stop {m['stop_reason']} ({m['message']})"
    )
    assert rc == 3 and m["stop_reason"] == "robot_state_lost", live.stderr()
    assert got["crc_failures"] == 0 and len(cmds) >= 400
    assert {c["mode_machine"] for c in cmds} == {7}
    assert m["robot_link"]["bad_crc"] > 5 and m["robot_link"]["good"] > 100  # (~250 Hz; 0.2 s of bad ones)
    # commands from the last good state may still go out for the stale limit (6 ms) and the stand-in takes
    # them in batches: from 50 ms after the switch on, only one held target (or damping) may come
    after = [c for c in cmds if c["t"] >= 0.05]
    held = [c for c in after if not c["damping"]]
    assert held and all(np.allclose(c["q"], held[0]["q"], atol=1e-6) for c in held), "a command changed"
    assert any(c["damping"] for c in after), "no damping commands after the link was lost"


def test_sim_robot_over_dds_imitates_cmu_for_20_s(request, procs, tmp_path) -> None:
    """`wbc sim-robot --link dds` + `wbc stream-replay` + `wbc live --robot-link dds://lo?domain=N`, 20 s of
    cmu-13_26 with the motor law and the config's gains: no fall, the loop right after the ramp; deadline misses and
    latency reported."""
    if procs.robot == "talos":
        request.node.add_marker(pytest.mark.xfail(reason=TALOS_MOTOR_LAW, strict=False))
    domain = _domain()
    sim = procs("sim", "sim-robot", "--robot", procs.robot, "--link", "dds", "--domain", str(domain),
                "--summary", str(tmp_path / "sim.json"), *RT)  # fmt: skip
    sim.wait_line(r"listening on dds://lo\?domain=\d+")
    live = _live(procs, tmp_path, domain, "--seconds", "20", "--ramp-seconds", "1", *RT)
    port = int(live.wait_line(r"mocap source udp://127\.0\.0\.1:(\d+)").group(1))
    procs("replay", "stream-replay", str(mocap_file("cmu-13_26.bvh")), "--port", str(port))
    rc = live.wait(timeout=90)
    sim.interrupt()
    sim.wait(timeout=10)
    m = _metrics(tmp_path)
    truth = json.loads((tmp_path / "sim.json").read_text())
    assert rc == 0, f"{m['stop_reason']}: {m['message']}; {live.stderr()}"
    stop_t = m["start_up"]["robot_clock_at_stop_s"]
    print(
        f"{procs.robot} over DDS: deadline misses {m['deadline_miss_fraction']}, latency p99 {m['latency_ms_p99']} ms, "
        f"Δ_KIN {m['delta_kin']}, ZMP inside {m['zmp_inside_fraction']}, edge {m['zmp_edge_fraction']}; "
        f"sim fall {truth['fall_time_s']} (loop stopped at robot time {stop_t:.2f} s)"
    )
    assert m["fell"] is False and m["ticks"] == 10000
    assert (
        truth["fall_time_s"] is None or truth["fall_time_s"] > stop_t
    )  # (the damping after the run drops it)
    assert m["deadline_miss_fraction"] is not None and m["latency_ms_p99"] is not None
    assert m["robot_link"]["bad_crc"] == 0 and truth["stats"]["bad_crc"] == 0
    # the loop follows the ramp at once (2-3 ms measured; the controller built after the ramp paused the commands
    # for about 0.3 s)
    assert m["start_up_gap_ms"] < 100.0


def test_killed_sim_robot_gets_damping_then_exit_3(procs, tmp_path) -> None:
    """SIGKILL of the DDS sim-robot: the loop stops commanding once no state came for state_lost_seconds
    (0.2 s on a dds link), sends damping commands (kp 0) for --damp-seconds, then exits 3 with the logs written."""
    domain = _domain()
    model = RobotModel(procs.robot)
    watch = CommandWatch(domain, len(model.config.unitree.motors))
    try:
        sim = procs("sim", "sim-robot", "--robot", procs.robot, "--link", "dds", "--domain", str(domain), *RT)
        sim.wait_line(r"listening on dds://")
        live = _live(
            procs, tmp_path, domain, "--seconds", "30", "--ramp-seconds", "0.5", "--damp-seconds", "0.5", *RT
        )
        live.wait_line(r"ramping")
        time.sleep(2.0)
        assert watch.seen and not watch.seen[-1][1], "no imitation commands before the kill"
        t_kill = time.monotonic()
        sim.p.kill()
        rc = live.wait(timeout=30)
        t_exit = time.monotonic()
        time.sleep(0.1)
    finally:
        watch.close()
    damping = [t for t, d in watch.seen if d and t > t_kill]
    m = _metrics(tmp_path)
    first = damping[0] - t_kill if damping else None
    print(
        f"{procs.robot}: killed sim-robot: first damping command {first:.3f} s after the kill, "
        f"{len(damping)} damping commands, exit {rc} {t_exit - t_kill:.2f} s after it"
    )
    assert rc == 3 and m["stop_reason"] == "robot_state_lost"
    assert damping and first is not None and 0.15 < first < 0.25 + 0.1
    assert len(damping) > 100 and t_exit - t_kill < 0.25 + 0.5 + 6.0  # (then the logs and plots)
    assert m["start_up"]["damping_commands"] == 250


def test_unitree_link_errors(robot, tmp_path) -> None:
    """A robot without a [unitree] table, no robot on the domain, and the start-up refusals: exact messages."""
    link = DdsLink(_domain(), "lo")
    g1 = UnitreeG1(robot, link)
    with pytest.raises(StreamError, match=r"no valid rt/lowstate state within 0.2 s \(is the robot on"):
        g1.connect(0.2)
    theta = robot.q_nominal[7:].copy()
    state = RobotState(
        0.0, 0, 0.0, theta, np.zeros(robot.nj), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros((2, 4))
    )
    g1.check_start(state)
    bad = theta.copy()
    bad[3] = robot.q_upper[3] + 0.5
    with pytest.raises(
        SafetyError, match=rf"refusing to start: 1 joint\(s\) outside their limits: {robot.joint_names[3]}"
    ):
        g1.check_start(
            RobotState(0.0, 0, 0.0, bad, state.theta_dot, state.quat_wxyz, state.gyro, state.forces)
        )
    tilted = np.array([np.cos(0.2), np.sin(0.2), 0.0, 0.0])  # 22.9 deg about x
    with pytest.raises(SafetyError, match=r"the base is tilted 22.9 deg \(limit 15 deg\)"):
        g1.check_start(RobotState(0.0, 0, 0.0, theta, state.theta_dot, tilted, state.gyro, state.forces))
    with pytest.raises(StreamError, match="no state yet, so no mode_machine to echo"):
        g1.send_command(theta, np.zeros(robot.nj))
    toml = robot.config.source.read_text()
    cut = toml.index("[unitree]")
    end = toml.index("# Retargeting")
    no_table = tmp_path / "robot.toml"
    no_table.write_text(toml[:cut] + toml[end:])
    no_table_model = RobotModel(no_table)
    with pytest.raises(
        ConfigError, match=r"has no \[unitree\] table in .*robot.toml: the unitree_hg DDS link needs"
    ):
        UnitreeG1(no_table_model, link)


_PRIORITY_PROBE = """
import json, os
from wbc.live.dds import DdsLink
from wbc.realtime import raise_priority, thread_ids

def policy(tid):
    return os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_getparam(tid).sched_priority, os.getpriority(os.PRIO_PROCESS, tid)

before = thread_ids()
DdsLink(DOMAIN_A, "lo").participant()
early = thread_ids() - before
got = raise_priority()
before = thread_ids()
DdsLink(DOMAIN_B, "lo").participant()
late = thread_ids() - before
print(json.dumps({"got": got, "main": policy(0), "threads": [policy(t) for t in sorted(early | late)],
                  "early": len(early), "late": len(late)}))
"""


def test_dds_threads_run_at_the_loop_priority() -> None:
    """cyclonedds' threads (receive, delivery, events) get the scheduling `raise_priority` gives the loop, whether
    the participant is made before or after it: at normal priority a busy real-time machine starves them and the
    loop sees its robot go silent (benchmarks/dds_starvation.py). In a child process (pytest keeps its priority)."""
    a, b = random.SystemRandom().sample(range(100, 231), 2)
    script = _PRIORITY_PROBE.replace("DOMAIN_A", str(a)).replace("DOMAIN_B", str(b))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    if r["got"] == "normal":
        pytest.skip("no permission to raise the scheduling priority here")
    assert r["early"] >= 3 and r["late"] >= 3  # (recv, dq.user, tev, ...)
    main = r["main"] if r["got"].startswith("fifo") else [0, 0, r["main"][2]]
    assert all(t == main for t in r["threads"]), (r["got"], main, r["threads"])
