"""`softhand calibrate --scale`: per-part gain calibration against a reference scale (issue 19.1).

Each selected finger presses the (simulated or real) kitchen scale at a few distances, in a
staircase of duty that stops at a few forces (PRESS_TARGETS_N). Every raw sensor frame of the
presses is replayed through the estimator's own pipeline (softhand.estimator) with each
candidate family's uncorrected model, and `softhand.force_models.fit_scale_correction` fits the
family's gain, offset, flattened-strip share and creep against the scale at the same moments.
The family is then chosen on held-out error: each press distance is left out in turn.

The distances lie between those the estimation-accuracy experiment uses, and these are separate
readings in a separate run: the accuracy experiment never sees a reading it was fitted on.

Sim: the scale is sim/truth `object_reading_n` (1 g resolution). Real hand: the operator types the
scale reading at each step (N, or grams with a `g`).
"""

from __future__ import annotations

import copy
import math
import time

import numpy as np

from softhand import contract as C
from softhand import force_models as FM

from ..framework import Supervisor, say

SCALE_DISTANCES_MM = (22.5, 37.5, 52.5)  # between the accuracy experiment's 20..55 mm steps
PRESS_TARGETS_N = (0.6, 1.4, 2.4, 3.4)  # a few forces around the 2 N reference, loading ...
RELEASE_TARGETS_N = (2.4, 1.4)  # ... then unloading (the strip's hysteresis branch)
STEP_PCT = 1.0  # duty step of the staircase ...
STEP_S = 0.3  # ... every this long until the scale passes the next target
HOLD_S = 1.2  # then, once settled, held and kept
SETTLE_N = 0.03  # settled: two successive 0.3 s means of the scale within this
STEADY_SD_N = 0.08  # a kept window whose scale readings spread more (still moving) is dropped
FAR_MM = 500.0


def _distances(finger: int, d: float) -> list[float]:
    out = [FAR_MM] * C.N_FINGERS
    out[finger - 1] = float(d)
    return out


def _send(sup: Supervisor, finger: int, duty: float) -> None:
    co = sup.control(finger)
    if co is not None and co.mode == "idle" and duty > 0.0:
        sup.command(finger, "duty", duty_pct=0.0)  # re-arm a finger board-io holds vented
    sup.command(finger, "duty", duty_pct=duty)


def _hold(sup: Supervisor, finger: int, duty: float, hold_s: float) -> None:
    t_end = time.monotonic() + hold_s
    while time.monotonic() < t_end:
        sup.check()
        _send(sup, finger, duty)
        sup.sleep(0.02)


def _settle(sup: Supervisor, finger: int, duty: float, max_s: float = 3.0) -> None:
    """Hold until the scale reading stops moving (two 0.3 s means within SETTLE_N), at most max_s."""
    t_end = time.monotonic() + max_s
    prev = None
    while time.monotonic() < t_end:
        vals = []
        t_chunk = time.monotonic() + 0.3
        while time.monotonic() < t_chunk:
            sup.check()
            _send(sup, finger, duty)
            vals.append(sup.truth().object_reading_n)
            sup.sleep(0.02)
        mean = sum(vals) / len(vals)
        if prev is not None and abs(mean - prev) < SETTLE_N:
            return
        prev = mean


def _window(sup: Supervisor, cap, finger: int, duty: float, windows: list) -> None:
    _settle(sup, finger, duty)
    t_a = cap.now_s()
    _hold(sup, finger, duty, HOLD_S)
    windows.append((t_a, cap.now_s()))


