"""Model families beyond the paper (softhand.force_models): fits, evaluation, choice, gates.

Pure functions on seeded synthetic data; each test states the physics it stands for. The
synthetic laws here are test fixtures, not the simulator's: nothing is read from the sim.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from softhand import force_models as FM
from softhand.contract import CalibrationModel, ContractError
from softhand.fitting import fit_internal_force, model_from_dict, predict

BETA = 0.8


def ramps(n_ramps=12, pts=120, top=100.0):
    """Bend going up then down, n_ramps times (a calibration run)."""
    up = np.linspace(0.0, top, pts)
    return np.concatenate([np.concatenate([up, up[::-1]]) for _ in range(n_ramps)])


def test_paper_family_is_the_papers_fit_and_prediction():
    rng = np.random.default_rng(1)
    b = ramps()
    f = 2e-5 * b ** 2 + rng.normal(0, 0.01, b.size)
    ff = FM.fit_family("paper", b, f, 6)
    ref = fit_internal_force(b, f, 6)
    assert ff.degree == ref.degree and ff.coeffs == ref.coeffs and ff.bic == ref.bic
    m = ff.to_model(1, "t")
    ev = FM.ModelEvaluator(m)
    for x, fm in ((10.0, 0.5), (55.0, 1.0), (140.0, 0.2)):
        fi, raw = ev(fm, x)
        assert fi == pytest.approx(predict(m, x), abs=1e-12) and raw == pytest.approx(fm - predict(m, x), abs=1e-12)


def test_branch_tracker_is_a_play():
    tr = FM.BranchTracker(1.0)
    seq = [0, 5, 10, 9.5, 9.1, 8.9, 8.0, 8.5, 8.9, 9.1, 12]
    got = [tr.update(x) for x in seq]
    # loading up to 10; inside the 1 deg play stays loading; 8.9 < 10 - 1 -> unloading; back up by > 1 -> loading
    assert got == [False, False, False, False, False, True, True, True, True, False, False]
    assert FM.branch_labels(seq, 1.0).tolist() == got


def test_branches_family_fits_a_hysteretic_sensor_and_wins_on_held_out_error():
    """Bend-sensor play: on the way down the internal force reads higher at the same bend."""
    rng = np.random.default_rng(2)
    b = ramps()
    unl = FM.branch_labels(b, 1.0)
    f = 3e-5 * b ** 2 + np.where(unl, 0.08, 0.0) * (b / 100.0) + rng.normal(0, 0.005, b.size)
    cands = {fam: FM.fit_family(fam, b, f, 5, BETA) for fam in ("paper", "branches")}
    for fam, ff in cands.items():
        ff.held_out_rms_n = FM.free_space_held_out(fam, b, f, 5, BETA)
    assert cands["branches"].held_out_rms_n < 0.5 * cands["paper"].held_out_rms_n
    assert FM.choose(cands) == "branches"
    assert FM.choose(cands, "paper") == "paper"
    m = cands["branches"].to_model(2, "t")
    assert m.family == "branches" and len(m.coeffs_unloading) == m.degree + 1


def test_conductance_family_subtracts_parallel_contacts():
    """Two contacts on one strip add conductances ~ F^beta: the paper's subtraction over-reads."""
    rng = np.random.default_rng(3)
    b = ramps()
    fi_true = 0.6 * (b / 100.0) ** 1.7
    f_free = fi_true + rng.normal(0, 0.003, b.size)
    cond = FM.fit_family("conductance", b, f_free, 6, BETA)
    paper = FM.fit_family("paper", b, f_free, 6, BETA)
    assert cond.fsr_exponent == BETA
    bend, f_c = 90.0, 2.0
    fi = 0.6 * 0.9 ** 1.7
    f_m = (f_c ** BETA + fi ** BETA) ** (1 / BETA)  # what the strip reads with both contacts
    _, raw_c = FM.ModelEvaluator(cond.to_model(1))(f_m, bend)
    _, raw_p = FM.ModelEvaluator(paper.to_model(1))(f_m, bend)
    assert abs(raw_c - f_c) < 0.02
    assert raw_p - f_c > 0.15  # the paper's estimate: F_m - F_i over-reads by ~0.25 N here


