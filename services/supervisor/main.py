"""supervisor: `softhand calibrate`, `softhand experiment NAME`, `softhand demo`.

Each experiment is a module in experiments/ with `run(sup, results, cfg)` (cfg: its typed
config, softhand.experiment_config)
(and optionally NEEDS: the services it checks, HAND = False for offline runs);
the framework (framework.py) gives it the hand, the results folder, the
recorder and the safe state on Ctrl-C.
"""

from __future__ import annotations

import importlib
import sys

from softhand.experiment_config import CalibrationConfig, DemoConfig, ExperimentConfig
from softhand.registry import EXPERIMENTS, experiment_module

from .framework import Results, run_experiment


def load(name: str):
    """The experiment module for `name` (softhand.registry.EXPERIMENTS), or None with a clear message."""
    if name not in EXPERIMENTS:
        print(f"softhand: no experiment called {name!r} (have: {', '.join(EXPERIMENTS)})", file=sys.stderr)
        return None
    return importlib.import_module(experiment_module(name))


def run_module(m, cfg: ExperimentConfig) -> Results:
    """Run experiment module `m` with its config through the framework (its NEEDS and HAND hooks)."""
    hand = getattr(m, "HAND", True)
    if callable(hand):
        hand = hand(cfg)
    return run_experiment(cfg, cfg.name, m.run, needs=getattr(m, "NEEDS", None), hand=hand)


def run_config(cfg: ExperimentConfig) -> int:
    """Run the experiment `cfg` is the config of (cfg.name); returns the exit code."""
    m = load(cfg.name)
    if m is None:
        return 2
    if hasattr(m, "main"):  # a module that runs other experiments (all) owns its lifetime
        return int(m.main(cfg) or 0)
    return run_module(m, cfg).rc


def _config(cls: type[ExperimentConfig], args) -> ExperimentConfig | None:
    """The typed config of the parsed command line; None (after saying why) when a value is out of range."""
    try:
        return cls.from_namespace(args)
    except ValueError as e:
        print(f"softhand: {e}", file=sys.stderr)
        return None


def calibrate(args) -> int:
    cfg = _config(CalibrationConfig, args)
    return 2 if cfg is None else run_config(cfg)


def experiment(args) -> int:
    if args.name not in EXPERIMENTS:
        load(args.name)  # says which there are
        return 2
    cfg = _config(EXPERIMENTS[args.name].config, args)
    return 2 if cfg is None else run_config(cfg)


def demo(args) -> int:
    from .demo import demo as run_demo

    cfg = _config(DemoConfig, args)
    return 2 if cfg is None else int(run_demo(cfg) or 0)
