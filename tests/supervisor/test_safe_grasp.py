"""safe-grasp on the simulated hand: a short --sim run, and outcomes that follow the applied forces."""

from __future__ import annotations

import csv
import json

import pytest

from softhand.experiment_config import ExperimentConfig, SafeGraspConfig
from softhand_services.supervisor.experiments import all as all_exp
from softhand_services.supervisor.experiments import safe_grasp as sg


def base_args(hand_id: str, cal_dir, **kw) -> ExperimentConfig:
    return ExperimentConfig(**{"hand_id": hand_id, "calibration_dir": str(cal_dir), "seed": 3, "yes": True,
                               "log": "WARNING", **kw})


@pytest.fixture(scope="module")
def shared_hand(tmp_path_factory):
    """One private simulated hand for the module's tests (calibrated once)."""
    import os
    import uuid

    root = tmp_path_factory.mktemp("sg")
    os.environ.setdefault("SOFTHAND_RUNTIME_DIR", str(root / "run"))
    # the exact first model: "hot" gains overshoot it by a known margin; on the realistic plant the fill
    # rate and the supply droop cap the overshoot, which would test the plant, not the scoring
    base = base_args("t" + uuid.uuid4().hex[:10], root / "cal", sim=True, sim_profile="ideal")
    with all_exp.private_hand(base, root, "test") as extra:
        yield root, base, extra


def test_trial_seed_common_random_numbers():
    assert sg.trial_seed(1, "plastic-cup", 0) == sg.trial_seed(1, "plastic-cup", 0)
    assert sg.trial_seed(1, "plastic-cup", 0) != sg.trial_seed(1, "plastic-cup", 1)
    assert sg.trial_seed(1, "plastic-cup", 0) != sg.trial_seed(1, "paper-cup", 0)
    assert sg.trial_seed(1, "plastic-cup", 0) != sg.trial_seed(2, "plastic-cup", 0)


def test_options_defaults_are_the_papers():
    o = sg.options(SafeGraspConfig())
    assert o["objects"] == ["plastic-cup", "paper-cup", "eggshell"]
    assert o["forces"] == [4.0, 3.0, 2.0, 1.5, 1.0, 0.5]
    assert o["trials"] == 10 and o["baseline"] == "both" and o["baseline_trials"] == 10
    with pytest.raises(ValueError):
        sg.options(SafeGraspConfig(baseline="nope"))


