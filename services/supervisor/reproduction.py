"""REPRODUCTION.md: every figure and table of the paper beside the project's value, the difference
computed from the numbers (below / within / above the paper's range, PAPER_RANGES), and the wall
time of every part. Written by `experiment all` and `demo` (experiments/all.py).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from pathlib import Path

from softhand import metrics as M
from softhand.registry import PAPER_EXPERIMENTS as ORDER

from . import tables as T
from .results import _atomic_write


def _get(d, *path, default=None):
    for p in path:
        if not isinstance(d, dict) or p not in d:
            return default
        d = d[p]
    return d


def _num(x, nd=2, unit=""):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, float)):
        return f"{x:.{nd}f}{unit}"
    return str(x)


def _first(d: dict, keys, default=None):
    for k in keys:
        v = _get(d, *k) if isinstance(k, tuple) else d.get(k) if isinstance(d, dict) else None
        if v is not None:
            return v
    return default


#: The paper's numbers as closed ranges, one reading rule for all (docs/results.md, "How the difference
#: column is computed"): a range the paper states is taken as stated; "roughly / approximately X" is X +-25 %;
#: a bare number is the interval its printed digits round from. (lo, hi, the paper's words)
PAPER_RANGES = {
    "estimation_error_n": (0.01, 0.15, "0.01 to 0.15 N"),
    "step_rms_n": (0.05, 0.15, "0.1 N"),
    "step_settling_s": (0.30, 0.50, "roughly 400 ms"),
    "switch_settling_s": (0.60, 1.00, "roughly 800 ms"),
    "switch_rms_n": (0.205, 0.215, "0.21 N"),
    "switch_duty_pct": (45.0, 55.0, "45 % - 55 %"),
    "switch_duty_band_pct": (7.5, 12.5, "45-55 %: a band of roughly 10 points"),
    "switch_overshoot_n": (0.0, 0.05, "did not overshoot (below 0.05 N counts as none)"),
}


def versus(value, key: str, unit: str = "") -> str:
    """'<below|within|above> the paper's range lo-hi (x ratio to its middle)', computed from the number."""
    lo, hi, words = PAPER_RANGES[key]
    word = M.versus_range(value, lo, hi)
    if word is None:
        return "Not measured."
    mid = 0.5 * (lo + hi)
    ratio = f", {value / mid:.2g}x its middle" if mid > 0 and word != "within" else ""
    return f"{word.capitalize()} the paper's range {lo:g}-{hi:g}{unit} (from \"{words}\"{ratio})."


def same_or(a, b, words=("same", "different")) -> str:
    return (words[0] if a == b else words[1]).capitalize() + "."


def rows_calibration(m: dict) -> list[tuple]:
    fingers = m.get("fingers") or {}
    degs = {k: v.get("degree") for k, v in fingers.items()}
    r2 = {k: v.get("r2") for k, v in fingers.items()}
    deg_txt = ", ".join(f"finger {k}: {d}" for k, d in degs.items()) or "-"
    r2_txt = ", ".join(f"{k}: {_num(v, 4)}" for k, v in r2.items()) or "-"
    n4 = sum(1 for d in degs.values() if d == 4)
    reps = m.get("reps")
    return [
        ("Fig. 5 (bottom): polynomial degree chosen by BIC", "4 for every finger", deg_txt,
         f"Degree 4 for {n4} of {len(degs)} fingers." if degs else "Not run."),
        ("Fig. 5 (top): fit quality", "high R² (value not given)", r2_txt,
         f"Lowest R² {_num(m.get('r2_min'), 4)}; the paper gives no number to compare." if degs else "Not run."),
        ("Calibration data", "35 free-space ramps to 60 kPa per finger",
         f"{reps if reps is not None else '-'} ramps to {m.get('pressure_kpa', '-')} kPa",
         (f"{reps} of the paper's 35 ramps." if isinstance(reps, int) else "Not run.")),
    ]


