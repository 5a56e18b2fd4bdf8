"""Zenoh plumbing shared by every service: sessions, liveliness, status, bad-input counting.

A service is a thin loop around pure functions; `Node` gives it what every
service needs and nothing else: one session (loopback, multicast scouting off,
short lease), a liveliness token `alive/<name>`, a 1 Hz `status/<name>` with its
counters, reusable publishers, and rate-limited logging of bad input.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Generic, TypeVar

import zenoh

from . import paths, security
from .config import DEFAULT_ENDPOINT
from .contract import ContractError, Keys, Message, ServiceStatus
from .topics import TOPICS, QoS, Topic

M = TypeVar("M", bound=Message)

log = logging.getLogger("softhand")

ZENOH_DIR = paths.resource("zenoh")
_FALLBACK = {
    "client": '{mode:"client", connect:{endpoints:[]}, scouting:{multicast:{enabled:false}, gossip:{enabled:false}},'
    ' transport:{link:{tx:{lease:1000, keep_alive:4, queue:{size:{real_time:16}}}}}}',
    "router": '{mode:"router", listen:{endpoints:[]}, scouting:{multicast:{enabled:false}, gossip:{enabled:false}},'
    ' transport:{link:{tx:{lease:1000, keep_alive:4, queue:{size:{real_time:16}}}}}}',
}


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (a private bus: tests, --sim runs, benchmarks)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def default_endpoint() -> str:
    return os.environ.get("SOFTHAND_ENDPOINT") or DEFAULT_ENDPOINT


BUS_MODES = ("client", "peer")


def bus_mode() -> str:
    """How services join the bus: `peer` (default) or `client` of the router (env SOFTHAND_BUS_MODE).

    peer: each service also listens on its own loopback port and links directly to the
    peers it learns of by gossip through the router (deploy/zenoh/peer.json5); one TCP
    hop per message instead of two, and control data keeps flowing while the router
    restarts. client: every message through the router (deploy/zenoh/service.json5).
    docs/decisions/0011-peer-mode-default.md has the measurements and the trade-offs.
    """
    m = (os.environ.get("SOFTHAND_BUS_MODE") or "peer").strip().lower()
    if m not in BUS_MODES:
        raise ValueError(f"SOFTHAND_BUS_MODE={m!r}: expected one of {', '.join(BUS_MODES)}")
    return m


def make_config(endpoint: str | None = None, mode: str = "client", config_file: str | None = None,
                identity: str | None = None) -> zenoh.Config:
    """A Zenoh config from deploy/zenoh (or `config_file`), endpoint overridden, secured.

    Multicast scouting is forced off whatever the file says: this machine must
    never send discovery traffic off loopback. Unless the insecure development mode
    was asked for (`--insecure`), the session gets `identity`'s mTLS certificate and
    the access-control table, and every tcp/ endpoint becomes tls/ (softhand.security).
    """
    endpoint = endpoint or default_endpoint()
    default_file = {"router": "router.json5", "peer": "peer.json5"}.get(mode, "service.json5")
    path = Path(config_file) if config_file else ZENOH_DIR / default_file
    if path.exists():
        cfg = zenoh.Config.from_file(str(path))
    else:
        cfg = zenoh.Config.from_json5(_FALLBACK["router" if mode == "router" else "client"])
        if mode == "peer":
            cfg.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
            cfg.insert_json5("scouting/gossip", '{enabled: true, multihop: false}')
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if mode == "router" and bus_mode() == "peer":
        cfg.insert_json5("scouting/gossip/enabled", "true")  # tell peers each other's listeners
    if mode == "router" and config_file is not None:  # a host's router: its LAN listeners and the hand's
        eps = security.config_endpoints(cfg, "listen/endpoints")
        cfg.insert_json5("listen/endpoints", json.dumps(eps + [endpoint] * (endpoint not in eps)))
    elif config_file is None or endpoint != DEFAULT_ENDPOINT:
        key = "listen/endpoints" if mode == "router" else "connect/endpoints"
        cfg.insert_json5(key, json.dumps([endpoint]))
    if security.insecure():
        for key in ("listen/endpoints", "connect/endpoints"):
            for ep in security.config_endpoints(cfg, key):
                security.check_endpoint(ep)
    else:
        ident = "router" if mode == "router" else security.identity_for(identity or security.default_identity())
        security.ensure_credentials()
        security.apply_security(cfg, ident)
    return cfg


def open_session(endpoint: str | None = None, mode: str = "client", config_file: str | None = None,
                 wait_s: float | None = 30.0, identity: str | None = None) -> zenoh.Session:
    """Open a session as `identity` (default: the operator, or $SOFTHAND_IDENTITY); a client
    retries until the router answers (services may start first).

    Once open, a client reconnects by itself when the router restarts (about 1 s here).
    """
    deadline = None if wait_s is None else time.monotonic() + wait_s
    delay = 0.05
    while True:
        try:
            return zenoh.open(make_config(endpoint, mode, config_file, identity))
        except zenoh.ZError as e:
            if mode == "router" or deadline is not None and time.monotonic() + delay > deadline:
                raise ConnectionError(f"cannot reach the softhand router at {endpoint or default_endpoint()}: "
                                      f"{zenoh_error_text(e)}") from None
            time.sleep(delay)
            delay = min(delay * 2, 0.5)


_RUST_AT = re.compile(r"\s*\bat /\S+?\.rs:\d+(?::\d+)?\.?")


def zenoh_error_text(e: BaseException) -> str:
    """A Zenoh error for people: without the Rust source paths (`at /root/.cargo/...rs:447.`)."""
    text = _RUST_AT.sub("", str(e)).strip()
    m = re.search(r'msg: "(.*?)"', text)  # Json5Err(Message { msg: "...", location: ... })
    return m.group(1) if m else text


class StopFlag:
    """Set by SIGINT/SIGTERM, or when the launcher that started this process dies; services poll it
    (or wait on it) in their loops."""

    def __init__(self, install: bool = True):
        self.event = threading.Event()
        self.signum: int | None = None
        if install and threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                signal.signal(s, self._handler)
            watch_launcher(self, logging.getLogger("softhand"))

    def _handler(self, signum, _frame):
        self.signum = signum
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float) -> bool:
        return self.event.wait(timeout)

    def set(self) -> None:
        self.event.set()


class AlreadyRunning(RuntimeError):
    """Another process holds this service's liveliness token (`softhand run` exits 3)."""


