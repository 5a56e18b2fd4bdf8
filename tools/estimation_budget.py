"""What the single-reading error of the contact-force estimate is made of, on the realistic plant.

    python tools/estimation_budget.py [--seed 1] [--ramps 12] [--json OUT.json] [--markdown]

In one process on the simulated clock (as tools/grasp_loop.py; no bus, so the machine's load
cannot sag a hold), finger 3 runs the calibration's procedures and then the estimation-accuracy
experiment's: free-space ramps to 60 kPa (services/supervisor/experiments/calibration.py),
scale presses at 22.5 / 37.5 / 52.5 mm (scale_calibration.py) and a 2 N hold at 20..55 mm
(estimation_accuracy.py), each loop ported onto the simulated clock. The model families are
fitted and chosen by the project's own code (softhand.force_models, scale_calibration.apply_scale)
and every one is replayed through the estimator's pipeline (softhand.estimator) on the same
held-out accuracy readings: a separate run from the calibration's, as in the experiments.

The budget: per sensor frame the tool also builds the frames the same physical state would give
with one sensor nuisance removed, with the SAME noise draws (the sim's formulas of
services/sim_board/fingers.RealFinger, reproduced here and checked against it on every frame):

- `no-noise`: no FSR or flex ADC noise (still 10-bit quantised); `no-fsr-noise`, `no-flex-noise`: one of them;
- `no-fsr-memory`: the FSR without its hysteresis and creep;
- `no-flex-memory`: the flex sensor reading the true bend (no play, no relaxation);
- `ideal-sensors`: all three removed.

Replaying the same model on each, the difference from the live frames is that nuisance's share of
every single reading. Beside it: the scale's own quantisation (1 g) and the 30 Hz valve ripple the
instantaneous scale reading carries and a filtered estimate cannot follow (the true force against
its mean over one PWM period). Nothing here sets a simulator parameter: it only removes, for the
analysis, what a better sensor would not have. An analysis tool, not the experiment's measurement
(that one runs the real processes: `softhand experiment estimation-accuracy --sim`).
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
from collections import deque
from pathlib import Path

import numpy as np

from softhand import force_models as FM
from softhand import sensors
from softhand.config import load_hand
from softhand.contract import MODEL_FAMILIES, SensorFrame
from softhand.estimator import Estimator
from softhand_services.sim_board.physics import SCALE_RESOLUTION_KG, Hand
from softhand_services.sim_board.scene import load_scene
from softhand_services.supervisor.experiments import estimation_accuracy as EA
from softhand_services.supervisor.experiments import scale_calibration as SC

FINGER = 3
FAR_MM = 500.0
VARIANTS = {  # name: (FSR noise, flex noise, FSR memory, flex memory)
    "live": (True, True, True, True),
    "no-noise": (False, False, True, True),
    "no-fsr-noise": (False, True, True, True),
    "no-flex-noise": (True, False, True, True),
    "no-fsr-memory": (True, True, False, True),
    "no-flex-memory": (True, True, True, False),
    "ideal-sensors": (False, False, False, False),
}
PWM_PERIOD_S = 256 * 130e-6  # deploy/firmware/src/hw.h: 256 ticks of 130 us
PART_LABELS = {  # budget keys (what removing that variant's nuisance takes away) -> words for the report
    "sensor no-noise": "sensor ADC noise, FSR and flex",
    "sensor no-fsr-noise": "of it the FSR's noise",
    "sensor no-flex-noise": "of it the flex sensor's noise (valve switching included)",
    "sensor no-fsr-memory": "FSR hysteresis and creep",
    "sensor no-flex-memory": "flex sensor play and relaxation",
    "sensor ideal-sensors": "all sensor nuisances together",
}
ACCURACY_DISTANCES_MM = (20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0)


# ------------------------------------------------------------------ the sensor formulas, one nuisance at a time


def fsr_ratio(f, share: float, noise: float, memory: bool) -> float:
    """RealFinger.fsr_ratio, optionally without the FSR's hysteresis and creep."""
    if memory:
        return f.fsr_ratio(share, noise)
    g = f.fsr_conductance_s(share)
    rm = f.fsr_c.r_divider_ohm
    return rm * g / (rm * g + 1.0) + noise / f.fsr_c.adc_max


