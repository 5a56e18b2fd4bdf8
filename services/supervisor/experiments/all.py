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

import argparse
import datetime as _dt
import json
import math
import os
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from softhand import metrics as M
from softhand import paths
from softhand.registry import PAPER_EXPERIMENTS

from .. import tables as T
from ..framework import _atomic_write

ORDER = PAPER_EXPERIMENTS


# ------------------------------------------------------------------ plumbing


def experiment_args(base, name: str, out: Path, **over) -> argparse.Namespace:
    """A complete `softhand experiment NAME` namespace (every CLI default), with the bus/hand
    settings of `base` and the overrides."""
    from softhand.cli import build_parser, with_defaults

    ns = with_defaults(build_parser().parse_args(["experiment", name]))
    for k in ("endpoint", "hand", "hand_id", "zenoh_config", "calibration_dir", "sensor_hz", "control_hz", "log",
              "seed", "gains", "yes", "duration_scale", "finger", "sim", "spawn", "connect", "serve_web"):
        if hasattr(base, k) and getattr(base, k) is not None:
            setattr(ns, k, getattr(base, k))
    ns.name = name
    ns.out = str(out)
    for k, v in over.items():
        setattr(ns, k, v)
    return ns


@contextmanager
def private_hand(base, root: Path, label: str = "all"):
    """One simulated hand (router + every service) on a free port for several experiments.

    Yields overrides (endpoint, hand_id, calibration_dir, sim=False) for experiment_args.
    """
    from softhand.bus import free_port
    from softhand.cli import hand_config
    from softhand.launcher import Stack

    from ..framework import say

    cfg = hand_config(experiment_args(base, "calibration", root))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cal = getattr(base, "calibration_dir", None)
    cal_dir = Path(cal).resolve() if cal else root / "sim-calibration"
    cal_dir.mkdir(parents=True, exist_ok=True)
    log_path = root / ("services.log" if label in ("all", "demo") else f"services-{label}.log")
    log = open(log_path, "a", buffering=1)
    say(f"[{label}] starting the simulated hand on {endpoint} (service logs in {log_path})")
    t0 = time.monotonic()
    stack = Stack(endpoint, hand_file=getattr(base, "hand", None), hand_id=cfg.hand.id, sim=True,
                  calibration_dir=str(cal_dir), out=log, zenoh_config=getattr(base, "zenoh_config", None),
                  sim_profile=getattr(base, "sim_profile", None), board=getattr(base, "board", None) or "python")
    try:
        stack.start(timeout_s=40.0)
        say(f"[{label}] simulated hand up in {time.monotonic() - t0:.1f} s")
        yield {"endpoint": endpoint, "hand_id": cfg.hand.id, "calibration_dir": str(cal_dir), "sim": False}
    finally:
        stack.stop()
        log.close()


def run_one(name: str, args) -> dict:
    """Run one experiment through the framework; returns {rc, metrics, out, wall_s, complete}."""
    from .. import main as sup_main
    from ..framework import run_experiment

    t0 = time.monotonic()
    m = sup_main.load(name)
    if m is None:
        return {"name": name, "rc": 2, "metrics": {}, "out": args.out, "wall_s": 0.0, "complete": False,
                "error": "not implemented"}
    hand = getattr(m, "HAND", True)
    if callable(hand):
        hand = hand(args)
    res = run_experiment(args, name, m.run, needs=getattr(m, "NEEDS", None), hand=hand)
    return {"name": name, "rc": res.rc, "metrics": res.metrics, "out": str(res.out),
            "wall_s": round(time.monotonic() - t0, 1), "complete": res.rc == 0, "error": res.error}


