"""The finger-controller service as real processes on the bus (router + 3 controllers)."""

from __future__ import annotations

import os
import signal
import threading
import time

import msgpack
import pytest

from finger_controller.busutil import FingerBus
from softhand.testing import wait_until
from softhand.testing.plant import FingerPlant

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def ctl(stack_factory, session, hand_id):
    st = stack_factory(services=["finger-controller"], sim=False, restart=False)
    missing = st.wait_alive(20.0)
    assert not missing, f"not alive: {missing}\n{st.logs.text()}"
    buses = []

    def bus(finger=1):
        b = FingerBus(session(), hand_id, finger)
        buses.append(b)
        time.sleep(0.3)  # let the subscriptions propagate through the router
        return b

    yield st, bus
    for b in buses:
        b.close()


def start_fresh(b: FingerBus, n=5, force=0.0):
    for _ in range(n):
        b.state(force)
        time.sleep(1 / 60)
    wait_until(lambda: b.last_duty() is not None and b.last_duty().seq > 0, 5, what="a duty answering a state")


def test_rejected_command_reports_reason_and_duty_unchanged(ctl):
    st, bus = ctl
    b = bus(1)
    stop = threading.Event()
    b.feed(lambda: 0.0, 60, stop)
    try:
        wait_until(lambda: b.last_duty() is not None and b.last_duty().seq > 0, 5, what="a duty answering a state")
        b.cmd("duty", duty_pct=20.0)
        wait_until(lambda: b.last_duty().duty_pct == 20.0, 3, what="duty 20")
        b.cmd("force", target_n=50.0)  # above limits.max_target_n = 5
        wait_until(lambda: any("rejected force" in e for e in b.events()), 3, what="rejection on control")
        ev = next(e for e in b.events() if "rejected force" in e)
        assert "max_target_n" in ev
        b.cmd("duty", duty_pct=99.0)  # above limits.max_duty_pct = 85
        wait_until(lambda: any("rejected duty" in e for e in b.events()), 3, what="second rejection")
        time.sleep(0.2)
        with b.lock:
            after = [m for _, m in b.duty[-10:]]
        assert all(m.duty_pct == 20.0 and m.mode == "duty" for m in after)
        assert b.controls()[-1].cmds_rejected == 2
        b.raw_cmd(msgpack.packb({"v": 1, "mode": "fly"}))  # fails contract decode: counted as bad input
        wait_until(lambda: b.controls()[-1].bad_msgs >= 1, 3, what="bad_msgs counted")
        assert b.last_duty().duty_pct == 20.0
    finally:
        stop.set()


def test_force_mode_closes_the_loop_over_the_bus(ctl):
    st, bus = ctl
    b = bus(2)
    plant = FingerPlant(sensor_hz=60.0)
    b.on_duty = lambda m: plant.apply(m.duty_pct)
    stop = threading.Event()

    def frame():
        s = plant.advance_to_next_sample()
        frame.true = plant.true_force()
        return s.force_contact_n
    frame.true = 0.0
    b.feed(frame, 60, stop)
    try:
        wait_until(lambda: b.last_duty() is not None and b.last_duty().seq > 0, 5, what="a duty answering a state")
        b.cmd("approach", target_n=2.0)
        wait_until(lambda: b.controls() and b.controls()[-1].mode == "force", 10, what="contact -> force")
        t_contact = time.monotonic()
        wait_until(lambda: abs(frame.true - 2.0) < 0.1, 5, what="force near 2 N")
        settle = time.monotonic() - t_contact
        time.sleep(1.0)
        recent = [m.force_contact_n for m in b.controls()[-30:]]
        assert all(abs(f - 2.0) < 0.15 for f in recent), recent
        assert abs(frame.true - 2.0) < 0.1
        print(f"over the bus: contact -> within 0.1 N in {settle:.2f} s")
    finally:
        stop.set()


