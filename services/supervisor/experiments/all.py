"""`softhand experiment all`: every experiment of the paper, then REPRODUCTION.md.

Runs calibration, estimation-accuracy, step-response, contact-switch, safe-grasp
and hardness, each into its own subfolder of the results root (--out, default
results/all-<time>), and writes REPRODUCTION.md there: every figure and table of
the paper beside the project's value, the difference computed from the numbers
(below / within / above the paper's range, PAPER_RANGES), and the wall time of
every part.

With --sim one private simulated hand is started for the whole run and shared by
every experiment (the calibration it fits is the model the later experiments
use, as in the paper's pipeline); without --sim the experiments talk to the hand
at --endpoint. Sizes are the paper's unless the command line says otherwise
(--reps, --trials, --forces, --objects, --duration-scale apply to the parts
that take them). `demo` (services/supervisor/demo.py) reuses this module with
short sizes.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from softhand import paths
from softhand.experiment_config import AllConfig, ExperimentConfig, part_config
from softhand.registry import PAPER_EXPERIMENTS

from ..reproduction import write_reproduction
from ..results import _atomic_write

ORDER = PAPER_EXPERIMENTS


# ------------------------------------------------------------------ plumbing


def experiment_args(base: ExperimentConfig, name: str, out: Path, **over) -> ExperimentConfig:
    """`name`'s typed config: the options every experiment shares from `base`, its own defaults, the overrides
    (None: the part's default; one it does not declare is an error)."""
    return part_config(name, base, out=str(out), **over)


@contextmanager
def private_hand(base, root: Path, label: str = "all"):
    """One simulated hand (router + every service) on a free port for several experiments.

    Yields overrides (endpoint, hand_id, calibration_dir, sim=False) for experiment_args.
    """
    from softhand.bus import free_port
    from softhand.cli import hand_config
    from softhand.launcher import Stack

    from ..framework import say

    cfg = hand_config(base)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cal = base.calibration_dir
    cal_dir = Path(cal).resolve() if cal else root / "sim-calibration"
    cal_dir.mkdir(parents=True, exist_ok=True)
    log_path = root / ("services.log" if label in ("all", "demo") else f"services-{label}.log")
    log = open(log_path, "a", buffering=1)
    say(f"[{label}] starting the simulated hand on {endpoint} (service logs in {log_path})")
    t0 = time.monotonic()
    stack = Stack(endpoint, hand_file=base.hand, hand_id=cfg.hand.id, sim=True, calibration_dir=str(cal_dir),
                  out=log, zenoh_config=base.zenoh_config, sim_profile=base.sim_profile, board=base.board)
    try:
        stack.start(timeout_s=40.0)
        say(f"[{label}] simulated hand up in {time.monotonic() - t0:.1f} s")
        yield {"endpoint": endpoint, "hand_id": cfg.hand.id, "calibration_dir": str(cal_dir), "sim": False}
    finally:
        stack.stop()
        log.close()


def run_one(name: str, args: ExperimentConfig) -> dict:
    """Run one experiment through the framework; returns {rc, metrics, out, wall_s, complete}."""
    from .. import main as sup_main

    t0 = time.monotonic()
    m = sup_main.load(name)
    if m is None:
        return {"name": name, "rc": 2, "metrics": {}, "out": args.out, "wall_s": 0.0, "complete": False,
                "error": "not implemented"}
    res = sup_main.run_module(m, args)
    return {"name": name, "rc": res.rc, "metrics": res.metrics, "out": str(res.out),
            "wall_s": round(time.monotonic() - t0, 1), "complete": res.rc == 0, "error": res.error}


def root_dir(args: ExperimentConfig, prefix: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    p = Path(args.out) if args.out else paths.results_dir() / f"{prefix}-{stamp}"
    p.mkdir(parents=True, exist_ok=True)
    return p.resolve()


def full_plan(args: AllConfig) -> list[tuple[str, dict]]:
    """(experiment, overrides) at the paper's sizes (None: the experiment's own paper default)."""
    return [
        ("calibration", {"reps": args.reps, "scale": bool(args.sim)}),  # the sim: per-part gains (decision 0023)
        ("estimation-accuracy", {"distances": args.distances, "finger": args.finger}),
        ("step-response", {"reps": args.reps, "finger": args.finger}),
        ("contact-switch", {"finger": args.finger}),
        # beyond the paper: the adaptive grasp on the same cups after the fixed set-points (docs/decisions/0024)
        ("safe-grasp", {"objects": args.objects, "forces": args.forces, "trials": args.trials, "policy": "both"}),
        ("hardness", {"finger": args.finger}),
    ]


def run_plan(args: ExperimentConfig, root: Path, plan, label: str, extra: dict | None = None, t0: float | None = None,
             keep: dict | None = None, result_path: Path | None = None) -> dict[str, dict]:
    """Run every (name, overrides) of the plan on one hand; stops at Ctrl-C.

    extra: the bus overrides of a hand already up (else --sim starts a private one); keep: runs done
    before (for REPRODUCTION.md written after each experiment); result_path: also write the runs there."""
    from ..framework import say

    done: dict[str, dict] = {}
    t0 = time.monotonic() if t0 is None else t0

    def go(extra: dict):
        for name, over in plan:
            sub = root / name
            # each part's failure is in its own results; a fault it left latched is reset (and logged in the next
            # part's results.json `faults_reset`), so one part cannot refuse every later one
            a = experiment_args(args, name, sub, **{**extra, **over, "reset_faults": True})
            say(f"[{label}] ---- {name} -> {sub}")
            r = run_one(name, a)
            done[name] = r
            say(f"[{label}] {name}: rc {r['rc']}, {r['wall_s']:.1f} s")
            if result_path is not None:
                _write_done(result_path, done)
            else:
                write_reproduction(root, {**(keep or {}), **done}, time.monotonic() - t0, label)
            if r["rc"] == 130:
                break

    if extra is not None:
        go(extra)
        return done
    if args.sim:
        t_up = time.monotonic()
        with private_hand(args, root, label) as extra:
            done["_stack"] = {"wall_s": round(time.monotonic() - t_up, 1)}
            go(extra)
    else:
        go({})
    if result_path is None:
        write_reproduction(root, done, time.monotonic() - t0, label)
    return done


#: with --sim and 2 lanes: the second simulated hand runs these (after the calibration, whose model
#: files both hands share); the first hand runs everything else. Split so that both lanes take about as
#: long at the paper's sizes (lane B ~12 min: step response with both profiles at once; lane A ~15 min).
LANE_B = ("step-response", "contact-switch")
LANE_B_OVERRIDES = {"step-response": {"parallel_profiles": True}}
LANE_B_GRACE_S = 60.0  # after Ctrl-C: lane B vents and writes its partial results within this


def _lane_child(base: ExperimentConfig, root: str, plan: list, label: str, log_path: str, result_path: str,
                parent_pid: int) -> None:
    """Entry of the second lane's process (multiprocessing spawn): its own simulated hand, its own log.

    Its own process group: a terminal's Ctrl-C reaches only the parent, which forwards exactly one
    SIGINT (a second one could cut this lane's venting and partial-results writing short). If the
    parent dies without forwarding (SIGKILL), Linux sends the SIGINT (PR_SET_PDEATHSIG)."""
    os.setpgrp()
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGINT))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: Ctrl-C is still forwarded by a living parent
    if os.getppid() != parent_pid:  # the parent died before the prctl took effect
        return
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    sys.stdout = open(1, "w", buffering=1, closefd=False)
    sys.stderr = open(2, "w", buffering=1, closefd=False)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    run_plan(base, Path(root), plan, label, result_path=Path(result_path))