def test_domain_round_trip_is_signed():
    d = np.array([-0.5, 0.0, 0.3, 2.0])
    assert FM.from_domain(FM.to_domain([0.0, 0.3, 2.0], BETA), BETA) == pytest.approx([0.0, 0.3, 2.0])
    assert FM.from_domain(d, BETA)[0] < 0.0


def test_scale_correction_recovers_gain_offset_and_flattened_share():
    """A part 6 % hot, a 0.07 N pre-load and a strip flattened by the load (F_i partly not there)."""
    rng = np.random.default_rng(4)
    ref = np.repeat([0.6, 1.4, 2.4, 3.4] * 3, 50) + rng.normal(0, 0.005, 600)
    fi = np.repeat([0.05, 0.3, 0.6], 200)
    raw = (ref + 0.07) * 1.06 - 0.2 * fi  # what the uncorrected estimate reads
    sf = FM.fit_scale_correction(raw, fi, np.zeros_like(raw), ref)
    assert sf.gain == pytest.approx(1 / 1.06, rel=0.01)
    assert sf.offset_n == pytest.approx(-0.07, abs=0.01)
    assert sf.internal_gain == pytest.approx(0.2 / 1.06, abs=0.02)
    assert sf.rms_after_n < 0.01 < sf.rms_before_n
    with pytest.raises(ValueError, match="usable reference readings"):
        FM.fit_scale_correction(raw[:5], fi[:5], np.zeros(5), ref[:5])


def test_scale_correction_fits_creep_from_load_time():
    rng = np.random.default_rng(5)
    t = np.tile(np.linspace(0.0, 20.0, 200), 3)
    ref = np.repeat([1.0, 2.0, 3.0], 200) + rng.normal(0, 0.003, 600)
    raw = ref * (1 + 0.05 * np.log10(1 + t))
    sf = FM.fit_scale_correction(raw, np.zeros_like(raw), t, ref)
    assert sf.creep_per_decade == pytest.approx(0.05, abs=0.006)


def test_evaluator_applies_the_correction_only_in_contact_and_tracks_load_time():
    b = ramps(4)
    ff = FM.fit_family("paper", b, 1e-3 * b, 3)
    ff.gain, ff.offset_n, ff.creep_per_decade = 0.9, -0.05, 0.1
    ev = FM.ModelEvaluator(ff.to_model(1), contact_on_n=0.15)
    fi, raw = ev(0.0, 50.0, 0.01)
    assert raw == pytest.approx(-predict(ff, 50.0), abs=1e-9) and raw < 0  # free space: no correction
    _fi, raw = ev(2.0, 50.0, 0.01)  # first contact frame: load time 0.01 s
    expect = (0.9 * (2.0 - predict(ff, 50.0)) - 0.05) / (1 + 0.1 * math.log10(1.01))
    assert raw == pytest.approx(expect, rel=1e-9)
    for _ in range(99):
        _fi, raw = ev(2.0, 50.0, 0.1)
    assert ev.load_s == pytest.approx(9.91)
    ev(0.0, 50.0, 0.01)
    assert ev.load_s == 0.0
    # a barely positive estimate that the pre-load offset takes below 0 stays at 0 (no phantom pull)
    assert ev(predict(ff, 50.0) + 0.01, 50.0, 0.01)[1] == 0.0


