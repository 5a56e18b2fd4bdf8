"""Estimation accuracy: a short run on the simulated hand (quick calibration included)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.sim  # end to end on the simulated hand (default run)


@pytest.mark.timeout(130)
def test_estimation_accuracy_short_run(tmp_path):
    out = tmp_path / "est"
    p = subprocess.run([sys.executable, "-m", "softhand", "experiment", "estimation-accuracy", "--sim",
                        "--distances", "25,45", "--duration-scale", "0.1", "--out", str(out),
                        "--calibration-dir", str(tmp_path / "cal"), "--seed", "5"],
                       capture_output=True, text=True, timeout=125)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-4000:]
    doc = json.loads((out / "results.json").read_text())
    m = doc["metrics"]
    assert doc["complete"] and doc["seed"] == 5
    assert m["calibration"]["action"].startswith("quick calibration")  # no model yet: calibrated first
    rows = m["per_distance"]
    assert [r["distance_mm"] for r in rows] == [25.0, 45.0]
    for r in rows:
        # the hold's mean reading follows the finger's fill and creep at the held duty (0.1-0.25 N on the realistic plant);
        # the errors compare the estimate with the scale at the same moments
        assert abs(r["reference_n"] - 2.0) < 0.35
        assert abs(r["error_n"] - (r["estimate_n"] - r["reference_n"])) < 1e-9
    assert rows[1]["bend_deg"] > rows[0]["bend_deg"] + 10  # farther scale: reached at a larger bend
    # sanity bound only: the realistic plant's estimate is off by 0.1-0.5 N (conductances add, datasheet
    # curve vs the config's power law, hysteresis, creep, part spread: docs/sim.md), a finding
    assert m["max_error_n"] <= 0.7 and m["rms_error_n"] <= m["max_error_n"]
    # ... and it is not exact by construction any more: the first model's hold means are within 0.01 N
    assert m["max_error_n"] > 0.02
    # single readings against the simulated scale (1 g steps), on the default (realistic) plant
    assert m["sim_profile"] == "realistic"
    assert m["single_error_n_samples"] >= 10
    assert m["single_error_rms_n"] <= m["single_error_max_n"]
    assert m["single_error_rms_n"] >= 0.01  # below this the nuisance would be missing (issue 14)
    for r in rows:
        assert r["single_error_max_n"] >= abs(r["error_n"]) - 0.02  # a mean never beats every reading by much
    for f in ("report.md", "estimation-accuracy.png", "estimation-accuracy.csv"):
        assert (out / f).exists(), f
    # every model family side by side on the same readings (issue 19), the installed one named
    models = m["models"]
    assert set(models) == {"paper", "branches", "conductance", "conductance-branches"}
    assert m["model_chosen"] in models and m["calibration"]["model_chosen"]["3"] == m["model_chosen"]
    n = {v["n"] for v in models.values()}
    assert len(n) == 1 and n.pop() >= m["single_error_n_samples"] - 5  # the same readings for every model
    for v in models.values():
        assert 0.0 <= v["single_error_rms_n"] <= v["single_error_max_n"]
    # the installed model replayed on the raw frames reproduces the live estimates
    assert models[m["model_chosen"]]["single_error_rms_n"] == pytest.approx(m["single_error_rms_n"], abs=0.02)
    assert "| paper |" in (out / "report.md").read_text()
