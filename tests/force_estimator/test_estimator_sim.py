"""force-estimator against the simulated hand: sim-board -> board-io -> force-estimator.

No controller runs: the test drives finger 1's valve by publishing FingerDuty on
finger/1/duty itself (board-io vents a finger after 200 ms without one, so a
thread keeps publishing at 50 Hz).

1. free space, no model: ramps; the FSR reads an internal force growing with bend;
2. fit F_i(bend) from those ramps, write finger1.json: picked up without restart;
3. free space again: |F_c| stays near 0 while the finger bends;
4. against the scale: F_c tracks the sim's true contact force (sim/truth).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from softhand.contract import FingerDuty, FingerState, Keys, SimScene, SimTruth
from softhand.fitting import fit_internal_force, save_model
from softhand.testing import ControllerStandIn, wait_until

REPO = Path(__file__).resolve().parents[2]
NEEDED = [REPO / "services" / "sim_board" / "main.py", REPO / "services" / "board_io" / "main.py"]
pytestmark = [
    pytest.mark.timeout(90),
    pytest.mark.skipif(not all(p.exists() for p in NEEDED), reason="sim-board / board-io not built yet"),
]


class Rig:
    def __init__(self, session, hand_id):
        self.s = session
        self.keys = Keys(hand_id)
        self.lock = threading.Lock()
        self.states: list[tuple[float, FingerState]] = []
        self.truth: list[tuple[float, SimTruth]] = []
        self.duty = 0.0
        self._stop = threading.Event()
        self.duty_pub = ControllerStandIn(self.s, self.keys, 1)  # board-io takes finger 1's duty only from its writer
        self.scene_pub = self.s.declare_publisher(self.keys.sim_scene)
        self.subs = [self.s.declare_subscriber(self.keys.state(1), self._on_state),
                     self.s.declare_subscriber(self.keys.sim_truth, self._on_truth)]
        self._seq = 0
        self._t = threading.Thread(target=self._drive, daemon=True)
        self._t.start()

    def _on_state(self, sample):
        st = FingerState.decode(sample.payload.to_bytes())
        with self.lock:
            self.states.append((time.monotonic(), st))

    def _on_truth(self, sample):
        tr = SimTruth.decode(sample.payload.to_bytes())
        with self.lock:
            self.truth.append((time.monotonic(), tr))

    def _drive(self):
        while not self._stop.wait(0.02):
            self._seq += 1
            d = FingerDuty(finger=1, seq=self._seq, t_ns=time.time_ns(), duty_pct=float(self.duty), mode="duty",
                           t_pub_ns=time.time_ns())
            self.duty_pub.put(d.encode())

    def close(self):
        self._stop.set()
        self.duty = 0.0
        self._t.join(1.0)

    def since(self, t0, which="states"):
        with self.lock:
            return [x for t, x in getattr(self, which) if t >= t0]

    def ramps(self, n, peak_pct=60.0, up_s=1.0, rest_s=0.8):
        t0 = time.monotonic()
        for _ in range(n):
            ts = time.monotonic()
            while (dt := time.monotonic() - ts) < up_s:
                self.duty = peak_pct * dt / up_s
                time.sleep(0.01)
            self.duty = 0.0
            time.sleep(rest_s)
        return self.since(t0)

    def scene(self, obj, distance_mm=None):
        self.scene_pub.put(SimScene(object=obj, distance_mm=distance_mm).encode())


def test_free_space_then_object(stack_factory, session, hand_id, tmp_path, capsys):
    cal = tmp_path / "cal"
    t_start = time.monotonic()
    # the exact first model: this checks the estimator's pipeline and its duties are the first model's
    # (the realistic plant's estimation error is measured by `experiment estimation-accuracy`)
    stack_factory(services=["sim-board", "board-io", "force-estimator"], sim=True, calibration_dir=cal,
                  sim_profile="ideal")
    rig = Rig(session(), hand_id)
    try:
        wait_until(lambda: len(rig.states) > 10 and len(rig.truth) > 3, 15.0, what="states and sim truth")
        rig.scene("none")
        time.sleep(0.3)
        t_up = time.monotonic() - t_start

        # 1. free-space ramps without a model: the FSR reads the internal force
        data = rig.ramps(2)  # ~200 states over 0-60 % duty: plenty for the first model's quartic
        assert all(s.model_degree == -1 for s in data)
        bend = np.array([s.bend_deg for s in data])
        force = np.array([s.force_measured_n for s in data])
        assert bend.max() - bend.min() > 40, (bend.min(), bend.max())
        assert force.max() > 0.2  # an internal force worth compensating

        # 2. fit and hand the model over through the file
        fit = fit_internal_force(bend, force, 8)
        model = fit.to_model(1, "test_sim_e2e free-space ramps")
        save_model(model, cal / "finger1.json")
        wait_until(lambda: (st := rig.since(time.monotonic() - 0.2)) and st[-1].model_degree == fit.degree,
                   5.0, what="model picked up")

        # 3. free space with the model: contact force near 0 while bending
        check = rig.ramps(1)
        raw = np.array([s.force_contact_raw_n for s in check])
        fm = np.array([s.force_measured_n for s in check])
        b2 = np.array([s.bend_deg for s in check])
        err_free = np.abs(raw)
        with capsys.disabled():
            print(f"\n[sim] stack up in {t_up:.1f} s; free space: degree {fit.degree}, R2 {fit.r2:.3f}, bend {b2.min():.0f}..{b2.max():.0f} deg, "
                  f"F_m max {fm.max():.3f} N, |F_c_raw| p95 {np.percentile(err_free, 95):.3f} max {err_free.max():.3f} N")
        assert np.percentile(err_free, 95) < 0.1
        assert err_free.max() < 0.25
        assert np.mean([s.contact for s in check]) < 0.05

        # 4. against the scale: F_c tracks the true contact force
        rig.scene("scale", distance_mm=[25.0, 40.0, 40.0])
        time.sleep(0.3)
        errs = []
        for duty in (30.0, 40.0):
            rig.duty = duty
            time.sleep(1.2)
            t0 = time.monotonic()
            time.sleep(0.6)
            st = rig.since(t0)
            tr = rig.since(t0, "truth")
            fc = float(np.mean([s.force_contact_n for s in st]))
            ft = float(np.mean([t.force_contact_n[0] for t in tr]))
            errs.append((duty, fc, ft))
            assert ft > 0.3, f"the finger should press the scale at {duty} % duty (true force {ft:.3f} N)"
            assert all(s.contact for s in st[-5:])
        rig.duty = 0.0
        with capsys.disabled():
            print("[sim] scale: " + "; ".join(f"{d:.0f}% duty: F_c {fc:.3f} N vs true {ft:.3f} N" for d, fc, ft in errs))
        for _d, fc, ft in errs:
            assert abs(fc - ft) < 0.15 + 0.05 * ft
    finally:
        rig.close()