def root_dir(args, prefix: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    p = Path(args.out) if getattr(args, "out", None) else paths.results_dir() / f"{prefix}-{stamp}"
    p.mkdir(parents=True, exist_ok=True)
    return p.resolve()


def full_plan(args) -> list[tuple[str, dict]]:
    """(experiment, overrides) at the paper's sizes (None: the experiment's own paper default)."""
    return [
        ("calibration", {"reps": getattr(args, "reps", None)}),
        ("estimation-accuracy", {"distances": getattr(args, "distances", None)}),
        ("step-response", {"reps": getattr(args, "reps", None)}),
        ("contact-switch", {}),
        ("safe-grasp", {"objects": getattr(args, "objects", None), "forces": getattr(args, "forces", None),
                        "trials": getattr(args, "trials", None),
                        # beyond the paper: the adaptive grasp on the same cups (docs/decisions/0024)
                        "policy": getattr(args, "policy", None) or "both"}),
        ("hardness", {}),
    ]


def run_plan(args, root: Path, plan, label: str, extra: dict | None = None, t0: float | None = None,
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
            a = experiment_args(args, name, sub, **{**extra, **over})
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
    if getattr(args, "sim", False):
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


def _lane_child(base: dict, root: str, plan: list, label: str, log_path: str, result_path: str,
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
    run_plan(argparse.Namespace(**base), Path(root), plan, label, result_path=Path(result_path))


def _write_done(path: Path, done: dict) -> None:
    _atomic_write(path, json.dumps(done, default=str))


def run_lanes(args, root: Path, plan, label: str = "all") -> dict[str, dict]:
    """Calibration first, then two simulated hands side by side: this process runs lane A, a spawned
    process lane B (LANE_B) on a second private hand with the same calibration. Wall time is the longer
    lane, not the sum. Ctrl-C here is forwarded to lane B once: each vents its hand and writes partials."""
    import multiprocessing as mp

    from ..framework import say

    cal_dir = Path(getattr(args, "calibration_dir", None) or root / "sim-calibration").resolve()
    cal_dir.mkdir(parents=True, exist_ok=True)
    args = argparse.Namespace(**{**vars(args), "calibration_dir": str(cal_dir)})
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
                base = {k: v for k, v in vars(args).items() if not callable(v)}
                base["sim"] = True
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


def main(args) -> int:
    root = root_dir(args, "all")
    t0 = time.monotonic()
    lanes = getattr(args, "lanes", None) or (2 if getattr(args, "sim", False) else 1)
    if lanes not in (1, 2):
        raise SystemExit(f"--lanes {lanes}: expected 1 or 2")
    if lanes == 2 and not getattr(args, "sim", False):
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


# ------------------------------------------------------------------ REPRODUCTION.md


def _get(d, *path, default=None):
    for p in path:
        if not isinstance(d, dict) or p not in d:
            return default
        d = d[p]
    return d


def _num(x, nd=2, unit=""):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, float)):
        return f"{x:.{nd}f}{unit}"
    return str(x)


def _first(d: dict, keys, default=None):
    for k in keys:
        v = _get(d, *k) if isinstance(k, tuple) else d.get(k) if isinstance(d, dict) else None
        if v is not None:
            return v
    return default


#: The paper's numbers as closed ranges, one reading rule for all (docs/results.md, "How the difference
#: column is computed"): a range the paper states is taken as stated; "roughly / approximately X" is X +-25 %;
#: a bare number is the interval its printed digits round from. (lo, hi, the paper's words)
PAPER_RANGES = {
    "estimation_error_n": (0.01, 0.15, "0.01 to 0.15 N"),
    "step_rms_n": (0.05, 0.15, "0.1 N"),
    "step_settling_s": (0.30, 0.50, "roughly 400 ms"),
    "switch_settling_s": (0.60, 1.00, "roughly 800 ms"),
    "switch_rms_n": (0.205, 0.215, "0.21 N"),
    "switch_duty_pct": (45.0, 55.0, "45 % - 55 %"),
    "switch_duty_band_pct": (7.5, 12.5, "45-55 %: a band of roughly 10 points"),
    "switch_overshoot_n": (0.0, 0.05, "did not overshoot (below 0.05 N counts as none)"),
}


def versus(value, key: str, unit: str = "") -> str:
    """'<below|within|above> the paper's range lo-hi (x ratio to its middle)', computed from the number."""
    lo, hi, words = PAPER_RANGES[key]
    word = M.versus_range(value, lo, hi)
    if word is None:
        return "Not measured."
    mid = 0.5 * (lo + hi)
    ratio = f", {value / mid:.2g}x its middle" if mid > 0 and word != "within" else ""
    return f"{word.capitalize()} the paper's range {lo:g}-{hi:g}{unit} (from \"{words}\"{ratio})."


def same_or(a, b, words=("same", "different")) -> str:
    return (words[0] if a == b else words[1]).capitalize() + "."


def rows_calibration(m: dict) -> list[tuple]:
    fingers = m.get("fingers") or {}
    degs = {k: v.get("degree") for k, v in fingers.items()}
    r2 = {k: v.get("r2") for k, v in fingers.items()}
    deg_txt = ", ".join(f"finger {k}: {d}" for k, d in degs.items()) or "-"
    r2_txt = ", ".join(f"{k}: {_num(v, 4)}" for k, v in r2.items()) or "-"
    n4 = sum(1 for d in degs.values() if d == 4)
    reps = m.get("reps")
    return [
        ("Fig. 5 (bottom): polynomial degree chosen by BIC", "4 for every finger", deg_txt,
         f"Degree 4 for {n4} of {len(degs)} fingers." if degs else "Not run."),
        ("Fig. 5 (top): fit quality", "high R² (value not given)", r2_txt,
         f"Lowest R² {_num(m.get('r2_min'), 4)}; the paper gives no number to compare." if degs else "Not run."),
        ("Calibration data", "35 free-space ramps to 60 kPa per finger",
         f"{reps if reps is not None else '-'} ramps to {m.get('pressure_kpa', '-')} kPa",
         (f"{reps} of the paper's 35 ramps." if isinstance(reps, int) else "Not run.")),
    ]


def rows_estimation(m: dict) -> list[tuple]:
    lo = _first(m, ["single_error_min_n", "min_error_n", "error_min_n"])
    hi = _first(m, ["single_error_max_n", "max_error_n", "error_max_n"])
    rms = _first(m, ["single_error_rms_n", "rms_error_n"])
    if lo is None and hi is None:
        return [("Fig. 7: contact-force estimation error against a scale at ~2 N", "0.01 to 0.15 N", "-",
                 "Not run." if not m else "Not measured.")]
    val = f"{_num(lo, 3)} to {_num(hi, 3)} N" + (f" (RMS {_num(rms, 3)} N)" if rms is not None else "")
    diff = f"Smallest error: {versus(lo, 'estimation_error_n', ' N')} Largest: {versus(hi, 'estimation_error_n', ' N')}"
    return [("Fig. 7: contact-force estimation error against a scale at ~2 N", "0.01 to 0.15 N", val, diff)]


def rows_step(m: dict) -> list[tuple]:
    if not m:
        return [("Fig. 8: step 0 -> 3 -> 2 N", "RMS 0.1 N, settling ~400 ms", "-", "Not run.")]
    prof, law = m.get("profile"), m.get("law")
    out = []
    profs = m.get("profiles") or {prof: m}
    for name, pm in profs.items():
        tag = f"{name} gains (Kp {_num(pm.get('kp'), 3).rstrip('0').rstrip('.')}, Ki " \
              f"{_num(pm.get('ki'), 3).rstrip('0').rstrip('.')}, {pm.get('law', law) or '-'})"
        up, upt = pm.get("settling_up_s"), pm.get("settling_up_truth_s")
        rng = pm.get("settling_up_truth_range_s")
        out += [
            (f"Fig. 8: up-step settling, ±5 % of the step, {tag}", "~400 ms",
             f"{_num(upt, 2)} s on the truth" + (f" (range {_num(rng[0], 2)}-{_num(rng[1], 2)} s)" if rng else "")
             + f", {_num(up, 2)} s on the estimate",
             "Truth: " + versus(upt, "step_settling_s", " s")),
            (f"Fig. 8: RMS error, {tag}", "0.1 N",
             f"{_num(pm.get('rms_hold_n'), 3)} N over the hold, {_num(pm.get('rms_settled_n'), 3)} N after settling "
             f"(estimate); truth {_num(pm.get('rms_hold_truth_n'), 3)} / {_num(pm.get('rms_settled_truth_n'), 3)} N",
             "Estimate over the hold: " + versus(pm.get("rms_hold_n"), "step_rms_n", " N")),
            (f"Fig. 8: overshoot on the truth, {tag}", "not reported", _num(pm.get("overshoot_truth_n"), 3, " N"),
             "The paper gives no number."),
        ]
    return out


def rows_contact(m: dict) -> list[tuple]:
    if not m:
        return [("Fig. 9: contact switch to 2.5 N", "settles ~800 ms, RMS 0.21 N, duty 45-55 %", "-", "Not run.")]
    out = []
    profs = m.get("profiles") or {m.get("profile"): m}
    for name, pm in profs.items():
        tag = f"{name} gains ({pm.get('law', m.get('law')) or '-'})"
        st = pm.get("settling_up_truth_s")
        rms = pm.get("rms_hold_n")
        band = pm.get("duty_band_pct")
        ov = pm.get("overshoot_truth_n")
        reps = pm.get("repetitions") or []
        p595 = [r.get("duty_p5_p95_pct") for r in reps if r.get("duty_p5_p95_pct")]
        lo5 = min(x[0] for x in p595) if p595 else None
        hi95 = max(x[1] for x in p595) if p595 else None
        out += [
            (f"Fig. 9: settling after contact (2.5 N), {tag}", "~800 ms",
             f"{_num(st, 2)} s (truth, ±5 %), {_num(pm.get('settling_up_s'), 2)} s (estimate)",
             "Truth: " + versus(st, "switch_settling_s", " s")),
            (f"Fig. 9: RMS error, {tag}", "0.21 N", f"{_num(rms, 3)} N over the hold (estimate)",
             versus(rms, "switch_rms_n", " N")),
            (f"Fig. 9: duty while force-controlled, {tag}", "45-55 %",
             f"p5 {_num(lo5, 0)} % - p95 {_num(hi95, 0)} %, band {_num(band, 1)} points",
             f"p5: {versus(lo5, 'switch_duty_pct', ' %')} p95: {versus(hi95, 'switch_duty_pct', ' %')} "
             f"Band: {versus(band, 'switch_duty_band_pct', ' points')}"),
            (f"Fig. 9: overshoot at contact (truth), {tag}", "none", _num(ov, 3, " N"),
             versus(ov, "switch_overshoot_n", " N")),
        ]
    return out


def rows_safe(m: dict) -> list[tuple]:
    if not m or not m.get("table"):
        return [("Table I", "see the paper", "-", "Not run.")]
    rows = m["table"]
    best = m.get("best", {})
    out = []
    vci = m.get("paper_versus_ci95") or T.paper_versus_ci(rows)
    for obj in ("plastic-cup", "paper-cup"):
        rs = [r for r in rows if r["object"] == obj]
        if not rs:
            continue
        pb, b = T.PAPER_BEST[obj], best.get(obj)
        word = "none" if b is None else "same" if b == pb else "lower" if b < pb else "higher"
        out.append((f"Table I, {T.label(obj).lower()}: best set-point", f"{pb:g} N",
                    f"{b:g} N" if b is not None else "none",
                    f"{word.capitalize()}" + ("" if word in ("same", "none") else f" than the paper's {pb:g} N") + "."))
        cells = [c for c in vci["cells"] if c["object"] == obj]
        k = sum(c["paper_is"] == "within" for c in cells)
        above = sum(c["paper_is"] == "above" for c in cells)
        below = sum(c["paper_is"] == "below" for c in cells)
        out.append((f"Table I, {T.label(obj).lower()}: dropped/deformed per set-point", "see Table I",
                    f"{len(cells)} cells, 95 % Wilson intervals in the table below",
                    f"The paper's percentage is within the project's 95 % interval in {k} of {len(cells)} cells, "
                    f"above it in {above}, below it in {below}."))
    if any(r["object"] == "eggshell" for r in rows):
        broke = m.get("eggshell_broken_any")
        mx = max((r["target_n"] for r in rows if r["object"] == "eggshell"), default=None)
        out.append(("Eggshell", "never broke, up to 4 N", "broke" if broke else f"never broke (up to {mx:g} N)",
                    same_or(bool(broke), False)))
    cmp = m.get("comparison")
    if cmp:
        fs, xs = cmp.get("force_mean_success_pct"), cmp.get("fixed_mean_success_pct")
        word = "-" if fs is None or xs is None else "higher" if fs > xs else "equal" if fs == xs else "lower"
        out.append(("Force control vs no force control", "force control grasps without dropping or deforming",
                    f"{_num(fs, 0)} % vs {_num(xs, 0)} % success (force control at best set-point vs one fixed duty)",
                    f"Force control's success is {word} than one fixed duty's." if word != "-" else "Not measured."))
    return out


def rows_hardness(m: dict) -> list[tuple]:
    if not m or not m.get("objects"):
        return [("Fig. 11: hardness", "spray can vs woolly hat told apart", "-", "Not run.")]
    objs = m["objects"]

    def stiff(x):
        return "> 100" if isinstance(x, (int, float)) and x >= 100 else _num(x, 3)

    txt = "; ".join(f"{T.label(k)}: {v['class']} ({stiff(v.get('slope_n_per_deg'))} N/deg)" for k, v in objs.items())
    return [("Fig. 11: hardness from bend vs contact force", "can: bend stops, force rises; hat: both rise",
             txt, ("Same: both classified right." if m.get("correct") else
                   "Different: at least one classification is wrong."))]


def beyond_the_paper_md(sg: dict) -> list[str]:
    """REPRODUCTION.md "Beyond the paper": the adaptive grasp against the fixed set-points (safe-grasp metrics)."""
    if not sg.get("adaptive"):
        return []
    L = ["", "## Beyond the paper", "", "### Adaptive grasp", "",
         "One command for every object (`safe-grasp --policy adaptive`, docs/decisions/0024-adaptive-grasp.md): "
         "touch, stiffness from bend against force, start at half the stiffness-derived limit, raise on slip. "
         "Same cups (trial seeds) and outcome rules as the fixed set-points; brackets: 95 % Wilson intervals.", "",
         T.adaptive_markdown(sg["adaptive"])]
    if sg.get("adaptive_versus"):
        L += ["", T.adaptive_versus_markdown(sg["adaptive_versus"])]
    return L


def write_reproduction(root: Path, done: dict, wall_s: float, label: str = "all") -> Path:
    get = lambda n: (done.get(n) or {}).get("metrics") or {}  # noqa: E731
    rows = (rows_calibration(get("calibration")) + rows_estimation(get("estimation-accuracy")) +
            rows_step(get("step-response")) + rows_contact(get("contact-switch")) + rows_safe(get("safe-grasp")) +
            rows_hardness(get("hardness")))
    L = ["# Reproduction of Le, Lundell, Kyrki: Safe Grasping with a Force Controlled Soft Robotic Hand", "",
         f"Produced by `softhand {'demo' if label == 'demo' else 'experiment all'}` on "
         f"{_dt.datetime.now().astimezone().isoformat(timespec='seconds')}"
         f"{' (SHORT demo sizes: fewer repetitions and trials than the paper)' if label == 'demo' else ''}. "
         "Each row: the paper's figure or table, the paper's value, the project's value, and the difference "
         "computed from the numbers (below, within or above the paper's range; a stated range as stated, "
         "'roughly X' as X ±25 %, a bare number as its rounding interval). Every experiment's own folder has results.json (all numbers), report.md, plots and "
         "recording.rrd.", "",
         ]
    profs = sorted({str(get(n).get("sim_profile")) for n in ORDER if get(n).get("sim_profile")})
    if profs:
        L += [f"Simulator profile: {', '.join(profs)}.", ""]
    L += ["| paper | paper value | project | difference |", "|---|---|---|---|"]
    for r in rows:
        L.append("| " + " | ".join(str(c).replace("|", "/") for c in r) + " |")
    sg = get("safe-grasp")
    if sg.get("table"):
        L += ["", "## Table I (project)", "", T.table_i_markdown(sg["table"], sg.get("best"),
                                                               sg.get("options", {}).get("objects")),
              "", "## Table I (paper)", "", T.paper_table_markdown()]
        if sg.get("comparison_text"):
            L += ["", sg["comparison_text"]]
    L += beyond_the_paper_md(sg)
    L += ["", "## Runs", "", "| experiment | result | wall time | folder |", "|---|---|---|---|"]
    total = 0.0
    for name in ORDER:
        r = done.get(name)
        if r is None:
            L.append(f"| {name} | not run | - | - |")
            continue
        total += r["wall_s"]
        state = "ok" if r["rc"] == 0 else f"rc {r['rc']}" + (f": {r.get('error')}" if r.get("error") else "")
        L.append(f"| {name} | {state} | {r['wall_s']:.1f} s | `{os.path.relpath(r['out'], root)}` |")
    st = done.get("_stack")
    if st:
        L.append(f"| (simulated hand start) | ok | {st['wall_s']:.1f} s | `services.log` |")
    st = done.get("_stack_b")
    if st:
        L.append(f"| (second simulated hand start, lane B) | ok | {st['wall_s']:.1f} s | `services-lane-b.log` |")
    lane_b = [n for n in ORDER if (done.get(n) or {}).get("lane") == "B"]
    if lane_b:
        L += ["", f"Lane B ({', '.join(lane_b)}) ran on a second simulated hand beside the others (same calibration "
              "model files), so the total wall time is less than the sum of the parts."]
    L += ["", f"Total wall time: {wall_s:.1f} s ({wall_s / 60:.1f} min) on {os.cpu_count()} CPU(s).", ""]
    p = root / "REPRODUCTION.md"
    _atomic_write(p, "\n".join(L))
    summary = {k: {kk: vv for kk, vv in v.items() if kk != "metrics"} for k, v in done.items()}
    _atomic_write(root / "runs.json", json.dumps({"label": label, "wall_s": round(wall_s, 1), "runs": summary},
                                               indent=2, default=str) + "\n")
    return p


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(argparse.Namespace()))
