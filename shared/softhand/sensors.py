"""Sensor circuit models: physical quantity <-> ADC counts, both directions.

Pure scalar functions (math only) for the circuits in `softhand.config`
(`FsrCircuit`, `FlexCircuit`, `PressureCircuit`). The sim-board uses the
forward direction (force/bend/pressure -> counts) every sensor frame; the
force-estimator and board-io use the inverse. The ADC is ratiometric (its
reference is the divider's supply), so counts = round(adc_max * V_out / V_cc)
and V_cc cancels out; it is kept in the circuits for documentation and for
tools that show volts.

Inverse functions never return inf or NaN: an open circuit (0 counts) or a
rail reading gives a finite, clipped value.
"""

from __future__ import annotations

import math

__all__ = [
    "adc_from_ratio",
    "fsr_resistance_ohm",
    "fsr_force_from_resistance",
    "fsr_force_to_adc",
    "fsr_adc_to_force",
    "flex_resistance_ohm",
    "flex_bend_to_adc",
    "flex_adc_to_bend",
    "pressure_kpa_to_adc",
    "pressure_adc_to_kpa",
    "BEND_LIMIT_DEG",
]

BEND_LIMIT_DEG = 360.0  # inverse flex readings are clipped to +-this (the bus contract's range)


def adc_from_ratio(ratio: float, adc_max: int) -> int:
    """V_out / V_ref -> counts, rounded and clipped to 0..adc_max (NaN -> 0)."""
    x = ratio * adc_max
    if not x > 0.0:  # also catches NaN
        return 0
    if x >= adc_max:
        return adc_max
    return int(x + 0.5)


# --------------------------------------------------------------- FSR 400-series


def fsr_resistance_ohm(force_n: float, c) -> float:
    """R_fsr = r_at_1n * F^-exponent; inf (open) at F <= 0."""
    if not force_n > 0.0:
        return math.inf
    try:
        return c.r_at_1n_ohm * force_n ** (-c.exponent)
    except OverflowError:  # a vanishing force: open circuit
        return math.inf


def fsr_force_from_resistance(r_ohm: float, c) -> float:
    """Inverse power law, unclipped; 0 for an open (inf) or non-positive-conductance reading."""
    if not r_ohm < math.inf:
        return 0.0
    if r_ohm <= 0.0:
        return math.inf
    try:
        return (c.r_at_1n_ohm / r_ohm) ** (1.0 / c.exponent)
    except OverflowError:
        return math.inf


def fsr_force_to_adc(force_n: float, c) -> int:
    """Force on the FSR -> ADC counts of the divider V_out = V_cc * R_m / (R_m + R_fsr)."""
    if not force_n > 0.0:
        return 0
    try:
        r = c.r_at_1n_ohm * force_n ** (-c.exponent)
    except OverflowError:
        return 0
    rm = c.r_divider_ohm
    return adc_from_ratio(rm / (rm + r), c.adc_max)


def fsr_adc_to_force(adc: int | float, c) -> tuple[float, bool]:
    """ADC counts -> (force_n, saturated).

    0 counts (or less) is an open circuit: 0 N. The rail (adc >= adc_max) and any
    force at or above `force_max_n` give `force_max_n` with saturated=True.
    """
    if not adc > 0:  # also NaN
        return 0.0, False
    amax = c.adc_max
    if adc >= amax:
        return float(c.force_max_n), True
    ratio = adc / amax
    r = c.r_divider_ohm * (1.0 - ratio) / ratio
    try:
        f = (c.r_at_1n_ohm / r) ** (1.0 / c.exponent)
    except OverflowError:
        f = math.inf
    if f >= c.force_max_n:
        return float(c.force_max_n), True
    return f, False


# --------------------------------------------------------------- flex sensor


def flex_resistance_ohm(bend_deg: float, c) -> float:
    """Linear through (0, r_flat_ohm) and (bent_deg, r_bent_ohm), never below 1 Ohm."""
    r = c.r_flat_ohm + (c.r_bent_ohm - c.r_flat_ohm) * (bend_deg / c.bent_deg)
    return r if r > 1.0 else 1.0


def flex_bend_to_adc(bend_deg: float, c) -> int:
    """Bend -> ADC counts of V_out = V_cc * R_flex / (R_flex + R_m)."""
    r = flex_resistance_ohm(bend_deg, c)
    return adc_from_ratio(r / (r + c.r_divider_ohm), c.adc_max)


def flex_adc_to_bend(adc: int | float, c) -> float:
    """ADC counts -> bend in degrees (inverse of `flex_bend_to_adc`).

    0 counts and the rail are clipped to half a count inside the range, so the
    result is always finite, then to +-BEND_LIMIT_DEG.
    """
    amax = c.adc_max
    if not adc == adc:  # NaN
        adc = 0
    ratio = min(max(adc, 0.5), amax - 0.5) / amax
    r = c.r_divider_ohm * ratio / (1.0 - ratio)
    bend = (r - c.r_flat_ohm) * c.bent_deg / (c.r_bent_ohm - c.r_flat_ohm)
    if bend > BEND_LIMIT_DEG:
        return BEND_LIMIT_DEG
    if bend < -BEND_LIMIT_DEG:
        return -BEND_LIMIT_DEG
    return bend


# --------------------------------------------------------------- pressure (MPX5100-like)


def pressure_kpa_to_adc(p_kpa: float, c) -> int:
    """Ratiometric V = V_s * (a * P + b) -> counts (clipped: the part saturates at the rails)."""
    return adc_from_ratio(c.a_per_kpa * p_kpa + c.b, c.adc_max)


def pressure_adc_to_kpa(adc: int | float, c) -> float:
    """Counts -> kPa (gauge); finite for any input (NaN reads as 0 counts)."""
    amax = c.adc_max
    if not adc > 0:  # also NaN
        adc = 0
    elif adc > amax:
        adc = amax
    return (adc / amax - c.b) / c.a_per_kpa
