"""router + sim-board + board-io as real processes: duty moves the simulated finger, stops vent it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from softhand.contract import FingerDuty, Keys, SensorFrame, SimTruth
from softhand.launcher import module_available
from softhand.testing import ControllerStandIn, wait_until

pytestmark = [
    pytest.mark.timeout(60),
    pytest.mark.skipif(not module_available("sim-board"), reason="services/sim_board/main.py not written yet"),
]


class Watch:
    def __init__(self, session, hand_id):
        self.k = Keys(hand_id)
        self.lock = threading.Lock()
        self.sensors: list[tuple[float, SensorFrame]] = []
        self.truth: list[tuple[float, SimTruth]] = []
        self.subs = [session.declare_subscriber(self.k.sensors, self._on_s),
                     session.declare_subscriber(self.k.sim_truth, self._on_t)]
        self.pub = ControllerStandIn(session, self.k, 1)  # board-io takes finger 1's duty only from its writer

    def _on_s(self, s):
        m = SensorFrame.decode(s.payload.to_bytes())
        with self.lock:
            self.sensors.append((time.monotonic(), m))

    def _on_t(self, s):
        m = SimTruth.decode(s.payload.to_bytes())
        with self.lock:
            self.truth.append((time.monotonic(), m))

    def duty(self, pct: float):
        now = self._t_pub = max(time.time_ns(), getattr(self, "_t_pub", 0) + 1)  # board-io wants each one newer
        with self.lock:
            last = self.sensors[-1][1] if self.sensors else None
        self.pub.put(FingerDuty(1, last.seq if last else 0, last.t_ns if last else now, pct, "duty", now).encode())

    def drive(self, pct: float, seconds: float, rate_hz: float = 50.0):
        self.duty(0.0)  # as an idle controller does first: board-io and the board arm a finger on a 0
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.duty(pct)
            time.sleep(1.0 / rate_hz)
        return time.monotonic()

    def last_truth(self) -> SimTruth | None:
        with self.lock:
            return self.truth[-1][1] if self.truth else None

    def first_truth_after(self, t0: float, pred):
        with self.lock:
            for t, m in self.truth:
                if t > t0 and pred(m):
                    return t, m
        return None


@pytest.fixture
def sim(stack_factory, session, hand_id):
    stack = stack_factory(services=["sim-board", "board-io"], restart=False)
    s = session()
    w = Watch(s, hand_id)
    wait_until(lambda: len(w.sensors) > 10 and w.truth, 15, what="board/sensors and sim/truth flowing")
    return stack, w


def test_duty_bends_finger_and_stale_vents(sim):
    stack, w = sim
    time.sleep(0.3)
    with w.lock:
        flex0 = w.sensors[-1][1].flex_adc[0]
        bend0 = w.truth[-1][1].bend_deg[0]
    t_stop = w.drive(50.0, 2.0)
    with w.lock:
        flex1 = w.sensors[-1][1].flex_adc[0]
        t = w.truth[-1][1]
    assert t.duty_pct[0] == pytest.approx(50.0, abs=0.5)
    assert t.bend_deg[0] > bend0 + 5.0, (bend0, t.bend_deg[0])
    assert flex1 != flex0
    assert t.pressure_kpa[0] > 1.0
    # stop: board-io vents after 200 ms without a duty message
    hit = wait_until(lambda: w.first_truth_after(t_stop, lambda m: m.duty_pct[0] == 0.0), 2, what="sim vented")
    dt = hit[0] - t_stop
    assert dt < 0.25 + 0.05, f"vented {dt * 1000:.0f} ms after the last duty message"


def test_kill_board_io_vents_the_sim(sim):
    stack, w = sim
    stop = threading.Event()

    def keep():
        w.duty(0.0)  # arm, as an idle controller does
        while not stop.is_set():
            w.duty(60.0)
            time.sleep(0.02)

    th = threading.Thread(target=keep, daemon=True)
    th.start()
    try:
        wait_until(lambda: (w.last_truth() and w.last_truth().duty_pct[0] > 50.0), 3, what="sim applies 60 %")
        proc = stack.child("board-io").proc
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        hit = wait_until(lambda: w.first_truth_after(t_kill, lambda m: m.duty_pct[0] == 0.0), 3,
                         what="sim watchdog vents")
        assert hit[0] - t_kill < 0.25 + 0.1
    finally:
        stop.set()
        th.join()


def test_status_shows_what_runs(sim, endpoint, hand_id):
    def ok():
        r = subprocess.run([sys.executable, "-m", "softhand", "status", "--json", "--endpoint", endpoint,
                            "--hand-id", hand_id], capture_output=True, text=True, timeout=20)
        d = json.loads(r.stdout)
        return d if {"router", "sim-board", "board-io"} <= set(d["alive"]) and d["board"] and \
            d["board"]["link"] == "up" else None

    d = wait_until(ok, 10, interval_s=0.3, what="status lists router, sim-board, board-io")
    assert d["board"]["board_kind"] == "sim-board"
