"""board-io as a real process against a fake board the test drives over a real pty."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from softhand import protocol as p
from softhand.config import sim_pty_link
from softhand.contract import BoardStatus, FingerDuty, Keys, SensorFrame, ServiceStatus
from softhand.testing import ControllerStandIn, wait_until
from softhand.testing.fakeboard import FakeBoard

pytestmark = pytest.mark.timeout(60)


class Bus:
    """The test's view of the bus: latest board/status, every board/sensors frame."""

    def __init__(self, session, hand_id):
        self.s = session
        self.keys = Keys(hand_id)
        self.sensors: list[SensorFrame] = []
        self.status: list[BoardStatus] = []
        self.svc: list[ServiceStatus] = []
        self.lock = threading.Lock()
        self.subs = [
            session.declare_subscriber(self.keys.sensors, self._on_sensors),
            session.declare_subscriber(self.keys.board_status, self._on_status),
            session.declare_subscriber(self.keys.status("board-io"), self._on_svc),
        ]
        self.pubs = {i: ControllerStandIn(session, self.keys, i) for i in (1, 2, 3)}  # board-io's writers

    def _on_sensors(self, s):
        m = SensorFrame.decode(s.payload.to_bytes())
        with self.lock:
            self.sensors.append(m)

    def _on_status(self, s):
        m = BoardStatus.decode(s.payload.to_bytes())
        with self.lock:
            self.status.append(m)

    def _on_svc(self, s):
        m = ServiceStatus.decode(s.payload.to_bytes())
        with self.lock:
            self.svc.append(m)

    def last_status(self) -> BoardStatus | None:
        with self.lock:
            return self.status[-1] if self.status else None

    def link(self) -> str | None:
        st = self.last_status()
        return st.link if st else None

    def arm(self) -> None:
        """What idle controllers do: duty 0 (board-io holds every finger vented until its controller sends 0)."""
        for f in (1, 2, 3):
            self.duty(f, 0.0, mode="idle")

    def duty(self, finger: int, pct: float, seq: int = 0, t_ns: int | None = None, mode: str = "duty"):
        now = self._t_pub = max(time.time_ns(), getattr(self, "_t_pub", 0) + 1)  # board-io wants each one newer
        self.pubs[finger].put(FingerDuty(finger, seq, t_ns or now, pct, mode, now).encode())


@pytest.fixture
def rig(stack_factory, session, endpoint, hand_id, runtime_dir):
    boards = []

    def make(board_kw=None, wait_up=True, **stack_kw):
        board = FakeBoard(sim_pty_link(hand_id, endpoint), **(board_kw or {}))
        boards.append(board)
        stack = stack_factory(services=["board-io"], restart=False, **stack_kw)
        bus = Bus(session(), hand_id)
        if wait_up:
            wait_until(lambda: bus.link() == "up", 10, what="board/status link up")
        return board, stack, bus

    yield make
    for b in boards:
        b.close()


