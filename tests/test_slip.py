"""softhand.slip: incipient-slip flag and online stiffness, on a fake clock (pure functions)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from softhand.slip import SlipDetector, SlipParams, StiffnessProbe, fit_compliance

DT = 1.0 / 60.0


def feed(det, forces, bends=None, pressures=None, contact=True, t0=0.0):
    out = []
    for k, f in enumerate(forces):
        b = 40.0 if bends is None else bends[k]
        p = 50.0 if pressures is None else pressures[k]
        out.append(det.update(t0 + k * DT, f, b, p, contact))
    return out


def test_steady_grasp_with_noise_is_not_slip():
    rng = np.random.default_rng(1)
    det = SlipDetector()
    # 0.5 N held, 0.01 N of estimate noise, the line pressure rippling +-4 kPa at 30 Hz (aliased at 60 Hz)
    f = 0.5 + 0.01 * rng.standard_normal(600)
    p = 50.0 + 4.0 * np.cos(np.pi * np.arange(600))
    b = 40.0 + 1.0 * rng.standard_normal(600)
    out = feed(det, f, b, p)
    assert not any(o.slip for o in out) and det.events == 0
    assert max(abs(o.rate_n_s) for o in out[10:]) < 0.5


def test_fast_force_drop_at_steady_pressure_is_one_slip_event_held_then_cleared():
    det = SlipDetector()
    f = [0.5] * 60 + list(np.linspace(0.5, 0.35, 6)) + [0.35] * 60
    out = feed(det, f)
    hits = [k for k, o in enumerate(out) if o.slip]
    assert hits, "a 0.15 N drop within 0.1 s at a steady drive is incipient slip"
    assert 60 <= hits[0] <= 66
    assert det.events == 1  # one episode, however many frames flag it
    assert out[hits[0]].rate_n_s > 0.5  # N/s, falling
    # held for hold_s after the last detection, then cleared
    last = hits[-1]
    assert (last - hits[0]) * DT < 0.1 + SlipParams().hold_s + 2 * DT
    assert not out[-1].slip


def test_force_drop_with_falling_pressure_is_the_drive_not_slip():
    det = SlipDetector()
    f = [0.5] * 60 + list(np.linspace(0.5, 0.0, 6)) + [0.0] * 30  # a vent: the pressure collapses first
    p = [50.0] * 59 + list(np.linspace(50.0, 10.0, 7)) + [5.0] * 30
    out = feed(det, f, pressures=p)
    assert not any(o.slip for o in out)


def test_slow_drift_is_not_slip():
    det = SlipDetector()
    f = list(np.linspace(0.6, 0.45, 300))  # 0.15 N over 5 s: creep, hysteresis
    assert not any(o.slip for o in feed(det, f))


def test_bend_change_at_steady_pressure_is_slip():
    det = SlipDetector()
    b = [40.0] * 30 + list(np.linspace(40.0, 45.0, 5)) + [45.0] * 30
    out = feed(det, [0.5] * len(b), bends=b)
    assert any(o.slip for o in out) and det.events == 1
    moving = SlipDetector()  # the same bend change with the pressure rising: the drive moved the finger
    out = feed(moving, [0.5] * len(b), bends=b, pressures=[40.0] * 30 + list(np.linspace(40.0, 50.0, 5)) + [50.0] * 30)
    assert not any(o.slip for o in out)


def test_no_contact_no_slip_and_bad_input_is_harmless():
    det = SlipDetector()
    f = [0.5] * 30 + [0.0] * 30
    assert not any(o.slip for o in feed(det, f, contact=False))
    o = det.update(math.nan, 0.5, 40.0, 50.0, True)
    assert o.slip is False
    o = det.update(1.0, 0.5, 40.0, math.nan, True)  # no pressure reading: never "steady"
    assert o.slip is False


def test_two_episodes_count_twice():
    det = SlipDetector()
    drop = list(np.linspace(0.5, 0.3, 5))
    f = [0.5] * 30 + drop + [0.3] * 40 + [0.5] * 30 + drop + [0.3] * 30
    feed(det, f)
    assert det.events == 2


def test_fit_compliance_recovers_slope_and_errs_soft():
    rng = np.random.default_rng(2)
    f = np.linspace(0.15, 0.6, 40)
    b = 50.0 + 1.5 * f + 1.0 * rng.standard_normal(f.size)  # 1.5 deg/N: ~0.67 N/deg, a cup
    s = fit_compliance(f, b)
    assert s is not None and abs(s.compliance_deg_per_n - 1.5) < 3 * s.compliance_se_deg_per_n
    assert s.stiffness_low_n_per_deg < s.stiffness_n_per_deg or not math.isfinite(s.stiffness_n_per_deg)
    assert s.compliance_se_deg_per_n > 0
    rigid = fit_compliance(f, 50.0 + 0.0 * f)
    assert rigid is not None and rigid.stiffness_low_n_per_deg == math.inf
    assert fit_compliance([0.2, 0.3], [1.0, 2.0]) is None
    assert fit_compliance([0.3] * 10, list(range(10))) is None


def test_probe_starts_at_first_contact():
    pr = StiffnessProbe(contact_on_n=0.15)
    for f, c in [(0.0, False), (0.1, False), (0.2, True), (0.3, True)]:
        pr.update(f, 40.0 + f, c)
    assert pr.force == [0.2, 0.3]
    assert pr.result() is None  # fewer than 5 samples


@pytest.mark.parametrize("window", [0.05, 0.2])
def test_window_parameter_is_used(window):
    det = SlipDetector(SlipParams(window_s=window))
    f = [0.5] * 60 + list(np.linspace(0.5, 0.3, 4)) + [0.3] * 30
    assert any(o.slip for o in feed(det, f))


def test_the_estimator_publishes_slip_on_the_finger_state():
    """force-estimator core: a fast FSR drop at a steady pressure shows as slip on finger/<i>/state."""
    from softhand import sensors
    from softhand.config import load_hand
    from softhand.contract import SensorFrame
    from softhand.estimator import Estimator

    cfg = load_hand()
    est = Estimator(cfg)  # no model: F_c = F_m, enough for the wiring
    c3 = cfg.finger(3)

    def frame(k, f3, kpa):
        fsr = [0, 0, sensors.fsr_force_to_adc(f3, c3.fsr)]
        flex = [sensors.flex_bend_to_adc(40.0, cfg.finger(i).flex) for i in (1, 2, 3)]
        return SensorFrame(seq=k + 1, t_ns=k, board_us=k * 16667, flex_adc=flex, fsr_adc=fsr,
                           pressure_adc=[100, 100, 100], pressure_kpa=[kpa] * 3)

    forces = [0.6] * 60 + list(np.linspace(0.6, 0.4, 5)) + [0.4] * 30
    states = [est.step(frame(k, f, 50.0))[2] for k, f in enumerate(forces)]
    assert not any(s.slip for s in states[:60])
    assert any(s.slip for s in states[60:]) and states[-1].slip_events == 1
    assert max(s.slip_rate_n_s for s in states) > 0.5
    for s in states:
        s.validate()  # the contract's ranges hold
    vent = Estimator(cfg)  # the same drop while the pressure collapses: the drive, not slip
    kpas = [50.0] * 59 + list(np.linspace(50.0, 10.0, 6)) + [5.0] * 30
    states = [vent.step(frame(k, f, p))[2] for k, (f, p) in enumerate(zip(forces, kpas))]
    assert not any(s.slip for s in states)


def _reference_window_stats(h, force_n):
    """The detector's window statistics as first written (a list per quantity): the reference the
    two-pass version must match to the bit."""
    ts = [x[0] for x in h]
    fs = [x[1] for x in h]
    n = len(ts)
    mt, my = sum(ts) / n, sum(fs) / n
    sxx = sum((a - mt) ** 2 for a in ts)
    rate = -(sum((a - mt) * (b - my) for a, b in zip(ts, fs)) / sxx if sxx > 0.0 else 0.0)
    drop = max(fs) - force_n
    half = len(h) // 2
    hl = list(h)
    pa = [x[3] for x in hl[:2]]
    pb = [x[3] for x in hl[-2:]]
    dp = sum(pb) / 2.0 - sum(pa) / 2.0 if all(math.isfinite(x) for x in pa + pb) else math.nan
    ba = [x[2] for x in hl[:half]]
    bb = [x[2] for x in hl[half:]]
    moved = abs(sum(bb) / len(bb) - sum(ba) / len(ba))
    return rate, drop, dp, moved


def test_window_stats_match_the_reference_to_the_bit_at_every_rate():
    """The fast window statistics (hot path: per finger per frame) give exactly the first version's numbers,
    over random windows of 4-101 samples (60 Hz to 1 kHz), noisy forces, NaN pressures and equal times."""
    from collections import deque

    from softhand.slip import window_stats

    rng = random.Random(18)
    checked = 0
    for k in range(3000):
        n = rng.randint(4, 101)
        t0 = rng.uniform(0.0, 1e4)
        dt = rng.choice([1 / 60, 1 / 500, 1e-3, 0.0])
        h = deque()
        for j in range(n):
            p_kpa = math.nan if rng.random() < 0.02 else rng.uniform(-200.0, 1000.0)
            h.append((t0 + j * dt, rng.gauss(1.0, 0.3), rng.uniform(-10.0, 120.0), p_kpa))
        f_now = rng.gauss(1.0, 0.3)
        got, want = window_stats(h, f_now), _reference_window_stats(h, f_now)
        for g, w in zip(got, want):
            assert (math.isnan(g) and math.isnan(w)) or (g == w and math.copysign(1, g) == math.copysign(1, w)), \
                (k, n, got, want)
        checked += 1
    assert checked == 3000