def test_scale_correction_fits_the_unloading_over_reading():
    """A strip that over-reads by 10 % once the load has fallen (its unloading branch)."""
    rng = np.random.default_rng(6)
    f_true = np.concatenate([np.linspace(0.5, 3.5, 300), np.linspace(3.5, 1.0, 300)])
    u_true = FM.hysteresis_series(f_true, 0.2)
    raw = f_true * (1 + 0.1 * u_true) + rng.normal(0, 0.003, f_true.size)
    hyst = {sp: FM.hysteresis_series(raw, sp) for sp in FM.HYST_SPANS}
    sf = FM.fit_scale_correction(raw, np.zeros_like(raw), np.zeros_like(raw), f_true, hyst_u=hyst)
    assert sf.fsr_hyst == pytest.approx(0.1, abs=0.021) and sf.fsr_hyst_span in (0.1, 0.2)  # a long fall: both saturate
    assert sf.rms_after_n < 0.02 < sf.rms_before_n
    play = FM.LogPlay(0.2)
    assert [round(play.update(f), 3) for f in (1.0, 2.0, 1.8, 1.0, 0.01)] == [0.0, 0.0, 0.527, 1.0, 0.0]


def test_load_time_restarts_with_each_contact():
    t = np.arange(6) * 0.5
    assert FM.load_time(t, [0, 1, 1, 0, 1, 1], 0.15).tolist() == [0, 0, 0.5, 0, 0, 0.5]


# ------------------------------------------------------------------ gates (issue 15.3)


def good_model(**over):
    b = ramps(4)
    m = FM.fit_family("paper", b, 0.004 * b + 2e-5 * b ** 2, 4).to_model(1, "t")
    d = m.to_dict()
    d.update(over)
    return CalibrationModel.from_dict(d)


GATES = FM.Gates(r2_min=0.5, min_samples=50, residual_max_n=0.3, internal_min_n=-0.3, internal_max_n=10.0)


def test_a_good_model_passes_every_gate():
    assert FM.check_gates(good_model(), GATES) == []


@pytest.mark.parametrize("over, gate", [
    ({"r2": -1e9}, "r2:"),
    ({"n": 10}, "samples:"),
    ({"residual_std_n": 0.5}, "residual:"),
    ({"degree": 0, "coeffs": [1e9], "bic": [0.0]}, "internal-force:"),  # the degree 0, coeff 1e9
    ({"degree": 1, "coeffs": [-2.0, 0.1], "bic": [0.0, 0.0]}, "internal-force:"),  # F_i far below 0: unphysical
    ({"gain": 5.0}, "gain:"),
])
def test_each_gate_rejects_its_defect(over, gate):
    m = good_model(**over)
    failed = FM.check_gates(m, GATES)
    assert [g for g in failed if g.startswith(gate)], failed
    with pytest.raises(FM.ModelRejected, match=f"finger1.json: model rejected by quality gate.*{gate}"):
        FM.require_gates(m, GATES, "/x/finger1.json")


def test_gates_check_both_branches_over_the_calibrated_range():
    b = ramps(4)
    ff = FM.fit_family("branches", b, 1e-3 * b, 3, BETA)
    ff.coeffs_unloading = [50.0] + [0.0] * ff.degree  # unloading branch at 50 N
    failed = FM.check_gates(ff.to_model(1), GATES)
    assert any(g.startswith("internal-force:") for g in failed)


# ------------------------------------------------------------------ contract


def test_old_model_files_load_as_paper_and_families_are_checked():
    m = good_model()
    d = m.to_dict()
    for k in ("family", "coeffs_unloading", "branch_deadband_deg", "fsr_exponent", "gain", "offset_n",
              "internal_gain", "creep_per_decade", "fsr_hyst", "fsr_hyst_span", "held_out_rms_n", "scale_n"):
        d.pop(k)
    old = model_from_dict({"format": 1, **d})
    assert old.family is None and old.family_name == "paper" and old.gain is None and old.coeffs_unloading is None
    assert FM.ModelEvaluator(old)(1.0, 40.0) == FM.ModelEvaluator(m)(1.0, 40.0)
    with pytest.raises(ContractError, match="coeffs_unloading"):
        CalibrationModel.from_dict({**m.to_dict(), "family": "branches"})
    with pytest.raises(ContractError, match="fsr_exponent"):
        CalibrationModel.from_dict({**m.to_dict(), "fsr_exponent": 0.8})
    with pytest.raises(ContractError):
        CalibrationModel.from_dict({**m.to_dict(), "family": "cubic-spline"})


