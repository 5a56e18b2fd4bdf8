"""Force-control step response (paper section VI-C, Fig. 8).

Procedure per repetition: the finger (--finger, default 3) is actuated in duty
mode until its chamber holds 65 kPa, which brings it into contact with a solid
object (the spray can, placed close); then the force target steps 0 -> 3 N
(force mode), is held 60 s (x --duration-scale), steps to 2 N and is held again;
then the finger is vented. 5 repetitions (--reps). With no --gains it runs the
hand's own gain profile and the paper's (Kp 10, Ki 1.5) and reports both.

Metrics (per step, then pooled), standard definitions (softhand.metrics): settling
time = last entry into +-5 % (and +-2 %) of the step size, up- and down-steps
apart, on the estimate and on the sim's truth; RMS error over the whole hold and
after settling, against the truth and the estimate; overshoot on the truth. The
project's earlier figures stay beside them: settling of the 100 ms moving average
into max(0.1 N, 2 % of the target), RMS after that, overshoot (same smoothing),
steady-state error (mean over the last quarter of the segment), duty range after
settling.
"""

from __future__ import annotations

import math
import time

import numpy as np

from softhand import metrics as M
from softhand.experiment_config import StepResponseConfig

from .. import plots
from ..framework import Progress, Supervisor, profiles_to_run, say
from .calibration import ensure_calibrated

PRESSURE_KPA = 65.0
STEPS_N = (3.0, 2.0)
HOLD_S = 60.0
MIN_HOLD_S = 2.0
CAN_DISTANCE_MM = None  # the scene default: the can is touched at ~40 % duty, 65 kPa presses it ~1 N
BAND_N = 0.1
BAND_FRAC = 0.02
SMOOTH_S = 0.1
SETTLING_BAND = (f"±max({BAND_N} N, {BAND_FRAC * 100:g} % of the target) around the target, on the "
                 f"{SMOOTH_S * 1000:.0f} ms centred moving average of the estimated contact force; settled = inside and "
                 "staying inside until the end of the segment; time from the set-point command")


# ------------------------------------------------------------------ analysis (pure)


def band_for(target: float) -> float:
    return max(BAND_N, BAND_FRAC * abs(target))


def moving_average(t: np.ndarray, y: np.ndarray, window_s: float = SMOOTH_S) -> np.ndarray:
    """Centred moving average over `window_s` (time based: tolerates irregular samples; no lag)."""
    if y.size == 0:
        return y
    c = np.concatenate([[0.0], np.cumsum(y)])
    lo = np.searchsorted(t, t - window_s / 2, side="left")
    hi = np.searchsorted(t, t + window_s / 2, side="right")
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


STD_BANDS = ((0.05, "5pct"), (0.02, "2pct"))
#: the pooled standard metrics copied to the top level of results.json (for the run's first profile)
STANDARD_KEYS = tuple(f"settling_{d}{s}{b}{r}" for d in ("up", "down") for s in ("", "_truth") for b in ("", "_2pct")
                      for r in ("_s", "_range_s", "_settled")) + (
    "rms_hold_n", "rms_settled_n", "rms_hold_truth_n", "rms_settled_truth_n", "overshoot_truth_n",
    "overshoot_truth_final_n", "steady_state_error_truth_n")
STD_SETTLING = ("last entry into ±5 % (also ±2 %) of the step size (set-point change), raw samples, time from the "
                "set-point command, up- and down-steps apart; the estimate about the set-point, the sim's true force "
                "about its own final value (mean of the segment's last quarter; final - set-point is reported as "
                "steady_state_error_truth_n)")


