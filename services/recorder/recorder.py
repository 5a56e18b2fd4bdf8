"""Bus -> Rerun for one hand: the Zenoh callback queues, a worker decodes, buffers and flushes (see main.py)."""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from pathlib import Path

import rerun as rr

from softhand.bus import Node
from softhand.contract import (
    BoardStatus,
    ContractError,
    FingerCmd,
    FingerControl,
    FingerDuty,
    FingerState,
    SensorFrame,
    ServiceStatus,
    SimAction,
    SimScene,
    SimTruth,
)
from softhand.topics import TOPICS

from .output import (
    DEFAULT_MAX_QUEUE,
    DEFAULT_MAX_ROWS,
    MAX_ERROR_ENTRIES_PER_FLUSH,
    MAX_TICK_S,
    OUTPUT_MAX_ROWS,
    POLL_S,
    Output,
)
from .streams import BUS_ERRORS, all_streams, series_style

log = logging.getLogger("recorder")


def _flatten(d, prefix: str = "", out: dict | None = None, limit: int = 2000) -> dict:
    """{'a': {'b': 1}} -> {'a.b': 1}; lists of numbers stay lists, other lists become JSON text."""
    out = {} if out is None else out
    if isinstance(d, dict):
        for k, v in d.items():
            _flatten(v, f"{prefix}.{k}" if prefix else str(k), out, limit)
    elif len(out) < limit and prefix:
        if isinstance(d, (bool, int, float, str)):
            out[prefix] = d
        elif isinstance(d, list) and d and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in d):
            out[prefix] = [float(x) for x in d]
        elif d is not None:
            out[prefix] = json.dumps(d)[:4096]
    return out



