"""softhand.policy: the adaptive grasp's state machine on a fake clock and fake fingers."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from softhand.policy import (
    AdaptiveGrasp,
    FingerObs,
    PolicyParams,
    contact_error_n,
    deflection_slope_mm_per_deg,
    run_adaptive,
)
from softhand.slip import Stiffness


class FakeHand:
    """Three fingers that reach any force target at once; bend = contact bend + force x compliance."""

    def __init__(self, compliance_deg_per_n: float, bend_contact_deg: float = 55.0):
        self.c = compliance_deg_per_n
        self.b0 = bend_contact_deg
        self.targets = {1: 0.0, 2: 0.0, 3: 0.0}
        self.slips = {1: 0, 2: 0, 3: 0}
        self.sent = []
        self.t = 0.0
        self.ramp = {1: 0.0, 2: 0.0, 3: 0.0}

    def command(self, targets, mode):
        self.sent.append((round(self.t, 3), mode, dict(targets)))
        self.targets.update(targets)

    def observe(self):
        out = {}
        for i in (1, 2, 3):
            # the force rises towards the target at 1 N/s (a ramp: the probe gets samples)
            r = self.ramp[i]
            r = min(self.targets[i], r + 1.0 / 60.0) if r < self.targets[i] else self.targets[i]
            self.ramp[i] = r
            out[i] = FingerObs(r, self.b0 + self.c * r, r > 0.15, "force" if r > 0.15 else "approach",
                               self.slips[i])
        return out

    def clock(self):
        return self.t

    def sleep(self, s):
        self.t += s


def ready(p, hand, timeout_s=30.0):
    return run_adaptive(p, hand.observe, hand.command, until=lambda d: d.ready, clock=hand.clock,
                        sleep=hand.sleep, period_s=1.0 / 60.0, timeout_s=timeout_s)


def test_from_config_uses_limits_and_calibration():
    cfg = SimpleNamespace(estimator=SimpleNamespace(contact_on_n=0.15), limits=SimpleNamespace(max_target_n=5.0))
    p = PolicyParams.from_config(cfg, {1: 0.02, 2: 0.04, 3: None})
    assert p.cap_n == 5.0 and p.touch_n == 0.15
    assert p.floor_n == pytest.approx(2 * (0.15 + 3 * 0.04))
    assert p.step_min_n == pytest.approx(0.08)
    tiny = SimpleNamespace(estimator=SimpleNamespace(contact_on_n=0.15), limits=SimpleNamespace(max_target_n=0.4))
    assert PolicyParams.from_config(tiny).floor_n == 0.4  # never above the hand's limit


def test_soft_object_starts_low_rigid_starts_higher_and_both_bounded():
    soft, rigid = FakeHand(1.5), FakeHand(0.0)
    ps, pr = AdaptiveGrasp(PolicyParams()), AdaptiveGrasp(PolicyParams())
    assert ready(ps, soft).ready and ready(pr, rigid).ready
    assert soft.sent[0][1] == "approach" and soft.sent[0][2][3] == pytest.approx(0.5)
    assert soft.sent[0][2][1] == pytest.approx(0.25)  # fingers 1 and 2 at half
    assert ps.limit_n < pr.limit_n <= PolicyParams().cap_n
    assert ps.start_n <= pr.start_n
    assert ps.start_n >= PolicyParams().floor_n
    assert pr.limit_n == PolicyParams().cap_n  # a rigid object: the hand's limit bounds it
    assert pr.start_n == pytest.approx(0.5 * pr.limit_n)


def test_limit_follows_stiffness_and_indentation():
    p = AdaptiveGrasp(PolicyParams(indent_mm=1.0))
    k = 0.5  # N/deg, exact fit (se 0)
    fits = {i: Stiffness(30, 0.4, 1.0 / k, 0.0, 55.0) for i in (1, 2, 3)}
    mmpd = deflection_slope_mm_per_deg(55.0, 90.0)
    lim3 = 0.15 + k * 1.0 / mmpd
    lim12 = (0.075 + k * 1.0 / mmpd) / 0.5
    assert p.limit_from(fits) == pytest.approx(min(lim3, lim12, 5.0))
    assert AdaptiveGrasp(PolicyParams(indent_mm=2.0)).limit_from(fits) > p.limit_from(fits)
    # an uncertain fit errs soft: a lower limit
    noisy = {i: Stiffness(30, 0.4, 1.0 / k, 1.0, 55.0) for i in (1, 2, 3)}
    assert p.limit_from(noisy) < p.limit_from(fits)
    # nothing measured: the floor, nothing more is risked
    assert p.limit_from({1: None, 2: fits[2], 3: fits[3]}) == PolicyParams().floor_n


def test_slip_raises_in_steps_with_cooldown_and_stops_at_the_limit():
    hand = FakeHand(0.0)
    prm = PolicyParams(cap_n=1.0, raise_cooldown_s=0.5)
    p = AdaptiveGrasp(prm)
    ready(p, hand)
    f0 = p.force_n
    assert f0 == pytest.approx(0.5)
    # a slip event on finger 2
    hand.slips[2] += 1
    d = p.step(hand.t, hand.observe())
    assert d.targets and d.mode == "force" and d.ready
    assert d.targets[3] == pytest.approx(f0 + max(prm.step_min_n, prm.step_frac * f0))
    assert d.targets[1] == pytest.approx(d.targets[3] / 2)
    # another event within the cooldown: no second raise
    hand.slips[2] += 1
    hand.t += 0.1
    assert p.step(hand.t, hand.observe()).targets is None
    # many events later: bounded by the limit (cap 1.0), never above
    for _ in range(20):
        hand.slips[3] += 1
        hand.t += 0.6
        p.step(hand.t, hand.observe())
    assert p.force_n == pytest.approx(1.0)
    assert all(r[2] <= 1.0 + 1e-9 for r in p.raises)
    assert "at the limit" in p.log[-1][2]


def test_no_slip_holds_the_starting_force():
    hand = FakeHand(1.5)
    p = AdaptiveGrasp(PolicyParams())
    ready(p, hand)
    n = len(hand.sent)
    for _ in range(300):
        hand.t += 1.0 / 60.0
        d = p.step(hand.t, hand.observe())
        assert d.ready and d.targets is None
    assert len(hand.sent) == n and p.raises == []


def test_touch_that_never_settles_times_out_to_a_decision():
    class Stuck(FakeHand):
        def observe(self):
            return {i: FingerObs(0.0, 10.0, False, "approach", 0) for i in (1, 2, 3)}

    hand = Stuck(1.0)
    p = AdaptiveGrasp(PolicyParams(phase_timeout_s=1.0))
    d = ready(p, hand, timeout_s=5.0)
    assert d.ready and p.limit_n == PolicyParams().floor_n  # no stiffness: nothing above the floor
    assert "not settled" in p.log[-1][2]


def test_summary_is_plain_data():
    hand = FakeHand(1.5)
    p = AdaptiveGrasp(PolicyParams())
    ready(p, hand)
    s = p.summary()
    import json

    json.dumps(s)
    assert s["final_force_n"] == pytest.approx(p.force_n, abs=1e-4) and math.isfinite(s["limit_n"])
    assert set(s["stiffness"]) == {1, 2, 3}


# ---------------------------------------------------------------- per-finger floors (issue 19: the eggshell drops)


def _cfg(cap=5.0, beta=0.8):
    fsr = SimpleNamespace(exponent=beta)
    return SimpleNamespace(estimator=SimpleNamespace(contact_on_n=0.15), limits=SimpleNamespace(max_target_n=cap),
                           finger=lambda i: SimpleNamespace(fsr=fsr))


def _model(fi_n=0.0, family=None, held_out=0.004, scale_n=0, beta=1.0):
    """A model file's fields: F_i rising linearly from 0 to fi_n over 0-60 deg (as F^beta for conductance)."""
    top = fi_n ** beta
    return SimpleNamespace(residual_std_n=0.006, held_out_rms_n=held_out, scale_n=scale_n, family=family,
                           fsr_exponent=None if beta == 1.0 else beta, coeffs=[0.5 * top, 0.5 * top],
                           coeffs_unloading=None, x_offset_deg=30.0, x_scale_deg=30.0, bend_min_deg=0.0,
                           bend_max_deg=60.0)