def standard_segment(t, force, true_t, true_f, target: float, prev_target: float, t_cmd: float,
                     t_end: float) -> dict:
    """Standard metrics of one segment (softhand.metrics) on the estimate and, when given, the truth."""
    out = {"direction": "up" if target >= prev_target else "down", "step_n": float(target - prev_target)}
    sigs = {"": (t, force)}
    if true_f is not None and len(true_f):
        sigs["_truth"] = (true_t, true_f)
    for suffix, (tt, yy) in sigs.items():
        tt, yy = np.asarray(tt, float), np.asarray(yy, float)
        # the estimate settles about the set-point; the truth about its own final value (textbook), its
        # distance from the set-point being the steady-state error the estimator leaves
        centre = None
        if suffix:
            centre = M.final_value(tt, yy, t_cmd, t_end)
            out["final_truth_n"] = centre
            out["steady_state_error_truth_n"] = None if centre is None else float(centre - target)
        for frac, tag in STD_BANDS:
            out[f"settling{suffix}_{tag}_s"] = M.settling_time_s(tt, yy, t_cmd, prev_target, target, frac, t_end,
                                                                 centre)
        hold = M.window(tt, yy, t_cmd, t_end)
        out[f"rms_hold{suffix}_n"] = M.rms_error(hold, target)
        out[f"n_hold{suffix}"] = int(hold.size)
        st = out[f"settling{suffix}_5pct_s"]
        settled = M.window(tt, yy, t_cmd + st, t_end) if st is not None else np.zeros(0)
        out[f"rms_settled{suffix}_n"] = M.rms_error(settled, target)
        out[f"n_settled{suffix}"] = int(settled.size)
        out[f"overshoot{suffix}_std_n"] = M.overshoot(hold, prev_target, target)
    if "_truth" in sigs:
        out["overshoot_truth_n"] = out.pop("overshoot_truth_std_n")  # beyond the set-point (what the object feels)
        fv = out.get("final_truth_n")
        out["overshoot_truth_final_n"] = (M.overshoot(M.window(true_t, true_f, t_cmd, t_end), prev_target, fv)
                                          if fv is not None else None)  # beyond its final value (textbook)
    return out


def segment_metrics(t, force, target: float, t_cmd: float, t_end: float, prev_target: float,
                    duty_t=None, duty=None, true_t=None, true_f=None) -> dict:
    """Metrics of one set-point segment [t_cmd, t_end) of a force trace."""
    std = standard_segment(t, force, true_t, true_f, target, prev_target, t_cmd, t_end)
    t = np.asarray(t, float)
    force = np.asarray(force, float)
    sel = (t >= t_cmd) & (t < t_end)
    ts, fs = t[sel], force[sel]
    band = band_for(target)
    out = {"target_n": float(target), "from_n": float(prev_target), "band_n": band, "n": int(ts.size),
           "duration_s": float(t_end - t_cmd)}
    out.update(std)
    if ts.size < 3:
        out.update(settled=False, settling_time_s=None)
        return out
    sm = moving_average(ts, fs)
    outside = np.abs(sm - target) > band
    if not outside.any():
        k = 0
    elif outside[-1]:
        k = None
    else:
        k = int(np.nonzero(outside)[0][-1]) + 1
    up = target >= prev_target
    over = (sm - target) if up else (target - sm)
    out["overshoot_n"] = float(max(0.0, over.max()))
    tail = ts >= ts[0] + 0.75 * (ts[-1] - ts[0])
    out["steady_state_error_n"] = float(np.mean(fs[tail] - target))
    if k is None:
        out.update(settled=False, settling_time_s=None)
        err = fs[tail] - target
    else:
        out.update(settled=True, settling_time_s=float(ts[k] - t_cmd))
        err = fs[k:] - target
        t_settle = ts[k]
        if duty is not None and len(duty):
            dt_, dd = np.asarray(duty_t, float), np.asarray(duty, float)
            ds = dd[(dt_ >= t_settle) & (dt_ < t_end)]
            if ds.size:
                out["duty_range_pct"] = [float(np.percentile(ds, 5)), float(np.percentile(ds, 95))]
                out["duty_minmax_pct"] = [float(ds.min()), float(ds.max())]
                out["duty_mean_pct"] = float(ds.mean())
        if true_f is not None and len(true_f):
            tt, tf = np.asarray(true_t, float), np.asarray(true_f, float)
            ts_ = tf[(tt >= t_settle) & (tt < t_end)]
            if ts_.size:
                out["rms_error_true_n"] = float(np.sqrt(np.mean((ts_ - target) ** 2)))
                out["mean_true_n"] = float(ts_.mean())
    out["rms_error_n"] = float(np.sqrt(np.mean(err ** 2))) if err.size else None
    out["_err"] = err  # pooled by the caller, removed before writing
    return out


