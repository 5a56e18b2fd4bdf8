"""Table I in one process: fixed set-points x trials per object on the simulator, with 95 % Wilson intervals.

The safe-grasp experiment's fixed-set-point rows (finger 3 at F, fingers 1 and 2 at F / 2, the experiment's
trial seeds, lift 30 cm and a 1 s shake) on softhand_services.sim_board.grasp_loop: no bus, faster than real
time, free of the machine's load. An analysis tool for the simulator's physics (docs/results.md, decision
0027); the reported Table I is `softhand experiment safe-grasp`, which runs the real processes.

    python tools/grasp_table.py [--setpoints 0.5,1,1.5,2,3,4] [--trials 10] [--adaptive 10] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from softhand.metrics import wilson_ci95_pct


def table_rows(trials: list[dict]) -> list[dict]:
    """Per (object, set-point): counts and percentages of dropped / deformed / broken with Wilson intervals."""
    keys = sorted({(t["object"], t["final_force_n"]) for t in trials}, key=lambda k: (k[0], k[1]))
    rows = []
    for obj, f in keys:
        rs = [t for t in trials if t["object"] == obj and t["final_force_n"] == f]
        n = len(rs)
        row = {"object": obj, "target_n": f, "n": n}
        for what in ("dropped", "deformed", "broken"):
            k = sum(bool(r[what]) for r in rs)
            row[what] = k
            row[f"{what}_pct"] = round(100.0 * k / n, 1)
            row[f"{what}_ci95"] = wilson_ci95_pct(k, n)
        row["max_squeeze_n"] = round(sum(r["max_squeeze_n"] for r in rs) / n, 3)
        rows.append(row)
    return rows


def run(loop, objects, setpoints, trials: int, seed: int, adaptive: int = 0, log=print) -> dict:
    """Calibrate `loop` (a GraspLoop), then the fixed set-points and (adaptive > 0) the adaptive policy."""
    t0 = time.monotonic()
    load = [os.getloadavg()[0]]
    loop.calibrate()
    fixed = []
    for obj in objects:
        for f in setpoints:
            res = [loop.trial(obj, k, seed, f) for k in range(trials)]
            fixed += res
            load.append(os.getloadavg()[0])
            log(f"{obj} {f} N: dropped {sum(r['dropped'] for r in res)}/{trials}, deformed "
                f"{sum(r['deformed'] for r in res)}, broken {sum(r['broken'] for r in res)}, max squeeze "
                f"{sum(r['max_squeeze_n'] for r in res) / trials:.2f} N (load {load[-1]:.1f})")
    adapt = {}
    for obj in objects if adaptive > 0 else ():
        res = [loop.trial(obj, k, seed) for k in range(adaptive)]
        ok = sum(r["success"] for r in res)
        adapt[obj] = {"success": ok, "n": adaptive, "success_ci95": wilson_ci95_pct(ok, adaptive),
                      "dropped": sum(r["dropped"] for r in res), "deformed": sum(r["deformed"] for r in res)}
        load.append(os.getloadavg()[0])
        log(f"adaptive {obj}: success {ok}/{adaptive} {adapt[obj]['success_ci95']} (load {load[-1]:.1f})")
    return {"rows": table_rows(fixed), "adaptive": adapt, "trials": fixed, "wall_s": round(time.monotonic() - t0, 1),
            "load_avg_1min": [min(load), max(load)]}


def markdown(rows: list[dict]) -> str:
    out = ["| object | set-point N | dropped % [95 % CI] | deformed % [95 % CI] | broken % [95 % CI] | max squeeze N |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        cells = [f"{r[w + '_pct']:.0f} [{r[w + '_ci95'][0]:.0f}, {r[w + '_ci95'][1]:.0f}]"
                 for w in ("dropped", "deformed", "broken")]
        out.append(f"| {r['object']} | {r['target_n']:g} | " + " | ".join(cells) + f" | {r['max_squeeze_n']:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", default="plastic-cup,paper-cup,eggshell")
    ap.add_argument("--setpoints", default="0.5,1,1.5,2,3,4")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--adaptive", type=int, default=0, help="also this many adaptive grasps per object")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--profile", default="realistic")
    ap.add_argument("--scene", default=None, help="a scene file (default: deploy/scenes/default.toml)")
    ap.add_argument("--json", default=None, help="write the rows, the adaptive counts and every trial here")
    a = ap.parse_args(argv)
    from softhand_services.sim_board.grasp_loop import GraspLoop
    from softhand_services.sim_board.scene import load_scene

    loop = GraspLoop(seed=a.seed, scene=load_scene(a.scene, profile=a.profile))
    res = run(loop, a.objects.split(","), [float(x) for x in a.setpoints.split(",")], a.trials, a.seed, a.adaptive)
    print(markdown(res["rows"]))
    print(f"wall {res['wall_s']} s, load average (1 min) {res['load_avg_1min'][0]:.1f}-{res['load_avg_1min'][1]:.1f}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