def rows_estimation(m: dict) -> list[tuple]:
    lo = _first(m, ["single_error_min_n", "min_error_n", "error_min_n"])
    hi = _first(m, ["single_error_max_n", "max_error_n", "error_max_n"])
    rms = _first(m, ["single_error_rms_n", "rms_error_n"])
    if lo is None and hi is None:
        return [("Fig. 7: contact-force estimation error against a scale at ~2 N", "0.01 to 0.15 N", "-",
                 "Not run." if not m else "Not measured.")]
    val = f"{_num(lo, 3)} to {_num(hi, 3)} N" + (f" (RMS {_num(rms, 3)} N)" if rms is not None else "")
    diff = f"Smallest error: {versus(lo, 'estimation_error_n', ' N')} Largest: {versus(hi, 'estimation_error_n', ' N')}"
    return [("Fig. 7: contact-force estimation error against a scale at ~2 N", "0.01 to 0.15 N", val, diff)]


def rows_step(m: dict) -> list[tuple]:
    if not m:
        return [("Fig. 8: step 0 -> 3 -> 2 N", "RMS 0.1 N, settling ~400 ms", "-", "Not run.")]
    prof, law = m.get("profile"), m.get("law")
    out = []
    profs = m.get("profiles") or {prof: m}
    for name, pm in profs.items():
        tag = f"{name} gains (Kp {_num(pm.get('kp'), 3).rstrip('0').rstrip('.')}, Ki " \
              f"{_num(pm.get('ki'), 3).rstrip('0').rstrip('.')}, {pm.get('law', law) or '-'})"
        up, upt = pm.get("settling_up_s"), pm.get("settling_up_truth_s")
        rng = pm.get("settling_up_truth_range_s")
        out += [
            (f"Fig. 8: up-step settling, ±5 % of the step, {tag}", "~400 ms",
             f"{_num(upt, 2)} s on the truth" + (f" (range {_num(rng[0], 2)}-{_num(rng[1], 2)} s)" if rng else "")
             + f", {_num(up, 2)} s on the estimate",
             "Truth: " + versus(upt, "step_settling_s", " s")),
            (f"Fig. 8: RMS error, {tag}", "0.1 N",
             f"{_num(pm.get('rms_hold_n'), 3)} N over the hold, {_num(pm.get('rms_settled_n'), 3)} N after settling "
             f"(estimate); truth {_num(pm.get('rms_hold_truth_n'), 3)} / {_num(pm.get('rms_settled_truth_n'), 3)} N",
             "Estimate over the hold: " + versus(pm.get("rms_hold_n"), "step_rms_n", " N")),
            (f"Fig. 8: overshoot on the truth, {tag}", "not reported", _num(pm.get("overshoot_truth_n"), 3, " N"),
             "The paper gives no number."),
        ]
    return out


def rows_contact(m: dict) -> list[tuple]:
    if not m:
        return [("Fig. 9: contact switch to 2.5 N", "settles ~800 ms, RMS 0.21 N, duty 45-55 %", "-", "Not run.")]
    out = []
    profs = m.get("profiles") or {m.get("profile"): m}
    for name, pm in profs.items():
        tag = f"{name} gains ({pm.get('law', m.get('law')) or '-'})"
        st = pm.get("settling_up_truth_s")
        rms = pm.get("rms_hold_n")
        band = pm.get("duty_band_pct")
        ov = pm.get("overshoot_truth_n")
        reps = pm.get("repetitions") or []
        p595 = [r.get("duty_p5_p95_pct") for r in reps if r.get("duty_p5_p95_pct")]
        lo5 = min(x[0] for x in p595) if p595 else None
        hi95 = max(x[1] for x in p595) if p595 else None
        out += [
            (f"Fig. 9: settling after contact (2.5 N), {tag}", "~800 ms",
             f"{_num(st, 2)} s (truth, ±5 %), {_num(pm.get('settling_up_s'), 2)} s (estimate)",
             "Truth: " + versus(st, "switch_settling_s", " s")),
            (f"Fig. 9: RMS error, {tag}", "0.21 N", f"{_num(rms, 3)} N over the hold (estimate)",
             versus(rms, "switch_rms_n", " N")),
            (f"Fig. 9: duty while force-controlled, {tag}", "45-55 %",
             f"p5 {_num(lo5, 0)} % - p95 {_num(hi95, 0)} %, band {_num(band, 1)} points",
             f"p5: {versus(lo5, 'switch_duty_pct', ' %')} p95: {versus(hi95, 'switch_duty_pct', ' %')} "
             f"Band: {versus(band, 'switch_duty_band_pct', ' points')}"),
            (f"Fig. 9: overshoot at contact (truth), {tag}", "none", _num(ov, 3, " N"),
             versus(ov, "switch_overshoot_n", " N")),
        ]
    return out