LIFE_FD_ENV = "SOFTHAND_LAUNCHER_FD"


def watch_launcher(stop: StopFlag, log: logging.Logger) -> None:
    """Started by a launcher: stop (and so vent) when its life pipe reaches EOF (the launcher died)."""
    fd_s = os.environ.pop(LIFE_FD_ENV, "")  # popped: a process this one starts must not watch it too
    if not fd_s.isdigit():
        return
    fd = int(fd_s)

    def watch():
        try:
            while os.read(fd, 64):
                pass
        except OSError:
            return  # not a pipe we were given (closed, or not inherited): nothing to watch
        log.warning("launcher gone (life pipe closed): stopping")
        stop.signum = stop.signum or 0
        stop.set()

    threading.Thread(target=watch, name="launcher-watch", daemon=True).start()


class RateLimitedLog:
    """At most one line per `period_s` per kind, with a count of what was suppressed."""

    def __init__(self, logger: logging.Logger, period_s: float = 1.0):
        self.logger, self.period = logger, period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def __call__(self, level: int, kind: str, msg: str) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -1e9) >= self.period:
            n = self._suppressed.pop(kind, 0)
            self.logger.log(level, msg + (f" (+{n} more like it)" if n else ""))
            self._last[kind] = now
        else:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1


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

    def dec(sample) -> M:
        msg = decode(sample.payload.to_bytes())
        want = finger
        if want is None:
            m = topic.match(str(sample.key_expr))
            want = m["finger"] if m is not None else None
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

    def put(self, msg: M | bytes) -> None:
        if isinstance(msg, (bytes, bytearray)):  # pre-encoded on a hot path (board-io's sensor frames)
            self._pub.put(msg)
            return
        if type(msg) is not self._cls:
            raise TypeError(f"{self.key} carries {self.topic.encoding}, not {type(msg).__name__}")
        if self._check_finger and msg.finger != self.finger:  # type: ignore[attr-defined]
            raise ValueError(f"finger {msg.finger} message on finger {self.finger}'s key")  # type: ignore[attr-defined]
        self._pub.put(msg.encode())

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