def test_contact_error_is_the_scale_part_of_the_held_out_rms():
    # held_out = sqrt((scale^2 + free^2) / 2) (scale_calibration.py): sqrt(2) h bounds the scale RMS from above
    scale, free = 0.286, 0.0005
    h = math.sqrt(0.5 * (scale ** 2 + free ** 2))
    e = contact_error_n(SimpleNamespace(held_out_rms_n=h))
    assert scale <= e <= scale * 1.001
    assert contact_error_n(SimpleNamespace(held_out_rms_n=None)) is None
    assert contact_error_n(SimpleNamespace()) is None


def test_finger_floor_is_the_fingers_touch_plus_its_own_error():
    p = PolicyParams.from_config(_cfg(), {1: 0.001, 2: 0.001, 3: 0.006}, {1: 0.221, 2: 0.286, 3: 0.128})
    assert p.finger_floor_n == pytest.approx((0.075 + 0.221, 0.075 + 0.286, 0.15 + 0.128))
    assert p.floor_n == pytest.approx(2 * (0.15 + 3 * 0.006))  # the touch's uniform floor is unchanged
    # no scale series (None, or only a free-space error of mN): no floor of its own beyond the touch
    q = PolicyParams.from_config(_cfg(), {1: 0.001}, {1: None, 2: float("nan")})
    assert q.finger_floor_n == (0.0, 0.0, 0.0)
    # never above the hand's limit, even for a wild error
    r = PolicyParams.from_config(_cfg(cap=0.4), None, {1: 3.0, 2: 3.0, 3: 3.0})
    assert max(r.finger_floor_n) <= 0.4 and r.floor_n <= 0.4


