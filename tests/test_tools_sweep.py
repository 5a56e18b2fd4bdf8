"""The in-process closed loop (softhand_services.sim_board.closed_loop) and the robustness sweep's bookkeeping
(sim_board.robustness, whose command line is tools/robustness_sweep.py)."""

from __future__ import annotations

import pytest

from softhand.config import GainProfile
from softhand_services.sim_board import closed_loop as S
from softhand_services.sim_board import robustness as R


def test_grid_covers_every_corner_and_each_knob_alone():
    pts = R.grid(profile="ideal")
    assert len(pts) == 1 + sum(len([v for v in lv if v != R.NOMINAL[k]]) for k, (_, _, lv) in R.RANGES.items()) + 32
    corners = {tuple(p[k] for k in R.RANGES) for p in pts[-32:]}
    assert len(corners) == 32 and (0.5, 0.0, 1.0, 0.0, 0.3) in corners and (2.0, 0.033, 6.0, 0.1, 3.0) in corners
    assert R.nominal("realistic")["hysteresis"] == pytest.approx(0.10)  # the scene's own FSR hysteresis


@pytest.mark.timeout(60)
def test_closed_loop_on_the_ideal_plant_settles_and_a_weak_plant_is_infeasible():
    g = GainProfile(16.0, 120.0, setpoint_weight=0.5)
    r = R.one(dict(R.NOMINAL), g, 2.0, 1, "ideal")
    assert not r["fail"], r
    assert 0.1 < r["settling_up_s"] < 1.0 and 0.1 < r["settling_switch_s"] < 1.0
    assert r["overshoot_step_n"] < 0.2
    weak = R.one({**R.NOMINAL, "gain": 0.5}, g, 1.0, 1, "ideal")
    assert weak["infeasible"] and weak["fail"] == ["3 N out of reach at the duty limit"]


def test_dead_time_delays_the_valve():
    lp = S.Loop(S.Plant(dead_time_s=0.02), GainProfile(0.0, 0.0), 1, profile="ideal")
    lp.run(0.1)
    from softhand.contract import FingerCmd
    lp.command(FingerCmd("duty", duty_pct=50.0))
    f = lp.hand.fingers[S.FINGER - 1]
    lp.hand.run(0.015)
    lp.run(0.0)
    assert f.duty == 0.0  # not yet at the valve
    lp.run(0.01)
    assert f.duty == pytest.approx(0.5)

