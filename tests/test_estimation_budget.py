"""The estimation error budget end to end on the simulator's physics, in one process
(tools/estimation_budget.py): the calibration's ramps and presses, one accuracy hold, every model
family fitted by the project's code and replayed through the estimator, the budget's parts.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import estimation_budget as B  # noqa: E402

pytestmark = [pytest.mark.timeout(120), pytest.mark.extended]  # ~4.5 s at load 5: outside the default budget


@pytest.fixture(scope="module")
def small():
    """3 ramps, one press series at 37.5 mm, one 2 N hold at 40 mm of 1 s."""
    rig = B.Rig(seed=3)
    ramp_rows = B.ramps(rig, 3)
    rows, windows = B.press(rig, 37.5, 3000)
    cands, info, chosen = B.calibrate(rig.cfg, ramp_rows, [(37.5, rows, windows)])
    hold = B.accuracy_hold(rig, 40.0, 4000, hold_s=1.0)
    assert hold is not None, "the staircase never held 2 N at 40 mm"
    return rig, cands, info, chosen, [hold]


def test_every_family_with_its_pressure_variant_is_fitted_and_compared_on_the_same_readings(small):
    rig, cands, info, chosen, holds = small
    assert {"paper", "paper+scale", "paper+pressure", "conductance+pressure"} <= set(cands)
    # the board reads the valve's line pressure, ahead of the chamber on a ramp: P_free(bend) fits tightly
    # only through the fitted lag (without it the residual is ~6 kPa on these ramps)
    assert info["paper+pressure"]["pressure_tau_s"] > 0.0
    assert info["paper+pressure"]["pressure_free_residual_std_kpa"] < 3.0
    r = B.budget(rig.cfg, cands, chosen, holds)
    ns = {v["n"] for v in r["models"].values()}
    assert ns == {r["readings"]} and r["readings"] >= 50  # one set of readings for every model
    # the paper's static subtraction reads high on this plant (two contacts in parallel on one strip)
    assert r["models"]["paper"]["mean_n"] > 0.05


def test_the_budget_parts_add_up_to_the_error_of_every_reading(small):
    rig, cands, _info, chosen, holds = small
    model = cands[chosen].to_model(B.FINGER, "t")
    tr = B.truths(holds)
    live = np.concatenate(B.replay_errors(rig.cfg, model, holds))
    ideal = np.concatenate(B.replay_errors(rig.cfg, model, holds, "ideal-sensors"))
    parts = (live - ideal) + (ideal - tr["force_mean_n"]) + (tr["force_mean_n"] - tr["force_n"]) + \
        (tr["force_n"] - tr["scale_n"])
    assert parts == pytest.approx(live - tr["scale_n"], abs=1e-12)
    assert np.max(np.abs(tr["force_n"] - tr["scale_n"])) <= 0.5 * rig.q_scale + 1e-12  # 1 g steps
    r = B.budget(rig.cfg, cands, chosen, holds)
    nf = r["noise_floor"]
    assert 0.001 < nf["sigma_n"] < 0.1 and 1 < nf["n_independent"] <= nf["n_readings"]
    assert "made of" in B.markdown({**r, "seed": 3, "ramps": 3, "accuracy_mm": [40.0], "skipped_mm": [],
                                    "press_mm": [37.5], "held_out_rms_n": {k: v.held_out_rms_n
                                                                          for k, v in cands.items()}})
