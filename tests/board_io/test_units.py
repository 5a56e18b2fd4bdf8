"""board-io's pure parts: duty table, seq unwrapping, latency stats, the hardware class on loop://."""

from __future__ import annotations

import pytest

from softhand import protocol as p
from softhand.contract import SensorFrame
from softhand.hardware import BoardHardware, LinkError, SeqUnwrapper
from softhand_services.board_io.main import encode_sensor_frame
from softhand_services.board_io.state import DutyTable, LatencyStats, WriterGate

MS = 1_000_000


def test_fast_sensor_encoding_is_the_contracts():
    args = (2**40, 1_700_000_000_000_000_000, 2**32 - 1, (1, 2, 3), (0, 512, 1023), (7, 8, 9), [-4.4, 0.0, 106.7])
    fast = encode_sensor_frame(*args)
    ref = SensorFrame(*args[:3], *[list(x) for x in args[3:6]], args[6])
    assert fast == ref.encode()
    assert SensorFrame.decode(fast) == ref


def test_duty_table_stale_clamp_and_recover():
    t = DutyTable(3, max_duty_pct=85.0, stale_ms=200.0)
    assert t.wire(0) == ([0.0, 0.0, 0.0], (0, 0, 0))  # nothing received: vented, not counted
    for f in (1, 2, 3):
        t.set(f, 0.0, 0)  # controllers start idle: their 0 arms the finger
    t.set(1, 50.0, 0)
    t.set(3, 99.0, 0)
    t.set(2, float("nan"), 0)
    assert t.wire(100 * MS) == ([50.0, 0.0, 85.0], (5000, 0, 8500))
    assert t.clamped == 1
    assert t.next_stale_ns() == 200 * MS
    assert t.wire(201 * MS)[1] == (0, 0, 0)
    assert t.stale_vents == 3  # each lapse once
    assert t.wire(300 * MS)[1] == (0, 0, 0) and t.stale_vents == 3
    assert t.next_stale_ns() is None
    t.set(1, 0.0, 305 * MS)  # the controller went idle (or restarted): re-armed
    t.set(1, 20.0, 310 * MS)
    assert t.wire(320 * MS)[1] == (2000, 0, 0)
    t.vent_all()
    assert t.wire(321 * MS)[1] == (0, 0, 0)


def test_duty_table_holds_a_vented_finger_until_its_controller_sends_zero():
    """A controller that resumes after a stall (or board-io after a reconnect) never re-inflates."""
    t = DutyTable(3, max_duty_pct=85.0, stale_ms=200.0)
    t.set(1, 30.0, 0)  # non-zero before any 0: held since start (the board boots unarmed)
    assert t.wire(1 * MS)[1] == (0, 0, 0) and t.held_refused == 1
    t.set(1, 0.0, 2 * MS)
    t.set(1, 30.0, 3 * MS)
    assert t.wire(4 * MS)[1] == (3000, 0, 0)
    assert t.wire(250 * MS)[1] == (0, 0, 0) and t.stale_vents == 1  # stalled controller: vented
    t.set(1, 30.0, 700 * MS)  # it resumes with its old duty: still vented, counted
    assert t.wire(701 * MS)[1] == (0, 0, 0) and t.held[0] and t.held_refused == 2
    t.set(1, 0.0, 710 * MS)  # idle again: armed; a new command drives it
    t.set(1, 25.0, 720 * MS)
    assert t.wire(721 * MS)[1] == (2500, 0, 0)
    assert t.hold(1, "board watchdog") and not t.hold(1, "again")
    assert t.wire(722 * MS)[1] == (0, 0, 0) and t.held_reason[0] == "again"
    t.set(2, 0.0, 723 * MS)
    t.vent_all("reconnect")
    t.set(2, 40.0, 724 * MS)
    assert t.wire(725 * MS)[1] == (0, 0, 0)


def test_duty_table_sensor_fault_latches_until_reset_not_until_zero():
    t = DutyTable(3, 85.0, 200.0)
    t.set(2, 0.0, 0)
    t.set(2, 40.0, 1)
    assert t.applied(2)[1] == 40.0
    assert t.fault(2, "pressure-open") and not t.fault(2, "pressure-open")  # newly, then already
    assert t.applied(3)[1] == 0.0 and t.held[1]
    t.set(2, 0.0, 4)  # the controller's 0 does not release a sensor fault ...
    t.set(2, 40.0, 5)
    assert t.applied(6)[1] == 0.0 and t.held_reason[1] == "pressure-open"
    t.vent_all()  # ... nor a reconnect
    assert t.held_reason[1] == "pressure-open"
    assert t.clear_fault(2) and not t.clear_fault(2)  # reset: then a 0 re-arms as usual
    t.set(2, 40.0, 7)
    assert t.applied(8)[1] == 0.0
    t.set(2, 0.0, 9)
    t.set(2, 40.0, 10)
    assert t.applied(11)[1] == 40.0


