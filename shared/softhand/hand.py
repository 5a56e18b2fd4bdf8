"""`softhand.Hand`: the Python client API of a running hand (a notebook, another program, the CLI).

    from softhand import Hand

    with Hand() as hand:                       # the router at $SOFTHAND_ENDPOINT or tcp/127.0.0.1:7447
        print(hand.wait_state(3, timeout_s=2.0))
        v = hand.command(3, "approach", target_n=1.0)
        print(v.accepted, v.reason)
        hand.release()

Commands go out as Zenoh queries on `finger/<i>/cmd` with the FingerCmd as payload;
the finger's controller applies the command and answers with a CmdVerdict, so each
caller gets the verdict on its own command even when several clients command at
once (docs/bus.md). The library installs no signal handlers and reads no command
line: errors are exceptions (`HandError`, `TimeoutError`) or rejected verdicts.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from .bus import decoder, default_endpoint, live_services, open_session, typed_subscriber
from .contract import (
    FINGERS,
    BoardStatus,
    ContractError,
    FingerCmd,
    FingerControl,
    FingerState,
    Keys,
    Message,
    ServiceStatus,
)
from .topics import TOPICS

__all__ = ["Hand", "HandError", "Verdict", "HandStatus", "message_type"]


class HandError(ConnectionError):
    """The hand cannot be reached (no router at the endpoint)."""


@dataclass(frozen=True)
class Verdict:
    """A controller's answer to one command. Truthy when accepted."""

    finger: int
    accepted: bool
    reason: str = ""  # why it was rejected (or why no answer came); '' when accepted
    mode: str = ""  # the controller's mode right after the command ('' without an answer)

    def __bool__(self) -> bool:
        return self.accepted


@dataclass
class HandStatus:
    """What `Hand.status()` saw on the bus."""

    alive: list[str]
    board: BoardStatus | None
    services: dict[str, ServiceStatus]
    bad_messages: list[str]

    @property
    def link_up(self) -> bool:
        return self.board is not None and self.board.link == "up"

    def missing(self, n_fingers: int = len(FINGERS)) -> list[str]:
        """The services a working hand needs that are not alive."""
        need = ["board-io", "force-estimator"] + [f"finger-controller-{i}" for i in range(1, n_fingers + 1)]
        return [n for n in need if n not in self.alive]

    @property
    def ok(self) -> bool:
        """board-io, the estimator and every controller alive, and the board link up."""
        return not self.missing() and self.link_up

    def to_dict(self) -> dict:
        return {"alive": list(self.alive), "board": self.board.to_dict() if self.board else None,
                "services": {k: v.to_dict() for k, v in self.services.items()}, "bad_messages": list(self.bad_messages),
                "link_up": self.link_up, "missing": self.missing(), "ok": self.ok}


def message_type(key: str) -> type[Message] | None:
    """The contract message carried on `key` (a full key or one relative to softhand/<hand>/): the topic table's."""
    hit = TOPICS.of_key(key if key.startswith("softhand/") else f"softhand/_/{key}")
    return None if hit is None else hit[0].message


