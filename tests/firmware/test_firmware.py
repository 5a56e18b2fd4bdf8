"""Firmware-in-the-loop tests: deploy/firmware on simavr via fcb-harness.

Build: make -C deploy/firmware all sim (done by the fw_build fixture).
Run:   PYTHONPATH=shared pytest tests/firmware -v
"""

from __future__ import annotations

import itertools
import random
import statistics
import subprocess
import time

import pytest
from fcb_sim import FCB_ELF, FW_DIR, PWM_PERIOD_S, PWM_STEP_PCT, SIM_ELF, Harness, missing_tools

from softhand import protocol as p

_missing = missing_tools()
pytestmark = [
    pytest.mark.firmware,
    pytest.mark.skipif(_missing is not None, reason=_missing or ""),
]


def _adc_counts(mv: int, vref: int = 5000) -> int:
    return min(1023, mv * 1024 // vref)


def _parse(lines, kind):
    out = []
    for _, s in lines:
        parts = s.split()
        if parts and parts[0] == kind:
            out.append(parts[1:])
    return out


@pytest.mark.timeout(300)
def test_build_and_size(fw_build):
    for elf in (FCB_ELF, SIM_ELF):
        assert elf.exists()
    assert FCB_ELF.with_suffix(".hex").exists()
    r = subprocess.run(
        ["avr-size", "-A", str(FCB_ELF)], capture_output=True, text=True, check=True
    )
    sec = {}
    for line in r.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sec[parts[0]] = int(parts[1])
    flash = sec.get(".text", 0) + sec.get(".data", 0)
    ram = sec.get(".data", 0) + sec.get(".bss", 0)
    print(
        f"\nFCB firmware: flash {flash} B of 253952 (256 KiB less 8 KiB bootloader), RAM {ram} B of 8192 static"
    )
    assert flash < 253952
    assert ram < 4096  # leaves at least half the SRAM for the stack


@pytest.mark.timeout(60)
def test_hello_on_request(harness):
    start = len(harness.frames)
    harness.send(p.HelloReq())
    hello = harness.wait_frame(lambda m: isinstance(m, p.Hello), timeout=3, start=start)
    assert hello is not None, "no HELLO in answer to HELLO_REQ"
    assert hello.protocol_version == p.PROTOCOL_VERSION == 2
    assert hello.n_fingers == 3
    # the board's own limits (limits.h) = the shipped hand configs (deploy/hands/*.toml)
    assert hello.limits == p.SHIPPED_LIMITS
    assert hello.board_kind == p.BOARD_FCB_SIMAVR
    assert hello.sensor_rate_hz == 60
    assert hello.firmware.startswith("fcb-")


@pytest.mark.timeout(60)
def test_status_at_boot_and_1hz(harness):
    st1 = harness.status(timeout=5.0)  # 1 Hz of board time: a loaded host slows simavr down
    st2 = harness.status(timeout=5.0)
    assert st1 is not None and st2 is not None
    # boot state: vented (no host has driven the valves), no trip counted
    assert st1.flags & p.FLAG_WATCHDOG_VENTED
    assert not st1.flags & p.FLAG_ACTIVE
    assert st1.watchdog_trips == 0
    assert st1.duty == (0, 0, 0)
    dt = (st2.board_us - st1.board_us) & 0xFFFFFFFF
    assert 0.95e6 <= dt <= 1.05e6


@pytest.mark.timeout(60)
def test_adc_injection_reaches_sensors(harness):
    # A0..A8 = flex 1..3, FSR 1..3, pressure 1..3; distinct values per channel
    mv = [2500, 100, 1000, 1500, 2000, 3000, 3500, 4000, 4900]
    for ch, v in enumerate(mv):
        harness.cmd(f"adc {ch} {v}")
    want = [_adc_counts(v) for v in mv]

    def matches(m):
        if not isinstance(m, p.Sensors):
            return False
        got = list(m.flex_adc) + list(m.fsr_adc) + list(m.pressure_adc)
        return all(abs(g - w) <= 1 for g, w in zip(got, want))

    s = harness.wait_frame(matches, timeout=3)
    assert s is not None, f"no SENSORS with {want}; last: {harness.frames[-1:]}"
    assert s.flex_adc[0] in (511, 512)  # 2.5 V at AVcc = 5 V
    # and at the default 60 Hz, on the board clock (consecutive frames); the wall rate is the host's
    # (a loaded machine slows simavr down), it only has to show a live stream
    n0 = len(harness.frames)
    t0 = time.monotonic()
    time.sleep(1.0)
    window = harness.frames[n0:]
    sensors = [f for f in window if isinstance(f[2], p.Sensors)]
    rate = len(sensors) / (time.monotonic() - t0)
    periods = [(b[2].board_us - a[2].board_us) & 0xFFFFFFFF for a, b in itertools.pairwise(window)
               if isinstance(a[2], p.Sensors) and isinstance(b[2], p.Sensors) and ((b[1] - a[1]) & 0xFFFF) == 1]
    assert len(periods) >= 10 and rate >= 20, (len(periods), rate)
    assert 1e6 / statistics.median(periods) == pytest.approx(60.0, rel=0.01)


@pytest.mark.timeout(60)
def test_duty_drives_pwm(harness):
    start = len(harness.lines)
    with harness.keepalive((5000, 1234, 10000)):
        d1 = harness.wait_duty(
            1, 50 - PWM_STEP_PCT, 50 + PWM_STEP_PCT, timeout=3, start=start
        )
        d2 = harness.wait_duty(
            2, 12.34 - PWM_STEP_PCT, 12.34 + PWM_STEP_PCT, timeout=3, start=start
        )
        # 100 % asked: the board's MAX_DUTY (85 %) applies, quantised below it (217/256)
        d3 = harness.wait_duty(3, 84.0, 85.0, timeout=3, start=start)
        st = harness.status(timeout=2.5, pred=lambda s: s.duty[0] != 0)
    assert st is not None
    # STATUS reports exactly what the pin applies: 1/256 steps
    assert st.duty == (5000, 1250, 8477)
    assert abs(d3 - 84.77) < 0.1
    assert st.flags & p.FLAG_ACTIVE and not st.flags & p.FLAG_WATCHDOG_VENTED
    assert abs(d1 - st.duty[0] / 100) < 0.1
    assert abs(d2 - st.duty[1] / 100) < 0.1
    assert not st.trip[2] and not st.flags & p.FLAG_TRIPPED  # a clamp is not a trip


@pytest.mark.timeout(60)
def test_watchdog_vents_without_duty(harness):
    harness.trace_on()
    before = harness.status(timeout=2.5)
    assert before is not None
    start_lines = len(harness.lines)
    with harness.keepalive((5000, 0, 0)):
        harness.wait_duty(1, 49, 51, timeout=3, start=start_lines)
        time.sleep(0.3)
    t_stop = time.monotonic()
    tripped = harness.status(
        timeout=1.5, pred=lambda s: s.flags & p.FLAG_WATCHDOG_VENTED
    )
    assert tripped is not None, "no STATUS with the watchdog flag"
    assert time.monotonic() - t_stop < 1.0
    assert tripped.watchdog_trips == before.watchdog_trips + 1
    assert tripped.duty == (0, 0, 0)
    assert not tripped.flags & p.FLAG_ACTIVE
    # let a few PWM periods pass to prove the pin stays off
    time.sleep(5 * PWM_PERIOD_S)
    harness.cmd("ping")
    harness.wait_line(lambda s: s.startswith("pong"), timeout=2, start=start_lines)
    lines = harness.lines[start_lines:]
    rx0 = [int(x[0]) for x in _parse(lines, "rx0")]
    edges = [(int(x[1]), int(x[2])) for x in _parse(lines, "edge") if x[0] == "1"]
    assert rx0 and edges
    t_last_duty = rx0[-1]  # keep-alive stopped: the last frame end is the last DUTY
    last_fall = max(t for lvl, t in edges if lvl == 0)
    last_rise = max(t for lvl, t in edges if lvl == 1)
    assert last_rise < last_fall, "valve switched on again after the vent"
    dt = last_fall - t_last_duty
    print(
        f"\nvent: last DUTY frame end -> pin off for good: {dt / 1000:.2f} ms (sim time)"
    )
    assert dt <= 200_000 + PWM_PERIOD_S * 1e6 + 1000
    # it kept running until (nearly) the 200 ms deadline
    assert last_rise >= t_last_duty + 200_000 - 2 * PWM_PERIOD_S * 1e6
    # the next valid DUTY clears the flag, but the finger stays vented (latched): a host that
    # resumes with its old duty must not re-inflate it; a DUTY of 0 re-arms it
    harness.send(p.Duty((2500, 0, 0)))
    st = harness.status(
        timeout=2.5, pred=lambda s: not s.flags & p.FLAG_WATCHDOG_VENTED
    )
    assert st is not None and st.duty[0] == 0, st
    harness.send(p.Duty((2500, 0, 0)))
    time.sleep(0.1)
    harness.send(p.Duty((0, 0, 0)))
    harness.send(p.Duty((2500, 0, 0)))
    st = harness.status(timeout=2.5, pred=lambda s: s.duty[0] != 0)
    assert st is not None and st.duty[0] == 2500


def _garbage(seed: int) -> tuple[bytes, list[bytes]]:
    """A seeded random byte stream plus hand-made invalid frames."""
    rng = random.Random(seed)
    chunks = []
    for _ in range(20):
        n = rng.randint(1, 120)
        chunks.append(bytes(rng.getrandbits(8) for _ in range(n)))
        if rng.random() < 0.5:
            chunks.append(b"\x00")
    # an overlong run, and one just over the 64-byte limit
    chunks.append(bytes(rng.randint(1, 255) for _ in range(300)) + b"\x00")
    chunks.append(bytes(rng.randint(1, 255) for _ in range(65)) + b"\x00")
    stream = b"\x00" + b"".join(chunks) + b"\x00"

    def frame(typ: int, payload: bytes, seq: int = 1, crc_xor: int = 0) -> bytes:
        import struct

        raw = struct.pack("<BH", typ, seq) + payload
        raw += struct.pack("<H", p.crc16(raw) ^ crc_xor)
        return p.cobs_encode(raw) + b"\x00"

    import struct

    bad = [
        frame(p.T_DUTY, struct.pack("<3H", 10001, 0, 0)),  # duty out of range
        frame(p.T_CONFIG, struct.pack("<H", 0)),  # rate out of range
        frame(p.T_CONFIG, struct.pack("<H", 2001)),
        frame(p.T_DUTY, struct.pack("<3H", 1, 2, 3), crc_xor=0x0100),  # bad CRC
        frame(p.T_DUTY, struct.pack("<2H", 1, 2)),  # wrong length
        frame(0x7F, b""),  # unknown type
        frame(p.T_SENSORS, bytes(22)),  # a board->host type
        p.encode_frame(p.Duty((1, 2, 3)), 9)[:-4] + b"\x00",  # truncated
        b"\x05\x01\x00",  # malformed COBS (block runs past the end)
    ]
    return stream, bad


@pytest.mark.timeout(90)
def test_garbage_does_not_wedge(harness):
    before = harness.status(timeout=2.5)
    assert before is not None
    stream, bad = _garbage(seed=0x50F7)
    ref = p.FrameDecoder(3)
    ref.feed(stream)
    assert ref.counters.frames_good == 0
    expected_bad = ref.counters.frames_bad + len(bad)

    rng = random.Random(1)
    i = 0
    while i < len(stream):  # in uneven chunks
        n = rng.randint(1, 200)
        harness.write(stream[i : i + n])
        i += n
        time.sleep(0.002)
    for b in bad:
        harness.write(b)
    harness.write(b"\x00")

    # still answering, and counted every bad frame
    start = len(harness.frames)
    harness.send(p.HelloReq())
    hello = harness.wait_frame(lambda m: isinstance(m, p.Hello), timeout=3, start=start)
    assert hello is not None, "no HELLO after the garbage"
    assert hello.sensor_rate_hz == 60  # the bad CONFIGs changed nothing
    # the re-arm-on-0 rule: nothing in the garbage (an out-of-range DUTY of (10001, 0, 0), a bad-CRC one) armed
    # a finger, so a non-zero DUTY before any valid 0 is still answered with 0
    harness.send(p.Duty((3000, 0, 0)))
    start = len(harness.frames)
    harness.send(p.HelloReq())  # answered in order: once HELLO is back, the DUTY was handled
    assert harness.wait_frame(lambda m: isinstance(m, p.Hello), timeout=3, start=start) is not None
    st = harness.status(timeout=2.5)
    assert st is not None and st.duty[0] == 0, f"a DUTY before any valid 0 was applied after the garbage: {st}"
    with harness.keepalive((3000, 0, 0)):  # DUTY 0 first (arms), then 30 %
        st = harness.status(
            timeout=2.5, pred=lambda s: s.duty[0] == 3000 or s.rx_bad != before.rx_bad
        )
        st = harness.status(timeout=2.5)
    assert st is not None
    assert st.duty[0] == pytest.approx(3000, abs=20)
    got_bad = (st.rx_bad - before.rx_bad) & 0xFFFF
    print(
        f"\ngarbage: {len(stream)} random bytes + {len(bad)} bad frames -> rx_bad +{got_bad} (expected {expected_bad})"
    )
    assert got_bad == expected_bad
    # no reset: the board clock kept running
    assert ((st.board_us - before.board_us) & 0xFFFFFFFF) < 30e6
    assert st.board_us > before.board_us


def _measure_rate(harness, rate: int, seconds: float = 2.0):
    # (the boot HELLO may still be in flight: wait for the one with the new rate). A loaded host can lose
    # the answer in simavr's UART bridge, as it loses SENSORS frames: CONFIG is idempotent, ask again
    for _ in range(3):
        start = len(harness.frames)
        harness.send(p.Config(rate))
        hello = harness.wait_frame(
            lambda m: isinstance(m, p.Hello) and m.sensor_rate_hz == rate,
            timeout=1.5,
            start=start,
        )
        if hello is not None:
            break
    assert hello is not None, "no HELLO in answer to 3 CONFIG frames"
    time.sleep(0.2)
    # count from here: joining mid-stream may cost one bad frame at connect
    bad0 = harness.decoder.counters.frames_bad
    n0 = len(harness.frames)
    t0 = time.monotonic()
    time.sleep(seconds)
    t1 = time.monotonic()
    window = harness.frames[n0:]
    got = [(t, seq, m) for t, seq, m in window if isinstance(m, p.Sensors)]
    assert len(got) > 10
    seqs = [seq for _, seq, _ in window]
    gaps = sum(((b - a) & 0xFFFF) - 1 for a, b in itertools.pairwise(seqs))
    # the board's rate from its own clock, over pairs of frames that are consecutive on the wire:
    # frames lost between simavr and this reader (a host stall) shorten neither side of a pair, so
    # losses cannot bias it (counting frames over the span did: 1843/s for 2000 under heavy load)
    periods = [
        (b[2].board_us - a[2].board_us) & 0xFFFFFFFF
        for a, b in itertools.pairwise(window)
        if isinstance(a[2], p.Sensors) and isinstance(b[2], p.Sensors) and ((b[1] - a[1]) & 0xFFFF) == 1
    ]
    assert len(periods) > 10, f"fewer than 10 consecutive frame pairs ({len(got)} frames, {gaps} lost)"
    board_rate = 1e6 / statistics.fmean(periods)
    wall_rate = len(got) / (t1 - t0)
    return board_rate, wall_rate, gaps, harness.decoder.counters.frames_bad - bad0


@pytest.mark.timeout(90)
@pytest.mark.parametrize("rate", [1000, 2000])
def test_sensor_rate(harness, rate):
    """The firmware's own rate (board time) must hold in every window. Bytes lost between simavr's UART
    bridge and the host (its FIFO overflows when this shared 2-core machine stalls the reader at 2 kHz)
    are a host artefact, not the firmware's: up to 5 windows of 1.5 s, at least one must be lossless."""
    clean = False
    for attempt in range(5):
        board_rate, wall_rate, gaps, bad = _measure_rate(harness, rate, seconds=1.5)
        print(
            f"\nCONFIG {rate} (window {attempt + 1}): {board_rate:.1f} frames/s in board time, "
            f"{wall_rate:.1f} frames/s wall, {gaps} seq gaps, {bad} bad frames at the host"
        )
        assert board_rate == pytest.approx(rate, rel=0.02)
        # simavr is throttled to the wall clock but slows down when this machine is loaded (it does not
        # always catch up): the rate that counts is the board's; the wall rate only has to show it runs
        assert wall_rate >= 0.1 * rate, f"simavr far from real time: {wall_rate:.0f} frames/s wall"
        if gaps == 0 and bad == 0:  # lossless
            clean = True
            break
    assert clean, f"no lossless window in 5 at {rate} Hz (last: {gaps} gaps, {bad} bad, {wall_rate:.0f}/s wall)"


@pytest.fixture
def full_duty_harness(fw_build):
    """A build with MAX_DUTY = 100 %: a pin that stays high, so edges time the DUTY frames alone."""
    h = Harness(_variant("full-duty", "-DMAX_DUTY=10000u"))
    try:
        yield h
    finally:
        h.close()


def _frame_end(lines, start: int, what: str, before_us: int | None = None) -> int:
    """SIM_US of the frame end (rx0) the AVR saw from line `start` on: the first one, or with
    `before_us` the last one before that time (the frame that caused an edge; an earlier frame's
    rx0 line may still arrive after `start`)."""
    rx = [int(x[0]) for x in _parse(lines[start:], "rx0")]
    if before_us is not None:
        rx = [t for t in rx if t <= before_us][-1:]
    assert rx, f"no rx0 line for the {what} frame (trace on?): {lines[start:][-10:]}"
    return rx[0]


@pytest.mark.timeout(120)
def test_duty_to_pin_latency(full_duty_harness):
    harness = full_duty_harness
    harness.trace_on()
    off_sim, off_wall, on_sim = [], [], []

    def edge(level: int, start: int):
        try:
            return harness.wait_line(lambda s: s.startswith(f"edge 1 {level} "), timeout=1.0, start=start).split()
        except AssertionError:
            return None

    # A host stall of > 200 ms between two frames here (a loaded machine) lets the firmware's watchdog
    # vent the valve: the pin then falls before the off frame, or a vented finger ignores the on frame
    # until a DUTY of 0 re-arms it. Such a round is not a latency sample: redo it (at most 8 times).
    redone = 0
    while len(off_sim) < 8:
        assert redone <= 8, f"{redone} rounds lost to watchdog vents: the host stalls too much"
        start = len(harness.lines)
        harness.send(p.Duty((0, 0, 0)))  # armed (a watchdog vent needs a DUTY of 0 to re-arm)
        # on: 0 -> 100 %
        harness.send(p.Duty((10000, 0, 0)))
        rise = edge(1, start)
        if rise is None:
            redone += 1
            continue
        t_on_end = _frame_end(harness.lines, start, "on", before_us=int(rise[3]))
        time.sleep(0.02 + random.random() * PWM_PERIOD_S)
        # off: 100 -> 0 %
        start = len(harness.lines)
        t_off = harness.send(p.Duty((0, 0, 0)))
        fall = edge(0, start)
        if fall is None:  # fell before the off frame: the watchdog, not this frame
            redone += 1
            continue
        on_sim.append(int(rise[3]) - t_on_end)
        off_sim.append(int(fall[3]) - _frame_end(harness.lines, start, "off", before_us=int(fall[3])))
        off_wall.append(int(fall[4]) / 1e6 - t_off)
        time.sleep(0.02)
    print(f"\nrounds redone after a watchdog vent (host stalls): {redone}")
    ms = lambda xs: ", ".join(f"{x / 1000:.2f}" for x in xs)
    print(f"\nDUTY->pin off, sim (frame end at AVR UART -> edge), ms: {ms(off_sim)}")
    print(
        f"DUTY->pin off, wall (pty write -> edge), ms: {', '.join(f'{x * 1000:.2f}' for x in off_wall)}"
    )
    print(f"DUTY->pin on, sim, ms: {ms(on_sim)}")
    print(
        f"off p50 sim {statistics.median(off_sim) / 1000:.3f} ms, wall {statistics.median(off_wall) * 1000:.2f} ms; "
        f"on p50 sim {statistics.median(on_sim) / 1000:.2f} ms"
    )
    # a lower duty takes effect within one PWM tick (130 us) + frame handling
    assert max(off_sim) < 1000
    # a higher duty waits for the next period start at most
    assert max(on_sim) < PWM_PERIOD_S * 1e6 + 1000
    assert statistics.median(off_wall) < 0.05


@pytest.mark.timeout(60)
def test_python_board_applies_duty_as_the_firmware(harness):
    """sim-board's Python board (services/sim_board/main.py pwm_applied) rounds duties to the
    firmware's 1/256 PWM steps exactly as the firmware reports them in STATUS."""
    from softhand_services.sim_board.main import pwm_applied

    rng = random.Random(20)
    for _ in range(2):
        duty = tuple(rng.randint(1, 8000) for _ in range(3))  # under MAX_DUTY: no cap
        with harness.keepalive(duty):
            st = harness.status(timeout=3.0, pred=lambda s, d=duty: s.flags & p.FLAG_ACTIVE and s.duty != (0, 0, 0)
                                and all(abs(a - b) < 40 for a, b in zip(s.duty, d)))
        assert st is not None, f"no STATUS with {duty}"
        assert st.duty == tuple(pwm_applied(d) for d in duty), (duty, st.duty)


# ------------------------------------------------------------------ the board's own limits (issue 15)

PRESSURE_CH = 6  # A6 = pressure of finger 1


@pytest.mark.timeout(60)
def test_pressure_trip_vents_and_latches_until_clear(harness):
    """Pressure counts >= PRESSURE_TRIP_ADC for 10 checks of 10 ms in a row vent that finger only,
    whatever DUTY the host keeps sending, until CLEAR."""
    lim = p.SHIPPED_LIMITS
    with harness.keepalive((5000, 5000, 0)):
        assert harness.status(timeout=2.5, pred=lambda s: s.duty == (5000, 5000, 0)) is not None
        # just under the trip: nothing happens
        harness.cmd(f"adc {PRESSURE_CH} {(lim.pressure_trip_adc - 3) * 5000 // 1024}")
        time.sleep(0.5)
        st = harness.status(timeout=2.5)
        assert st.duty == (5000, 5000, 0) and st.trip == (0, 0, 0)
        t0 = time.monotonic()
        harness.cmd(f"adc {PRESSURE_CH} 5000")  # 1023 counts: over the sensor's range
        st = harness.status(timeout=2.5, pred=lambda s: s.trip[0])
        dt = time.monotonic() - t0
        assert st is not None, "no trip on over-pressure"
        print(f"\nover-pressure -> STATUS with the trip: {dt * 1000:.0f} ms wall")
        assert st.trip == (p.TRIP_PRESSURE, 0, 0)
        assert st.flags & p.FLAG_TRIPPED
        assert st.duty == (0, 5000, 0)  # that finger only
        assert dt >= lim.pressure_trip_samples * 0.010 * 0.8  # N samples in a row, not one
        # the pressure falls again: still latched, still vented under the host's 50 %
        harness.cmd(f"adc {PRESSURE_CH} 2500")
        time.sleep(0.5)
        st = harness.status(timeout=2.5)
        assert st.trip == (p.TRIP_PRESSURE, 0, 0) and st.duty == (0, 5000, 0)
        # CLEAR for another finger changes nothing; CLEAR for finger 1 releases it
        harness.send(p.Clear(0b010))
        time.sleep(0.2)
        assert harness.status(timeout=2.5).trip == (p.TRIP_PRESSURE, 0, 0)
        harness.send(p.Clear(0b001))
        st = harness.status(timeout=2.5, pred=lambda s: s.duty[0] == 5000)
        assert st is not None and st.trip == (0, 0, 0) and not st.flags & p.FLAG_TRIPPED


def _variant(name: str, cflags: str):
    """The simavr firmware built with limits.h overrides, in its own build dir."""
    out = FW_DIR / "build" / f"test-{name}"
    elf = out / "softhand-fcb-simavr.elf"
    r = subprocess.run(["make", "-C", str(FW_DIR), f"BUILD={out}", f"EXTRA_CFLAGS={cflags}", str(elf)],
                       capture_output=True, text=True, timeout=300, check=False)
    if r.returncode != 0:
        pytest.fail(f"build failed:\n{r.stdout}\n{r.stderr}")
    return elf


@pytest.fixture(scope="module")
def short_on_time_elf(fw_build):
    return _variant("on-time", "-DMAX_ON_MS=1000UL")


@pytest.mark.timeout(60)
def test_on_time_trip_vents_a_valve_held_open_too_long(short_on_time_elf):
    h = Harness(short_on_time_elf)
    try:
        h.send(p.HelloReq())
        hello = h.wait_frame(lambda m: isinstance(m, p.Hello), timeout=3, start=0)
        assert hello.limits.max_on_ms == 1000  # HELLO reports what the build enforces
        with h.keepalive((5000, 0, 0)) as ka:
            assert h.status(timeout=2.5, pred=lambda s: s.duty[0] == 5000) is not None
            t_on = time.monotonic()
            # finger 2 pulses (on 0.4 s, off 0.1 s): a break resets its on-time, it never trips
            for _ in range(3):
                ka.duty = (5000, 3000, 0)
                time.sleep(0.4)
                ka.duty = (5000, 0, 0)
                time.sleep(0.1)
            st = h.status(timeout=2.5, pred=lambda s: s.trip[0])
            assert st is not None, "a valve held open past MAX_ON_MS did not trip"
            assert st.trip == (p.TRIP_ON_TIME, 0, 0) and st.duty[0] == 0
            assert time.monotonic() - t_on >= 0.9
            time.sleep(0.3)
            assert h.status(timeout=2.5).duty[0] == 0  # latched under the host's keep-alive
            n0 = len(h.lines)
            h.send(p.Clear(0b001))
            assert h.status(timeout=2.5, pred=lambda s: not s.trip[0]) is not None  # the flag change, at once
            # the keep-alive's 50 % applies again (at the pin; it trips again after another second on)
            h.wait_duty(1, 49, 51, timeout=2, start=n0)
    finally:
        h.close()
