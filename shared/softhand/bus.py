"""Zenoh plumbing shared by every service: sessions, liveliness, status, bad-input counting.

A service is a thin loop around pure functions; `Node` gives it what every
service needs and nothing else: one session (loopback, multicast scouting off,
short lease), a liveliness token `alive/<name>`, a 1 Hz `status/<name>` with its
counters, reusable publishers, and rate-limited logging of bad input.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections.abc import Callable

import zenoh

from .contract import ContractError, Keys, ServiceStatus
from .latency import LatencyLog, read_latency_log
from .pubsub import (
    LocalHop,
    TypedPublisher,
    TypedRing,
    decoder,
    query,
    typed_publisher,
    typed_subscriber,
    zenoh_qos,
)
from .session import (
    BUS_MODES,
    ZENOH_DIR,
    bus_mode,
    default_endpoint,
    free_port,
    make_config,
    open_session,
    zenoh_error_text,
)
from .topics import TOPICS, Topic

__all__ = ["BUS_MODES", "LIFE_FD_ENV", "ZENOH_DIR", "AlreadyRunning", "LatencyLog", "LocalHop", "Node", "RateLimitedLog",
           "StopFlag", "TypedPublisher", "TypedRing", "bus_mode", "decoder", "default_endpoint", "free_port",
           "live_services", "make_config", "open_session", "query", "read_latency_log", "setup_logging",
           "typed_publisher", "typed_subscriber", "wait_for_services", "watch_launcher", "zenoh_error_text",
           "zenoh_qos"]

log = logging.getLogger("softhand")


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



CALLBACKS_ENV = "SOFTHAND_CALLBACKS"  # `direct`: control-path callbacks in Zenoh's receiving thread (benchmarks)


class Node:
    """One service's presence on the bus.

    Co-located (hand-core, docs/decisions/0025): several Nodes share one `session` (and `stop`), each with
    its own token, status and counters; `local` (a LocalHop) makes the hot-path hops direct calls."""

    def __init__(self, name: str, hand_id: str, endpoint: str | None = None,
                 zenoh_config: str | None = None, status_hz: float = 1.0, install_signals: bool = True, *,
                 session: zenoh.Session | None = None, stop: StopFlag | None = None, local: LocalHop | None = None):
        self.name = name
        self.keys = Keys(hand_id)
        self.endpoint = endpoint or default_endpoint()
        self.log = logging.getLogger(name)
        self.rlog = RateLimitedLog(self.log)
        self.stop = stop if stop is not None else StopFlag(install_signals)
        self.local = local
        self._own_session = session is None
        self.counters: dict[str, int] = {"bad_msgs": 0}
        # the effective log level: `softhand status` and results.json show what the service really runs with
        self.info: dict[str, object] = {"log_level": logging.getLevelName(logging.getLogger().getEffectiveLevel())}
        self.state = "starting"
        self.session = self._connect(zenoh_config) if session is None else session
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
            if self._own_session:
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
            # with a LocalHop: a hot key's puts are direct calls, any put inside one waits for its end, and Zenoh
            # gets a put only while a subscriber outside this process matches
            return TypedPublisher(self.session, key, self.keys.hand, finger, service, local=self.local)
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

        `direct`: run the callback in the Zenoh thread that received the sample instead of
        zenoh-python's default, a helper thread fed through a channel. Measured side by side, the
        direct call was no faster (zenoh-python then makes and drops a Python thread state per
        sample, about what the hand-off costs; docs/decisions/0022), and a slow callback there
        would hold up the link it came on: off by default. `SOFTHAND_CALLBACKS=direct` turns it
        on for the control path (topics with real-time QoS), for comparisons.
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
            return self._declare(k, self._guard(typed, k), key, direct)
        if ring is not None:
            return self.session.declare_subscriber(key, zenoh.handlers.RingChannel(ring))
        return self._declare(key, self._guard(callback, key), key, direct)

    def _declare(self, k: str, fn: Callable, key: str | Topic, direct: bool | None):
        """A callback subscriber; on a LocalHop key, this process's puts come as direct calls and Zenoh
        brings only the remote ones (so a foreign writer still meets the same checks)."""
        hop = self.local
        if hop is None or not hop.wants(k):
            return self.session.declare_subscriber(k, self._handler(fn, key, direct))
        sub = self.session.declare_subscriber(k, self._handler(fn, key, direct), allowed_origin=zenoh.Locality.REMOTE)
        hop.register(k, fn)
        return _HoppedSubscriber(sub, hop, fn)

    @staticmethod
    def _handler(fn: Callable, key: str | Topic, direct: bool | None):
        if direct is None and os.environ.get(CALLBACKS_ENV, "").strip().lower() == "direct":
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
        if not self._own_session:
            return  # a shared session (hand-core) is closed by its owner, after every node
        try:
            self.session.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _HoppedSubscriber:
    """A subscriber whose same-process samples come through a LocalHop: undeclaring stops both."""

    def __init__(self, sub, hop: LocalHop, fn: Callable):
        self._sub, self._hop, self._fn = sub, hop, fn

    def undeclare(self) -> None:
        self._hop.unregister(self._fn)
        self._sub.undeclare()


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