# ------------------------------------------------------------------ pressure as a second regressor (decision 0026)


def pressure_model(k=0.07):
    """A paper-family model with P_free(bend) = 40 (1 - exp(-bend / 60)) kPa fitted on its basis, gain k."""
    b = ramps(4)
    ff = FM.fit_family("paper", b, 1e-3 * b, 3)
    p_free = 40.0 * (1.0 - np.exp(-b / 60.0))
    pf = FM.fit_pressure_free(b, p_free, ff.x_offset_deg, ff.x_scale_deg, 6)
    ff.pressure_coeffs, ff.pressure_gain_n_per_kpa, ff.scale_n = pf.coeffs, k, 100
    return ff, pf


def test_pressure_free_fit_recovers_the_free_space_pressure_on_the_models_basis():
    rng = np.random.default_rng(11)
    b = ramps(6)
    truth = 40.0 * (1.0 - np.exp(-b / 60.0))
    ff = FM.fit_family("paper", b, 1e-3 * b, 3)
    pf = FM.fit_pressure_free(b, truth + rng.normal(0, 0.3, b.size), ff.x_offset_deg, ff.x_scale_deg, 6)
    assert 2 <= pf.degree <= 6 and pf.residual_std_kpa == pytest.approx(0.3, rel=0.1)
    ff.pressure_coeffs, ff.pressure_gain_n_per_kpa = pf.coeffs, 0.0
    got = FM.pressure_free_series(ff.to_model(1, "t"), [0.0, 30.0, 90.0, 200.0])
    want = 40.0 * (1.0 - np.exp(-np.array([0.0, 30.0, 90.0, 100.0]) / 60.0))  # 200 deg: clamped to the range
    assert got == pytest.approx(want, abs=0.15)
    with pytest.raises(ValueError, match="free-space samples"):
        FM.fit_pressure_free(b[:5], truth[:5], ff.x_offset_deg, ff.x_scale_deg, 6)


def test_scale_correction_weighs_in_the_pressure_where_the_strip_errs():
    """Each held force, the strip reads 10 % high or low at random (part-to-part branch, unknown to it);
    the pressure above P_free tells the force with 0.2 kPa of noise at 0.07 N/kPa."""
    rng = np.random.default_rng(12)
    ref = np.repeat(np.tile([0.6, 1.4, 2.4, 3.4], 6), 40) + rng.normal(0, 0.003, 960)
    raw = ref * (1.0 + 0.1 * np.repeat(rng.choice([-1.0, 1.0], 24), 40))
    q = ref / 0.07 + rng.normal(0, 0.2, ref.size)
    zeros = np.zeros_like(ref)
    without = FM.fit_scale_correction(raw, zeros, zeros, ref)
    with_p = FM.fit_scale_correction(raw, zeros, zeros, ref, pressure_q_kpa=q)
    assert without.pressure_gain_n_per_kpa == 0.0
    assert with_p.gain + with_p.pressure_gain_n_per_kpa / 0.07 == pytest.approx(1.0, abs=0.02)
    assert with_p.pressure_gain_n_per_kpa > 0.04  # the pressure carries most of the weight
    assert with_p.rms_after_n < 0.3 * without.rms_after_n
    with pytest.raises(ValueError, match="usable reference"):  # a NaN pressure leaves that reading out
        FM.fit_scale_correction(raw[:30], zeros[:30], zeros[:30], ref[:30], pressure_q_kpa=np.full(30, np.nan))


