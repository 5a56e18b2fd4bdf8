"""Accuracy of the contact-force estimate (paper section VI-B, Figs. 6 and 7).

Procedure: a scale is placed at distance d from the finger (--finger, default 3);
the finger's duty is raised (duty mode) until the scale reads the reference
(--reference-n, default 2.0 N = the paper's 200 g), held there, and the estimated
contact force F_c = F_m - F_i(bend) is compared with the scale. Then d grows
(--distances, mm) so the reference is reached at larger bend angles.

Sim: the loop closes on the scale reading (sim/truth object_reading_n: on the
realistic plant a kitchen scale, the total normal force at 1 g resolution, whatever
share of it the strip FSR sees). Real hand: the operator reads the scale and types
the reading after each duty step.

Two error measures: every single estimate of the hold against the scale at that
moment (`single_error_rms_n`, `single_error_max_n`: what a controller acts on), and
the hold means (`rms_error_n`, `max_error_n`: the paper's Fig. 7 reads like this).
"""

from __future__ import annotations

import time

import numpy as np

from softhand import contract as C
from softhand.experiment_config import EstimationAccuracyConfig

from .. import plots
from ..framework import Progress, Supervisor, say
from .calibration import ensure_calibrated
from .step_response import wait_returned, with_retries

# the scale reading counts as "at the reference" within this (5 g; the paper: "approximately 2 N").
# The estimate is compared with the scale at the same moments, so it only decides when the hold starts.
TOLERANCE_N = 0.05
TOUCH_N = 0.1  # the approach ramp ends at the first touch ...
APPROACH_LAG_S = 0.3  # ... and backs off by (part of) the duty the chamber's lag carried past it
STEP_S = 0.8  # a staircase step: ~1.5 fill time constants of the realistic chamber (the rest is creep)
DRIFT_WARN_N = 0.2  # a hold whose mean scale reading left the reference by more is flagged in the report
AVG_S = 0.2  # reading averaged over this window (PWM ripple)
HOLD_S = 2.0  # then the estimate and the reading are averaged over this hold
MIN_HOLD_S = 0.6
FAR_MM = 500.0  # the other fingers stay away from the scale


def _distances(finger: int, d: float) -> list[float]:
    out = [FAR_MM] * C.N_FINGERS
    out[finger - 1] = float(d)
    return out


def _hold_and_read(sup: Supervisor, finger: int, duty: float, wait_s: float) -> float:
    """Hold `duty` for wait_s (re-sent every 20 ms, as every duty-mode client must: a controller that
    vented on a stale state takes it up again), then the scale reading averaged over the last AVG_S."""
    t_end = time.monotonic() + wait_s
    vals = []
    while True:
        sup.check()
        co = sup.control(finger)
        if co is not None and co.mode == "idle" and duty > 0.0:
            # the controller vented by itself (a stale state under load): a duty of 0 first re-arms the
            # finger that board-io holds vented until then, then the duty again
            sup.command(finger, "duty", duty_pct=0.0)
        sup.command(finger, "duty", duty_pct=duty)
        now = time.monotonic()
        if now >= t_end - AVG_S:
            vals.append(sup.truth().object_reading_n)
        if now >= t_end and vals:
            return sum(vals) / len(vals)
        sup.sleep(0.02)


