"""Fault injection while a three-finger grasp holds 2 N: every fault vents within 250 ms,
the launcher reports and restarts the service, and the hand can be commanded again.

Fast subset (default run): one fault of each kind, one repetition. The full matrix with
repetitions: `-m soak` here, or `tools/reliability.py faults --reps 5` (table + JSON).
"""

from __future__ import annotations

import json

import pytest

import harness as H

FAST = {f.name: f for f in H.fast_subset()}
ALL = {f.name: f for f in H.fault_matrix()}


def _run(rig, fault, reps=1):
    H.establish_grasp(rig.obs)
    out = []
    for rep in range(reps):
        r = H.inject(rig, fault, rep)
        # a vent over the bound during a machine stall (the sim's own stall counter, or a gap in its
        # 500 Hz truth) is remeasured once; a design gap shows up again without a stall
        if r.vent_ms is not None and r.vent_ms > H.VENT_BOUND_MS and (r.sim_stalls or r.truth_gap_ms > 30.0):
            print(f"machine stall during {fault.name}: {json.dumps(r.__dict__, default=str)}; remeasuring")
            r = H.inject(rig, fault, rep)
        print(json.dumps(r.__dict__, default=str))
        out.append(r)
    return out


def _check(rig, fault, results):
    for r in results:
        assert r.vent_ms is not None, f"{fault.name}: the valves did not vent ({r.note})"
        if fault.restarts:
            assert r.restarted, f"{fault.name}: the launcher did not report and restart it: {r.events}"
            assert r.alive_s is not None, f"{fault.name}: not alive again after the restart"
        else:
            assert r.alive_s is not None, f"{fault.name}: board-io did not bring the link back"
        assert r.recommandable, f"{fault.name}: the hand could not be commanded again"
    worst = max(r.vent_ms for r in results)
    if fault.bounded and worst > H.VENT_BOUND_MS:
        wd = 200.0  # limits.board_watchdog_ms of deploy/hands/sim.toml (the hand file the rig uses)
        if "board watchdog" in fault.expect and wd >= H.VENT_BOUND_MS:
            # design gap (docs/reliability.md): the board watchdog equals the bound, so a frame in
            # flight at the fault pushes the vent past 250 ms. The mechanism itself must hold:
            assert worst <= wd + 10.0, f"{fault.name}: {worst:.1f} ms, beyond the board watchdog + 10 ms"
            pytest.xfail(f"{fault.name}: {worst:.1f} ms > {H.VENT_BOUND_MS:.0f} ms: board watchdog "
                         f"({wd:.0f} ms) equals the bound; fix proposed: board_watchdog_ms = 200")
        raise AssertionError(f"{fault.name}: vented after {worst:.1f} ms > {H.VENT_BOUND_MS:.0f} ms "
                             f"({[r.__dict__ for r in results]})")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", list(FAST))
def test_fault_fast(rig_factory, name):
    fault = FAST[name]
    rig = rig_factory()
    _check(rig, fault, _run(rig, fault, 1))


@pytest.mark.soak
@pytest.mark.timeout(600)
@pytest.mark.parametrize("name", list(ALL))
def test_fault_matrix(rig_factory, name):
    fault = ALL[name]
    rig = rig_factory()
    results = _run(rig, fault, 3)
    print(H.format_table(H.summarize(results)))
    _check(rig, fault, results)
