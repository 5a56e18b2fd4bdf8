"""The robustness sweep's grid and scoring: the shipped gains across plant variations (issue 14 item 5).

Each run is closed_loop's step-response and contact-switch scenario on one plant point; the command line,
with the report table and the knobs explained, is tools/robustness_sweep.py (results in docs/control.md).
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, replace

from softhand.config import load_hand

from . import closed_loop as S

RANGES = {
    "gain": (0.5, 2.0, (0.5, 0.75, 1.0, 1.5, 2.0)),
    "dead_time_s": (0.0, 0.033, (0.0, 0.010, 0.020, 0.033)),
    "ripple": (1.0, 6.0, (1.0, 2.0, 4.0, 6.0)),
    "hysteresis": (0.0, 0.10, (0.0, 0.05, 0.10)),
    "stiffness": (0.3, 3.0, (0.3, 1.0, 3.0)),
}
NOMINAL = {"gain": 1.0, "dead_time_s": 0.0, "ripple": 1.0, "hysteresis": 0.0, "stiffness": 1.0}
OVERSHOOT_MAX_N = 0.2
SETTLING_MAX_S = 1.0


def nominal(profile: str) -> dict:
    """The scene as written: its own FSR hysteresis (10 % in the realistic profile), no extra dead time."""
    return {**NOMINAL, "hysteresis": S.nominal_hysteresis(profile)}


def grid(quick: bool = False, profile: str = "realistic") -> list[dict]:
    nom = nominal(profile)
    if quick:
        return [dict(nom), {**nom, "gain": 2.0}, {**nom, "dead_time_s": 0.033}]
    pts = [dict(nom)]
    for k, (_, _, levels) in RANGES.items():
        pts += [{**nom, k: v} for v in levels if abs(v - nom[k]) > 1e-12]
    for combo in itertools.product(*[(lo, hi) for lo, hi, _ in RANGES.values()]):
        pts.append(dict(zip(RANGES, combo)))
    return pts


def one(point: dict, gains, hold_s: float, seed: int, profile: str = "realistic") -> dict:
    plant = S.Plant(**point)
    st = S.step_scenario(plant, gains, hold_s, seed=seed, profile=profile)
    sw = S.switch_scenario(plant, gains, hold_s, seed=seed, profile=profile)
    # settling: of the estimate about the set-point (what the controller controls; the truth drifts with
    # the estimator's creep and hysteresis, a steady-state error reported on its own); overshoot: of the
    # truth beyond its final value (what the object feels, PWM ripple averaged out)
    settle = [st["settling_up_s"], st["settling_down_s"], sw.get("settling_est_s")]
    settle_truth = [st["settling_up_truth_avg_s"], st["settling_down_truth_avg_s"], sw.get("settling_truth_avg_s")]
    over = [st["overshoot_final_truth_avg_n"], sw.get("overshoot_final_truth_avg_n", 0.0)]
    worst_settle = None if any(x is None for x in settle) else max(settle)
    fail = [f"overshoot {max(over):.2f} N"] if max(over) > OVERSHOOT_MAX_N else []
    if st["segments"][0].get("duty_end_pct", 0.0) >= load_hand().limits.max_duty_pct - 0.5:
        fail = ["3 N out of reach at the duty limit"]  # the plant, not the controller
        return {"point": point, "settling_up_s": None, "settling_down_s": None, "settling_switch_s": None,
                "overshoot_step_n": 0.0, "overshoot_switch_n": sw.get("overshoot_truth_n"),
                "duty_band_switch_pct": sw.get("duty_band_pct"), "fail": fail, "infeasible": True}
    if worst_settle is None:
        fail.append("never settles")
    elif worst_settle > SETTLING_MAX_S:
        fail.append(f"settling {worst_settle:.2f} s")
    if not sw.get("switched"):
        fail.append("no contact switch")
    return {"point": point, "settling_up_s": settle[0], "settling_down_s": settle[1], "settling_switch_s": settle[2],
            "overshoot_step_n": over[0], "overshoot_switch_n": over[1], "duty_band_switch_pct": sw.get("duty_band_pct"),
            "truth_ripple_pp_n": st.get("truth_ripple_pp_n"), "sse_truth_n": st.get("sse_truth_n"),
            "truth_avg": {"settling_up_s": settle_truth[0], "settling_down_s": settle_truth[1],
                          "settling_switch_s": settle_truth[2]},
            "raw": {"settling_up_s": st["settling_up_truth_s"], "settling_down_s": st["settling_down_truth_s"],
                    "settling_switch_s": sw.get("settling_truth_s"), "overshoot_step_n": st["overshoot_truth_n"]},
            "fail": fail, "infeasible": False}


def sweep(gain_profile: str | None = None, quick: bool = False, hold_s: float = 3.0, seed: int = 1, law: str | None = None,
          progress=None, profile: str = "realistic", **gain_over) -> dict:
    cfg = load_hand()
    g = cfg.gains(gain_profile)
    over = {k: v for k, v in dict(gain_over, law=law).items() if v is not None}
    if over:
        g = replace(g, **over)
    rows = []
    for k, p in enumerate(grid(quick, profile)):
        rows.append(one(p, g, hold_s, seed, profile))
        if progress:
            progress(k + 1, rows[-1])
    return {"sim_profile": profile, "profile": gain_profile or cfg.control.profile, "gains": asdict(g), "rows": rows,
            "failed": sum(1 for r in rows if r["fail"] and not r["infeasible"]),
            "infeasible": sum(1 for r in rows if r["infeasible"]), "runs": len(rows)}


TUNE_PLANTS = ({}, {"gain": 2.0}, {"gain": 0.8}, {"dead_time_s": 0.033}, {"gain": 2.0, "dead_time_s": 0.033})


def tune(kps, kis, weights, profile: str = "realistic", hold_s: float = 3.0, progress=None) -> list[dict]:
    """Grid search of Kp x Ki x set-point weight over TUNE_PLANTS (nominal and the hard corners).

    Score: the number of failing plants first, then the worst settling. The result is a
    starting point for the hand, measured on the simulator; retune on the real hand."""
    cfg = load_hand()
    base = cfg.gains()
    out = []
    for kp, ki, b in itertools.product(kps, kis, weights):
        g = replace(base, kp=kp, ki=ki, setpoint_weight=b)
        rows = [one({**nominal(profile), **p}, g, hold_s, 1, profile) for p in TUNE_PLANTS]
        ok = [r for r in rows if not r["infeasible"]]
        worst = max((max(x for x in (r["settling_up_s"], r["settling_down_s"], r["settling_switch_s"]) if x is not None)
                     if all(x is not None for x in (r["settling_up_s"], r["settling_down_s"], r["settling_switch_s"]))
                     else 99.0) for r in ok)
        res = {"kp": kp, "ki": ki, "setpoint_weight": b, "fails": sum(1 for r in ok if r["fail"]),
               "worst_settling_s": worst,
               "worst_overshoot_n": max(max(r["overshoot_step_n"], r["overshoot_switch_n"] or 0.0) for r in ok),
               "nominal": rows[0]}
        out.append(res)
        if progress:
            progress(res)
    return sorted(out, key=lambda r: (r["fails"], r["worst_settling_s"], r["worst_overshoot_n"]))