def press_sim(sup: Supervisor, finger: int, d_mm: float, timeout_s: float = 60.0) -> tuple[object, list]:
    """One press series at d_mm: returns (capture, [(t_start_s, t_end_s)] kept windows).

    A ramp to the first touch (waiting at the duty cap for the chamber to fill), a small back-off,
    then a staircase up to each of PRESS_TARGETS_N and down to RELEASE_TARGETS_N; at each force
    the duty is held until the scale settles, then HOLD_S of readings are kept.
    """
    from .step_response import wait_returned

    sup.place("scale", distance_mm=_distances(finger, d_mm), trial_seed=sup.seed(), timeout_s=6.0)
    sup.vent_all()
    wait_returned(sup, finger)
    sup.sleep(0.2)
    max_duty = sup.cfg.limits.max_duty_pct
    windows = []
    t0 = time.monotonic()
    duty = 0.0
    with sup.capture() as cap:
        last = time.monotonic()
        at_cap_since = None
        while sup.truth().object_reading_n < 0.1:  # ramp to the first touch
            sup.check()
            now = time.monotonic()
            duty = min(duty + 20.0 * (now - last), max_duty)
            last = now
            _send(sup, finger, duty)
            if duty >= max_duty:
                at_cap_since = at_cap_since or now
                if now - at_cap_since > 3.0:
                    return cap, windows  # out of reach
            if now - t0 > timeout_s:
                return cap, windows
            sup.sleep(0.02)
        duty = max(duty - 2.0, 0.0)  # the chamber's lag carried the duty a little past the touch
        for target in PRESS_TARGETS_N:
            while sup.truth().object_reading_n < target and duty < max_duty and time.monotonic() - t0 < timeout_s:
                duty = min(duty + STEP_PCT, max_duty)
                _hold(sup, finger, duty, STEP_S)
            _window(sup, cap, finger, duty, windows)
            if duty >= max_duty or time.monotonic() - t0 > timeout_s:
                break
        for target in RELEASE_TARGETS_N:
            while sup.truth().object_reading_n > target and duty > 0.0 and time.monotonic() - t0 < timeout_s:
                duty = max(duty - STEP_PCT, 0.0)
                _hold(sup, finger, duty, STEP_S)
            _window(sup, cap, finger, duty, windows)
    sup.vent_all()
    return cap, windows


def press_operator(sup: Supervisor, finger: int, d_mm: float) -> tuple[object, list, list]:
    """Real hand: the operator places the scale, the duty steps up, the operator types each reading."""
    sup.place("scale", distance_mm=_distances(finger, d_mm),
              text=f"Place the scale {d_mm:g} mm from finger {finger} (tare it)")
    windows, readings = [], []
    duty = 20.0
    with sup.capture() as cap:
        for _ in range(len(PRESS_TARGETS_N) * 6):
            _hold(sup, finger, duty, 1.0)
            ans = sup.prompt(f"duty {duty:.1f} %: scale reading? (N, or e.g. '180g'; empty = 0)").strip().lower()
            try:
                reading = float(ans[:-1]) * 9.81e-3 if ans.endswith("g") else float(ans or 0.0)
            except ValueError:
                continue
            t_a = cap.now_s()
            _hold(sup, finger, duty, HOLD_S)
            if reading > 0.2:
                windows.append((t_a, cap.now_s()))
                readings.append(reading)
            if reading >= PRESS_TARGETS_N[-1]:
                break
            duty = min(duty + 3.0, sup.cfg.limits.max_duty_pct)
    sup.vent_all()
    return cap, windows, readings


def replay(cfg, finger: int, model, frames) -> dict[str, np.ndarray]:
    """Run recorded SensorFrames through the estimator's pipeline with `model`: per-frame arrays."""
    from softhand.estimator import Estimator

    est = Estimator(cfg, fingers=(finger,))
    est.set_model(finger, model, now=True)
    ch = est.channels[finger]
    rows = []
    for fr in frames:
        st = est.step(fr)[0]
        rows.append((fr.t_ns, st.force_measured_n, st.bend_deg, st.force_internal_n, st.force_contact_raw_n,
                     st.force_contact_n, ch.predictor.last_fi if ch.predictor is not None else 0.0,
                     ch.pressure_kpa))
    a = np.array(rows, dtype=float).reshape(-1, 8)
    return {"t_ns": a[:, 0], "force_measured_n": a[:, 1], "bend_deg": a[:, 2], "force_internal_n": a[:, 3],
            "force_contact_raw_n": a[:, 4], "force_contact_n": a[:, 5], "model_internal_n": a[:, 6],
            "pressure_kpa": a[:, 7]}


