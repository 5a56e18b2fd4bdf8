"""The adaptive policy end to end on the simulator's physics, in one process (sim_board.grasp_loop).

The real estimator, the real controllers and the real plant on the simulated clock (no bus: the
experiment over the bus is tests/supervisor/test_safe_grasp.py's extended test), so one grasp of each
kind costs about a second.
"""

from __future__ import annotations

import pytest

from softhand_services.sim_board import grasp_loop as G

pytestmark = [pytest.mark.timeout(120), pytest.mark.extended]  # ~5 s quiet, 13 s at load 18: not in the default budget


@pytest.fixture(scope="module")
def loop():
    lp = G.GraspLoop(seed=2)
    lp.calibrate(ramps=3)
    return lp


@pytest.fixture(scope="module")
def loop_without_finger_inertia():
    """The plant this test was written on: no shaking of the fingers' own mass (decision 0027). With it, the
    policy's floor-force grasp of this paper cup (true 0.09-0.12 N on fingers 1 and 2) slips out in 2 of the 3 trials
    0-2 (5.0-5.1 mm): a prediction of the physics, reported in docs/results.md (decision 0027), not what this
    plumbing test checks; the policy's success on the full plant is measured there, not asserted here."""
    from dataclasses import replace

    from softhand_services.sim_board.scene import load_scene

    sc = load_scene()
    sc = replace(sc, finger_inertia=replace(sc.finger_inertia, enabled=False), arm=replace(sc.arm, shake_tilt_max_deg=0.0))
    lp = G.GraspLoop(seed=2, scene=sc)
    lp.calibrate(ramps=3)
    return lp


def test_adaptive_grasp_holds_a_paper_cup_below_the_hands_limit(loop_without_finger_inertia):
    loop = loop_without_finger_inertia
    r = loop.trial("paper-cup", 0, seed=2)
    assert r["success"], r
    assert loop.cfg.limits.max_target_n >= r["limit_n"] >= r["grip_n"] >= r["start_n"] > 0
    # the finger floors (here the datasheet prior: an in-loop fit has no scale series) apply on top of the grip,
    # finger 3 at the side fingers' sum, all within the hand's limit
    assert set(r["finger_error_source"].values()) == {"prior"}
    f = r["finger_floor_n"]
    assert loop.cfg.limits.max_target_n >= r["final_force_n"] >= f[1] + f[2] - 1e-3  # rounded to 0.1 mN
    assert r["max_squeeze_n"] < loop.cfg.limits.hard_force_limit_n


def test_the_shakes_load_shows_as_slip_events_on_the_state(loop):
    """A light fixed grasp of the paper cup: the shake's load pulses reach the strip as slip events."""
    r = loop.trial("paper-cup", 1, seed=2, fixed_n=0.5)
    assert sum(r["slip_events_lift"]) > 0, r


def test_a_fixed_grasp_of_the_eggshell_balances_and_holds(loop):
    """The stiff eggshell (20 N/mm) at a fixed 2 N: balanced between the fingers, no chatter, held through
    the shake (with the old fixed-step object balance it chattered and dropped every time)."""
    r = loop.trial("eggshell", 0, seed=2, fixed_n=2.0)
    assert not r["dropped"], r
    assert r["max_squeeze_n"] < 2.0 + 0.5, r  # the target plus the tolerance, not the chatter's 5-9 N
    a, b, c = r["true_force_before_n"]
    assert c > 1.0 and a + b == pytest.approx(c, abs=loop.hand.mu * loop.hand.mass * 9.81 + 1e-3)


def test_a_side_finger_that_reads_high_presses_harder_with_its_floor():
    """Finger 2 reads twice its force in contact (as the full run's uncorrected finger 2 read high, decision 0024's
    revision) and its calibration says so (held_out_rms_n): with its own floor it presses the eggshell
    harder in truth before the lift, within the hand's limit; without it, it barely touches."""
    import dataclasses
    import math

    lp = G.GraspLoop(seed=2)
    lp.calibrate(ramps=3)
    hi = dataclasses.replace(lp.models[2], gain=2.0, held_out_rms_n=0.3 / math.sqrt(2.0))
    lp.models[2] = hi
    lp.est.set_model(2, hi, now=True)
    lp.policy_over = {"finger_floor_n": (0.0, 0.0, 0.0)}
    bare = lp.trial("eggshell", 0, seed=2)
    lp.policy_over = {}
    r = lp.trial("eggshell", 0, seed=2)
    t = r["final_targets_n"]
    assert t[2] >= 0.075 + 0.3 - 1e-6 and t[3] == pytest.approx(t[1] + t[2], abs=1e-3), r
    assert t[3] <= lp.cfg.limits.max_target_n
    f2, f2_bare = r["true_force_before_n"][1], bare["true_force_before_n"][1]
    assert f2 > 0.15 and f2 > f2_bare + 0.08, (r, bare)