def pool(segments: list[dict]) -> dict:
    """Pooled metrics over segments (RMS over all after-settling samples)."""
    errs = [s.pop("_err") for s in segments if "_err" in s]
    allerr = np.concatenate(errs) if errs else np.zeros(0)
    st = [s["settling_time_s"] for s in segments if s.get("settling_time_s") is not None]
    duty_lo = [s["duty_range_pct"][0] for s in segments if "duty_range_pct" in s]
    duty_hi = [s["duty_range_pct"][1] for s in segments if "duty_range_pct" in s]
    true_rms = [s["rms_error_true_n"] for s in segments if "rms_error_true_n" in s]
    out = {
        "rms_error_n": float(np.sqrt(np.mean(allerr ** 2))) if allerr.size else None,
        "settling_time_s": float(np.median(st)) if st else None,
        "settling_time_max_s": float(max(st)) if st else None,
        "settled_all": all(s.get("settled") for s in segments) and bool(segments),
        "overshoot_n": float(max((s.get("overshoot_n", 0.0) for s in segments), default=0.0)),
        "steady_state_error_n": float(np.mean([abs(s["steady_state_error_n"]) for s in segments
                                               if "steady_state_error_n" in s])) if segments else None,
        "duty_range_pct": [float(min(duty_lo)), float(max(duty_hi))] if duty_lo else None,
        "rms_error_true_n": float(np.sqrt(np.mean(np.square(true_rms)))) if true_rms else None,
        "n_segments": len(segments),
    }
    out.update(pool_standard(segments))
    return out


