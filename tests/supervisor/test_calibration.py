"""Calibration: offline refit from a CSV, and the full procedure on the simulated hand."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from softhand import fitting
from softhand import force_models as FM


def _synthetic_csv(path, seed=3):
    rng = np.random.default_rng(seed)
    rows = ["finger,bend_deg,force_measured_n"]
    truth = {}
    for i, c in ((1, [0.72, -2.16, 2.88, -0.99]), (2, [0.75, -2.2, 3.0, -1.0]), (3, [0.96, -2.9, 3.85, -1.3])):
        bend = rng.uniform(0, 100, 600)
        x = bend / 80.0
        f = sum(ck * x ** (k + 1) for k, ck in enumerate(c))
        truth[i] = c
        for b, y in zip(bend, f + rng.normal(0, 0.012, bend.size)):
            rows.append(f"{i},{b:.4f},{y:.5f}")
    path.write_text("\n".join(rows) + "\n")
    return truth


@pytest.mark.timeout(60)
def test_from_data_refits_offline(tmp_path):
    csv = tmp_path / "data.csv"
    truth = _synthetic_csv(csv)
    out, cal = tmp_path / "out", tmp_path / "cal"
    p = subprocess.run([sys.executable, "-m", "softhand", "calibrate", "--from-data", str(csv), "--out", str(out),
                        "--calibration-dir", str(cal), "--endpoint", "tcp/127.0.0.1:1"],
                       capture_output=True, text=True, timeout=50)
    assert p.returncode == 0, p.stdout + p.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["complete"] is True and doc["experiment"] == "calibration"
    for i in ("1", "2", "3"):
        fm = doc["metrics"]["fingers"][i]
        assert fm["degree"] == 4, fm
        assert fm["r2"] > 0.99 and fm["n"] == 600
        assert len(fm["bic"]) == 9 and int(np.argmin(fm["bic"])) == fm["degree"]
        model = fitting.load_model(cal / "candidates" / f"finger{i}.paper.json", finger=int(i))  # always kept
        assert model.degree == fm["degree"]
        assert abs(fitting.predict(model, 80.0) - sum(truth[int(i)])) < 0.02  # the quartic at x = 1
        installed = fitting.load_model(cal / f"finger{i}.json", finger=int(i))  # the family chosen on held-out error
        assert installed.family_name == doc["metrics"]["model_chosen"][i]
        assert abs(FM.ModelEvaluator(installed)(0.0, 80.0)[0] - sum(truth[int(i)])) < 0.02
    for f in ("report.md", "calibration-fit.png", "calibration-bic.png", "calibration-data.csv"):
        assert (out / f).exists(), f
    assert "| 1 | 4 |" in (out / "report.md").read_text()


@pytest.mark.timeout(60)
def test_from_data_bad_csv_is_a_clear_error(tmp_path):
    csv = tmp_path / "bad.csv"
    csv.write_text("finger,bend\n1,2\n")
    p = subprocess.run([sys.executable, "-m", "softhand", "calibrate", "--from-data", str(csv), "--out",
                        str(tmp_path / "o"), "--calibration-dir", str(tmp_path / "cal")],
                       capture_output=True, text=True, timeout=50)
    assert p.returncode == 1
    assert "force_measured_n" in p.stderr
    assert json.loads((tmp_path / "o" / "results.json").read_text())["complete"] is False


@pytest.mark.timeout(90)
def test_calibration_on_the_sim(tmp_path):
    out, cal = tmp_path / "out", tmp_path / "cal"
    # the exact first model: 3 ramps at 1/20 of the paper's length are enough for its quartic; the
    # realistic plant's calibration is exercised by every other sim test (estimation-accuracy, all)
    p = subprocess.run([sys.executable, "-m", "softhand", "calibrate", "--sim", "--reps", "3", "--duration-scale",
                        "0.05", "--out", str(out), "--calibration-dir", str(cal), "--seed", "4",
                        "--sim-profile", "ideal"],
                       capture_output=True, text=True, timeout=85)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    doc = json.loads((out / "results.json").read_text())
    m = doc["metrics"]
    assert doc["complete"] is True and m["reps"] == 3 and m["sim_profile"] == "ideal"
    for i in ("1", "2", "3"):
        fm = m["fingers"][i]
        assert fm["r2"] >= 0.95, fm
        assert 2 <= fm["degree"] <= 8
        assert fm["n"] > 100
        assert (cal / f"finger{i}.json").exists()
        assert m["models_loaded"][i] is True  # the estimator served the new model (no restart)
    assert m["free_space_max_abs_n"] <= 0.2, m["free_space_max_abs_n_per_finger"]
    for f in ("report.md", "calibration-fit.png", "calibration-bic.png", "calibration-data.csv"):
        assert (out / f).exists(), f