def rows_safe(m: dict) -> list[tuple]:
    if not m or not m.get("table"):
        return [("Table I", "see the paper", "-", "Not run.")]
    rows = m["table"]
    best = m.get("best", {})
    out = []
    vci = m.get("paper_versus_ci95") or T.paper_versus_ci(rows)
    for obj in ("plastic-cup", "paper-cup"):
        rs = [r for r in rows if r["object"] == obj]
        if not rs:
            continue
        pb, b = T.PAPER_BEST[obj], best.get(obj)
        word = "none" if b is None else "same" if b == pb else "lower" if b < pb else "higher"
        out.append((f"Table I, {T.label(obj).lower()}: best set-point", f"{pb:g} N",
                    f"{b:g} N" if b is not None else "none",
                    f"{word.capitalize()}" + ("" if word in ("same", "none") else f" than the paper's {pb:g} N") + "."))
        cells = [c for c in vci["cells"] if c["object"] == obj]
        k = sum(c["paper_is"] == "within" for c in cells)
        above = sum(c["paper_is"] == "above" for c in cells)
        below = sum(c["paper_is"] == "below" for c in cells)
        out.append((f"Table I, {T.label(obj).lower()}: dropped/deformed per set-point", "see Table I",
                    f"{len(cells)} cells, 95 % Wilson intervals in the table below",
                    f"The paper's percentage is within the project's 95 % interval in {k} of {len(cells)} cells, "
                    f"above it in {above}, below it in {below}."))
    if any(r["object"] == "eggshell" for r in rows):
        broke = m.get("eggshell_broken_any")
        mx = max((r["target_n"] for r in rows if r["object"] == "eggshell"), default=None)
        out.append(("Eggshell", "never broke, up to 4 N", "broke" if broke else f"never broke (up to {mx:g} N)",
                    same_or(bool(broke), False)))
    cmp = m.get("comparison")
    if cmp:
        fs, xs = cmp.get("force_mean_success_pct"), cmp.get("fixed_mean_success_pct")
        word = "-" if fs is None or xs is None else "higher" if fs > xs else "equal" if fs == xs else "lower"
        out.append(("Force control vs no force control", "force control grasps without dropping or deforming",
                    f"{_num(fs, 0)} % vs {_num(xs, 0)} % success (force control at best set-point vs one fixed duty)",
                    f"Force control's success is {word} than one fixed duty's." if word != "-" else "Not measured."))
    return out


def rows_hardness(m: dict) -> list[tuple]:
    if not m or not m.get("objects"):
        return [("Fig. 11: hardness", "spray can vs woolly hat told apart", "-", "Not run.")]
    objs = m["objects"]

    def stiff(x):
        return "> 100" if isinstance(x, (int, float)) and x >= 100 else _num(x, 3)

    txt = "; ".join(f"{T.label(k)}: {v['class']} ({stiff(v.get('slope_n_per_deg'))} N/deg)" for k, v in objs.items())
    return [("Fig. 11: hardness from bend vs contact force", "can: bend stops, force rises; hat: both rise",
             txt, ("Same: both classified right." if m.get("correct") else
                   "Different: at least one classification is wrong."))]