def reach_reference_sim(sup: Supervisor, finger: int, ref: float, timeout_s: float = 30.0) -> tuple[bool, float]:
    """Duty mode until the scale reads `ref` within TOLERANCE_N; returns (ok, duty), the duty then held.

    What a careful experimenter does with a slow, hysteretic finger: a fast ramp until the
    first touch (TOUCH_N), back off by part of what the chamber's lag carried past it,
    then a staircase from below: set a duty, let it settle (STEP_S), read the scale, step
    by an under-relaxed secant; when over, go 3 % down (off the unloading branch of the
    silicone's hysteresis) and come up again. A continuous loop on the reading overshoots
    on the realistic chamber (~0.5 s fill) and then limit-cycles on that hysteresis.
    """
    max_duty = sup.cfg.limits.max_duty_pct
    t0 = last = time.monotonic()
    duty = 0.0
    while True:  # approach
        sup.check()
        now = time.monotonic()
        duty = min(duty + 30.0 * (now - last), max_duty)
        last = now
        sup.command(finger, "duty", duty_pct=duty)
        if sup.truth().object_reading_n > TOUCH_N:
            break
        if duty >= max_duty or now - t0 > timeout_s:
            return False, duty
        sup.sleep(0.02)
    duty = max(duty - 30.0 * APPROACH_LAG_S, 0.0)
    prev = None  # the last step below the reference (on the loading branch)
    while time.monotonic() - t0 < timeout_s:
        reading = _hold_and_read(sup, finger, duty, STEP_S)
        if abs(reading - ref) < TOLERANCE_N:
            return True, duty
        if reading > ref:  # over: back down past the silicone's hysteresis, approach again from below
            nxt, prev = duty - 3.0, None
        else:
            if duty >= max_duty:
                return False, duty
            if prev is not None and reading - prev[1] > 0.02 and duty > prev[0]:  # under-relaxed secant
                nxt = duty + float(np.clip(0.8 * (ref - reading) * (duty - prev[0]) / (reading - prev[1]), 0.1, 5.0))
            else:
                nxt = duty + 2.0
            prev = (duty, reading)
        duty = float(np.clip(nxt, 0.0, max_duty))
    return False, duty


def reach_reference_operator(sup: Supervisor, finger: int, ref: float) -> tuple[bool, float, float | None]:
    """Real hand: step the duty, the operator types the scale reading (N, or grams with a 'g')."""
    duty, prev = 20.0, None
    for _ in range(40):
        sup.command(finger, "duty", duty_pct=duty)
        sup.sleep(1.0)
        ans = sup.prompt(f"duty {duty:.1f} %: scale reading? (N, or e.g. '180g'; empty = 0)").strip().lower()
        try:
            reading = float(ans[:-1]) * 9.81e-3 if ans.endswith("g") else float(ans or 0.0)
        except ValueError:
            continue
        if abs(reading - ref) < max(TOLERANCE_N, 0.02 * ref):
            return True, duty, reading
        if prev is not None and reading > prev[1] + 1e-3:
            slope = (reading - prev[1]) / max(duty - prev[0], 1e-3)
            step = float(np.clip((ref - reading) / slope, -5.0, 5.0))
        else:
            step = 3.0 if reading < ref else -2.0
        prev = (duty, reading)
        duty = float(np.clip(duty + step, 0.0, sup.cfg.limits.max_duty_pct))
    return False, duty, None


