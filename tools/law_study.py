"""Which reading of the paper's eq. 5 behaves like its Fig. 8 / Fig. 9 with Kp 10, Ki 1.5? (decision 0017)

    .venv/bin/python tools/law_study.py                 # every law, step response and contact switch
    .venv/bin/python tools/law_study.py --seeds 3 --json out.json

Runs softhand_services.sim_board.closed_loop (the services' own code on the simulator's physics, in one
process, faster than real time) for each contract.Law with the paper's gains, and
first identifies the simulated plant open loop (no controller): duty-to-force gain at
the can and the 10-90 % rise time of the force after a duty step, so that the ADR can
state the plant the choice was made on. Nothing here sets a plant parameter.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from softhand.config import GainProfile
from softhand.contract import LAWS, FingerCmd
from softhand_services.sim_board import closed_loop as S


def fmt(x, nd=2) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def identify(seed: int = 1, profile: str = "realistic") -> dict:
    """Open-loop duty steps against the can: force per duty-% and the force's rise/fall times."""
    lp = S.Loop(S.Plant(), GainProfile(0.0, 0.0), seed, profile=profile)
    lp.calibrate(2)
    lp.hand.place("spray-can", trial_seed=seed)
    lp.run(0.3)
    f = lp.hand.fingers[S.FINGER - 1]
    pts = []
    for d in range(30, 86, 5):
        lp.command(FingerCmd("duty", duty_pct=float(d)))
        lp.run(1.5)
        pts.append((d, f.force, f.p))
    d_, F_, P_ = (np.array(x) for x in zip(*pts))
    touching = F_ > 0.05
    k = np.polyfit(d_[touching], F_[touching], 1) if touching.sum() >= 2 else [float("nan"), float("nan")]
    # duty step 50 -> 60 % (mid range), force 10-90 % rise time and dead time
    lp.command(FingerCmd("duty", duty_pct=50.0))
    lp.run(2.0)
    a0 = f.force
    t0 = lp.hand.t
    lp.command(FingerCmd("duty", duty_pct=60.0))
    ts, fs = [], []
    for _ in range(1500):
        lp.hand.step()
        ts.append(lp.hand.t - t0)
        fs.append(f.force)
    ts, fs = np.array(ts), np.array(fs)
    a1 = fs[-1]
    frac = (fs - a0) / (a1 - a0) if a1 != a0 else fs * 0
    t10 = float(ts[np.argmax(frac >= 0.1)])
    t63 = float(ts[np.argmax(frac >= 0.632)])
    t90 = float(ts[np.argmax(frac >= 0.9)])
    return {"force_per_duty_n_per_pct": float(k[0]), "duty_at_contact_pct": float(-k[1] / k[0]) if k[0] else None,
            "force_at_duty": {int(a): round(float(b), 3) for a, b in zip(d_, F_)},
            "pressure_at_duty_kpa": {int(a): round(float(b), 1) for a, b in zip(d_, P_)},
            "step_50_60": {"force_from_n": float(a0), "force_to_n": float(a1), "t10_s": t10, "t63_s": t63,
                           "t90_s": t90}}


def study(seeds: int = 2, hold_s: float = 4.0, profile: str = "realistic") -> dict:
    out = {}
    for law in LAWS:
        g = GainProfile(10.0, 1.5, law=law)
        rows = []
        for s in range(1, seeds + 1):
            st = S.step_scenario(S.Plant(), g, hold_s, seed=s, profile=profile)
            sw = S.switch_scenario(S.Plant(), g, hold_s, seed=s, profile=profile)
            rows.append({"step": {k: v for k, v in st.items() if not k.startswith("_") and k != "segments"},
                         "switch": {k: v for k, v in sw.items() if not k.startswith("_")}})
        out[law] = rows
    return out


def duty_ranges(ok: list) -> str:
    return ", ".join("{:.0f}-{:.0f}".format(*r["duty_p5_p95_pct"]) for r in ok) or "-"


def table(res: dict) -> str:
    L = ["| law | up-step settling ±5 %, truth (s) | down-step (s) | up-step settling, estimate (s) | overshoot truth (N) "
         "| contact switch settling (s) | switch overshoot (N) | switch duty p5-p95 (%) | switch duty band (points) |",
         "|---|---|---|---|---|---|---|---|---|"]

    def rng(vals, nd=2):
        v = [x for x in vals if x is not None]
        if len(v) < len(vals):
            return "not settled" + (f" in {len(vals) - len(v)} of {len(vals)}" if v else "")
        lo, hi = min(v), max(v)
        return fmt(lo, nd) if abs(hi - lo) < 10 ** -nd else f"{fmt(lo, nd)}-{fmt(hi, nd)}"

    for law, rows in res.items():
        st = [r["step"] for r in rows]
        sw = [r["switch"] for r in rows]
        ok = [r for r in sw if r.get("switched")]
        L.append(f"| {law} | {rng([r['settling_up_truth_s'] for r in st])} | {rng([r['settling_down_truth_s'] for r in st])} "
                 f"| {rng([r['settling_up_s'] for r in st])} "
                 f"| {rng([r['overshoot_truth_n'] for r in st])} | {rng([r.get('settling_truth_s') for r in ok]) if ok else 'no switch'} "
                 f"| {rng([r.get('overshoot_truth_n') for r in ok]) if ok else '-'} "
                 f"| {duty_ranges(ok)} "
                 f"| {rng([r.get('duty_band_pct') for r in ok], 1) if ok else '-'} |")
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--hold-s", type=float, default=4.0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--sim-profile", default="realistic", choices=("realistic", "ideal", "harsh"))
    a = ap.parse_args(argv)
    ident = identify(profile=a.sim_profile)
    print("## Plant, open loop (finger 3 against the spray can)\n")
    print(json.dumps(ident, indent=1))
    res = study(a.seeds, a.hold_s, a.sim_profile)
    print("\n## Kp 10, Ki 1.5 under each reading of eq. 5\n")
    print(table(res))
    if a.json:
        a.json.write_text(json.dumps({"plant": ident, "laws": res}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
