"""softhand.sensors: circuit models both ways (round trips, open/rail, monotonic)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softhand import sensors as S
from softhand.config import FlexCircuit, FsrCircuit, PressureCircuit

FSR = FsrCircuit()
FLEX = FlexCircuit()
PRESS = PressureCircuit()

pytestmark = pytest.mark.timeout(60)


def test_fsr_power_law_matches_datasheet_points():
    assert S.fsr_resistance_ohm(1.0, FSR) == pytest.approx(6000.0)
    assert S.fsr_resistance_ohm(10.0, FSR) == pytest.approx(1000.0, rel=0.06)  # FSR 400: ~1 kOhm at 10 N
    assert S.fsr_resistance_ohm(0.0, FSR) == math.inf
    assert S.fsr_resistance_ohm(-1.0, FSR) == math.inf
    assert S.fsr_force_to_adc(0.0, FSR) == 0
    # 1 N: R = 6k, divider 10k/(10k + 6k) = 0.625 -> 639 counts
    assert S.fsr_force_to_adc(1.0, FSR) == 639


def test_fsr_adc_round_trip_every_count():
    for adc in range(1, FSR.adc_max):
        f, sat = S.fsr_adc_to_force(adc, FSR)
        assert math.isfinite(f) and 0.0 <= f <= FSR.force_max_n
        if not sat:
            assert abs(S.fsr_force_to_adc(f, FSR) - adc) <= 1, adc


def test_fsr_force_round_trip_within_one_count():
    f = 0.005
    while f < 40.0:
        adc = S.fsr_force_to_adc(f, FSR)
        back, sat = S.fsr_adc_to_force(adc, FSR)
        if 0 < adc < FSR.adc_max and not sat:
            assert abs(S.fsr_force_to_adc(back, FSR) - adc) <= 1
        f *= 1.07


def test_fsr_open_and_rail_are_finite():
    assert S.fsr_adc_to_force(0, FSR) == (0.0, False)
    assert S.fsr_adc_to_force(-5, FSR) == (0.0, False)
    assert S.fsr_adc_to_force(float("nan"), FSR) == (0.0, False)
    assert S.fsr_adc_to_force(FSR.adc_max, FSR) == (FSR.force_max_n, True)
    assert S.fsr_adc_to_force(FSR.adc_max + 100, FSR) == (FSR.force_max_n, True)
    f, sat = S.fsr_adc_to_force(FSR.adc_max - 1, FSR)  # 10 Ohm: far above force_max
    assert sat and f == FSR.force_max_n


def test_monotonic():
    last = -1
    for i in range(0, 2000):
        a = S.fsr_force_to_adc(i * 0.01, FSR)
        assert a >= last
        last = a
    last = -1
    for b in range(-30, 200):
        a = S.flex_bend_to_adc(float(b), FLEX)
        assert a >= last
        last = a
    last = -1
    for p in range(-10, 130):
        a = S.pressure_kpa_to_adc(float(p), PRESS)
        assert a >= last
        last = a
    prev = -math.inf
    for adc in range(0, FSR.adc_max + 1):
        f, _ = S.fsr_adc_to_force(adc, FSR)
        assert f >= prev
        prev = f


def test_flex_round_trip_and_rails():
    assert S.flex_bend_to_adc(0.0, FLEX) == 512  # 10k flat over 10k: half scale
    assert S.flex_bend_to_adc(90.0, FLEX) == 614  # 15k: 0.6
    for adc in range(1, FLEX.adc_max):
        b = S.flex_adc_to_bend(adc, FLEX)
        assert math.isfinite(b)
        if abs(b) < S.BEND_LIMIT_DEG:
            assert abs(S.flex_bend_to_adc(b, FLEX) - adc) <= 1, adc
    for adc in (0, -3, FLEX.adc_max, FLEX.adc_max + 7, float("nan")):
        b = S.flex_adc_to_bend(adc, FLEX)
        assert math.isfinite(b) and abs(b) <= S.BEND_LIMIT_DEG
    for deg in (0.0, 12.5, 45.0, 90.0, 120.0):
        adc = S.flex_bend_to_adc(deg, FLEX)
        assert abs(S.flex_adc_to_bend(adc, FLEX) - deg) < 1.0  # one count is ~0.9 deg here


def test_pressure_round_trip():
    assert S.pressure_kpa_to_adc(0.0, PRESS) == 41  # offset 0.04 * 1023
    for adc in range(0, PRESS.adc_max + 1):
        p = S.pressure_adc_to_kpa(adc, PRESS)
        assert math.isfinite(p)
        assert S.pressure_kpa_to_adc(p, PRESS) == adc
    assert math.isfinite(S.pressure_adc_to_kpa(float("nan"), PRESS))
    assert S.pressure_kpa_to_adc(500.0, PRESS) == PRESS.adc_max  # saturates at the rail


circuits = st.builds(
    lambda rm, r1, ex: replace(FSR, r_divider_ohm=rm, r_at_1n_ohm=r1, exponent=ex),
    st.floats(100.0, 1e6), st.floats(100.0, 1e6), st.floats(0.3, 2.0))


@settings(max_examples=300, deadline=None)
@given(c=circuits, adc=st.integers(-10, 1100))
def test_fsr_inverse_always_finite_and_in_range(c, adc):
    f, sat = S.fsr_adc_to_force(adc, c)
    assert math.isfinite(f) and 0.0 <= f <= c.force_max_n
    if 0 < adc < c.adc_max and not sat:
        assert abs(S.fsr_force_to_adc(f, c) - adc) <= 1


@settings(max_examples=300, deadline=None)
@given(c=circuits, f1=st.floats(0.0, 100.0), f2=st.floats(0.0, 100.0))
def test_fsr_forward_monotonic_property(c, f1, f2):
    lo, hi = sorted((f1, f2))
    assert 0 <= S.fsr_force_to_adc(lo, c) <= S.fsr_force_to_adc(hi, c) <= c.adc_max


@settings(max_examples=300, deadline=None)
@given(rf=st.floats(1e3, 1e5), rb=st.floats(1e3, 1e5), rm=st.floats(1e3, 1e5),
       bend=st.floats(-50.0, 200.0), adc=st.integers(-5, 1030))
def test_flex_property(rf, rb, rm, bend, adc):
    if abs(rb - rf) < 100.0:
        rb = rf + 1000.0
    c = replace(FLEX, r_flat_ohm=rf, r_bent_ohm=rb, r_divider_ohm=rm)
    a = S.flex_bend_to_adc(bend, c)
    assert 0 <= a <= c.adc_max
    b = S.flex_adc_to_bend(adc, c)
    assert math.isfinite(b) and abs(b) <= S.BEND_LIMIT_DEG
