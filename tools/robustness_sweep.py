"""Robustness sweep: the shipped gains across plant variations (issue 14 item 5, docs/control.md).

    .venv/bin/python tools/robustness_sweep.py                 # the hand's profile, corners + one-at-a-time
    .venv/bin/python tools/robustness_sweep.py --profile paper --json sweep.json
    .venv/bin/python tools/robustness_sweep.py --quick          # 3 runs, for a smoke test

Each run is softhand_services.sim_board.closed_loop (the services' own estimator and controller code on the
simulator's physics, one process, simulated clock): the step-response procedure (65
kPa onto the spray can, 0 -> 3 -> 2 N) and the contact switch (approach, PI to 2.5 N),
scored by the standard metrics (softhand.metrics): settling = last entry of the
ESTIMATE into +-5 % of the step about the set-point (what the controller controls:
on the realistic plant the true force drifts with the FSR's creep and hysteresis,
an estimation error reported in its own column, and the truth's own settling is in
the JSON); overshoot = of the TRUE force past its final value after first reaching it
(softhand.metrics.response_overshoot: a finger pressed beyond the target before force
control starts and brought down has none), averaged over one valve-PWM period (the 30 Hz ripple is the plant's own vibration, which no 60 Hz
controller removes; its size is reported beside). A run FAILS when any overshoot is above 0.2 N or any settling is
above 1 s (or never happens).

Knobs (closed_loop.Plant): plant gain 0.5-2x (finger stiffness, i.e. N per duty-%),
valve dead time 0-33 ms (added between controller and valve), chamber ripple 1-6x,
FSR hysteresis 0-10 % of the reading, object stiffness 0.3-3x. The grid is every
corner of the 5-D box (32 runs) plus each knob alone over its range (the others
nominal).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from softhand_services.sim_board.robustness import OVERSHOOT_MAX_N, RANGES, SETTLING_MAX_S, TUNE_PLANTS, sweep, tune


def _rng(vals, nd=2) -> str:
    v = [x for x in vals if x is not None]
    miss = len(vals) - len(v)
    if not v:
        return "never"
    s = f"{min(v):.{nd}f}-{max(v):.{nd}f}"
    return s + (f" ({miss} never)" if miss else "")


def markdown(res: dict) -> str:
    rows = res["rows"]
    L = [f"Simulator profile `{res['sim_profile']}`. Gains: profile `{res['profile']}` (Kp {res['gains']['kp']:g}, Ki {res['gains']['ki']:g}, "
         f"{res['gains']['law']}, set-point weight {res['gains'].get('setpoint_weight', 1.0):g}). {res['runs']} runs, {res['failed']} fail (overshoot > {OVERSHOOT_MAX_N} N or "
         f"settling of the estimate > {SETTLING_MAX_S:g} s); {res['infeasible']} cannot reach 3 N below the duty "
         "limit (a plant too weak for the paper's step, not counted as failures, left out of the ranges).", "",
         "| knob | value | settling up (s) | settling down (s) | settling at contact (s) | overshoot (N) | "
         "duty band at contact (points) | truth ripple p1-p99 (N) | truth steady-state error (N) | runs failing |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for k, (_, _, levels) in RANGES.items():
        for v in levels:
            sel = [r for r in rows if r["point"][k] == v and not r["infeasible"]]
            if not sel:
                continue
            over = [max(r["overshoot_step_n"], r["overshoot_switch_n"] or 0.0) for r in sel]
            L.append(f"| {k} | {v:g} | {_rng([r['settling_up_s'] for r in sel])} | "
                     f"{_rng([r['settling_down_s'] for r in sel])} | {_rng([r['settling_switch_s'] for r in sel])} | "
                     f"{_rng(over)} | {_rng([r['duty_band_switch_pct'] for r in sel], 1)} | "
                     f"{_rng([r.get('truth_ripple_pp_n') for r in sel])} | {_rng([r.get('sse_truth_n') for r in sel])} | "
                     f"{sum(1 for r in sel if r['fail'])} of {len(sel)} |")
    bad = [r for r in rows if r["fail"] and not r["infeasible"]]
    if bad:
        L += ["", "Failing runs:", "", "| gain | dead time (ms) | ripple | hysteresis | stiffness | why |",
              "|---|---|---|---|---|---|"]
        for r in bad:
            p = r["point"]
            L.append(f"| {p['gain']:g} | {p['dead_time_s'] * 1000:.0f} | {p['ripple']:g} | {p['hysteresis']:g} | "
                     f"{p['stiffness']:g} | {'; '.join(r['fail'])} |")
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", help="gain profile of deploy/hands/sim.toml (default: the hand's)")
    ap.add_argument("--law", help="override the profile's law")
    ap.add_argument("--kp", type=float)
    ap.add_argument("--ki", type=float)
    ap.add_argument("--setpoint-weight", type=float, help="override the profile's set-point weight b (0..1)")
    ap.add_argument("--sim-profile", default="realistic", choices=("realistic", "ideal", "harsh"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--hold-s", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--tune", action="store_true", help="grid-search Kp x Ki x set-point weight over the hard corners")
    ap.add_argument("--kps", default="3,5,8")
    ap.add_argument("--kis", default="10,20,40")
    ap.add_argument("--weights", default="0,0.5")
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    if a.tune:
        fl = lambda s: [float(x) for x in s.split(",")]  # noqa: E731
        res = tune(fl(a.kps), fl(a.kis), fl(a.weights), a.sim_profile, a.hold_s,
                   progress=lambda r: print(f"  Kp {r['kp']:g} Ki {r['ki']:g} b {r['setpoint_weight']:g}: "
                                            f"{r['fails']} fail, worst settling {r['worst_settling_s']:.2f} s, "
                                            f"worst overshoot {r['worst_overshoot_n']:.2f} N", file=sys.stderr, flush=True))
        print("| Kp | Ki | b | failing plants | worst settling (s) | worst overshoot (N) |\n|---|---|---|---|---|---|")
        for r in res:
            print(f"| {r['kp']:g} | {r['ki']:g} | {r['setpoint_weight']:g} | {r['fails']} of {len(TUNE_PLANTS)} | "
                  f"{r['worst_settling_s']:.2f} | {r['worst_overshoot_n']:.2f} |")
        if a.json:
            a.json.write_text(json.dumps(res, indent=1))
        return 0
    res = sweep(a.profile, a.quick, a.hold_s, a.seed, a.law, kp=a.kp, ki=a.ki, setpoint_weight=a.setpoint_weight,
                profile=a.sim_profile,
                progress=lambda k, r: print(f"  run {k}: {r['point']} {'; '.join(r['fail']) or 'ok'}",
                                            file=sys.stderr, flush=True))
    res["wall_s"] = round(time.monotonic() - t0, 1)
    print(markdown(res))
    print(f"\n({res['runs']} runs in {res['wall_s']:.0f} s)")
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