def flex_ratio(f, noise: float, memory: bool) -> float:
    """RealFinger.flex_ratio, optionally of the true bend (no play, no relaxation)."""
    if memory:
        return f.flex_ratio(noise)
    c, m = f.flex_c, f.m
    r = c.r_flat_ohm * m.flex_r_scale + (c.r_bent_ohm - c.r_flat_ohm) * m.flex_span_scale * (f.theta / c.bent_deg)
    r = r if r > 1.0 else 1.0
    return r / (r + c.r_divider_ohm) + noise / c.adc_max


class Rig:
    """The realistic hand with finger 3 facing the scale, frames of every variant, the truth per frame."""

    def __init__(self, seed: int = 1, cfg=None, scene=None):
        self.cfg = cfg or load_hand()
        self.scene = scene or load_scene(profile="realistic")
        self.hand = Hand(self.scene, self.cfg.fingers, seed=seed)
        self.seed = seed
        self.f = self.hand.fingers[FINGER - 1]
        self.period = 1.0 / self.cfg.rates.sensor_hz
        self.next_frame = self.period
        self.rng = random.Random(seed * 7919 + 3)
        self.q_scale = SCALE_RESOLUTION_KG * self.scene.arm.g_m_s2
        self.seq = 0
        self.duty = 0.0
        self.win = deque(maxlen=max(1, int(round(PWM_PERIOD_S * self.hand.hz))))
        self.live = Estimator(self.cfg, fingers=(FINGER,))  # no model: bend and pressure for the loops
        self.state = None
        self.kpa = 0.0
        self.rows: list | None = None
        self.checked = 0

    # -------------------------------------------------------------- stepping
    def set_duty(self, d: float) -> None:
        self.duty = float(min(max(d, 0.0), self.cfg.limits.max_duty_pct))
        duty = [0.0, 0.0, 0.0]
        duty[FINGER - 1] = self.duty
        self.hand.set_duty(duty)

    def run(self, seconds: float) -> None:
        h = self.hand
        for _ in range(int(round(seconds * h.hz))):
            h.step()
            self.win.append(self.f.force)
            if h.t >= self.next_frame - 1e-9:
                self.next_frame += self.period
                self._frame()

    def scale(self) -> float:
        """The kitchen scale now: the total normal force at 1 g resolution (as sim/truth)."""
        tot = sum(f.force for f in self.hand.fingers)
        return round(tot / self.q_scale) * self.q_scale

    def _frame(self) -> None:
        h = self.hand
        share = h._share if h.om is not None and not h.dropped else 1.0
        draws = []
        for fg in h.fingers:
            m = fg.m
            sd = math.hypot(m.flex_noise_counts, m.flex_switch_noise_counts)
            draws.append((self.rng.gauss(0.0, sd) if sd > 0.0 else 0.0,
                          self.rng.gauss(0.0, m.fsr_noise_counts) if m.fsr_noise_counts > 0.0 else 0.0))
        press_adc = [sensors.adc_from_ratio(fg.press_c.a_per_kpa * fg.board_pressure_kpa() + fg.press_c.b,
                                            fg.press_c.adc_max) for fg in h.fingers]
        kpa = [sensors.pressure_adc_to_kpa(a, fg.press_c) for a, fg in zip(press_adc, h.fingers)]
        self.seq += 1
        t_ns = int(round(h.t * 1e9))
        frames = {}
        for name, (fsr_noise, flex_noise, fsr_mem, flex_mem) in VARIANTS.items():
            fl, fs = [], []
            for fg, (nf, ns) in zip(h.fingers, draws):
                fl.append(sensors.adc_from_ratio(flex_ratio(fg, nf if flex_noise else 0.0, flex_mem),
                                                 fg.flex_c.adc_max))
                fs.append(sensors.adc_from_ratio(fsr_ratio(fg, share, ns if fsr_noise else 0.0, fsr_mem),
                                                 fg.fsr_c.adc_max))
            frames[name] = SensorFrame(seq=self.seq, t_ns=t_ns, board_us=int(h.t * 1e6) & 0xFFFFFFFF,
                                       flex_adc=fl, fsr_adc=fs, pressure_adc=list(press_adc), pressure_kpa=kpa)
        if self.checked < 50:  # the reproduced formulas are the sim's (the live variant, same draws)
            fg, (nf, ns) = h.fingers[FINGER - 1], draws[FINGER - 1]
            assert fsr_ratio(fg, share, ns, True) == fg.fsr_ratio(share, ns)
            assert flex_ratio(fg, nf, True) == fg.flex_ratio(nf)
            self.checked += 1
        self.state = self.live.step(frames["live"])[0]
        self.kpa = kpa[FINGER - 1]
        if self.rows is not None:
            self.rows.append({"t_s": h.t, "frames": frames, "scale_n": self.scale(), "force_n": self.f.force,
                              "force_mean_n": sum(self.win) / len(self.win), "duty_pct": self.duty})

    def capture(self) -> list:
        self.rows = []
        return self.rows

    def stop_capture(self) -> None:
        self.rows = None

    # -------------------------------------------------------------- scene
    def place_scale(self, d_mm: float | None, trial_seed: int) -> None:
        if d_mm is None:
            self.hand.place("none")
        else:
            dist = [FAR_MM] * 3
            dist[FINGER - 1] = float(d_mm)
            self.hand.place("scale", distance_mm=dist, trial_seed=trial_seed)

    def vent_and_return(self, max_s: float = 3.0) -> None:
        self.set_duty(0.0)
        t_end = self.hand.t + max_s
        while self.hand.t < t_end:
            self.run(0.02)
            if self.state is not None and self.state.bend_deg < 3.0 and self.kpa < 5.0:
                break
        self.run(0.1)


