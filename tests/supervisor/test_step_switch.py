"""Step response and contact switch: short runs on the simulated hand, and Ctrl-C safety."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from softhand import contract as C
from softhand_services.supervisor.experiments.step_response import finger_plan, moving_average, pool, segment_metrics

pytestmark = pytest.mark.sim  # end to end on the simulated hand (default run)


def _run(argv, timeout):
    return subprocess.run([sys.executable, "-m", "softhand", *argv], capture_output=True, text=True, timeout=timeout)


def test_segment_metrics_on_a_synthetic_first_order_step():
    t = np.arange(0, 5, 1 / 60)
    tau = 0.1
    f = 3.0 * (1 - np.exp(-np.maximum(t - 1.0, 0) / tau)) + 0.01 * np.sin(40 * t)
    s = segment_metrics(t, f, 3.0, 1.0, 5.0, 0.0, t, 50 + 0 * t)
    # a 0.1 s lag is inside 0.1 N of 3 N after ln(30) * 0.1 = 0.34 s
    assert 0.28 < s["settling_time_s"] < 0.42
    assert s["overshoot_n"] < 0.02 and abs(s["steady_state_error_n"]) < 0.02
    assert s["duty_range_pct"] == [50.0, 50.0]
    p = pool([s])
    assert p["rms_error_n"] < 0.02 and p["settled_all"]
    ma = moving_average(np.arange(5.0), np.array([0, 0, 3, 3, 3.0]), 2.0)
    assert ma[-1] == 3.0 and ma[1] == 1.0 and ma[0] == 0.0


def test_finger_plan():
    assert finger_plan(3, ["sim", "paper"], False) == [{3: "sim"}, {3: "paper"}]
    assert finger_plan(3, ["sim", "paper"], True) == [{3: "sim", 2: "paper"}]
    assert finger_plan(1, ["sim", "paper"], True) == [{1: "sim", 2: "paper"}]
    assert finger_plan(3, ["sim"], True) == [{3: "sim"}]
    with pytest.raises(ValueError):
        finger_plan(3, ["a", "b", "c"], True)


def _check_profile(pm, settle_max, rms_max):
    assert pm["settled_all"], pm
    assert pm["settling_time_s"] is not None and pm["settling_time_s"] < settle_max
    assert pm["rms_error_n"] is not None and pm["rms_error_n"] < rms_max
    assert pm["duty_range_pct"][0] > 0 and pm["duty_range_pct"][1] < 90


@pytest.mark.timeout(90)
def test_step_response_short_run(tmp_path, sim_models):
    """Both gain profiles at once (--parallel-profiles): the hand's on finger 3, the paper's on finger 2."""
    out = tmp_path / "step"
    cal = sim_models(tmp_path / "cal")  # models of the same plant: no quick calibration over the bus
    p = _run(["experiment", "step-response", "--sim", "--reps", "1", "--duration-scale", "0.02",
              "--parallel-profiles", "--out", str(out), "--calibration-dir", str(cal), "--seed", "2"], 85)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-4000:]
    doc = json.loads((out / "results.json").read_text())
    m = doc["metrics"]
    assert doc["complete"] and m["profile"] == "sim" and list(m["profiles"]) == ["sim", "paper"]
    assert m["parallel_profiles"] and m["profile_fingers"] == {"sim": 3, "paper": 2}
    assert m["profiles"]["sim"]["finger"] == 3 and m["profiles"]["paper"]["finger"] == 2
    assert len(m["profiles"]["paper"]["repetitions"]) == 1 and m["profiles"]["paper"]["kp"] == 10.0
    for k in ("rms_error_n", "settling_time_s", "overshoot_n", "steady_state_error_n", "duty_range_pct",
              "settling_band", "per_repetition"):
        assert k in m, k
    _check_profile(m["profiles"]["sim"], 1.5, 0.3)
    assert len(m["per_repetition"]) == 1 and len(m["per_repetition"][0]["segments"]) == 2
    # the standard metrics (softhand.metrics) and each profile's eq. 5 reading
    for k in ("settling_up_s", "settling_down_s", "settling_up_truth_s", "rms_hold_truth_n", "rms_settled_truth_n",
              "overshoot_truth_n", "law"):
        assert k in m, k
    assert m["law"] == "positional-pct" and m["profiles"]["paper"]["law"] == "incremental-counts"
    assert m["rms_hold_truth_n"] is not None and m["rms_hold_truth_n"] > 0
    assert m["settling_up_settled"][1] == 1 and m["settling_down_settled"][1] == 1
    seg = m["per_repetition"][0]["segments"]
    assert [s_["direction"] for s_ in seg] == ["up", "down"]
    assert (out / "step-response-sim.png").exists() and (out / "step-response-paper.png").exists()
    assert (out / "report.md").exists()


@pytest.mark.timeout(90)
def test_contact_switch_short_run_both_profiles(tmp_path, sim_models):
    out = tmp_path / "cs"
    cal = sim_models(tmp_path / "cal")
    p = _run(["experiment", "contact-switch", "--sim", "--reps", "1", "--duration-scale", "0.1",
              "--out", str(out), "--calibration-dir", str(cal), "--seed", "3"], 85)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-4000:]
    m = json.loads((out / "results.json").read_text())["metrics"]
    assert set(m["profiles"]) == {"sim", "paper"} and m["profile"] == "sim"
    pm = m["profiles"]["sim"]
    assert pm["switched_all"] and 0.2 < pm["contact_time_s"] < 5.0
    _check_profile(pm, 2.0, 0.35)
    assert m["profiles"]["paper"]["kp"] == 10.0 and m["profiles"]["paper"]["ki"] == 1.5
    for k in ("settling_time_s", "rms_error_n", "overshoot_n", "duty_range_pct", "contact_time_s", "duty_band_pct",
              "settling_up_s", "settling_up_truth_s", "law"):
        assert k in m, k
    assert m["duty_band_pct"] is not None and m["duty_band_pct"] >= 0.0
    assert m["profiles"]["paper"]["law"] == "incremental-counts" and m["law"] == pm["law"]
    text = (out / "report.md").read_text()
    assert "paper (Kp 10, Ki 1.5)" in text and "sim (Kp" in text
    assert (out / "contact-switch-sim.png").exists() and (out / "contact-switch-paper.png").exists()


@pytest.mark.timeout(90)
def test_ctrl_c_mid_experiment_vents_and_writes_partial_results(stack_factory, endpoint, hand_id, session,
                                                                 tmp_path, sim_models):
    cal = sim_models(tmp_path / "calibration")  # straight to the steps: force control within seconds
    stack_factory(calibration_dir=cal)
    s = session()
    latest = {}
    lock = threading.Lock()

    def on_truth(sample):
        with lock:
            latest["truth"] = C.SimTruth.decode(sample.payload.to_bytes())

    def on_control(sample):
        with lock:
            latest["mode"] = C.FingerControl.decode(sample.payload.to_bytes()).mode

    subs = [s.declare_subscriber(C.Keys(hand_id).sim_truth, on_truth),
            s.declare_subscriber(C.Keys(hand_id).control(3), on_control)]
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "softhand", "experiment", "step-response", "--endpoint", endpoint,
                             "--hand-id", hand_id, "--calibration-dir", str(cal), "--out", str(out), "--reps", "5",
                             "--duration-scale", "0.5", "--gains", "sim"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            with lock:
                if latest.get("mode") == "force":
                    break
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.02)
        else:
            raise AssertionError("the experiment never reached force control")
        with lock:
            assert max(latest["truth"].duty_pct) > 0.0
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(20)
        log = proc.stdout.read()
        assert rc == 130, log
        assert "interrupted" in log
        time.sleep(0.3)
        with lock:
            truth = latest["truth"]
        assert truth.duty_pct == [0.0, 0.0, 0.0], truth.duty_pct
        assert latest["mode"] == "idle"
        doc = json.loads((out / "results.json").read_text())
        assert doc["complete"] is False and doc["error"] == "interrupted"
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        for sub in subs:
            sub.undeclare()
