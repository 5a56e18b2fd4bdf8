"""softhand.policy: the adaptive grasp's state machine on a fake clock and fake fingers."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from softhand.policy import (
    AdaptiveGrasp,
    FingerObs,
    PolicyParams,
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