class Node:
    """One service's presence on the bus."""

    def __init__(self, name: str, hand_id: str, endpoint: str | None = None,
                 zenoh_config: str | None = None, status_hz: float = 1.0, install_signals: bool = True):
        self.name = name
        self.keys = Keys(hand_id)
        self.endpoint = endpoint or default_endpoint()
        self.log = logging.getLogger(name)
        self.rlog = RateLimitedLog(self.log)
        self.stop = StopFlag(install_signals)
        self.counters: dict[str, int] = {"bad_msgs": 0}
        # the effective log level: `softhand status` and results.json show what the service really runs with
        self.info: dict[str, object] = {"log_level": logging.getLevelName(logging.getLogger().getEffectiveLevel())}
        self.state = "starting"
        self.session = self._connect(zenoh_config)
        self._refuse_duplicate()
        self._token = self.session.liveliness().declare_token(self.keys.alive(name))
        self._status_pub = TypedPublisher(self.session, TOPICS.status, hand_id, service=name)
        self._status_period = 1.0 / status_hz
        self._next_status = 0.0
        self._closed = False
        self._lock = threading.Lock()

    def _refuse_duplicate(self, timeout_s: float = 0.5, attempts: int = 3, gap_s: float = 0.15) -> None:
        """One writer per name: exit before publishing anything when alive/<name> is already held.

        Asked a few times: a session that has just opened may not have its routes to the other peers
        yet, and then the query returns empty at once (seen on a loaded machine)."""
        key = self.keys.alive(self.name)
        held = []
        for k in range(attempts):
            try:
                held = [r for r in self.session.liveliness().get(key, timeout=timeout_s) if r.ok is not None]
            except Exception as e:  # a bus that cannot answer is not a duplicate; the launcher watches us
                self.log.warning("liveliness query %s failed: %s", key, e)
                return
            if held or k + 1 == attempts:
                break
            time.sleep(gap_s)
        if held:
            self.session.close()
            raise AlreadyRunning(f"{self.name}: {key} is already held by a running service; refusing to start "
                                 f"(two {self.name} would both write)")

    def _connect(self, zenoh_config):
        warned = False
        while True:
            try:
                return open_session(self.endpoint, bus_mode(), zenoh_config, wait_s=1.0, identity=self.name)
            except ConnectionError as e:
                if self.stop:
                    raise
                if not warned:
                    self.log.warning("%s; retrying", e)
                    warned = True

    # ------------------------------------------------------------ publishing
    def publisher(self, key: str | Topic, realtime: bool = False, *, finger: int | None = None,
                  service: str | None = None):
        """Declare once, reuse. With a Topic: a TypedPublisher with the topic's QoS and encoding.

        With a plain key (older code): real-time data gets top priority, no batching, drop
        when congested; the encoding comes from the topic table when the key is in it.
        """
        if isinstance(key, Topic):
            return TypedPublisher(self.session, key, self.keys.hand, finger, service)
        found = TOPICS.of_key(key)
        enc = zenoh.Encoding(found[0].encoding) if found is not None and found[0].message is not None else None
        if realtime:
            return self.session.declare_publisher(
                key, priority=zenoh.Priority.REAL_TIME, express=True,
                congestion_control=zenoh.CongestionControl.DROP, encoding=enc)
        return self.session.declare_publisher(key, encoding=enc)

    def subscribe(self, key: str | Topic, callback: Callable | None = None, ring: int | None = None, *,
                  finger: int | None = None, service: str | None = None, pass_sample: bool = False,
                  direct: bool | None = None):
        """Callback subscriber, or with `ring=N` a ring keeping only the newest N.

        With a Topic the callback gets the decoded, validated message (`callback(msg)`, or
        `callback(msg, sample)` with `pass_sample`); a bad payload, or one whose `finger`
        field names another finger than its key, is counted in `bad_msgs` and dropped here.

        `direct`: run the callback in the Zenoh thread that received the sample. zenoh-python
        otherwise hands every sample through a channel to a helper thread of its own, one more
        thread to wake per message (docs/decisions/0022). Default: direct for the control path
        (topics with real-time QoS), whose callbacks are short and never block; a slow callback
        there would hold up the link it came on.
        """
        if isinstance(key, Topic):
            dec = decoder(key, finger)
            k = key.key(self.keys.hand, finger, service)
            if ring is not None:
                return TypedRing(self.session.declare_subscriber(k, zenoh.handlers.RingChannel(ring)), dec,
                                 self.bad_input)
            cb = callback
            if cb is None:
                raise ValueError("subscribe: a callback, or ring=N")

            def typed(sample):
                msg = dec(sample)
                return cb(msg, sample) if pass_sample else cb(msg)
            return self.session.declare_subscriber(k, self._handler(self._guard(typed, k), key, direct))
        if ring is not None:
            return self.session.declare_subscriber(key, zenoh.handlers.RingChannel(ring))
        return self.session.declare_subscriber(key, self._handler(self._guard(callback, key), key, direct))

    @staticmethod
    def _handler(fn: Callable, key: str | Topic, direct: bool | None):
        if direct is None:
            topic = key if isinstance(key, Topic) else (TOPICS.of_key(key) or (None,))[0]
            direct = topic is not None and topic.qos.priority == "REAL_TIME"
        return zenoh.handlers.Callback(fn, indirect=not direct)

    def _guard(self, callback, sub_key: str = ""):
        def run(sample):
            try:
                callback(sample)
            except ContractError as e:
                self.bad_input(str(sample.key_expr), e, kind=sub_key)
            except Exception:  # a bug in a callback must not kill Zenoh's thread
                self.count("callback_errors")
                self.log.exception("callback on %s failed", sample.key_expr)
        return run

    # ------------------------------------------------------------ counting
    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def bad_input(self, where: str, err: Exception, kind: str = "") -> None:
        """Count and log (rate-limited per subscription) one bad payload; the service carries on."""
        self.count("bad_msgs")
        self.rlog(logging.WARNING, "bad:" + (kind or where), f"bad message on {where}: {err}")

    def status_due(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return now >= self._next_status

    def publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now < self._next_status:
            return
        self._next_status = now + self._status_period
        with self._lock:
            counters = dict(self.counters)
        info = {k: v for k, v in self.info.items() if isinstance(v, (int, float, str, bool))}
        try:
            self._status_pub.put(ServiceStatus(time.time_ns(), self.name, self.state, counters, info))
        except Exception as e:  # status is best effort
            self.rlog(logging.WARNING, "status", f"status publish failed: {e}")

    # ------------------------------------------------------------ lifetime
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.state = "stopped"
            self.publish_status(force=True)
            self._token.undeclare()
        except Exception:
            pass
        try:
            self.session.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def setup_logging(name: str, level: str | None = None) -> None:
    logging.basicConfig(
        level=getattr(logging, (level or os.environ.get("SOFTHAND_LOG", "INFO")).upper(), logging.INFO),
        format=f"%(asctime)s.%(msecs)03d {name} %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
    )
    logging.getLogger(name).debug("logging at DEBUG (pid %d)", os.getpid())


def live_services(session: zenoh.Session, keys: Keys, timeout_s: float = 1.0) -> list[str]:
    """Names of services whose liveliness token is declared."""
    names = []
    for reply in session.liveliness().get(keys.alive_all, timeout=timeout_s):
        ok = reply.ok
        if ok is None:
            continue
        try:
            names.append(str(ok.key_expr).rsplit("/", 1)[1])
        except IndexError:
            continue
    return sorted(set(names))


def wait_for_services(session: zenoh.Session, keys: Keys, names, timeout_s: float) -> list[str]:
    """Poll liveliness until every name is alive or the deadline passes; returns the missing ones."""
    deadline = time.monotonic() + timeout_s
    missing = sorted(set(names))
    while True:
        missing = sorted(set(names) - set(live_services(session, keys, 0.5)))
        if not missing or time.monotonic() >= deadline:
            return missing
        time.sleep(0.1)


class LatencyLog:
    """Raw per-message timestamps for the benchmarks (tools/bench_latency.py), off by default.

    Enabled by the environment: `SOFTHAND_LATENCY_LOG=PATH` makes each service that
    supports it append fixed-size rows of little-endian int64 to `PATH` + `suffix`
    (board-io: `PATH` itself for its duty writes, `PATH.sensors` for its sensor
    publishes; force-estimator: `PATH.estimator`). Rows are kept in memory and
    written when 1 MB has gathered and on `close()` (the services call it on exit),
    so the hot path costs one `struct.pack_into`-sized append.
    """

    ENV = "SOFTHAND_LATENCY_LOG"

    def __init__(self, path: str, fields: tuple[str, ...]):
        import struct

        self.path = path
        self.fields = fields
        self._st = struct.Struct("<" + "q" * len(fields))
        self._buf = bytearray()
        self._lock = threading.Lock()
        self.rows = 0
        with open(path, "wb") as f:  # a fresh file per process start
            f.write(("#softhand-latency-log v1 " + ",".join(fields) + "\n").encode())

    @classmethod
    def from_env(cls, suffix: str, fields: tuple[str, ...]) -> LatencyLog | None:
        base = os.environ.get(cls.ENV)
        if not base:
            return None
        try:
            return cls(base + suffix, fields)
        except OSError as e:
            log.warning("latency log %s%s: %s (disabled)", base, suffix, e)
            return None

    def add(self, *row: int) -> None:
        with self._lock:
            self._buf += self._st.pack(*row)
            self.rows += 1
            if len(self._buf) >= 1 << 20:
                self._flush_locked()

    def _flush_locked(self) -> None:
        if self._buf:
            with open(self.path, "ab") as f:
                f.write(self._buf)
            self._buf.clear()

    def close(self) -> None:
        with self._lock:
            try:
                self._flush_locked()
            except OSError as e:
                log.warning("latency log %s: %s", self.path, e)


def read_latency_log(path: str):
    """(fields, rows as a list of tuples) of a file written by LatencyLog."""
    import struct

    with open(path, "rb") as f:
        data = f.read()
    head, _, body = data.partition(b"\n")
    fields = tuple(head.decode().split(" ", 2)[2].split(","))
    st = struct.Struct("<" + "q" * len(fields))
    n = len(body) // st.size
    return fields, [st.unpack_from(body, i * st.size) for i in range(n)]