def run(sup: Supervisor, results, args: EstimationAccuracyConfig) -> None:
    finger = args.finger
    ref = float(args.reference_n)
    dists = list(args.distances)
    hold_s = sup.scaled(HOLD_S, MIN_HOLD_S)
    m = results.metrics
    m.update({"finger": finger, "reference_n": ref, "distances_mm": dists, "hold_s": hold_s,
              "tolerance_n": TOLERANCE_N})
    # a missing model on the sim: a quick calibration, with the scale presses (per-part gain) at full
    # duration (--duration-scale < 1 keeps the run short and skips them)
    m["calibration"] = ensure_calibrated(sup, results, [finger], scale=sup.is_sim and sup.duration_scale >= 1.0)
    prog = Progress(len(dists), "estimation-accuracy", stop=sup.stop)
    rows, failed, singles, retries, holds = [], [], [], [], []
    for d in dists:
        sup.place("scale", distance_mm=_distances(finger, d), trial_seed=sup.seed(), timeout_s=6.0,
                  text=f"Place the scale {d:g} mm from finger {finger} (tare it)")

        def one_distance():
            sup.vent_all()  # also re-arms a finger that board-io holds vented after a controller vent
            wait_returned(sup, finger)
            sup.sleep(0.2)
            with sup.capture() as full:  # raw frames from the free finger on: every model replays them
                if sup.is_sim:
                    ok, duty = reach_reference_sim(sup, finger, ref)
                    operator_reading = None
                else:
                    ok, duty, operator_reading = reach_reference_operator(sup, finger, ref)
                if not ok:
                    return ok, duty, operator_reading, None
                with sup.capture() as cap:
                    if sup.is_sim:
                        _hold_and_read(sup, finger, duty, hold_s)
                    else:
                        sup.sleep(hold_s)
            cap.full = full
            return ok, duty, operator_reading, cap

        ok, duty, operator_reading, cap = with_retries(one_distance, prog, f"d = {d:g} mm", retries)
        if not ok:
            failed.append(d)
            prog.step(f"d = {d:g} mm: the scale never held {ref:g} N (duty {duty:.0f} %): skipped")
            continue
        st = cap.arrays("state", finger=finger)
        tr = cap.arrays("truth")
        reading = float(np.mean(tr["object_reading_n"])) if tr["t_s"].size else operator_reading
        est = float(np.mean(st["force_contact_n"]))
        if tr["t_s"].size:  # each single estimate against the scale at the same moment
            scale_at = np.interp(st["t_s"], tr["t_s"], tr["object_reading_n"])
        else:
            scale_at = np.full(st["t_s"].size, float(reading))
        single = st["force_contact_n"] - scale_at
        singles.append(single)
        holds.append((d, cap, operator_reading))
        row = {"distance_mm": d, "bend_deg": float(np.mean(st["bend_deg"])), "reference_n": float(reading),
               "estimate_n": est, "error_n": est - float(reading), "duty_pct": duty,
               "force_measured_n": float(np.mean(st["force_measured_n"])),
               "force_internal_n": float(np.mean(st["force_internal_n"])),
               "estimate_std_n": float(np.std(st["force_contact_n"])), "n": int(st["t_s"].size),
               "single_error_rms_n": float(np.sqrt(np.mean(single ** 2))) if single.size else None,
               "single_error_max_n": float(np.max(np.abs(single))) if single.size else None}
        if tr["t_s"].size:
            row["true_force_n"] = float(np.mean(tr["force_contact_n"][:, finger - 1]))
        row["reference_drift_n"] = float(reading) - ref
        rows.append(row)
        prog.step(f"d = {d:g} mm: bend {row['bend_deg']:.1f} deg, scale {reading:.3f} N, estimate {est:.3f} N, "
                  f"error {row['error_n']:+.3f} N")
    sup.vent_all()
    m["per_distance"] = rows
    m["retries"] = retries
    m["failed_distances_mm"] = failed
    if rows:
        errs = np.array([r["error_n"] for r in rows])
        m["max_error_n"] = float(np.max(np.abs(errs)))
        m["min_error_n"] = float(np.min(np.abs(errs)))
        m["rms_error_n"] = float(np.sqrt(np.mean(errs ** 2)))
        m["mean_error_n"] = float(np.mean(errs))
        m["hold_error_rms_n"] = m["rms_error_n"]
        m["hold_error_max_n"] = m["max_error_n"]
        allsingle = np.concatenate(singles) if singles else np.zeros(0)
        m["single_error_n_samples"] = int(allsingle.size)
        m["single_error_rms_n"] = float(np.sqrt(np.mean(allsingle ** 2))) if allsingle.size else None
        m["single_error_max_n"] = float(np.max(np.abs(allsingle))) if allsingle.size else None
        m["single_error_p95_n"] = float(np.percentile(np.abs(allsingle), 95)) if allsingle.size else None
        m["bend_range_deg"] = [min(r["bend_deg"] for r in rows), max(r["bend_deg"] for r in rows)]
        compare_models(sup, results, finger, holds, rows)
        results.plot(plots.estimation(rows), "estimation-accuracy")
        results.csv("estimation-accuracy", ("distance_mm", "bend_deg", "reference_n", "estimate_n", "error_n"),
                    [(r["distance_mm"], r["bend_deg"], r["reference_n"], r["estimate_n"], r["error_n"]) for r in rows])
        say(f"[estimation-accuracy] single readings: RMS {m['single_error_rms_n']:.3f} N, max "
            f"{m['single_error_max_n']:.3f} N ({allsingle.size} readings); hold means: max |error| "
            f"{m['max_error_n']:.3f} N, RMS {m['rms_error_n']:.3f} N over {len(rows)} distances")
    else:
        m["max_error_n"] = m["min_error_n"] = m["rms_error_n"] = m["single_error_rms_n"] = m["single_error_max_n"] = None
    lines = ["# Contact-force estimation accuracy (paper Figs. 6-7)", "",
             f"Finger {finger} presses a scale until it reads {ref:g} N (held {hold_s:.1f} s); the estimate "
             f"F_c = F_m - F_i(bend) is compared with the scale reading, each single estimate and the hold mean. "
             f"Seed {results.seed}, sim profile {m.get('sim_profile') or '-'}.", "",
             "| distance (mm) | bend (deg) | scale (N) | estimate (N) | error of mean (N) | single RMS (N) | "
             "single max (N) | F_m (N) | F_i (N) | duty (%) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['distance_mm']:g} | {r['bend_deg']:.1f} | {r['reference_n']:.3f} | {r['estimate_n']:.3f} | "
                     f"{r['error_n']:+.3f} | {r['single_error_rms_n']:.3f} | {r['single_error_max_n']:.3f} | "
                     f"{r['force_measured_n']:.3f} | {r['force_internal_n']:.3f} | {r['duty_pct']:.1f} |")
    if rows:
        lines += ["", f"Single readings: RMS {m['single_error_rms_n']:.3f} N, max {m['single_error_max_n']:.3f} N, "
                      f"p95 {m['single_error_p95_n']:.3f} N over {m['single_error_n_samples']} readings. Hold means: "
                      f"max |error| {m['max_error_n']:.3f} N, min {m['min_error_n']:.3f} N, RMS "
                      f"{m['rms_error_n']:.3f} N. Paper: the error ranges from 0.01 to 0.15 N at most."]
    drifted = [r for r in rows if abs(r["reference_drift_n"]) > DRIFT_WARN_N]
    m["drifted_distances_mm"] = [r["distance_mm"] for r in drifted]
    if drifted:
        lines += ["", "The scale left the reference by more than "
                      f"{DRIFT_WARN_N:g} N during the hold (the finger still moving or creeping at a fixed duty) at: "
                      + ", ".join(f"{r['distance_mm']:g} mm ({r['reference_drift_n']:+.2f} N)" for r in drifted)
                      + ". Their errors still compare the estimate with the scale at the same moments."]
    if failed:
        lines += ["", f"Not reached (beyond the finger's reach at max duty): {', '.join(f'{d:g}' for d in failed)} mm."]
    if m.get("models"):
        lines += ["", models_markdown(m)]
    lines += ["", "Plot: estimation-accuracy.png (Fig. 7)."]
    results.report("\n".join(lines))