def test_handshake_and_sensor_stream(rig):
    board, stack, bus = rig()
    assert board.hello_reqs >= 1
    assert board.config_rate == 60  # rates.sensor_hz of sim.toml
    st = bus.last_status()
    assert st.firmware == "fake-1" and st.board_kind == "sim-board" and st.protocol_version == p.PROTOCOL_VERSION
    n0 = board.sent_sensors
    with bus.lock:
        k0 = len(bus.sensors)
    time.sleep(1.0)
    n1 = board.sent_sensors
    with bus.lock:
        got = bus.sensors[k0:]
    assert abs(len(got) - (n1 - n0)) <= 3, (len(got), n1 - n0)
    seqs = [m.seq for m in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # sensor frames are numbered on their own: the STATUS frames between them leave no gap
    # (one jump allowed: the sensor publisher drops on congestion by design)
    steps = [b - a for a, b in zip(seqs, seqs[1:])]
    assert sum(d != 1 for d in steps) <= 1, steps
    m = got[-1]
    assert m.flex_adc == [100, 200, 300] and m.pressure_adc == [512] * 3
    assert m.pressure_kpa[0] == pytest.approx((512 / 1023 - 0.04) / 0.009, rel=1e-6)
    assert abs(time.time_ns() - m.t_ns) < 2e9
    # a gap of 5 board frames is counted
    board.skip_seq(5)
    wait_until(lambda: (bus.last_status().seq_gaps or 0) >= 5, 3, what="seq gap counted")


def test_duty_message_becomes_duty_frame(rig):
    board, stack, bus = rig()
    board.wait_for(lambda rx: [m for _, _, m in rx if isinstance(m, p.Duty)], 2, "keep-alive DUTY")
    bus.duty(1, 50.0)  # before any 0 from its controller: held vented, counted
    wait_until(lambda: bus.last_status().duty_rejected >= 1 and bus.last_status().held[0] == 1, 3,
               what="duty_rejected counted")
    assert not any(d[0] for _, d in board.duties())
    bus.arm()
    t0 = time.monotonic()
    bus.duty(1, 50.0)
    bus.duty(3, 99.0)  # above limits.max_duty_pct 85: clamped
    got = board.wait_for(lambda rx: [(t, m) for t, _, m in rx if isinstance(m, p.Duty) and m.duty[0] == 5000
                                     and m.duty[2] == 8500], 2, "DUTY 50 % / 85 %")
    assert got[0][0] - t0 < 0.5
    # keep-alive: with no new message the duty is re-sent at least every 50 ms until stale
    time.sleep(0.15)
    ds = [t for t, d in board.duties() if d[0] == 5000]
    assert len(ds) >= 3
    gaps = [b - a for a, b in zip(ds, ds[1:])]
    assert max(gaps) < 0.12, gaps


def test_stale_duty_vents_after_200ms(rig):
    board, stack, bus = rig()
    bus.arm()
    # keep finger 1 fresh for a while, then stop
    for _ in range(10):
        bus.duty(1, 40.0)
        time.sleep(0.02)
    t_last = time.monotonic()
    bus.duty(1, 40.0)
    board.wait_for(lambda rx: any(isinstance(m, p.Duty) and m.duty[0] == 4000 for _, _, m in rx), 2, "DUTY 40 %")
    zero = board.wait_for(lambda rx: [t for t, _, m in rx if isinstance(m, p.Duty) and m.duty[0] == 0
                                      and t > t_last + 0.05], 2, "vent after stale")[0]
    dt = zero - t_last
    assert 0.15 < dt < 0.45, dt
    wait_until(lambda: bus.last_status().stale_vents >= 1, 3, what="stale_vents counted")
    # latched: the stalled controller resuming with a stale duty does not re-inflate the finger
    wait_until(lambda: bus.last_status().held == [1, 0, 0], 3, what="finger 1 held")
    t_resume = time.monotonic()
    for _ in range(5):
        bus.duty(1, 30.0)
        time.sleep(0.02)
    wait_until(lambda: bus.last_status().duty_rejected >= 5, 3, what="held duties counted")
    assert not any(d[0] for t, d in board.duties() if t > t_resume)
    # its controller goes idle (0): re-armed; a new command drives the finger again
    bus.duty(1, 0.0, mode="idle")
    bus.duty(1, 30.0)
    board.wait_for(lambda rx: any(isinstance(m, p.Duty) and m.duty[0] == 3000 for _, _, m in rx), 2, "DUTY 30 %")
    wait_until(lambda: bus.last_status().held == [0, 0, 0], 3, what="finger 1 released")


def test_bad_duty_payloads_counted_never_applied(rig):
    board, stack, bus = rig()
    k = bus.keys
    pub = bus.s.declare_publisher(k.duty(2))
    import msgpack

    pub.put(b"\xc1 not msgpack")
    pub.put(msgpack.packb({"v": 1, "finger": 2, "seq": 0, "t_ns": 1, "duty_pct": 250.0, "mode": "duty"}))
    pub.put(FingerDuty(1, 0, 1, 60.0, "duty").encode())  # finger 1 on finger 2's key
    pub.put(msgpack.packb({"v": 2, "finger": 2, "seq": 0, "t_ns": 1, "duty_pct": 10.0, "mode": "duty"}))
    wait_until(lambda: bus.last_status().bus_bad_msgs >= 4, 3, what="bad messages counted")
    assert not any(d[1] or d[0] for _, d in board.duties())


def test_garbage_from_the_board_is_counted_and_survived(rig):
    board, stack, bus = rig()
    import random

    rnd = random.Random(7)
    good = p.encode_frame(p.Sensors(1, (1, 2, 3), (4, 5, 6), (7, 8, 9)), 0)
    for _ in range(20):
        board.send_raw(bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 120))))
        bad = bytearray(good)
        bad[rnd.randrange(1, len(bad) - 1)] ^= 0x10
        board.send_raw(bytes(bad))
    board.send_raw(b"\x00")
    wait_until(lambda: bus.last_status().frames_bad >= 10, 3, what="bad frames counted")
    with bus.lock:
        k0 = len(bus.sensors)
    time.sleep(0.5)
    with bus.lock:
        assert len(bus.sensors) - k0 >= 30  # the stream goes on
    assert bus.link() == "up"