def test_stale_state_vents_within_100ms_plus_one_step(ctl):
    st, bus = ctl
    b = bus(3)
    start_fresh(b, 10, 0.5)
    b.cmd("duty", duty_pct=30.0)
    for _ in range(10):
        b.state(0.5)
        time.sleep(1 / 60)
    assert b.last_duty().duty_pct == 30.0
    t_last = b.state(0.5)
    wait_until(lambda: b.last_duty().duty_pct == 0.0, 2, interval_s=0.001, what="vent")
    with b.lock:
        t_vent = next(t for t, m in b.duty if t > t_last and m.duty_pct == 0.0)
    dt_ms = (t_vent - t_last) * 1000
    step_ms = 1000 / 60
    print(f"stale vent {dt_ms:.1f} ms after the last state")
    assert dt_ms <= 100 + step_ms + 15, dt_ms  # + bus/scheduling slack
    assert dt_ms >= 95
    # the vent step's FingerControl is put right after its duty: wait for it, do not race it
    wait_until(lambda: b.controls()[-1].fault == "stale-state", 2, what="the vent's control")
    c = b.controls()[-1]
    assert c.fault == "stale-state" and c.mode == "idle" and c.stale_vents == 1
    start_fresh(b, 3, 0.5)  # fresh state clears the fault; mode stays idle
    wait_until(lambda: b.controls()[-1].fault == "", 2, what="stale cleared")
    assert b.last_duty().duty_pct == 0.0 and b.controls()[-1].mode == "idle"
    # no state any more: the watchdog (state drive: at the keep-alive's 20 Hz, docs/decisions/0029) keeps the
    # vented duty flowing to board-io at every tick, well inside board-io's 200 ms stale rule
    time.sleep(0.25)
    with b.lock:
        t0 = b.duty[-1][0]
    time.sleep(0.6)
    with b.lock:
        ts = [t0] + [t for t, m in b.duty if t > t0 and m.duty_pct == 0.0]
    gaps = [b_ - a for a, b_ in zip(ts, ts[1:])]
    print(f"keep-alive duties with no state: {len(gaps)} in 0.6 s, longest gap {max(gaps) * 1e3:.0f} ms")
    assert len(gaps) >= 9 and max(gaps) < 0.2, gaps


def test_hard_limit_latches_until_reset(ctl):
    st, bus = ctl
    b = bus(1)
    force = {"f": 1.0}
    stop = threading.Event()
    b.feed(lambda: force["f"], 60, stop)
    try:
        wait_until(lambda: b.last_duty() is not None and b.last_duty().seq > 0, 5, what="a duty answering a state")
        b.cmd("duty", duty_pct=40.0)
        wait_until(lambda: b.last_duty().duty_pct == 40.0, 3, what="duty 40")
        force["f"] = 7.0  # above hard_force_limit_n = 6
        wait_until(lambda: b.last_duty().duty_pct == 0.0, 2, what="vent on hard limit")
        force["f"] = 0.5
        time.sleep(0.2)
        c = b.controls()[-1]
        assert c.fault.startswith("hard-limit") and c.mode == "idle"
        b.cmd("duty", duty_pct=10.0)
        wait_until(lambda: any("send reset" in e for e in b.events()), 3, what="rejected while latched")
        assert b.last_duty().duty_pct == 0.0
        b.cmd("reset")
        wait_until(lambda: b.controls()[-1].fault == "", 3, what="fault cleared")
        b.cmd("duty", duty_pct=10.0)
        wait_until(lambda: b.last_duty().duty_pct == 10.0, 3, what="accepted after reset")
    finally:
        stop.set()


def test_sigterm_vents_and_status_counts(ctl):
    st, bus = ctl
    b = bus(2)
    start_fresh(b, 5, 0.2)
    b.cmd("duty", duty_pct=25.0)
    b.state(0.2)
    wait_until(lambda: b.last_duty() and b.last_duty().duty_pct == 25.0, 3, what="duty 25")
    wait_until(lambda: b.status and b.status[-1].counters.get("cmds_accepted", 0) >= 1, 3, what="status")
    s = b.status[-1]
    for k in ("steps", "deadline_misses", "cmds_accepted", "cmds_rejected", "stale_vents", "faults"):
        assert k in s.counters
    for k in ("mode", "target_n", "jitter_p99_ms"):
        assert k in s.info
    proc = st.child("finger-controller-2").proc
    n0 = len(b.duty)
    os.kill(proc.pid, signal.SIGTERM)
    wait_until(lambda: any(m.duty_pct == 0.0 and m.mode == "idle" for _, m in b.duty[n0:]), 3, what="vent on exit")
    proc.wait(5)
    assert proc.returncode == 0
