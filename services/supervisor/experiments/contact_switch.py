"""Switching from approach to force control at contact (paper section VI-C, Fig. 9).

Procedure per repetition: the finger (--finger, default 3) starts vented next to
a solid object (the spray can, at the distance where 2.5 N needs about 47 % duty);
it is commanded in approach mode with target 2.5 N: the controller ramps the duty
slowly from 0 % until the estimated contact force says contact, then switches
itself to PI force control to 2.5 N. The run holds 10 s (x --duration-scale).

Metrics: contact_time_s (approach start -> switch), settling_time_s (from the
switch; band and smoothing as in step-response), rms_error_n after settling,
overshoot_n above the target, duty_range_pct after settling, per repetition and
pooled; the standard ones of step-response (settling_up_s = last entry into ±5 %
of the 2.5 N step, on the estimate and the truth, RMS over the hold and after
settling, overshoot on the truth) and duty_band_pct = p95 - p5 of the duty while
force-controlled (the paper's Fig. 9 shows 45-55 %, a band of about 10 points).
With no --gains, the hand's profile and the paper's, side by side.
"""

from __future__ import annotations

import time

import numpy as np

from softhand import metrics as M
from softhand.experiment_config import CONTACT_SWITCH_DISTANCE_MM, ContactSwitchConfig

from .. import plots
from ..framework import Progress, Supervisor, profiles_to_run, say
from .calibration import ensure_calibrated
from .step_response import (
    SETTLING_BAND,
    STANDARD_KEYS,
    STD_SETTLING,
    ControllerVented,
    _fmt,
    check_not_vented,
    pool,
    report_md,
    segment_metrics,
    wait_returned,
    with_retries,
)

TARGET_N = 2.5
HOLD_S = 10.0
MIN_HOLD_S = 2.5
DISTANCE_MM = list(CONTACT_SWITCH_DISTANCE_MM)  # the library's, which the in-process loop reads too
NO_OVERSHOOT_N = 0.05  # smoothed force above the target by less than this counts as no overshoot
PAPER = {"settling_time_s": "~0.8", "settling_up_s": "~0.8", "rms_error_n": "0.21", "overshoot_n": "0 (none)",
         "duty_range_pct": "45-55", "duty_band_pct": "~10"}


def one_repetition(sup: Supervisor, finger: int, profile: str, hold_s: float, rep: int) -> dict:
    sup.vent_all()
    wait_returned(sup, finger)
    sup.place("spray-can", distance_mm=DISTANCE_MM, trial_seed=sup.seed(),
              text=f"Place a solid object (spray can) about 4 cm from finger {finger}")
    sup.sleep(0.3)
    timeout = sup.cfg.control.approach_max_duty_pct / max(sup.cfg.control.approach_rate_pct_s, 0.1) + 3.0
    with sup.capture() as cap:
        sup.sleep(0.3)
        t_start = cap.mark("approach")
        sup.command(finger, "approach", target_n=TARGET_N, profile=profile)
        t_cmd = time.monotonic()
        sup.wait_for(lambda: sup.control(finger).mode == "force" or
                     (sup.control(finger).mode == "idle" and time.monotonic() - t_cmd > 0.3), timeout)
        if sup.control(finger).mode == "idle":  # a controller safety vent (e.g. stale-state) during approach
            c = sup.control(finger)
            sup.vent_all()
            raise ControllerVented(f"controller went idle during approach: {c.fault or c.event or 'no event'}")
        switched = sup.control(finger).mode == "force"
        if switched:
            sup.sleep(hold_s)
        t_end = cap.now_s()
    sup.vent_all()
    st = cap.arrays("state", finger=finger)
    co = cap.arrays("control", finger=finger)
    du = cap.arrays("duty", finger=finger)
    tr = cap.arrays("truth", finger=finger)
    out = {"rep": rep, "switched": bool(switched)}
    trace = {"st": st, "du": du, "t_start": t_start, "t_end": t_end}
    if not switched:
        out["error"] = f"no contact within {timeout:.1f} s of approach"
        return {"metrics": out, "trace": trace, "segment": None}
    after = (co["t_s"] >= t_start) & (co["mode"] == "force")
    t_contact = float(co["t_s"][after][0]) if after.any() else float(t_start)
    check_not_vented(co, t_start + 0.05, t_end)
    seg = segment_metrics(st["t_s"], st["force_contact_n"], TARGET_N, t_contact, t_end, 0.0,
                          du["t_s"], du["duty_pct"], tr["t_s"], tr["force_contact_n"])
    pre = (tr["t_s"] >= t_start) & (tr["t_s"] < t_contact)
    forced = M.window(du["t_s"], du["duty_pct"], t_contact, t_end)
    out.update(duty_band_pct=M.duty_band_pct(forced),
               duty_p5_p95_pct=[float(np.percentile(forced, 5)), float(np.percentile(forced, 95))] if forced.size else None,
               contact_time_s=t_contact - t_start,
               duty_at_contact_pct=float(np.interp(t_contact, du["t_s"], du["duty_pct"])) if du["t_s"].size else None,
               force_at_switch_n=float(np.interp(t_contact, st["t_s"], st["force_contact_n"])),
               max_true_force_before_switch_n=float(tr["force_contact_n"][pre].max()) if pre.any() else None,
               max_true_force_n=float(tr["force_contact_n"][tr["t_s"] >= t_start].max()) if tr["t_s"].size else None)
    trace["t_contact"] = t_contact
    return {"metrics": out, "trace": trace, "segment": seg}