def reference_at(cap, t_ns: np.ndarray, windows, readings=None) -> np.ndarray:
    """The scale at each frame time inside a kept window (NaN outside): sim/truth interpolated, or
    the operator's reading of that window."""
    t_s = (t_ns - cap.t0_ns) / 1e9
    ref = np.full(t_s.size, np.nan)
    if readings is None:
        tr = cap.arrays("truth")
        if not tr["t_s"].size:
            return ref
        scale = np.interp(t_s, tr["t_s"], tr["object_reading_n"])
    for j, (a, b) in enumerate(windows):
        inside = (t_s >= a) & (t_s <= b)
        if readings is None:
            if not inside.any() or np.std(scale[inside]) > STEADY_SD_N or np.mean(scale[inside]) < 0.2:
                continue  # moving, or off the scale: not a reference
            ref[inside] = scale[inside]
        else:
            ref[inside] = readings[j]
    return ref


def collect_presses(sup: Supervisor, fingers, distances=SCALE_DISTANCES_MM) -> dict[int, list]:
    """{finger: [(distance_mm, frames, t_ns, reference)]} for every press series."""
    out: dict[int, list] = {}
    for i in fingers:
        for d in distances:
            if sup.is_sim:
                cap, windows = press_sim(sup, i, d)
                readings = None
            else:
                cap, windows, readings = press_operator(sup, i, d)
            frames = cap.messages("sensors")
            t_ns = np.array([f.t_ns for f in frames], dtype=float)
            ref = reference_at(cap, t_ns, windows, readings)
            out.setdefault(i, []).append((d, frames, t_ns, ref))
            ok = np.isfinite(ref)
            say(f"[calibration] finger {i} on the scale at {d:g} mm: {len(windows)} forces, "
                f"{int(ok.sum())} readings, scale {np.nanmin(ref) if ok.any() else math.nan:.2f}.."
                f"{np.nanmax(ref) if ok.any() else math.nan:.2f} N")
    return out


def _series(cfg, finger: int, fit, presses, p_free=None) -> list[tuple]:
    """Per press: (raw, F_i, load_s, reference, {span: hysteresis state}, q) of the uncorrected family
    model on its readings (the states computed over the whole press, then cut to the readings);
    q = filtered pressure - P_free(bend) with `p_free` (FM.PressureFit on the fit's basis), else None."""
    base = fit.to_model(finger, "scale calibration")
    pm = None
    if p_free is not None:
        pf = copy.deepcopy(fit)
        pf.pressure_coeffs, pf.pressure_gain_n_per_kpa = p_free.coeffs, 0.0
        pm = FM.ModelEvaluator(pf.to_model(finger, "P_free"))
        tau = p_free.tau_s
    out = []
    for _d, frames, t_ns, ref in presses:
        r = replay(cfg, finger, base, frames)
        raw = r["force_contact_raw_n"]
        fi = r["model_internal_n"]  # the F_i the evaluator's correction multiplies
        load = FM.load_time(t_ns / 1e9, raw, cfg.estimator.contact_on_n)
        ok = np.isfinite(ref)
        hyst = {sp: FM.hysteresis_series(r["force_measured_n"], sp)[ok] for sp in FM.HYST_SPANS}
        q = None if pm is None else (FM.lag_series(r["pressure_kpa"], r["t_ns"] / 1e9, tau)
                                     - FM.pressure_free_series(pm, r["bend_deg"]))[ok]
        out.append((raw[ok], fi[ok], load[ok], ref[ok], hyst, q))
    return out


