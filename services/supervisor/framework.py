"""The experiment framework: one Supervisor talks to a hand, one Results folder per run.

    def run(sup, results, cfg):
        sup.place("spray-can", distance_mm=10)
        with sup.capture() as cap:
            sup.command(3, "force", target_n=2.0)
            sup.sleep(sup.scaled(5.0))
        st = cap.arrays("state", finger=3)          # {"t_s": ..., "force_contact_n": ...}
        results.metrics["mean_n"] = float(st["force_contact_n"].mean())

    run_experiment(MyExperimentConfig(sim=True), "my-experiment", run)

`Supervisor` (a context manager) either starts a private simulated hand
(`cfg.sim`: router, sim-board, board-io, force-estimator and three
finger-controllers as their own processes on a free loopback port) or connects
to `cfg.endpoint`. It caches the latest state/control/duty/sensors/truth
messages, records them into `Capture`s, publishes finger commands and sim
scenes/actions, and prompts the operator on a real hand.

`run_experiment` owns the lifetime of one run: results folder, supervisor,
recorder process, service check, and the safe state: on Ctrl-C, SIGTERM or any
exception every finger is vented (mode idle, duty 0) and the partial results are
written with `complete: false`.

Ctrl-C: the first SIGINT/SIGTERM sets `sup.stop`; every `sup.sleep`,
`sup.wait_for` and `Progress.step` then raises `Interrupted` (a
KeyboardInterrupt, so `except Exception` in experiment code does not swallow it).

The pieces live in their own modules (results, capture, client, recorder_process,
arguments, errors); this one runs an experiment and re-exports them for experiments.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Callable, Iterable

from softhand import contract as C
from softhand.config import HandConfig
from softhand.experiment_config import ExperimentConfig
from softhand.registry import HAND_SERVICES  # the services every experiment on a hand needs

from .arguments import profiles_to_run
from .capture import Capture
from .client import LEASE_S, RENEW_S, Supervisor
from .errors import Interrupted, MissingServices
from .recorder_process import RecorderProcess
from .results import _CHECKPOINT, Progress, Results, say

__all__ = ["LEASE_S", "RENEW_S", "Capture", "Interrupted", "MissingServices", "Progress", "RecorderProcess",
           "Results", "Supervisor", "profiles_to_run", "run_experiment", "say"]


def _config_only(cfg: ExperimentConfig) -> HandConfig:
    from softhand.cli import hand_config

    return hand_config(cfg)


def run_experiment(cfg: ExperimentConfig, name: str, fn: Callable, needs: Iterable[str] | None = None,
                   hand: bool = True, record: bool = True, raise_errors: bool = False) -> Results:
    """Run `fn(sup, results, cfg)` as one experiment; returns the Results (`.rc` is the exit code).

    cfg: the experiment's typed config (softhand.experiment_config); results.json's `args`.
    hand=False runs `fn(None, results, cfg)` with no bus at all (offline refits).
    needs: services to check (default: board-io, force-estimator, the three controllers,
    and the sim-board on --sim). On Ctrl-C / exceptions: vent, partial results, rc != 0.
    """
    results = Results(cfg.out, name, cfg, _config_only(cfg))
    say(f"[{name}] results in {results.out}")
    sup = None
    rec = None
    _CHECKPOINT.append(results.checkpoint)
    try:
        if not hand:
            fn(None, results, cfg)
        else:
            sup = Supervisor(cfg, name, out=results.out)
            results.cfg = sup.cfg
            results.metrics.setdefault("hand", {"id": sup.hand_id, "sim": sup.is_sim, "endpoint": sup.endpoint})
            need = list(needs) if needs is not None else list(HAND_SERVICES) + (["sim-board"] if sup.sim_requested else [])
            sup.require(need)
            if record:
                if RecorderProcess.available():
                    rec = RecorderProcess(sup, results.recording_path)
                    rec.spawn()  # it comes up (a second or two) while the hand reports what it runs
                else:
                    say(f"[{name}] warning: services/recorder/main.py does not exist yet; no recording.rrd")
            try:
                results.hand_ran = sup.hand_ran()
            except Exception as e:  # informative only: never fail a run on it
                results.hand_ran = {"error": f"{type(e).__name__}: {e}"}
            if rec is not None and not rec.wait_ready():
                say(f"[{name}] warning: the recorder did not come up; the run is not recorded "
                    f"(see {results.out / 'recorder.log'})")
            if sup.is_sim:
                results.metrics["sim_profile"] = sup.sim_profile()
            _latched_before(sup, cfg, results)
            fn(sup, results, cfg)
            sup.check()
        results.write(complete=True)
        say(f"[{name}] done: {results.out / 'results.json'}")
    except (Interrupted, KeyboardInterrupt):
        results.rc = 130
        results.error = "interrupted"
        say(f"[{name}] interrupted: venting every finger, writing partial results")
        _safe_vent(sup)
        results.write(complete=False)
        if raise_errors:
            raise
    except MissingServices as e:
        results.rc = 3
        results.error = str(e)
        print(f"[{name}] {e}", file=sys.stderr, flush=True)
        _safe_vent(sup)
        results.write(complete=False)
        if raise_errors:
            raise
    except Exception as e:
        results.rc = 1
        results.error = f"{type(e).__name__}: {e}"
        _safe_vent(sup)
        traceback.print_exc()
        print(f"[{name}] failed: {results.error}; every finger vented; partial results in {results.out}",
              file=sys.stderr, flush=True)
        results.write(complete=False)
        if raise_errors:
            raise
    finally:
        _CHECKPOINT.remove(results.checkpoint)
        if rec is not None:
            time.sleep(0.2)  # let the vent reach the recording
            rc = rec.stop()
            if rc not in (0, None):
                say(f"[{name}] warning: recorder exited with code {rc}")
        if sup is not None:
            sup.close()
    return results


class LatchedFault(RuntimeError):
    """A controller reports a fault latched before this run: someone has to look at it first."""


def _latched_before(sup: Supervisor, cfg: ExperimentConfig, results: Results, wait_s: float = 1.0) -> None:
    """A fault latched before the run (an earlier run's saturation, a sensor fault) refuses every command:
    refuse to start with what it is, or, with `reset_faults`, reset it and log it in `faults_reset`."""
    fingers = list(C.FINGERS)
    sup.wait_for(lambda: all(sup.control(i) is not None for i in fingers), wait_s)
    faults = {i: c.fault for i in fingers if (c := sup.control(i)) is not None and c.fault}
    if not faults:
        return
    text = "; ".join(f"finger {i}: {f}" for i, f in sorted(faults.items()))
    if not cfg.reset_faults:
        raise LatchedFault(f"a controller fault is latched from before this run ({text}): check the hand, then "
                           f"`softhand cmd FINGER reset`, or run with --reset-faults")
    for i in faults:
        sup.command(i, "reset")
    if not sup.wait_for(lambda: all(not (c := sup.control(i)) or not c.fault for i in faults), 2.0):
        raise LatchedFault(f"reset did not clear the latched faults ({text})")
    results.metrics["faults_reset"] = {str(i): f for i, f in sorted(faults.items())}
    say(f"[{results.name}] reset the faults latched before this run: {text}")


def _safe_vent(sup: Supervisor | None) -> None:
    if sup is None:
        return
    try:
        sup.vent_all()
    except Exception:
        pass
