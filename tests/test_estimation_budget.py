"""The estimation error budget end to end on the simulator's physics, in one process: the tool
(tools/estimation_budget.py, run as a user runs it) does the calibration's ramps and presses, one accuracy
hold, fits every model family with the project's code and replays each through the estimator."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[1] / "tools" / "estimation_budget.py"
pytestmark = [pytest.mark.timeout(180), pytest.mark.extended]  # ~5 s at load 5: outside the default budget


@pytest.fixture(scope="module")
def budget(tmp_path_factory):
    out = tmp_path_factory.mktemp("budget") / "run.json"
    p = subprocess.run([sys.executable, str(TOOL), "--quick", "--seed", "3", "--ramps", "3", "--json", str(out)],
                       capture_output=True, text=True, timeout=170)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(out.read_text())


def test_every_family_with_its_pressure_variant_is_fitted_and_compared_on_the_same_readings(budget):
    r = budget
    assert r["skipped_mm"] == [], "the staircase never held 2 N at 40 mm"
    assert {"paper", "paper+scale", "paper+pressure", "conductance+pressure"} <= set(r["models"])
    # the board reads the valve's line pressure, ahead of the chamber on a ramp: P_free(bend) fits tightly
    # only through the fitted lag (without it the residual is ~6 kPa on these ramps)
    assert r["pressure_tau_s"]["paper+pressure"] > 0.0
    assert r["calibration"]["paper+pressure"]["pressure_free_residual_std_kpa"] < 3.0
    assert {v["n"] for v in r["models"].values()} == {r["readings"]} and r["readings"] >= 50  # the same readings
    # the paper's static subtraction reads high on this plant (two contacts in parallel on one strip)
    assert r["models"]["paper"]["mean_n"] > 0.05


def test_the_budget_names_its_parts_and_a_sane_noise_floor(budget):
    nf = budget["noise_floor"]
    assert 0.001 < nf["sigma_n"] < 0.1 and 1 < nf["n_independent"] <= nf["n_readings"]
    p = subprocess.run([sys.executable, str(TOOL), "--markdown", "--summarize", "/dev/stdin"], input=json.dumps(budget),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "made of" in p.stdout and "Target (issue 19)" in p.stdout
