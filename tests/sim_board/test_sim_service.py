"""sim-board as a real process: pty + serial protocol v1 + sim/truth on the bus."""

from __future__ import annotations

import os
import threading
import time

import pytest
import serial

from softhand import protocol as P
from softhand.config import sim_pty_link
from softhand.contract import Keys, ServiceStatus, SimScene, SimTruth
from softhand.testing import wait_until

pytestmark = pytest.mark.timeout(60)


class Board:
    """The host side of the pty: a reader thread collecting (t_monotonic, message)."""

    def __init__(self, path):
        self.ser = serial.Serial(str(path), timeout=0.02)
        self.dec = P.FrameDecoder(3)
        self.msgs: list[tuple[float, object]] = []
        self.seq = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()
        self.ser.write(b"\x00")

    def _read(self):
        while not self._stop.is_set():
            try:
                data = self.ser.read(256)
            except (serial.SerialException, OSError, TypeError):
                return  # the board went away (SIGTERM test)
            if data:
                now = time.monotonic()
                out = self.dec.feed(data)
                with self._lock:
                    self.msgs.extend((now, m) for _, m in out)

    def send(self, msg):
        self.ser.write(P.encode_frame(msg, self.seq))
        self.seq += 1
        return time.monotonic()

    def of(self, tp, since=0.0):
        with self._lock:
            return [(t, m) for t, m in self.msgs if isinstance(m, tp) and t >= since]

    def close(self):
        self._stop.set()
        self._t.join(1)
        self.ser.close()


class Truths:
    def __init__(self, session, keys):
        self.items: list[tuple[float, SimTruth]] = []
        self.status: list[ServiceStatus] = []
        self._subs = [
            session.declare_subscriber(keys.sim_truth, lambda s: self.items.append(
                (time.monotonic(), SimTruth.decode(s.payload.to_bytes())))),
            session.declare_subscriber(keys.status("sim-board"), lambda s: self.status.append(
                ServiceStatus.decode(s.payload.to_bytes()))),
        ]

    def last(self):
        return self.items[-1][1] if self.items else None


def rate_hz(sensors):
    us = [m.board_us for _, m in sensors]
    return (len(us) - 1) / ((us[-1] - us[0]) / 1e6)


def start(stack_factory, endpoint, hand_id, **kw):
    st = stack_factory(services=["sim-board"], **kw)
    link = sim_pty_link(hand_id, endpoint)
    wait_until(link.exists, 10, what="pty link")
    return st, link


def test_serial_protocol_rates_duty_and_truth(stack_factory, endpoint, hand_id, session):
    # the first model: its pressure and bend at 50 % duty are exact (the realistic plant: test_sim_plant.py)
    st, link = start(stack_factory, endpoint, hand_id, sim_profile="ideal")
    truths = Truths(session(), Keys(hand_id))
    b = Board(link)
    try:
        t0 = b.send(P.HelloReq())
        hello = wait_until(lambda: b.of(P.Hello, t0), 3, what="HELLO")[0][1]
        assert (hello.protocol_version, hello.n_fingers, hello.board_kind, hello.sensor_rate_hz) == (P.PROTOCOL_VERSION, 3, P.BOARD_SIM, 60)
        t1 = time.monotonic()
        wait_until(lambda: len(b.of(P.Sensors, t1)) >= 50, 5, what="60 Hz SENSORS")
        assert 57 < rate_hz(b.of(P.Sensors, t1)) < 63
        # 1 kHz
        t2 = b.send(P.Config(1000))
        assert wait_until(lambda: b.of(P.Hello, t2), 3, what="HELLO after CONFIG")[0][1].sensor_rate_hz == 1000
        t3 = time.monotonic() + 0.1
        wait_until(lambda: len(b.of(P.Sensors, t3)) >= 800, 5, what="1 kHz SENSORS")
        s = b.of(P.Sensors, t3)
        assert 950 < rate_hz(s) < 1050
        flex0 = s[-1][1].flex_adc
        # 50 % duty with a 50 ms keep-alive: the flex ADC rises, sim/truth shows it
        b.send(P.Duty((0, 0, 0)))  # the board arms a finger on a DUTY of 0 (boot, after a watchdog vent)
        t_duty = b.send(P.Duty((5000, 5000, 5000)))
        react = wait_until(lambda: [(t, m) for t, m in b.of(P.Sensors, t_duty) if m.pressure_adc[0] >= 45], 2,
                           what="pressure reacting")[0][0]
        print(f"duty -> pressure ADC reaction {1000 * (react - t_duty):.1f} ms")
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            b.send(P.Duty((5000, 5000, 5000)))
            time.sleep(0.05)
        fed_until = time.monotonic()
        flex1 = b.of(P.Sensors)[-1][1].flex_adc
        assert all(f1 > f0 + 60 for f0, f1 in zip(flex0, flex1)), (flex0, flex1)
        # a truth from while the duty was fed (the newest one may come after the 250 ms watchdog, on a stall)
        tr = wait_until(lambda: [m for t, m in truths.items if t_duty + 1.0 < t <= fed_until], 3,
                        what="sim/truth while fed")[-1]
        assert tr.duty_pct == [50.0, 50.0, 50.0] and min(tr.bend_deg) > 60 and tr.object == "none"
        assert 60 < tr.pressure_kpa[0] < 70
        st_frames = b.of(P.Status, t_duty)
        assert st_frames and st_frames[-1][1].flags & P.FLAG_ACTIVE and st_frames[-1][1].duty == (5000,) * 3
        # stop feeding it: vented within 200 ms (+ one frame), and not before
        t_last = b.send(P.Duty((5000, 5000, 5000)))
        vented = wait_until(lambda: [(t, m) for t, m in b.of(P.Status, t_last) if m.watchdog_vented], 2,
                            what="watchdog STATUS")[0]
        t_truth0 = wait_until(lambda: [t for t, m in truths.items if t > t_last and m.duty_pct == [0.0] * 3], 2,
                              what="truth duty 0")[0]
        assert vented[1].watchdog_trips >= 1 and vented[1].duty == (0, 0, 0)
        assert 0.19 < vented[0] - t_last < 0.20 + 0.1, vented[0] - t_last  # slack for machine stalls
        assert t_truth0 - t_last < 0.20 + 0.01 + 0.1
        assert [m.duty_pct for t, m in truths.items if t_last + 0.02 < t < t_last + 0.18].count([0.0] * 3) == 0
        # rates survive: SENSORS still at 1 kHz after the vent
        t4 = time.monotonic()
        wait_until(lambda: len(b.of(P.Sensors, t4)) >= 300, 3, what="SENSORS after vent")
    finally:
        b.close()


