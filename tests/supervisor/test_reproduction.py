"""REPRODUCTION.md's difference column is computed from the numbers (services/supervisor/reproduction.py)."""

from __future__ import annotations

import pytest

from softhand_services.supervisor import reproduction as A
from softhand_services.supervisor import tables as T


def _step(up_truth):
    pm = {"kp": 10.0, "ki": 1.5, "law": "incremental-counts", "settling_up_s": 0.5, "settling_up_truth_s": up_truth,
          "settling_up_truth_range_s": [0.3, 0.6], "rms_hold_n": 0.2, "rms_settled_n": 0.05,
          "rms_hold_truth_n": 0.2, "rms_settled_truth_n": 0.04, "overshoot_truth_n": 0.0}
    return {"profile": "paper", "law": "incremental-counts", "profiles": {"paper": pm}}


def test_versus_words_follow_the_numbers():
    assert A.versus(0.4, "step_settling_s", " s").startswith("Within the paper's range 0.3-0.5 s")
    assert A.versus(1.0, "step_settling_s", " s").startswith("Above")
    assert "2.5x its middle" in A.versus(1.0, "step_settling_s")
    assert A.versus(0.1, "step_settling_s").startswith("Below")
    assert A.versus(None, "step_settling_s") == "Not measured."
    assert A.rows_step(_step(0.42))[0][3] != A.rows_step(_step(2.0))[0][3]
    assert "Within" in A.rows_step(_step(0.42))[0][3] and "Above" in A.rows_step(_step(2.0))[0][3]
    assert "incremental-counts" in A.rows_step(_step(0.42))[0][0]


def _safe(trials, best):
    table = T.outcome_table(trials)
    return {"table": table, "best": best, "paper_versus_ci95": T.paper_versus_ci(table), "eggshell_broken_any": False}


def test_contact_rows_and_table_rows_are_computed():
    pm = {"law": "positional-pct", "settling_up_truth_s": 0.8, "settling_up_s": 0.7, "rms_hold_n": 0.3,
          "duty_band_pct": 10.0, "overshoot_truth_n": 0.2,
          "repetitions": [{"duty_p5_p95_pct": [44.0, 52.0]}, {"duty_p5_p95_pct": [46.0, 54.0]}]}
    rows = A.rows_contact({"profile": "sim", "profiles": {"sim": pm}})
    d = {r[0].split(",")[0]: r[3] for r in rows}
    assert d["Fig. 9: settling after contact (2.5 N)"].startswith("Truth: Within")
    assert d["Fig. 9: RMS error"].startswith("Above")
    assert "p5: Below" in d["Fig. 9: duty while force-controlled"] and "p95: Within" in d[
        "Fig. 9: duty while force-controlled"] and "Band: Within" in d["Fig. 9: duty while force-controlled"]
    assert d["Fig. 9: overshoot at contact (truth)"].startswith("Above")
    tr = [T.Trial("plastic-cup", 1.0, k, k, deformed=k < 1) for k in range(10)]
    safe = A.rows_safe(_safe(tr, {"plastic-cup": 1.0}))
    assert safe[0][3] == "Same." and "within the project's 95 % interval in 2 of 2 cells" in safe[1][3]
    safe = A.rows_safe(_safe(tr, {"plastic-cup": 1.5}))
    assert safe[0][3] == "Higher than the paper's 1 N."


def test_a_missing_metric_is_an_error_never_a_guess(tmp_path, capsys):
    """The report reads declared names only: a complete run without one gets a report-error row (and stderr),
    an incomplete run says what it did not measure; nothing falls back to another key."""
    est = {"min_error_n": 0.02, "max_error_n": 0.12, "rms_error_n": 0.07, "single_error_rms_n": 0.1,
           "single_error_max_n": 0.3}
    row = A.rows_estimation(est)[0]
    assert row[2].startswith("0.020 to 0.120 N over the hold means") and "Smallest error: Within" in row[3]
    del est["min_error_n"]
    with pytest.raises(A.MissingMetric, match="min_error_n"):
        A.rows_estimation({**est, "error_min_n": 0.02})  # an older spelling is not read
    done = {"estimation-accuracy": {"rc": 0, "complete": True, "metrics": est, "out": str(tmp_path), "wall_s": 1.0},
            "hardness": {"rc": 130, "complete": False, "metrics": {"hardness_partial": 1}, "out": str(tmp_path),
                         "wall_s": 1.0}}
    rep = A.write_reproduction(tmp_path, done, 2.0).read_text()
    assert "Report error: estimation-accuracy: its results.json metrics have no 'min_error_n'" in rep
    assert "Incomplete run (rc 130): hardness: its results.json metrics have no 'objects'" in rep
    assert "report error" in capsys.readouterr().err
