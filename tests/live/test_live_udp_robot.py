"""UdpRobot against a scripted robot socket, and against SimRobotServer (in a thread): handshake, decoding,
staleness, gaps, foreign and malformed packets dropped and counted."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from conftest import chain_joint

from wbc.errors import StreamError
from wbc.live.protocol import (
    FLAG_BASE_POSITION,
    MessageType,
    StateLayout,
    decode,
    encode,
    payload_doubles,
)
from wbc.live.udp_robot import UdpRobot

pytestmark = pytest.mark.realtime

NAMES = tuple(f"j{i}" for i in range(5))
NJ = len(NAMES)
L = StateLayout(NJ)


@pytest.fixture
def robot_sock():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    yield s
    s.close()


@pytest.fixture
def link(robot_sock):
    r = UdpRobot("127.0.0.1", robot_sock.getsockname()[1], NAMES)
    yield r
    r.close()


def _state(seq: int, value: float = 0.0, base: bool = False) -> bytes:
    p = np.zeros(payload_doubles(MessageType.STATE, NJ))
    p[L.t_robot] = seq * 0.002
    p[L.theta] = value + np.arange(NJ)
    p[L.theta_dot] = -value
    p[L.quat] = (1.0, 0.0, 0.0, 0.0)
    p[L.gyro] = (0.1, 0.2, 0.3)
    p[L.forces] = np.arange(8.0)
    p[L.base] = (0.0, 0.0, 0.7) if base else np.nan
    return encode(MessageType.STATE, NJ, seq, time.monotonic(), p, flags=FLAG_BASE_POSITION if base else 0)


def _wait_for(link: UdpRobot, key: str, n: int, timeout: float = 2.0) -> None:
    deadline = time.monotonic() + timeout
    while link.stats[key] < n and time.monotonic() < deadline:
        try:
            link.read_state()
        except StreamError:
            pass
        time.sleep(0.001)


def test_handshake_state_and_command(link, robot_sock) -> None:
    result: dict = {}

    def robot() -> None:
        data, addr = robot_sock.recvfrom(2048)
        result["hello"] = decode(data, NJ, tuple(MessageType))
        robot_sock.sendto(_state(0, 1.0, base=True), addr)

    th = threading.Thread(target=robot)
    th.start()
    state = link.connect(timeout=2.0)
    th.join()
    assert result["hello"].kind == MessageType.HELLO
    np.testing.assert_array_equal(state.theta, 1.0 + np.arange(NJ))
    np.testing.assert_array_equal(state.forces, np.arange(8.0).reshape(2, 4))
    np.testing.assert_array_equal(state.gyro, (0.1, 0.2, 0.3))
    assert state.seq == 0 and state.lost == 0 and state.tilt_deg() == 0.0
    np.testing.assert_array_equal(state.p_world_base, (0.0, 0.0, 0.7))
    link.send_command(np.full(NJ, 0.5), np.full(NJ, -0.5))
    msg = decode(robot_sock.recv(2048), NJ, tuple(MessageType))
    assert msg.kind == MessageType.COMMAND and msg.ack == 0
    np.testing.assert_array_equal(msg.payload, np.r_[np.full(NJ, 0.5), np.full(NJ, -0.5)])
    link.close()
    assert decode(robot_sock.recv(2048), NJ, tuple(MessageType)).kind == MessageType.BYE


def test_no_robot_is_a_clear_error() -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there
    r = UdpRobot("127.0.0.1", port, NAMES)
    try:
        with pytest.raises(
            StreamError,
            match=r"no state from the robot within 0.2 s.*sim-robot --port.*nothing listens on that port: "
            r"\d+ HELLO\(s\) refused",
        ):
            r.connect(timeout=0.2)
        assert r.recverr and r.stats["refused"] >= 3
        with pytest.raises(StreamError, match="no state received"):
            r.read_state()
    finally:
        r.close()


def test_closed_robot_port_is_reported_gone(link, robot_sock) -> None:
    """ICMP port unreachable (IP_RECVERR): a robot whose port closed is gone at the next read; a refusal
    for another address is not."""

    def robot() -> None:
        data, addr = robot_sock.recvfrom(2048)
        robot_sock.sendto(_state(0), addr)

    th = threading.Thread(target=robot)
    th.start()
    link.connect(timeout=2.0)
    th.join()
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other_addr = other.getsockname()
    other.close()
    link._sock.sendto(b"x", other_addr)  # noqa: SLF001 - a refusal from an address that is not the robot
    link.send_command(np.zeros(NJ), np.zeros(NJ))
    robot_sock.recv(2048)
    link.read_state()
    assert link.fault() is None and link.stats["icmp_errors"] == 1 and link.stats["refused"] == 0
    robot_sock.close()  # the robot process ends: its port closes
    link.send_command(np.zeros(NJ), np.zeros(NJ))
    link.wait_readable(0.1)  # (the error queue makes the socket readable)
    msg = link.fault()
    assert msg is not None and link.stats["refused"] == 1, link.stats
    assert "the robot's port is closed (ICMP port unreachable: the robot process has ended)" in msg
    assert link.read_state().seq == 0  # the last state is still there


def test_newest_state_stale_gap_and_foreign_packets(link, robot_sock) -> None:
    addr = link.local_address
    for seq in (0, 1, 2):
        robot_sock.sendto(_state(seq, seq), addr)
    _wait_for(link, "good", 3)
    s = link.read_state()
    assert s.seq == 2 and s.lost == 0 and s.theta[0] == 2.0
    again = link.read_state()  # nothing new: the same sample, same arrival time
    assert again.seq == 2 and again.recv_time == s.recv_time
    robot_sock.sendto(_state(1), addr)  # old
    robot_sock.sendto(_state(6), addr)  # 3 lost
    time.sleep(0.05)  # both delivered (localhost); read once: the gap is reported by that read
    s = link.read_state()
    assert s.seq == 6 and s.lost == 3
    assert link.read_state().lost == 0  # reported once
    # malformed datagrams from the robot's address, and anything from another address
    robot_sock.sendto(b"hello", addr)
    good = _state(7)
    robot_sock.sendto(good[:-1] + bytes([good[-1] ^ 0xFF]), addr)  # (setting a byte keeps it 1 time in 256)
    robot_sock.sendto(encode(MessageType.COMMAND, NJ, 8, 0.0, np.zeros(2 * NJ)), addr)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.sendto(_state(9), addr)
    other.close()
    _wait_for(link, "received", 9)
    st = link.stats
    assert st["stale"] == 1 and st["seq_gaps"] == 1 and st["short"] == 1
    assert st["bad_crc"] == 1 and st["unexpected_type"] == 1 and st["foreign_sender"] == 1
    assert st["good"] == 4 and link.read_state().seq == 6


def test_sim_robot_applies_a_command_followed_by_garbage(robot) -> None:
    """A command and then malformed datagrams in the same period: the servos take the command's targets (they
    took the bytes of the garbage read into the same buffer after it, and the G1 fell in the live process test
    beside a busy loop)."""
    from wbc.live.sim_robot import SimRobotServer

    server = SimRobotServer(robot, port=0, rate=500.0)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    addr = ("127.0.0.1", server.port)
    target = np.clip(robot.q_nominal[7:] + 0.05, robot.q_lower, robot.q_upper)
    try:
        client.sendto(encode(MessageType.HELLO, robot.nj, 0, 0.0), addr)
        client.sendto(encode(MessageType.COMMAND, robot.nj, 1, 0.0, np.r_[target, np.zeros(robot.nj)]), addr)
        for junk in (b"\x00" * 40, b"WBCR" + b"\x01" * 40, bytes(range(256)) * 2):
            client.sendto(junk, addr)
        time.sleep(0.05)  # (loopback: queued before the first period drains them)
        out = server.run(seconds=0.004)
    finally:
        client.close()
        server.close()
    assert out["stats"]["commands"] == 1 and out["stats"]["short"] + out["stats"]["bad_size"] >= 1
    applied = server.plant.data.ctrl[server.plant.map.ctrl_index]
    np.testing.assert_array_equal(applied, target)


def test_sim_robot_server_in_a_thread(robot) -> None:
    from wbc.live.sim_robot import SimRobotServer

    server = SimRobotServer(robot, port=0, rate=500.0)
    stop = threading.Event()
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(server.run(stop=stop)), daemon=True)
    th.start()
    link = UdpRobot("127.0.0.1", server.port, robot.joint_names)
    garbage = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s0 = link.connect(timeout=3.0)
        target = robot.q_nominal[7:].copy()
        j = chain_joint(robot, "left_elbow")
        target[j] += 0.3
        deadline = time.monotonic() + 0.6
        while time.monotonic() < deadline:
            link.read_state()  # keep the receive buffer drained, as the loop does
            link.send_command(target, np.zeros(robot.nj))
            garbage.sendto(b"\x00" * 40, ("127.0.0.1", server.port))  # malformed, foreign sender
            time.sleep(0.005)
        s1 = link.read_state()
    finally:
        stop.set()
        th.join(timeout=5.0)
        link.close()
        garbage.close()
        server.close()
    assert s1.seq > s0.seq and s1.p_world_base is not None
    assert abs(s1.theta[j] - target[j]) < 0.05  # the servo followed the command
    assert s1.forces.sum() > 0.8 * robot.mass * 9.81  # standing on its sole sensors
    st = out["stats"]
    assert st["commands"] > 50 and st["hellos"] >= 1 and st["short"] + st["foreign"] >= 50
    assert out["fell"] is False