def test_evaluator_adds_the_pressure_term_in_contact_only_and_not_without_a_pressure():
    ff, _pf = pressure_model(0.07)
    m = ff.to_model(1, "t")
    assert FM.model_name(m) == "paper+pressure"
    ev = FM.ModelEvaluator(m)
    p_free = ev.pressure_free(50.0)
    assert p_free == pytest.approx(40.0 * (1.0 - math.exp(-50.0 / 60.0)), abs=0.1)
    _fi, raw_free = ev(0.0, 50.0, 0.01, 55.0)
    assert raw_free == pytest.approx(-predict(ff, 50.0), abs=1e-9)  # free space: no correction at all
    _fi, raw = ev(2.0, 50.0, 0.01, p_free + 20.0)
    assert raw == pytest.approx(2.0 - predict(ff, 50.0) + 0.07 * 20.0, rel=1e-9)
    _fi, raw_nan = ev(2.0, 50.0, 0.01, math.nan)
    assert raw_nan == pytest.approx(2.0 - predict(ff, 50.0), rel=1e-9)  # no pressure: the strip alone


def test_pressure_fields_go_together_and_survive_the_file(tmp_path):
    from softhand.fitting import load_model, save_model

    ff, _pf = pressure_model(0.05)
    m = ff.to_model(2, "t")
    save_model(m, tmp_path / "finger2.json")
    back = load_model(tmp_path / "finger2.json", 2)
    assert back.pressure_coeffs == pytest.approx(m.pressure_coeffs) and back.pressure_gain_n_per_kpa == 0.05
    d = m.to_dict()
    d["pressure_gain_n_per_kpa"] = None
    with pytest.raises(ContractError, match="both or neither"):
        CalibrationModel.from_dict(d)
    assert FM.model_name(good_model()) == "paper" and not FM.check_gates(m, GATES)


def test_estimator_feeds_the_filtered_frame_pressure_to_a_pressure_model():
    from softhand.config import load_hand
    from softhand.contract import SensorFrame
    from softhand.estimator import Estimator

    cfg = load_hand()
    ff, _pf = pressure_model(0.07)
    est = Estimator(cfg, fingers=(1,))
    est.set_model(1, ff.to_model(1, "t"), now=True)
    ch = est.channels[1]
    states, seen = [], []
    for k, kpa in enumerate((30.0, 30.0, 50.0, 50.0, 50.0)):
        fr = SensorFrame(seq=k + 1, t_ns=k * 16_666_667, board_us=k * 16_667, flex_adc=[600, 600, 600],
                         fsr_adc=[700, 0, 0], pressure_adc=[0, 0, 0], pressure_kpa=[kpa, 0.0, 0.0])
        states.append(est.step(fr)[0])
        seen.append(ch.pressure_kpa)
    assert seen == pytest.approx([30.0, 30.0, 40.0, 50.0, 50.0])  # the same 2-sample filter as F_m and bend
    bend, f_m = states[-1].bend_deg, states[-1].force_measured_n
    expect = f_m - predict(ff, bend) + 0.07 * (50.0 - ch.predictor.pressure_free(bend))
    assert states[-1].force_contact_raw_n == pytest.approx(expect, rel=1e-9)
    fr = SensorFrame(seq=9, t_ns=9 * 16_666_667, board_us=9 * 16_667, flex_adc=[600, 600, 600],
                     fsr_adc=[700, 0, 0], pressure_adc=[0, 0, 0], pressure_kpa=[float("nan"), 0.0, 0.0])
    est.step(fr)  # a NaN pressure is skipped: the filtered pressure stays
    assert ch.pressure_kpa == pytest.approx(50.0)


# ------------------------------------------------------------------ error statistics


def test_error_stats_rms_max_and_block_bootstrap_intervals():
    rng = np.random.default_rng(13)
    e = rng.normal(0.0, 0.05, 900)
    s = FM.error_stats(e, block=30, n_boot=500, seed=3)
    assert s["n"] == 900 and s["rms_n"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))))
    assert s["max_n"] == float(np.max(np.abs(e)))
    lo, hi = s["rms_ci95_n"]
    assert lo < s["rms_n"] < hi and hi - lo < 0.01  # sd of the RMS ~ 0.05 / sqrt(2 * 900)
    assert s["max_ci95_n"][1] <= s["max_n"]
    assert FM.error_stats(e, block=30, n_boot=500, seed=3) == s  # seeded
    assert FM.error_stats([np.nan])["n"] == 0


