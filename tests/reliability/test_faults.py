"""Fault injection while a three-finger grasp holds 2 N: every fault vents within 250 ms,
the launcher reports and restarts the service, and the hand can be commanded again.

Fast subset (default run): one fault of each kind, one repetition. The full matrix with
repetitions: `-m soak` here, or `tools/reliability.py faults --reps 5` (table + JSON).
"""

from __future__ import annotations

import json

import pytest

from softhand.testing import harness as H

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
        if fault.peer_holds and H.bus_mode() == "peer":
            assert r.held, f"{fault.name}: the grasp should hold over the peer links ({r.note}, vent {r.vent_ms} ms)"
        else:
            assert r.vent_ms is not None, f"{fault.name}: the valves did not vent ({r.note})"
        if fault.restarts:
            assert r.restarted, f"{fault.name}: the launcher did not report and restart it: {r.events}"
            assert r.alive_s is not None, f"{fault.name}: not alive again after the restart"
        else:
            assert r.alive_s is not None, f"{fault.name}: board-io did not bring the link back"
        assert r.reopened_ms is None, (f"{fault.name}: an affected valve re-opened {r.reopened_ms} ms after the "
                                       f"fault, before anyone commanded it again")
        assert r.recommandable, f"{fault.name}: the hand could not be commanded again"
    if fault.peer_holds and H.bus_mode() == "peer":
        return
    worst = max(r.vent_ms for r in results)
    if fault.bounded and worst > H.VENT_BOUND_MS:
        raise AssertionError(f"{fault.name}: vented after {worst:.1f} ms > {H.VENT_BOUND_MS:.0f} ms "
                             f"({[r.__dict__ for r in results]})")


# half of the fast subset runs by default, the other half in CI's second step (`extended`), to keep the
# default suite under its 10 minutes; each fault kind (kill -9, SIGSTOP, stop-and-continue) is in both
DEFAULT_FAULTS = ("kill9:finger-controller-3", "kill9:board-io", "sigstop:board-io", "stopcont:finger-controller-3")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", [n if n in DEFAULT_FAULTS else pytest.param(n, marks=pytest.mark.extended)
                                  for n in FAST])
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


@pytest.mark.timeout(60)
def test_router_kill_in_client_mode_vents(rig_factory, monkeypatch):
    """SOFTHAND_BUS_MODE=client: every message goes through the router, so its loss must vent (board-io's
    stale-duty rule) within the bound; the default peer mode keeps the grasp instead (test_fault_fast)."""
    monkeypatch.setenv("SOFTHAND_BUS_MODE", "client")
    fault = ALL["kill9:router"]
    rig = rig_factory()
    results = _run(rig, fault, 1)
    assert not results[0].held and results[0].vent_ms is not None
    _check(rig, fault, results)
