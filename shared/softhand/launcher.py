"""`softhand up`: the router first, then every service as its own OS process.

The launcher prefixes and streams each child's log, restarts a child that dies
(or hangs: its liveliness token lapses while the process still exists) with a
bounded back-off, and on Ctrl-C/SIGTERM stops the controllers and board-io
first (they vent on the way out), then the rest, the router last: no orphans,
no port left bound.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import IO

from . import security
from .bus import StopFlag, open_session
from .config import endpoint_port
from .contract import Keys
from .registry import SERVICES, hand_stack, stop_rank

log = logging.getLogger("launcher")

# hung detection (a token gone while the process exists): confirm after HUNG_GRACE_S, and only
# when the router has been up for ROUTER_SETTLE_S (clients reconnect and re-declare in ~1-2 s)
HUNG_GRACE_S = 0.2
ROUTER_SETTLE_S = 5.0
HUNG_CONFIRM_MAX_S = 30.0

LIFE_FD_ENV = "SOFTHAND_LAUNCHER_FD"  # read end of the launcher's life pipe (softhand.bus watches it)

# the router's start (a Python interpreter, zenoh, the TLS set-up) takes ~1 s of CPU: on a host whose cores
# are busy with other hands it gets a small share of them, so its wait is start()'s whole timeout, never less
# than this; a router that exits fails the start at once, with its last lines
ROUTER_LISTEN_MIN_S = 10.0
TAIL_LINES = 20  # a child's last output lines, kept for the error of a failed start


@dataclass
class Child:
    name: str  # liveliness name, e.g. finger-controller-2
    argv: list[str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    restart_times: list[float] = field(default_factory=list)
    alive_seen: bool = False
    token: bool = False  # its liveliness token is declared now (as the launcher's session sees it)
    token_since: float = 0.0  # monotonic time of the last PUT
    holds: tuple[str, ...] = ()  # the liveliness names of a process that runs several nodes (hand-core)
    present: set[str] = field(default_factory=set)  # which of them are declared now
    tail: deque = field(default_factory=lambda: deque(maxlen=TAIL_LINES))  # its last output lines
    pump: threading.Thread | None = None  # the thread that streams its output

    @property
    def tokens(self) -> tuple[str, ...]:
        return self.holds or (self.name,)


def module_available(service: str) -> bool:
    try:
        return importlib.util.find_spec(SERVICES[service].module) is not None
    except ModuleNotFoundError:
        return False


def wait_port(endpoint: str, timeout_s: float, proc: subprocess.Popen | None = None) -> bool:
    """True once something accepts TCP connections on `endpoint`; False after `timeout_s`, or at once when
    `proc` (the process that is to listen there) has exited."""
    host = endpoint.split("/", 1)[1].rsplit(":", 1)[0]
    port = endpoint_port(endpoint)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            return False
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class Stack:
    """A set of softhand processes on one bus (used by `up`, `demo`, `--sim` runs and tests)."""

    def __init__(self, endpoint: str, hand_file: str | None = None, hand_id: str | None = None,
                 sim: bool = True, record: str | None = None, services: list[str] | None = None,
                 router: bool = True, calibration_dir: str | None = None, extra_args: list[str] | None = None,
                 out: IO[str] | None = None, restart: bool = True, max_restarts: int = 5,
                 env: dict | None = None, zenoh_config: str | None = None, board: str = "python",
                 sim_profile: str | None = None, router_config: str | None = None,
                 recorder_args: list[str] | None = None, colocate: bool | None = None):
        """`colocate`: the control chain as one hand-core process (None: env SOFTHAND_COLOCATE, else the
        hand file's deploy.colocate; docs/decisions/0025)."""
        self.endpoint = endpoint
        self.hand_file = hand_file
        self.hand_id = hand_id
        self.out = out or sys.stdout
        self.restart = restart
        self.max_restarts = max_restarts
        self.env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        # life pipe: every child gets the read end and stops (vents) at EOF, i.e. when this process is
        # gone, however it died (SIGKILL included). A pipe rather than PR_SET_PDEATHSIG, which fires when
        # the *thread* that forked the child ends (restarts are forked from a monitor thread).
        self._life_r, self._life_w = os.pipe()  # both non-inheritable; pass_fds hands the read end over
        self.env[LIFE_FD_ENV] = str(self._life_r)
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._out_lock = threading.Lock()
        self.events: list[tuple[float, str, str]] = []  # (time, child, what) for tests and status
        common = ["--endpoint", endpoint]
        if hand_file:
            common += ["--hand", str(hand_file)]
        if hand_id:
            common += ["--hand-id", hand_id]
        if calibration_dir:
            common += ["--calibration-dir", str(calibration_dir)]
        if zenoh_config:
            common += ["--zenoh-config", zenoh_config]
        common += extra_args or []
        run = [sys.executable, "-m", "softhand", "run"]
        self.colocate = colocate_setting(colocate, hand_file)
        self.children: list[Child] = [
            Child(n.name, run + [n.service] + common + list(n.args), holds=n.holds)  # its own args last: they win
            for n in hand_stack(sim, record, services, router, board=board, sim_profile=sim_profile,
                                router_config=router_config, recorder_args=recorder_args, colocate=self.colocate)]
        self._session = None
        self._threads: list[threading.Thread] = []
        self.router_listen_s: float | None = None  # how long the router took to listen (start())

    # ------------------------------------------------------------ output
    def _say(self, who: str, line: str) -> None:
        with self._out_lock:
            try:
                self.out.write(f"[{who}] {line}\n")
                self.out.flush()
            except ValueError:
                pass

    def _pump(self, child: Child, proc: subprocess.Popen) -> None:
        for raw in iter(proc.stdout.readline, b""):
            line = raw.decode(errors="replace").rstrip()
            child.tail.append(line)
            self._say(child.name, line)

    def _event(self, child: str, what: str) -> None:
        self.events.append((time.time(), child, what))
        self._say("launcher", f"{child}: {what}")

    # ------------------------------------------------------------ processes
    def _spawn(self, child: Child) -> None:
        child.proc = subprocess.Popen(child.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, env=self.env, start_new_session=True,
                                      pass_fds=(self._life_r,) if self._life_r is not None else ())
        child.started_at = time.monotonic()
        child.alive_seen = False
        child.token = False
        child.present = set()
        child.tail.clear()
        t = threading.Thread(target=self._pump, args=(child, child.proc), daemon=True)
        t.start()
        child.pump = t

    def names(self) -> list[str]:
        return [c.name for c in self.children]

    def child(self, name: str) -> Child:
        for c in self.children:
            if c.name == name:
                return c
        raise KeyError(name)

    def liveliness_names(self) -> list[str]:
        """Every token the stack's processes declare (hand-core declares those of its five nodes)."""
        return [t for c in self.children for t in c.tokens]

    def _holder(self, token: str) -> Child:
        for c in self.children:
            if token in c.tokens:
                return c
        raise KeyError(token)

    def start(self, timeout_s: float = 30.0) -> Stack:
        if not security.insecure():
            security.ensure_credentials()  # once, before the children race for it
        for c in self.children:
            self._spawn(c)
            if c.name == "router":
                self._wait_router(c, max(ROUTER_LISTEN_MIN_S, timeout_s))
        self._session = open_session(self.endpoint, "client", wait_s=max(10.0, timeout_s), identity="launcher")
        keys = Keys(self.hand_id or self._hand_id())
        self._keys = keys
        self._liveliness_sub = self._session.liveliness().declare_subscriber(
            keys.alive_all, self._on_liveliness, history=True)
        for target in (self._monitor,):
            t = threading.Thread(target=target, daemon=True)
            t.start()
            self._threads.append(t)
        if timeout_s:
            missing = self.wait_alive(timeout_s)
            if missing:
                self._say("launcher", f"not alive after {timeout_s:.0f} s: {', '.join(missing)}")
        return self

    def _wait_router(self, c: Child, timeout_s: float) -> None:
        """Until the router listens (its time in `router_listen_s`); RuntimeError with the reason if it exits
        first or does not listen within `timeout_s`. The others start after it: they connect to it."""
        t0 = time.monotonic()
        ok = wait_port(self.endpoint, timeout_s, c.proc)
        self.router_listen_s = time.monotonic() - t0
        if ok:
            return
        rc = c.proc.poll() if c.proc is not None else None
        if rc is not None and c.pump is not None:
            c.pump.join(timeout=2.0)  # its last lines, up to its end of output
        tail = " | ".join(list(c.tail)[-5:])
        self.stop()
        if rc is not None:
            raise RuntimeError(f"router exited with code {rc} before listening on {self.endpoint}"
                               f" (after {self.router_listen_s:.1f} s): {tail or 'no output'}")
        raise RuntimeError(f"router did not listen on {self.endpoint} within {timeout_s:.0f} s: {tail or 'no output'}")

    def _hand_id(self) -> str:
        from .config import load_hand

        return load_hand(self.hand_file).hand.id

    def wait_alive(self, timeout_s: float, names: list[str] | None = None) -> list[str]:
        from .bus import wait_for_services

        names = names or self.liveliness_names()
        return wait_for_services(self._session, self._keys, names, timeout_s)

    def _on_liveliness(self, sample) -> None:
        import zenoh

        token = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            child = self._holder(token)
        except KeyError:
            return
        name = child.name
        if sample.kind == zenoh.SampleKind.PUT:
            child.present.add(token)
            if child.present.issuperset(child.tokens):  # every node of a hand-core: the process is alive
                child.alive_seen = True
                child.token = True
                child.token_since = time.monotonic()
            return
        child.present.discard(token)
        child.token = False
        if self._stopping.is_set() or not self.restart:
            return
        proc = child.proc
        if proc is None or proc.poll() is not None or not child.alive_seen:
            return  # dead: the monitor restarts it
        if name == "router":
            # the hub: its token is gone while it exists (hung, or the launcher lost it): kill, restart
            self._kill_hung(child, proc)
            return
        # Another service's token vanished. When the router dies or hangs, every token vanishes
        # at once as the launcher sees it: that is not a hung service. Confirm off Zenoh's thread.
        threading.Thread(target=self._confirm_hung, args=(child, proc), daemon=True).start()

    def _kill_hung(self, child: Child, proc: subprocess.Popen) -> None:
        self._event(child.name, "liveliness lost while the process exists (hung): killing it")
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def _bus_settled(self) -> bool:
        """The router is up and has been for long enough that every live client re-declared its token."""
        try:
            r = self.child("router")
        except KeyError:  # external router: trust the launcher's session seeing anyone at all
            return bool(self._session is not None and any(c.token for c in self.children))
        if r.proc is None or r.proc.poll() is not None or not r.token:
            return False
        return time.monotonic() - r.token_since >= ROUTER_SETTLE_S

    def _confirm_hung(self, child: Child, proc: subprocess.Popen) -> None:
        """Kill `child` as hung only if its token stays gone while the bus itself is fine."""
        deadline = time.monotonic() + HUNG_CONFIRM_MAX_S
        if self._stopping.wait(HUNG_GRACE_S):
            return
        while time.monotonic() < deadline:
            if child.proc is not proc or proc.poll() is not None or child.token:
                return  # exited (the monitor's job), restarted, or back
            if self._bus_settled():
                self._kill_hung(child, proc)
                return
            if self._stopping.wait(0.1):
                return

    def _monitor(self) -> None:
        while not self._stopping.wait(0.05):
            for c in self.children:
                p = c.proc
                if p is None or p.poll() is None:
                    continue
                if self._stopping.is_set():
                    return
                rc = p.returncode
                c.proc = None
                self._event(c.name, f"exited unexpectedly with code {rc}")
                now = time.monotonic()
                c.restart_times = [t for t in c.restart_times if now - t < 60.0]
                if not self.restart or len(c.restart_times) >= self.max_restarts:
                    self._event(c.name, f"not restarting ({len(c.restart_times)} restarts in the last 60 s)")
                    continue
                delay = min(0.1 * (2 ** len(c.restart_times)), 2.0)
                c.restart_times.append(now)
                c.restarts += 1
                if self._stopping.wait(delay):
                    return
                self._event(c.name, f"restarting (restart {c.restarts})")
                self._spawn(c)

    def _stop_child(self, c: Child, timeout_s: float) -> None:
        p = c.proc
        if p is None or p.poll() is not None:
            return
        try:
            os.killpg(p.pid, signal.SIGCONT)  # a stopped child cannot handle SIGTERM
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._say("launcher", f"{c.name} did not stop in {timeout_s:.0f} s: killing")
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(5)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Vent and stop everything, in the registry's stop order; idempotent."""
        if self._stopping.is_set():
            return
        self._stopping.set()
        groups: dict[int, list[Child]] = {}
        for c in self.children:
            groups.setdefault(stop_rank(c.name), []).append(c)
        for rank in sorted(groups):
            if rank >= stop_rank("router") and self._session is not None:
                self._close_session()
            ts = [threading.Thread(target=self._stop_child, args=(c, timeout_s)) for c in groups[rank]]
            for t in ts:
                t.start()
            for t in ts:
                t.join()
        self._close_session()
        for fd in (self._life_w, self._life_r):  # any child still alive now stops by itself
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._life_r = self._life_w = None

    def _close_session(self) -> None:
        if self._session is not None:
            try:
                self._liveliness_sub.undeclare()
            except Exception:
                pass
            try:
                self._session.close()
            except Exception:
                pass
            self._session = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


COLOCATE_ENV = "SOFTHAND_COLOCATE"  # 1/on: hand-core (benchmarks, tests); 0/off: separate processes


def colocate_setting(colocate: bool | None, hand_file: str | None = None) -> bool:
    """Whether the chain runs as hand-core: the argument, else $SOFTHAND_COLOCATE, else deploy.colocate."""
    if colocate is not None:
        return bool(colocate)
    env = os.environ.get(COLOCATE_ENV, "").strip().lower()
    if env:
        if env not in ("1", "on", "true", "yes", "0", "off", "false", "no"):
            raise ValueError(f"{COLOCATE_ENV}={env!r}: expected 1/on or 0/off")
        return env in ("1", "on", "true", "yes")
    from .config import ConfigError, load_hand

    try:
        return load_hand(hand_file).deploy.colocate
    except ConfigError:
        return False  # a broken hand file: each service reports it (and exits) as it always did


def main(args) -> int:
    from .cli import hand_config, service_args, viewer_args

    cfg = hand_config(args)  # validate before starting anything
    security.check_endpoint(args.endpoint)  # plain TCP off loopback: refused unless --insecure
    if not security.insecure():
        d = security.ensure_credentials()
        log.info("secure bus: mTLS identities and access control from %s", d)
    if cfg.hand.kind == "sim" and not args.sim:
        log.info("hand %s is a simulated hand: starting sim-board too (use --sim to say so)", cfg.hand.id)
    sim = args.sim or cfg.hand.kind == "sim" or args.board == "firmware"  # a simulated board
    services = args.services.split(",") if args.services else None
    stop = StopFlag()
    stack = Stack(args.endpoint, hand_file=args.hand, hand_id=cfg.hand.id, sim=sim, record=args.record,
                  services=services, router=not args.no_router, calibration_dir=args.calibration_dir,
                  zenoh_config=args.zenoh_config, board=args.board,
                  sim_profile=args.sim_profile, extra_args=service_args(args),
                  router_config=args.router_config, recorder_args=viewer_args(args),
                  colocate=True if args.colocate else None)
    try:
        stack.start()
        stack._say("launcher", f"up: {', '.join(stack.names())} on {args.endpoint} (Ctrl-C stops and vents)")
        while not stop.wait(0.5):
            pass
    finally:
        stack._say("launcher", "stopping: venting valves and stopping services")
        stack.stop()
        stack._say("launcher", "stopped")
    return 0