# ------------------------------------------------------------------ the procedures, on the simulated clock


def ramps(rig: Rig, reps: int, kpa: float = 60.0, ramp_s: float = 1.0) -> list:
    """calibration.collect: ramps to kpa and back, the rate adapted to take ramp_s; the rows."""
    rig.place_scale(None, 0)
    rig.vent_and_return()
    rows = rig.capture()
    rate = 60.0 / ramp_s
    for _ in range(reps):
        t0 = rig.hand.t
        peak = 0.0
        while True:
            d = min(rate * (rig.hand.t - t0), rig.cfg.limits.max_duty_pct)
            if rig.kpa >= kpa or d >= rig.cfg.limits.max_duty_pct or rig.hand.t - t0 > 6.0:
                break
            peak = d
            rig.set_duty(d)
            rig.run(0.02)
        rig.vent_and_return()
        if peak > 1.0:
            rate = max(peak / ramp_s, 5.0)
    rig.stop_capture()
    return rows


def _hold(rig: Rig, duty: float, s: float) -> list:
    """Hold a duty for s; the scale every 20 ms."""
    rig.set_duty(duty)
    vals = []
    for _ in range(max(1, int(round(s / 0.02)))):
        rig.run(0.02)
        vals.append(rig.scale())
    return vals


def press(rig: Rig, d_mm: float, trial_seed: int) -> tuple[list, list]:
    """scale_calibration.press_sim: (rows, kept windows [(t_a, t_b)])."""
    rig.place_scale(d_mm, trial_seed)
    rig.vent_and_return()
    rig.run(0.2)
    mx = rig.cfg.limits.max_duty_pct
    rows, windows = rig.capture(), []
    duty, t0, at_cap = 0.0, rig.hand.t, None
    while rig.scale() < 0.1:
        duty = min(duty + 20.0 * 0.02, mx)
        rig.set_duty(duty)
        rig.run(0.02)
        if duty >= mx:
            at_cap = at_cap if at_cap is not None else rig.hand.t
            if rig.hand.t - at_cap > 3.0:
                rig.stop_capture()
                return rows, windows
        if rig.hand.t - t0 > 60.0:
            rig.stop_capture()
            return rows, windows

    def window(duty):
        prev = None
        t_end = rig.hand.t + 3.0
        while rig.hand.t < t_end:  # settled: two 0.3 s means within SETTLE_N
            mean = float(np.mean(_hold(rig, duty, 0.3)))
            if prev is not None and abs(mean - prev) < SC.SETTLE_N:
                break
            prev = mean
        t_a = rig.hand.t
        _hold(rig, duty, SC.HOLD_S)
        windows.append((t_a, rig.hand.t))

    duty = max(duty - 2.0, 0.0)
    for target in SC.PRESS_TARGETS_N:
        while rig.scale() < target and duty < mx and rig.hand.t - t0 < 60.0:
            duty = min(duty + SC.STEP_PCT, mx)
            _hold(rig, duty, SC.STEP_S)
        window(duty)
        if duty >= mx:
            break
    for target in SC.RELEASE_TARGETS_N:
        while rig.scale() > target and duty > 0.0 and rig.hand.t - t0 < 60.0:
            duty = max(duty - SC.STEP_PCT, 0.0)
            _hold(rig, duty, SC.STEP_S)
        window(duty)
    rig.stop_capture()
    rig.vent_and_return()
    return rows, windows