class Recorder:
    """Bus -> Rerun for one hand. `start()`, then `stop()` (drains, flushes, closes)."""

    def __init__(self, node: Node, outputs: list[Output], max_rows: int = DEFAULT_MAX_ROWS,
                 max_queue: int = DEFAULT_MAX_QUEUE, tick_s: float | None = None):
        self.node = node
        self.outputs = list(outputs)
        # the tick: rows become Arrow batches and go to the outputs (each sends at its own pace)
        self.flush_s = tick_s or min([MAX_TICK_S] + [o.flush_s for o in outputs])
        self.max_rows = max_rows
        self.max_queue = max_queue
        self.prefix = node.keys.prefix + "/"
        self._topic_cache: dict[str, tuple] = {}  # key -> (topic, its fields): a few dozen keys per hand
        self._handlers = {
            "sensors": self._on_sensors, "board_status": self._on_board_status, "finger_state": self._on_state,
            "finger_duty": self._on_duty, "finger_control": self._on_control, "finger_cmd": self._on_cmd,
            "sim_truth": self._on_truth, "sim_scene": self._on_scene, "sim_action": self._on_action,
            "status": self._on_status}
        assert set(self._handlers) == {t.name for t in TOPICS.all() if t.message is not None and not t.queryable}
        self.q: collections.deque = collections.deque()
        self._qlock = threading.Lock()
        self.popped = 0  # taken off the queue by the worker (received = popped + queued + dropped)
        self.dropped = 0
        self.logged = 0
        self.bad_msgs = 0
        self.unknown = 0
        self.log_errors = 0
        self.flushes = 0
        self.queue_max = 0
        self.sensor_seq_gaps = 0  # frames missing between consecutive board/sensors seqs (lost upstream)
        self._last_seq: int | None = None
        self._pending_msgs = 0
        self.streams = all_streams()
        self.texts: dict[str, tuple[list, list, list]] = {}
        self._errors_this_flush = 0
        self._errors_suppressed = 0
        # event tracking (log on change only)
        self._mode: dict[int, str] = {}
        self._contact: dict[int, bool] = {}
        self._event: dict[int, str] = {}
        self._fault: dict[int, str] = {}
        self._rejected: dict[int, int] = {}
        self._link: str | None = None
        self._board_trips = 0
        self._sim_flags: dict[str, bool] = {}
        self._svc_state: dict[str, str] = {}
        self._unknown_keys: set[str] = set()
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._run, name="recorder-worker", daemon=True)
        self._subs: list = []
        self.live_close_pending = False

    # ------------------------------------------------------------ Zenoh side (cheap)
    def on_sample(self, sample) -> None:
        # Zenoh's thread: no lock, no decoding. deque.append is atomic; only this callback writes `dropped`.
        if len(self.q) >= self.max_queue:
            self.dropped += 1
            return
        self.q.append((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def on_alive(self, sample) -> None:
        import zenoh

        name = str(sample.key_expr).rsplit("/", 1)[-1]
        up = sample.kind == zenoh.SampleKind.PUT
        self.q.append(("\0alive", (name, up), time.time_ns()))

    # ------------------------------------------------------------ lifetime
    def start(self) -> Recorder:
        self._log_static()
        self._worker.start()
        self._subs.append(self.node.session.declare_subscriber(self.node.keys.all, self.on_sample))
        self._subs.append(self.node.session.liveliness().declare_subscriber(
            self.node.keys.alive_all, self.on_alive, history=True))
        return self

    def attach(self, out: Output) -> None:
        """Add an output while recording (a live viewer that took a while to connect)."""
        self._log_static_to(out)
        self.outputs = self.outputs + [out]  # the worker reads the list; replace, never mutate

    def stop(self, timeout_s: float = 3.0) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs.clear()
        self._stop.set()
        self._worker.join(timeout_s)
        if self._worker.is_alive():
            log.warning("worker did not finish draining in %.1f s", timeout_s)
        self._send_properties()
        # the file first: its footer must be written even if a live viewer is slow or gone
        for o in sorted(self.outputs, key=lambda o: o.name != "file"):
            if o.name == "file":
                self._close(o, 5.0)
            else:  # a viewer that went away can block for seconds: never let it hold the shutdown
                th = threading.Thread(target=self._close, args=(o, 1.0), daemon=True)
                th.start()
                th.join(1.5)
                self.live_close_pending |= th.is_alive()

    def _send_properties(self) -> None:
        """The experiment's options, config and metrics as recording properties (from its results.json, if any).

        The supervisor writes results.json before it stops the recorder, so at this point the
        file holds the final metrics; a run that crashed leaves the partial ones.
        """
        path = getattr(self, "properties_from", None)
        if not path:
            return
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            log.warning("no recording properties from %s: %s", path, e)
            return
        props = {"experiment": {k: doc.get(k) for k in ("experiment", "complete", "seed", "started", "finished",
                                                        "wall_time_s", "error")},
                 "args": doc.get("args") or {},  # the experiment's typed config (docs/decisions/0020)
                 "config": doc.get("config") or {}, "metrics": doc.get("metrics") or {},
                 "hand_ran": doc.get("hand_ran") or {}}
        for name, d in props.items():
            flat = _flatten(d)
            if not flat:
                continue
            for o in self.outputs:
                try:
                    o.rec.send_property(name, rr.AnyValues(**flat))
                except Exception as e:  # properties are informative; never lose the recording over them
                    log.warning("%s: property %s not sent: %s", o.name, name, e)

    @staticmethod
    def _close(o: Output, timeout_s: float) -> None:
        try:
            o.send()
            o.rec.flush(timeout_sec=timeout_s)
            o.rec.disconnect()
        except Exception as e:
            log.warning("%s: flush failed: %s", o.name, e)

    def counters(self) -> dict[str, int]:
        with self._qlock:
            dropped = self.dropped
            queued = len(self.q)
            return {"received": self.popped + queued + dropped, "logged": self.logged, "dropped": dropped,
                    "bad_msgs": self.bad_msgs, "unknown": self.unknown, "log_errors": self.log_errors,
                    "queue": queued, "queue_max": self.queue_max, "flushes": self.flushes,
                    "sensor_seq_gaps": self.sensor_seq_gaps}

    # ------------------------------------------------------------ worker
    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_s
        while True:
            stopping = self._stop.is_set()
            n = 0
            depth = len(self.q)
            if depth > self.queue_max:
                self.queue_max = depth
            while self.q and n < 20000:
                key, payload, recv_ns = self.q.popleft()
                n += 1
                self.popped += 1  # only this thread writes it
                try:
                    self._route(key, payload, recv_ns)
                except Exception as e:  # a bug here must not stop the recording
                    self.log_errors += 1
                    self._error(recv_ns, f"{key}: recorder could not log this message: {type(e).__name__}: {e}")
                    log.exception("routing %s failed", key)
                if not n & 255 and self._pending_rows() >= self.max_rows:
                    break
            now = time.monotonic()
            if now >= next_flush or self._pending_rows() >= self.max_rows or (stopping and not self.q):
                self.flush(final=stopping and not self.q)
                next_flush = now + self.flush_s
            if stopping and not self.q:
                return
            if not self.q:
                time.sleep(min(POLL_S, max(0.0, next_flush - time.monotonic())))

    def _pending_rows(self) -> int:
        return sum(len(s) for s in self.streams.values())

    def flush(self, final: bool = False) -> None:
        """Turn the buffered rows into one batch per stream, hand them to every output, send the due ones."""
        outputs = self.outputs
        if not outputs and not final:
            return  # a live viewer is still connecting: keep the rows until it is there
        built = []
        for s in self.streams.values():
            if not len(s):
                continue
            try:
                built.append((s.name, s.batch()))
            except Exception as e:
                self.log_errors += 1
                log.error("building %s (%d rows) failed: %s", s.name, len(s), e)
            s.clear()
        if self._errors_suppressed:
            self._text(BUS_ERRORS, time.time_ns(), f"{self._errors_suppressed} more bad messages in this flush "
                       "(not logged one by one)", "ERROR")
            self._errors_suppressed = 0
        self._errors_this_flush = 0
        now = time.monotonic()
        for o in outputs:
            for name, b in built:
                o.add(name, b)
            for ent, (ts, texts, levels) in self.texts.items():
                if ts:
                    o.add_text(ent, ts, texts, levels)
            if final or now >= o.next_due or o.rows >= OUTPUT_MAX_ROWS:
                self.log_errors += o.send()
        for ts, texts, levels in self.texts.values():
            ts.clear()
            texts.clear()
            levels.clear()
        with self._qlock:
            self.logged += self._pending_msgs  # rows built and queued for every output
        self._pending_msgs = 0
        self.flushes += 1

    # ------------------------------------------------------------ routing
    def _text(self, entity: str, t_ns: int, text: str, level: str = "INFO") -> None:
        ts, texts, levels = self.texts.setdefault(entity, ([], [], []))
        ts.append(t_ns)
        texts.append(text)
        levels.append(level)

    def _error(self, t_ns: int, text: str) -> None:
        if self._errors_this_flush >= MAX_ERROR_ENTRIES_PER_FLUSH:
            self._errors_suppressed += 1
            return
        self._errors_this_flush += 1
        self._text(BUS_ERRORS, t_ns, text, "ERROR")

    def _route(self, key: str, payload, recv_ns: int) -> None:
        if key == "\0alive":  # a liveliness sample: recorded as a text entry
            name, up = payload
            self._text("services/events", recv_ns, f"{name} {'up' if up else 'down'}",
                       "INFO" if up else "WARN")
            self._pending_msgs += 1
            return
        if not key.startswith(self.prefix):
            return self._unknown(key, recv_ns)
        try:
            handled = self._dispatch(key, payload, recv_ns)
        except ContractError as e:
            with self._qlock:
                self.bad_msgs += 1
            self._error(recv_ns, f"bad message on {key} ({len(payload)} bytes): {e}")
            self.node.rlog(logging.WARNING, "bad:" + key, f"bad message on {key}: {e}")
            return
        if handled:
            self._pending_msgs += 1
        else:
            self._unknown(key, recv_ns)

    def _unknown(self, key: str, recv_ns: int) -> None:
        with self._qlock:
            self.unknown += 1
        if key not in self._unknown_keys and len(self._unknown_keys) < 1000:
            self._unknown_keys.add(key)
            self._text("bus/unknown", recv_ns, f"messages on {key} are not part of the contract; not recorded", "WARN")

    def _dispatch(self, key: str, payload, recv_ns: int) -> bool:
        """Decode by the topic table and hand to the topic's handler; False for a key outside the contract."""
        found = self._topic_cache.get(key)
        if found is None:
            found = TOPICS.of_key(key) or (None, {})
            if len(self._topic_cache) < 4096:
                self._topic_cache[key] = found
        topic, where = found
        if topic is None or topic.message is None or where.get("hand") != self.node.keys.hand:
            return False
        if topic.queryable:
            return True  # queryable replies; nothing to plot
        m = topic.message.decode(payload)
        i = where.get("finger", 0)
        if i and "finger" in topic.message.SPEC and m.finger != i:
            raise ContractError(f"finger field {m.finger} does not match the key's finger {i}")
        self._handlers[topic.name](m, i, recv_ns)
        return True

    def _on_sensors(self, m: SensorFrame, _i: int, _recv_ns: int) -> None:
        self.streams["sensors"].append(m.t_ns, m.seq, m)
        if self._last_seq is not None and m.seq > self._last_seq + 1:
            self.sensor_seq_gaps += m.seq - self._last_seq - 1
        self._last_seq = m.seq

    def _on_board_status(self, m: BoardStatus, _i: int, _recv_ns: int) -> None:
        self.streams["board_status"].append(m.t_ns, None, m)
        self._board_events(m)

    def _on_state(self, m: FingerState, i: int, _recv_ns: int) -> None:
        self.streams[f"state/{i}"].append(m.t_ns, m.seq, m)
        if self._contact.get(i) != m.contact:
            if i in self._contact or m.contact:
                self._text(f"finger/{i}/events", m.t_ns,
                           f"contact {'on' if m.contact else 'off'} (F={m.force_contact_n:.2f} N, "
                           f"bend {m.bend_deg:.1f} deg, seq {m.seq})")
            self._contact[i] = m.contact

    def _on_duty(self, m: FingerDuty, i: int, _recv_ns: int) -> None:
        self.streams[f"duty/{i}"].append(m.t_ns, m.seq, m)
        if i not in self._event:  # no control stream seen yet: track the mode from duty
            self._mode_change(i, m.mode, m.t_ns, m.seq)

    def _on_control(self, m: FingerControl, i: int, _recv_ns: int) -> None:
        self.streams[f"control/{i}"].append(m.t_ns, m.seq, m)
        self._control_events(i, m)

    def _on_cmd(self, m: FingerCmd, i: int, recv_ns: int) -> None:
        what = {"force": f"force {m.target_n} N", "approach": f"approach {m.target_n} N",
                "duty": f"duty {m.duty_pct} %"}.get(m.mode, m.mode)
        gains = "".join(f" {k}={getattr(m, k)}" for k in ("kp", "ki") if getattr(m, k) is not None)
        self._text(f"finger/{i}/events", recv_ns, f"cmd: {what}{gains}" + (f" from {m.source}" if m.source else ""))

    def _on_truth(self, m: SimTruth, _i: int, _recv_ns: int) -> None:
        self.streams["truth"].append(m.t_ns, None, m)
        self._sim_events(m)

    def _on_scene(self, m: SimScene, _i: int, recv_ns: int) -> None:
        self._text("sim/events", recv_ns, f"scene {m.scene_id}: object {m.object}"
                   + (f" at {m.distance_mm} mm" if m.distance_mm else "")
                   + (f" (trial seed {m.trial_seed})" if m.trial_seed is not None else ""))

    def _on_action(self, m: SimAction, _i: int, recv_ns: int) -> None:
        self._text("sim/events", recv_ns, f"action {m.action} (height {m.height_m} m, shake {m.shake_s} s)")

    def _on_status(self, m: ServiceStatus, _i: int, _recv_ns: int) -> None:
        if self._svc_state.get(m.service) != m.state:
            self._svc_state[m.service] = m.state
            self._text("services/events", m.t_ns, f"{m.service}: {m.state}")

    def _mode_change(self, i: int, mode: str, t_ns: int, seq: int) -> None:
        old = self._mode.get(i)
        if old != mode:
            self._mode[i] = mode
            self._text(f"finger/{i}/events", t_ns, f"mode {old or '-'} -> {mode} (seq {seq})")

    def _control_events(self, i: int, m: FingerControl) -> None:
        ev = f"finger/{i}/events"
        self._mode_change(i, m.mode, m.t_ns, m.seq)
        if m.event and m.event != self._event.get(i):
            self._text(ev, m.t_ns, f"event: {m.event}")
        self._event[i] = m.event
        if m.fault != self._fault.get(i, ""):
            if m.fault:
                self._text(ev, m.t_ns, f"FAULT: {m.fault}", "ERROR")
            else:
                self._text(ev, m.t_ns, "fault cleared", "INFO")
        self._fault[i] = m.fault
        prev = self._rejected.get(i)
        if prev is not None and m.cmds_rejected > prev:
            self._text(ev, m.t_ns, f"command rejected ({m.cmds_rejected - prev} new, {m.cmds_rejected} total)"
                       + (f": {m.event}" if m.event else ""), "WARN")
        self._rejected[i] = m.cmds_rejected

    def _board_events(self, m: BoardStatus) -> None:
        if m.link != self._link:
            level = "INFO" if m.link == "up" else "WARN"
            extra = f" ({m.port}, firmware {m.firmware or '?'})" if m.link == "up" else (
                f": {m.last_error}" if m.last_error else "")
            self._text("board/events", m.t_ns, f"link {self._link or '-'} -> {m.link}{extra}", level)
            self._link = m.link
        if m.board_watchdog_trips > self._board_trips:
            self._text("board/events", m.t_ns, f"board watchdog vented the valves ({m.board_watchdog_trips} trips)",
                       "WARN")
        self._board_trips = m.board_watchdog_trips

    def _sim_events(self, m: SimTruth) -> None:
        for flag in ("deformed", "broken", "dropped", "lifted", "shaking"):
            v = getattr(m, flag)
            if self._sim_flags.get(flag, False) != v:
                self._sim_flags[flag] = v
                if v or flag in ("lifted", "shaking"):
                    self._text("sim/events", m.t_ns, f"{m.object}: {flag if v else 'not ' + flag}",
                               "WARN" if flag in ("deformed", "broken", "dropped") else "INFO")

    def _log_static(self) -> None:
        for o in self.outputs:
            self._log_static_to(o)

    @staticmethod
    def _log_static_to(o: Output) -> None:
        for ent, (names, colors) in series_style().items():
            arch = rr.SeriesLines(names=names, colors=colors) if colors else rr.SeriesLines(names=names)
            o.rec.log(ent, arch, static=True)