def write_reproduction(root: Path, done: dict, wall_s: float, label: str = "all") -> Path:
    get = lambda n: (done.get(n) or {}).get("metrics") or {}  # noqa: E731
    rows = (rows_calibration(get("calibration")) + rows_estimation(get("estimation-accuracy")) +
            rows_step(get("step-response")) + rows_contact(get("contact-switch")) + rows_safe(get("safe-grasp")) +
            rows_hardness(get("hardness")))
    L = ["# Reproduction of Le, Lundell, Kyrki: Safe Grasping with a Force Controlled Soft Robotic Hand", "",
         f"Produced by `softhand {'demo' if label == 'demo' else 'experiment all'}` on "
         f"{_dt.datetime.now().astimezone().isoformat(timespec='seconds')}"
         f"{' (SHORT demo sizes: fewer repetitions and trials than the paper)' if label == 'demo' else ''}. "
         "Each row: the paper's figure or table, the paper's value, the project's value, and the difference "
         "computed from the numbers (below, within or above the paper's range; a stated range as stated, "
         "'roughly X' as X ±25 %, a bare number as its rounding interval). Every experiment's own folder has results.json (all numbers), report.md, plots and "
         "recording.rrd.", "",
         ]
    profs = sorted({str(get(n).get("sim_profile")) for n in ORDER if get(n).get("sim_profile")})
    if profs:
        L += [f"Simulator profile: {', '.join(profs)}.", ""]
    L += ["| paper | paper value | project | difference |", "|---|---|---|---|"]
    for r in rows:
        L.append("| " + " | ".join(str(c).replace("|", "/") for c in r) + " |")
    sg = get("safe-grasp")
    if sg.get("table"):
        L += ["", "## Table I (project)", "", T.table_i_markdown(sg["table"], sg.get("best"),
                                                               sg.get("options", {}).get("objects")),
              "", "## Table I (paper)", "", T.paper_table_markdown()]
        if sg.get("comparison_text"):
            L += ["", sg["comparison_text"]]
    L += ["", "## Runs", "", "| experiment | result | wall time | folder |", "|---|---|---|---|"]
    total = 0.0
    for name in ORDER:
        r = done.get(name)
        if r is None:
            L.append(f"| {name} | not run | - | - |")
            continue
        total += r["wall_s"]
        state = "ok" if r["rc"] == 0 else f"rc {r['rc']}" + (f": {r.get('error')}" if r.get("error") else "")
        L.append(f"| {name} | {state} | {r['wall_s']:.1f} s | `{os.path.relpath(r['out'], root)}` |")
    st = done.get("_stack")
    if st:
        L.append(f"| (simulated hand start) | ok | {st['wall_s']:.1f} s | `services.log` |")
    st = done.get("_stack_b")
    if st:
        L.append(f"| (second simulated hand start, lane B) | ok | {st['wall_s']:.1f} s | `services-lane-b.log` |")
    lane_b = [n for n in ORDER if (done.get(n) or {}).get("lane") == "B"]
    if lane_b:
        L += ["", f"Lane B ({', '.join(lane_b)}) ran on a second simulated hand beside the others (same calibration "
              "model files), so the total wall time is less than the sum of the parts."]
    L += ["", f"Total wall time: {wall_s:.1f} s ({wall_s / 60:.1f} min) on {os.cpu_count()} CPU(s).", ""]
    p = root / "REPRODUCTION.md"
    _atomic_write(p, "\n".join(L))
    summary = {k: {kk: vv for kk, vv in v.items() if kk != "metrics"} for k, v in done.items()}
    _atomic_write(root / "runs.json", json.dumps({"label": label, "wall_s": round(wall_s, 1), "runs": summary},
                                               indent=2, default=str) + "\n")
    return p

