"""`UdpRobot`: the controller's side of the binary UDP link to a robot process (`wbc.live.protocol`).

The controller binds its own UDP socket (127.0.0.1, an ephemeral port unless given), sends HELLO to the
robot's port until the first STATE arrives, then reads STATE messages without blocking and sends one
COMMAND per control tick. Datagrams from any other address, and malformed ones, are dropped and
counted (`stats`), never raised.

A dead robot process is detected positively, not by silence: the socket has IP_RECVERR set (Linux), so
the ICMP port-unreachable that the robot's host returns for a COMMAND sent to a closed port (the robot
process has ended) is queued on the socket's error queue with the address it was sent to. The next read
takes it in and `fault()` reports it, within a control period of the port closing (which the kernel does
once it has torn the process down: 2-11 ms after a SIGKILL of a sim-robot here); this works across hosts
as long as the robot's host is up and ICMP is not filtered. The socket stays unconnected (a
connected UDP socket would report the same error, but the kernel would then drop foreign datagrams
without counting them). Elsewhere, or with ICMP filtered, only silence tells (the loop's stale and lost
limits).
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import sys
import time
from collections.abc import Callable

import numpy as np

from wbc.errors import StreamError
from wbc.live.interface import RobotInterface, RobotState
from wbc.live.protocol import (
    DROP_REASONS,
    FLAG_BASE_POSITION,
    MessageType,
    PacketError,
    StateLayout,
    decode,
    encode,
    message_size,
    seq_lost,
    seq_newer,
)

#: Linux's IP_RECVERR (not exported by the socket module) and struct sock_extended_err's head.
IP_RECVERR = getattr(socket, "IP_RECVERR", 11)
_EXTENDED_ERR = struct.Struct("=IBBBBII")  # ee_errno, ee_origin, ee_type, ee_code, ee_pad, ee_info, ee_data
_ICMP_ERRNOS = (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH, errno.EHOSTDOWN)


def _resolve(host: str, port: int) -> tuple[str, int]:
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as exc:
        raise StreamError(f"robot link: cannot resolve host {host!r}: {exc}") from exc
    addr = info[0][4]
    return str(addr[0]), int(addr[1])


class UdpRobot(RobotInterface):
    """A robot behind the UDP protocol of `wbc.live.protocol` (e.g. ``wbc sim-robot --port P``).

    Args:
        host, port: the robot process's address.
        joint_names: the controller's joint order (nj names; the robot must send nj joints).
        local_host, local_port: where this side binds (default 127.0.0.1 and an ephemeral port).
        rcvbuf: requested socket receive buffer [bytes].
        clock: time source of `recv_time` (default time.monotonic).
    """

    def __init__(
        self,
        host: str,
        port: int,
        joint_names: tuple[str, ...],
        *,
        local_host: str = "127.0.0.1",
        local_port: int = 0,
        rcvbuf: int = 1 << 18,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.joint_names = tuple(joint_names)
        self.nj = len(self.joint_names)
        self.peer = _resolve(host, int(port))
        self.clock = clock
        self.layout = StateLayout(self.nj)
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise StreamError(f"robot link: cannot create a UDP socket: {exc}") from exc
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf))
            sock.bind((local_host, int(local_port)))
        except (OSError, OverflowError) as exc:
            sock.close()
            raise StreamError(f"robot link: cannot bind UDP {local_host}:{local_port}: {exc}") from exc
        self.recverr = False  # ICMP errors reported with their address (Linux)
        if sys.platform.startswith("linux"):
            try:
                sock.setsockopt(socket.IPPROTO_IP, IP_RECVERR, 1)
                self.recverr = True
            except OSError:
                pass
        sock.setblocking(False)
        self._sock = sock
        self.local_address: tuple[str, int] = sock.getsockname()[:2]
        self._buf = bytearray(max(message_size(MessageType.STATE, self.nj) + 1, 2048))
        self._view = memoryview(self._buf)
        self._accept = (MessageType.STATE,)
        self._state: RobotState | None = None
        self._last_seq: int | None = None
        self._lost = 0
        self._cmd_seq = 0
        self._closed = False
        self._refused: str | None = None
        self.last_icmp_error: str | None = None
        self._stats = {"received": 0, "good": 0, "commands_sent": 0, "send_errors": 0, "seq_gaps": 0}
        self._stats.update({"refused": 0, "icmp_errors": 0})
        self._stats.update({r: 0 for r in DROP_REASONS})

    @property
    def url(self) -> str:
        return f"udp://{self.peer[0]}:{self.peer[1]}"

    @property
    def stats(self) -> dict[str, int]:
        """received, good, commands_sent, send_errors, seq_gaps, refused (ICMP port unreachable from the
        robot's address), icmp_errors (other ICMP errors), and one counter per drop reason."""
        return dict(self._stats)

    def fault(self) -> str | None:
        """A message once the robot's port was reported closed (its process has ended), else None."""
        return self._refused

    def _read_errors(self) -> None:
        """Empty the socket's error queue: an ICMP port unreachable for the robot's address is the robot
        gone (`fault`); other ICMP errors are counted only (silence tells the rest)."""
        while True:
            try:
                _, anc, _, addr = self._sock.recvmsg(1, 512, socket.MSG_ERRQUEUE)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            code = 0
            for level, kind, data in anc:
                if level == socket.IPPROTO_IP and kind == IP_RECVERR and len(data) >= _EXTENDED_ERR.size:
                    code = _EXTENDED_ERR.unpack_from(data)[0]
            to = (str(addr[0]), int(addr[1])) if addr else None
            if code == errno.ECONNREFUSED and to == self.peer:
                self._stats["refused"] += 1
                if self._refused is None:
                    self._refused = (
                        f"robot link {self.url}: the robot's port is closed (ICMP port unreachable: "
                        "the robot process has ended)"
                    )
            elif code:
                self._stats["icmp_errors"] += 1
                self.last_icmp_error = f"{os.strerror(code)} (sending to {to})"

    def _send(self, data: bytes) -> None:
        for _ in range(2):
            try:
                self._sock.sendto(data, self.peer)
                return
            except OSError as exc:
                if exc.errno not in _ICMP_ERRNOS:
                    break
                # the pending ICMP error of an earlier datagram (reported once, by whichever call comes
                # first): take it in and send this one again
                self._read_errors()
        self._stats["send_errors"] += 1  # the watchdogs notice a dead robot

    def _drain(self) -> int:
        """Take in every datagram waiting; returns how many (errors not counted)."""
        L = self.layout
        got = 0
        while True:
            try:
                n, addr = self._sock.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError):
                return got
            except OSError as exc:
                if exc.errno in _ICMP_ERRNOS:  # an ICMP error (IP_RECVERR): its address is queued
                    self._read_errors()
                    continue
                raise StreamError(f"robot link {self.url}: receive failed: {exc}") from exc
            got += 1
            self._stats["received"] += 1
            if (addr[0], addr[1]) != self.peer:
                self._stats["foreign_sender"] += 1
                continue
            try:
                msg = decode(self._view[:n], self.nj, self._accept)
            except PacketError as e:
                self._stats[e.reason] += 1
                continue
            if not seq_newer(msg.seq, self._last_seq):
                self._stats["stale"] += 1
                continue
            lost = seq_lost(msg.seq, self._last_seq)
            if lost:
                self._stats["seq_gaps"] += 1
                self._lost += lost
            self._last_seq = msg.seq
            self._stats["good"] += 1
            p = msg.payload  # (the message's own: the fields are views of it)
            self._state = RobotState(
                t=float(p[L.t_robot]),
                seq=msg.seq,
                recv_time=self.clock(),
                theta=p[L.theta],
                theta_dot=p[L.theta_dot],
                quat_wxyz=p[L.quat],
                gyro=p[L.gyro],
                forces=p[L.forces].reshape(2, 4),
                p_world_base=p[L.base] if msg.flags & FLAG_BASE_POSITION else None,
            )

    def wait_readable(self, timeout: float) -> None:
        """Wait up to `timeout` [s] for a datagram; take in whatever arrived (stamping its arrival)."""
        try:
            ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout))
        except InterruptedError:
            return
        if ready and not self._drain():
            self._read_errors()  # readable with nothing to read: only the error queue (POLLERR)

    def read_state(self) -> RobotState:
        self._drain()
        if self._state is None:
            raise StreamError(f"robot link {self.url}: no state received from the robot yet")
        if self._lost:
            self._state.lost, self._lost = self._lost, 0
        else:
            self._state.lost = 0
        return self._state

    def connect(self, timeout: float = 5.0) -> RobotState:
        """Send HELLO every 50 ms until the first STATE arrives (at most `timeout` [s]). A closed port
        (ICMP port unreachable) before the robot has started is retried, and said in the error."""
        deadline = self.clock() + timeout
        seq = 0
        while True:
            self._send(encode(MessageType.HELLO, self.nj, seq, self.clock()))
            seq += 1
            until = min(self.clock() + 0.05, deadline)
            while self.clock() < until:
                self._drain()
                if self._state is not None:
                    self._read_errors()
                    self._refused = None  # the robot answers: refusals of earlier HELLOs are history
                    return self.read_state()
                time.sleep(0.002)
            if self.clock() >= deadline:
                dropped = {r: self._stats[r] for r in DROP_REASONS if self._stats[r]}
                refused = self._stats["refused"]
                raise StreamError(
                    f"robot link {self.url}: no state from the robot within {timeout:g} s "
                    f"(is `wbc sim-robot --port {self.peer[1]}` or the robot running?"
                    + (f"; nothing listens on that port: {refused} HELLO(s) refused" if refused else "")
                    + (f"; dropped packets: {dropped})" if dropped else ")")
                )

    def send_command(self, theta_target: np.ndarray, theta_dot_target: np.ndarray) -> None:
        payload = np.concatenate([theta_target, theta_dot_target])
        ack = self._state.seq if self._state is not None else 0
        self._send(encode(MessageType.COMMAND, self.nj, self._cmd_seq, self.clock(), payload, ack=ack))
        self._cmd_seq += 1
        self._stats["commands_sent"] += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._send(encode(MessageType.BYE, self.nj, 0, self.clock()))
        self._sock.close()
