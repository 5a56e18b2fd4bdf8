"""finger-controller: one process per finger, `softhand run finger-controller --finger N`.

State-driven by default: every new finger/<N>/state is stepped at once in the Zenoh
callback (the sensor rate sets the pace; no wait for a tick), and a deadline loop at
rates.control_hz (at most WATCHDOG_MAX_HZ, 20 Hz: the keep-alive's rate) is the watchdog: it vents on stale
state, keeps the duty flowing to board-io when no state arrives, and publishes the status. `drive = "tick"`
(control.drive in the hand config; the env SOFTHAND_CONTROL_DRIVE overrides it for benchmarks)
is the classic alternative: the deadline loop takes the newest state from a
RingChannel(1) and steps on every tick. docs/control.md compares the two.

The law and the safety rules are pure code in softhand.control; this module is
the bus around them.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque

import zenoh

from softhand import realtime
from softhand.bus import Node, decoder
from softhand.config import Drive, Transfer
from softhand.contract import CmdVerdict, ContractError, FingerCmd, FingerControl, FingerDuty, FingerState
from softhand.control import CmdResult, FingerLogic, StepOut
from softhand.topics import TOPICS

from .loop import DeadlineLoop, percentile_sorted

log = logging.getLogger("finger-controller")

DRIVES = tuple(d.value for d in Drive)  # tick: RingChannel(1) input; tick-cb: a callback keeps the newest
KEEPALIVE_S = 0.05  # republish the held duty at least this often (board-io vents after 200 ms)
SHUTDOWN_VENTS = 3


def _clip(x: float, lim: float = 1e6) -> float:
    return min(max(x, -lim), lim)


def _setting(cfg, name: str, default: str) -> str:
    """control.<name> from the hand config if the schema has it, else env SOFTHAND_CONTROL_<NAME>."""
    return os.environ.get(f"SOFTHAND_CONTROL_{name.upper()}") or getattr(cfg.control, name, None) or default


# the status's jitter and latency figures cover the last 1024 steps (17 s at 60 Hz): sorting 4096 of each
# at every status took 1-3 % of a core per controller
STATS_WINDOW = 1024
# state drive: the deadline loop's rate cap. It steps nothing while states flow, it wakes exactly when the newest
# state turns stale whatever its rate, and with no state it republishes at every tick: its own rate is the
# keep-alive's. At control_hz (60 Hz; 100 Hz before) the three loops were a fifth of hand-core's CPU at 60 Hz and
# woke 300 times a second beside a 1 kHz chain (docs/decisions/0029)
WATCHDOG_MAX_HZ = 1.0 / KEEPALIVE_S
CONTROL_MAX_HZ = 100.0  # FingerControl rate cap: at 60 Hz every step, at 1 kHz every 10 ms (and on changes)
CONTROL_MIN_PERIOD_S = 1.0 / CONTROL_MAX_HZ - 1e-4  # a 100 Hz loop's jitter must not halve it


class FingerController:
    def __init__(self, node: Node, cfg, finger: int, drive: str = Drive.STATE, transfer: str = Transfer.BUMPLESS):
        if drive not in DRIVES:
            raise ValueError(f"drive {drive!r} is not one of {DRIVES}")
        self.node, self.cfg, self.finger, self.drive = node, cfg, finger, Drive(drive)
        self.logic = FingerLogic(cfg.limits, cfg.control, cfg.gains(), 1.0 / cfg.rates.sensor_hz, transfer)
        self.lock = threading.Lock()
        self.closing = False
        self.steps = 0
        self.last_pub = -1e9
        self.last_step = -1e9
        self.last_state_step = -1e9  # state drive: the last step a state drove (the watchdog's own steps aside)
        self._ctl_key: tuple | None = None  # what the last FingerControl said (mode, contact, fault, ...)
        self._ctl_t = -1e9
        self.latency_ms: deque[float] = deque(maxlen=STATS_WINDOW)  # sensor frame t_ns -> duty t_pub_ns
        # stamped with this session's id: board-io applies a finger's duty only from its token holder (0015)
        self.pub_duty = node.publisher(TOPICS.finger_duty, finger=finger).stamp_source()
        self.pub_control = node.publisher(TOPICS.finger_control, finger=finger)
        self.sub_cmd = node.subscribe(TOPICS.finger_cmd, self._on_cmd, finger=finger)
        # the same command as a query: the client gets this command's own verdict (docs/bus.md CmdVerdict)
        self._decode_cmd = decoder(TOPICS.finger_cmd, finger)  # a query carries its payload as a sample does
        self.q_cmd = node.session.declare_queryable(node.keys.cmd(finger), self._on_cmd_query)
        self._newest: FingerState | None = None  # tick-cb: the newest decoded state, not yet stepped
        if drive == Drive.STATE:
            self.sub_state = node.subscribe(TOPICS.finger_state, self._on_state, finger=finger)
        elif drive == Drive.TICK_CB:
            self.sub_state = node.subscribe(TOPICS.finger_state, self._on_state_store, finger=finger)
        else:
            self.sub_state = node.subscribe(TOPICS.finger_state, ring=1, finger=finger)
        # state drive: the loop is only the watchdog (stale state, keep-alive, status), so above
        # WATCHDOG_MAX_HZ it does not wake at control_hz and compete with the states for the CPU
        hz = cfg.rates.control_hz if self.drive != Drive.STATE else min(cfg.rates.control_hz, WATCHDOG_MAX_HZ)
        # state drive with no state: republish at every tick due (a 20 Hz tick lands ~KEEPALIVE_S after the last)
        self._keepalive_s = KEEPALIVE_S - 0.5 / hz if self.drive == Drive.STATE else KEEPALIVE_S
        self.loop = DeadlineLoop(hz, window=STATS_WINDOW)
        self.gc_watch: realtime.GcWatch | None = None
        node.info.update({"finger": finger, "drive": drive, "transfer": transfer,
                          "control_hz": cfg.rates.control_hz, "kp": self.logic.pi.kp, "ki": self.logic.pi.ki,
                          "law": str(self.logic.pi.law), "loop_hz": hz})

    # ------------------------------------------------------------ inputs (decoded and checked by the Node)
    def _on_state(self, st: FingerState) -> None:
        with self.lock:
            if self.closing:
                return
            now = time.monotonic()
            self.last_state_step = now
            self._publish(self.logic.step(now, st), now)

    def _on_state_store(self, st: FingerState) -> None:
        with self.lock:
            self._newest = st

    def _on_cmd(self, cmd: FingerCmd) -> None:
        self._apply_cmd(cmd)

    def _on_cmd_query(self, query) -> None:
        """A FingerCmd as a query: apply it like a put, reply with its CmdVerdict (never raise on Zenoh's thread)."""
        try:
            try:
                if query.payload is None:
                    raise ContractError("a command query needs a FingerCmd payload")
                cmd = self._decode_cmd(query)
            except ContractError as e:
                self.node.bad_input(str(query.key_expr), e, kind="cmd-query")
                verdict = CmdVerdict(self.finger, False, f"bad command: {e}"[:1024], self.logic.mode, time.time_ns())
            else:
                res = self._apply_cmd(cmd)
                verdict = CmdVerdict(self.finger, res.accepted, "" if res.accepted else res.reason[:1024],
                                     self.logic.mode, time.time_ns())
            query.reply(query.key_expr, verdict.encode(), encoding=zenoh.Encoding(CmdVerdict.ENCODING))
        except Exception:
            self.node.count("callback_errors")
            log.exception("command query on %s failed", query.key_expr)

    def _apply_cmd(self, cmd: FingerCmd):
        """Apply one command (from a put or a query); returns the logic's CmdResult."""
        with self.lock:
            if self.closing:
                return CmdResult(False, "the controller is shutting down")
            now = time.monotonic()
            res = self.logic.command(cmd, now)
            if not res.accepted:
                self.node.rlog(logging.WARNING, "rejected", f"rejected {cmd.mode} from {cmd.source or '?'}: {res.reason}")
            else:
                log.info("command %s target=%s duty=%s from %s", cmd.mode, cmd.target_n, cmd.duty_pct, cmd.source or "?")
            # apply it now (and report the verdict on control) instead of at the next state
            self._publish(self.logic.step(now, None), now)
            return res

    # ------------------------------------------------------------ outputs
    def _publish(self, out: StepOut, now: float, force: bool = True) -> None:
        """Publish duty + control for one step (caller holds the lock)."""
        self.steps += 1
        self.last_step = now
        t_pub = time.time_ns()
        self.pub_duty.put(FingerDuty(self.finger, out.seq, out.t_ns, out.duty_pct, out.mode, t_pub))
        lg = self.logic
        # FingerControl (19 fields) is for people and the supervisor: at most CONTROL_MAX_HZ, except that a
        # change of mode, contact, fault, event or command verdict goes out at once
        key = (out.mode, out.contact, out.fault, out.event, out.saturated, lg.counters["cmds_accepted"],
               lg.counters["cmds_rejected"])
        # (hand-core: not even built while nobody reads it, TypedPublisher.wanted)
        if (key != self._ctl_key or now - self._ctl_t >= CONTROL_MIN_PERIOD_S) and self.pub_control.wanted:
            self._ctl_key, self._ctl_t = key, now
            self.pub_control.put(FingerControl(
                self.finger, out.seq, out.t_ns, out.mode, out.target_n, min(out.force_contact_n, 1000.0),
                _clip(out.error_n, 1000.0), _clip(out.p_term), _clip(out.i_term), out.duty_pct, out.saturated,
                out.contact, out.fault, out.event[:1024], lg.counters["cmds_accepted"], lg.counters["cmds_rejected"],
                self.node.counters.get("bad_msgs", 0), lg.counters["stale_vents"]))
        self.last_pub = now
        if out.fresh and out.t_ns:
            self.latency_ms.append((t_pub - out.t_ns) * 1e-6)
        if out.event:
            log.info("%s", out.event)

    def _tick(self, now: float) -> None:
        with self.lock:
            if self.closing:
                return
            st = None
            if self.drive == Drive.TICK:
                st = self.sub_state.try_recv()  # bad payloads counted and skipped by the ring
            elif self.drive == Drive.TICK_CB:
                st, self._newest = self._newest, None
            elif now - self.last_state_step < self.loop.period * 1.5 and not self._stale_due(now):
                return  # states are flowing: they drive the steps (the watchdog's own steps do not count)
            before = (self.logic.duty_pct, self.logic.mode, self.logic.fault)
            out = self.logic.step(now, st)
            changed = (out.duty_pct, out.mode, out.fault) != before or out.event
            if st is not None or changed or now - self.last_pub >= self._keepalive_s:
                self._publish(out, now)

    def _stale_due(self, now: float) -> bool:
        lg = self.logic
        return not lg.stale and (now - lg.last_rx) * 1000.0 > lg.limits.state_stale_ms

    def _stale_at(self) -> float:
        """When the newest state goes stale (monotonic s); -inf when it already is."""
        lg = self.logic
        return -float("inf") if lg.stale else lg.last_rx + lg.limits.state_stale_ms / 1000.0

    def _status(self) -> None:
        lg = self.logic
        j = self.loop.jitter()
        with self.node._lock:
            self.node.counters.update({
                "steps": self.steps, "deadline_misses": self.loop.misses, "ticks": self.loop.ticks,
                "cmds_accepted": lg.counters["cmds_accepted"], "cmds_rejected": lg.counters["cmds_rejected"],
                "stale_vents": lg.counters["stale_vents"], "faults": lg.counters["faults"],
                "hard_limit_trips": lg.counters["hard_limit_trips"],
                "gains_out_of_bounds": lg.counters["gains_out_of_bounds"], **lg.guard.counters})
        lat = sorted(self.latency_ms)
        self.node.info.update({
            "mode": lg.mode, "target_n": lg.target_n, "duty_pct": lg.duty_pct, "fault": lg.fault,
            "kp": lg.pi.kp, "ki": lg.pi.ki,
            "jitter_p99_ms": round(j["period_jitter_p99_ms"], 4) if j["ticks"] > 2 else -1.0,
            "lateness_p99_ms": round(j["lateness_p99_ms"], 4) if j["ticks"] > 2 else -1.0,
            "latency_p50_ms": round(percentile_sorted(lat, 50), 4) if lat else -1.0,
            "latency_p99_ms": round(percentile_sorted(lat, 99), 4) if lat else -1.0})
        if self.gc_watch is not None:
            self.node.info.update(self.gc_watch.info())
        self.node.state = "fault" if lg.fault else "running"
        self.node.publish_status(force=True)

    # ------------------------------------------------------------ lifetime
    def run(self) -> None:
        self.node.state = "running"
        self.gc_watch = realtime.after_startup(self.cfg.realtime)
        stop = self.node.stop
        while not stop:
            # the stale-state vent does not wait for the next tick: wake exactly when the
            # newest state turns stale if that comes first (vent at ~100 ms, not up to 100 ms + 1 period)
            now = time.monotonic()
            stale_at = self._stale_at() + 0.0002
            if now < stale_at < self.loop.next:
                time.sleep(stale_at - now)
                if self._stale_due(time.monotonic()):
                    self._tick(time.monotonic())
                continue
            now = self.loop.wait()
            self._tick(now)
            if self.node.status_due(now):
                self._status()

    def shutdown(self) -> None:
        """Vent: publish duty 0 (mode idle) a few times, then stop listening."""
        with self.lock:
            self.closing = True
            self.logic.vent("shutdown: vent")
            for _ in range(SHUTDOWN_VENTS):
                out = self.logic.step(time.monotonic(), None)
                out.mode, out.duty_pct = "idle", 0.0
                try:
                    self._publish(out, time.monotonic())
                except Exception as e:  # the session may already be gone
                    log.warning("vent publish failed: %s", e)
                    break
                time.sleep(0.002)
        for sub in (self.q_cmd, self.sub_state, self.sub_cmd):
            try:
                sub.undeclare()
            except Exception:
                pass
        try:
            self._status()
        except Exception:
            pass


def main(args) -> int:
    from softhand.cli import hand_config

    cfg = hand_config(args)
    finger = args.finger
    if finger not in range(1, cfg.hand.n_fingers + 1):
        log.error("--finger 1..%d is required", cfg.hand.n_fingers)
        return 2
    drive = _setting(cfg, "drive", Drive.STATE)
    transfer = _setting(cfg, "transfer", Transfer.BUMPLESS)
    rt = realtime.apply_scheduling(cfg.realtime)  # before the session: Zenoh's threads inherit it
    node = Node(f"finger-controller-{finger}", cfg.hand.id, args.endpoint, args.zenoh_config, cfg.rates.status_hz)
    ctl = None
    try:
        node.info.update(rt)
        ctl = FingerController(node, cfg, finger, drive, transfer)
        log.info("finger %d: drive=%s transfer=%s control_hz=%g gains kp=%g ki=%g (profile %s)", finger, drive,
                 transfer, cfg.rates.control_hz, ctl.logic.pi.kp, ctl.logic.pi.ki, cfg.control.profile)
        ctl.run()
    finally:
        if ctl is not None:
            ctl.shutdown()
        node.close()
        log.info("stopped")
    return 0
