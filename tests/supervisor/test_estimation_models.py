"""Issue 19.1 end to end on the realistic sim: `calibrate --scale`, then every model side by side.

Extended (CI's second step): a calibration with scale presses and a two-distance accuracy run take
about two minutes on 2 cores.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.sim, pytest.mark.extended]

FAMILIES = {"paper", "branches", "conductance", "conductance-branches"}


@pytest.mark.timeout(400)
def test_scale_calibration_then_every_model_on_the_same_readings(tmp_path):
    cal, out1, out2 = tmp_path / "cal", tmp_path / "cal-out", tmp_path / "est-out"
    p = subprocess.run([sys.executable, "-m", "softhand", "calibrate", "--sim", "--scale", "--fingers", "3",
                        "--reps", "8", "--out", str(out1), "--calibration-dir", str(cal), "--seed", "3"],
                       capture_output=True, text=True, timeout=250)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-4000:]
    m = json.loads((out1 / "results.json").read_text())["metrics"]
    assert m["scale"] is True and m["sim_profile"] == "realistic"
    fams = m["models"]["3"]["families"]
    # the paper's own always among them; +pressure: the valve pressure as a second regressor (decision 0026)
    assert set(fams) == FAMILIES | {f + "+scale" for f in FAMILIES} | {f + "+pressure" for f in FAMILIES}
    for f, v in fams.items():
        assert v["held_out_rms_n"] > 0.0
        if f.endswith(("+scale", "+pressure")):
            assert v["scale_n"] >= 50, (f, v)  # fitted on scale readings
            assert 0.5 <= v["gain"] <= 2.0
        else:
            assert v["scale_n"] == 0 and v["gain"] == 1.0  # uncorrected: `paper` is the paper's method
    chosen = m["model_chosen"]["3"]
    assert chosen == min(fams, key=lambda f: (round(fams[f]["held_out_rms_n"], 6), f != "paper"))
    assert json.loads((cal / "finger3.json").read_text())["family"] == chosen.split("+")[0]
    for f in fams:
        assert (cal / "candidates" / f"finger3.{f}.json").exists()

    p = subprocess.run([sys.executable, "-m", "softhand", "experiment", "estimation-accuracy", "--sim",
                        "--distances", "25,45", "--out", str(out2), "--calibration-dir", str(cal), "--seed", "4"],
                       capture_output=True, text=True, timeout=140)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-4000:]
    e = json.loads((out2 / "results.json").read_text())["metrics"]
    assert e["calibration"]["action"] == "existing models"
    assert set(e["models"]) == set(fams) and e["model_chosen"] == chosen
    paper, best = e["models"]["paper"], e["models"][chosen]
    # the chosen model, corrected on the scale, does better than the paper's on the same readings
    assert best["single_error_rms_n"] < paper["single_error_rms_n"]
    assert "model_target_met" in e