def reference(rows: list, windows: list) -> np.ndarray:
    """scale_calibration.reference_at: the scale inside a steady kept window, NaN elsewhere."""
    t = np.array([r["t_s"] for r in rows])
    sc = np.array([r["scale_n"] for r in rows])
    ref = np.full(t.size, np.nan)
    for a, b in windows:
        inside = (t >= a) & (t <= b)
        if inside.any() and np.std(sc[inside]) <= SC.STEADY_SD_N and np.mean(sc[inside]) >= 0.2:
            ref[inside] = sc[inside]
    return ref


def accuracy_hold(rig: Rig, d_mm: float, trial_seed: int, ref_n: float = 2.0, hold_s: float = EA.HOLD_S):
    """estimation_accuracy.reach_reference_sim then the hold: (rows from the free finger on, hold (t_a, t_b)) or None."""
    rig.place_scale(d_mm, trial_seed)
    rig.vent_and_return()
    rig.run(0.2)
    mx = rig.cfg.limits.max_duty_pct
    rows = rig.capture()
    t0, duty = rig.hand.t, 0.0
    while rig.scale() <= EA.TOUCH_N:
        duty = min(duty + 30.0 * 0.02, mx)
        rig.set_duty(duty)
        rig.run(0.02)
        if duty >= mx or rig.hand.t - t0 > 30.0:
            rig.stop_capture()
            return None
    duty = max(duty - 30.0 * EA.APPROACH_LAG_S, 0.0)
    prev, ok = None, False
    while rig.hand.t - t0 < 30.0:
        vals = _hold(rig, duty, EA.STEP_S)
        reading = float(np.mean(vals[-max(1, int(EA.AVG_S / 0.02)):]))
        if abs(reading - ref_n) < EA.TOLERANCE_N:
            ok = True
            break
        if reading > ref_n:
            nxt, prev = duty - 3.0, None
        else:
            if duty >= mx:
                break
            if prev is not None and reading - prev[1] > 0.02 and duty > prev[0]:
                nxt = duty + float(np.clip(0.8 * (ref_n - reading) * (duty - prev[0]) / (reading - prev[1]), 0.1, 5.0))
            else:
                nxt = duty + 2.0
            prev = (duty, reading)
        duty = float(np.clip(nxt, 0.0, mx))
    if not ok:
        rig.stop_capture()
        rig.vent_and_return()
        return None
    t_a = rig.hand.t
    _hold(rig, duty, hold_s)
    t_b = rig.hand.t
    rig.stop_capture()
    rig.vent_and_return()
    return rows, (t_a, t_b)


# ------------------------------------------------------------------ fits and evaluation