def _median_unsettled_inf(values: list) -> float | None:
    """Median where a step that never settled counts as infinitely slow (None when that is the median)."""
    if not values:
        return None
    v = sorted(math.inf if x is None else float(x) for x in values)
    mid = (v[(len(v) - 1) // 2], v[len(v) // 2])
    return None if any(math.isinf(x) for x in mid) else float(0.5 * (mid[0] + mid[1]))


def pool_standard(segments: list[dict]) -> dict:
    """Up- and down-step settling (median, [min, max], settled count), pooled RMS, worst overshoot."""
    out = {}
    for d in ("up", "down"):
        segs = [s for s in segments if s.get("direction") == d]
        for suffix in ("", "_truth"):
            for _, tag in STD_BANDS:
                vals = [s.get(f"settling{suffix}_{tag}_s") for s in segs if f"settling{suffix}_{tag}_s" in s]
                name = f"settling_{d}{suffix}" + ("" if tag == "5pct" else f"_{tag}") + "_s"
                out[name] = _median_unsettled_inf(vals)
                ok = [v for v in vals if v is not None]
                out[name[:-2] + "_range_s"] = [float(min(ok)), float(max(ok))] if ok else None
                out[name[:-2] + "_settled"] = [len(ok), len(vals)]
    for suffix in ("", "_truth"):
        for kind in ("hold", "settled"):
            out[f"rms_{kind}{suffix}_n"] = M.pooled_rms([(s.get(f"rms_{kind}{suffix}_n"), s.get(f"n_{kind}{suffix}", 0))
                                                         for s in segments])
    for k in ("overshoot_truth_n", "overshoot_truth_final_n"):
        ov = [s[k] for s in segments if s.get(k) is not None]
        out[k] = float(max(ov)) if ov else None
    sse = [abs(s["steady_state_error_truth_n"]) for s in segments if s.get("steady_state_error_truth_n") is not None]
    out["steady_state_error_truth_n"] = float(np.mean(sse)) if sse else None
    return out


# ------------------------------------------------------------------ hand procedures


class ControllerVented(RuntimeError):
    """The finger-controller went idle by itself during a segment (a safety trip, e.g. stale-state)."""


MAX_RETRIES = 2


def check_not_vented(co: dict, t_from: float, t_to: float) -> None:
    """Raise ControllerVented when the controller left force/approach mode in [t_from, t_to)."""
    sel = (co["t_s"] >= t_from) & (co["t_s"] < t_to)
    idle = sel & (co["mode"] == "idle")
    if idle.any():
        k = int(np.nonzero(idle)[0][0])
        ev = [e for e in co["event"][sel] if e] + [f for f in co["fault"][sel] if f]
        raise ControllerVented(f"controller went idle at t={co['t_s'][k]:.2f} s: "
                               + ("; ".join(dict.fromkeys(ev)) or "no event"))


def with_retries(fn, prog, label: str, retries: list, sup: Supervisor | None = None, fingers=()):
    """Run one repetition; a controller safety vent (machine stall) repeats it, at most MAX_RETRIES times,
    each in `retries`. With `sup`, a latched vent (saturation: a target beyond the duty cap) is reset first."""
    for attempt in range(MAX_RETRIES + 1):
        try:
            return fn()
        except ControllerVented as e:
            retries.append(f"{label}: {e}")
            prog.note(f"{label}: {e}; repeating" if attempt < MAX_RETRIES else f"{label}: {e}; giving up")
            if attempt == MAX_RETRIES:
                raise
            latched = [i for i in fingers if sup is not None and (c := sup.control(i)) is not None and c.fault]
            for i in latched:
                sup.command(i, "reset")
            if latched:
                sup.wait_for(lambda: all(not sup.control(i).fault for i in latched), 2.0)


def wait_returned(sup: Supervisor, *fingers: int, timeout_s: float = 3.0) -> None:
    sup.wait_for(lambda: all(sup.state(i).bend_deg < 2.0 and (sup.pressure_kpa(i) or 0.0) < 3.0 for i in fingers),
                 timeout_s)


def hold_pressure(sup: Supervisor, fingers: list[int], kpa: float, timeout_s: float = 4.0) -> dict[int, float]:
    """Duty mode, closed loop on the chamber pressure of every finger at once until each holds `kpa`;
    returns {finger: duty}."""
    max_duty = sup.cfg.limits.max_duty_pct
    duty = {i: 0.0 for i in fingers}
    reached = {i: False for i in fingers}
    t0 = time.monotonic()
    inside_since = None
    ramp_rate = 80.0  # %/s until the pressure first reaches the target
    last = t0
    while True:
        sup.check()
        now = time.monotonic()
        dt, last = now - last, now
        inside = True
        for i in fingers:
            p = sup.pressure_kpa(i) or 0.0
            if not reached[i]:
                duty[i] = min(duty[i] + ramp_rate * dt, max_duty)
                reached[i] = p >= kpa
            else:
                duty[i] = float(np.clip(duty[i] + 4.0 * (kpa - p) * dt, 0.0, max_duty))  # %/s per kPa
            sup.command(i, "duty", duty_pct=duty[i])
            inside &= abs(p - kpa) < 2.0
        if inside:
            inside_since = inside_since or now
            if now - inside_since > 0.3:
                break
        else:
            inside_since = None
        if now - t0 > timeout_s:
            break
        sup.sleep(0.02)
    return duty


def one_repetition_many(sup: Supervisor, assign: dict[int, str], hold_s: float, distance_mm, rep: int) -> dict:
    """One repetition on every finger of `assign` ({finger: gain profile}) at once: each presses the can
    (its own contact: the fingers do not load each other on a rigid object), steps 0 -> 3 -> 2 N with
    its own profile. Returns {finger: repetition result}."""
    fingers = sorted(assign)
    sup.vent_all()
    wait_returned(sup, *fingers)
    who = ", ".join(str(i) for i in fingers)
    sup.place("spray-can", distance_mm=distance_mm, trial_seed=sup.seed(),
              text=f"Place a solid object (spray can) against finger(s) {who}")
    with sup.capture() as cap:
        t_start = cap.mark("duty to 65 kPa")
        duty65 = hold_pressure(sup, fingers, PRESSURE_KPA)
        sup.wait_for(lambda: all(sup.state(i).contact for i in fingers), 2.0)
        contact = {i: bool(sup.state(i).contact) for i in fingers}
        f0 = {i: sup.state(i).force_contact_n for i in fingers}
        cmds = []
        for target in STEPS_N:
            cmds.append((cap.mark(f"force {target:g} N"), target))
            for i in fingers:
                sup.command(i, "force", target_n=target, profile=assign[i])
            sup.sleep(hold_s)
        t_end = cap.now_s()
    sup.vent_all()
    out = {}
    for finger in fingers:
        st = cap.arrays("state", finger=finger)
        du = cap.arrays("duty", finger=finger)
        tr = cap.arrays("truth", finger=finger)
        check_not_vented(cap.arrays("control", finger=finger), cmds[0][0] + 0.05, t_end)
        segs = []
        prev = 0.0
        for k, (t_cmd, target) in enumerate(cmds):
            t_next = cmds[k + 1][0] if k + 1 < len(cmds) else t_end
            segs.append(segment_metrics(st["t_s"], st["force_contact_n"], target, t_cmd, t_next, prev,
                                        du["t_s"], du["duty_pct"], tr["t_s"], tr["force_contact_n"]))
            prev = target
        trace = {"t": st["t_s"], "force": st["force_contact_n"], "duty_t": du["t_s"], "duty": du["duty_pct"],
                 "true_t": tr["t_s"], "true": tr["force_contact_n"], "cmds": cmds, "t_start": t_start,
                 "t_end": t_end}
        out[finger] = {"rep": rep, "finger": finger, "duty_65kpa_pct": duty65[finger],
                       "contact_at_65kpa": contact[finger], "force_at_65kpa_n": f0[finger], "segments": segs,
                       "_trace": trace}
    return out


#: with --parallel-profiles, the second gain profile runs on this finger while the first runs on --finger
PARALLEL_FINGER = {1: 2, 2: 1, 3: 2}


def finger_plan(finger: int, profiles: list[str], parallel: bool) -> list[dict[int, str]]:
    """The order of work: a list of {finger: profile} rounds; each round runs `reps` repetitions.
    Sequential (the default): every profile on `finger`, one after the other. Parallel: every profile
    in one round, the first on `finger`, the second on PARALLEL_FINGER[finger] (at most two)."""
    if not parallel or len(profiles) < 2:
        return [{finger: p} for p in profiles]
    if len(profiles) > 2:
        raise ValueError(f"--parallel-profiles runs at most two profiles at once, got {profiles}")
    return [{finger: profiles[0], PARALLEL_FINGER[finger]: profiles[1]}]


def run(sup: Supervisor, results, args: StepResponseConfig) -> None:
    finger = args.finger
    reps = args.reps
    hold_s = sup.scaled(HOLD_S, MIN_HOLD_S)
    distance = CAN_DISTANCE_MM
    profiles = profiles_to_run(sup, args)
    rounds = finger_plan(finger, profiles, args.parallel_profiles)
    m = results.metrics
    m.update({"finger": finger, "reps": reps, "hold_s": hold_s, "steps_n": list(STEPS_N),
              "pressure_kpa": PRESSURE_KPA, "settling_band": SETTLING_BAND, "object": "spray-can",
              "distance_mm": distance, "profiles_run": profiles,
              "parallel_profiles": any(len(rd) > 1 for rd in rounds),
              "profile_fingers": {p: f for rd in rounds for f, p in rd.items()}})
    m["calibration"] = ensure_calibrated(sup, results, sorted({f for rd in rounds for f in rd}))
    prog = Progress(reps * len(profiles), "step-response", stop=sup.stop)
    m["profiles"] = {}
    by_prof: dict[str, list] = {p: [] for p in profiles}
    retries: dict[str, list] = {}  # per profile: the retries of its round (shared by the profiles of a round)
    for rd in rounds:
        label = " + ".join(f"{p} (finger {f})" for f, p in rd.items()) if len(rd) > 1 else next(iter(rd.values()))
        round_retries: list = []
        retries.update({p: round_retries for p in rd.values()})
        for r in range(reps):
            got = with_retries(lambda: one_repetition_many(sup, rd, hold_s, distance, r + 1), prog,
                               f"{label} rep {r + 1}", round_retries, sup, list(rd))
            for f, prof in rd.items():
                rr = got[f]
                by_prof[prof].append(rr)
                s1 = rr["segments"][0]
                prog.step(f"{prof} rep {r + 1} (finger {f}): 3 N settles in {_fmt(s1.get('settling_time_s'), 's')}, "
                          f"RMS {_fmt(s1.get('rms_error_n'), 'N')}; 2 N settles in "
                          f"{_fmt(rr['segments'][1].get('settling_time_s'), 's')}")
    for prof in profiles:
        kp, ki = sup.gains(prof)
        reps_out = by_prof[prof]
        pf = reps_out[0]["finger"]
        allsegs = [s for rr in reps_out for s in rr["segments"]]
        per_rep = []
        for rr in reps_out:
            segs = [dict(s) for s in rr["segments"]]
            pr = pool(segs)
            pr.update(rep=rr["rep"], finger=rr["finger"], duty_65kpa_pct=rr["duty_65kpa_pct"],
                      force_at_65kpa_n=rr["force_at_65kpa_n"], contact_at_65kpa=rr["contact_at_65kpa"],
                      segments=[{k: v for k, v in s.items() if k != "_err"} for s in segs])
            per_rep.append(pr)
        pooled = pool(allsegs)
        pooled.update(kp=kp, ki=ki, law=sup.law(prof), finger=pf, repetitions=per_rep, retries=retries[prof])
        m["profiles"][prof] = pooled
        tr = reps_out[0]["_trace"]
        t0 = tr["cmds"][0][0] - 1.0
        sel = tr["t"] >= t0
        fig = plots.step_response(tr["t"][sel] - t0 - 1.0, tr["force"][sel], plots.target_trace(tr["t"][sel], tr["cmds"]),
                                  duty=(tr["duty_t"][tr["duty_t"] >= t0] - t0 - 1.0, tr["duty"][tr["duty_t"] >= t0]),
                                  true_force=(tr["true_t"][tr["true_t"] >= t0] - t0 - 1.0,
                                              tr["true"][tr["true_t"] >= t0]) if sup.is_sim else None,
                                  title=f"Step response, finger {pf}, profile {prof} (Kp {kp:g}, Ki {ki:g})")
        results.plot(fig, f"step-response-{prof}")
        say(f"[step-response] profile {prof} (finger {pf}): RMS {_fmt(pooled['rms_error_n'], 'N')}, settling "
            f"{_fmt(pooled['settling_time_s'], 's')} (max {_fmt(pooled['settling_time_max_s'], 's')}), overshoot "
            f"{pooled['overshoot_n']:.3f} N")
    first = profiles[0]
    m["profile"] = first
    m["settling_standard"] = STD_SETTLING
    for k in ("rms_error_n", "settling_time_s", "settling_time_max_s", "overshoot_n", "steady_state_error_n",
              "duty_range_pct", "rms_error_true_n", "kp", "ki", "law", *STANDARD_KEYS):
        m[k] = m["profiles"][first].get(k)
    m["per_repetition"] = m["profiles"][first]["repetitions"]
    results.report(report_md(m, "Step response (paper Fig. 8)", finger, PAPER_STEP))


PAPER_STEP = {"rms_error_n": "0.1", "settling_time_s": "~0.4", "settling_up_s": "~0.4", "overshoot_n": "-",
              "duty_range_pct": "-", "law": "eq. 5, \"added to the current duty\""}


def _fmt(v, unit="", nd=3):
    if v is None:
        return "n/a"
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple)):
        return "-".join(f"{x:.0f}" for x in v) + (f" {unit}" if unit else "")
    return f"{v:.{nd}f}" + (f" {unit}" if unit else "")


