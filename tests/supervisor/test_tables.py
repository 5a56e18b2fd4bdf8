"""Pure tests of the safe-grasp table, best set-point, baseline, report layout and hardness rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softhand_services.supervisor import adaptive_tables as AT
from softhand_services.supervisor import tables as T


def trials_from(spec, controller="force"):
    """spec: {(obj, force): [(dropped, deformed, broken), ...]}"""
    out = []
    for (obj, f), outs in spec.items():
        for k, (d, g, b) in enumerate(outs):
            out.append(T.Trial(obj, f, k, 100 + k, controller=controller, dropped=d, deformed=g, broken=b,
                               duty_pct=[40.0 + f, 41.0 + f, 50.0 + 2 * f]))
    return out


def test_outcome_table_percentages_and_order():
    tr = trials_from({
        ("plastic-cup", 1.0): [(0, 0, 0), (0, 1, 0), (0, 0, 0), (0, 0, 0)],
        ("plastic-cup", 4.0): [(0, 1, 0)] * 4,
        ("plastic-cup", 0.5): [(1, 0, 0), (1, 0, 0), (0, 0, 0), (0, 0, 0)],
        ("eggshell", 4.0): [(0, 0, 0), (0, 0, 1)],
    })
    rows = T.outcome_table(tr, objects=["plastic-cup", "eggshell"])
    assert [(r["object"], r["target_n"]) for r in rows] == [
        ("plastic-cup", 4.0), ("plastic-cup", 1.0), ("plastic-cup", 0.5), ("eggshell", 4.0)]
    r1 = rows[1]
    assert r1["trials"] == 4 and r1["dropped_pct"] == 0 and r1["deformed_pct"] == 25.0 and r1["success_pct"] == 75.0
    assert rows[2]["dropped_pct"] == 50.0
    assert rows[3]["broken_pct"] == 50.0 and rows[3]["deformed_pct"] == 0
    assert set(rows[0]) >= {"object", "target_n", "trials", "dropped_pct", "deformed_pct", "broken_pct"}


def test_outcome_table_filters_controller():
    tr = trials_from({("paper-cup", 2.0): [(0, 0, 0)]}) + trials_from({("paper-cup", 2.0): [(1, 0, 0)]}, "duty-matched")
    assert T.outcome_table(tr)[0]["dropped_pct"] == 0
    assert T.outcome_table(tr, controller="duty-matched")[0]["dropped_pct"] == 100


def test_best_setpoint_no_drops_least_damage_tie_lower():
    rows = [
        {"object": "a", "target_n": 3.0, "dropped_pct": 0, "deformed_pct": 50, "broken_pct": 0},
        {"object": "a", "target_n": 2.0, "dropped_pct": 0, "deformed_pct": 10, "broken_pct": 0},
        {"object": "a", "target_n": 1.5, "dropped_pct": 0, "deformed_pct": 10, "broken_pct": 0},
        {"object": "a", "target_n": 1.0, "dropped_pct": 30, "deformed_pct": 0, "broken_pct": 0},
        {"object": "b", "target_n": 1.0, "dropped_pct": 20, "deformed_pct": 0, "broken_pct": 0},
        {"object": "egg", "target_n": 4.0, "dropped_pct": 0, "deformed_pct": 0, "broken_pct": 20},
        {"object": "egg", "target_n": 3.0, "dropped_pct": 0, "deformed_pct": 0, "broken_pct": 0},
        {"object": "egg", "target_n": 2.0, "dropped_pct": 0, "deformed_pct": 0, "broken_pct": 0},
    ]
    best = T.best_setpoints(rows)
    assert best == {"a": 1.5, "b": None, "egg": 2.0}


def test_best_on_paper_table_matches_paper():
    tr = []
    for obj, tab in T.PAPER_TABLE_I.items():
        for f, (d, g) in tab.items():
            for k in range(10):
                tr.append(T.Trial(obj, f, k, k, dropped=k < d / 10, deformed=k >= 10 - g / 10))
    rows = T.outcome_table(tr)
    assert T.best_setpoints(rows) == T.PAPER_BEST
    tr_ = T.trends(rows)
    assert all(v["drops_fall"] and v["damage_rises"] for v in tr_.values())


def test_mean_duties_and_fixed_choice():
    tr = trials_from({("plastic-cup", 2.0): [(0, 0, 0)] * 2, ("paper-cup", 2.0): [(0, 0, 0)],
                      ("paper-cup", 1.0): [(1, 0, 0)]})
    tr[0].duty_pct = [44.0, 45.0, 56.0]
    tr[1].duty_pct = [40.0, 41.0, 52.0]
    tr[2].duty_pct = [42.0, 43.0, 54.0]
    md = T.mean_duties(tr)
    assert list(md) == [2.0, 1.0]
    assert md[2.0] == [42.0, 43.0, 54.0]
    d, how = T.fixed_duty_choice(md, 2.0)
    assert d == [42.0, 43.0, 54.0] and "2 N" in how
    d, how = T.fixed_duty_choice(md, 1.6)  # nearest set-point
    assert d == [42.0, 43.0, 54.0]
    d, how = T.fixed_duty_choice(md, 2.0, override_pct=47.0)
    assert d == [47.0] * 3 and "--baseline-duty" in how
    # unreached trials do not count
    tr[0].reached = False
    assert T.mean_duties(tr)[2.0][0] == 41.0
    with pytest.raises(ValueError):
        T.fixed_duty_choice({}, 2.0)


def test_table_i_markdown_layout_and_bold():
    tr = trials_from({
        ("plastic-cup", 2.0): [(0, 1, 0), (0, 1, 0)],
        ("plastic-cup", 1.0): [(0, 0, 0), (0, 0, 0)],
        ("eggshell", 2.0): [(0, 0, 0), (0, 0, 0)],
        ("eggshell", 1.0): [(1, 0, 0), (0, 0, 0)],
    })
    rows = T.outcome_table(tr)
    md = T.table_i_markdown(rows, T.best_setpoints(rows))
    lines = md.splitlines()
    assert lines[0].startswith("| Target contact force of the opposable finger (N) | Empty plastic cup: dropped | "
                               "Empty plastic cup: deformed | Empty eggshell: dropped | Empty eggshell: broken |")
    assert lines[2].startswith("| 2 |") and lines[3].startswith("| 1 |")  # high to low, like the paper
    assert lines[3] == "| 1 | **0 %** [0-66] | **0 %** [0-66] | 50 % [10-90] | 0 % [0-66] |"  # Wilson, n = 2: 1 of 2 is [9.5, 90.5]
    assert lines[2] == "| 2 | 0 % [0-66] | 100 % [34-100] | **0 %** [0-66] | **0 %** [0-66] |"
    paper = T.paper_table_markdown()
    assert "| 1 | **0 %** | **10 %** | 80 % | 0 % |" in paper
    assert "| 2 | 0 % | 90 % | **0 %** | **20 %** |" in paper


def test_baseline_and_comparison():
    fc = T.outcome_table(trials_from({("plastic-cup", 1.0): [(0, 0, 0)] * 4, ("plastic-cup", 2.0): [(0, 1, 0)] * 4,
                                      ("paper-cup", 2.0): [(0, 0, 0)] * 4, ("paper-cup", 1.0): [(1, 0, 0)] * 4}))
    best = T.best_setpoints(fc)
    assert best == {"plastic-cup": 1.0, "paper-cup": 2.0}
    matched = T.outcome_table(trials_from({("plastic-cup", 1.0): [(0, 0, 0), (1, 0, 0)],
                                           ("paper-cup", 2.0): [(0, 1, 0), (0, 0, 0)]}, "duty-matched"),
                              controller="duty-matched")
    fixed = T.outcome_table(trials_from({("plastic-cup", 2.0): [(0, 1, 0)] * 2,
                                         ("paper-cup", 2.0): [(0, 0, 0)] * 2}, "duty-fixed"),
                            controller="duty-fixed")
    cmp = T.comparison(fc, best, matched, fixed)
    assert cmp["force_mean_success_pct"] == 100.0
    assert cmp["fixed_mean_success_pct"] == 50.0
    assert cmp["force_beats_fixed"] is True
    assert cmp["objects"]["plastic-cup"]["matched_same_setpoint_success_pct"] == 50.0
    s = T.comparison_sentence(cmp, "mean final duty of the 2 N set-point", [45, 46, 55])
    assert "beats" in s and "100 %" in s and "50 %" in s
    md = T.baseline_markdown(matched, fixed, {1.0: [40, 41, 50], 2.0: [45, 46, 55]}, [45, 46, 55])
    assert "1 (40/41/50 %)" in md and "One fixed duty" in md and "| Empty paper cup | 2 | 0 % | 0 % | 100 % |" in md


def test_trial_csv_row_matches_header():
    t = T.Trial("paper-cup", 2.0, 0, 7, dropped=True, duty_pct=[1.0, 2.0, 3.0])
    row = t.csv_row()
    assert len(row) == len(T.Trial.CSV_HEADER)
    assert row[T.Trial.CSV_HEADER.index("dropped")] == 1
    assert row[T.Trial.CSV_HEADER.index("force1_n")] == ""  # nan -> empty


# ------------------------------------------------------------------ hardness on synthetic curves


def synthetic_press(kind: str, seed: int = 0, noise_deg=0.3, noise_n=0.05):
    rng = np.random.default_rng(seed)
    bend_free = np.linspace(0, 60, 400)  # free-space bend during the ramp
    contact_bend = 30.0
    if kind == "free":
        bend, force = bend_free, np.zeros_like(bend_free)
    elif kind == "rigid":
        bend = np.minimum(bend_free, contact_bend + 0.02 * np.maximum(bend_free - contact_bend, 0))
        force = 0.12 * np.maximum(bend_free - contact_bend, 0)  # pressure keeps rising, bend does not
    else:  # soft: the finger keeps bending into the object
        bend = np.where(bend_free < contact_bend, bend_free, contact_bend + 0.7 * (bend_free - contact_bend))
        force = 0.06 * np.maximum(bend - contact_bend, 0)
    bend = bend + rng.normal(0, noise_deg, bend.shape)
    force = np.maximum(force + rng.normal(0, noise_n, force.shape), 0)
    return bend, force, force > 0.15


@pytest.mark.parametrize("seed", range(10))
def test_classify_synthetic(seed):
    b, f, c = synthetic_press("rigid", seed)
    fit = T.hardness_fit(b, f, c)
    assert T.classify_hardness(fit) == "rigid", fit
    assert fit["bend_change_deg"] < 3.0
    b, f, c = synthetic_press("soft", seed)
    fit = T.hardness_fit(b, f, c)
    assert T.classify_hardness(fit) == "soft", fit
    assert 0.03 < fit["slope_n_per_deg"] < 0.2
    b, f, c = synthetic_press("free", seed)
    assert T.classify_hardness(T.hardness_fit(b, f, c)) == "unknown"


def test_contact_onset_needs_a_held_contact():
    f = [0, 0.2, 0, 0, 0.3, 0.4, 0.5, 0.6]
    assert T.contact_onset(f, hold=3) == 4
    assert T.contact_onset(f, contact=[False] * 8) is None


def test_bend_at_duty_interpolates():
    d = np.linspace(0, 80, 81)
    b = 0.9 * d
    assert math.isclose(T.bend_at_duty(d, b, 40.0), 36.0, rel_tol=1e-9)
    assert math.isnan(T.bend_at_duty([1.0], [2.0], 40))


def test_every_table_percentage_has_its_wilson_interval_and_the_paper_is_placed_against_it():
    from softhand.metrics import wilson_ci95_pct
    tr = trials_from({("plastic-cup", 1.0): [(0, 1, 0)] + [(0, 0, 0)] * 9,
                      ("paper-cup", 2.0): [(0, 1, 0)] * 9 + [(1, 0, 0)]})
    rows = T.outcome_table(tr)
    for r in rows:
        for k in ("dropped", "deformed", "broken", "success", "reached"):
            ci = r[f"{k}_ci95"]
            assert len(ci) == 2 and ci[0] <= r[f"{k}_pct"] <= ci[1]
    pc = next(r for r in rows if r["object"] == "plastic-cup")
    assert pc["deformed_ci95"] == wilson_ci95_pct(1, 10) == [1.8, 40.4]
    assert pc["dropped_ci95"] == [0.0, 27.8]
    v = T.paper_versus_ci(rows)
    cells = {(c["object"], c["what"]): c["paper_is"] for c in v["cells"]}
    # paper: plastic 1 N 0 % dropped, 10 % deformed (both inside); paper cup 2 N: 0 % dropped is below the
    # project's 10 % [1.8-40.4] and 20 % deformed below its 90 % [59.6-98.2]
    assert cells == {("plastic-cup", "dropped"): "within", ("plastic-cup", "deformed"): "within",
                     ("paper-cup", "dropped"): "below", ("paper-cup", "deformed"): "below"}
    assert v["within"] == 2 and v["of"] == 4
    md = T.table_i_markdown(rows)
    assert "10 % [2-40]" in md


# ------------------------------------------------------------------ the adaptive policy's rows (issue 19)


def _tr(obj, f, k, controller="force", **kw):
    kw.setdefault("lifted", True)
    return T.Trial(obj, f, k, 100 + k, controller=controller, **kw)


def test_adaptive_rows_one_per_object_with_intervals_and_final_force():
    ts = [_tr("plastic-cup", 0.6 + 0.1 * k, k, "adaptive", deformed=(k == 0)) for k in range(4)]
    ts += [_tr("eggshell", 1.0, k, "adaptive") for k in range(2)] + [_tr("plastic-cup", 2.0, 0)]
    rows = AT.adaptive_rows(ts, ["plastic-cup", "eggshell", "paper-cup"])
    assert [r["object"] for r in rows] == ["plastic-cup", "eggshell"]
    r = rows[0]
    assert {"object", "trials", "dropped_pct", "deformed_pct", "broken_pct", "success_pct", "success_ci95",
            "final_force_n_mean"} <= set(r)
    assert r["trials"] == 4 and r["success_pct"] == 75.0 and r["deformed_pct"] == 25.0
    assert r["final_force_n_mean"] == pytest.approx(0.75)
    lo, hi = r["success_ci95"]
    assert lo < 75.0 < hi
    assert r["not_lifted"] == 0 and r["lifted_success_pct"] == 75.0
    vented = AT.adaptive_rows([_tr("eggshell", 0.3, 0, "adaptive", lifted=False), _tr("eggshell", 0.3, 1, "adaptive")])
    assert vented[0]["not_lifted"] == 1 and vented[0]["success_pct"] == 100.0  # the fixed set-points' rule ...
    assert vented[0]["lifted_success_pct"] == 100.0 and vented[0]["lifted_success_ci95"][1] == 100.0  # ... of 1
    assert "| 1 |" in AT.adaptive_markdown(vented)


def test_versus_word_from_the_intervals():
    assert AT.versus_word((20, 20), (2, 10)) == "higher"
    assert AT.versus_word((2, 10), (20, 20)) == "lower"
    assert AT.versus_word((19, 20), (9, 10)) == "indistinguishable"
    assert AT.versus_word((1, 0), (1, 1)) == "not comparable"


def test_best_single_setpoint_maximises_the_worst_object():
    rows = [{"object": "a", "target_n": 2.0, "success_pct": 100.0}, {"object": "b", "target_n": 2.0, "success_pct": 10.0},
            {"object": "a", "target_n": 1.0, "success_pct": 60.0}, {"object": "b", "target_n": 1.0, "success_pct": 60.0},
            {"object": "a", "target_n": 0.5, "success_pct": 60.0}, {"object": "b", "target_n": 0.5, "success_pct": 60.0}]
    assert AT.best_single_setpoint(rows, ["a", "b"]) == 0.5  # 1.0 and 0.5 tie on the worst and the mean: lower
    rows[2]["success_pct"] = 70.0
    assert AT.best_single_setpoint(rows, ["a", "b"]) == 1.0  # the same worst object, a better mean
    assert AT.best_single_setpoint(rows, ["a"]) == 2.0  # one object: its best
    assert AT.best_single_setpoint(rows, ["a", "c"]) is None


def test_adaptive_versus_compares_with_the_papers_best_and_the_best_single_setpoint():
    fixed = [_tr("plastic-cup", f, k, deformed=(f == 2.0)) for f in (2.0, 1.0) for k in range(10)]
    fixed += [_tr("paper-cup", f, k, dropped=(f == 1.0)) for f in (2.0, 1.0) for k in range(10)]
    ad = [_tr(o, 1.2, k, "adaptive") for o in ("plastic-cup", "paper-cup") for k in range(20)]
    v = AT.adaptive_versus(AT.adaptive_rows(ad), T.outcome_table(fixed))
    assert v["best_single_setpoint_n"] in (1.0, 2.0)
    pc = v["objects"]["plastic-cup"]
    assert pc["paper_best_setpoint"]["target_n"] == 1.0 and pc["paper_best_setpoint"]["success_pct"] == 100.0
    assert pc["paper_best_setpoint"]["word"] == "indistinguishable"
    assert pc["paper_reported"]["success_pct"] == 90.0  # Table I at 1 N: 0 % dropped, 10 % deformed
    pp = v["objects"]["paper-cup"]
    assert pp["paper_best_setpoint"]["target_n"] == 2.0
    bs = pp["best_single_setpoint"]
    assert bs["success_pct"] in (0.0, 100.0)
    assert bs["word"] == ("higher" if bs["success_pct"] == 0.0 else "indistinguishable")
    md = AT.adaptive_versus_markdown(v)
    assert "adaptive **" in md and "Empty paper cup" in md
