"""board-io: the only process that talks to the board (serial) — a thin loop around BoardHardware.

Threads:
- io (here `_io_loop`): connect (HELLO handshake) with exponential back-off, then
  read everything available, decode, publish every SENSORS frame on board/sensors
  the moment it is decoded;
- Zenoh's callback thread: a FingerDuty on finger/<i>/duty is validated, clamped
  and written to the board as a DUTY frame immediately (low latency);
- main: the safety clock: stale duties (limits.duty_stale_ms) vent their finger,
  a DUTY frame at least every serial.keepalive_ms, board/status at 1 Hz and on
  change. On SIGTERM/SIGINT or any exit: DUTY all zero, several times, then close.

Latches (issue 15): a finger vented by the stale rule, the board's watchdog, a
board limit trip or a reconnect is held at 0 until its controller sends duty 0
(DutyTable). The board's limit trips are cleared only by a `reset` command on
finger/<i>/cmd, which board-io turns into a CLEAR frame. A board whose HELLO
limits differ from the hand config is refused.
"""

from __future__ import annotations

import logging
import threading
import time

from softhand import protocol as p
from softhand import realtime
from softhand.bus import LatencyLog, Node
from softhand.contract import FINGERS, BoardStatus, FingerCmd, FingerDuty, SensorFrame
from softhand.hardware import LINK_ERRORS, BoardHardware, LinkError, SeqUnwrapper, resolve_port
from softhand.plausibility import PressureWatch
from softhand.sensors import pressure_adc_to_kpa
from softhand.topics import TOPICS

from .state import DutyTable, LatencyStats, WriterGate
from .writers import WriterWatch, source_zid

log = logging.getLogger("board-io")

SERVICE = "board-io"
ADC_MAX_WIRE = 1023  # the contract's ADC range; a board sending more is broken
ON_CHANGE_MIN_S = 0.05  # board/status on change: at most 20 per second
MAX_SLEEP_S = ON_CHANGE_MIN_S  # the safety clock sleeps to its next deadline (stale, keep-alive), at most this


def encode_sensor_frame(seq, t_ns, board_us, flex, fsr, pressure, kpa) -> bytes:
    """The bytes of SensorFrame(...).encode(), without building the dataclass (hot path at 1 kHz)."""
    return SensorFrame.pack(seq, t_ns, board_us, list(flex), list(fsr), list(pressure), kpa)


