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
        self._local: LocalHop | None = None  # set by local_hop(): same-process subscribers called at once
        self._local_fns: tuple = ()
        self._local_version = -1

    def stamp_source(self) -> TypedPublisher[M]:
        """Attach this publisher's id (its session's zid) to every put as Zenoh source info, which
        Zenoh does not do by itself: board-io accepts a finger's duty only from the session that
        holds that finger's controller token (docs/decisions/0015). Returns self."""
        self._source_id = self._pub.id
        return self

    def local_hop(self, hop: LocalHop) -> TypedPublisher[M]:
        """Deliver every put to the matching subscribers of this process first, in the putting thread
        (hand-core, docs/decisions/0025); the bus still gets every put. Returns self."""
        self._local = hop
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
        si = None
        if self._source_id is not None:
            self._source_sn = (self._source_sn + 1) & 0xFFFFFFFF
            si = zenoh.SourceInfo(self._source_id, self._source_sn)
        hop = self._local
        if hop is not None:
            if self._local_version != hop.version:
                self._local_fns, self._local_version = hop.targets(self.key), hop.version
            if self._local_fns:
                sample = LocalSample(self.key, bytes(data), si)
                for fn in self._local_fns:
                    fn(sample)  # a Node-guarded callback: it never raises into the publisher
        if si is None:
            self._pub.put(data)
        else:
            self._pub.put(data, source_info=si)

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


class _Payload:
    __slots__ = ("_data",)

    def __init__(self, data: bytes):
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class LocalSample:
    """What a subscriber reads of a zenoh.Sample (key, payload bytes, source info), for a delivery inside
    the process: the subscriber decodes and validates these bytes exactly as the ones from the bus."""

    __slots__ = ("key_expr", "payload", "source_info")

    def __init__(self, key: str, data: bytes, source_info=None):
        self.key_expr, self.payload, self.source_info = key, _Payload(data), source_info


class LocalHop:
    """The in-process hop of a co-located hand (hand-core, docs/decisions/0025-colocated-hand-core.md).

    For the key expressions it was given (the hot path: sensors, states, duties), a put by a node of
    this process calls that process's subscribers of the key directly, in the putting thread, with the
    very bytes the bus gets; those subscribers take only REMOTE samples from Zenoh, so nothing arrives
    twice, and a foreign writer on the bus still reaches (and is refused by) the same checks.
    """

    def __init__(self, key_exprs):
        self._hot = [zenoh.KeyExpr(k) for k in key_exprs]
        self._subs: list[tuple[zenoh.KeyExpr, Callable]] = []
        self.version = 0

    def wants(self, key: str) -> bool:
        ke = zenoh.KeyExpr(key)
        return any(h.intersects(ke) for h in self._hot)

    def register(self, key: str, fn: Callable) -> None:
        self._subs.append((zenoh.KeyExpr(key), fn))
        self.version += 1

    def unregister(self, fn: Callable) -> None:
        self._subs = [(k, f) for k, f in self._subs if f is not fn]
        self.version += 1

    def targets(self, key: str) -> tuple:
        ke = zenoh.KeyExpr(key)
        return tuple(fn for k, fn in self._subs if k.intersects(ke))
