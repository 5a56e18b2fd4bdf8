"""Safe-grasp trials in one process, faster than real time: the adaptive policy or a fixed set-point.

The command line of softhand_services.sim_board.grasp_loop (the simulator's physics, the estimator, three
controllers and softhand.policy.AdaptiveGrasp on the simulated clock, no bus): an analysis tool; the
reported numbers are `softhand experiment safe-grasp --policy adaptive`, which runs the real processes.

    python tools/grasp_loop.py [--objects plastic-cup,paper-cup,eggshell] [--trials 20] [--fixed 1.0] [--models DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from softhand_services.sim_board.grasp_loop import GraspLoop


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", default="plastic-cup,paper-cup,eggshell")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fixed", type=float, default=None, help="a fixed set-point of finger 3 instead of the policy")
    ap.add_argument("--profile", default="realistic")
    ap.add_argument("--json", default=None, help="write every trial here")
    ap.add_argument("--models", default=None,
                    help="a calibration's model files (finger<i>.json, e.g. a run's sim-calibration/) instead of the "
                         "in-loop paper fit: the estimate the processes ran")
    ap.add_argument("--no-finger-floors", action="store_true",
                    help="the policy without its per-finger floors (decision 0024's first version), for comparison")
    a = ap.parse_args(argv)
    lp = GraspLoop(seed=a.seed, profile=a.profile)
    if a.no_finger_floors:
        lp.policy_over.update(finger_floor_n=(0.0, 0.0, 0.0), finger_error_source=("none", "none", "none"))
    if a.models:
        lp.load_models(a.models)
    else:
        lp.calibrate()
    print("calibration residual std (N):", {i: round(v, 4) for i, v in lp.residual.items()})
    from softhand.policy import PolicyParams
    pp = PolicyParams.from_models(lp.cfg, lp.models, **lp.policy_over)
    print("policy floors (N): uniform", round(pp.floor_n, 4), "per finger",
          [f"{x:.4f} ({src})" for x, src in zip(pp.finger_floor_n, pp.finger_error_source)])
    rows = []
    for obj in a.objects.split(","):
        res = [lp.trial(obj, k, a.seed, a.fixed) for k in range(a.trials)]
        rows += res
        n = len(res)
        ok = sum(r["success"] for r in res)
        print(f"{obj}: success {ok}/{n}, dropped {sum(r['dropped'] for r in res)}, deformed "
              f"{sum(r['deformed'] for r in res)}, broken {sum(r['broken'] for r in res)}, final force "
              f"{np.mean([r['final_force_n'] for r in res]):.2f} N, raises "
              f"{sum(r.get('raises', 0) for r in res)}, max squeeze {np.mean([r['max_squeeze_n'] for r in res]):.2f} N"
              + (f", limit {np.mean([r['limit_n'] for r in res]):.2f} N" if a.fixed is None else ""), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=lambda x: None if isinstance(x, float) and
                                           not math.isfinite(x) else str(x)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
