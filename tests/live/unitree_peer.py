"""A stand-in Unitree robot for the interoperability tests, written from the contract alone (no wbc code for the
messages or the CRC): its own unitree_hg IDL structs, cyclonedds' own serializer, its own CRC.

    python tests/live/unitree_peer.py --domain N --report OUT.json [--good-seconds S] [--bad-seconds S]

It publishes ``LowState_`` on ``rt/lowstate`` at 250 Hz: a robot standing still (the angles and torques of
`--angles` and `--torques`, JSON lists per motor slot), with a correct CRC until it has taken
`--good-commands` commands (at most `--max-seconds`), then with a wrong CRC for `--bad-seconds`. It takes every ``LowCmd_`` on ``rt/lowcmd``,
checks its CRC with its own code, and writes a report: commands received, CRC failures, and per command
its arrival time (relative to the switch to bad CRCs), whether all kp are 0 (damping), and its targets.
"""

import argparse
import json
import struct
import time
from dataclasses import dataclass

from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
from cyclonedds.idl.types import array, float32, int16, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


@final
@dataclass
class MotorCmd_(IdlStruct, typename="unitree_hg.msg.dds_.MotorCmd_"):  # noqa: N801
    mode: uint8
    q: float32
    dq: float32
    tau: float32
    kp: float32
    kd: float32
    reserve: uint32


@final
@dataclass
class LowCmd_(IdlStruct, typename="unitree_hg.msg.dds_.LowCmd_"):  # noqa: N801
    mode_pr: uint8
    mode_machine: uint8
    motor_cmd: array[MotorCmd_, 35]
    reserve: array[uint32, 4]
    crc: uint32


@final
@dataclass
class IMUState_(IdlStruct, typename="unitree_hg.msg.dds_.IMUState_"):  # noqa: N801
    quaternion: array[float32, 4]
    gyroscope: array[float32, 3]
    accelerometer: array[float32, 3]
    rpy: array[float32, 3]
    temperature: int16


@final
@dataclass
class MotorState_(IdlStruct, typename="unitree_hg.msg.dds_.MotorState_"):  # noqa: N801
    mode: uint8
    q: float32
    dq: float32
    ddq: float32
    tau_est: float32
    temperature: array[int16, 2]
    vol: float32
    sensor: array[uint32, 2]
    motorstate: uint32
    reserve: array[uint32, 4]


@final
@dataclass
class LowState_(IdlStruct, typename="unitree_hg.msg.dds_.LowState_"):  # noqa: N801
    version: array[uint32, 2]
    mode_pr: uint8
    mode_machine: uint8
    tick: uint32
    imu_state: IMUState_
    motor_state: array[MotorState_, 35]
    wireless_remote: array[uint8, 40]
    reserve: array[uint32, 4]
    crc: uint32


def _table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 24
        for _ in range(8):
            crc = ((crc << 1) ^ 0x04C11DB7) if crc & 0x80000000 else (crc << 1)
            crc &= 0xFFFFFFFF
        table.append(crc)
    return table


TABLE = _table()


def crc_words(packed: bytes) -> int:
    """CRC-32/MPEG-2 over the little-endian words of `packed` but the last, each word most significant bit first."""
    crc = 0xFFFFFFFF
    n = len(packed) // 4 - 1
    for (word,) in struct.iter_unpack("<I", packed[: 4 * n]):
        for shift in (24, 16, 8, 0):
            crc = ((crc << 8) & 0xFFFFFFFF) ^ TABLE[((crc >> 24) ^ (word >> shift)) & 0xFF]
    return crc


def pack_cmd(c: LowCmd_) -> bytes:
    out = struct.pack("<2B2x", c.mode_pr, c.mode_machine)
    for m in c.motor_cmd:
        out += struct.pack("<B3x5fI", m.mode, m.q, m.dq, m.tau, m.kp, m.kd, m.reserve)
    return out + struct.pack("<5I", *c.reserve, c.crc)


def pack_state(s: LowState_) -> bytes:
    i = s.imu_state
    out = struct.pack("<2I2B2xI", *s.version, s.mode_pr, s.mode_machine, s.tick)
    out += struct.pack("<13fh2x", *i.quaternion, *i.gyroscope, *i.accelerometer, *i.rpy, i.temperature)
    for m in s.motor_state:
        out += struct.pack(
            "<B3x4f2hf7I", m.mode, m.q, m.dq, m.ddq, m.tau_est, *m.temperature, m.vol, *m.sensor, m.motorstate,
            *m.reserve,
        )  # fmt: skip
    return out + struct.pack("<40B5I", *s.wireless_remote, *s.reserve, s.crc)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--report", required=True)
    ap.add_argument("--angles", required=True, help="JSON list: the joint angle of each motor slot [rad]")
    ap.add_argument("--torques", required=True, help="JSON list: tau_est of each motor slot [N·m]")
    ap.add_argument("--good-commands", type=int, default=300)
    ap.add_argument("--max-seconds", type=float, default=60.0)
    ap.add_argument("--bad-seconds", type=float, default=2.0)
    args = ap.parse_args()
    angles, torques = json.loads(args.angles), json.loads(args.torques)
    xml = '<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface name="lo"/></Interfaces></General></Domain></CycloneDDS>'
    domain = Domain(args.domain, xml)  # noqa: F841 - lives as long as the participant
    dp = DomainParticipant(args.domain)
    writer = DataWriter(dp, Topic(dp, "rt/lowstate", LowState_))
    keep = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(2000))
    reader = DataReader(dp, Topic(dp, "rt/lowcmd", LowCmd_), qos=keep)
    motors = [
        MotorState_(1 if k < len(angles) else 0, angles[k] if k < len(angles) else 0.0, 0.0, 0.0,
                    torques[k] if k < len(torques) else 0.0, [0, 0], 0.0, [0, 0], 0, [0] * 4)
        for k in range(35)
    ]  # fmt: skip
    imu = IMUState_([1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0, 0.0, 9.81], [0.0] * 3, 0)
    state = LowState_([1, 0], 0, 7, 0, imu, motors, [0] * 40, [0] * 4, 0)
    commands, crc_failures, states = [], 0, {"good": 0, "bad": 0}
    print("peer: publishing", flush=True)
    t0 = time.monotonic()
    t_switch = t0 + args.max_seconds
    period = 1.0 / 250.0
    k = 0
    while time.monotonic() < t_switch + args.bad_seconds:
        now = time.monotonic()
        if len(commands) >= args.good_commands and t_switch > now:
            t_switch = now
        bad = now >= t_switch
        state.tick = int((now - t0) * 1000) & 0xFFFFFFFF
        state.crc = 0
        crc = crc_words(pack_state(state))
        state.crc = crc ^ 0xDEADBEEF if bad else crc
        writer.write(state)
        states["bad" if bad else "good"] += 1
        for c in reader.take(N=2000):
            if not hasattr(c, "motor_cmd"):  # (an InvalidSample: a writer left)
                continue
            t_rx = time.monotonic() - t_switch
            if crc_words(pack_cmd(c)) != c.crc:
                crc_failures += 1
            commands.append(
                {
                    "t": t_rx,
                    "damping": all(m.kp == 0.0 for m in c.motor_cmd[: len(angles)]),
                    "q": [m.q for m in c.motor_cmd[: len(angles)]],
                    "mode_machine": c.mode_machine,
                }
            )
        k += 1
        time.sleep(max(0.0, t0 + k * period - time.monotonic()))
    with open(args.report, "w") as f:
        json.dump({"commands": commands, "crc_failures": crc_failures, "states": states}, f)
    print("peer: done", flush=True)


if __name__ == "__main__":
    main()