def report_md(m: dict, title: str, finger: int, paper: dict) -> str:
    profs = list(m["profiles"])
    lines = [f"# {title}", "", f"Finger {finger}; settling band: {m['settling_band']}. Standard settling: "
             f"{STD_SETTLING}.", ""]
    if "steps_n" in m:
        lines.append(f"Per repetition: duty mode to {m['pressure_kpa']:g} kPa against the {m['object']}, then force "
                     f"targets {' -> '.join(f'{s:g}' for s in m['steps_n'])} N, {m['hold_s']:.1f} s each; "
                     f"{m['reps']} repetitions per profile.")
    else:
        lines.append(f"Approach from {m.get('approach_start_duty_pct', 0):g} % duty at "
                     f"{m.get('approach_rate_pct_s', 0):g} %/s until contact, then force control to "
                     f"{m['target_n']:g} N for {m['hold_s']:.1f} s; {m['reps']} repetitions per profile.")
    lines += ["", "| metric | " + " | ".join(f"{p} (Kp {m['profiles'][p]['kp']:g}, Ki {m['profiles'][p]['ki']:g})"
                                             for p in profs) + " | paper |",
              "|---|" + "---|" * (len(profs) + 1)]
    rows = [("RMS error after settling (N)", "rms_error_n", 3), ("settling time, median (s)", "settling_time_s", 3),
            ("settling time, max (s)", "settling_time_max_s", 3), ("overshoot (N)", "overshoot_n", 3),
            ("steady-state error, mean abs (N)", "steady_state_error_n", 3),
            ("duty range after settling, p5-p95 (%)", "duty_range_pct", 0),
            ("RMS error of the true force (sim) (N)", "rms_error_true_n", 3)]
    if "contact_time_s" in m["profiles"][profs[0]]:
        rows.insert(0, ("time to contact (s)", "contact_time_s", 2))
    rows += [("law (eq. 5 reading)", "law", 0),
             ("settling up-step ±5 %, estimate, median (s)", "settling_up_s", 3),
             ("settling up-step ±5 %, truth, median (s)", "settling_up_truth_s", 3),
             ("settling up-step ±2 %, estimate, median (s)", "settling_up_2pct_s", 3),
             ("settling up-step ±2 %, truth, median (s)", "settling_up_truth_2pct_s", 3),
             ("settling down-step ±5 %, estimate, median (s)", "settling_down_s", 3),
             ("settling down-step ±5 %, truth, median (s)", "settling_down_truth_s", 3),
             ("settling down-step ±2 %, estimate, median (s)", "settling_down_2pct_s", 3),
             ("settling down-step ±2 %, truth, median (s)", "settling_down_truth_2pct_s", 3),
             ("RMS error over the hold, estimate (N)", "rms_hold_n", 3),
             ("RMS error over the hold, truth (N)", "rms_hold_truth_n", 3),
             ("RMS error after ±5 % settling, estimate (N)", "rms_settled_n", 3),
             ("RMS error after ±5 % settling, truth (N)", "rms_settled_truth_n", 3),
             ("overshoot beyond the set-point, truth (N)", "overshoot_truth_n", 3),
             ("overshoot beyond the final value, truth (N)", "overshoot_truth_final_n", 3),
             ("steady-state error of the truth, mean abs (N)", "steady_state_error_truth_n", 3),
             ("duty band while force-controlled, p95 - p5 (% points)", "duty_band_pct", 1)]
    rows = [r for r in rows if any(m["profiles"][p].get(r[1]) is not None for p in profs) or r[1] in paper]
    for label, key, nd in rows:
        cells = [_fmt(m["profiles"][p].get(key), "", nd) for p in profs]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {paper.get(key, '-')} |")
    lines += ["", "Per repetition (first profile):", ""]
    reps = m["profiles"][profs[0]]["repetitions"]
    lines += ["| rep | RMS (N) | settling median (s) | overshoot (N) | duty range (%) | settling up ±5 % truth (s) | "
              "settling down ±5 % truth (s) | overshoot truth (N) |", "|---|---|---|---|---|---|---|---|"]
    for r in reps:
        lines.append(f"| {r['rep']} | {_fmt(r.get('rms_error_n'))} | {_fmt(r.get('settling_time_s'))} | "
                     f"{_fmt(r.get('overshoot_n'))} | {_fmt(r.get('duty_range_pct'))} | "
                     f"{_fmt(r.get('settling_up_truth_s'))} | {_fmt(r.get('settling_down_truth_s'))} | "
                     f"{_fmt(r.get('overshoot_truth_n'))} |")
    lines += ["", "Plots: " + ", ".join(f"{m.get('plot_prefix', 'step-response')}-{p}.png" for p in profs) + "."]
    return "\n".join(lines)
