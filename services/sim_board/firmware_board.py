"""sim-board's firmware board layer: the real FCB firmware in simavr, the simulator's physics on its pins.

`softhand run sim-board --board firmware` runs this instead of the Python protocol
emulation in main.py (docs/decisions/0019-firmware-in-the-loop.md). The firmware ELF
(deploy/firmware, `-DSIMAVR` build) runs in `fcb-harness` on a simulated ATmega2560,
throttled to the wall clock; its UART0 pseudo-terminal is linked as the hand's
`board.pty`, so board-io opens it as it would /dev/ttyACM0. The harness and this
process exchange one record per physics tick over a SOCK_SEQPACKET socket pair:
harness -> here each valve pin's time high in the tick (the realistic plant's coils) and
over the last PWM period (the ideal plant's duty), here -> harness the sensor voltages
for the ADC channels of the hand config's channel map. The physics
(physics.Hand, the same as the Python board's) steps once per tick, so simulated
time is one clock for the MCU and the hand; the harness runs at most `window`
ticks ahead of the physics and waits when it is late.

The Python side does no protocol work at all: framing, rates, watchdog and PWM are
the firmware's.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import select
import shutil
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

from softhand.config import DEPLOY_DIR, ConfigError, HandConfig
from softhand.contract import SimTruth
from softhand.topics import TOPICS

from .inputs import SimInputs
from .physics import Hand
from .pty import publish_link
from .scene import Scene

log = logging.getLogger("sim-board")

FW_DIR = DEPLOY_DIR / "firmware"
HARNESS = FW_DIR / "build" / "fcb-harness"
ELF = FW_DIR / "build" / "softhand-fcb-simavr.elf"

TICK = struct.Struct("<II3H3H3BB")  # tick, sim_us, period duty 0.01 % x3, tick high 0.01 % x3, level x3, resets
ADC = struct.Struct("<I16H")  # tick answered, millivolts ADC0..15
VREF_MV = 5000  # the firmware's ADC reference: AVcc
WINDOW_TICKS = 10
# sensor voltages are recomputed every 4 ticks (4 ms): each 60 Hz frame gets fresh noise, and the
# tick loop costs a third of what it would (the realistic plant's sensor model is ~as dear as its step)
ADC_EVERY_TICKS = 4  # the MCU may run 10 ms of simulated time ahead of the physics

# Arduino Mega 2560 digital pin -> (port, bit): the pins a valve MOSFET can sit on
MEGA_PINS = {2: ("E", 4), 3: ("E", 5), 4: ("G", 5), 5: ("E", 3), 6: ("H", 3), 7: ("H", 4), 8: ("H", 5),
             9: ("H", 6), 10: ("B", 4), 11: ("B", 5), 12: ("B", 6), 13: ("B", 7)}


def missing_toolchain() -> str | None:
    """Why the firmware mode cannot run here (None: it can)."""
    if HARNESS.exists() and ELF.exists():
        return None
    for tool in ("make", "avr-gcc", "cc"):
        if shutil.which(tool) is None:
            return f"{tool} not found (run deploy/firmware/install-deps.sh)"
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        return "simavr headers not installed (run deploy/firmware/install-deps.sh)"
    return None


def build() -> None:
    """`make -C deploy/firmware sim` (a no-op when up to date; about 2 s from scratch)."""
    why = missing_toolchain()
    if why:
        raise ConfigError("--board", "board", "firmware", f"an AVR toolchain and simavr: {why}")
    r = subprocess.run(["make", "-C", str(FW_DIR), "sim"], capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        raise RuntimeError(f"firmware build failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")


def counts_to_mv(counts: int, adc_max: int, vref_mv: int = 5000) -> int:
    """The voltage in the middle of ADC count `counts`: what the pin must carry for the
    MCU's ADC to read the physics' counts (simavr converts floor(mV * 1023 / Vref);
    the middle of the bin is robust to either 1023 or the datasheet's 1024)."""
    if counts <= 0:
        return 0
    if counts >= adc_max:
        return vref_mv
    return int(round((counts + 0.5) * vref_mv / adc_max))


def valve_pins_arg(cfg: HandConfig) -> str:
    pins = []
    for i in sorted(cfg.fingers):
        pin = cfg.fingers[i].valve_pin
        if pin not in MEGA_PINS:
            raise ConfigError("hand", f"fingers.{i}.valve_pin", pin, f"a Mega PWM-capable pin {sorted(MEGA_PINS)}")
        port, bit = MEGA_PINS[pin]
        pins.append(f"{port}{bit}")
    return ",".join(pins)


def _pdeathsig() -> None:
    """In the harness child: die with sim-board (Linux prctl PR_SET_PDEATHSIG)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)
    except OSError:
        pass


class FirmwareBoard:
    """The firmware in simavr + the physics on its pins. Same bus surface as main.SimBoard."""

    def __init__(self, cfg: HandConfig, scene: Scene, seed: int, link: Path, node=None,
                 window_ticks: int = WINDOW_TICKS, throttle: bool = True):
        self.cfg = cfg
        self.node = node
        self.n = cfg.hand.n_fingers
        tick_us = 1e6 / cfg.sim.physics_hz
        if abs(tick_us - round(tick_us)) > 1e-9 or tick_us < 10:
            raise ConfigError("hand", "sim.physics_hz", cfg.sim.physics_hz, "a rate with a whole number of us per step")
        self.hand = Hand(scene, cfg.fingers, seed=seed, physics_hz=cfg.sim.physics_hz)
        self.inputs = SimInputs(self.hand, node)
        self._ratios = getattr(self.hand, "sensor_ratios", None)  # V_out / V_cc per sensor, fresh noise
        self._next_adc = 0
        self._adc_mv = [0] * 16
        self.link = link
        # ADC channel per (finger, sensor) from the hand config's channel map
        self.chan = [(f.flex_channel, f.fsr_channel, f.pressure_channel) for _, f in sorted(cfg.fingers.items())]
        self.adc_max = [(f.flex.adc_max, f.fsr.adc_max, f.pressure.adc_max) for _, f in sorted(cfg.fingers.items())]
        self._truth_pub = None
        self.c = collections.Counter()
        self.levels = (0,) * self.n
        self.resets = 0
        self.pty_path: str | None = None
        self.events: collections.deque = collections.deque(maxlen=200)
        self.on_line = None  # optional callback(line) for every harness line (tools/bench_firmware_latency.py)
        build()
        here, there = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.sock = here
        argv = [str(HARNESS), str(ELF), "--bridge-fd", str(there.fileno()), "--tick-us", str(int(round(tick_us))),
                "--window-ticks", str(int(window_ticks)), "--valve-pins", valve_pins_arg(cfg)]
        if not throttle:
            argv.append("--unthrottled")
        self.proc = subprocess.Popen(argv, pass_fds=(there.fileno(),), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1, preexec_fn=_pdeathsig)
        there.close()
        self._ready = threading.Event()
        threading.Thread(target=self._read_harness, daemon=True).start()
        if not self._ready.wait(10.0) or self.pty_path is None:
            self.shutdown()
            raise RuntimeError(f"fcb-harness did not come up: {list(self.events)}")
        publish_link(link, self.pty_path)
        self.t0 = time.monotonic()
        self.truth_period = 1.0 / cfg.sim.truth_hz
        self.next_truth = self.t0
        self._rate_mark = (self.t0, 0.0)
        self.rt_factor = math.nan
        if node is not None:
            self._truth_pub = node.publisher(TOPICS.sim_truth)
            node.info.update(pty=self.pty_path, link=str(link), board="firmware", elf=str(ELF))

    # ------------------------------------------------------------ harness output (its own thread)
    def _read_harness(self) -> None:
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.events.append(line)
            if self.on_line is not None:
                self.on_line(line)
            kind = line.split(" ", 1)[0]
            if kind == "PTY":
                self.pty_path = line.split()[1]
            elif kind == "READY":
                self._ready.set()
            elif kind == "lag":  # the harness dropped > 200 ms of debt: not real time for a while
                self.c["lag_events"] += 1
                self.c["lag_dropped_ms"] += int(line.split()[2]) // 1000
            elif kind == "reset":
                log.warning("firmware: AVR reset (%s)", line)
            elif kind in ("crashed", "bridge", "error"):
                log.error("fcb-harness: %s", line)
            # `duty F PCT SIM_US` lines: the pins are in sim/truth; not logged
        self._ready.set()

    def command(self, line: str) -> None:
        """A harness stdin command (`trace 1`, `duty?`, `ping`; see harness/fcb_harness.c)."""
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    # ------------------------------------------------------------ the tick exchange
    def adc_mv(self) -> list[int]:
        """The physics' sensor voltages now, as millivolts on the mapped ADC channels: the
        firmware's ADC does the conversion (ratiometric, V_ref = AVcc = 5 V)."""
        mv = [0] * 16
        if self._ratios is not None:
            for chans, vals in zip(self.chan, zip(*self._ratios())):
                for ch, r in zip(chans, vals):
                    mv[ch] = min(max(int(r * VREF_MV + 0.5), 0), VREF_MV)
        else:  # a physics without voltages: the middle of its count
            for chans, amax, vals in zip(self.chan, self.adc_max, zip(*self.hand.sensor_adc())):
                for ch, m, v in zip(chans, amax, vals):
                    mv[ch] = counts_to_mv(v, m)
        return mv

    def on_tick(self, rec: bytes) -> None:
        tick, _sim_us, d1, d2, d3, h1, h2, h3, l1, l2, l3, resets = TICK.unpack(rec)
        hand = self.hand
        hand.set_duty((d1 / 100.0, d2 / 100.0, d3 / 100.0))  # the pins' duty over the last PWM period
        if hand.real:  # the plant switches its valves itself: the coils follow the pins, tick by tick
            hand.step(coil_on=(h1 / 10000.0, h2 / 10000.0, h3 / 10000.0))
        else:  # the ideal plant's averaged valve takes the duty
            hand.step()
        self.levels = (l1, l2, l3)
        if resets != self.resets & 0xFF:
            self.resets += (resets - self.resets) & 0xFF
        if (hand.steps - tick) & 0xFFFFFFFF:
            self.c["tick_mismatch"] += 1  # cannot happen with SEQPACKET; counted, not hidden
        if hand.steps >= self._next_adc:  # fresh voltages (and noise) every ADC_EVERY_TICKS ticks
            self._next_adc = hand.steps + ADC_EVERY_TICKS
            self._adc_mv = self.adc_mv()
        self.sock.send(ADC.pack(tick & 0xFFFFFFFF, *self._adc_mv))
        self.c["ticks"] += 1

    def poll(self, max_wait_s: float = 0.05) -> None:
        """Serve every tick record there is (the harness waits on us), then the bus side."""
        r, _, _ = select.select([self.sock], [], [], max_wait_s)
        if r:
            for _ in range(200):  # bounded: truth and status still go out in a burst
                try:
                    rec = self.sock.recv(64, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                if not rec:
                    raise RuntimeError(f"fcb-harness closed the bridge: {list(self.events)[-5:]}")
                if len(rec) != TICK.size:
                    self.c["bad_tick_records"] += 1
                    continue
                self.on_tick(rec)
                self.inputs.apply()
        self.inputs.apply()
        if self.proc.poll() is not None:
            raise RuntimeError(f"fcb-harness exited with {self.proc.returncode}: {list(self.events)[-5:]}")
        now = time.monotonic()
        if self._truth_pub is not None and now >= self.next_truth:
            self.publish_truth()
            self.next_truth += self.truth_period
            if now - self.next_truth > self.truth_period:
                self.next_truth = now + self.truth_period
        if self.node is not None and self.node.status_due(now):
            self.update_status(now)
            self.node.publish_status()

    def publish_truth(self) -> None:
        tr = SimTruth(t_ns=time.time_ns(), **self.hand.truth(), valve_pin=list(self.levels))
        try:
            self._truth_pub.put(tr)
        except Exception as e:  # best effort, as the Python board
            self.c["truth_errors"] += 1
            if self.node is not None:
                self.node.rlog(logging.WARNING, "truth", f"sim/truth publish failed: {e}")

    def update_status(self, now: float) -> None:
        t_prev, sim_prev = self._rate_mark
        if now - t_prev >= 0.5:
            self.rt_factor = (self.hand.t - sim_prev) / (now - t_prev)
            self._rate_mark = (now, self.hand.t)
        node = self.node
        node.state = "running"
        for k, v in self.c.items():
            node.counters[k] = v
        node.counters.update(physics_steps=self.hand.steps, avr_resets=self.resets)
        node.info.update(sim_time_s=round(self.hand.t, 3), pins=list(self.levels),
                         realtime_factor=None if math.isnan(self.rt_factor) else round(self.rt_factor, 3),
                         lag_ms=round((now - self.t0 - self.hand.t) * 1000, 1),
                         object=self.hand.kind, scene_id=self.hand.scene_id)

    def shutdown(self) -> None:
        """Stop the MCU (power off: the pins go low, the valves vent), publish the last truth, unlink."""
        try:
            if self.proc.poll() is None:
                try:
                    self.proc.stdin.write("quit\n")
                    self.proc.stdin.flush()
                except OSError:
                    pass
                t_end = time.monotonic() + 2.0
                while self.proc.poll() is None and time.monotonic() < t_end:
                    try:  # keep answering: the harness may be blocked on the bridge
                        while True:
                            rec = self.sock.recv(64, socket.MSG_DONTWAIT)
                            if len(rec) == TICK.size:
                                self.on_tick(rec)
                    except (BlockingIOError, InterruptedError, OSError):
                        pass
                    time.sleep(0.005)
                if self.proc.poll() is None:
                    self.proc.kill()
                self.proc.wait(5)
        finally:
            self.sock.close()
            self.hand.set_duty((0.0,) * self.n)
            if self._truth_pub is not None:
                self.publish_truth()
            try:
                if os.readlink(self.link) == self.pty_path:
                    self.link.unlink()
            except OSError:
                pass