def test_garbage_is_counted_and_survived_bad_bus_input_too(stack_factory, endpoint, hand_id, session):
    st, link = start(stack_factory, endpoint, hand_id)
    s = session()
    keys = Keys(hand_id)
    truths = Truths(s, keys)
    b = Board(link)
    try:
        rng = __import__("random").Random(3)
        junk = bytes(rng.randrange(256) for _ in range(3000))
        good = P.encode_frame(P.Duty((2000, 0, 0)), 1)
        b.ser.write(junk + b"\x00" + good[:5] + b"\x00" + bytes([good[0] ^ 0x55]) + good[1:] + b"\x01" * 200 + b"\x00")
        t0 = b.send(P.HelloReq())
        wait_until(lambda: b.of(P.Hello, t0), 3, what="HELLO after garbage")
        b.send(P.Duty((3000, 0, 0)))
        stat = wait_until(lambda: [m for _, m in b.of(P.Status, t0) if m.rx_bad >= 5 and m.rx_good >= 2], 4,
                          what="STATUS counting bad frames")[-1]
        assert stat.rx_bad >= 5
        # bad payloads on the bus are counted, never fatal; a good scene still works after them
        s.put(keys.sim_scene, b"\xc1garbage")
        s.put(keys.sim_scene, SimScene("eggshell").encode()[:-3])
        s.put(keys.sim_action, b"\x81\xa1v\x01")
        s.put(keys.sim_scene, SimScene("paper-cup", distance_mm=[30.0, 30.0, 30.0], trial_seed=4, scene_id=17).encode())
        wait_until(lambda: (truths.last() is not None and truths.last().scene_id == 17
                            and truths.last().object == "paper-cup"), 5, what="scene echoed")
        wait_until(lambda: any(x.counters.get("bad_msgs", 0) >= 3 for x in truths.status), 5,
                   what="bad_msgs in status/sim-board")
        t5 = time.monotonic()
        wait_until(lambda: len(b.of(P.Sensors, t5)) >= 20, 3, what="SENSORS still flowing")
        assert st.child("sim-board").proc.poll() is None
    finally:
        b.close()


def test_sigterm_vents_removes_link_exits_0(stack_factory, endpoint, hand_id):
    st, link = start(stack_factory, endpoint, hand_id, restart=False)
    b = Board(link)
    try:
        b.send(P.Duty((0, 0, 0)))
        b.send(P.Duty((4000, 4000, 1234)))
        t0 = time.monotonic()
        # applied as the firmware's 1/256 PWM steps: 4000 -> 102 steps = 3984, 1234 -> 32 steps = 1250
        wait_until(lambda: [m for _, m in b.of(P.Status, t0) if m.duty == (3984, 3984, 1250)], 3, what="duty applied")
        c = st.child("sim-board")
        t1 = time.monotonic()
        c.proc.terminate()
        assert c.proc.wait(10) == 0
        last = [m for _, m in b.of(P.Status, t1)]
        assert last and last[-1].duty == (0, 0, 0) and last[-1].watchdog_vented
        assert not os.path.lexists(link)
    finally:
        b.close()
