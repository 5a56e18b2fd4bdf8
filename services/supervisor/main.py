"""supervisor: `softhand calibrate`, `softhand experiment NAME`, `softhand demo`.

Each experiment is a module in experiments/ with `run(sup, results, args)`
(and optionally NEEDS: the services it checks, HAND = False for offline runs);
the framework (framework.py) gives it the hand, the results folder, the
recorder and the safe state on Ctrl-C.
"""

from __future__ import annotations

import importlib
import sys

from .framework import run_experiment

# experiment name (CLI) -> module in experiments/
MODULES = {
    "calibration": "calibration",
    "estimation-accuracy": "estimation_accuracy",
    "step-response": "step_response",
    "contact-switch": "contact_switch",
    "safe-grasp": "safe_grasp",
    "hardness": "hardness",
    "all": "all",
}


def load(name: str):
    """The experiment module for `name`, or None (with a clear message) when it is not written yet."""
    mod = MODULES.get(name)
    if mod is None:
        print(f"softhand: no experiment called {name!r} (have: {', '.join(MODULES)})", file=sys.stderr)
        return None
    full = f"{__package__}.experiments.{mod}"
    try:
        return importlib.import_module(full)
    except ModuleNotFoundError as e:
        if e.name == full:
            print(f"softhand: experiment {name!r} is not implemented yet "
                  f"(services/supervisor/experiments/{mod}.py is missing)", file=sys.stderr)
            return None
        raise


def run_module(name: str, args) -> int:
    m = load(name)
    if m is None:
        return 2
    if hasattr(m, "main"):  # a module that runs other experiments (all) owns its lifetime
        return int(m.main(args) or 0)
    hand = getattr(m, "HAND", True)
    if callable(hand):
        hand = hand(args)
    res = run_experiment(args, name, m.run, needs=getattr(m, "NEEDS", None), hand=hand)
    return res.rc


def calibrate(args) -> int:
    return run_module("calibration", args)


def experiment(args) -> int:
    return run_module(args.name, args)


def demo(args) -> int:
    full = f"{__package__}.demo"
    try:
        mod = importlib.import_module(full)
    except ModuleNotFoundError as e:
        if e.name == full:
            print("softhand: the demo is not implemented yet (services/supervisor/demo.py is missing)",
                  file=sys.stderr)
            return 2
        raise
    return int(mod.demo(args) or 0)