def test_from_models_reads_residual_and_error_per_finger():
    m = {1: SimpleNamespace(**{**vars(_model()), "residual_std_n": 0.001, "held_out_rms_n": 0.2 / math.sqrt(2),
                               "scale_n": 400}),
         2: SimpleNamespace(**{**vars(_model()), "residual_std_n": 0.002, "held_out_rms_n": None}), 3: None}
    p = PolicyParams.from_models(_cfg(), m)
    assert p.finger_floor_n[0] == pytest.approx(0.075 + 0.2) and p.finger_floor_n[2] == 0.0  # no model: none
    assert p.finger_error_source == ("measured", "prior", "none")
    assert p.finger_floor_n[1] > 0.2  # no error measured: the datasheet prior (test_prior_*)
    assert p.floor_n == pytest.approx(2 * (0.15 + 3 * 0.002))


# ---------------------------------------------------------------- the prior without a scale series (issue 19)


def _l_contact():
    # FSR 400 Series Data Sheet: part to part 6 %, hysteresis 10 %, drift 5 % per decade over 20 s of load
    return 0.94 * 0.90 * (1.0 - 0.05 * math.log10(21.0))


def test_prior_without_a_scale_series_keeps_the_datasheet_range_in_truth():
    """Plain `calibrate` (free-space held-out error of mN, no scale readings): each finger's floor is the estimate
    at which the true force is still 0.2 N (the datasheet's lowest specified force) with every tolerance read high."""
    p = PolicyParams.from_models(_cfg(), {i: _model() for i in (1, 2, 3)})
    assert p.finger_error_source == ("prior", "prior", "prior")
    want = 0.2 * _l_contact() ** (-1.0 / 0.8)  # F_i = 0: the contact's resistance low by l_c, R ~ F^-0.8
    assert p.finger_floor_n == pytest.approx((want, want, want), rel=1e-9)
    assert 0.26 < want < 0.28
    # a steeper power law (beta 1) turns the same resistance error into a smaller force error
    q = PolicyParams.from_models(_cfg(beta=1.0), {1: _model()})
    assert q.finger_floor_n[0] == pytest.approx(0.2 / _l_contact(), rel=1e-9) and q.finger_floor_n[0] < want


