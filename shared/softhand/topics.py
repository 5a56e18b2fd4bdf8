"""The topic table: every key of the bus, with its message, QoS and who may publish it.

Declared once, read by the typed bus helpers (`Node.publisher(TOPICS.finger_duty,
finger=i)`, `Node.subscribe(TOPICS.finger_state, cb, finger=i)`), by the docs
(docs/bus.md), and by whoever derives access rules (a Zenoh ACL allows each
publisher its own keys). Plain data: no Zenoh import, so the contract stays
usable without a session.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from .contract import (
    FINGERS,
    BoardStatus,
    CalibrationModel,
    CmdVerdict,
    FingerCmd,
    FingerControl,
    FingerDuty,
    FingerState,
    Message,
    SensorFrame,
    ServiceStatus,
    SimAction,
    SimScene,
    SimTruth,
)

M = TypeVar("M", bound=Message)


@dataclass(frozen=True)
class QoS:
    """Zenoh QoS of a key, by name (`zenoh.Priority.<priority>`, `zenoh.CongestionControl.<congestion>`)."""

    priority: str = "DATA"
    express: bool = False
    congestion: str = "DROP"


REALTIME = QoS("REAL_TIME", express=True, congestion="DROP")  # the control loop: never stall, newest wins
COMMAND = QoS("DATA", express=False, congestion="BLOCK")  # a command must not be dropped
TELEMETRY = QoS()

CLIENT = "client"  # any program that is not a service: the CLI, the supervisor's tools, tests, other languages


@dataclass(frozen=True)
class Topic(Generic[M]):
    """One key pattern under `softhand/<hand>/`; `{finger}` and `{service}` are its fields."""

    name: str
    pattern: str
    message: type[M] | None
    qos: QoS
    publishers: tuple[str, ...]
    when: str = ""
    queryable: bool = False
    note: str = ""  # how docs/bus.md names it beside its key, e.g. "queryable"
    _re: re.Pattern = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rx = re.escape(self.pattern).replace(r"\{finger\}", r"(?P<finger>[1-9])").replace(
            r"\{service\}", r"(?P<service>[^/]+)")
        object.__setattr__(self, "_re", re.compile(rf"softhand/(?P<hand>[^/]+)/{rx}"))

    @property
    def per_finger(self) -> bool:
        return "{finger}" in self.pattern

    @property
    def encoding(self) -> str:
        """The Zenoh encoding of its payloads, e.g. `application/msgpack;softhand/FingerState/v1`."""
        return self.message.ENCODING if self.message is not None else ""

    def key(self, hand: str, finger: int | None = None, service: str | None = None) -> str:
        """The concrete key; `finger=None` on a per-finger topic gives the `*` wildcard over fingers."""
        if finger is not None and finger not in FINGERS:
            raise ValueError(f"finger {finger} is not one of {FINGERS}")
        return f"softhand/{hand}/" + self.pattern.format(
            finger="*" if finger is None else finger, service="*" if service is None else service)

    def match(self, key: str) -> dict | None:
        """`{"hand": ..., "finger": int, "service": ...}` of a key of this topic, else None."""
        m = self._re.fullmatch(key)
        if m is None:
            return None
        d: dict = m.groupdict()
        if "finger" in d:
            d["finger"] = int(d["finger"])
            if d["finger"] not in FINGERS:
                return None
        return d


@dataclass(frozen=True)
class Topics:
    sensors: Topic[SensorFrame] = Topic(
        "sensors", "board/sensors", SensorFrame, REALTIME, ("board-io", "replay"),
        "every sensor frame from the board, the moment it is decoded (60 Hz default, works at 1 kHz)")
    board_status: Topic[BoardStatus] = Topic(
        "board_status", "board/status", BoardStatus, TELEMETRY, ("board-io",), "1 Hz and on change (at most 20 Hz)")
    finger_state: Topic[FingerState] = Topic(
        "finger_state", "finger/{finger}/state", FingerState, REALTIME, ("force-estimator",), "every sensor frame")
    finger_cmd: Topic[FingerCmd] = Topic(
        "finger_cmd", "finger/{finger}/cmd", FingerCmd, COMMAND, ("supervisor", CLIENT), "on demand")
    finger_duty: Topic[FingerDuty] = Topic(
        "finger_duty", "finger/{finger}/duty", FingerDuty, REALTIME, ("finger-controller-{finger}",),
        "every control step (on an insecure bus a client may, when no controller runs)")
    finger_control: Topic[FingerControl] = Topic(
        "finger_control", "finger/{finger}/control", FingerControl, REALTIME, ("finger-controller-{finger}",),
        "every control step, at most 100 Hz (at once on a change of mode, contact, fault, event or command verdict)")
    calibration: Topic[CalibrationModel] = Topic(
        "calibration", "calibration/{finger}", CalibrationModel, TELEMETRY, ("force-estimator",), "on query",
        queryable=True, note="queryable")
    cmd_verdict: Topic[CmdVerdict] = Topic(
        "cmd_verdict", "finger/{finger}/cmd", CmdVerdict, COMMAND, ("finger-controller-{finger}",),
        "on query (`get` with a FingerCmd payload): the command is applied and its own verdict returned",
        queryable=True, note="query reply")
    sim_truth: Topic[SimTruth] = Topic(
        "sim_truth", "sim/truth", SimTruth, TELEMETRY, ("sim-board",), "every physics frame it reports (>= 60 Hz)")
    sim_scene: Topic[SimScene] = Topic(
        "sim_scene", "sim/scene", SimScene, COMMAND, ("supervisor", CLIENT), "before a trial")
    sim_action: Topic[SimAction] = Topic(
        "sim_action", "sim/action", SimAction, COMMAND, ("supervisor", CLIENT), "on demand")
    status: Topic[ServiceStatus] = Topic(
        "status", "status/{service}", ServiceStatus, TELEMETRY, ("{service}",), "1 Hz")
    alive: Topic = Topic(
        "alive", "alive/{service}", None, TELEMETRY, ("{service}",), "while it runs (liveliness token, no payload)")

    def all(self) -> tuple[Topic, ...]:
        return tuple(getattr(self, n) for n in self.__dataclass_fields__)

    def of_key(self, key: str) -> tuple[Topic, dict] | None:
        """The topic a concrete key belongs to, with its fields (None for a key outside the table)."""
        for t in self.all():
            m = t.match(key)
            if m is not None:
                return t, m
        return None


TOPICS = Topics()