class Hand:
    """One connection to one hand on a Zenoh bus; a context manager (close() releases the session).

    `endpoint`: the router (default $SOFTHAND_ENDPOINT or tcp/127.0.0.1:7447); `hand_id`: the key
    prefix softhand/<hand_id>; `source`: who the controllers log as the sender of commands.
    """

    def __init__(self, endpoint: str | None = None, hand_id: str = "hand0", *, zenoh_config: str | None = None,
                 connect_timeout_s: float = 2.0, source: str = "python", session: zenoh.Session | None = None):
        self.endpoint = endpoint or default_endpoint()
        self.keys = Keys(hand_id)
        self.hand_id = hand_id
        self.source = source
        self._own_session = session is None
        if session is None:
            try:
                session = open_session(self.endpoint, "client", zenoh_config, wait_s=connect_timeout_s)
            except ConnectionError as e:
                raise HandError(f"{e} (is `softhand up` running?)") from None
        self.session = session
        self._cond = threading.Condition()
        self._state: dict[int, FingerState] = {}
        self._state_n: dict[int, int] = {i: 0 for i in FINGERS}
        self._control: dict[int, FingerControl] = {}
        self._adaptive = None  # (stop event, thread) of an adaptive grasp's slip reactions
        self._subs: list = []
        self._closed = False
        self.bad_messages = 0  # payloads that failed the contract (decoded, validated and finger-checked)
        try:
            for i in FINGERS:
                self._subs.append(typed_subscriber(session, TOPICS.finger_state, hand_id, self._on_state(i), self._bad,
                                                   finger=i))
                self._subs.append(typed_subscriber(session, TOPICS.finger_control, hand_id, self._on_control(i),
                                                   self._bad, finger=i))
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------ latest messages
    def _bad(self, _key: str, _err: Exception) -> None:
        self.bad_messages += 1

    def _on_state(self, i: int):
        def on(m: FingerState) -> None:
            with self._cond:
                self._state[i] = m
                self._state_n[i] += 1
                self._cond.notify_all()
        return on

    def _on_control(self, i: int):
        def on(m: FingerControl) -> None:
            with self._cond:
                self._control[i] = m
        return on

    @staticmethod
    def _finger(finger: int) -> int:
        if finger not in FINGERS:
            raise ValueError(f"finger {finger!r} is not one of {FINGERS}")
        return finger

    def state(self, finger: int) -> FingerState | None:
        """The latest FingerState of `finger` (None before the first one arrived)."""
        with self._cond:
            return self._state.get(self._finger(finger))

    def control(self, finger: int) -> FingerControl | None:
        """The latest FingerControl of `finger` (mode, error, P and I terms, fault)."""
        with self._cond:
            return self._control.get(self._finger(finger))

    def wait_state(self, finger: int, timeout_s: float = 1.0) -> FingerState:
        """The next FingerState of `finger` to arrive; TimeoutError when none comes within timeout_s."""
        self._finger(finger)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            n0 = self._state_n[finger]
            while self._state_n[finger] == n0:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no state of finger {finger} on {self.keys.state(finger)} within "
                                       f"{timeout_s:g} s (is the force-estimator running?)")
                self._cond.wait(left)
            return self._state[finger]

    def wait_contact(self, finger: int, timeout_s: float = 5.0) -> bool:
        """True as soon as `finger` reports contact, False when timeout_s passes without it."""
        self._finger(finger)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                st = self._state.get(finger)
                if st is not None and st.contact:
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.1))

    # ------------------------------------------------------------ commands
    def make_cmd(self, mode: str, *, target_n: float | None = None, duty_pct: float | None = None,
                 kp: float | None = None, ki: float | None = None) -> FingerCmd:
        """A validated FingerCmd (ContractError when malformed: a missing set-point, a NaN, a bad mode)."""
        f = (lambda v: None if v is None else float(v))
        return FingerCmd(mode, target_n=f(target_n), duty_pct=f(duty_pct), kp=f(kp), ki=f(ki),
                         source=self.source).validate()

    def command(self, finger: int, mode: str, *, target_n: float | None = None, duty_pct: float | None = None,
                kp: float | None = None, ki: float | None = None, timeout_s: float = 1.0) -> Verdict:
        """Send one command and wait for the controller's verdict on it.

        mode: idle | duty (duty_pct, %) | approach | force (target_n, N) | reset. kp (%/N), ki (%/(N*s))
        override the gains. A malformed command or no answer within timeout_s is a rejected Verdict.
        """
        return self.commands({finger: (mode, dict(target_n=target_n, duty_pct=duty_pct, kp=kp, ki=ki))},
                             timeout_s=timeout_s)[finger]

    def commands(self, cmds: dict, timeout_s: float = 1.0) -> dict[int, Verdict]:
        """Several fingers at once: {finger: FingerCmd | (mode, kwargs)} -> {finger: Verdict}, sent together."""
        pending: dict[int, object] = {}
        out: dict[int, Verdict] = {}
        for i, c in cmds.items():
            self._finger(i)
            try:
                cmd = c if isinstance(c, FingerCmd) else self.make_cmd(c[0], **c[1])
                cmd.validate()
            except (ContractError, TypeError, ValueError) as e:
                out[i] = Verdict(i, False, f"invalid command: {e}")
                continue
            pending[i] = self.session.get(self.keys.cmd(i), payload=cmd.encode(), timeout=timeout_s,
                                          target=zenoh.QueryTarget.ALL,
                                          consolidation=zenoh.ConsolidationMode.NONE)
        for i, replies in pending.items():
            out[i] = self._verdict(i, replies, timeout_s)
        return {i: out[i] for i in cmds}

    def _verdict(self, i: int, replies, timeout_s: float) -> Verdict:
        for reply in replies:
            if reply.ok is None:
                err = reply.err
                return Verdict(i, False, f"error reply: {err.payload.to_string() if err is not None else '?'}")
            try:
                v = decoder(TOPICS.cmd_verdict, i)(reply.ok)
            except ContractError as e:
                return Verdict(i, False, f"malformed verdict: {e}")
            return Verdict(v.finger, v.accepted, v.reason, v.mode)
        return Verdict(i, False, f"no answer on {self.keys.cmd(i)} within {timeout_s:g} s "
                                 f"(is finger-controller-{i} running?)")

    def grasp(self, force_n: float | None = None, *, mode: str = "approach", timeout_s: float = 1.0,
              adaptive: bool = False, params=None, settle_timeout_s: float = 20.0, hand_config=None):
        """The paper's grasp: finger 3 (opposable) at force_n, fingers 1 and 2 at force_n / 2 each.

        adaptive=True finds the force instead (softhand.policy, docs/decisions/0024): it blocks until the
        grasp is ready to lift (touch, stiffness, starting force; at most settle_timeout_s), then keeps
        reacting to slip in a background thread until release() or close(). Returns the
        AdaptiveGrasp (its .summary(): stiffness, limit, force, raises) instead of the verdicts.
        `params`: a softhand.policy.PolicyParams (default: `PolicyParams.installed` of `hand_config`, a
        HandConfig or a hand file's path, else the default hand file: the installed calibration's per-finger
        floors, as `softhand grasp --adaptive` uses).
        """
        if adaptive:
            return self._grasp_adaptive(params or adaptive_params(hand_config), timeout_s, settle_timeout_s)
        if force_n is None:
            raise ValueError("grasp needs force_n (or adaptive=True)")
        f = float(force_n)
        return self.commands({i: (mode, {"target_n": f if i == 3 else f / 2.0}) for i in FINGERS}, timeout_s)

    def _observe(self):
        from .policy import FingerObs

        out = {}
        for i in FINGERS:
            s, c = self.state(i), self.control(i)
            if s is None or c is None:
                return None
            out[i] = FingerObs(s.force_contact_n, s.bend_deg, s.contact, c.mode, s.slip_events)
        return out

    def _grasp_adaptive(self, params, timeout_s: float, settle_timeout_s: float):
        from .policy import AdaptiveGrasp, run_adaptive

        self._stop_adaptive()
        pol = AdaptiveGrasp(params)
        lock = threading.Lock()

        def command(targets, mode):
            vs = self.commands({i: (mode, {"target_n": f}) for i, f in targets.items()}, timeout_s)
            bad = {i: v.reason for i, v in vs.items() if not v.accepted}
            if bad:
                raise HandError(f"adaptive grasp: commands rejected: {bad}")

        d = run_adaptive(pol, self._observe, command, until=lambda d: d.ready, timeout_s=settle_timeout_s)
        if not d.ready:
            self.release(timeout_s)
            raise HandError(f"adaptive grasp not ready within {settle_timeout_s:g} s (phase {pol.phase})")
        stop = threading.Event()

        def hold():
            while not stop.wait(0.02):
                obs = self._observe()
                if not obs:
                    continue
                with lock:
                    dd = pol.step(time.monotonic(), obs)
                if dd.targets:
                    try:
                        command(dd.targets, dd.mode)
                    except HandError:
                        return

        th = threading.Thread(target=hold, name="adaptive-grasp", daemon=True)
        self._adaptive = (stop, th)
        th.start()
        return pol

    def _stop_adaptive(self) -> None:
        a = getattr(self, "_adaptive", None)
        if a is not None:
            a[0].set()
            if a[1] is not threading.current_thread():
                a[1].join(2.0)
            self._adaptive = None

    def release(self, timeout_s: float = 1.0) -> dict[int, Verdict]:
        """Every finger idle: vented, duty 0 (stops an adaptive grasp's slip reactions first)."""
        self._stop_adaptive()
        return self.commands({i: ("idle", {}) for i in FINGERS}, timeout_s)

    def put_command(self, finger: int, cmd: FingerCmd) -> None:
        """The plain put (no verdict): fire and forget, as any simple client may do."""
        self.session.put(self.keys.cmd(self._finger(finger)), cmd.validate().encode(),
                         congestion_control=zenoh.CongestionControl.BLOCK)

    # ------------------------------------------------------------ bus
    def subscribe(self, topic: str, callback: Callable, *, raw: bool = False):
        """Call `callback(message)` for each message on `topic` (relative to softhand/<hand>/, wildcards ok).

        Messages are decoded to their contract dataclass (undecodable ones are skipped);
        raw=True passes the zenoh Sample instead. Returns the subscriber: .undeclare() stops it.
        """
        key = topic if topic.startswith("softhand/") else f"{self.keys.prefix}/{topic}"

        decoders: dict[str, Callable] = {}

        def on(sample):
            if raw:
                callback(sample)
                return
            hit = TOPICS.of_key(str(sample.key_expr))
            if hit is None or hit[0].message is None:
                return
            dec = decoders.get(hit[0].name) or decoders.setdefault(hit[0].name, decoder(hit[0]))
            try:
                m = dec(sample)
            except ContractError:
                self.bad_messages += 1
                return
            callback(m)
        sub = self.session.declare_subscriber(key, on)
        self._subs.append(sub)
        return sub

    def status(self, timeout_s: float = 1.5) -> HandStatus:
        """Live services, their ServiceStatus and the BoardStatus (waits up to timeout_s for them)."""
        board: dict = {}
        svc: dict[str, ServiceStatus] = {}
        bad: list[str] = []
        lock = threading.Lock()

        def on_board(m: BoardStatus) -> None:
            with lock:
                board["m"] = m

        def on_svc(m: ServiceStatus, s) -> None:
            with lock:
                svc[str(s.key_expr).rsplit("/", 1)[-1]] = m

        def on_bad(key: str, e: Exception) -> None:
            bad.append(f"{key}: {e}")

        subs = [typed_subscriber(self.session, TOPICS.board_status, self.hand_id, on_board, on_bad),
                typed_subscriber(self.session, TOPICS.status, self.hand_id, on_svc, on_bad, pass_sample=True)]
        try:
            alive = live_services(self.session, self.keys, min(1.0, timeout_s))
            deadline = time.monotonic() + timeout_s
            want = set(alive) - {"router"}
            while time.monotonic() < deadline:
                with lock:
                    if want <= set(svc) and ("m" in board or "board-io" not in alive):
                        break
                time.sleep(0.05)
        finally:
            for s in subs:
                s.undeclare()
        with lock:
            return HandStatus(alive, board.get("m"), dict(svc), bad)

    # ------------------------------------------------------------ lifetime
    def close(self) -> None:
        if self._closed:
            return
        self._stop_adaptive()
        self._closed = True
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs.clear()
        if self._own_session:
            try:
                self.session.close()
            except Exception:
                pass

    def __enter__(self) -> Hand:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def adaptive_params(hand_config):
    """The adaptive policy's parameters from a hand config (or a hand file's path, or the default one)."""
    from .config import HandConfig, load_hand
    from .policy import PolicyParams

    cfg = hand_config if isinstance(hand_config, HandConfig) else load_hand(hand_config)
    return PolicyParams.installed(cfg)
