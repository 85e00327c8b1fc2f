"""DDS transport for the Unitree G1 (`cyclonedds`, the ``[unitree]`` extra): the `unitree_hg` types and raw topics.

The IDL structs below carry the contract's exact type names (``unitree_hg.msg.dds_.LowCmd_`` …, all
``final``), so that DDS discovery matches them with the robot's own definitions. Samples are written and
taken as wire bytes (`wbc.live.unitree_wire`): cyclonedds' Python serializer costs about 0.5 ms per
``LowCmd_`` and more per ``LowState_``, a quarter of the 2-ms period, while the byte map costs microseconds.
`RawTopic` reaches the raw write and take of cyclonedds' C layer for that; it is the one place that
depends on cyclonedds internals (the extra pins the major version).
"""

# No `from __future__ import annotations`: cyclonedds reads the IDL structs' annotations as types.
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, urlsplit

from wbc.errors import ConfigError, StreamError
from wbc.realtime import register_io_threads, thread_ids

try:
    from cyclonedds._clayer import ddspy_take, ddspy_write
    from cyclonedds.core import DDSException, InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.annotations import final
    from cyclonedds.idl.types import array, float32, int16, uint8, uint32
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
except ImportError as _exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "the Unitree DDS backend needs the cyclonedds package: pip install 'wbc[unitree]' "
        f"(or pip install 'cyclonedds>=11,<12'); import failed with: {_exc}"
    ) from _exc

TOPIC_LOWCMD = "rt/lowcmd"
TOPIC_LOWSTATE = "rt/lowstate"


@final
@dataclass
class MotorCmd_(IdlStruct, typename="unitree_hg.msg.dds_.MotorCmd_"):  # noqa: N801 - the IDL name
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


@dataclass(frozen=True)
class DdsLink:
    """Where DDS runs: a domain id and the network interface it binds (e.g. ``lo``, ``eth0``; None: all)."""

    domain: int = 0
    interface: str | None = None

    @classmethod
    def parse(cls, url: str) -> "DdsLink":
        """``dds://IFACE?domain=N`` (``dds://?domain=N`` or ``dds://`` for every interface, domain 0)."""
        parts = urlsplit(url)
        if parts.scheme != "dds":
            raise ConfigError(f"robot link {url!r}: expected dds://IFACE?domain=N")
        query = parse_qs(parts.query)
        unknown = sorted(set(query) - {"domain"})
        if unknown:
            raise ConfigError(f"robot link {url!r}: unknown option(s) {', '.join(unknown)}; valid: domain")
        domain = 0
        if "domain" in query:
            try:
                domain = int(query["domain"][-1])
            except ValueError:
                raise ConfigError(f"robot link {url!r}: domain must be an integer 0..232") from None
        return cls(domain=domain, interface=parts.netloc or None).checked()

    def checked(self) -> "DdsLink":
        if not 0 <= self.domain <= 232:
            raise ConfigError(f"DDS domain {self.domain} out of range; valid: 0..232")
        if self.interface is not None and not self.interface.replace(".", "").replace("-", "").isalnum():
            raise ConfigError(f"DDS network interface {self.interface!r}: expected a name like lo or eth0")
        return self

    @property
    def url(self) -> str:
        return f"dds://{self.interface or ''}?domain={self.domain}"

    def config_xml(self) -> str:
        general = ""
        if self.interface:
            general = (
                f'<General><Interfaces><NetworkInterface name="{self.interface}"/></Interfaces></General>'
            )
        return f'<CycloneDDS><Domain id="any">{general}</Domain></CycloneDDS>'

    def participant(self) -> Any:
        """A DomainParticipant on this domain, bound to the interface."""
        xml = self.config_xml()
        known = _DOMAINS.get(self.domain)
        if known is not None and known[0] != xml:
            raise StreamError(
                f"DDS {self.url}: domain {self.domain} is already joined by this process on another interface"
            )
        before = thread_ids()
        try:
            if known is None:
                known = _DOMAINS[self.domain] = (xml, Domain(self.domain, xml))
            participant = DomainParticipant(self.domain)
        except DDSException as exc:
            raise StreamError(
                f"DDS {self.url}: cannot join the domain (is the interface up?): {exc}"
            ) from exc
        # cyclonedds' receive and delivery threads take the loop's scheduling (`wbc.realtime.raise_priority`)
        register_io_threads(thread_ids() - before)
        return participant


#: One Domain per id and process (cyclonedds refuses a second configuration of a domain it runs).
_DOMAINS: dict[int, tuple[str, Any]] = {}


_TAKE_MASK = SampleState.Any | ViewState.Any | InstanceState.Any


class RawTopic:
    """One topic's writer and/or reader, exchanging wire bytes (CDR with header)."""

    def __init__(
        self, participant: Any, name: str, data_type: type, *, write: bool, read: bool, depth: int = 8
    ):
        self.name = name
        self.topic = Topic(participant, name, data_type)
        qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(depth))
        self.writer = DataWriter(participant, self.topic, qos=qos) if write else None
        self.reader = DataReader(participant, self.topic, qos=qos) if read else None
        self.depth = depth
        self._waitset = None
        if self.reader is not None:
            self._waitset = WaitSet(participant)
            self._condition = ReadCondition(self.reader, _TAKE_MASK)
            self._waitset.attach(self._condition)

    def wait(self, timeout: float) -> bool:
        """Block up to `timeout` [s] until a sample is there to take; True if one is."""
        return self._waitset.wait(max(0, int(timeout * 1e9))) > 0  # type: ignore[union-attr]

    def write(self, data: bytes) -> None:
        ret = ddspy_write(self.writer._ref, data)  # type: ignore[union-attr]
        if ret < 0:
            raise StreamError(f"DDS write on {self.name} failed (code {ret})")

    def take(self) -> list[bytes]:
        """Every sample that arrived since the last take (oldest first), as wire bytes."""
        got = ddspy_take(self.reader._ref, _TAKE_MASK, self.depth)  # type: ignore[union-attr]
        if isinstance(got, int):
            raise StreamError(f"DDS take on {self.name} failed (code {got})")
        return [data for data, info in got if info.valid_data]

    def matched(self) -> int:
        """Matched remote endpoints (subscriptions of the writer, else publications of the reader)."""
        if self.writer is not None:
            return len(self.writer.get_matched_subscriptions())
        return len(self.reader.get_matched_publications())  # type: ignore[union-attr]
