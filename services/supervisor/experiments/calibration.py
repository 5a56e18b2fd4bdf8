"""Calibration (paper section IV-A, VI-B, Fig. 5): the internal-force model of each finger.

Procedure: in free space, every selected finger (in parallel: they do not touch)
is ramped up in duty mode until its chamber pressure reaches --pressure-kpa, then
the input is zeroed and the finger returns; --reps times. Every FingerState
(bend_deg, force_measured_n) is kept, a polynomial F_i(bend) is fitted per finger
with the BIC choosing the degree (softhand.fitting), and the model is written
atomically to cfg.calibration_path(i), where the force-estimator picks it up
without a restart. A final ramp then checks that |F_c| stays small in free space.

`--from-data FILE.csv` refits offline (no hand, no bus).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from softhand import contract as C
from softhand import fitting
from softhand import force_models as FM
from softhand.bus import query
from softhand.experiment_config import CalibrationConfig
from softhand.topics import TOPICS

from .. import plots
from ..framework import Progress, Supervisor, say

RAMP_UP_S = 1.0  # full duration: the paper's ramp to 60 kPa
RAMP_UP_FAST_S = 0.6  # with --duration-scale < 1
RETURN_TIMEOUT_S = 3.0
RETURN_BEND_DEG = 3.0
RETURN_KPA = 5.0
CMD_HZ = 50.0


def HAND(cfg: CalibrationConfig) -> bool:  # noqa: N802 (framework hook: does this run need a hand?)
    return not cfg.from_data


def n_reps(cfg: CalibrationConfig) -> int:
    reps, scale = cfg.reps, cfg.duration_scale
    if scale >= 1.0:
        return int(reps)
    return int(max(min(reps, 4), round(reps * scale)))


# ------------------------------------------------------------------ ramps


def ramp_cycle(sup: Supervisor, fingers, pressure_kpa: float, rates: dict[int, float]) -> dict[int, float]:
    """One ramp of every finger to pressure_kpa and back; returns the peak duty per finger."""
    max_duty = sup.cfg.limits.max_duty_pct
    duty = {i: 0.0 for i in fingers}
    ramping = set(fingers)
    peak = {i: 0.0 for i in fingers}
    t0 = time.monotonic()
    period = 1.0 / CMD_HZ
    deadline = t0 + 6.0
    while ramping:
        now = time.monotonic()
        for i in list(ramping):
            p = sup.pressure_kpa(i)
            d = min(rates[i] * (now - t0), max_duty)
            if (p is not None and p >= pressure_kpa) or d >= max_duty or now > deadline:
                ramping.discard(i)
                peak[i] = duty[i]
                sup.command(i, "duty", duty_pct=0.0)  # the input is zeroed: the finger returns
                continue
            duty[i] = d
            sup.command(i, "duty", duty_pct=d)
        sup.sleep(period)

    def returned():
        for i in fingers:
            st = sup.state(i)
            p = sup.pressure_kpa(i)
            if st is None or st.bend_deg > RETURN_BEND_DEG or (p is not None and p > RETURN_KPA):
                return False
        return True

    sup.wait_for(returned, RETURN_TIMEOUT_S)
    sup.sleep(0.1)
    return peak


def collect(sup: Supervisor, fingers, reps: int, pressure_kpa: float, progress: Progress | None = None,
            ramp_s: float = RAMP_UP_S, field: str = "force_measured_n"):
    """Run `reps` ramps; returns ({finger: (bend, force)}, peak duties per rep, capture)."""
    rates = {i: 60.0 / ramp_s for i in fingers}  # first guess: 60 % duty in ramp_s
    peaks = []
    with sup.capture() as cap:
        for r in range(reps):
            pk = ramp_cycle(sup, fingers, pressure_kpa, rates)
            peaks.append(pk)
            for i in fingers:  # adapt the ramp so it takes about ramp_s
                if pk[i] > 1.0:
                    rates[i] = max(pk[i] / ramp_s, 5.0)
            if progress is not None:
                progress.step(f"ramp {r + 1}: peak duty " + ", ".join(f"f{i} {pk[i]:.0f} %" for i in fingers)
                              + f" to {pressure_kpa:g} kPa")
    data = {}
    for i in fingers:
        st = cap.arrays("state", finger=i)
        data[i] = (st["bend_deg"], st[field])
    return data, peaks, cap


def wait_model_loaded(sup: Supervisor, finger: int, model: C.CalibrationModel, timeout_s: float = 6.0) -> bool:
    """Until the estimator serves `model` (its calibration/<i> queryable, created_ns equal)."""
    def loaded():
        return any(m.created_ns == model.created_ns
                   for m in query(sup.session, TOPICS.calibration, sup.keys.hand, finger, timeout_s=0.5))

    return sup.wait_for(loaded, timeout_s, interval_s=0.2)


# ------------------------------------------------------------------ fitting and output


def fit_all(data: dict, max_degree: int) -> dict:
    return {i: fitting.fit_internal_force(b, f, max_degree=max_degree) for i, (b, f) in sorted(data.items())}


def finger_metrics(fit) -> dict:
    return {"degree": int(fit.degree), "r2": float(fit.r2), "residual_std_n": float(fit.residual_std_n),
            "bic": [float(b) for b in fit.bic], "n": int(fit.n),
            "bend_range_deg": [float(fit.bend_min_deg), float(fit.bend_max_deg)],
            "coeffs": [float(c) for c in fit.coeffs]}


def _candidate_models(finger: int, fit, fam_fits: dict, source: str) -> tuple[dict, list[str]]:
    """Each family's CalibrationModel; a fit the model file cannot hold (a coefficient out of its declared
    range, e.g. an ill-conditioned F_i share) is left out with its reason, never the whole calibration."""
    models, failures = {}, []
    for f, ff in fam_fits.items():
        try:
            models[f] = fit.to_model(finger, source=source) if ff is None else ff.to_model(finger, source=source)
        except C.ContractError as e:
            failures.append(f"{f}: not a valid model ({e})")
            say(f"[calibration] finger {finger}: family {f} left out: {e}")
    return models, failures


def write_models(sup_cfg, fits: dict, source: str, cands: dict | None = None) -> dict[int, Path]:
    """Install each finger's model: the chosen family of `cands` (the paper's fit without them).

    Every candidate is written to `<dir>/candidates/finger<i>.<family>.json` (the paper's always:
    estimation-accuracy reports them all); the chosen one must pass the quality gates (else the
    best candidate that does, else ModelRejected naming the file and gates) and replaces
    `finger<i>.json`, whose previous content is kept as `finger<i>.backup.json`.
    """
    gates = FM.Gates.from_config(sup_cfg.estimator)
    wanted = getattr(sup_cfg.estimator, "model_family", "auto")
    install = {}
    for i, fit in fits.items():  # decide every finger first: a rejection installs nothing
        path = sup_cfg.calibration_path(i)
        path.parent.mkdir(parents=True, exist_ok=True)
        fam_fits = (cands or {}).get(i) or {"paper": None}
        models, failures = _candidate_models(i, fit, fam_fits, source)
        for f, m in models.items():
            fitting.save_model(m, candidate_path(path, f))
        first = FM.choose(fam_fits, wanted) if cands else "paper"
        order = [first] if wanted != "auto" else [first] + sorted(
            (f for f in fam_fits if f != first), key=lambda f: fam_fits[f].held_out_rms_n)
        chosen = None
        for f in order:
            if f not in models:  # not representable: its reason is in failures already
                continue
            bad = FM.check_gates(models[f], gates)
            if not bad:
                chosen = f
                break
            failures.append(f"{f}: " + "; ".join(bad))
        if chosen is None:
            raise FM.ModelRejected(f"{path}: calibration of finger {i} rejected by the quality gates, "
                                   f"nothing installed (the previous model stays): " + " | ".join(failures))
        if failures:
            say(f"[calibration] finger {i}: {failures[0]}; installing {chosen} instead")
        install[i] = (path, models[chosen])
    for i, (path, model) in install.items():
        if path.exists():
            fitting._atomic_write_text(backup_path(path), path.read_text(encoding="utf-8"))
        fitting.save_model(model, path)
    return install


def candidate_path(path: Path, family: str) -> Path:
    return path.parent / "candidates" / f"{path.stem}.{family}.json"


def backup_path(path: Path) -> Path:
    return path.with_name(f"{path.stem}.backup.json")


def fit_candidates(cfg, data: dict) -> dict:
    """{finger: {family: FamilyFit}}, each with its free-space held-out RMS (contiguous blocks)."""
    out = {}
    md = cfg.estimator.max_degree
    for i, (b, f) in sorted(data.items()):
        beta = float(cfg.finger(i).fsr.exponent)
        out[i] = {}
        for fam in C.MODEL_FAMILIES:
            try:
                ff = FM.fit_family(fam, b, f, md, beta)
                ff.held_out_rms_n = FM.free_space_held_out(fam, b, f, md, beta)
            except ValueError as e:
                say(f"[calibration] finger {i}: family {fam} not fitted: {e}")
                continue
            out[i][fam] = ff
    return out


def family_metrics(cands: dict, chosen: dict, scale_info: dict | None = None) -> dict:
    out = {}
    for i, fams in cands.items():
        out[str(i)] = {"model_chosen": chosen.get(i), "families": {
            f: {"degree": ff.degree, "r2": ff.r2, "residual_std_n": ff.residual_std_n,
                "held_out_rms_n": ff.held_out_rms_n, "gain": ff.gain, "offset_n": ff.offset_n,
                "internal_gain": ff.internal_gain, "creep_per_decade": ff.creep_per_decade, "scale_n": ff.scale_n,
                "fsr_hyst": ff.fsr_hyst, "fsr_hyst_span": ff.fsr_hyst_span,
                "pressure_gain_n_per_kpa": ff.pressure_gain_n_per_kpa if ff.pressure_coeffs is not None else None,
                **({"scale": scale_info[i].get(f)} if scale_info and i in scale_info else {})}
            for f, ff in fams.items()}}
    return out


def outputs(results, data: dict, fits: dict) -> None:
    rows = []
    for i, (b, f) in sorted(data.items()):
        rows += [(i, float(x), float(y)) for x, y in zip(b, f)]
    results.csv("calibration-data", ("finger", "bend_deg", "force_measured_n"), rows)
    results.plot(plots.calibration_fits(data, fits), "calibration-fit")
    results.plot(plots.calibration_bic(fits), "calibration-bic")


def report(results, fits: dict, extra: str = "") -> None:
    m = results.metrics
    lines = ["# Calibration: internal force F_i(bend) per finger", "",
             f"Source: {m.get('source', '')}. Peak pressure {m.get('pressure_kpa', '-')} kPa, "
             f"{m.get('reps', '-')} ramps per finger. Seed {results.seed}.", "",
             "| finger | degree (BIC) | R² | residual std (N) | n | bend range (deg) | model file |",
             "|---|---|---|---|---|---|---|"]
    for i, fit in fits.items():
        fm = m["fingers"][str(i)] if str(i) in m["fingers"] else m["fingers"][i]
        lines.append(f"| {i} | {fit.degree} | {fit.r2:.4f} | {fit.residual_std_n:.4f} | {fit.n} | "
                     f"{fit.bend_min_deg:.1f} to {fit.bend_max_deg:.1f} | {fm.get('model_file', '-')} |")
    lines += ["", "BIC per degree (lower is better; the chosen degree in bold):", "",
              "| finger | " + " | ".join(f"D={d}" for d in range(len(next(iter(fits.values())).bic))) + " |",
              "|---|" + "---|" * len(next(iter(fits.values())).bic)]
    for i, fit in fits.items():
        cells = [(f"**{b:.1f}**" if d == fit.degree else f"{b:.1f}") for d, b in enumerate(fit.bic)]
        lines.append(f"| {i} | " + " | ".join(cells) + " |")
    if "free_space_max_abs_n" in m:
        lines += ["", f"Free-space check after loading the models: max |F_c| = {m['free_space_max_abs_n']:.3f} N "
                      f"(per finger: " + ", ".join(f"{k}: {v:.3f} N" for k, v in
                                                   m.get("free_space_max_abs_n_per_finger", {}).items()) + ")."]
    lines += ["", "Paper (Fig. 5): a fourth-degree polynomial had the lowest BIC for every finger, with high R²; "
                  "35 ramps to 60 kPa per finger.", "",
              "Plots: calibration-fit.png (upper row of Fig. 5), calibration-bic.png (lower row). "
              "Data: calibration-data.csv."]
    fam = families_markdown(m)
    if fam:
        lines += ["", fam]
    if extra:
        lines += ["", extra]
    results.report("\n".join(lines))


def families_markdown(m: dict) -> str:
    """Every model family per finger (decision 0023): degree, fit, held-out error, correction."""
    models = m.get("models") or {}
    if not models:
        return ""
    L = ["Model families (BIC within a family; installed: the smallest held-out error that passes the gates):", "",
         "| finger | family | degree | R² | held-out RMS (N) | gain | offset (N) | F_i share | creep /decade | "
         "FSR hysteresis | pressure (N/kPa) | installed |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, fm in sorted(models.items()):
        for f, v in fm["families"].items():
            k = v.get("pressure_gain_n_per_kpa")
            L.append(f"| {i} | {f} | {v['degree']} | {v['r2']:.4f} | {v['held_out_rms_n']:.4f} | {v['gain']:.3f} | "
                     f"{v['offset_n']:+.3f} | {v['internal_gain']:+.2f} | {v['creep_per_decade']:.2f} | "
                     f"{v.get('fsr_hyst', 0.0):.2f} | {'-' if k is None else f'{k:+.4f}'} | "
                     f"{'**yes**' if f == fm['model_chosen'] else ''} |")
    return "\n".join(L)


def _store_fit_metrics(results, fits, paths=None):
    results.metrics["fingers"] = {}
    for i, fit in fits.items():
        fm = finger_metrics(fit)
        if paths and i in paths:
            fm["model_file"] = str(paths[i][0])
        results.metrics["fingers"][str(i)] = fm
    results.metrics["r2_min"] = min(f.r2 for f in fits.values())


def free_pressure(cfg, fingers, cap) -> dict:
    """{finger: (bend_deg, pressure_kpa)} of the free-space ramps, through the estimator's filters
    (the `+pressure` models' P_free(bend), decision 0026)."""
    from .scale_calibration import replay

    frames = cap.messages("sensors")
    out = {}
    for i in fingers:
        if frames:
            r = replay(cfg, i, None, frames)
            ok = np.isfinite(r["pressure_kpa"]) & np.isfinite(r["bend_deg"])
            out[i] = (r["bend_deg"][ok], r["pressure_kpa"][ok], r["t_ns"][ok] / 1e9)
    return out


def scale_step(sup: Supervisor, cfg, fingers, cands: dict, results=None, free_p: dict | None = None) -> dict:
    """`--scale`: presses on the scale, each family's correction and held-out error (scale_calibration);
    with `free_p` (free_pressure) also the `+pressure` candidates."""
    from . import scale_calibration as SC

    presses = SC.collect_presses(sup, fingers)
    if results is not None:
        SC.save_presses(results.out / "scale-presses.npz", presses)
    info = {}
    for i in fingers:
        info[i] = SC.apply_scale(cfg, i, cands[i], presses.get(i, []), (free_p or {}).get(i))
        for fam, d in info[i].items():
            if "error" in d:
                say(f"[calibration] finger {i} {fam}: {d['error']}")
            elif "gain" in d:
                say(f"[calibration] finger {i} {fam}: gain {d['gain']:.3f}, offset {d['offset_n']:+.3f} N, "
                    f"F_i share {d['internal_gain']:+.2f}, creep {d['creep_per_decade']:.3f}/decade, FSR hysteresis "
                    f"{d['fsr_hyst']:.2f}; held-out scale RMS {d['scale_held_out_rms_n']:.3f} N "
                    f"({d['scale_held_out_folds']} held forces)")
            else:
                say(f"[calibration] finger {i} {fam}: scale RMS {d['scale_rms_n']:.3f} N uncorrected")
    sup.vent_all()
    sup.place("none")
    return info


# ------------------------------------------------------------------ entry points


def run(sup: Supervisor | None, results, args: CalibrationConfig) -> None:
    if args.from_data:
        return run_from_data(results, args)
    cfg = sup.cfg
    fingers = list(args.fingers)
    reps = n_reps(args)
    kpa = float(args.pressure_kpa)
    ramp_s = RAMP_UP_S if sup.duration_scale >= 1.0 else RAMP_UP_FAST_S
    m = results.metrics
    m.update({"source": "sim" if sup.is_sim else "hand", "fingers_calibrated": fingers, "reps": reps,
              "pressure_kpa": kpa, "ramp_up_s": ramp_s})
    sup.vent_all()
    sup.place("none", text="Clear the hand: nothing may touch the fingers during calibration")
    if not sup.wait_for(lambda: all(sup.state(i) is not None for i in fingers), 5.0):
        raise RuntimeError("no finger state from the force-estimator (is board-io connected to the board?)")
    sup.sleep(0.3)
    prog = Progress(reps, "calibration", stop=sup.stop)
    data, peaks, ramp_cap = collect(sup, fingers, reps, kpa, prog, ramp_s)
    sup.vent_all()
    for i in fingers:
        if len(data[i][0]) < cfg.estimator.max_degree + 2:
            raise RuntimeError(f"finger {i}: only {len(data[i][0])} samples collected")
    fits = fit_all(data, cfg.estimator.max_degree)
    cands = fit_candidates(cfg, data)
    scale_info = None
    if args.scale:
        scale_info = scale_step(sup, cfg, fingers, cands, results, free_pressure(cfg, fingers, ramp_cap))
    src = f"softhand calibrate ({'sim' if sup.is_sim else 'hand'} {sup.hand_id}, {reps} ramps to {kpa:g} kPa, " \
          f"{'scale presses, ' if scale_info else ''}seed {args.seed}, {results.out.name})"
    paths = write_models(cfg, fits, src, cands)
    m["models"] = family_metrics(cands, {i: FM.model_name(paths[i][1]) for i in paths}, scale_info)
    m["model_chosen"] = {str(i): FM.model_name(paths[i][1]) for i in paths}
    m["scale"] = bool(scale_info)
    m["peak_duty_pct"] = {str(i): float(np.median([p[i] for p in peaks])) for i in fingers}
    _store_fit_metrics(results, fits, paths)
    for i, fit in fits.items():
        say(f"[calibration] finger {i}: degree {fit.degree}, R² {fit.r2:.4f}, residual std "
            f"{fit.residual_std_n:.3f} N, n {fit.n} -> {paths[i][0]}")
    outputs(results, data, fits)
    # the estimator picks the files up without restart: wait for it, then check free space
    loaded = {str(i): wait_model_loaded(sup, i, paths[i][1]) for i in fingers}
    m["models_loaded"] = loaded
    if not all(loaded.values()):
        say(f"[calibration] warning: the force-estimator did not confirm loading every model: {loaded}")
    check_reps = 1 if sup.duration_scale < 1.0 else 3
    vdata, _, _ = collect(sup, fingers, check_reps, kpa, None, ramp_s, field="force_contact_raw_n")
    sup.vent_all()
    per = {str(i): float(np.max(np.abs(vdata[i][1]))) if len(vdata[i][1]) else float("nan") for i in fingers}
    m["free_space_max_abs_n_per_finger"] = per
    m["free_space_max_abs_n"] = max(per.values())
    m["free_space_check_reps"] = check_reps
    say(f"[calibration] free-space check: max |F_c| = {m['free_space_max_abs_n']:.3f} N")
    report(results, fits)


def run_from_data(results, args: CalibrationConfig) -> None:
    from softhand.cli import hand_config

    cfg = hand_config(args)
    path = Path(args.from_data)
    data = fitting.read_calibration_csv(path)
    wanted = list(args.fingers)
    data = {i: d for i, d in data.items() if i in wanted}
    if not data:
        raise ValueError(f"{path}: no data for fingers {wanted}")
    fits = fit_all(data, cfg.estimator.max_degree)
    cands = fit_candidates(cfg, data)
    paths = write_models(cfg, fits, f"softhand calibrate --from-data {path.resolve()}", cands)
    results.metrics.update({"source": f"from-data {path}", "fingers_calibrated": sorted(data)})
    results.metrics["models"] = family_metrics(cands, {i: FM.model_name(paths[i][1]) for i in paths})
    results.metrics["model_chosen"] = {str(i): FM.model_name(paths[i][1]) for i in paths}
    _store_fit_metrics(results, fits, paths)
    for i, fit in fits.items():
        say(f"[calibration] finger {i}: degree {fit.degree}, R² {fit.r2:.4f}, n {fit.n} -> {paths[i][0]}")
    outputs(results, data, fits)
    report(results, fits, extra="Refitted offline from recorded data (no hand was used).")


# ------------------------------------------------------------------ for other experiments


def ensure_calibrated(sup: Supervisor, results, fingers, reps: int = 6, pressure_kpa: float = 60.0,
                      scale: bool = False) -> dict:
    """On the sim, make sure each finger has a model file (a quick calibration when one is missing).

    Returns what was done (stored by the caller, e.g. results.metrics["calibration"]). On a real
    hand a missing model is only reported: calibrating needs the operator (`softhand calibrate`).
    """
    missing = [i for i in fingers if not sup.cfg.calibration_path(i).exists()]
    info = {"dir": str(sup.cfg.calibration_path(fingers[0]).parent), "missing_before": missing}
    if not missing:
        info["action"] = "existing models"
        return info
    if not sup.is_sim:
        info["action"] = "none (real hand: run `softhand calibrate` first)"
        say(f"[{sup.name}] warning: no internal-force model for fingers {missing}: estimates include F_i")
        return info
    say(f"[{sup.name}] no internal-force model for fingers {missing}: quick calibration ({reps} ramps)")
    sup.place("none")
    sup.wait_for(lambda: all(sup.state(i) is not None for i in missing), 5.0)
    data, _, ramp_cap = collect(sup, missing, reps, pressure_kpa, None, RAMP_UP_FAST_S)
    sup.vent_all()
    fits = fit_all(data, sup.cfg.estimator.max_degree)
    cands = fit_candidates(sup.cfg, data)
    if scale:
        info["scale"] = scale_step(sup, sup.cfg, missing, cands, None, free_pressure(sup.cfg, missing, ramp_cap))
    paths = write_models(sup.cfg, fits, f"quick calibration by {sup.name} ({reps} ramps"
                         f"{', scale presses' if scale else ''})", cands)
    for i in missing:
        wait_model_loaded(sup, i, paths[i][1])
    info["action"] = f"quick calibration ({reps} ramps)"
    info["fits"] = {str(i): {"degree": f.degree, "r2": f.r2} for i, f in fits.items()}
    info["model_chosen"] = {str(i): FM.model_name(paths[i][1]) for i in paths}
    return info
