"""Pure helpers for the safe-grasp and hardness experiments (no bus, no I/O).

Everything here takes plain Python/numpy data so it can be unit-tested on
synthetic numbers: the Table I computation, the best set-point, the fixed-duty
baseline, the report layout (markdown laid out like the paper's Table I) and the
hardness classification from a bend / contact-force curve.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from softhand.experiment_config import PAPER_FORCES_N as PAPER_FORCES  # noqa: F401 (re-exported)
from softhand.experiment_config import PAPER_OBJECTS as PAPER_OBJECTS
from softhand.experiment_config import PAPER_TRIALS as PAPER_TRIALS
from softhand.experiment_config import RIGID_SLOPE_N_PER_DEG
from softhand.metrics import versus_range, wilson_ci95_pct

# ------------------------------------------------------------------ paper values

# PAPER_FORCES, PAPER_OBJECTS, PAPER_TRIALS: the safe-grasp config's defaults (softhand.experiment_config)
#: Table I of the paper: set-point of finger 3 (N) -> (dropped %, deformed %)
PAPER_TABLE_I = {
    "plastic-cup": {4.0: (0, 100), 3.0: (0, 100), 2.0: (0, 90), 1.5: (0, 40), 1.0: (0, 10), 0.5: (60, 0)},
    "paper-cup": {4.0: (0, 100), 3.0: (0, 80), 2.0: (0, 20), 1.5: (30, 10), 1.0: (80, 0), 0.5: (100, 0)},
}
PAPER_BEST = {"plastic-cup": 1.0, "paper-cup": 2.0}
OBJECT_LABELS = {
    "plastic-cup": "Empty plastic cup",
    "paper-cup": "Empty paper cup",
    "eggshell": "Empty eggshell",
    "spray-can": "Spray can",
    "woolly-hat": "Woolly hat",
    "scale": "Scale",
    "none": "Free space",
}
#: controllers a trial can be run with
CONTROLLERS = ("force", "duty-matched", "duty-fixed")


def label(obj: str) -> str:
    return OBJECT_LABELS.get(obj, obj)


def damage_word(obj: str) -> str:
    """The damage that counts for an object: eggshells break, cups deform."""
    return "broken" if obj == "eggshell" else "deformed"


def fmt_force(f: float) -> str:
    return f"{f:g}"


# ------------------------------------------------------------------ trials


@dataclass
class Trial:
    """One grasp-lift-shake of one object (one row of trials.csv)."""

    object: str
    target_n: float  # set-point of finger 3 (for duty trials: the set-point the duty came from; nan for fixed)
    trial: int
    trial_seed: int
    controller: str = "force"  # force | duty-matched | duty-fixed
    reached: bool = True  # force trials: all fingers settled on target before the lift
    settle_s: float = float("nan")
    dropped: bool = False
    deformed: bool = False
    broken: bool = False
    lifted: bool = False
    max_squeeze_n: float = 0.0
    slip_mm: float = 0.0
    duty_pct: list = field(default_factory=lambda: [float("nan")] * 3)  # final duty per finger 1..3
    force_n: list = field(default_factory=lambda: [float("nan")] * 3)  # final estimated contact force per finger
    true_force_n: list = field(default_factory=lambda: [float("nan")] * 3)  # final true contact force (sim)
    note: str = ""

    @property
    def damaged(self) -> bool:
        return bool(self.deformed or self.broken)

    @property
    def success(self) -> bool:
        return not (self.dropped or self.deformed or self.broken)

    CSV_HEADER = ("controller", "object", "target_n", "trial", "trial_seed", "reached", "settle_s", "dropped",
                  "deformed", "broken", "lifted", "max_squeeze_n", "slip_mm", "duty1_pct", "duty2_pct", "duty3_pct",
                  "force1_n", "force2_n", "force3_n", "true_force1_n", "true_force2_n", "true_force3_n", "note")

    def csv_row(self) -> list:
        r = lambda x: round(float(x), 4) if x is not None and math.isfinite(float(x)) else ""  # noqa: E731
        return [self.controller, self.object, r(self.target_n), self.trial, self.trial_seed, int(self.reached),
                r(self.settle_s), int(self.dropped), int(self.deformed), int(self.broken), int(self.lifted),
                r(self.max_squeeze_n), r(self.slip_mm), *[r(x) for x in self.duty_pct], *[r(x) for x in self.force_n],
                *[r(x) for x in self.true_force_n], self.note]

    def to_dict(self) -> dict:
        return asdict(self)


def _pct(k: int, n: int) -> float:
    return round(100.0 * k / n, 1) if n else float("nan")


def outcome_table(trials: Iterable[Trial], objects: Sequence[str] | None = None,
                  forces: Sequence[float] | None = None, controller: str = "force") -> list[dict]:
    """Table I rows {object, target_n, trials, dropped_pct, deformed_pct, broken_pct, success_pct, reached_pct},
    each percentage with its 95 % Wilson interval `<name>_ci95` = [low, high] in percent.

    Ordered by `objects` (first-seen order if None), then by force high to low
    (the paper's order). Only trials of `controller` count.
    """
    groups: dict[tuple[str, float], list[Trial]] = {}
    seen_obj: list[str] = []
    for t in trials:
        if t.controller != controller:
            continue
        groups.setdefault((t.object, float(t.target_n)), []).append(t)
        if t.object not in seen_obj:
            seen_obj.append(t.object)
    objs = list(objects) if objects is not None else seen_obj
    rows = []
    for obj in objs:
        fs = sorted({f for (o, f) in groups if o == obj}, reverse=True) if forces is None else \
            sorted({float(f) for f in forces}, reverse=True)
        for f in fs:
            ts = groups.get((obj, f), [])
            if not ts:
                continue
            n = len(ts)
            row = {"object": obj, "target_n": f, "trials": n}
            for name, k in (("dropped", sum(t.dropped for t in ts)), ("deformed", sum(t.deformed for t in ts)),
                            ("broken", sum(t.broken for t in ts)), ("success", sum(t.success for t in ts)),
                            ("reached", sum(t.reached for t in ts))):
                row[f"{name}_pct"] = _pct(k, n)
                row[f"{name}_ci95"] = wilson_ci95_pct(k, n)
            row["max_squeeze_mean_n"] = _nanmean3([t.max_squeeze_n for t in ts])
            rows.append(row)
    return rows


def _nanmean3(xs) -> float:
    a = np.asarray(xs, float)
    return round(float(np.nanmean(a)), 3) if np.isfinite(a).any() else float("nan")


def damage_pct(row: dict) -> float:
    """Deformed % plus broken % (a broken eggshell counts as damage like a deformed cup)."""
    return float(row.get("deformed_pct", 0.0)) + float(row.get("broken_pct", 0.0))


def best_setpoints(rows: Sequence[dict]) -> dict[str, float | None]:
    """Per object: the set-point with no drops and the least damage; a tie goes to the lower force.

    None when every set-point dropped the object at least once.
    """
    best: dict[str, float | None] = {}
    for obj in dict.fromkeys(r["object"] for r in rows):
        cands = [r for r in rows if r["object"] == obj and r["dropped_pct"] == 0]
        if not cands:
            best[obj] = None
            continue
        r = min(cands, key=lambda r: (damage_pct(r), r["target_n"]))
        best[obj] = float(r["target_n"])
    return best


def row_for(rows: Sequence[dict], obj: str, target_n: float | None) -> dict | None:
    if target_n is None:
        return None
    for r in rows:
        if r["object"] == obj and abs(float(r["target_n"]) - float(target_n)) < 1e-9:
            return r
    return None


def mean_duties(trials: Iterable[Trial], controller: str = "force") -> dict[float, list[float]]:
    """Mean final duty per finger (1..3) per set-point over the force-controlled trials (all objects)."""
    acc: dict[float, list[list[float]]] = {}
    for t in trials:
        if t.controller != controller or not t.reached:
            continue
        acc.setdefault(float(t.target_n), []).append([float(x) for x in t.duty_pct])
    out = {}
    for f, ds in sorted(acc.items(), reverse=True):
        a = np.asarray(ds, dtype=float)
        out[f] = [round(float(np.nanmean(a[:, j])), 2) if np.isfinite(a[:, j]).any() else float("nan")
                  for j in range(a.shape[1])]
    return out


def fixed_duty_choice(duties: dict[float, list[float]], ref_force_n: float = 2.0,
                      override_pct: float | None = None) -> tuple[list[float], str]:
    """The one fixed duty (per finger) the no-force-control baseline uses for every object.

    `override_pct` (--baseline-duty) sets every finger to that duty; otherwise the
    mean final duty per finger of the set-point nearest to `ref_force_n` (2 N: the
    paper's best set-point for the sturdier cup). Returns (duties, how it was chosen).
    """
    if override_pct is not None:
        return [float(override_pct)] * 3, f"--baseline-duty {override_pct:g} % on every finger"
    if not duties:
        raise ValueError("no force-controlled trial reached its target: no duty to copy")
    f = min(duties, key=lambda x: (abs(x - ref_force_n), -x))
    return list(duties[f]), f"mean final duty of the force-controlled {fmt_force(f)} N set-point"


# ------------------------------------------------------------------ trends and comparison


def _spearman(x: Sequence[float], y: Sequence[float]) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return 0.0
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    return float(np.corrcoef(rx, ry)[0, 1])


def trends(rows: Sequence[dict]) -> dict[str, dict]:
    """Per object: rank correlation of force with dropped % (paper: negative) and damage % (positive)."""
    out = {}
    for obj in dict.fromkeys(r["object"] for r in rows):
        rs = [r for r in rows if r["object"] == obj]
        f = [r["target_n"] for r in rs]
        d = [r["dropped_pct"] for r in rs]
        g = [damage_pct(r) for r in rs]
        out[obj] = {
            "drop_vs_force_rho": round(_spearman(f, d), 3),
            "damage_vs_force_rho": round(_spearman(f, g), 3),
            "drops_fall": bool(_spearman(f, d) < 0 or (max(d) == 0 if d else True)),
            "damage_rises": bool(_spearman(f, g) > 0 or (max(g) == 0 if g else True)),
        }
    return out


def comparison(fc_rows: Sequence[dict], fc_best: dict, matched_rows: Sequence[dict],
               fixed_rows: Sequence[dict]) -> dict:
    """Force control at its best set-point vs the duty baselines, per object, in success % (no drop, no damage).

    `matched_rows`: duty-matched trials (target_n = the set-point whose duty was copied);
    `fixed_rows`: one row per object (the one fixed duty).
    """
    per_obj = {}
    for obj in dict.fromkeys(r["object"] for r in fc_rows):
        b = fc_best.get(obj)
        r = row_for(fc_rows, obj, b)
        fc_succ = r["success_pct"] if r else max((x["success_pct"] for x in fc_rows if x["object"] == obj), default=0.0)
        m_rows = [x for x in matched_rows if x["object"] == obj]
        m_best = max(m_rows, key=lambda x: (x["success_pct"], -x["target_n"]), default=None)
        m_same = row_for(matched_rows, obj, b)
        f_rows = [x for x in fixed_rows if x["object"] == obj]
        per_obj[obj] = {
            "force_best_n": b,
            "force_success_pct": fc_succ,
            "matched_same_setpoint_success_pct": m_same["success_pct"] if m_same else None,
            "matched_best_success_pct": m_best["success_pct"] if m_best else None,
            "matched_best_from_n": m_best["target_n"] if m_best else None,
            "fixed_success_pct": f_rows[0]["success_pct"] if f_rows else None,
        }
    vals = lambda k: [v[k] for v in per_obj.values() if v[k] is not None]  # noqa: E731
    mean = lambda xs: round(float(np.mean(xs)), 1) if xs else None  # noqa: E731
    summary = {
        "force_mean_success_pct": mean(vals("force_success_pct")),
        "fixed_mean_success_pct": mean(vals("fixed_success_pct")),
        "matched_same_setpoint_mean_success_pct": mean(vals("matched_same_setpoint_success_pct")),
    }
    fcm, fxm = summary["force_mean_success_pct"], summary["fixed_mean_success_pct"]
    summary["force_beats_fixed"] = bool(fcm is not None and fxm is not None and fcm > fxm)
    return {"objects": per_obj, **summary}


def comparison_sentence(cmp: dict, fixed_desc: str, fixed_duty: Sequence[float]) -> str:
    fcm, fxm = cmp.get("force_mean_success_pct"), cmp.get("fixed_mean_success_pct")
    duty_txt = "/".join(f"{d:.1f}" for d in fixed_duty)
    if fcm is None or fxm is None:
        return "Comparison incomplete: a baseline was not run."
    verdict = "beats" if fcm > fxm else ("ties with" if fcm == fxm else "does NOT beat")
    return (f"Force control at each object's best set-point succeeds (no drop, no damage) in {fcm:.0f} % of grasps on "
            f"average over the objects; one fixed duty for all objects ({duty_txt} % on fingers 1/2/3, {fixed_desc}) "
            f"succeeds in {fxm:.0f} %: force control {verdict} the fixed-duty baseline.")


# ------------------------------------------------------------------ report layout


def _cell(v: float, bold: bool, ci=None) -> str:
    s = "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.0f} %"
    s = f"**{s}**" if bold else s
    return s + (f" [{ci[0]:.0f}-{ci[1]:.0f}]" if ci else "")


def table_i_markdown(rows: Sequence[dict], best: dict | None = None, objects: Sequence[str] | None = None,
                     first_col: str = "Target contact force of the opposable finger (N)",
                     key_fmt=fmt_force) -> str:
    """Rows = set-points (high to low), two columns per object: dropped % and deformed % (broken % for
    the eggshell); the best set-point of each object in bold, like the paper's Table I; a row with
    `*_ci95` shows the 95 % Wilson interval in brackets."""
    best = best or {}
    objs = list(objects) if objects is not None else list(dict.fromkeys(r["object"] for r in rows))
    forces = sorted({float(r["target_n"]) for r in rows if r["object"] in objs}, reverse=True)
    head = [first_col]
    for o in objs:
        head += [f"{label(o)}: dropped", f"{label(o)}: {damage_word(o)}"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for f in forces:
        cells = [key_fmt(f)]
        for o in objs:
            r = row_for(rows, o, f)
            b = best.get(o) is not None and abs(best[o] - f) < 1e-9
            if r is None:
                cells += ["-", "-"]
            else:
                dk = "broken" if o == "eggshell" else "deformed"
                cells += [_cell(r["dropped_pct"], b, r.get("dropped_ci95")), _cell(r[f"{dk}_pct"], b, r.get(f"{dk}_ci95"))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paper_table_markdown(objects: Sequence[str] = ("plastic-cup", "paper-cup")) -> str:
    rows = []
    for o in objects:
        for f, (d, g) in PAPER_TABLE_I.get(o, {}).items():
            rows.append({"object": o, "target_n": f, "dropped_pct": float(d), "deformed_pct": float(g),
                         "broken_pct": 0.0})
    return table_i_markdown(rows, PAPER_BEST, [o for o in objects if o in PAPER_TABLE_I])


def paper_versus_ci(rows: Sequence[dict]) -> dict:
    """Where each of the paper's Table I percentages falls against the project's 95 % interval.

    Returns {"cells": [{object, target_n, what, paper_pct, project_pct, ci95, paper_is}], "within": k, "of": n}
    with paper_is = below / within / above the project's interval (computed, never written by hand).
    """
    cells = []
    for r in rows:
        p = PAPER_TABLE_I.get(r["object"], {}).get(float(r["target_n"]))
        if p is None:
            continue
        for what, pv in (("dropped", p[0]), ("deformed", p[1])):
            ci = r.get(f"{what}_ci95")
            if not ci:
                continue
            cells.append({"object": r["object"], "target_n": r["target_n"], "what": what, "paper_pct": float(pv),
                          "project_pct": r[f"{what}_pct"], "ci95": ci, "paper_is": versus_range(float(pv), *ci)})
    k = sum(c["paper_is"] == "within" for c in cells)
    return {"cells": cells, "within": k, "of": len(cells)}


def side_by_side_markdown(rows: Sequence[dict], objects: Sequence[str] | None = None) -> str:
    """Project vs paper, per object and set-point: dropped % and deformed %."""
    objs = list(objects) if objects is not None else list(dict.fromkeys(r["object"] for r in rows))
    lines = ["| object | set-point (N) | dropped % (project / paper) | deformed % (project / paper) |",
             "|---|---|---|---|"]
    for o in objs:
        if o not in PAPER_TABLE_I:
            continue
        for r in [r for r in rows if r["object"] == o]:
            p = PAPER_TABLE_I[o].get(float(r["target_n"]))
            ps = (f"{p[0]}", f"{p[1]}") if p else ("-", "-")
            lines.append(f"| {label(o)} | {fmt_force(r['target_n'])} | {r['dropped_pct']:.0f} / {ps[0]} | "
                         f"{r['deformed_pct']:.0f} / {ps[1]} |")
    return "\n".join(lines)


def baseline_markdown(matched_rows: Sequence[dict], fixed_rows: Sequence[dict], duties: dict[float, list[float]],
                      fixed_duty: Sequence[float], objects: Sequence[str] | None = None) -> str:
    """The no-force-control baseline laid out like Table I: rows = the set-point whose final duty was copied."""
    out = []
    if matched_rows:
        objs = list(objects) if objects is not None else list(dict.fromkeys(r["object"] for r in matched_rows))

        def key_fmt(f):
            d = duties.get(f)
            return f"{fmt_force(f)} ({'/'.join(f'{x:.0f}' for x in d)} %)" if d else fmt_force(f)

        out.append(table_i_markdown(matched_rows, None, objs,
                                    first_col="Duty copied from set-point (N) (duty of fingers 1/2/3)",
                                    key_fmt=key_fmt))
    if fixed_rows:
        out.append("")
        out.append(f"One fixed duty for every object: {'/'.join(f'{x:.1f}' for x in fixed_duty)} % "
                   "(fingers 1/2/3)\n")
        out.append("| object | trials | dropped | deformed / broken | success |")
        out.append("|---|---|---|---|---|")
        for r in fixed_rows:
            dmg = r["broken_pct"] if r["object"] == "eggshell" else r["deformed_pct"]
            out.append(f"| {label(r['object'])} | {r['trials']} | {r['dropped_pct']:.0f} % | {dmg:.0f} % | "
                       f"{r['success_pct']:.0f} % |")
    return "\n".join(out)


# ------------------------------------------------------------------ hardness

# RIGID_SLOPE_N_PER_DEG (N per degree of post-contact stiffness): the hardness config's default threshold
#: the post-contact part must raise the force by at least this much to be judged
MIN_FORCE_RISE_N = 0.3


def contact_onset(force: Sequence[float], contact: Sequence[bool] | None = None, threshold_n: float = 0.15,
                  hold: int = 3) -> int | None:
    """First sample from which the contact flag (or F_c > threshold) holds for `hold` samples."""
    f = np.asarray(force, float)
    on = f > threshold_n
    if contact is not None:
        on = on & np.asarray(contact, bool)
    run = 0
    for i, v in enumerate(on):
        run = run + 1 if v else 0
        if run >= hold:
            return i - hold + 1
    return None


def hardness_fit(bend_deg: Sequence[float], force_n: Sequence[float], contact: Sequence[bool] | None = None,
                 threshold_n: float = 0.15) -> dict:
    """Fit force against bend over the post-contact part of a press.

    The stiffness `slope_n_per_deg` (N/deg) is the inverse of the least-squares
    slope of bend on force (`compliance_deg_per_n`): force is the well-spread
    regressor, so a rigid object whose bend barely moves gives a small, stable
    compliance instead of a noise-dominated force-on-bend slope. Also returns the
    direct least-squares force-on-bend slope, the bend change and the force rise.
    """
    b = np.asarray(bend_deg, float)
    f = np.asarray(force_n, float)
    i0 = contact_onset(f, contact, threshold_n)
    res = {"onset_index": i0, "n": 0, "slope_n_per_deg": float("nan"), "compliance_deg_per_n": float("nan"),
           "ls_force_on_bend_n_per_deg": float("nan"), "bend_change_deg": float("nan"),
           "force_rise_n": float("nan"), "bend_at_contact_deg": float("nan")}
    if i0 is None:
        return res
    # up to the force maximum: beyond it the press is over (vent, fault)
    i1 = i0 + int(np.argmax(f[i0:])) + 1
    bb, ff = b[i0:i1], f[i0:i1]
    ok = np.isfinite(bb) & np.isfinite(ff)
    bb, ff = bb[ok], ff[ok]
    res["n"] = int(len(bb))
    res["bend_at_contact_deg"] = float(bb[0]) if len(bb) else float("nan")
    if len(bb) < 5:
        return res
    rise = float(ff.max() - ff[0])
    res["force_rise_n"] = rise
    lo, hi = np.percentile(bb, [5, 95])
    res["bend_change_deg"] = float(hi - lo)
    if np.ptp(ff) > 0:
        c = float(np.polyfit(ff, bb, 1)[0])
        res["compliance_deg_per_n"] = c
        res["slope_n_per_deg"] = float(1.0 / c) if c > 1e-3 else 1e3
    if np.ptp(bb) > 0:
        res["ls_force_on_bend_n_per_deg"] = float(np.polyfit(bb, ff, 1)[0])
    return res


def classify_hardness(fit: dict, rigid_slope_n_per_deg: float = RIGID_SLOPE_N_PER_DEG,
                      min_force_rise_n: float = MIN_FORCE_RISE_N) -> str:
    """"rigid" if the post-contact stiffness is at least the threshold, "soft" below it,
    "unknown" without a contact or with too small a force rise to judge."""
    if fit.get("onset_index") is None or not (fit.get("force_rise_n", 0.0) >= min_force_rise_n):
        return "unknown"
    s = fit.get("slope_n_per_deg", float("nan"))
    if not math.isfinite(s):
        return "unknown"
    return "rigid" if s >= rigid_slope_n_per_deg else "soft"


EXPECTED_CLASS = {"spray-can": "rigid", "woolly-hat": "soft"}


def bend_at_duty(duty_pct: Sequence[float], bend_deg: Sequence[float], target_pct: float) -> float:
    """Bend read off a free-space ramp at a duty (linear interpolation over a monotone envelope)."""
    d = np.asarray(duty_pct, float)
    b = np.asarray(bend_deg, float)
    ok = np.isfinite(d) & np.isfinite(b)
    d, b = d[ok], b[ok]
    if len(d) < 2:
        return float("nan")
    order = np.argsort(d, kind="stable")
    d, b = d[order], b[order]
    # average repeated duties, then interpolate
    ud, inv = np.unique(d, return_inverse=True)
    ub = np.bincount(inv, weights=b) / np.bincount(inv)
    return float(np.interp(target_pct, ud, ub))
