"""force-estimator core (no bus): ADC tables, filtering, F_c = F_m - F_i, clamping, hysteresis."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from softhand.config import load_hand
from softhand.contract import SensorFrame
from softhand.estimator import Estimator, clip_finite
from softhand.fitting import fit_internal_force, predict


def fake_fsr(adc, c):
    return adc / 100.0, adc >= 1000


def fake_flex(adc, c):
    return adc / 10.0 - 10.0


def frame(seq, flex, fsr, board_us=None):
    return SensorFrame(seq=seq, t_ns=1_000_000 + seq, board_us=board_us if board_us is not None else seq * 1000,
                       flex_adc=list(flex), fsr_adc=list(fsr), pressure_adc=[0, 0, 0], pressure_kpa=[0.0] * 3)


@pytest.fixture
def cfg():
    c = load_hand()
    c.estimator.filter = "none"
    return c


def model_for(finger, poly=lambda b: 0.01 * b):
    b = np.linspace(0, 90, 200)
    return fit_internal_force(b, poly(b), 4).to_model(finger, "test")


def test_no_model_fi_zero_and_degree_minus_one(cfg):
    est = Estimator(cfg, fake_fsr, fake_flex)
    out = est.step(frame(7, [500, 600, 700], [50, 100, 1010]))
    assert [s.finger for s in out] == [1, 2, 3]
    s1, s2, s3 = out
    assert s1.seq == 7 and s1.t_ns == 1_000_007
    assert s1.bend_deg == pytest.approx(40.0) and s1.force_measured_n == pytest.approx(0.5)
    assert s1.force_internal_n == 0.0 and s1.force_contact_n == pytest.approx(0.5) and s1.model_degree == -1
    assert s1.contact and not s1.saturated
    assert s3.saturated and s3.force_measured_n == pytest.approx(10.1)
    for s in out:
        s.validate()


def test_model_subtracted_and_clamped_at_zero(cfg):
    est = Estimator(cfg, fake_fsr, fake_flex)
    m = model_for(1)
    est.set_model(1, m)
    # bend 40 deg -> F_i 0.4; F_m 0.5 -> F_c 0.1
    s = est.step(frame(1, [500, 0, 0], [50, 0, 0]))[0]
    assert s.model_degree == m.degree
    assert s.force_internal_n == pytest.approx(predict(m, 40.0))
    assert s.force_contact_n == pytest.approx(0.1, abs=1e-6)
    assert s.force_contact_raw_n == pytest.approx(0.1, abs=1e-6)
    # F_m 0.2 < F_i 0.4: contact force clamps at 0, raw keeps -0.2
    s = est.step(frame(2, [500, 0, 0], [20, 0, 0]))[0]
    assert s.force_contact_n == 0.0 and s.force_contact_raw_n == pytest.approx(-0.2, abs=1e-6)
    # bend beyond the measured range (0..90): F_i held at the end value
    s = est.step(frame(3, [1020, 0, 0], [100, 0, 0]))[0]
    assert s.bend_deg == pytest.approx(92.0) and s.force_internal_n == pytest.approx(predict(m, 90.0))
    s.validate()
    est.set_model(1, None)
    assert est.step(frame(4, [500, 0, 0], [50, 0, 0]))[0].model_degree == -1


def test_filter_applies_to_bend_and_force_with_same_delay(cfg):
    cfg.estimator.filter = "ema"
    cfg.estimator.filter_cutoff_hz = 5.0
    cfg.rates.sensor_hz = 100
    est = Estimator(cfg, fake_fsr, fake_flex)
    assert est.filter_delay_s == pytest.approx(1 / (2 * math.pi * 5))
    est.step(frame(0, [100, 0, 0], [0, 0, 0], board_us=0))
    s = est.step(frame(1, [200, 0, 0], [100, 0, 0], board_us=10_000))[0]  # 10 ms later
    a = 1 - math.exp(-0.01 * 2 * math.pi * 5)
    assert s.bend_deg == pytest.approx(0.0 + a * 10.0)
    assert s.force_measured_n == pytest.approx(a * 1.0)


def test_contact_hysteresis_in_estimator(cfg):
    est = Estimator(cfg, fake_fsr, fake_flex)  # on 0.15, off 0.08
    flags = [est.step(frame(k, [100, 0, 0], [f, 0, 0]))[0].contact for k, f in enumerate([10, 16, 10, 7, 10])]
    assert flags == [False, True, True, False, False]


def test_clean_fills_non_finite():
    v = clip_finite(np.array([np.inf, 1.0, np.nan, 3.0, np.nan]), 0, 2)
    assert v.tolist() == [1.0, 1.0, 1.0, 2.0, 2.0]


def test_lut_with_real_sensor_models(cfg):
    sensors = pytest.importorskip("softhand.sensors")
    est = Estimator(cfg)
    ch = est.channels[1]
    for adc in (0, 100, 512, 900, 1023):
        f, sat = sensors.fsr_adc_to_force(adc, cfg.finger(1).fsr)
        if math.isfinite(f):
            assert ch.force_lut[adc] == pytest.approx(min(max(f, 0.0), 1000.0))
        b = sensors.flex_adc_to_bend(adc, cfg.finger(1).flex)
        if math.isfinite(b):
            assert ch.bend_lut[adc] == pytest.approx(min(max(b, -360.0), 360.0))


def test_per_frame_cost(cfg, capsys):
    cfg.estimator.filter = "ema"
    est = Estimator(cfg, fake_fsr, fake_flex)
    for i in (1, 2, 3):
        est.set_model(i, model_for(i, lambda b: 1e-6 * b ** 4 - 1e-4 * b ** 2 + 0.01 * b))
    frames = [frame(k, [(k * 7) % 1024, (k * 11) % 1024, (k * 13) % 1024], [(k * 3) % 1024] * 3).encode()
              for k in range(2000)]
    t0 = time.perf_counter()
    for raw in frames:
        for st in est.step(SensorFrame.decode(raw)):
            st.encode()
    dt = (time.perf_counter() - t0) / len(frames)
    with capsys.disabled():
        print(f"\n[timing] estimator decode + 3 fingers + 3 encodes: {dt * 1e6:.1f} us per frame")
    # a figure, not a timed assert (shared, noisy machines): tools/ benchmarks judge speed


# ------------------------------------------------------------------ model swaps and re-zero (issues 15.3, 19.1)


def test_new_model_waits_until_the_finger_is_open_and_idle(cfg):
    """Never mid-grasp: a model arriving in contact or bent is used from the first open, idle frame."""
    est = Estimator(cfg, fake_fsr, fake_flex)
    m1, m2 = model_for(1), model_for(1, lambda b: 0.02 * b)
    est.set_model(1, m1)  # no model in use: at once
    s = est.step(frame(1, [600, 0, 0], [200, 0, 0]))[0]  # 50 deg, 2 N: grasping
    assert s.contact and s.force_internal_n == pytest.approx(0.5, abs=1e-6)
    est.set_model(1, m2)
    assert est.model(1) is m1 and est.channels[1].pending_model is m2
    assert est.step(frame(2, [600, 0, 0], [200, 0, 0]))[0].force_internal_n == pytest.approx(0.5, abs=1e-6)
    est.step(frame(3, [600, 0, 0], [0, 0, 0]))  # released but still bent: not yet
    assert est.step(frame(4, [600, 0, 0], [0, 0, 0]))[0].force_internal_n == pytest.approx(0.5, abs=1e-6)
    assert est.model(1) is m1
    s = est.step(frame(5, [100, 0, 0], [0, 0, 0]))[0]  # open (0 deg) and out of contact: swapped after it
    assert s.force_internal_n == pytest.approx(0.0, abs=1e-6)
    assert est.model(1) is m2 and est.channels[1].pending_model is None and est.channels[1].swaps == 1
    assert est.step(frame(6, [600, 0, 0], [0, 0, 0]))[0].force_internal_n == pytest.approx(1.0, abs=1e-6)
    est.set_model(1, m1, now=True)  # explicit: at once
    assert est.model(1) is m1


def test_free_space_offset_is_re_zeroed_while_open_and_idle(cfg):
    """A strip reading 0.05 N in free space (drift): after rezero_s open and idle it reads 0."""
    cfg.estimator.rezero_s = 0.5
    est = Estimator(cfg, fake_fsr, fake_flex)
    est.set_model(1, model_for(1))
    seq = 0
    for _ in range(300):  # 3 s open at 100 Hz, F_m 0.05 N below the contact threshold
        seq += 1
        s = est.step(frame(seq, [100, 0, 0], [5, 0, 0], board_us=seq * 10_000))[0]
    assert s.force_contact_raw_n == pytest.approx(0.0, abs=0.005)
    assert est.channels[1].zero_n == pytest.approx(0.05, abs=0.005)
    seq += 1
    s = est.step(frame(seq, [600, 0, 0], [200, 0, 0], board_us=seq * 10_000))[0]  # then a grasp at 50 deg
    assert s.force_contact_n == pytest.approx(2.0 - 0.5 - 0.05, abs=0.01)
    assert s.force_internal_n == pytest.approx(2.0 - s.force_contact_raw_n, abs=1e-9)


def test_re_zero_is_bounded_and_can_be_switched_off(cfg):
    cfg.estimator.rezero_s = 0.2
    cfg.estimator.rezero_max_n = 0.02
    est = Estimator(cfg, fake_fsr, fake_flex)
    est.set_model(1, model_for(1))
    for seq in range(1, 200):
        est.step(frame(seq, [100, 0, 0], [10, 0, 0], board_us=seq * 10_000))
    assert est.channels[1].zero_n == pytest.approx(0.02)
    cfg.estimator.rezero_s = 0.0
    est = Estimator(cfg, fake_fsr, fake_flex)
    est.set_model(1, model_for(1))
    for seq in range(1, 200):
        s = est.step(frame(seq, [100, 0, 0], [10, 0, 0], board_us=seq * 10_000))[0]
    assert est.channels[1].zero_n == 0.0 and s.force_contact_raw_n == pytest.approx(0.1, abs=1e-6)