def test_writer_gate_one_session_per_finger_and_newer_each_time():
    g = WriterGate(3)
    assert g.check(1, "aa", 5, 100) == "no_owner"  # no controller token seen yet: nobody writes
    g.token(1)  # alive/finger-controller-1 appeared
    assert g.check(1, None, 5, 100) == "no_source"  # an unstamped put (a tool, a replayed recording)
    assert g.check(1, "aa", 5, 100) == ""  # the first stamped duty binds its session
    assert g.owners[0] == "aa"
    assert g.check(1, "bb", 5, 200) == "not_owner"  # a second publisher
    assert g.check(1, "aa", 5, 101) == ""  # a keep-alive: same state, later publish
    assert g.check(1, "aa", 5, 101) == "replay"  # the same duty again
    assert g.check(1, "aa", 4, 999) == "replay"  # an older state's duty
    assert g.check(1, "aa", 6, 50) == ""  # a newer state (the wall clock may step back)
    assert g.check(2, "aa", 7, 1) == "no_owner"  # ownership is per finger
    g.token(1)  # the token flapped (a router restart) and the owner carries on: it stays the owner
    assert g.check(1, "aa", 7, 1) == "" and g.check(1, "bb", 8, 1) == "not_owner"
    g.token(1)  # a restarted controller: a new session binds, counted afresh
    assert g.check(1, "cc", 0, 1) == "" and g.check(1, "aa", 9, 999) == "not_owner"
    assert g.rejected == {"no_owner": 2, "no_source": 1, "not_owner": 3, "replay": 2} and g.total_rejected == 8
    assert g.bound == 2


def test_seq_unwrapper():
    u = SeqUnwrapper()
    assert [u(s) for s in (65533, 65534, 65535, 0, 1)] == [65533, 65534, 65535, 65536, 65537]
    assert u.gaps == 0
    assert u(5) == 65541 and u.gaps == 3
    assert u(2) == 65542 and u.resets == 1  # backwards: a board reset, not 65533 lost frames
    u.relink()
    assert u(40000) == 65543 and u.gaps == 3  # after a reconnect: continue at +1


def test_latency_stats():
    s = LatencyStats(maxlen=100)
    assert s.percentiles() == {}
    for i in range(1, 201):
        s.add(i * 1000)
    q = s.percentiles()
    assert q["n"] == 100 and q["p50_us"] == 151.0 and q["p99_us"] == 200.0 and s.total == 200


def _board_answers(hw: BoardHardware, hello: p.Hello):
    """loop:// echoes what we write: pretend the board answered by writing its frames too."""
    hw.write_raw(p.encode_frame(hello, 0))


def test_hardware_on_loop_url():
    hw = BoardHardware("loop://", 115200, 3, 60, hello_timeout_s=0.2)
    hw.open()
    _board_answers(hw, p.Hello(2, 3, 60, p.BOARD_FCB, "fw"))
    first = hw.handshake()
    assert isinstance(first[0][1], p.Hello) and hw.info.board_kind == "fcb" and hw.info.firmware == "fw"
    assert hw.write_duty((1, 2, 3))
    got = []
    for _ in range(5):
        got += hw.read()
    assert (p.Duty((1, 2, 3))) in [m for _, m in got]
    hw.close()
    assert not hw.write_duty((0, 0, 0))


@pytest.mark.parametrize("hello,match", [
    (p.Hello(1, 3, 60, 0, "x"), "protocol v1"),
    (p.Hello(2, 2, 60, 0, "x"), "2 fingers"),
    (p.Hello(2, 3, 60, 0, "x", p.BoardLimits(200, 10000, 600_000, 1020, 10)), "max_duty board=10000 config=8500"),
    (p.Hello(2, 3, 60, 0, "x", p.BoardLimits(250, 8500, 600_000, 1020, 10)), "watchdog_ms board=250 config=200"),
    (p.Hello(2, 3, 60, 0, "x", p.BoardLimits(200, 8500, 0, 1023, 1)), "max_on_ms board=0.*pressure_trip_adc"),
])
def test_hardware_refuses_wrong_board(hello, match):
    hw = BoardHardware("loop://", 115200, 3, 60, hello_timeout_s=0.1, expected_limits=p.SHIPPED_LIMITS)
    hw.open()
    _board_answers(hw, hello)
    with pytest.raises(LinkError, match=match):
        hw.handshake()
    hw.close()


def test_hardware_no_hello():
    hw = BoardHardware("loop://", 115200, 3, 60, hello_timeout_s=0.05)
    hw.open()
    with pytest.raises(LinkError, match="no HELLO"):
        hw.handshake()
    hw.close()
