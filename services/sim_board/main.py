"""sim-board: the simulated hand behind a pseudo-terminal, speaking serial protocol v2.

Creates a pty (raw mode), links its slave to `softhand.config.sim_pty_link`,
and behaves on the master side like the FCB firmware (docs/serial-protocol.md):
HELLO on start, on HELLO_REQ and on CONFIG; SENSORS at the configured rate;
STATUS at 1 Hz and on flag change; vents every valve when no valid DUTY frame
came for limits.board_watchdog_ms, and keeps the board's own limits (limits.py:
duty cap, on-time and over-pressure trips latched until CLEAR). The physics (physics.py) runs in fixed 1 kHz
substeps that follow the wall clock (catch-up after a stall is capped and
counted). On the bus it publishes sim/truth and takes sim/scene and sim/action.

One thread does everything time-critical (select on the pty, physics, frames);
Zenoh callbacks only decode and queue.
"""

from __future__ import annotations

import collections
import errno
import logging
import math
import os
import select
import time
from pathlib import Path

from softhand import protocol as P
from softhand import sensors
from softhand.bus import Node
from softhand.config import HandConfig, sim_pty_link
from softhand.contract import SimTruth
from softhand.topics import TOPICS

from . import limits as board_limits
from .inputs import SimInputs
from .physics import Hand
from .pty import Pty
from .scene import DEFAULT_PROFILE, Scene, load_scene

log = logging.getLogger("sim-board")

FIRMWARE = "sim-1.0"
STATUS_PERIOD_S = 1.0
MAX_WAIT_S = 0.05
# after a stall, send the SENSORS frames of at most the last 100 ms in a burst, as a real
# board's frames would wait in the host's serial buffer (100 frames at 1 kHz: 3 KB, inside
# the pty's 4 KB); older ones are counted as sensor_skips
BURST_S = 0.1


PWM_STEPS = 256  # the firmware's software PWM: 256 ticks of 130 us a period (deploy/firmware/README.md)


