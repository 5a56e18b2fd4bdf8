"""Typed publish and subscribe: a topic's message decoded, validated and finger-checked in one place."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Generic, TypeVar

import zenoh

from .contract import ContractError, Message
from .topics import QoS, Topic

M = TypeVar("M", bound=Message)


def zenoh_qos(q: QoS) -> dict[str, Any]:
    """declare_publisher keyword arguments of a topic's QoS."""
    return {"priority": getattr(zenoh.Priority, q.priority), "express": q.express,
            "congestion_control": getattr(zenoh.CongestionControl, q.congestion)}


def decoder(topic: Topic[M], finger: int | None = None) -> Callable[[Any], M]:
    """sample -> validated message of `topic` (raises ContractError), the finger checked against the key."""
    cls = topic.message
    if cls is None:
        raise ValueError(f"topic {topic.name} carries no message")
    decode = cls.decode
    if not (topic.per_finger and "finger" in cls.SPEC):
        return lambda sample: decode(sample.payload.to_bytes())

    fingers_of: dict[str, int | None] = {}  # key -> its finger: a wildcard subscription sees a few keys

    def dec(sample) -> M:
        msg = decode(sample.payload.to_bytes())
        want = finger
        if want is None:
            key = str(sample.key_expr)
            try:
                want = fingers_of[key]
            except KeyError:  # the regex once per key, not per message (board-io: every duty)
                m = topic.match(key)
                want = m["finger"] if m is not None else None
                if len(fingers_of) < 64:
                    fingers_of[key] = want
        got = getattr(msg, "finger", None)
        if got != want:
            raise ContractError(f"finger {got} in the payload but the key names finger {want}")
        return msg
    return dec


def typed_subscriber(session: zenoh.Session, topic: Topic[M], hand: str, callback: Callable[..., Any],
                     on_bad: Callable[[str, Exception], None], *, finger: int | None = None,
                     service: str | None = None, pass_sample: bool = False):
    """Subscribe any session to a topic: `callback(msg)` (or `(msg, sample)`) with the decoded,
    validated message; a bad payload goes to `on_bad(key, error)` and never to `callback`."""
    dec = decoder(topic, finger)

    def run(sample):
        try:
            msg = dec(sample)
        except ContractError as e:
            on_bad(str(sample.key_expr), e)
            return
        if pass_sample:
            callback(msg, sample)
        else:
            callback(msg)
    return session.declare_subscriber(topic.key(hand, finger, service), run)


def query(session: zenoh.Session, topic: Topic[M], hand: str, finger: int | None = None,
          timeout_s: float = 0.5) -> list[M]:
    """Ask a queryable topic: the valid replies, decoded (error replies and bad payloads are skipped)."""
    cls = topic.message
    if not topic.queryable or cls is None:
        raise ValueError(f"topic {topic.name} is not queryable")
    out = []
    for reply in session.get(topic.key(hand, finger), timeout=timeout_s):
        ok = reply.ok
        if ok is None:
            continue
        try:
            out.append(cls.decode(ok.payload.to_bytes()))
        except ContractError:
            continue
    return out


def typed_publisher(session: zenoh.Session, topic: Topic[M], hand: str, finger: int | None = None,
                    service: str | None = None) -> TypedPublisher[M]:
    return TypedPublisher(session, topic, hand, finger, service)


class TypedPublisher(Generic[M]):
    """A declared publisher of one topic: puts messages (or their bytes) with the topic's QoS and encoding."""

    def __init__(self, session: zenoh.Session, topic: Topic[M], hand: str, finger: int | None = None,
                 service: str | None = None):
        if topic.per_finger and finger is None:
            raise ValueError(f"topic {topic.name} is per finger: give finger=")
        self.topic, self.finger = topic, finger
        self.key = topic.key(hand, finger, service)
        self._cls = topic.message
        self._check_finger = topic.per_finger and self._cls is not None and "finger" in self._cls.SPEC
        self._pub = session.declare_publisher(self.key, encoding=zenoh.Encoding(topic.encoding),
                                              **zenoh_qos(topic.qos))
        self._source_id = None  # set by stamp_source()
        self._source_sn = 0

    def stamp_source(self) -> TypedPublisher[M]:
        """Attach this publisher's id (its session's zid) to every put as Zenoh source info, which
        Zenoh does not do by itself: board-io accepts a finger's duty only from the session that
        holds that finger's controller token (docs/decisions/0015). Returns self."""
        self._source_id = self._pub.id
        return self

    def put(self, msg: M | bytes) -> None:
        if isinstance(msg, (bytes, bytearray)):  # pre-encoded on a hot path (board-io's sensor frames)
            self._put(msg)
            return
        if type(msg) is not self._cls:
            raise TypeError(f"{self.key} carries {self.topic.encoding}, not {type(msg).__name__}")
        if self._check_finger and msg.finger != self.finger:  # type: ignore[attr-defined]
            raise ValueError(f"finger {msg.finger} message on finger {self.finger}'s key")  # type: ignore[attr-defined]
        self._put(msg.encode())

    def _put(self, data) -> None:
        if self._source_id is None:
            self._pub.put(data)
            return
        self._source_sn = (self._source_sn + 1) & 0xFFFFFFFF
        self._pub.put(data, source_info=zenoh.SourceInfo(self._source_id, self._source_sn))

    def undeclare(self) -> None:
        self._pub.undeclare()


class TypedRing(Generic[M]):
    """A RingChannel subscriber that hands out decoded messages; bad ones are counted and skipped."""

    def __init__(self, sub, dec: Callable[[Any], M], on_bad: Callable[[str, Exception], None]):
        self._sub, self._dec, self._on_bad = sub, dec, on_bad

    def try_recv(self) -> M | None:
        while True:
            sample = self._sub.try_recv()
            if sample is None:
                return None
            try:
                return self._dec(sample)
            except ContractError as e:
                self._on_bad(str(sample.key_expr), e)

    def undeclare(self) -> None:
        self._sub.undeclare()