# ------------------------------------------------------------------ every model on the same readings


def model_files(cfg, finger: int) -> tuple[dict, object]:
    """{name: CalibrationModel}: every candidate family `calibrate` wrote, and the installed model."""
    from softhand import fitting

    from .calibration import candidate_path

    path = cfg.calibration_path(finger)
    out = {}
    for p in sorted(candidate_path(path, "x").parent.glob(f"{path.stem}.*.json")):
        name = p.name[len(path.stem) + 1:-len(".json")]
        try:
            out[name] = fitting.load_model(p, finger)
        except fitting.ModelFileError as e:
            say(f"[estimation-accuracy] {e}: left out")
    installed = fitting.load_model(path, finger) if path.exists() else None
    return out, installed


def hold_errors(cfg, finger: int, model, cap, operator_reading=None) -> np.ndarray:
    """Each single estimate of `model` during the hold, replayed from the raw frames, minus the scale."""
    from .scale_calibration import replay

    full = cap.full
    frames = full.messages("sensors")
    if not frames:
        return np.zeros(0)
    r = replay(cfg, finger, model, frames)
    t_s = (r["t_ns"] - full.t0_ns) / 1e9
    a, b = (cap.t0_ns - full.t0_ns) / 1e9, (cap.t_end_ns - full.t0_ns) / 1e9
    inside = (t_s >= a) & (t_s <= b)
    tr = full.arrays("truth")
    if tr["t_s"].size:
        scale_at = np.interp(t_s[inside], tr["t_s"], tr["object_reading_n"])
    else:
        scale_at = np.full(int(inside.sum()), float(operator_reading))
    return r["force_contact_n"][inside] - scale_at