def test_prior_adds_the_papers_structural_error_not_the_conductance_familys():
    """The paper subtracts forces where the strip adds conductances (decision 0023): with an internal force the
    paper family's prior is larger; the conductance family subtracts in F^beta and only keeps the drift on F_i."""
    b, fi = 0.8, 0.17
    paper = PolicyParams.from_models(_cfg(), {1: _model(fi)}).finger_floor_n[0]
    cond = PolicyParams.from_models(_cfg(), {1: _model(fi, "conductance", beta=b)}).finger_floor_n[0]
    l_c, l_i = _l_contact(), 1.0 - 0.05 * math.log10(21.0)
    g = 0.2 ** b / l_c + fi ** b / l_i
    assert paper == pytest.approx(g ** (1 / b) - fi, rel=1e-6)
    assert cond == pytest.approx((g - fi ** b) ** (1 / b), rel=1e-6)
    assert paper > cond > PolicyParams.from_models(_cfg(), {1: _model(0.0)}).finger_floor_n[0]


def test_a_measured_error_wins_over_the_prior_and_a_larger_held_out_one_too():
    small = _model(held_out=0.02 / math.sqrt(2), scale_n=300)  # a good scale correction: its own error
    big = _model(held_out=0.3 / math.sqrt(2))  # an uncorrected family scored on the scale (calibrate --scale)
    p = PolicyParams.from_models(_cfg(), {1: small, 2: big, 3: _model()})
    assert p.finger_error_source == ("measured", "measured", "prior")
    assert p.finger_floor_n[:2] == pytest.approx((0.075 + 0.02, 0.075 + 0.3))


def test_prior_floors_and_targets_stay_within_the_hands_limit():
    p = PolicyParams.from_models(_cfg(cap=0.3), {i: _model(2.0) for i in (1, 2, 3)})
    assert max(p.finger_floor_n) <= 0.3 and p.floor_n <= 0.3
    g = AdaptiveGrasp(p)
    ready(g, FakeHand(0.0))
    for f in (0.1, 0.3, 1.0):
        assert max(g.targets(f).values()) <= 0.3 + 1e-12


def test_the_grasp_records_whether_its_floors_are_measured_or_prior():
    p = PolicyParams.from_models(_cfg(), {1: _model(held_out=0.2 / math.sqrt(2), scale_n=300), 2: _model(),
                                           3: _model()})
    g = AdaptiveGrasp(p)
    ready(g, FakeHand(10.0))
    s = g.summary()
    assert s["finger_error_source"] == {1: "measured", 2: "prior", 3: "prior"}
    assert s["finger_floor_n"][2] == pytest.approx(p.finger_floor_n[1], abs=1e-4)
    ev = next(e for _, ph, e in s["log"] if ph == "set")
    assert "finger floors 0.275 (measured), " in ev and "(prior)" in ev