def test_noise_floor_formulas_agree_with_a_seeded_monte_carlo():
    rng = np.random.default_rng(14)
    sigma, n = 0.02, 400
    maxima = np.max(np.abs(rng.normal(0.0, sigma, (4000, n))), axis=1)
    assert FM.median_max_abs(sigma, n) == pytest.approx(float(np.median(maxima)), rel=0.02)
    assert FM.prob_max_below(0.06, sigma, n) == pytest.approx(float(np.mean(maxima <= 0.06)), abs=0.03)
    assert FM.prob_max_below(0.06, 0.0, n) == 1.0


def test_effective_n_of_white_and_correlated_errors():
    rng = np.random.default_rng(15)
    white = rng.normal(0, 1, 20000)
    assert FM.effective_n(white) == pytest.approx(20000, rel=0.1)
    ar = np.zeros(20000)
    for k in range(1, ar.size):
        ar[k] = 0.8 * ar[k - 1] + white[k]
    assert FM.effective_n(ar) == pytest.approx(20000 * 0.2 / 1.8, rel=0.3)


def test_pressure_free_fit_finds_the_line_to_chamber_lag():
    """The board reads the line pressure; the chamber behind its restriction lags it by 0.15 s, and the
    bend follows the chamber: with the sample times the fit lags the line by the tau that fits best."""
    t = np.arange(0.0, 24.0, 1 / 60)
    line = 60.0 * np.clip(np.mod(t, 2.0), 0.0, 1.0) * (np.mod(t, 2.0) < 1.0)  # 1 s ramps, then vented
    chamber = FM.lag_series(line, t, 0.15)
    bend = 120.0 * (1.0 - np.exp(-chamber / 65.0))
    ff = FM.fit_family("paper", bend, 1e-3 * bend, 3)
    plain = FM.fit_pressure_free(bend, line, ff.x_offset_deg, ff.x_scale_deg, 6)
    lagged = FM.fit_pressure_free(bend, line, ff.x_offset_deg, ff.x_scale_deg, 6, t_s=t)
    assert lagged.tau_s == 0.15 and lagged.residual_std_kpa < 0.05 * plain.residual_std_kpa
    ff.pressure_coeffs, ff.pressure_gain_n_per_kpa, ff.pressure_tau_s = lagged.coeffs, 0.07, lagged.tau_s
    ev = FM.ModelEvaluator(ff.to_model(1, "t"))
    for p in line[:90]:  # the evaluator's lag is the fit's, frame by frame
        ev(0.0, 10.0, 1 / 60, float(p))
    assert ev.p_lag == pytest.approx(chamber[89], rel=1e-9)


def test_paired_difference_sees_a_small_gain_that_separate_intervals_miss():
    """Two models on the same readings share each reading's difficulty: b errs like a plus 10 % more."""
    rng = np.random.default_rng(16)
    hard = np.repeat(rng.normal(0.0, 0.08, 30), 30)  # per-hold biases dominate both
    a = hard + rng.normal(0.0, 0.01, hard.size)
    b = 1.1 * a
    d = FM.paired_difference(a, b, n_boot=500, seed=2)
    assert d["rms_diff_n"] == pytest.approx(-0.1 / 1.1 * np.sqrt(np.mean(b ** 2)), rel=1e-9)
    assert d["rms_word"] == "lower" and d["rms_diff_ci95_n"][1] < 0.0
    sa, sb = FM.error_stats(a, n_boot=500, seed=2), FM.error_stats(b, n_boot=500, seed=2)
    assert sa["rms_ci95_n"][1] > sb["rms_ci95_n"][0]  # separately, the intervals overlap
    same = FM.paired_difference(a, a, n_boot=200, seed=2)
    assert same["rms_word"] == "indistinguishable" == same["max_word"]
    with pytest.raises(ValueError, match="same readings"):
        FM.paired_difference(a, b[:-1])