def _fit(series: list) -> FM.ScaleFit:
    cat = [np.concatenate([s[c] for s in series]) for c in range(4)]
    hyst = {sp: np.concatenate([s[4][sp] for s in series]) for sp in FM.HYST_SPANS}
    q = None if series[0][5] is None else np.concatenate([s[5] for s in series])
    return FM.fit_scale_correction(*cat, hyst_u=hyst, pressure_q_kpa=q)


def _segments(series: list) -> list[tuple]:
    """Split each press's readings into its kept windows (one force each): the held-out folds."""
    out = []
    for raw, fi, load, ref, hyst, q in series:
        cut = np.flatnonzero(np.abs(np.diff(ref)) > 0.15) + 1  # a step between two windows' forces
        for idx in np.split(np.arange(ref.size), cut):
            if idx.size >= 10:
                out.append((raw[idx], fi[idx], load[idx], ref[idx], {sp: u[idx] for sp, u in hyst.items()},
                            None if q is None else q[idx]))
    return out


def apply_scale(cfg, finger: int, cands: dict, presses: list, free_pressure=None) -> dict:
    """For each family: the uncorrected model's error on the scale, and a corrected variant `<family>+scale`.

    The paper's model stays as it is (`paper`, the paper's method); `<family>+scale` is added to
    `cands` with its gain/offset/F_i share/creep/hysteresis fitted on every press, and its held-out
    error from leaving out each held force (window) in turn. With `free_pressure` = (bend_deg,
    pressure_kpa[, t_s]) of the free-space ramps (filtered like the estimator), `<family>+pressure` too:
    P_free(bend) fitted on them and `k (P - P_free)` one more column (decision 0026). held_out_rms_n
    of every candidate is the root of the mean of the free-space and the scale mean squares.
    Returns per-name metrics.
    """
    info = {}
    for fam in list(cands):
        fit = cands[fam]
        free_rms = max(fit.held_out_rms_n, 0.0)
        _scale_one(cfg, finger, cands, fam, fit, free_rms, presses, info, None)
        if free_pressure is not None and fam + "+scale" in cands:
            try:
                pf = FM.fit_pressure_free(free_pressure[0], free_pressure[1], fit.x_offset_deg, fit.x_scale_deg,
                                          cfg.estimator.max_degree,
                                          free_pressure[2] if len(free_pressure) > 2 else None)
            except ValueError as e:
                info[fam + "+pressure"] = {"error": str(e)}
                continue
            _scale_one(cfg, finger, cands, fam, fit, free_rms, presses, info, pf)
    return info


