"""Tables of the adaptive policy (issue 19): per-object outcomes with intervals, and adaptive vs the best
fixed set-point (safe-grasp's metrics.adaptive and metrics.adaptive_versus, REPRODUCTION.md)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from softhand.metrics import wilson_ci95_pct

from .tables import PAPER_BEST, PAPER_TABLE_I, PAPER_TRIALS, Trial, _nanmean3, _pct, fmt_force, label, row_for


def adaptive_rows(trials: Iterable[Trial], objects: Sequence[str] | None = None) -> list[dict]:
    """metrics.adaptive: one row per object {object, trials, dropped_pct, deformed_pct, broken_pct, success_pct,
    success_ci95, final_force_n_mean} (and each percentage's `_ci95`) over the `adaptive` trials."""
    ts = [t for t in trials if t.controller == "adaptive"]
    objs = list(objects) if objects is not None else list(dict.fromkeys(t.object for t in ts))
    rows = []
    for obj in objs:
        g = [t for t in ts if t.object == obj]
        if not g:
            continue
        n = len(g)
        row = {"object": obj, "trials": n}
        for name, k in (("dropped", sum(t.dropped for t in g)), ("deformed", sum(t.deformed for t in g)),
                        ("broken", sum(t.broken for t in g)), ("success", sum(t.success for t in g))):
            row[f"{name}_pct"] = _pct(k, n)
            row[f"{name}_ci95"] = wilson_ci95_pct(k, n)
        row["successes"] = sum(t.success for t in g)
        # the outcome rule is the fixed set-points' (not dropped, deformed or broken); a grasp that was never
        # lifted (a controller vented it, e.g. stale state on a loaded machine) is counted here as well
        row["not_lifted"] = sum(not t.lifted for t in g)
        lifted = [t for t in g if t.lifted]
        row["lifted_success_pct"] = _pct(sum(t.success for t in lifted), len(lifted))
        row["lifted_success_ci95"] = wilson_ci95_pct(sum(t.success for t in lifted), len(lifted))
        f = [t.target_n for t in g if math.isfinite(t.target_n)]
        row["final_force_n_mean"] = round(float(np.mean(f)), 3) if f else None
        row["final_force_n_range"] = [round(min(f), 3), round(max(f), 3)] if f else None
        row["max_squeeze_mean_n"] = _nanmean3([t.max_squeeze_n for t in g])
        rows.append(row)
    return rows


def _successes(row: dict) -> tuple[int, int]:
    n = int(row["trials"])
    return int(round(row["success_pct"] * n / 100.0)), n


def versus_word(a: tuple[int, int], b: tuple[int, int]) -> str:
    """`higher` / `lower` when the two 95 % Wilson intervals do not overlap, else `indistinguishable`."""
    ca, cb = wilson_ci95_pct(*a), wilson_ci95_pct(*b)
    if ca is None or cb is None:
        return "not comparable"
    if ca[0] > cb[1]:
        return "higher"
    if ca[1] < cb[0]:
        return "lower"
    return "indistinguishable"


def best_single_setpoint(fixed_rows: Sequence[dict], objects: Sequence[str]) -> float | None:
    """The one fixed set-point that does best for all objects at once: the highest lowest success over the
    objects (tie: the higher mean success, then the lower force). None without a set-point tried on all."""
    forces = sorted({r["target_n"] for r in fixed_rows})
    best, key = None, None
    for f in forces:
        rs = [row_for(fixed_rows, o, f) for o in objects]
        if any(r is None for r in rs):
            continue
        s = [r["success_pct"] for r in rs]
        k = (min(s), float(np.mean(s)), -f)
        if key is None or k > key:
            best, key = f, k
    return best


def adaptive_versus(adaptive: Sequence[dict], fixed_rows: Sequence[dict]) -> dict:
    """Per object: the adaptive success against (a) this run's fixed set-point at the paper's best for that
    object, (b) the best single fixed set-point for all objects, (c) the paper's own success at its best;
    each with its 95 % interval and a word computed from the intervals (versus_word)."""
    objs = [r["object"] for r in adaptive]
    single = best_single_setpoint(fixed_rows, objs)
    out = {"best_single_setpoint_n": single, "rule": "higher / lower: the 95 % Wilson intervals do not overlap; "
           "otherwise indistinguishable", "objects": {}}
    for a in adaptive:
        o = a["object"]
        ka = _successes(a)
        d = {"adaptive": {"success_pct": a["success_pct"], "success_ci95": a["success_ci95"], "trials": a["trials"]}}
        pb = PAPER_BEST.get(o)
        for name, f in (("paper_best_setpoint", pb), ("best_single_setpoint", single)):
            r = row_for(fixed_rows, o, f) if f is not None else None
            if r is None:
                d[name] = {"target_n": f, "success_pct": None, "success_ci95": None, "trials": 0,
                           "word": "not measured" if f is not None else "no such set-point"}
                continue
            kb = _successes(r)
            d[name] = {"target_n": f, "success_pct": r["success_pct"], "success_ci95": r["success_ci95"],
                       "trials": r["trials"], "word": versus_word(ka, kb)}
        if pb is not None and o in PAPER_TABLE_I:
            dr, df = PAPER_TABLE_I[o][pb]
            k = int(round((100 - dr - df) / 100.0 * PAPER_TRIALS))  # dropped and deformed never overlap there
            d["paper_reported"] = {"target_n": pb, "success_pct": _pct(k, PAPER_TRIALS),
                                   "success_ci95": wilson_ci95_pct(k, PAPER_TRIALS), "trials": PAPER_TRIALS,
                                   "word": versus_word(ka, (k, PAPER_TRIALS))}
        out["objects"][o] = d
    return out


def _pct_ci(p, ci) -> str:
    if p is None or not math.isfinite(p):
        return "-"
    return f"{p:.0f} %" + (f" [{ci[0]:.0f}, {ci[1]:.0f}]" if ci else "")


def adaptive_markdown(rows: Sequence[dict]) -> str:
    L = ["| object | trials | success | dropped | damaged | not lifted | success of the lifted | final force of finger 3 "
         "(mean, range) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dmg = ("broken", r["broken_pct"], r["broken_ci95"]) if r["object"] == "eggshell" else \
            ("deformed", r["deformed_pct"], r["deformed_ci95"])
        fr = r.get("final_force_n_range")
        L.append(f"| {label(r['object'])} | {r['trials']} | {_pct_ci(r['success_pct'], r['success_ci95'])} | "
                 f"{_pct_ci(r['dropped_pct'], r['dropped_ci95'])} | {dmg[0]} {_pct_ci(dmg[1], dmg[2])} | "
                 f"{r.get('not_lifted', 0)} | {_pct_ci(r.get('lifted_success_pct'), r.get('lifted_success_ci95'))} | "
                 + (f"{r['final_force_n_mean']:.2f} N ({fr[0]:.2f}-{fr[1]:.2f})" if fr else "-") + " |")
    return "\n".join(L)


def adaptive_versus_markdown(v: dict) -> str:
    single = v.get("best_single_setpoint_n")
    L = ["| object | adaptive success | fixed at the paper's best set-point (this run) | "
         f"best single fixed set-point for all objects ({fmt_force(single) + ' N' if single is not None else 'none'}) "
         "| the paper's success at its best |", "|---|---|---|---|---|"]

    def cell(d):
        if not d or d.get("success_pct") is None:
            return (d or {}).get("word", "-")
        f = d.get("target_n")
        return (f"{fmt_force(f)} N: " if f is not None else "") + \
            f"{_pct_ci(d['success_pct'], d['success_ci95'])} (n {d['trials']}): adaptive **{d['word']}**"

    for o, d in v["objects"].items():
        a = d["adaptive"]
        L.append(f"| {label(o)} | {_pct_ci(a['success_pct'], a['success_ci95'])} (n {a['trials']}) | "
                 f"{cell(d.get('paper_best_setpoint'))} | {cell(d.get('best_single_setpoint'))} | "
                 f"{cell(d.get('paper_reported')) if d.get('paper_reported') else 'not given'} |")
    L += ["", f"Words: {v['rule']}."]
    return "\n".join(L)
