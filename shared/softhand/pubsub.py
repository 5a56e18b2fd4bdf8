"""Typed publish and subscribe: a topic's message decoded, validated and finger-checked in one place."""

from __future__ import annotations

import threading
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
    decode, checked = cls.decode, cls.checked

    def validated(sample) -> M:
        # a LocalHop delivery may carry the publisher's message: the same checks, no msgpack
        if type(sample) is LocalSample and sample.payload.message is not None:
            return checked(sample.payload.message)
        return decode(sample.payload.to_bytes())
    if not (topic.per_finger and "finger" in cls.SPEC):
        return validated

    fingers_of: dict[str, int | None] = {}  # key -> its finger: a wildcard subscription sees a few keys

    def dec(sample) -> M:
        if type(sample) is LocalSample and sample.payload.message is not None:
            msg = checked(sample.payload.message)
        else:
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
                 service: str | None = None, *, local: LocalHop | None = None):
        """`local` (hand-core's direct hop, docs/decisions/0025): this process's subscribers of the key are
        called directly (`local_hop`), so Zenoh carries the puts to other processes only, and only while
        one of them subscribes (a matching listener): no Zenoh put, no routing, for a key nobody outside
        this process reads (most telemetry of a hand nobody watches)."""
        if topic.per_finger and finger is None:
            raise ValueError(f"topic {topic.name} is per finger: give finger=")
        self.topic, self.finger = topic, finger
        self.key = topic.key(hand, finger, service)
        self._cls = topic.message
        self._check_finger = topic.per_finger and self._cls is not None and "finger" in self._cls.SPEC
        extra = {"allowed_destination": zenoh.Locality.REMOTE} if local is not None else {}
        self._pub = session.declare_publisher(self.key, encoding=zenoh.Encoding(topic.encoding),
                                              **zenoh_qos(topic.qos), **extra)
        self._source_id = None  # set by stamp_source()
        self._source_sn = 0
        self._local: LocalHop | None = None  # set by local_hop(): same-process subscribers called at once
        self._local_fns: tuple = ()
        self._local_version = -1
        self.remote = True  # a subscriber outside this process may read the key (always, without `local`)
        self.skipped = 0  # puts no one outside this process subscribed to (not handed to Zenoh)
        self._matching = None
        if local is not None:
            self._matching = self._pub.declare_matching_listener(self._on_matching)
            self.remote = bool(self._pub.matching_status.matching)
            self.local_hop(local)

    def _on_matching(self, status) -> None:
        self.remote = bool(status.matching)

    def stamp_source(self) -> TypedPublisher[M]:
        """Attach this publisher's id (its session's zid) to every put as Zenoh source info, which
        Zenoh does not do by itself: board-io accepts a finger's duty only from the session that
        holds that finger's controller token (docs/decisions/0015). Returns self."""
        self._source_id = self._pub.id
        return self

    def local_hop(self, hop: LocalHop) -> TypedPublisher[M]:
        """Deliver every put to the matching subscribers of this process first, in the putting thread
        (hand-core, docs/decisions/0025); the bus still gets every put, after the chain of direct calls
        the put started (LocalHop: the valve before the telemetry). Returns self."""
        self._local = hop
        return self

    @property
    def hopped(self) -> bool:
        """Whether this process's subscribers get its puts directly (a LocalHop): then putting the message
        object is cheaper than pre-encoded bytes, which would be decoded here again."""
        return self._local is not None

    def put(self, msg: M | bytes) -> None:
        """Put a message (or its bytes). With a LocalHop the message object itself may be encoded only after
        put returns (at the end of the chain it was put in): do not change it once put."""
        if isinstance(msg, (bytes, bytearray)):  # pre-encoded on a hot path (board-io's sensor frames)
            self._put(msg)
            return
        if type(msg) is not self._cls:
            raise TypeError(f"{self.key} carries {self.topic.encoding}, not {type(msg).__name__}")
        if self._check_finger and msg.finger != self.finger:  # type: ignore[attr-defined]
            raise ValueError(f"finger {msg.finger} message on finger {self.finger}'s key")  # type: ignore[attr-defined]
        if not self.wanted:  # nobody reads it: not even encoded
            self.skipped += 1
            return
        # with a LocalHop the message itself: its subscribers here check it without msgpack, and the bus
        # copy is encoded only when it is put (a subscriber outside matches)
        self._put(msg.encode() if self._local is None else msg)

    @property
    def wanted(self) -> bool:
        """Whether a put now reaches anyone: a subscriber in this process (LocalHop) or outside it. Without
        `local` always True; a caller may skip building a message nobody reads."""
        if self.remote:
            return True
        hop = self._local
        if hop is None:
            return True
        if self._local_version != hop.version:
            self._local_fns, self._local_version = hop.targets(self.key), hop.version
        return bool(self._local_fns)

    def _put(self, data) -> None:
        si = None
        if self._source_id is not None:
            self._source_sn = (self._source_sn + 1) & 0xFFFFFFFF
            si = zenoh.SourceInfo(self._source_id, self._source_sn)
        hop = self._local
        if hop is None:
            self._bus_put(data, si)
            return
        if self._local_version != hop.version:
            self._local_fns, self._local_version = hop.targets(self.key), hop.version
        data = _Payload(data)  # the bytes, or the message they are encoded from when first asked
        chain = hop.chain
        pending = chain.pending
        if not self._local_fns:
            if pending is None or not self.remote:
                self._bus_put_payload(data, si)
            else:  # inside a chain of direct calls: after it, in put order
                pending.append((self, data, si))
            return
        if pending is not None:  # a put inside a chain: its bus copy before whatever its subscribers put
            pending.append((self, data, si))
            self._deliver(data, si)
            return
        mine: list = [(self, data, si)]  # the outermost put of a chain: the bus sees causal order after it
        chain.pending = mine
        try:
            self._deliver(data, si)
        finally:
            chain.pending = None
            _flush(mine)

    def _deliver(self, payload: _Payload, si) -> None:
        sample = LocalSample(self.key, payload, si)
        for fn in self._local_fns:
            fn(sample)  # a Node-guarded callback: it never raises into the publisher

    def _bus_put(self, data, si) -> None:
        if not self.remote:
            self.skipped += 1
            return
        if si is None:
            self._pub.put(data)
        else:
            self._pub.put(data, source_info=si)

    def _bus_put_payload(self, payload: _Payload, si) -> None:
        """The bus copy of a LocalHop put: a message put as an object is encoded here, and only when it
        goes out (a subscriber outside this process matches)."""
        if not self.remote:
            self.skipped += 1
            return
        self._bus_put(payload.to_bytes(), si)

    def undeclare(self) -> None:
        if self._matching is not None:
            self._matching.undeclare()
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