def _scale_one(cfg, finger: int, cands: dict, fam: str, fit, free_rms: float, presses, info: dict, p_free) -> None:
    """One corrected candidate: `<fam>+scale` (p_free None) or `<fam>+pressure`."""
    name = fam + ("+scale" if p_free is None else "+pressure")
    segs = _segments(_series(cfg, finger, fit, presses, p_free))
    if not segs:
        if p_free is None:
            info[fam] = {"error": "no steady scale readings"}
        return
    if p_free is None:  # the uncorrected family on the scale readings
        ref_all = np.concatenate([sg[3] for sg in segs])
        raw_all = np.concatenate([sg[0] for sg in segs])
        plain_rms = float(np.sqrt(np.mean((np.maximum(raw_all, 0.0) - ref_all) ** 2)))
        fit.held_out_rms_n = math.sqrt(0.5 * (plain_rms ** 2 + free_rms ** 2))
        info[fam] = {"scale_rms_n": plain_rms, "free_space_held_out_rms_n": free_rms,
                     "held_out_rms_n": fit.held_out_rms_n, "scale_readings": int(ref_all.size)}
    try:
        sq, cnt = 0.0, 0
        for j in range(len(segs)):
            sf = _fit([sg for k, sg in enumerate(segs) if k != j])
            raw, fi, load, ref, hyst, q = segs[j]
            pred = np.maximum(corrected(raw, fi, load, sf, hyst.get(sf.fsr_hyst_span), q), 0.0)
            sq += float(np.sum((pred - ref) ** 2))
            cnt += ref.size
        allf = _fit(segs)
    except ValueError as e:
        info[name] = {"error": str(e)}
        return
    scale_rms = math.sqrt(sq / cnt)
    c = copy.deepcopy(fit)
    c.gain, c.offset_n, c.internal_gain = allf.gain, allf.offset_n, allf.internal_gain
    c.creep_per_decade, c.scale_n = allf.creep_per_decade, allf.n
    c.fsr_hyst, c.fsr_hyst_span = allf.fsr_hyst, allf.fsr_hyst_span
    if p_free is not None:
        c.pressure_coeffs, c.pressure_gain_n_per_kpa = list(p_free.coeffs), allf.pressure_gain_n_per_kpa
        c.pressure_tau_s = p_free.tau_s
    c.held_out_rms_n = math.sqrt(0.5 * (scale_rms ** 2 + free_rms ** 2))
    try:  # a fit outside the model file's ranges (e.g. the pressure taking the whole weight) is no candidate
        c.to_model(finger, "check")
    except C.ContractError as e:
        info[name] = {"error": f"fit outside the model file's ranges: {e}"}
        return
    cands[name] = c
    info[name] = {"gain": allf.gain, "offset_n": allf.offset_n, "internal_gain": allf.internal_gain,
                  "creep_per_decade": allf.creep_per_decade, "fsr_hyst": allf.fsr_hyst,
                  "fsr_hyst_span": allf.fsr_hyst_span, "scale_readings": allf.n,
                  "scale_rms_uncorrected_n": allf.rms_before_n, "scale_rms_fit_n": allf.rms_after_n,
                  "scale_held_out_rms_n": scale_rms, "scale_held_out_folds": len(segs),
                  "free_space_held_out_rms_n": free_rms, "held_out_rms_n": c.held_out_rms_n}
    if p_free is not None:
        info[name].update({"pressure_gain_n_per_kpa": allf.pressure_gain_n_per_kpa,
                           "pressure_free_degree": p_free.degree,
                           "pressure_free_residual_std_kpa": p_free.residual_std_kpa,
                           "pressure_tau_s": p_free.tau_s})


def corrected(raw, fi, load, sf, hyst_u=None, q=None) -> np.ndarray:
    """The same correction ModelEvaluator applies in contact, vectorised (for held-out errors)."""
    r = raw / (1.0 + sf.fsr_hyst * hyst_u) if (hyst_u is not None and sf.fsr_hyst > 0.0) else raw
    lin = sf.gain * r + sf.offset_n + sf.internal_gain * np.maximum(fi, 0.0)
    if q is not None and sf.pressure_gain_n_per_kpa != 0.0:
        lin = lin + sf.pressure_gain_n_per_kpa * np.where(np.isfinite(q), q, 0.0)
    out = np.where(raw > 0.0, np.maximum(lin, 0.0), raw)
    return out / (1.0 + sf.creep_per_decade * np.log10(1.0 + load))


def save_presses(path, presses: dict) -> None:
    """The raw frames and references of every press (npz), to refit or inspect offline."""
    arrs = {}
    for i, lst in presses.items():
        for k, (d, frames, t_ns, ref) in enumerate(lst):
            p = f"f{i}_p{k}_"
            arrs[p + "distance_mm"] = np.array([d])
            arrs[p + "t_ns"] = t_ns
            arrs[p + "board_us"] = np.array([f.board_us for f in frames], dtype=np.int64)
            arrs[p + "flex_adc"] = np.array([f.flex_adc for f in frames], dtype=np.int32)
            arrs[p + "fsr_adc"] = np.array([f.fsr_adc for f in frames], dtype=np.int32)
            arrs[p + "pressure_adc"] = np.array([f.pressure_adc for f in frames], dtype=np.int32)
            arrs[p + "pressure_kpa"] = np.array([f.pressure_kpa for f in frames], dtype=float)
            arrs[p + "reference_n"] = ref
    np.savez_compressed(path, **arrs)