def test_port_vanishes_then_reappears(rig, endpoint, hand_id):
    board, stack, bus = rig()
    board.close()  # master and slave closed, link removed: board-io's read fails
    wait_until(lambda: bus.link() in ("down", "connecting"), 5, what="link down")
    time.sleep(0.5)
    assert any(s.link == "down" for s in bus.status)
    board2 = FakeBoard(sim_pty_link(hand_id, endpoint))
    try:
        wait_until(lambda: bus.link() == "up" and bus.last_status().reconnects >= 1, 10, what="link up again")
        with bus.lock:
            k0 = len(bus.sensors)
        wait_until(lambda: len(bus.sensors) > k0 + 10, 3, what="sensors after reconnect")
        with bus.lock:
            seqs = [m.seq for m in bus.sensors]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # seq stays monotonic across reconnects
    finally:
        board2.close()


def test_no_hello_means_link_down_and_retries(rig):
    board, stack, bus = rig(board_kw={"answer_hello": False}, wait_up=False)
    wait_until(lambda: bus.link() == "down" and "HELLO" in bus.last_status().last_error, 8, what="link down")
    wait_until(lambda: board.hello_reqs >= 3, 8, what="HELLO_REQ retried after back-off")
    board.answer_hello = True
    wait_until(lambda: bus.link() == "up", 8, what="link up once the board answers")


def test_sigterm_sends_zero_duties(rig):
    board, stack, bus = rig()
    bus.arm()
    for _ in range(5):
        bus.duty(2, 70.0)
        time.sleep(0.02)
    board.wait_for(lambda rx: any(isinstance(m, p.Duty) and m.duty[1] == 7000 for _, _, m in rx), 2, "DUTY 70 %")
    proc = stack.child("board-io").proc
    t0 = time.monotonic()
    bus.duty(2, 70.0)
    os.kill(proc.pid, signal.SIGTERM)
    proc.wait(10)
    after = [d for t, d in board.duties() if t >= t0]
    zeros = [d for d in after if d == (0, 0, 0)]
    assert len(zeros) >= 2, after
    assert after[-1] == (0, 0, 0)
    assert proc.returncode == 0


def test_service_status_carries_latency(rig):
    board, stack, bus = rig()
    bus.arm()
    for _ in range(30):
        bus.duty(1, 10.0, t_ns=time.time_ns() - 1_000_000)  # answers a "sensor frame" 1 ms old
        time.sleep(0.01)
    def has_lat():
        with bus.lock:
            return [s for s in bus.svc if "lat_sensor_to_write_p50_us" in s.info]
    s = wait_until(has_lat, 4, what="latency in status/board-io")[-1]
    assert 1000 <= s.info["lat_sensor_to_write_p50_us"] < 50_000
    assert s.counters["duties_received"] >= 30