def free_space(cfg, rows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bend, F_m, pressure) of the free-space ramps through the estimator with no model."""
    r = SC.replay(cfg, FINGER, None, [row["frames"]["live"] for row in rows])
    return r["bend_deg"], r["force_measured_n"], r["pressure_kpa"], r["t_ns"] / 1e9


def calibrate(cfg, ramp_rows, presses, pressure: bool = True) -> tuple[dict, dict, str]:
    """Every family (calibration.fit_candidates), their +scale and +pressure corrections, the choice."""
    b, fm, kpa, t_s = free_space(cfg, ramp_rows)
    beta = float(cfg.finger(FINGER).fsr.exponent)
    md = cfg.estimator.max_degree
    cands = {}
    for fam in MODEL_FAMILIES:
        try:
            ff = FM.fit_family(fam, b, fm, md, beta)
            ff.held_out_rms_n = FM.free_space_held_out(fam, b, fm, md, beta)
            cands[fam] = ff
        except ValueError:
            continue
    sc_presses = []
    for d, rows, windows in presses:
        frames = [r["frames"]["live"] for r in rows]
        sc_presses.append((d, frames, np.array([fr.t_ns for fr in frames], dtype=float), reference(rows, windows)))
    info = SC.apply_scale(cfg, FINGER, cands, sc_presses, (b, kpa, t_s) if pressure else None)
    gates = FM.Gates.from_config(cfg.estimator)
    ok = {k: v for k, v in cands.items() if not FM.check_gates(v.to_model(FINGER, "budget"), gates)}
    return cands, info, FM.choose(ok or cands)


def replay_errors(cfg, model, holds, variant: str = "live") -> list[np.ndarray]:
    """Per hold: the model's single estimates inside the hold (the estimator's pipeline from the free
    finger on), on the frames of `variant`."""
    out = []
    for rows, (a, b) in holds:
        r = SC.replay(cfg, FINGER, model, [row["frames"][variant] for row in rows])
        t = np.array([row["t_s"] for row in rows])
        out.append(r["force_contact_n"][(t >= a) & (t <= b)])
    return out


def replay_bend_smoothed(cfg, model, holds, bend_n: int) -> np.ndarray:
    """What-if (not the estimator's configuration): the live frames with the bend alone averaged over
    bend_n frames (F_m keeps the configured filter), the single estimates inside the holds."""
    from softhand.filters import MovingAverage

    out = []
    for rows, (a, b) in holds:
        est = Estimator(cfg, fingers=(FINGER,))
        est.set_model(FINGER, model, now=True)
        est.channels[FINGER].bend_filter = MovingAverage(bend_n, cfg.rates.sensor_hz)
        for row in rows:
            st = est.step(row["frames"]["live"])[0]
            if a <= row["t_s"] <= b:
                out.append(st.force_contact_n)
    return np.array(out)


def truths(holds) -> dict[str, np.ndarray]:
    cols = {"scale_n": [], "force_n": [], "force_mean_n": []}
    for rows, (a, b) in holds:
        for row in rows:
            if a <= row["t_s"] <= b:
                for k in cols:
                    cols[k].append(row[k])
    return {k: np.array(v) for k, v in cols.items()}


def budget(cfg, cands: dict, chosen: str, holds, seed: int = 1, limit_n: float = EA.TARGET_MAX_N) -> dict:
    """Every model on the held-out readings (RMS, max, 95 % intervals) and the chosen's error budget."""
    tr = truths(holds)
    models = {name: ff.to_model(FINGER, "budget") for name, ff in cands.items()}
    out = {"readings": int(tr["scale_n"].size), "holds": len(holds), "chosen": chosen, "models": {}}
    est = {}
    for name, m in models.items():
        e = np.concatenate(replay_errors(cfg, m, holds)) if holds else np.zeros(0)
        est[name] = e
        out["models"][name] = FM.error_stats(e - tr["scale_n"], seed=seed)
        out["models"][name]["mean_n"] = float(np.mean(e - tr["scale_n"])) if e.size else None
    plain = [k for k in est if not k.endswith("+pressure") and k != chosen]
    if chosen.endswith("+pressure") and plain:  # the pressure regressor against the best model without it
        rival = min(plain, key=lambda k: out["models"][k]["rms_n"])
        out["pressure_vs_best_without"] = {"rival": rival, **FM.paired_difference(
            est[chosen] - tr["scale_n"], est[rival] - tr["scale_n"], seed=seed)}
    paper = out["models"].get("paper", {}).get("rms_n")
    for v in out["models"].values():
        v["rms_over_paper"] = v["rms_n"] / paper if paper else None
    # the chosen model's budget: each nuisance's share of each single reading
    m = models[chosen]
    live = est[chosen]
    parts = {}
    var = {v: np.concatenate(replay_errors(cfg, m, holds, v)) for v in VARIANTS if v != "live"}
    for v, e in var.items():
        parts[f"sensor {v}"] = live - e  # what removing that nuisance takes away (ideal-sensors: all three)
    parts["valve ripple on the reference"] = tr["force_mean_n"] - tr["force_n"]  # est vs scale: - (F - F_mean)
    parts["scale quantisation"] = tr["force_n"] - tr["scale_n"]
    parts["model, ideal sensors vs ripple-free force"] = var["ideal-sensors"] - tr["force_mean_n"]
    total = live - tr["scale_n"]
    k = int(np.argmax(np.abs(total))) if total.size else 0
    sizes = [sum(1 for row in rows if a <= row["t_s"] <= b) for rows, (a, b) in holds]
    edges = np.cumsum([0] + sizes)
    out["per_hold"] = [{"rms_n": float(np.sqrt(np.mean(total[i:j] ** 2))), "max_n": float(np.max(np.abs(total[i:j]))),
                        "mean_n": float(np.mean(total[i:j])),
                        "parts_rms_n": {name: float(np.sqrt(np.mean(p[i:j] ** 2))) for name, p in parts.items()},
                        "parts_mean_n": {name: float(np.mean(p[i:j])) for name, p in parts.items()}}
                       for i, j in zip(edges[:-1], edges[1:]) if j > i]
    out["worst_hold"] = int(np.searchsorted(edges, k, side="right") - 1)
    out["budget"] = {name: {"rms_n": float(np.sqrt(np.mean(p ** 2))), "max_n": float(np.max(np.abs(p))),
                            "at_worst_reading_n": float(p[k])} for name, p in parts.items()}
    out["worst_reading"] = {"error_n": float(total[k]), "index": k, "scale_n": float(tr["scale_n"][k])}
    for v, e in var.items():
        out["models"][chosen][f"without {v}"] = FM.error_stats(e - tr["scale_n"], seed=seed)
    out["what_if"] = {}
    for n in (4, 8):
        e = replay_bend_smoothed(cfg, m, holds, n)
        out["what_if"][f"bend averaged over {n} frames"] = FM.error_stats(e - tr["scale_n"], seed=seed)
    # the noise floor: what the sensor noise alone does to a single reading through this estimator
    noise = parts["sensor no-noise"]
    sd = float(np.std(noise))
    n_eff = FM.effective_n(noise)
    out["noise_floor"] = {"sigma_n": sd, "n_readings": int(noise.size), "n_independent": n_eff,
                          "median_max_n": FM.median_max_abs(sd, n_eff) if sd > 0 else 0.0,
                          "max_n": float(np.max(np.abs(noise))),
                          "p_max_below_limit": FM.prob_max_below(limit_n, sd, n_eff), "limit_n": limit_n}
    return out


def run(seed: int = 1, n_ramps: int = 12, press_mm=SC.SCALE_DISTANCES_MM, acc_mm=ACCURACY_DISTANCES_MM,
        hold_s: float = EA.HOLD_S, pressure: bool = True) -> dict:
    rig = Rig(seed)
    cfg = rig.cfg
    ramp_rows = ramps(rig, n_ramps)
    presses = []
    for k, d in enumerate(press_mm):
        rows, windows = press(rig, d, seed * 1000 + k)
        presses.append((d, rows, windows))
    cands, info, chosen = calibrate(cfg, ramp_rows, presses, pressure)
    holds, skipped = [], []
    for k, d in enumerate(acc_mm):
        h = accuracy_hold(rig, d, seed * 2000 + k, hold_s=hold_s)
        (holds.append(h) if h is not None else skipped.append(d))
    out = budget(cfg, cands, chosen, holds, seed)
    for row, d in zip(out["per_hold"], [d for d in acc_mm if d not in skipped]):
        row["distance_mm"] = d
    out.update({"seed": seed, "ramps": n_ramps, "press_mm": list(press_mm), "accuracy_mm": list(acc_mm),
                "skipped_mm": skipped, "sim_s": rig.hand.t,
                "calibration": {k: {kk: vv for kk, vv in v.items() if isinstance(vv, (int, float, str))}
                                for k, v in info.items()},
                "held_out_rms_n": {k: v.held_out_rms_n for k, v in cands.items()},
                "pressure_gain_n_per_kpa": {k: v.pressure_gain_n_per_kpa for k, v in cands.items()
                                            if v.pressure_coeffs is not None},
                "pressure_tau_s": {k: v.pressure_tau_s for k, v in cands.items() if v.pressure_coeffs is not None}})
    return out


def markdown(r: dict) -> str:
    """The tables for docs/results.md, every number from `r`, the words from the numbers."""
    f3 = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    ci = lambda v: f"[{v[0]:.3f}, {v[1]:.3f}]"  # noqa: E731
    L = [f"In-process run (tools/estimation_budget.py --seed {r['seed']} --ramps {r['ramps']}): "
         f"{r['holds']} holds at 2 N ({', '.join(f'{d:g}' for d in r['accuracy_mm'] if d not in r['skipped_mm'])} mm"
         f"{'; not reached: ' + ', '.join(f'{d:g}' for d in r['skipped_mm']) if r['skipped_mm'] else ''}), "
         f"{r['readings']} single readings, held out from the calibration "
         f"(presses at {', '.join(f'{d:g}' for d in r['press_mm'])} mm). Chosen: `{r['chosen']}`.", "",
         "| model | single RMS (N) [95 % CI] | single max (N) [95 % CI] | p95 (N) | mean (N) | RMS / paper | "
         "held-out calibration RMS (N) |", "|---|---|---|---|---|---|---|"]
    ms = r["models"]
    for name in sorted(ms, key=lambda k: (k != "paper", k)):
        v = ms[name]
        L.append(f"| {name}{' (chosen)' if name == r['chosen'] else ''} | {v['rms_n']:.3f} {ci(v['rms_ci95_n'])} | "
                 f"{v['max_n']:.3f} {ci(v['max_ci95_n'])} | {v['p95_n']:.3f} | {v['mean_n']:+.3f} | "
                 f"{f3(v['rms_over_paper'])} | {f3(r['held_out_rms_n'].get(name))} |")
    best_max = min(ms, key=lambda k: ms[k]["max_n"])
    c = ms[r["chosen"]]
    L += ["", f"Target (issue 19): chosen max <= {EA.TARGET_MAX_N:g} N: {c['max_n']:.3f} N "
              f"({'met' if c['max_n'] <= EA.TARGET_MAX_N else 'not met'}); RMS <= {EA.TARGET_RMS_RATIO:g} x paper: "
              f"{f3(c['rms_over_paper'])} ({'met' if (c['rms_over_paper'] or 9) <= EA.TARGET_RMS_RATIO else 'not met'}). "
              f"Smallest max of any model: `{best_max}` {ms[best_max]['max_n']:.3f} N.", "",
          f"What the chosen model's error is made of (each part's share of every single reading; at the worst "
          f"reading, error {r['worst_reading']['error_n']:+.3f} N at a scale reading of "
          f"{r['worst_reading']['scale_n']:.3f} N):", "",
          "| part | RMS (N) | max (N) | at the worst reading (N) | the chosen model's max without it (N) |",
          "|---|---|---|---|---|"]
    for name, v in r["budget"].items():
        wo = c.get(f"without {name.split(' ', 1)[1]}") if name.startswith("sensor ") else None
        L.append(f"| {PART_LABELS.get(name, name)} | {v['rms_n']:.3f} | {v['max_n']:.3f} | {v['at_worst_reading_n']:+.3f} | "
                 f"{f3(wo['max_n']) if wo else '-'} |")
    if r.get("per_hold"):
        names = list(r["per_hold"][0]["parts_mean_n"])
        L += ["", "Per hold, the chosen model (mean of each part over the hold, N):", "",
              "| distance (mm) | RMS (N) | max (N) | mean (N) | " + " | ".join(PART_LABELS.get(n, n) for n in names) + " |",
              "|---|---|---|---|" + "---|" * len(names)]
        for h in r["per_hold"]:
            L.append(f"| {h.get('distance_mm', '-')} | {h['rms_n']:.3f} | {h['max_n']:.3f} | {h['mean_n']:+.3f} | "
                     + " | ".join(f"{h['parts_mean_n'][n]:+.3f}" for n in names) + " |")
    pv = r.get("pressure_vs_best_without")
    if pv:
        L += ["", f"The chosen `{r['chosen']}` against the best model without the pressure, `{pv['rival']}`, on the same "
                  f"readings (paired block bootstrap): RMS {pv['rms_diff_n']:+.4f} N [{pv['rms_diff_ci95_n'][0]:+.4f}, "
                  f"{pv['rms_diff_ci95_n'][1]:+.4f}] ({pv['rms_word']}), max {pv['max_diff_n']:+.4f} N "
                  f"[{pv['max_diff_ci95_n'][0]:+.4f}, {pv['max_diff_ci95_n'][1]:+.4f}] ({pv['max_word']})."]
    for name, v in (r.get("what_if") or {}).items():
        L += ["", f"What-if (not the estimator's configuration), the chosen model with the {name} (F_m keeps "
                  f"its 2-frame filter): RMS {v['rms_n']:.3f} N {ci(v['rms_ci95_n'])}, max {v['max_n']:.3f} N "
                  f"{ci(v['max_ci95_n'])}."]
    nf = r["noise_floor"]
    L += ["", f"Noise floor: the sensor noise alone (the live frames against the same frames without noise) gives "
              f"each single estimate a std of {nf['sigma_n']:.4f} N; over {nf['n_readings']} readings, worth "
              f"{nf['n_independent']:.0f} independent ones, its median maximum is {nf['median_max_n']:.3f} N "
              f"(measured: {nf['max_n']:.3f} N), and the probability that noise alone stays within "
              f"{nf['limit_n']:g} N is {nf['p_max_below_limit']:.2f} (Gaussian, independent readings): the noise "
              + ("alone already exceeds the target on these readings, before any model error"
                 if nf["max_n"] > nf["limit_n"] else
                 "alone is expected to exceed the target" if nf["median_max_n"] >= nf["limit_n"] else
                 "alone leaves room for the target") + "."]
    return "\n".join(L)


def summary(runs: list[dict]) -> str:
    """One row per run (seed): the chosen model, the paper's, the smallest max, the noise floor, the words."""
    L = ["| seed | readings | chosen | chosen RMS (N) [95 % CI] | chosen max (N) | RMS / paper | paper RMS / max (N) | "
         "smallest max (model) | noise alone: std / max (N) | of it flex / FSR noise max (N) | target max "
         f"<= {EA.TARGET_MAX_N:g} N |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        m, c = r["models"], r["models"][r["chosen"]]
        best = min(m, key=lambda k: m[k]["max_n"])
        nf, b = r["noise_floor"], r["budget"]
        L.append(f"| {r['seed']} | {r['readings']} | `{r['chosen']}` | {c['rms_n']:.3f} [{c['rms_ci95_n'][0]:.3f}, "
                 f"{c['rms_ci95_n'][1]:.3f}] | {c['max_n']:.3f} | {c['rms_over_paper']:.2f} | "
                 f"{m['paper']['rms_n']:.3f} / {m['paper']['max_n']:.3f} | {m[best]['max_n']:.3f} (`{best}`) | "
                 f"{nf['sigma_n']:.3f} / {nf['max_n']:.3f} | {b['sensor no-flex-noise']['max_n']:.3f} / "
                 f"{b['sensor no-fsr-noise']['max_n']:.3f} | "
                 f"{'met' if c['max_n'] <= EA.TARGET_MAX_N else 'not met'}; noise alone "
                 f"{'within' if nf['max_n'] <= EA.TARGET_MAX_N else 'above'} |")
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--ramps", type=int, default=12)
    ap.add_argument("--hold-s", type=float, default=EA.HOLD_S)
    ap.add_argument("--no-pressure", action="store_true", help="skip the +pressure candidates")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--quick", action="store_true",
                    help="a check of the tool, not a measurement: one press series at 37.5 mm, one 1 s hold at 40 mm")
    ap.add_argument("--summarize", type=Path, nargs="+", metavar="RUN.json", help="one table of earlier --json runs")
    a = ap.parse_args(argv)
    if a.markdown and a.summarize and len(a.summarize) == 1:  # re-render one earlier run
        print(markdown(json.loads(a.summarize[0].read_text())))
        return 0
    if a.summarize:
        print(summary([json.loads(p.read_text()) for p in a.summarize]))
        return 0
    if a.quick:
        r = run(a.seed, a.ramps, press_mm=[37.5], acc_mm=[40.0], hold_s=1.0, pressure=not a.no_pressure)
    else:
        r = run(a.seed, a.ramps, hold_s=a.hold_s, pressure=not a.no_pressure)
    if a.json:
        a.json.write_text(json.dumps(r, indent=1))
    print(markdown(r) if a.markdown else json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
