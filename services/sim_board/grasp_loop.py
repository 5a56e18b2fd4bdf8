"""Safe-grasp trials in one process, faster than real time: the adaptive policy or a fixed set-point.

    sim physics (physics.Hand) -> sensor ADC at rates.sensor_hz -> the estimator
    (softhand.estimator.Estimator: contact force, slip) -> three FingerLogic controllers
    (softhand.control) -> Hand.set_duty; softhand.policy.AdaptiveGrasp on top at 50 Hz.

No bus, no pty (as closed_loop.py): what the processes compute, stepped on the simulated clock,
with the experiment's trial seeds and pre-shape (softhand.experiment_config) and its outcome rules.
For analysis (tools/grasp_loop.py is its command line), the policy's cheap end-to-end test
(tests/test_grasp_loop.py) and calibrations fitted in one process for tests over the bus; the
reported numbers are `softhand experiment safe-grasp --policy adaptive`, which runs the real processes.
"""

from __future__ import annotations

import numpy as np

from softhand.config import load_hand
from softhand.contract import FINGERS, FingerCmd, SensorFrame
from softhand.control import FingerLogic
from softhand.estimator import Estimator
from softhand.experiment_config import PRESHAPE_PCT, trial_seed
from softhand.fitting import fit_internal_force
from softhand.policy import AdaptiveGrasp, FingerObs, PolicyParams

from .physics import Hand
from .scene import load_scene