def _flush(pending: list) -> None:
    """The bus copies of one chain's puts, in put order; every one is tried, the first failure raised after."""
    err = None
    for pub, data, si in pending:
        try:
            pub._bus_put_payload(data, si)
        except Exception as e:  # the caller counts a failed put (board-io: publish_errors)
            if err is None:
                err = RuntimeError(f"put on {pub.key} failed: {type(e).__name__}: {e}")
    if err is not None:
        raise err


class _Payload:
    """One LocalHop put: its bytes, or the message put as an object, encoded on the first `to_bytes()`
    (the bus copy, or a subscriber that reads raw bytes) and then kept: encoded at most once."""

    __slots__ = ("_data", "message")

    def __init__(self, data):
        self.message: Message | None = data if isinstance(data, Message) else None
        self._data: bytes | None = None if self.message is not None else bytes(data)

    def to_bytes(self) -> bytes:
        d = self._data
        if d is None:
            d = self._data = self.message.encode()  # type: ignore[union-attr]
        return d


class LocalSample:
    """What a subscriber reads of a zenoh.Sample (key, payload, source info), for a delivery inside the
    process. `payload.message` is the publisher's message when it put one (None for bytes): `decoder`
    validates it with `Message.checked`, the wire decode's checkers without msgpack, into a new instance;
    `payload.to_bytes()` still gives the bytes the bus gets."""

    __slots__ = ("key_expr", "payload", "source_info")

    def __init__(self, key: str, data, source_info=None):
        self.key_expr, self.source_info = key, source_info
        self.payload = data if type(data) is _Payload else _Payload(data)


class _Chain(threading.local):
    pending: list | None = None  # every thread starts outside a chain


class LocalHop:
    """The in-process hop of a co-located hand (hand-core, docs/decisions/0025-colocated-hand-core.md).

    For the key expressions it was given (the hot path: sensors, states, duties), a put by a node of
    this process calls that process's subscribers of the key directly, in the putting thread, with the
    message the publisher put (or the bytes, when it put bytes): each subscriber's decoder validates it
    with the wire decode's own checkers into its own copy (`Message.checked`), and msgpack runs only for
    a bus copy somebody outside reads. Those subscribers take only REMOTE samples from Zenoh, so nothing
    arrives twice, and a foreign writer on the bus still reaches (and is refused by) the same checks.

    The bus copies of the puts made during one such chain of calls (a sensor frame's states, duties and
    controls; any publisher given this hop, hot key or not) go out when the chain returns, in put order:
    the serial write of finger 3's duty does not wait for the Zenoh puts of fingers 1 and 2 (six puts of
    20-40 µs each). Remote subscribers get every message as before, the chain's time later.
    """

    def __init__(self, key_exprs):
        self._hot = [zenoh.KeyExpr(k) for k in key_exprs]
        self._subs: list[tuple[zenoh.KeyExpr, Callable]] = []
        self.version = 0
        self.chain = _Chain()  # .pending: the bus puts deferred in this thread's running chain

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