def pwm_applied(duty: int) -> int:
    """The duty (0.01 %) the firmware's valve pin applies for a DUTY value: s = round(duty * 256 / 10000)
    ticks high of 256, reported back as round(s * 10000 / 256) (deploy/firmware/src/hw.c pwm_set)."""
    s = (duty * PWM_STEPS + 5000) // 10000
    return (s * 10000 + PWM_STEPS // 2) // PWM_STEPS


class SimBoard:
    """The board: protocol state machine + physics clock. `node` may be None (no bus)."""

    def __init__(self, cfg: HandConfig, scene: Scene, seed: int, link: Path, node: Node | None = None):
        self.cfg = cfg
        self.node = node
        self.n = cfg.hand.n_fingers
        self.hand = Hand(scene, cfg.fingers, seed=seed, physics_hz=cfg.sim.physics_hz)
        self.inputs = SimInputs(self.hand, node)
        self.hz = cfg.sim.physics_hz
        self.catchup_steps = max(1, int(scene.sim.catchup_max_ms / 1000.0 * self.hz))
        self.watchdog_s = cfg.limits.board_watchdog_ms / 1000.0
        self.pty = Pty(link)
        self.decoder = P.FrameDecoder(self.n)
        self.tx_seq = 0
        self.sensor_rate = int(cfg.rates.sensor_hz)
        self.flags = P.FLAG_WATCHDOG_VENTED  # boot: vented, no host has driven the valves yet
        self.flags_sent = -1
        self.watchdog_trips = 0
        self.applied = [0] * self.n  # 0.01 % units
        self.board_limits = P.BoardLimits.from_config(cfg.limits)
        self.limiter = board_limits.BoardLimiter(self.board_limits, self.n)
        self._limit_every = max(1, int(round(board_limits.TICK_S * self.hz)))
        self._next_limit_step = self._limit_every
        self.c = collections.Counter()  # tx_frames, tx_dropped, stalls, steps_skipped, ...
        self.t0 = time.monotonic()
        self.skipped_s = 0.0
        now = self.t0
        self.last_duty = now
        self.set_rate(self.sensor_rate)
        self.next_status = now
        self.truth_period = 1.0 / cfg.sim.truth_hz
        self.next_truth = now
        self._truth_pub = None
        if node is not None:
            self._truth_pub = node.publisher(TOPICS.sim_truth)
            node.info.update(pty=self.pty.path, link=str(link), firmware=FIRMWARE)
        self.send_hello()

    # ------------------------------------------------------------ serial output
    def send(self, msg) -> None:
        frame = P.encode_frame(msg, self.tx_seq)
        self.tx_seq = (self.tx_seq + 1) & 0xFFFF  # counted even when dropped: the host sees the gap
        try:
            n = os.write(self.pty.master, frame)
            if n != len(frame):
                self.c["tx_partial"] += 1
            self.c["tx_frames"] += 1
        except BlockingIOError:
            self.c["tx_dropped"] += 1  # nobody reads the slave: never block the physics
        except OSError as e:
            if e.errno not in (errno.EIO, errno.EAGAIN):
                raise
            self.c["tx_dropped"] += 1

    def board_us(self) -> int:
        """The board clock is the simulated clock (it never stalls, unlike this process)."""
        return int(self.hand.t * 1e6) & 0xFFFFFFFF

    def send_status(self, now: float) -> None:
        d = self.decoder.counters
        self.send(P.Status(self.board_us(), self.flags, self.watchdog_trips, d.frames_good, d.frames_bad,
                           tuple(self.applied), tuple(self.limiter.trip)))
        self.flags_sent = self.flags
        self.next_status = now + STATUS_PERIOD_S

    def set_rate(self, hz: int) -> None:
        self.sensor_rate = hz
        self._sensor_base = self.hand.t
        self._sensor_k = 1
        self.next_sensor_t = self._sensor_base + 1.0 / hz

    def _sensors_due(self, burst_from: float) -> None:
        """Emit every SENSORS frame due by now (sim time); during a catch-up only the last few."""
        hand = self.hand
        while hand.t >= self.next_sensor_t - 1e-9:
            if self.next_sensor_t >= burst_from:
                flex, fsr, press = hand.sensor_adc()
                self.send(P.Sensors(int(self.next_sensor_t * 1e6) & 0xFFFFFFFF, flex, fsr, press))
            else:
                self.c["sensor_skips"] += 1
            self._sensor_k += 1
            self.next_sensor_t = self._sensor_base + self._sensor_k / self.sensor_rate

    def send_hello(self) -> None:
        self.send(P.Hello(P.PROTOCOL_VERSION, self.n, self.sensor_rate, P.BOARD_SIM, FIRMWARE, self.board_limits))

    # ------------------------------------------------------------ physics clock
    def advance_to(self, t: float) -> None:
        """Run fixed substeps until sim time reaches wall time t (capped catch-up), emitting
        the SENSORS frames that fall due on the way at their own (simulated) times."""
        target = int((t - self.t0 - self.skipped_s) * self.hz + 1e-6)
        n = target - self.hand.steps
        if n <= 0:
            return
        if n > self.catchup_steps:
            self.c["stalls"] += 1
            self.c["steps_skipped"] += n - self.catchup_steps
            self.skipped_s += (n - self.catchup_steps) / self.hz
            n = self.catchup_steps
        hand = self.hand
        dt = hand.dt
        # frames due more than BURST_S before the end of this catch-up are skipped, not burst
        burst_from = hand.t + n * dt - BURST_S
        step = hand.step
        for _ in range(n):
            step()
            if hand.steps >= self._next_limit_step:
                self._check_limits()
            if hand.t >= self.next_sensor_t - 1e-9:
                self._sensors_due(burst_from)

    def _check_limits(self) -> None:
        """The firmware's 10 ms limit check (limits.py), on the board's own noise-free pressure reading."""
        self._next_limit_step += self._limit_every
        w = self.hand.wiring  # a broken pressure sensor reads broken here too (sim/action sensor-fault)
        tripped = self.limiter.tick(
            [sensors.adc_from_ratio(w.ratio(i, "pressure", f.press_c.a_per_kpa * f.board_pressure_kpa() + f.press_c.b),
                                    f.press_c.adc_max) for i, f in enumerate(self.hand.fingers, 1)], self.applied)
        if tripped:
            duty = list(self.applied)
            for i in tripped:
                duty[i] = 0
                log.warning("finger %d: limit trip %s: vented, latched until CLEAR", i + 1,
                            P.trip_reasons(self.limiter.trip[i]))
            self._set_applied(tuple(duty))
        self._set_trip_flag()

    def _set_trip_flag(self) -> None:
        if self.limiter.any_tripped:
            self.flags |= P.FLAG_TRIPPED
        else:
            self.flags &= ~P.FLAG_TRIPPED

    def _set_applied(self, duty: tuple[int, ...]) -> None:
        self.applied = [pwm_applied(d) for d in duty]  # what the firmware's valve pin can apply
        self.hand.set_duty([d / 100.0 for d in self.applied])
        if any(duty):
            self.flags |= P.FLAG_ACTIVE
        else:
            self.flags &= ~P.FLAG_ACTIVE

    def vent(self) -> None:
        self._set_applied((0,) * self.n)

    # ------------------------------------------------------------ serial input
    def handle(self, msg, now: float) -> None:
        if isinstance(msg, P.Duty):
            self.advance_to(now)
            self._set_applied(self.limiter.request(msg.duty))
            self.last_duty = now
            self.flags &= ~P.FLAG_WATCHDOG_VENTED
        elif isinstance(msg, P.Config):
            self.advance_to(now)
            self.set_rate(msg.sensor_rate_hz)
            self.send_hello()
        elif isinstance(msg, P.HelloReq):
            self.send_hello()
        elif isinstance(msg, P.Clear):
            self.limiter.clear(msg.mask)
            self._set_trip_flag()
            log.info("CLEAR 0x%02x: trips now %s", msg.mask, self.limiter.trip)
        # frames a board never receives (SENSORS, STATUS, HELLO) are valid but ignored, as in the firmware

    def read_serial(self) -> None:
        try:
            data = os.read(self.pty.master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            if e.errno == errno.EIO:
                return
            raise
        now = time.monotonic()
        self.c["rx_bytes"] += len(data)
        for _seq, msg in self.decoder.feed(data):
            self.handle(msg, now)

    # ------------------------------------------------------------ main loop
    def poll(self, max_wait_s: float = MAX_WAIT_S) -> None:
        """One pass: wait for input or the next deadline, then do whatever is due."""
        now = time.monotonic()
        wd = self.last_duty + self.watchdog_s if not self.flags & P.FLAG_WATCHDOG_VENTED else now + max_wait_s
        # wall time of the physics step that emits the next frame
        next_sensor = self.t0 + self.skipped_s + math.ceil(self.next_sensor_t * self.hz - 1e-6) / self.hz
        due = min(next_sensor, self.next_status, self.next_truth if self._truth_pub else now + max_wait_s, wd)
        timeout = min(max(due - now, 0.0), max_wait_s)
        r, _, _ = select.select([self.pty.master], [], [], timeout)
        if r:
            self.read_serial()
        if self.inputs:
            self.advance_to(time.monotonic())
            self.inputs.apply()
        now = time.monotonic()
        if not self.flags & P.FLAG_WATCHDOG_VENTED and now - self.last_duty >= self.watchdog_s:
            self.advance_to(self.last_duty + self.watchdog_s)  # vent at the exact deadline
            self.vent()
            self.limiter.watchdog_vent()  # each finger stays vented until a DUTY of 0 re-arms it
            self.flags |= P.FLAG_WATCHDOG_VENTED
            self.watchdog_trips = (self.watchdog_trips + 1) & 0xFFFF
            log.info("watchdog: no DUTY for %.0f ms: valves vented", self.watchdog_s * 1000)
        self.advance_to(now)
        if self.flags != self.flags_sent or now >= self.next_status:
            self.send_status(now)
        if self._truth_pub is not None and now >= self.next_truth:
            self.publish_truth()
            self.next_truth += self.truth_period
            if now - self.next_truth > self.truth_period:
                self.next_truth = now + self.truth_period
        if self.node is not None and self.node.status_due(now):
            self.update_status()
            self.node.publish_status()

    def publish_truth(self) -> None:
        tr = SimTruth(t_ns=time.time_ns(), **self.hand.truth())
        try:
            self._truth_pub.put(tr)
        except Exception as e:  # the bus is best effort; the serial side must go on
            self.c["truth_errors"] += 1
            if self.node is not None:
                self.node.rlog(logging.WARNING, "truth", f"sim/truth publish failed: {e}")

    def update_status(self) -> None:
        d = self.decoder.counters
        node = self.node
        node.state = "running"
        for k, v in self.c.items():
            node.counters[k] = v
        node.counters.update(rx_good=d.frames_good, rx_bad=d.frames_bad, rx_bytes_dropped=d.bytes_dropped,
                             watchdog_trips=self.watchdog_trips, physics_steps=self.hand.steps,
                             limit_trips=self.limiter.trips)
        node.info.update(trip=[P.trip_reasons(t) for t in self.limiter.trip])
        node.info.update(sensor_rate_hz=self.sensor_rate, sim_time_s=round(self.hand.t, 3),
                         lag_ms=round((time.monotonic() - self.t0 - self.skipped_s - self.hand.t) * 1000, 2),
                         object=self.hand.kind, scene_id=self.hand.scene_id)

    def shutdown(self) -> None:
        """Vent, tell the host, publish the final truth, remove the link."""
        now = time.monotonic()
        try:
            self.advance_to(now)
            self.vent()
            self.flags |= P.FLAG_WATCHDOG_VENTED
            self.send_status(now)
            if self._truth_pub is not None:
                self.publish_truth()
            time.sleep(0.1)  # closing the master hangs up the slave and drops unread input: let the host read it
        finally:
            self.pty.close()


def main(args) -> int:
    from softhand.cli import hand_config

    cfg = hand_config(args)
    seed = args.seed
    seed = cfg.sim.seed if seed is None else int(seed)
    scene_file = args.scene or cfg.resolve(cfg.sim.scene)
    profile = args.sim_profile or DEFAULT_PROFILE
    scene = load_scene(scene_file, profile)  # ConfigError: the CLI prints it and exits 2
    link = sim_pty_link(cfg.hand.id, args.endpoint)
    kind = args.board
    node = Node("sim-board", cfg.hand.id, args.endpoint, args.zenoh_config)
    board = None
    try:
        if kind == "firmware":  # the real firmware in simavr, the same physics on its pins
            from .firmware_board import FirmwareBoard

            board = FirmwareBoard(cfg, scene, seed, link, node)
            log.info("pty %s -> %s (firmware in simavr); seed %d, scene %s (profile %s), physics %.0f Hz",
                     link, board.pty_path, seed, scene_file, profile, cfg.sim.physics_hz)
        else:
            board = SimBoard(cfg, scene, seed, link, node)
            log.info("pty %s -> %s; seed %d, scene %s (profile %s), physics %.0f Hz, sensors %d Hz",
                     link, board.pty.path, seed, scene_file, profile, board.hz, board.sensor_rate)
        node.info.update(seed=seed, scene=str(scene_file), board=kind, sim_profile=profile,
                         **{f"finger{i}_length_mm": float(f.length_mm) for i, f in scene.fingers.items()})
        while not node.stop:
            board.poll()
        log.info("stopping (signal %s): venting", node.stop.signum)
    finally:
        if board is not None:
            board.shutdown()
        node.close()
    return 0