def run(sup: Supervisor, results, args: ContactSwitchConfig) -> None:
    finger = args.finger
    reps = args.reps or (3 if sup.duration_scale >= 1.0 else 1)  # short runs: 1
    hold_s = sup.scaled(HOLD_S, MIN_HOLD_S)
    profiles = profiles_to_run(sup, args)
    c = sup.cfg.control
    m = results.metrics
    m.update({"finger": finger, "reps": reps, "hold_s": hold_s, "target_n": TARGET_N, "object": "spray-can",
              "distance_mm": DISTANCE_MM, "settling_band": SETTLING_BAND, "profiles_run": profiles,
              "approach_rate_pct_s": c.approach_rate_pct_s, "approach_start_duty_pct": c.approach_start_duty_pct,
              "plot_prefix": "contact-switch"})
    m["calibration"] = ensure_calibrated(sup, results, [finger])
    prog = Progress(reps * len(profiles), "contact-switch", stop=sup.stop)
    m["profiles"] = {}
    for prof in profiles:
        kp, ki = sup.gains(prof)
        runs, retries = [], []
        for r in range(reps):
            rr = with_retries(lambda: one_repetition(sup, finger, prof, hold_s, r + 1), prog,
                              f"{prof} rep {r + 1}", retries, sup, [finger])
            runs.append(rr)
            s = rr["segment"] or {}
            prog.step(f"{prof} rep {r + 1}: contact after {_fmt(rr['metrics'].get('contact_time_s'), 's', 2)}, "
                      f"settles in {_fmt(s.get('settling_time_s'), 's')}, RMS {_fmt(s.get('rms_error_n'), 'N')}, "
                      f"overshoot {_fmt(s.get('overshoot_n'), 'N')}")
        segs = [rr["segment"] for rr in runs if rr["segment"] is not None]
        per_rep = []
        for rr in runs:
            one = dict(rr["metrics"])
            if rr["segment"] is not None:
                p1 = pool([dict(rr["segment"])])
                one.update({k: v for k, v in p1.items() if k != "n_segments"})
            per_rep.append(one)
        pooled = pool(segs)
        cts = [r["contact_time_s"] for r in per_rep if r.get("contact_time_s") is not None]
        bands = [r.get("duty_band_pct") for r in per_rep]
        pooled.update(duty_band_pct=M.median_or_none(bands),
                      duty_band_range_pct=[min(b for b in bands if b is not None), max(b for b in bands if b is not None)]
                      if any(b is not None for b in bands) else None)
        pooled.update(kp=kp, ki=ki, law=sup.law(prof), repetitions=per_rep, retries=retries, contact_time_s=float(np.median(cts)) if cts else None,
                      switched_all=all(r["switched"] for r in per_rep),
                      no_overshoot=bool(per_rep) and all((r.get("overshoot_n") or 0.0) < NO_OVERSHOOT_N
                                                         for r in per_rep if r.get("switched")),
                      no_overshoot_threshold_n=NO_OVERSHOOT_N)
        m["profiles"][prof] = pooled
        ok = [rr for rr in runs if rr["segment"] is not None]
        if ok:
            tr = ok[0]["trace"]
            t0 = tr["t_start"]
            st, du = tr["st"], tr["du"]
            t_c = tr["t_contact"]
            sr = ok[0]["segment"].get("settling_time_s")
            fig = plots.contact_switch(du["t_s"] - t0, du["duty_pct"], st["t_s"] - t0, st["force_contact_n"],
                                       TARGET_N, (t_c - t0, tr["t_end"] - t0),
                                       settle_t=None if sr is None else t_c - t0 + sr,
                                       title=f"Contact switch, finger {finger}, profile {prof} (Kp {kp:g}, Ki {ki:g})")
            results.plot(fig, f"contact-switch-{prof}")
        say(f"[contact-switch] profile {prof}: settling {_fmt(pooled['settling_time_s'], 's')}, RMS "
            f"{_fmt(pooled['rms_error_n'], 'N')}, overshoot {pooled['overshoot_n']:.3f} N, duty "
            f"{_fmt(pooled['duty_range_pct'], '%')}")
    first = profiles[0]
    m["profile"] = first
    m["settling_standard"] = STD_SETTLING
    for k in ("settling_time_s", "settling_time_max_s", "rms_error_n", "overshoot_n", "duty_range_pct",
              "contact_time_s", "steady_state_error_n", "rms_error_true_n", "kp", "ki", "no_overshoot", "law",
              "duty_band_pct", "duty_band_range_pct", *STANDARD_KEYS):
        m[k] = m["profiles"][first].get(k)
    m["per_repetition"] = m["profiles"][first]["repetitions"]
    results.report(report_md(m, "Contact switch: approach, then force control (paper Fig. 9)", finger, PAPER))
