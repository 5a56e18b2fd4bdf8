"""Finger 3's whole control chain in one process, faster than real time, on the simulator's physics.

    sim physics (physics.Hand, the scene file) -> sensor ADC at
    rates.sensor_hz -> the estimator (softhand.estimator.Estimator, with a
    model fitted here by the project's own BIC fit from free-space ramps) -> the
    finger's FingerLogic (softhand.control) -> a valve dead time -> Hand.set_duty.

No bus, no pty: it is what the processes compute, stepped on the simulated clock, so
a sweep of hundreds of runs takes minutes. It is for analysis (the law choice,
docs/decisions/0017: tools/law_study.py, and tools/robustness_sweep.py) and for tests of
the loop itself, not the measurement the experiments report; those run the real processes.
It lives beside the physics it steps (and imports nothing of the other services: the
experiments' placements come from softhand.experiment_config). The dead time here is
added on top of whatever the scene's valve model has (0 by default).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from softhand import metrics as M
from softhand import sensors
from softhand.config import GainProfile, load_hand
from softhand.contract import FingerCmd, SensorFrame
from softhand.control import FingerLogic
from softhand.estimator import Estimator
from softhand.experiment_config import CONTACT_SWITCH_DISTANCE_MM
from softhand.fitting import fit_internal_force

from .physics import Hand
from .scene import load_scene

FINGER = 3


@dataclass
class Plant:
    """Knobs of the sweep, applied to the scene (None = the scene's own value).

    How each maps onto the scene (physical plant of the realistic / harsh profiles; the
    ideal profile's first model in brackets):
      gain         x chamber_area_mm2: contact force per kPa, i.e. N per duty-% [x k_f_n_per_deg]
      dead_time_s  extra dead time between controller and valve, on top of the valve's own
                   opening / closing delays (valve_delay_on_ms / _off_ms) [the same]
      ripple       / line_volume_ml: the pneumatic low-pass volume that filters the square-wave
                   PWM flow, so the chamber ripple grows about in proportion (it also speeds the
                   line up; the achieved ripple is measured and reported) [x ripple_kpa]
      hysteresis   fsr_hyst_pct = 100 x (fraction of the reading) [a play band in this tool]
      stiffness    x the spray can's stiffness_n_per_mm
    """

    gain: float = 1.0
    dead_time_s: float = 0.0
    ripple: float = 1.0
    hysteresis: float | None = None
    stiffness: float = 1.0
    scene_overrides: dict = field(default_factory=dict)  # FingerModel field -> value


def make_scene(plant: Plant, scene_path=None, profile: str = "realistic"):
    """(scene with the knobs applied, True when the scene models FSR hysteresis itself)."""
    sc = load_scene(scene_path, profile)
    physical = profile != "ideal"
    fingers = {}
    for i, fm in sc.fingers.items():
        if physical:
            kw = {"chamber_area_mm2": fm.chamber_area_mm2 * plant.gain,
                  "line_volume_ml": fm.line_volume_ml / plant.ripple}
            if plant.hysteresis is not None:
                kw["fsr_hyst_pct"] = 100.0 * plant.hysteresis
        else:
            kw = {"k_f_n_per_deg": fm.k_f_n_per_deg * plant.gain, "ripple_kpa": fm.ripple_kpa * plant.ripple}
        kw.update({k: v for k, v in plant.scene_overrides.items() if hasattr(fm, k)})
        fingers[i] = replace(fm, **kw)
    objects = dict(sc.objects)
    objects["spray-can"] = replace(objects["spray-can"],
                                   stiffness_n_per_mm=objects["spray-can"].stiffness_n_per_mm * plant.stiffness)
    return replace(sc, fingers=fingers, objects=objects), physical


def nominal_hysteresis(profile: str = "realistic", scene_path=None) -> float:
    """The scene's own FSR hysteresis (fraction), 0 for the ideal model."""
    if profile == "ideal":
        return 0.0
    return load_scene(scene_path, profile).fingers[FINGER].fsr_hyst_pct / 100.0


class PlayHysteresis:
    """FSR hysteresis when the scene has none: a play band, so that the loading and unloading
    branches differ by `frac` x the load (datasheet: ~10 %), on the force the strip sees."""

    def __init__(self, frac: float):
        self.frac, self.y = frac, 0.0

    def __call__(self, f: float) -> float:
        w = 0.5 * self.frac * abs(f)  # the branches differ by frac x the load
        if f > self.y + w:
            self.y = f - w
        elif f < self.y - w:
            self.y = f + w
        return self.y


class Loop:
    """One hand, the estimator and finger 3's controller on the simulated clock."""

    def __init__(self, plant: Plant, gains: GainProfile, seed: int = 1, hand_cfg=None, scene_path=None,
                 transfer: str = "bumpless", profile: str = "realistic"):
        self.cfg = hand_cfg or load_hand()
        self.profile = profile
        scene, native_hyst = make_scene(plant, scene_path, profile)
        self.hand = Hand(scene, self.cfg.fingers, seed=seed)
        self.hz = self.hand.hz
        self.sensor_period = 1.0 / self.cfg.rates.sensor_hz
        self.est = Estimator(self.cfg, fingers=(FINGER,))
        self.logic = FingerLogic(self.cfg.limits, self.cfg.control, gains, self.sensor_period, transfer)
        self.plant = plant
        fm = scene.fingers[FINGER]
        self.pwm_period_s = 1.0 / float(getattr(fm, "pwm_hz", 30.0) or 30.0)
        self.hyst = PlayHysteresis(plant.hysteresis) if (plant.hysteresis or 0) > 0 and not native_hyst else None
        self.seq = 0
        self.next_sensor = self.sensor_period
        self.pending: list[tuple[float, float]] = []
        self.duty = 0.0
        self.log = {k: [] for k in ("t", "est", "truth", "duty", "mode")}
        self.now = 0.0

    # --------------------------------------------------------- calibration
    def calibrate(self, ramps: int = 4, kpa: float = 60.0) -> None:
        """Free-space ramps (as `softhand calibrate`), the project's BIC fit, model into the estimator."""
        h = self.hand
        h.place("none")
        bend, force = [], []
        for _ in range(ramps):
            d = 0.0
            while d < 80.0:
                d += 40.0 / self.hz  # 40 %/s ramp
                h.set_duty([0.0, 0.0, d])
                self._physics()
                if h.fingers[FINGER - 1].p >= kpa:
                    break
                if h.steps % int(self.hz * self.sensor_period) == 0:
                    st = self._estimate(record=False)
                    bend.append(st.bend_deg)
                    force.append(st.force_measured_n)
            h.set_duty([0.0, 0.0, 0.0])
            for _ in range(int(1.5 * self.hz)):
                self._physics()
        fit = fit_internal_force(np.array(bend), np.array(force), self.cfg.estimator.max_degree)
        self.est.set_model(FINGER, fit.to_model(FINGER, "sim_loop"))
        self.fit = fit

    # --------------------------------------------------------- stepping
    def _physics(self) -> None:
        self.hand.step()

    def _estimate(self, record: bool = True):
        flex, fsr, press = self.hand.sensor_adc()
        if self.hyst is not None:
            f = self.hand.fingers[FINGER - 1]
            load = f.force + f.internal_force(f.theta) * f.scatter
            fsr = list(fsr)
            fsr[FINGER - 1] = sensors.fsr_force_to_adc(self.hyst(load), f.fsr_c)
        self.seq += 1
        t_ns = int(self.hand.t * 1e9)
        frame = SensorFrame(seq=self.seq, t_ns=t_ns, board_us=int(self.hand.t * 1e6) & 0xFFFFFFFF,
                            flex_adc=list(flex), fsr_adc=list(fsr), pressure_adc=list(press),
                            pressure_kpa=[0.0, 0.0, 0.0])
        return self.est.step(frame)[0]

    def command(self, cmd: FingerCmd) -> None:
        self.logic.command(cmd, self.hand.t)
        self._apply(self.logic.step(self.hand.t, None).duty_pct)

    def _apply(self, duty: float) -> None:
        if self.plant.dead_time_s <= 0:
            self.hand.set_duty([0.0, 0.0, duty])
        else:
            self.pending.append((self.hand.t + self.plant.dead_time_s, duty))

    def run(self, seconds: float) -> None:
        n = int(round(seconds * self.hz))
        h = self.hand
        for _ in range(n):
            h.step()
            while self.pending and self.pending[0][0] <= h.t + 1e-12:
                h.set_duty([0.0, 0.0, self.pending.pop(0)[1]])
            if h.t >= self.next_sensor - 1e-9:
                self.next_sensor += self.sensor_period
                st = self._estimate()
                out = self.logic.step(h.t, st)
                self._apply(out.duty_pct)
                lg = self.log
                lg["t"].append(h.t)
                lg["est"].append(st.force_contact_n)
                lg["truth"].append(h.fingers[FINGER - 1].force)
                lg["duty"].append(out.duty_pct)
                lg["mode"].append(out.mode)

    def arrays(self) -> dict:
        return {k: np.asarray(v) for k, v in self.log.items()}


def pwm_average(t, y, period_s: float):
    """Centred moving average over one valve-PWM period: the force without the PWM ripple."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    c = np.concatenate([[0.0], np.cumsum(y)])
    lo = np.searchsorted(t, t - period_s / 2, side="left")
    hi = np.searchsorted(t, t + period_s / 2, side="right")
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def hold_pressure(loop: Loop, kpa: float = 65.0, timeout_s: float = 4.0) -> float:
    """Duty mode until the chamber holds `kpa` (as step_response.hold_pressure), returns the duty."""
    d, reached, t0 = 0.0, False, loop.hand.t
    f = loop.hand.fingers[FINGER - 1]
    inside = 0.0
    while loop.hand.t - t0 < timeout_s:
        p = f.p
        if not reached:
            d = min(d + 80.0 * 0.02, loop.cfg.limits.max_duty_pct)
            reached = p >= kpa
        else:
            d = float(np.clip(d + 4.0 * (kpa - p) * 0.02, 0.0, loop.cfg.limits.max_duty_pct))
        loop.command(FingerCmd("duty", duty_pct=d))
        loop.run(0.02)
        inside = inside + 0.02 if abs(p - kpa) < 2.0 else 0.0
        if inside > 0.3:
            break
    return d


def step_scenario(plant: Plant, gains: GainProfile, hold_s: float = 4.0, seed: int = 1, loop: Loop | None = None,
                  calibration_ramps: int = 4, profile: str = "realistic") -> dict:
    """The step-response experiment (65 kPa onto the can, 0 -> 3 -> 2 N) and its standard metrics."""
    lp = loop or Loop(plant, gains, seed, profile=profile)
    lp.calibrate(calibration_ramps)
    lp.hand.place("spray-can", trial_seed=seed)
    lp.run(0.5)
    lp.run(0.1)  # fresh states before active commands
    hold_pressure(lp)
    cmds = []
    prev = 0.0
    for target in (3.0, 2.0):
        cmds.append((lp.hand.t, prev, target))
        lp.command(FingerCmd("force", target_n=target, kp=gains.kp, ki=gains.ki, law=gains.law))
        lp.run(hold_s)
        prev = target
    t_end = lp.hand.t
    a = lp.arrays()
    a["truth_avg"] = pwm_average(a["t"], a["truth"], lp.pwm_period_s)
    out = {"segments": []}
    for k, (t_cmd, y0, y1) in enumerate(cmds):
        t1 = cmds[k + 1][0] if k + 1 < len(cmds) else t_end
        seg = {"from_n": y0, "to_n": y1}
        for sig in ("est", "truth", "truth_avg"):
            fv = M.final_value(a["t"], a[sig], t_cmd, t1) if sig != "est" else None
            seg[f"settling_{sig}_s"] = M.settling_time_s(a["t"], a[sig], t_cmd, y0, y1, 0.05, t1, fv)
            seg[f"overshoot_{sig}_n"] = M.overshoot(M.window(a["t"], a[sig], t_cmd, t1), y0, y1)
            if fv is not None:
                seg[f"final_{sig}_n"] = fv
                seg[f"overshoot_final_{sig}_n"] = M.response_overshoot(M.window(a["t"], a[sig], t_cmd, t1), fv)
            seg[f"rms_hold_{sig}_n"] = M.rms_error(M.window(a["t"], a[sig], t_cmd, t1), y1)
        dd = M.window(a["t"], a["duty"], t_cmd, t1)
        seg["duty_band_pct"] = M.duty_band_pct(dd[len(dd) // 2:])
        seg["duty_mean_pct"] = float(np.mean(dd[len(dd) // 2:])) if dd.size else None
        seg["duty_end_pct"] = float(np.mean(dd[-15:])) if dd.size else None
        out["segments"].append(seg)
    up, down = out["segments"]
    tail = M.window(a["t"], a["truth"], cmds[0][0] + 0.5 * hold_s, cmds[1][0])
    out.update(settling_up_truth_avg_s=up["settling_truth_avg_s"], settling_down_truth_avg_s=down["settling_truth_avg_s"],
               overshoot_truth_avg_n=max(up["overshoot_truth_avg_n"], down["overshoot_truth_avg_n"]),
               overshoot_final_truth_avg_n=max(up["overshoot_final_truth_avg_n"], down["overshoot_final_truth_avg_n"]),
               sse_truth_n=max(abs(up["final_truth_n"] - 3.0), abs(down["final_truth_n"] - 2.0)),
               truth_ripple_pp_n=float(np.percentile(tail, 99) - np.percentile(tail, 1)) if tail.size else None)
    out.update(settling_up_truth_s=up["settling_truth_s"], settling_down_truth_s=down["settling_truth_s"],
               settling_up_s=up["settling_est_s"], settling_down_s=down["settling_est_s"],
               overshoot_truth_n=max(up["overshoot_truth_n"], down["overshoot_truth_n"]),
               rms_hold_n=M.pooled_rms([(up["rms_hold_est_n"], 1), (down["rms_hold_est_n"], 1)]),
               duty_band_pct=up["duty_band_pct"], duty_at_3n_pct=up["duty_mean_pct"])
    out["_trace"] = a
    return out


def switch_scenario(plant: Plant, gains: GainProfile, hold_s: float = 4.0, seed: int = 1,
                    distance_mm=None, calibration_ramps: int = 4, profile: str = "realistic") -> dict:
    """The contact-switch experiment: approach from 0 % until contact, then PI to 2.5 N."""
    distance_mm = CONTACT_SWITCH_DISTANCE_MM if distance_mm is None else distance_mm
    lp = Loop(plant, gains, seed, profile=profile)
    lp.calibrate(calibration_ramps)
    lp.hand.place("spray-can", distance_mm=list(distance_mm), trial_seed=seed)
    lp.run(0.6)
    lp.command(FingerCmd("approach", target_n=2.5, kp=gains.kp, ki=gains.ki, law=gains.law))
    t0 = lp.hand.t
    while lp.logic.mode == "approach" and lp.hand.t - t0 < 6.0:
        lp.run(0.05)
    a = lp.arrays()
    force = a["mode"] == "force"
    if lp.logic.mode != "force" or not force.any():
        return {"switched": False}
    t_c = float(a["t"][force][0])
    lp.run(hold_s)
    a = lp.arrays()
    t_end = lp.hand.t
    dd = M.window(a["t"], a["duty"], t_c, t_end)
    avg = pwm_average(a["t"], a["truth"], lp.pwm_period_s)
    fa = M.final_value(a["t"], avg, t_c, t_end)
    ft = M.final_value(a["t"], a["truth"], t_c, t_end)
    return {"switched": True, "contact_time_s": t_c - t0, "final_truth_n": ft,
            "settling_truth_avg_s": M.settling_time_s(a["t"], avg, t_c, 0.0, 2.5, 0.05, t_end, fa),
            "overshoot_truth_avg_n": M.overshoot(M.window(a["t"], avg, t_c, t_end), 0.0, 2.5),
            "overshoot_final_truth_avg_n": M.response_overshoot(M.window(a["t"], avg, t_c, t_end), fa),
            "settling_truth_s": M.settling_time_s(a["t"], a["truth"], t_c, 0.0, 2.5, 0.05, t_end, ft),
            "settling_est_s": M.settling_time_s(a["t"], a["est"], t_c, 0.0, 2.5, 0.05, t_end),
            "overshoot_truth_n": M.overshoot(M.window(a["t"], a["truth"], t_c, t_end), 0.0, 2.5),
            "rms_hold_n": M.rms_error(M.window(a["t"], a["est"], t_c, t_end), 2.5),
            "duty_band_pct": M.duty_band_pct(dd), "duty_p5_p95_pct": [float(np.percentile(dd, 5)),
                                                                      float(np.percentile(dd, 95))],
            "_trace": a}

