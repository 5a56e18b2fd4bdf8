"""`softhand demo [--out DIR] [--seed N]`: the simulated hand runs a short version of every experiment.

One private simulated hand (router, sim-board, board-io, force-estimator, three
finger-controllers, each its own process, on a free loopback port) is started
once and shared by every part (a second one runs the step response and the contact
switch beside the others; `--lanes 1` keeps to one hand): a quick calibration (its model is then used by
everything after it), estimation accuracy at 3 distances, one step-response
repetition with short holds, the contact switch, safe grasping with 2 trials per
set-point on a subset of the set-points (and the fixed-duty baseline), and the
hardness test. It prints the tables and says where the recordings and the report
are; DIR/REPRODUCTION.md sets every number beside the paper's (at demo sizes).
Budget: under 3 minutes on 2 cores.
"""

from __future__ import annotations

import time
from pathlib import Path

from softhand.experiment_config import DemoConfig

from . import tables as T
from .experiments import all as all_exp
from .reproduction import write_reproduction

DEMO_FORCES_N = (3.0, 2.0, 1.0)
DEMO_OBJECTS = ("plastic-cup", "paper-cup", "eggshell")
DEMO_DISTANCES_MM = (35.0, 45.0, 55.0)


def _own_profile(args: DemoConfig) -> str:
    from softhand.cli import hand_config

    return hand_config(args).control.profile


def plan(args: DemoConfig) -> list[tuple[str, dict]]:
    """The short sizes of every experiment (knobs: the experiments' own config options)."""
    return [
        ("calibration", {"reps": 4, "duration_scale": 0.2}),
        ("estimation-accuracy", {"distances": args.distances or DEMO_DISTANCES_MM, "duration_scale": 0.2}),
        ("step-response", {"reps": 1, "duration_scale": 0.05, "gains": _own_profile(args)}),
        ("contact-switch", {"duration_scale": 0.2}),
        ("safe-grasp", {"objects": args.objects or DEMO_OBJECTS, "forces": args.forces or DEMO_FORCES_N,
                        "trials": args.trials or 2, "duration_scale": 0.3, "baseline": "fixed",
                        "baseline_trials": 1}),
        ("hardness", {"duration_scale": 0.5}),
    ]


def _print_summary(root: Path, done: dict, wall_s: float) -> None:
    say = lambda s="": print(s, flush=True)  # noqa: E731
    say()
    say("=" * 78)
    say(f"softhand demo: {wall_s:.0f} s")
    cal = (done.get("calibration") or {}).get("metrics") or {}
    if cal.get("fingers"):
        say("Calibration (Fig. 5): " + ", ".join(
            f"finger {k} degree {v.get('degree')} R² {v.get('r2', float('nan')):.3f}" for k, v in cal["fingers"].items()))
    for name in ("estimation-accuracy", "step-response", "contact-switch"):
        r = done.get(name)
        if r:
            say(f"{name}: {'ok' if r['rc'] == 0 else 'rc ' + str(r['rc'])}, report {Path(r['out']) / 'report.md'}")
    sg = (done.get("safe-grasp") or {}).get("metrics") or {}
    if sg.get("table"):
        say()
        say("Safe grasping (Table I, demo sizes):")
        say(T.table_i_markdown(sg["table"], sg.get("best"), sg.get("options", {}).get("objects")))
        if sg.get("comparison_text"):
            say(sg["comparison_text"])
    hd = (done.get("hardness") or {}).get("metrics") or {}
    if hd.get("objects"):
        say()
        say("Hardness: " + "; ".join(f"{T.label(k)} -> {v['class']} ({v.get('slope_n_per_deg', float('nan')):.3g} N/deg)"
                                     for k, v in hd["objects"].items()) + f"; right: {hd.get('correct')}")
    say()
    say(f"Report: {root / 'REPRODUCTION.md'}")
    say("Recordings (open with `softhand view FILE`):")
    for name in all_exp.ORDER:
        r = done.get(name)
        if r:
            rec = Path(r["out"]) / "recording.rrd"
            say(f"  {name:20s} {rec if rec.exists() else '(no recording)'}")
    say("=" * 78)


def demo(args: DemoConfig) -> int:
    args = args.replace(sim=True)
    root = all_exp.root_dir(args, "demo")
    t0 = time.monotonic()
    lanes = args.lanes or 2
    if lanes == 2:  # step response and contact switch on a second simulated hand, beside the rest
        done = all_exp.run_lanes(args, root, plan(args), "demo")
    else:
        done = all_exp.run_plan(args, root, plan(args), "demo")
    wall = time.monotonic() - t0
    write_reproduction(root, done, wall, "demo")
    _print_summary(root, done, wall)
    rcs = [r["rc"] for k, r in done.items() if not k.startswith("_")]
    return 130 if 130 in rcs else (max(rcs) if rcs else 0)