@pytest.mark.timeout(240)
def test_short_sim_run(tmp_path, runtime_dir, hand_id):
    """--sim, 1 object, 2 forces, 1 trial each, small duration scale: every metric and file is there."""
    base = base_args(hand_id, tmp_path / "cal", sim=True)
    # a grasp settles within a timeout scaled by 0.3 here: on a 2-core machine loaded by the whole suite a
    # set-point can miss it in both trials (CI, 2026-12-16: 3 of 4 grasps "target not reached"). One more
    # whole run then (up to two), which must reach every set-point
    for attempt in range(3):
        out = tmp_path / f"sg{attempt}"
        a = all_exp.experiment_args(base, "safe-grasp", out, objects="plastic-cup", forces="2,1", trials=1,
                                    duration_scale=0.3, baseline="both", baseline_trials=1)
        r = all_exp.run_one("safe-grasp", a)
        assert r["rc"] == 0, r.get("error")
        if set(r["metrics"].get("mean_final_duty_pct") or {}) == {"2", "1"}:
            break
        print(f"safe-grasp short run, attempt {attempt + 1}: a set-point never reached: {r['metrics'].get('table')}")
    doc = json.loads((out / "results.json").read_text())
    assert doc["complete"] is True and doc["seed"] == 3
    m = doc["metrics"]
    assert [(row["object"], row["target_n"]) for row in m["table"]] == [("plastic-cup", 2.0), ("plastic-cup", 1.0)]
    for row in m["table"]:
        assert {"object", "target_n", "trials", "dropped_pct", "deformed_pct", "broken_pct"} <= set(row)
        assert row["trials"] == 1
    assert "plastic-cup" in m["best"]
    assert m["baseline_table"] and m["baseline_fixed_table"] and m["baseline_fixed_duty_pct"]
    assert set(m["mean_final_duty_pct"]) == {"2", "1"}
    assert all(0 < d < 85 for d in m["mean_final_duty_pct"]["2"])
    assert m["comparison"]["force_mean_success_pct"] is not None
    with open(out / "trials.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 1 + 2 * 1 + 1
    assert {r_["controller"] for r_ in rows} == {"force", "duty-matched", "duty-fixed"}
    force_rows = [r_ for r_ in rows if r_["controller"] == "force"]
    assert all(r_["reached"] == "1" for r_ in force_rows), force_rows
    # the estimate tracked the target: finger 3's true force near its set-point at the end of the grasp
    rep = (out / "report.md").read_text()
    assert "| Target contact force of the opposable finger (N) | Empty plastic cup: dropped |" in rep
    assert "Baseline without force control" in rep and "**Comparison:**" in rep
    assert (out / "safe_grasp.png").read_bytes()[:4] == b"\x89PNG"


def _run_cups(root, base, extra, name, **kw):
    a = all_exp.experiment_args(base, "safe-grasp", root / name, objects="plastic-cup", forces="1.5", trials=6,
                                duration_scale=0.3, baseline="none", **extra, **kw)
    r = all_exp.run_one("safe-grasp", a)
    assert r["rc"] == 0, r.get("error")
    return r["metrics"]


@pytest.mark.extended
@pytest.mark.timeout(200)
def test_outcomes_follow_applied_force_not_target(shared_hand):
    """Same cups (seeded), same set-point: a controller made to overshoot deforms more of them.

    If outcomes came from the target the two runs would be identical."""
    root, base, extra = shared_hand
    normal = _run_cups(root, base, extra, "normal")
    hot = _run_cups(root, base, extra, "hot", kp=60.0, ki=600.0)
    rn, rh = normal["table"][0], hot["table"][0]
    assert rh["max_squeeze_mean_n"] > rn["max_squeeze_mean_n"] + 0.1, (rn, rh)
    assert rh["deformed_pct"] > rn["deformed_pct"], (rn, rh)
    # the normal run's squeeze stays near the set-point (estimate ~ truth): not the cause of the difference
    assert rn["max_squeeze_mean_n"] < 1.5 * 1.35


@pytest.mark.extended
@pytest.mark.timeout(200)
def test_policy_both_runs_the_adaptive_grasp_on_the_same_cups(tmp_path, runtime_dir, hand_id, sim_models):
    """--policy both over the real processes: a fixed set-point and the adaptive grasp on the same cups,
    metrics.adaptive with the issue's names, the comparison and its words in the report."""
    # the internal-force models from free-space ramps on the same realistic plant, fitted in one process:
    # the run then skips its quick calibration over the bus (on a loaded machine its ramps can lose frames)
    out = tmp_path / "sg"
    base = base_args(hand_id, sim_models(tmp_path / "cal", kind="paper"), sim=True)
    a = all_exp.experiment_args(base, "safe-grasp", out, objects="paper-cup", forces="1", trials=2,
                                duration_scale=0.3, baseline="none", policy="both")
    r = all_exp.run_one("safe-grasp", a)
    assert r["rc"] == 0, r.get("error")
    m = json.loads((out / "results.json").read_text())["metrics"]
    (row,) = m["adaptive"]
    assert {"object", "trials", "dropped_pct", "deformed_pct", "broken_pct", "success_pct", "success_ci95",
            "final_force_n_mean"} <= set(row)
    assert row["object"] == "paper-cup" and row["trials"] == 2
    lim = json.loads((out / "results.json").read_text()).get("hand_ran", {})
    assert 0 < row["final_force_n_mean"] <= 5.0, (row, lim)
    tr = m["adaptive_trials"]
    assert [t["trial"] for t in tr] == [0, 1] and all(t["phase"] == "hold" for t in tr)
    assert all(t["limit_n"] <= t["params"]["cap_n"] for t in tr)
    # every finger's final set-point (finger floors included) within the hand's limit, finger 3 the sum
    assert all(max(t["final_targets_n"].values()) <= t["params"]["cap_n"] for t in tr)
    assert all(t["final_targets_n"]["3"] == pytest.approx(t["final_targets_n"]["1"] + t["final_targets_n"]["2"],
                                                            abs=1e-3) for t in tr)
    with open(out / "trials.csv") as f:
        rows = list(csv.DictReader(f))
    ad = [x for x in rows if x["controller"] == "adaptive"]
    fx = [x for x in rows if x["controller"] == "force"]
    assert len(ad) == 2 and len(fx) == 2
    assert [x["trial_seed"] for x in ad] == [x["trial_seed"] for x in fx]  # common random numbers
    v = m["adaptive_versus"]["objects"]["paper-cup"]
    assert v["best_single_setpoint"]["target_n"] == 1.0
    assert v["best_single_setpoint"]["word"] in ("higher", "lower", "indistinguishable")
    assert "## Adaptive grasp" in (out / "report.md").read_text()
    # paper models without a scale series: every finger's floor from the datasheet prior, said in metrics and report
    fl = m["adaptive_floors"]
    assert set(fl) == {"1", "2", "3"} and {v["error_source"] for v in fl.values()} == {"prior"}
    assert all(0.2 < v["floor_n"] <= 5.0 for v in fl.values())
    assert "(prior)" in (out / "report.md").read_text()
