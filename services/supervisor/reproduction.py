"""REPRODUCTION.md: every figure and table of the paper beside the project's value, the difference
computed from the numbers (below / within / above the paper's range, PAPER_RANGES), and the wall
time of every part. Written by `experiment all` and `demo` (experiments/all.py).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import sys
from pathlib import Path

from softhand import metrics as M
from softhand.registry import PAPER_EXPERIMENTS as ORDER

from . import adaptive_tables as AT
from . import tables as T
from .results import _atomic_write


def _num(x, nd=2, unit=""):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, float)):
        return f"{x:.{nd}f}{unit}"
    return str(x)


class MissingMetric(KeyError):
    """A complete run's metrics lack a name the report reads: the experiment and the report disagree (a bug)."""

    def __str__(self) -> str:
        return str(self.args[0])


def need(m: dict, key: str, part: str):
    """m[key] by its declared name (the value may be None: not measurable); a missing key is an error."""
    if key not in m:
        raise MissingMetric(f"{part}: its results.json metrics have no {key!r}")
    return m[key]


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
    part = "calibration"
    fingers = need(m, "fingers", part) if m else {}
    degs = {k: need(v, "degree", part) for k, v in fingers.items()}
    r2 = {k: need(v, "r2", part) for k, v in fingers.items()}
    deg_txt = ", ".join(f"finger {k}: {d}" for k, d in degs.items()) or "-"
    r2_txt = ", ".join(f"{k}: {_num(v, 4)}" for k, v in r2.items()) or "-"
    n4 = sum(1 for d in degs.values() if d == 4)
    reps = need(m, "reps", part) if m else None
    return [
        ("Fig. 5 (bottom): polynomial degree chosen by BIC", "4 for every finger", deg_txt,
         f"Degree 4 for {n4} of {len(degs)} fingers." if degs else "Not run."),
        ("Fig. 5 (top): fit quality", "high R² (value not given)", r2_txt,
         f"Lowest R² {_num(need(m, 'r2_min', part), 4)}; the paper gives no number to compare." if degs
         else "Not run."),
        ("Calibration data", "35 free-space ramps to 60 kPa per finger",
         f"{reps if reps is not None else '-'} ramps to {need(m, 'pressure_kpa', part) if m else '-'} kPa",
         (f"{reps} of the paper's 35 ramps." if isinstance(reps, int) else "Not run.")),
    ]


def rows_estimation(m: dict) -> list[tuple]:
    if not m:
        return [("Fig. 7: contact-force estimation error against a scale at ~2 N", "0.01 to 0.15 N", "-", "Not run.")]
    part = "estimation-accuracy"
    # the hold means, as the paper's Fig. 7 reads (experiments/estimation_accuracy.py); single readings beside
    lo, hi, rms = (need(m, k, part) for k in ("min_error_n", "max_error_n", "rms_error_n"))
    s_rms, s_max = need(m, "single_error_rms_n", part), need(m, "single_error_max_n", part)
    if lo is None and hi is None:
        return [("Fig. 7: contact-force estimation error against a scale at ~2 N", "0.01 to 0.15 N", "-",
                 "Not measured.")]
    val = f"{_num(lo, 3)} to {_num(hi, 3)} N over the hold means (RMS {_num(rms, 3)} N); single readings RMS " \
          f"{_num(s_rms, 3)} N, max {_num(s_max, 3)} N"
    diff = f"Smallest error: {versus(lo, 'estimation_error_n', ' N')} Largest: {versus(hi, 'estimation_error_n', ' N')}"
    return [("Fig. 7: contact-force estimation error against a scale at ~2 N", "0.01 to 0.15 N", val, diff)]


def rows_step(m: dict) -> list[tuple]:
    if not m:
        return [("Fig. 8: step 0 -> 3 -> 2 N", "RMS 0.1 N, settling ~400 ms", "-", "Not run.")]
    part = "step-response"
    out = []
    for name, pm in need(m, "profiles", part).items():
        g = lambda k, pm=pm: need(pm, k, f"{part} profile {name}")  # noqa: E731
        tag = f"{name} gains (Kp {_num(g('kp'), 3).rstrip('0').rstrip('.')}, Ki " \
              f"{_num(g('ki'), 3).rstrip('0').rstrip('.')}, {g('law') or '-'})"
        up, upt = g("settling_up_s"), g("settling_up_truth_s")
        rng = g("settling_up_truth_range_s")
        out += [
            (f"Fig. 8: up-step settling, ±5 % of the step, {tag}", "~400 ms",
             f"{_num(upt, 2)} s on the truth" + (f" (range {_num(rng[0], 2)}-{_num(rng[1], 2)} s)" if rng else "")
             + f", {_num(up, 2)} s on the estimate",
             "Truth: " + versus(upt, "step_settling_s", " s")),
            (f"Fig. 8: RMS error, {tag}", "0.1 N",
             f"{_num(g('rms_hold_n'), 3)} N over the hold, {_num(g('rms_settled_n'), 3)} N after settling "
             f"(estimate); truth {_num(g('rms_hold_truth_n'), 3)} / {_num(g('rms_settled_truth_n'), 3)} N",
             "Estimate over the hold: " + versus(g("rms_hold_n"), "step_rms_n", " N")),
            (f"Fig. 8: overshoot on the truth, {tag}", "not reported", _num(g("overshoot_truth_n"), 3, " N"),
             "The paper gives no number."),
        ]
    return out