def compare_models(sup, results, finger: int, holds: list, rows: list | None = None) -> None:
    """metrics.models.<name>.single_error_{max,rms}_n for every model on the same raw readings, and
    metrics.model_chosen (the family installed in the estimator, which the live estimates used).

    `steady_*`: the same over the holds whose scale stayed within DRIFT_WARN_N of the reference
    (on a loaded machine a hold can sag while the finger re-arms: those readings time the filter's
    lag against a moving scale more than they test a model)."""
    m = results.metrics
    cands, installed = model_files(sup.cfg, finger)
    if installed is None:
        return
    from softhand import force_models as FM
    from softhand.force_models import model_name

    chosen = model_name(installed)
    m["model_chosen"] = chosen
    models = dict(cands)
    if chosen not in models or models[chosen].created_ns != installed.created_ns:
        models[chosen] = installed  # the installed model is what the live estimates used
    drift = {r["distance_mm"]: abs(r["reference_drift_n"]) for r in rows or []}
    steady = [abs(drift.get(d, 0.0)) <= DRIFT_WARN_N for d, _cap, _op in holds]
    m["steady_distances_mm"] = [d for (d, _c, _o), ok in zip(holds, steady) if ok]
    out = {}
    for name, model in models.items():
        errs = [hold_errors(sup.cfg, finger, model, cap, op) for _d, cap, op in holds]
        e = np.concatenate(errs) if errs else np.zeros(0)
        if not e.size:
            continue
        es = [x for x, ok in zip(errs, steady) if ok and x.size]
        es = np.concatenate(es) if es else np.zeros(0)
        st = FM.error_stats(e, seed=results.seed if isinstance(results.seed, int) else 1)
        out[name] = {"single_error_rms_ci95_n": st["rms_ci95_n"], "single_error_max_ci95_n": st["max_ci95_n"],
                     "single_error_max_n": float(np.max(np.abs(e))), "single_error_rms_n": float(np.sqrt(np.mean(e ** 2))),
                     "single_error_p95_n": float(np.percentile(np.abs(e), 95)), "n": int(e.size),
                     "mean_error_n": float(np.mean(e)), "degree": int(model.degree),
                     "gain": float(model.gain or 1.0), "scale_n": int(model.scale_n or 0),
                     "per_distance_rms_n": [float(np.sqrt(np.mean(x ** 2))) if x.size else None for x in errs],
                     "steady_single_error_max_n": float(np.max(np.abs(es))) if es.size else None,
                     "steady_single_error_rms_n": float(np.sqrt(np.mean(es ** 2))) if es.size else None,
                     "steady_n": int(es.size)}
    m["models"] = out
    paper, chosen = out.get("paper"), out.get(m["model_chosen"])
    if paper and chosen:
        m["model_chosen_rms_ratio"] = chosen["single_error_rms_n"] / paper["single_error_rms_n"]
        m["model_target_met"] = bool(chosen["single_error_max_n"] <= TARGET_MAX_N
                                     and m["model_chosen_rms_ratio"] <= TARGET_RMS_RATIO)
    for name, v in out.items():
        say(f"[estimation-accuracy] model {name}{' (chosen)' if name == m['model_chosen'] else ''}: single "
            f"readings RMS {v['single_error_rms_n']:.3f} N, max {v['single_error_max_n']:.3f} N ({v['n']})")