class GraspLoop:
    """One simulated hand, its estimator and three controllers on the simulated clock."""

    def __init__(self, seed: int = 1, profile: str = "realistic", hand_cfg=None, scene=None):
        self.cfg = hand_cfg or load_hand()
        self.scene = scene or load_scene(profile=profile)
        self.hand = Hand(self.scene, self.cfg.fingers, seed=seed)
        self.period = 1.0 / self.cfg.rates.sensor_hz
        self.est = Estimator(self.cfg)
        g = self.cfg.gains(None)
        self.gains = g
        self.logic = {i: FingerLogic(self.cfg.limits, self.cfg.control, g, self.period, self.cfg.control.transfer)
                      for i in FINGERS}
        self.states = {}
        self.outs = {}
        self.seq = 0
        self.next_sensor = self.period
        self.residual = {}
        self.models: dict = {}  # {finger: CalibrationModel} the estimator runs (calibrate / load_models)
        self.policy_over: dict = {}  # PolicyParams fields to override (analysis: e.g. finger_floor_n off)
        self.calibration_data: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # {finger: (bend_deg, force_measured_n)}

    # ---------------------------------------------------------------- plumbing
    def _frame(self) -> SensorFrame:
        flex, fsr, press = self.hand.sensor_adc()
        self.seq += 1
        kpa = [f.board_pressure_kpa() for f in self.hand.fingers]
        return SensorFrame(seq=self.seq, t_ns=int(self.hand.t * 1e9), board_us=int(self.hand.t * 1e6) & 0xFFFFFFFF,
                           flex_adc=list(flex), fsr_adc=list(fsr), pressure_adc=list(press), pressure_kpa=kpa)

    def run(self, seconds: float, tick=None, tick_s: float = 0.02) -> None:
        h = self.hand
        n = int(round(seconds * h.hz))
        next_tick = h.t + tick_s
        for _ in range(n):
            h.step()
            if h.t >= self.next_sensor - 1e-9:
                self.next_sensor += self.period
                for st in self.est.step(self._frame()):
                    self.states[st.finger] = st
                    out = self.logic[st.finger].step(h.t, st)
                    self.outs[st.finger] = out
                h.set_duty([self.outs[i].duty_pct if i in self.outs else 0.0 for i in FINGERS])
            if tick is not None and h.t >= next_tick - 1e-9:
                next_tick += tick_s
                tick()

    def command(self, i: int, mode: str, **kw) -> None:
        g = self.gains
        if mode in ("force", "approach"):
            kw.setdefault("kp", g.kp)
            kw.setdefault("ki", g.ki)
        r = self.logic[i].command(FingerCmd(mode, **kw), self.hand.t)
        if not r.accepted:
            raise RuntimeError(f"finger {i}: {mode} {kw} rejected: {r.reason}")

    def observe(self) -> dict[int, FingerObs] | None:
        if len(self.states) < 3:
            return None
        return {i: FingerObs(s.force_contact_n, s.bend_deg, s.contact, str(self.logic[i].mode), s.slip_events)
                for i, s in self.states.items()}

    # ---------------------------------------------------------------- calibration
    def calibrate(self, ramps: int = 4, kpa: float = 60.0, unloading: bool = False) -> None:
        """Free-space ramps of every finger (as `softhand calibrate`), the BIC fit, models into the estimator.

        unloading: keep the readings of each return to rest too (as `softhand calibrate` captures the whole
        cycle, which the hysteresis families need); the fit here uses the loading ramps by default."""
        h = self.hand
        h.place("none")
        self.run(0.2)  # fresh states: the controllers accept commands
        data: dict[int, tuple[list[float], list[float]]] = {i: ([], []) for i in FINGERS}

        def record() -> None:
            for i, st in self.states.items():
                data[i][0].append(st.bend_deg)
                data[i][1].append(st.force_measured_n)

        for _ in range(ramps):
            for i in FINGERS:
                self.command(i, "duty", duty_pct=0.0)
            d = 0.0
            while d < 85.0:
                d += 40.0 * 0.02
                for i in FINGERS:
                    if h.fingers[i - 1].p < kpa:
                        self.command(i, "duty", duty_pct=min(d, 85.0))
                self.run(0.02)
                record()
                if all(f.p >= kpa for f in h.fingers):
                    break
            for i in FINGERS:
                self.command(i, "idle")
            if unloading:
                for _ in range(75):  # the same 1.5 s rest, read every 20 ms
                    self.run(0.02)
                    record()
            else:
                self.run(1.5)
        self.calibration_data = {i: (np.array(data[i][0]), np.array(data[i][1])) for i in FINGERS}
        for i, (bend, force) in self.calibration_data.items():
            fit = fit_internal_force(bend, force, self.cfg.estimator.max_degree)
            self.models[i] = fit.to_model(i, "grasp_loop")
            self.est.set_model(i, self.models[i])
            self.residual[i] = float(fit.residual_std_n)

    def load_models(self, directory) -> None:
        """The model files a real calibration installed (`finger<i>.json`, e.g. from `calibrate --scale`, whose
        family and correction differ per finger) instead of the in-loop paper fit: the same estimate as the
        processes ran. The sim's parts are the scene's (not drawn from the seed), so they are the same hand."""
        from pathlib import Path

        from softhand.fitting import load_model

        for i in FINGERS:
            m = load_model(Path(directory) / f"finger{i}.json", i)
            self.models[i] = m
            self.est.set_model(i, m, now=True)
            self.residual[i] = float(m.residual_std_n)
        self.hand.place("none")
        self.run(0.5)  # fresh states (the controllers accept commands) and the free-space re-zero

    # ---------------------------------------------------------------- trials
    def open_hand(self) -> None:
        for i in FINGERS:
            self.command(i, "idle")
        self.hand.action("lower")
        self.run(2.0)

    def trial(self, obj: str, k: int, seed: int = 1, fixed_n: float | None = None, shake_s: float = 1.0,
              preshape_pct: float = PRESHAPE_PCT) -> dict:
        ts = trial_seed(seed, obj, k)
        h = self.hand
        for i in FINGERS:  # a fault the last grasp latched (e.g. saturation at the duty cap): cleared first, as
            if self.logic[i].latched:  # the experiment's safe_grasp._attempt does
                self.command(i, "reset")
        h.place(obj, trial_seed=ts)
        for i in FINGERS:
            self.command(i, "duty", duty_pct=preshape_pct)
        self.run(0.06)
        pol = None
        if fixed_n is None:
            pol = AdaptiveGrasp(PolicyParams.from_models(self.cfg, self.models, **self.policy_over))
            d = pol.start(h.t)
            self._send(d)
            state = {"ready": False}

            def tick():
                obs = self.observe()
                if obs:
                    dd = pol.step(h.t, obs)
                    self._send(dd)
                    state["ready"] = state["ready"] or dd.ready

            t0 = h.t
            while not state["ready"] and h.t - t0 < 2.0 * pol.params.phase_timeout_s + 2.0:
                self.run(0.02, tick)
        else:
            tick = None
            for i in FINGERS:
                self.command(i, "approach", target_n=fixed_n * (1.0 if i == 3 else 0.5))
            self.run(3.0)
        f_before = [f.force for f in h.fingers]
        est_before = [self.states[i].force_contact_n for i in FINGERS]
        ev0 = [self.states[i].slip_events for i in FINGERS]
        h.action("lift-shake", height_m=0.3, shake_s=shake_s, seed=int(ts % (2**62)))
        f_min = list(f_before)
        lost: list = []  # when it dropped, s after the lift began
        n_tick = [0]

        def lift_tick():  # every 5 ms: the true forces' minimum; the policy's tick every 20 ms as before
            if not h.dropped:
                for j, f in enumerate(h.fingers):
                    f_min[j] = min(f_min[j], f.force)
            elif not lost:
                lost.append(round(h.t - t_lift, 3))
            n_tick[0] += 1
            if tick is not None and n_tick[0] % 4 == 0:
                tick()

        t_lift = h.t
        self.run(h.scene.arm.lift_s + shake_s + 0.1, lift_tick, tick_s=0.005)
        out = {"object": obj, "trial": k, "trial_seed": ts, "dropped": h.dropped, "deformed": h.deformed,
               "broken": h.broken, "max_squeeze_n": h.max_squeeze, "slip_mm": h.slip_mm,
               "true_force_before_n": f_before, "est_force_before_n": est_before,
               "true_force_min_lift_n": f_min, "dropped_after_s": lost[0] if lost else None,
               "est_force_n": [self.states[i].force_contact_n for i in FINGERS],
               "slip_events_lift": [self.states[i].slip_events - e for i, e in zip(FINGERS, ev0)],
               "faults": {i: self.logic[i].fault for i in FINGERS if self.logic[i].latched}}
        out["success"] = not (out["dropped"] or out["deformed"] or out["broken"])
        if pol is not None:
            s = pol.summary()
            out.update({k2: s[k2] for k2 in ("final_force_n", "grip_n", "start_n", "limit_n", "raises", "final_targets_n",
                                              "finger_floor_n", "finger_error_source")})
            out["stiffness_low"] = {i: (v or {}).get("stiffness_low_n_per_deg") for i, v in s["stiffness"].items()}
        else:
            out["final_force_n"] = fixed_n
        self.open_hand()
        return out

    def _send(self, d) -> None:
        if d.targets:
            for i, f in d.targets.items():
                self.command(i, d.mode, target_n=f)