def rows_contact(m: dict) -> list[tuple]:
    if not m:
        return [("Fig. 9: contact switch to 2.5 N", "settles ~800 ms, RMS 0.21 N, duty 45-55 %", "-", "Not run.")]
    part = "contact-switch"
    out = []
    for name, pm in need(m, "profiles", part).items():
        g = lambda k, pm=pm: need(pm, k, f"{part} profile {name}")  # noqa: E731
        tag = f"{name} gains ({g('law') or '-'})"
        st = g("settling_up_truth_s")
        rms = g("rms_hold_n")
        band = g("duty_band_pct")
        ov = g("overshoot_truth_n")
        p595 = [p for r in g("repetitions") if (p := need(r, "duty_p5_p95_pct", f"{part} repetition"))]
        lo5 = min(x[0] for x in p595) if p595 else None
        hi95 = max(x[1] for x in p595) if p595 else None
        out += [
            (f"Fig. 9: settling after contact (2.5 N), {tag}", "~800 ms",
             f"{_num(st, 2)} s (truth, ±5 %), {_num(g('settling_up_s'), 2)} s (estimate)",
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
    part = "safe-grasp"
    if not m or not need(m, "table", part):
        return [("Table I", "see the paper", "-", "Not run.")]
    rows = m["table"]
    best = need(m, "best", part)
    out = []
    vci = need(m, "paper_versus_ci95", part)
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
        broke = need(m, "eggshell_broken_any", part)
        mx = max((r["target_n"] for r in rows if r["object"] == "eggshell"), default=None)
        out.append(("Eggshell", "never broke, up to 4 N", "broke" if broke else f"never broke (up to {mx:g} N)",
                    same_or(bool(broke), False)))
    cmp = m.get("comparison")  # declared only when a baseline ran (not with --baseline none)
    if cmp:
        fs, xs = cmp.get("force_mean_success_pct"), cmp.get("fixed_mean_success_pct")
        word = "-" if fs is None or xs is None else "higher" if fs > xs else "equal" if fs == xs else "lower"
        out.append(("Force control vs no force control", "force control grasps without dropping or deforming",
                    f"{_num(fs, 0)} % vs {_num(xs, 0)} % success (force control at best set-point vs one fixed duty)",
                    f"Force control's success is {word} than one fixed duty's." if word != "-" else "Not measured."))
    return out


def rows_hardness(m: dict) -> list[tuple]:
    part = "hardness"
    if not m or not need(m, "objects", part):
        return [("Fig. 11: hardness", "spray can vs woolly hat told apart", "-", "Not run.")]
    objs = m["objects"]

    def stiff(x):
        return "> 100" if isinstance(x, (int, float)) and x >= 100 else _num(x, 3)

    txt = "; ".join(f"{T.label(k)}: {need(v, 'class', part)} ({stiff(need(v, 'slope_n_per_deg', part))} N/deg)"
                    for k, v in objs.items())
    return [("Fig. 11: hardness from bend vs contact force", "can: bend stops, force rises; hat: both rise",
             txt, ("Same: both classified right." if need(m, "correct", part) else
                   "Different: at least one classification is wrong."))]


ROWS = {"calibration": rows_calibration, "estimation-accuracy": rows_estimation, "step-response": rows_step,
        "contact-switch": rows_contact, "safe-grasp": rows_safe, "hardness": rows_hardness}


def part_rows(name: str, fn, run: dict | None) -> list[tuple]:
    """The rows of one part. A metric the report reads and a complete run lacks is a report error, said in the
    row and on stderr; an incomplete run says which metric it did not get to."""
    try:
        return fn((run or {}).get("metrics") or {})
    except MissingMetric as e:
        if run is not None and not run.get("complete"):
            return [(name, "-", "-", f"Incomplete run (rc {run.get('rc')}): {e}.")]
        print(f"REPRODUCTION.md: report error: {e}", file=sys.stderr, flush=True)
        return [(name, "-", "-", f"Report error: {e} (the experiment and the report disagree).")]


def beyond_the_paper_md(sg: dict) -> list[str]:
    """REPRODUCTION.md "Beyond the paper": the adaptive grasp against the fixed set-points (safe-grasp metrics)."""
    if not sg.get("adaptive"):
        return []
    L = ["", "## Beyond the paper", "", "### Adaptive grasp", "",
         "One command for every object (`safe-grasp --policy adaptive`, docs/decisions/0024-adaptive-grasp.md): "
         "touch, stiffness from bend against force, start at half the stiffness-derived limit, raise on slip. "
         "Same cups (trial seeds) and outcome rules as the fixed set-points; brackets: 95 % Wilson intervals.", "",
         AT.adaptive_markdown(sg["adaptive"])]
    if sg.get("adaptive_versus"):
        L += ["", AT.adaptive_versus_markdown(sg["adaptive_versus"])]
    return L


def write_reproduction(root: Path, done: dict, wall_s: float, label: str = "all") -> Path:
    get = lambda n: (done.get(n) or {}).get("metrics") or {}  # noqa: E731
    rows = [r for name, fn in ROWS.items() for r in part_rows(name, fn, done.get(name))]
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
    L += beyond_the_paper_md(sg)
    from .experiments.estimation_accuracy import beyond_markdown  # issue 19: every estimation model side by side

    est_md = beyond_markdown(get("estimation-accuracy"))
    if est_md:
        if "## Beyond the paper" not in L:
            L += ["", "## Beyond the paper"]
        L += ["", est_md]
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