TARGET_MAX_N = 0.08  # issue 19 done-when: the chosen model's single-reading maximum ...
TARGET_RMS_RATIO = 0.5  # ... and at most half the paper model's RMS, on the same readings


def models_markdown(m: dict) -> str:
    """The per-model table (estimation-accuracy report, REPRODUCTION.md, docs/results.md)."""
    models = m.get("models") or {}
    if not models:
        return ""
    chosen = m.get("model_chosen")
    paper = models.get("paper")
    fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    ci = lambda v: "" if not v else f" [{v[0]:.3f}, {v[1]:.3f}]"  # noqa: E731
    L = ["| model | single RMS (N) [95 % CI] | single max (N) [95 % CI] | p95 (N) | mean (N) | RMS / paper | "
         "readings | steady holds: RMS (N) | max (N) | readings |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for name in sorted(models, key=lambda k: (k != "paper", k)):
        v = models[name]
        ratio = v["single_error_rms_n"] / paper["single_error_rms_n"] if paper else float("nan")
        L.append(f"| {name}{' (chosen)' if name == chosen else ''} | {v['single_error_rms_n']:.3f}"
                 f"{ci(v.get('single_error_rms_ci95_n'))} | {v['single_error_max_n']:.3f}"
                 f"{ci(v.get('single_error_max_ci95_n'))} | {v['single_error_p95_n']:.3f} | {v['mean_error_n']:+.3f} | "
                 f"{ratio:.2f} | {v['n']} | {fmt(v.get('steady_single_error_rms_n'))} | "
                 f"{fmt(v.get('steady_single_error_max_n'))} | {v.get('steady_n', '-')} |")
    L += ["", "Intervals: moving-block bootstrap over the single readings (blocks of 30, softhand.force_models."
              "error_stats); the max's interval is the spread between resamples, never above the sample max.",
          "", f"Steady holds: the distances whose scale stayed within {DRIFT_WARN_N:g} N of the reference "
              f"({', '.join(f'{d:g}' for d in m.get('steady_distances_mm') or []) or 'none'} mm)."]
    if "model_target_met" in m:
        c = models[chosen]
        L += ["", f"Target (issue 19): chosen max <= {TARGET_MAX_N:g} N and RMS <= {TARGET_RMS_RATIO:g} x paper: "
                  f"max {c['single_error_max_n']:.3f} N ({'met' if c['single_error_max_n'] <= TARGET_MAX_N else 'not met'}), "
                  f"RMS ratio {m['model_chosen_rms_ratio']:.2f} "
                  f"({'met' if m['model_chosen_rms_ratio'] <= TARGET_RMS_RATIO else 'not met'})."]
    return "\n".join(L)


def beyond_markdown(m: dict) -> str:
    """REPRODUCTION.md "Beyond the paper / Estimation models": every model on the same readings."""
    if not m.get("models"):
        return ""
    n = max(v["n"] for v in m["models"].values())
    return "\n".join([
        "### Estimation models", "",
        f"Finger {m.get('finger', '-')} against the scale at ~{m.get('reference_n', 2.0):g} N, "
        f"{len(m.get('per_distance') or [])} distances, {n} single readings; every model replayed on the same "
        f"raw sensor frames (decision 0023). Chosen by the calibration: `{m.get('model_chosen', '-')}`. "
        f"Sim profile {m.get('sim_profile') or '-'}.", "",
        models_markdown(m)])