def test_a_side_finger_that_reads_high_gets_its_floor_and_finger_3_the_sum():
    """Once touched, each side finger at max(F / 2, its own floor) and finger 3 at their sum (statics:
    F3 = F1 + F2); the touch itself still at the paper's split of the uniform floor."""
    prm = PolicyParams(floor_n=0.34, finger_floor_n=(0.296, 0.361, 0.278))
    hand = FakeHand(10.0)  # soft: its stiffness limit is low, the finger floors still apply
    p = AdaptiveGrasp(prm)
    ready(p, hand)
    assert hand.sent[0][1] == "approach" and hand.sent[0][2] == pytest.approx({1: 0.17, 2: 0.17, 3: 0.34})
    assert p.limit_n < 0.5 and p.start_n == pytest.approx(0.34)  # the grip F itself is bounded as before
    assert hand.sent[-1][2] == pytest.approx({1: 0.296, 2: 0.361, 3: 0.657})
    assert p.summary()["final_force_n"] == pytest.approx(0.657)  # finger 3's set-point, not F
    for f in (0.7, 0.8, 1.0, 3.0):
        t = p.targets(f)
        assert t[1] == pytest.approx(max(f / 2, 0.296)) and t[2] == pytest.approx(max(f / 2, 0.361))
        assert t[3] == pytest.approx(t[1] + t[2])
    assert p.targets(3.0) == pytest.approx({1: 1.5, 2: 1.5, 3: 3.0})  # above the floors: the paper's split
    # finger 3's own floor above the side fingers' sum: they share the rise
    q = AdaptiveGrasp(PolicyParams(floor_n=0.34, finger_floor_n=(0.0, 0.0, 0.6)))
    ready(q, FakeHand(10.0))
    assert q.targets(0.34) == pytest.approx({1: 0.3, 2: 0.3, 3: 0.6})


def test_targets_never_exceed_the_hands_limit():
    prm = PolicyParams(floor_n=0.4, cap_n=1.0, finger_floor_n=(0.9, 0.9, 1.5))
    p = AdaptiveGrasp(prm)
    ready(p, FakeHand(0.0))
    assert p.limit_n <= 1.0 and p.start_n <= 1.0
    for f in (0.1, 0.5, 1.0, 10.0):
        t = p.targets(f)
        assert max(t.values()) <= 1.0 + 1e-12 and t[3] == pytest.approx(t[1] + t[2])


def test_the_priors_internal_force_is_the_largest_over_both_branches_in_force_units():
    from softhand.policy import internal_force_max_n

    m = _model(0.1)
    assert internal_force_max_n(m) == pytest.approx(0.1)
    m.coeffs_unloading = [0.15, 0.15]  # the unloading branch reads higher: 0.3 N at the top of the range
    assert internal_force_max_n(m) == pytest.approx(0.3)
    assert internal_force_max_n(_model(0.2, "conductance", beta=0.8)) == pytest.approx(0.2)  # F^b back to N
    m.coeffs, m.coeffs_unloading = [-0.5, 0.1], None  # negative everywhere: an FSR reads >= 0
    assert internal_force_max_n(m) == 0.0


def test_installed_reads_the_calibration_dir_as_the_cli_and_hand_api_do(tmp_path, sim_models):
    """`softhand grasp --adaptive` and `Hand.grasp(adaptive=True)` both take their floors from the installed models:
    every finger with a model gets a floor; an empty dir or a broken file gives that finger none (and no crash)."""
    from softhand.config import load_hand
    from softhand.hand import adaptive_params

    cfg = load_hand()
    cfg.estimator.calibration_dir = str(sim_models(tmp_path / "cal"))
    p = PolicyParams.installed(cfg)
    assert all(s != "none" for s in p.finger_error_source) and min(p.finger_floor_n) > 0.0
    assert adaptive_params(cfg) == p  # the Hand API's default is the same call
    (tmp_path / "cal" / cfg.calibration_path(2).name).write_text("{ not json")
    q = PolicyParams.installed(cfg)
    assert q.finger_error_source[1] == "none" and q.finger_floor_n[1] == 0.0
    assert q.finger_error_source[0] == p.finger_error_source[0]
    cfg.estimator.calibration_dir = str(tmp_path / "empty")
    assert PolicyParams.installed(cfg).finger_error_source == ("none", "none", "none")
