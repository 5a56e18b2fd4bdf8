"""What the safety chain of issue 15 costs per sensor frame, side by side in one run.

    .venv/bin/python tools/bench_safety_cost.py [--frames 20000] [--repeat 5]

The checks issue 15 added to the hot path are pure functions, so their cost is measured
in one process, each beside the same path without it, alternating `--repeat` times:
- finger-controller: `FingerLogic.step` in force mode on a stream of FingerStates, with
  its plausibility checks (`softhand.plausibility.Plausibility`) and with them replaced by
  a no-op;
- board-io, per duty: `WriterGate.check` (one writer per finger) before `DutyTable.set`,
  against `DutyTable.set` alone;
- board-io, per frame: three `PressureWatch.step` (the pressure inputs' plausibility).
The sum per frame (three controller steps, three duties, one frame) is the chain's
added computation; the end-to-end sensor-to-valve latency it sits in is
tools/bench_latency.py's (docs/performance.md), so its share is the ratio of the two.
"""

from __future__ import annotations

import argparse
import statistics
import time

import bench_common as bc
from softhand.config import load_hand
from softhand.contract import FingerCmd, FingerState
from softhand.control import FingerLogic
from softhand.plausibility import PressureWatch
from softhand_services.board_io.state import DutyTable, WriterGate


def _state(k: int, t0_ns: int, force_n: float) -> FingerState:
    w = (k % 7) - 3  # sensor-like wobble: bend and FSR move every frame (the frozen checks see a live sensor)
    f = max(force_n + 0.005 * w, 0.0)
    return FingerState(1, k + 1, t0_ns + k * 16_666_667, 40.0 + 0.3 * w, f + 0.2, 0.2, f, f, True)


def controller_ns(cfg, n: int, plausibility: bool) -> float:
    """ns per `FingerLogic.step` in force control on a first-order plant (1 N at 33 % duty)."""
    lg = FingerLogic(cfg.limits, cfg.control, cfg.gains())
    if not plausibility:
        lg.plaus.step = lambda *a: ""
    t0_ns, force = time.time_ns(), 0.5
    lg.step(0.0, _state(0, t0_ns, force))  # a fresh state first: the controller refuses to actuate without one
    r = lg.command(FingerCmd(mode="force", target_n=1.0, source="bench"), 0.0)
    if not r.accepted:
        raise AssertionError(f"force refused: {r.reason}")
    t = time.perf_counter_ns()
    for k in range(1, n):
        out = lg.step(k / 60.0, _state(k, t0_ns, force))
        force += (0.03 * out.duty_pct - force) * 0.2
    dt = (time.perf_counter_ns() - t) / (n - 1)
    if lg.mode != "force":  # an idle controller is a cheaper path: that would not be the hot path
        raise AssertionError(f"the controller left force control: {lg.mode} {lg.fault}")
    return dt


def duty_ns(n: int, gate: bool) -> float:
    table, wg = DutyTable(3, 85.0, 100.0), WriterGate(3)
    wg.owner(1, "zid-controller-1")
    t0 = time.perf_counter_ns()
    for k in range(n):
        if gate and wg.check(1, "zid-controller-1", k + 1, k) != "":
            raise AssertionError("the owner's duty was refused")
        table.set(1, 30.0, k)
    return (time.perf_counter_ns() - t0) / n


def pressure_ns(n: int) -> float:
    watch = [PressureWatch(frozen_s=2.0) for _ in range(3)]
    t0 = time.perf_counter_ns()
    for k in range(n):
        now = k / 60.0
        for w in watch:
            w.step(now, 300 + (k % 5), 30.0 + (k % 11))
    return (time.perf_counter_ns() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", default=None, help="default var/bench/safety-cost.json")
    a = ap.parse_args()
    cfg = load_hand()
    runs: dict[str, list[float]] = {k: [] for k in ("ctl_with", "ctl_without", "duty_with", "duty_without",
                                                    "pressure")}
    controller_ns(cfg, a.frames, True), duty_ns(a.frames, True), pressure_ns(a.frames)  # warm-up, not counted
    for _ in range(a.repeat):  # alternate, so a load change hits both sides of each pair
        runs["ctl_with"].append(controller_ns(cfg, a.frames, True))
        runs["ctl_without"].append(controller_ns(cfg, a.frames, False))
        runs["duty_with"].append(duty_ns(a.frames, True))
        runs["duty_without"].append(duty_ns(a.frames, False))
        runs["pressure"].append(pressure_ns(a.frames))
    med = {k: statistics.median(v) for k, v in runs.items()}
    spread = {k: [min(v), max(v)] for k, v in runs.items()}
    plaus_ns = med["ctl_with"] - med["ctl_without"]
    gate_ns = med["duty_with"] - med["duty_without"]
    per_frame_ns = 3 * plaus_ns + 3 * gate_ns + med["pressure"]
    res = {**bc.header(), "frames": a.frames, "repeat": a.repeat, "median_ns": med, "range_ns": spread,
           "plausibility_ns_per_step": plaus_ns, "writer_gate_ns_per_duty": gate_ns,
           "pressure_watch_ns_per_frame": med["pressure"], "added_ns_per_frame": per_frame_ns}
    print(f"load average {bc.loadavg()}; {a.frames} frames x {a.repeat} alternations (median, range)")
    rows = [("controller step, with plausibility", "ctl_with"), ("controller step, without", "ctl_without"),
            ("board-io duty, WriterGate + table", "duty_with"), ("board-io duty, table only", "duty_without"),
            ("board-io frame, 3 PressureWatch", "pressure")]
    for label, k in rows:
        print(f"  {label:38s} {med[k] / 1e3:8.2f} µs  ({spread[k][0] / 1e3:.2f}-{spread[k][1] / 1e3:.2f})")
    print(f"  added per frame (3 steps, 3 duties, 1 frame): {per_frame_ns / 1e3:.2f} µs")
    bc.write_json(a.json or bc.RESULTS / "safety-cost.json", res)


if __name__ == "__main__":
    main()