class BoardIo:
    def __init__(self, cfg, endpoint: str, port_override: str | None = None, zenoh_config: str | None = None,
                 node: Node | None = None):
        """`node`: a Node made by the caller (hand-core: one session shared with the other nodes)."""
        self.cfg = cfg
        s = cfg.serial
        self.n = cfg.hand.n_fingers
        self.port = resolve_port(port_override or s.port, cfg.hand.id, endpoint)
        self.hw = BoardHardware(self.port, s.baud, self.n, cfg.rates.sensor_hz, s.hello_timeout_s,
                                expected_limits=p.BoardLimits.from_config(cfg.limits))
        self.duties = DutyTable(self.n, cfg.limits.max_duty_pct, cfg.limits.duty_stale_ms)
        self.keepalive_ns = int(s.keepalive_ms * 1e6)
        self.unwrap = SeqUnwrapper()
        self._non_sensor_frames = 0  # STATUS/HELLO/... frames seen: SensorFrame.seq skips none of them
        self.lat_sensor = LatencyStats(1024)  # serial write - t_ns of the sensor frame the duty answers
        self.lat_pub = LatencyStats(1024)  # serial write - t_pub_ns (one bus hop); 1024: sorted at every status
        # raw samples for tools/bench_latency.py (env SOFTHAND_LATENCY_LOG; None = off)
        self.lat_log = LatencyLog.from_env("", ("seq", "t_ns", "t_write_ns", "finger", "t_pub_ns", "t_recv_ns"))
        self.sens_log = LatencyLog.from_env(".sensors", ("seq", "t_ns", "t_put_ns"))
        self._circuits = [cfg.fingers[i].pressure for i in range(1, self.n + 1)]

        self.node = node or Node(SERVICE, cfg.hand.id, endpoint, zenoh_config, status_hz=cfg.rates.status_hz)
        self.stop = self.node.stop
        self.keys = self.node.keys
        self.pub_sensors = self.node.publisher(TOPICS.sensors)
        self.pub_status = self.node.publisher(TOPICS.board_status)

        # link and counters (written by the io thread, read by the others)
        self.link = "connecting"
        self.last_error = ""
        self.reconnects = 0
        self.link_ups = 0
        self.sensor_frames = 0
        self.adc_out_of_range = 0
        self.connect_failures = 0
        self.board_status: p.Status | None = None
        self.last_rx = time.monotonic()

        self._dlock = threading.Lock()  # duty compute + write, from two threads
        self._last_wire: tuple[int, ...] | None = None
        self._last_write_ns = 0
        self._applied_pct = [0.0] * self.n
        self._closing = False
        self._slock = threading.Lock()
        self._dirty = True
        self._last_status_pub = 0.0
        self._last_periodic = 0.0
        self._last_change_key = None
        self._rate_mark = (time.monotonic(), 0)
        self.gc_watch: realtime.GcWatch | None = None

        # one writer per finger (issue 15): the session holding alive/finger-controller-<i>, newer seq each time
        self.gate = WriterGate(self.n)
        self._writers_changed = False
        self.writers = WriterWatch(self.node.session, self.keys, self.gate, on_change=self._on_writers)
        self.pwatch = [PressureWatch(c.adc_max, frozen_s=cfg.limits.frozen_s) for c in self._circuits]
        self.sensor_fault_reason = ""
        self.sub_duty = self.node.subscribe(TOPICS.finger_duty, self._on_duty, pass_sample=True)  # every finger
        self.sub_cmds = [self.node.subscribe(TOPICS.finger_cmd, lambda m, i=i: self._on_cmd(i, m), finger=i)
                         for i in FINGERS]
        self.io_thread = threading.Thread(target=self._io_loop, name="board-io-serial", daemon=True)

    # ============================================================ bus -> board
    def _on_duty(self, msg: FingerDuty, sample) -> None:
        """A duty, decoded and validated by the Node, its `finger` checked against the key."""
        t_recv = time.time_ns()
        finger = msg.finger
        self.node.count("duties_received")
        why = self.gate.check(finger, source_zid(sample), msg.seq, msg.t_pub_ns)
        if why:  # never applied: not the finger's controller, or not newer than its last duty
            self.node.rlog(logging.WARNING, "writer", f"finger {finger}: duty {msg.duty_pct:g} % refused ({why}): "
                                                      f"only the session holding alive/finger-controller-{finger} "
                                                      "writes, each duty newer than the last")
            return
        self.duties.set(finger, 0.0 if msg.mode == "idle" else msg.duty_pct, time.monotonic_ns())
        if self._closing:
            return
        if self._write_duties(force=True):
            now = time.time_ns()
            if self.lat_log is not None:
                self.lat_log.add(msg.seq, msg.t_ns, now, finger, msg.t_pub_ns, t_recv)
            lat = now - msg.t_ns
            if 0 < lat < 10_000_000_000:
                self.lat_sensor.add(lat)
            if msg.t_pub_ns:
                lat = now - msg.t_pub_ns
                if 0 <= lat < 10_000_000_000:
                    self.lat_pub.add(lat)

    def _on_writers(self) -> None:
        self._writers_changed = True  # status/board-io (info writer_<i>) goes out at once: tests wait on it
        self._dirty = True

    def _on_cmd(self, finger: int, msg: FingerCmd) -> None:
        """`reset` on finger/<i>/cmd clears that finger's latched board trip (CLEAR frame)."""
        if msg.mode != "reset":
            return
        if self.duties.clear_fault(finger):
            self.pwatch[finger - 1].reset()
            self._dirty = True
            log.info("finger %d: reset: sensor fault cleared", finger)
        bs = self.board_status
        if bs is not None and finger <= len(bs.trip) and bs.trip[finger - 1] and self.link == "up":
            if self.hw.write_clear(1 << (finger - 1)):
                self.node.count("board_clears")
                log.info("finger %d: reset: CLEAR sent for board trip %s", finger, p.trip_reasons(bs.trip[finger - 1]))

    def _write_duties(self, force: bool = False) -> bool:
        """Write the applied duties if forced, changed or the keep-alive is due."""
        if self.link != "up":
            return False
        with self._dlock:
            if self._closing:
                return False  # after the shutdown vent nothing but zeros may reach the board
            now = time.monotonic_ns()
            pct, wire = self.duties.wire(now)
            if not force and wire == self._last_wire and now - self._last_write_ns < self.keepalive_ns:
                return False
            ok = self.hw.write_duty(wire)
            if ok:
                self._last_wire, self._last_write_ns, self._applied_pct = wire, now, pct
            else:
                self.node.count("write_errors")
            return ok

    def _vent_board(self, times: int = 3, gap_s: float = 0.01) -> None:
        zeros = (0,) * self.n
        for k in range(times):
            if not self.hw.is_open:
                return
            with self._dlock:
                ok = self.hw.write_duty(zeros)
            if not ok:
                return
            if k + 1 < times:
                time.sleep(gap_s)
        self._last_wire = zeros

    # ============================================================ board -> bus
    def _set_link(self, state: str, error: str | None = None) -> None:
        if error is not None:
            self.last_error = error[:1000]
        if state != self.link:
            log.info("link %s%s", state, f" ({error})" if error else "")
        self.link = state
        self.node.state = state
        self._dirty = True

    def _io_loop(self) -> None:
        realtime.name_os_thread("board-io-serial")
        s = self.cfg.serial
        delay = s.reconnect_min_s
        silence_s = max(1.0, 2 * s.hello_timeout_s, 5.0 / max(1, self.cfg.rates.sensor_hz))
        while not self.stop:
            self._set_link("connecting")
            try:
                self.hw.open()
                self.unwrap.relink()
                first = self.hw.handshake(self.stop)
            except (LinkError, *LINK_ERRORS) as e:
                self.hw.close()
                if self.stop:
                    break
                self.connect_failures += 1
                self._set_link("down", f"{type(e).__name__}: {e}" if not isinstance(e, LinkError) else str(e))
                if self.stop.wait(delay):
                    break
                delay = min(delay * 2, s.reconnect_max_s)
                continue
            delay = s.reconnect_min_s
            self.duties.vent_all()  # only duties that arrive from now on count
            self._last_wire = None
            if self.link_ups:
                self.reconnects += 1
            self.link_ups += 1
            self.last_rx = time.monotonic()
            info = self.hw.info
            log.info("board %s firmware %r protocol v%d, %d fingers, %d Hz on %s", info.board_kind, info.firmware,
                     info.protocol_version, info.n_fingers, info.sensor_rate_hz, self.port)
            self._set_link("up", "")
            self._write_duties(force=True)  # vented, and the board's watchdog is fed from now on
            try:
                self._frames(first, time.time_ns())
                while not self.stop:
                    msgs = self.hw.read()
                    mono = time.monotonic()
                    if msgs:
                        self.last_rx = mono
                        self._frames(msgs, time.time_ns())
                    elif mono - self.last_rx > silence_s:
                        raise LinkError(f"no frame from the board for {silence_s:g} s")
            except Exception as e:  # LinkError, LINK_ERRORS, or a bug: never leave the reader dead
                if self.stop:
                    break
                if not isinstance(e, (LinkError, *LINK_ERRORS)):
                    log.exception("serial reader failed; closing the link and reconnecting")
                    self.node.count("reader_errors")
                self._set_link("down", str(e) if isinstance(e, LinkError) else f"{type(e).__name__}: {e}")
                self.hw.close()
                self.duties.vent_all()
                if self.stop.wait(delay):
                    break
                delay = min(delay * 2, s.reconnect_max_s)

    def _frames(self, msgs, t_ns: int) -> None:
        for seq16, msg in msgs:
            seq = self.unwrap(seq16)
            if isinstance(msg, p.Sensors):
                # SensorFrame.seq numbers sensor frames only: the board's counter minus the
                # other frames it sent, so a consumer sees +1 per frame and a gap only where
                # a frame was really lost (on the link, or rejected here).
                self._publish_sensors(seq - self._non_sensor_frames, t_ns, msg)
                continue
            self._non_sensor_frames += 1
            if isinstance(msg, p.Status):
                old = self.board_status
                self.board_status = msg
                self._board_latches(old, msg)
                if old is None or old.flags != msg.flags or old.watchdog_trips != msg.watchdog_trips:
                    self._dirty = True
            elif isinstance(msg, p.Hello):
                self.hw.accept_hello(msg)  # LinkError on a board that changed its mind
                self._dirty = True
            else:
                self.node.count("unexpected_frames")

    def _board_latches(self, old: p.Status | None, new: p.Status) -> None:
        """Mirror the board's latches: after its watchdog vent or a limit trip, hold the finger at 0."""
        wd = new.watchdog_trips != (old.watchdog_trips if old is not None else new.watchdog_trips)
        for i in range(min(self.n, len(new.trip))):
            reason = ""
            if new.trip[i]:
                reason = "board trip " + "+".join(p.trip_reasons(new.trip[i]))
            elif wd:
                reason = "board watchdog"
            if reason and self.duties.hold(i + 1, reason):
                self.node.count("held_board")
                log.warning("finger %d: %s: held vented until its controller sends 0", i + 1, reason)
                self._dirty = True

    def _publish_sensors(self, seq: int, t_ns: int, m: p.Sensors) -> None:
        if max(m.flex_adc) > ADC_MAX_WIRE or max(m.fsr_adc) > ADC_MAX_WIRE or max(m.pressure_adc) > ADC_MAX_WIRE:
            self.adc_out_of_range += 1
            return
        kpa = []
        for adc, c in zip(m.pressure_adc, self._circuits):
            v = pressure_adc_to_kpa(adc, c)
            kpa.append(-200.0 if v < -200.0 else 1000.0 if v > 1000.0 else v)
        self._check_pressure(m.pressure_adc)
        try:
            self.pub_sensors.put(self._sensor_frame(seq, t_ns, m, kpa))
        except Exception as e:  # the bus is best effort; the serial side carries on
            self.node.rlog(logging.WARNING, "put", f"sensor publish failed: {e}")
            self.node.count("publish_errors")
            return
        self.sensor_frames += 1
        if self.sens_log is not None:
            self.sens_log.add(seq, t_ns, time.time_ns())

    def _sensor_frame(self, seq: int, t_ns: int, m: p.Sensors, kpa: list[float]) -> SensorFrame | bytes:
        """What to put: alone, the encoded bytes (every put goes on the wire); in hand-core (a LocalHop) the
        message, which the estimator checks without msgpack and which is encoded only for a bus copy."""
        if self.pub_sensors.hopped:
            return SensorFrame(seq, t_ns, m.board_us, list(m.flex_adc), list(m.fsr_adc), list(m.pressure_adc), kpa)
        return encode_sensor_frame(seq, t_ns, m.board_us, m.flex_adc, m.fsr_adc, m.pressure_adc, kpa)

    def _check_pressure(self, adc) -> None:
        """The pressure inputs' plausibility (the controllers never see pressure): a fault vents the finger now
        (a duty write) and latches it until `reset`."""
        now = time.monotonic()
        for i, (w, a) in enumerate(zip(self.pwatch, adc)):
            why = w.step(now, a, self._applied_pct[i])
            if why and self.duties.fault(i + 1, why):
                self.node.count("sensor_faults")
                self.sensor_fault_reason = f"finger {i + 1}: {why}"[:1024]
                log.warning("finger %d: %s: vented, latched until reset", i + 1, why)
                self._dirty = True
                self._write_duties(force=True)

    # ============================================================ status
    def board_status_msg(self) -> BoardStatus:
        c = self.hw.decoder.counters
        bs = self.board_status
        info = self.hw.info
        return BoardStatus(
            t_ns=time.time_ns(), link=self.link, port=self.port,
            firmware=info.firmware, board_kind=info.board_kind, protocol_version=info.protocol_version,
            sensor_rate_hz=info.sensor_rate_hz,
            frames_good=c.frames_good, frames_bad=c.frames_bad, bytes_dropped=c.bytes_dropped,
            seq_gaps=self.unwrap.gaps, reconnects=self.reconnects, stale_vents=self.duties.stale_vents,
            board_watchdog_trips=bs.watchdog_trips if bs else 0,
            board_watchdog_vented=bs.watchdog_vented if bs else False,
            board_rx_bad=bs.rx_bad if bs else 0,
            bus_bad_msgs=self.node.counters.get("bad_msgs", 0),
            duty_pct=[float(x) for x in self._applied_pct],
            board_duty_pct=[d / 100.0 for d in bs.duty] if bs and len(bs.duty) == self.n else [0.0] * self.n,
            last_error=self.last_error,
            board_trip=list(bs.trip) if bs and len(bs.trip) == self.n else [0] * self.n,
            held=[int(h) for h in self.duties.held],
            duty_rejected=self.duties.held_refused,
            writer_rejected=self.gate.total_rejected,
            sensor_fault=[int(bool(f)) for f in self.duties.faulted],
            sensor_fault_reason=self.sensor_fault_reason,
        )

    def _change_key(self, m: BoardStatus):
        return (m.link, m.firmware, m.board_kind, m.sensor_rate_hz, m.frames_bad, m.seq_gaps, m.reconnects,
                m.stale_vents, m.board_watchdog_trips, m.board_watchdog_vented, m.bus_bad_msgs, m.last_error,
                tuple(m.duty_pct), tuple(m.board_trip), tuple(m.held), tuple(m.sensor_fault))

    def publish_status(self, now: float) -> None:
        period = 1.0 / self.cfg.rates.status_hz
        # the periodic clock is separate from the on-change one, or changes would starve it
        due = now - self._last_periodic >= period
        if due:
            self._last_periodic = now
        if not due and now - self._last_status_pub < ON_CHANGE_MIN_S:
            return
        m = self.board_status_msg()
        key = self._change_key(m)
        if not due and not self._dirty and key == self._last_change_key:
            return
        self._dirty = False
        self._last_change_key = key
        self._last_status_pub = now
        try:
            self.pub_status.put(m)
        except Exception as e:
            self.node.rlog(logging.WARNING, "status", f"board status publish failed: {e}")
        if due or self._writers_changed:
            self._writers_changed = False
            self._service_status(now)

    def _service_status(self, now: float) -> None:
        t0, n0 = self._rate_mark
        self._rate_mark = (now, self.sensor_frames)
        c = self.hw.decoder.counters
        with self.node._lock:
            self.node.counters.update(
                sensor_frames=self.sensor_frames, frames_good=c.frames_good, frames_bad=c.frames_bad,
                bytes_dropped=c.bytes_dropped, seq_gaps=self.unwrap.gaps, seq_resets=self.unwrap.resets,
                reconnects=self.reconnects, connect_failures=self.connect_failures,
                stale_vents=self.duties.stale_vents, duty_clamped=self.duties.clamped,
                duty_held_refused=self.duties.held_refused,
                **{f"writer_rejected_{k}": v for k, v in self.gate.rejected.items()},
                adc_out_of_range=self.adc_out_of_range, duty_frames_written=self.hw.frames_written,
                **{f"bad_{k}": v for k, v in dict(c.by_kind).items()})
        info = self.node.info
        info.update({f"held_{i}": r for i, r in enumerate(self.duties.held_reason, 1)})
        info.update({f"writer_{i}": o or "" for i, o in enumerate(self.gate.owners, 1)})
        info.update(port=self.port, link=self.link, last_error=self.last_error, board_kind=self.hw.info.board_kind,
                    firmware=self.hw.info.firmware,
                    sensor_hz_measured=round((self.sensor_frames - n0) / max(1e-6, now - t0), 1))
        if self.gc_watch is not None:
            info.update(self.gc_watch.info())
        for name, st in (("lat_sensor_to_write", self.lat_sensor), ("lat_pub_to_write", self.lat_pub)):
            for k, v in st.percentiles().items():
                info[f"{name}_{k}"] = v
        self.node.publish_status(force=True)

    # ============================================================ main loop
    def run(self) -> int:
        log.info("board-io for hand %s on %s (sensor %d Hz, stale %g ms, keep-alive %g ms)", self.cfg.hand.id,
                 self.port, self.cfg.rates.sensor_hz, self.cfg.limits.duty_stale_ms, self.cfg.serial.keepalive_ms)
        self.io_thread.start()
        self.gc_watch = realtime.after_startup(self.cfg.realtime)
        try:
            while not self.stop:
                if not self.io_thread.is_alive():
                    raise RuntimeError("serial reader thread died")  # vent in finally; the launcher restarts us
                self._write_duties()  # stale rule + keep-alive
                self.publish_status(time.monotonic())
                now_ns = time.monotonic_ns()
                wake = [self._last_write_ns + self.keepalive_ns] if self.link == "up" else []
                nxt = self.duties.next_stale_ns()
                if nxt is not None:
                    wake.append(nxt + 1_000_000)
                sleep = MAX_SLEEP_S if not wake else min(MAX_SLEEP_S, max(0.0, (min(wake) - now_ns) / 1e9))
                self.stop.wait(sleep)
        finally:
            self.shutdown()
        return 0

    def shutdown(self) -> None:
        with self._dlock:
            self._closing = True
        self.writers.close()
        for sub in (self.sub_duty, *self.sub_cmds):
            try:
                sub.undeclare()
            except Exception:
                pass
        self.stop.set()
        self.duties.vent_all()
        try:
            self._vent_board()
        finally:
            self.io_thread.join(timeout=2.0)
            self._vent_board(times=1)
            self.hw.close()
            self._set_link("down", "stopped")
            try:
                self.pub_status.put(self.board_status_msg())
            except Exception:
                pass
            self.node.close()
            for lg in (self.lat_log, self.sens_log):
                if lg is not None:
                    lg.close()
            log.info("stopped: valves vented")


def main(args) -> int:
    from softhand.cli import hand_config

    cfg = hand_config(args)
    rt = realtime.apply_scheduling(cfg.realtime)  # before the session: Zenoh's threads inherit it
    svc = BoardIo(cfg, args.endpoint, args.port, args.zenoh_config)
    svc.node.info.update(rt)
    return svc.run()