def _write_done(path: Path, done: dict) -> None:
    _atomic_write(path, json.dumps(done, default=str))


def run_lanes(args: ExperimentConfig, root: Path, plan, label: str = "all") -> dict[str, dict]:
    """Calibration first, then two simulated hands side by side: this process runs lane A, a spawned
    process lane B (LANE_B) on a second private hand with the same calibration. Wall time is the longer
    lane, not the sum. Ctrl-C here is forwarded to lane B once: each vents its hand and writes partials."""
    import multiprocessing as mp

    from ..framework import say

    cal_dir = Path(args.calibration_dir or root / "sim-calibration").resolve()
    cal_dir.mkdir(parents=True, exist_ok=True)
    args = args.replace(calibration_dir=str(cal_dir))
    first = [(n, o) for n, o in plan if n == "calibration"]
    lane_a = [(n, o) for n, o in plan if n != "calibration" and n not in LANE_B]
    lane_b = [(n, {**o, **LANE_B_OVERRIDES.get(n, {})}) for n, o in plan if n in LANE_B]
    t0 = time.monotonic()
    done: dict[str, dict] = {}
    result_b = root / ".lane-b.json"
    log_b = root / "lane-b.log"
    child = None
    interrupted = False

    def interrupt_lane_b() -> None:
        nonlocal interrupted
        if child is not None and child.is_alive() and not interrupted:
            os.kill(child.pid, signal.SIGINT)
        interrupted = True

    try:
        with private_hand(args, root, label) as extra:
            done["_stack"] = {"wall_s": round(time.monotonic() - t0, 1)}
            done.update(run_plan(args, root, first, label, extra=extra, t0=t0))
            if (done.get("calibration") or {}).get("rc", 0) == 0 and lane_b:
                base = args.replace(sim=True)
                ctx = mp.get_context("spawn")
                child = ctx.Process(target=_lane_child, name="softhand-lane-b",
                                    args=(base, str(root), lane_b, "lane-b", str(log_b), str(result_b), os.getpid()))
                child.start()
                say(f"[{label}] lane B ({', '.join(n for n, _ in lane_b)}) runs on a second simulated hand; "
                    f"its log: {log_b}")
            done.update(run_plan(args, root, lane_a, label, extra=extra, t0=t0, keep=done))
    except KeyboardInterrupt:
        say(f"[{label}] interrupted")
        interrupt_lane_b()
    finally:
        if child is not None:
            if any(r.get("rc") == 130 for r in done.values()):  # an experiment here took the Ctrl-C
                interrupt_lane_b()
            if child.is_alive():
                say(f"[{label}] waiting for lane B ({log_b}) ...")
            child.join(LANE_B_GRACE_S if interrupted else None)
            if child.is_alive():
                child.terminate()
                child.join(10)
            try:
                lane = json.loads(result_b.read_text())
                done.update({k: {**v, "lane": "B"} for k, v in lane.items() if not k.startswith("_")})
                if "_stack" in lane:
                    done["_stack_b"] = lane["_stack"]
            except (OSError, ValueError) as e:
                say(f"[{label}] lane B wrote no results ({e}); exit code {child.exitcode}")
    write_reproduction(root, done, time.monotonic() - t0, label)
    return done


def main(args: AllConfig) -> int:
    root = root_dir(args, "all")
    t0 = time.monotonic()
    lanes = args.lanes or (2 if args.sim else 1)
    if lanes == 2 and not args.sim:
        raise SystemExit("--lanes 2 needs --sim: a real hand runs one experiment at a time")
    if lanes == 2:
        done = run_lanes(args, root, full_plan(args), "all")
    else:
        done = run_plan(args, root, full_plan(args), "all")
    wall = time.monotonic() - t0
    write_reproduction(root, done, wall, "all")
    print(f"[all] done in {wall / 60:.1f} min; REPRODUCTION.md in {root}", flush=True)
    rcs = [r["rc"] for k, r in done.items() if not k.startswith("_")]
    return 130 if 130 in rcs else (max(rcs) if rcs else 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(AllConfig()))
