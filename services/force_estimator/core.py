"""The estimator itself, free of any bus: SensorFrame in, one FingerState per finger out.

Per finger and per frame (docs/estimation.md):
  1. ADC -> physical units through look-up tables built once from softhand.sensors
     (flex ADC -> bend_deg; FSR ADC -> force_measured_n and a saturated flag);
  2. the bend and the measured force are low-pass filtered with the SAME filter
     (so they carry the same delay and the subtraction stays aligned in time);
  3. F_i = model(bend_filtered), clamped to the measured bend range (0 without a model);
  4. F_c_raw = F_m_filtered - F_i;  F_c = max(F_c_raw, 0);
  5. contact flag with hysteresis on F_c.
`saturated` comes from the raw (unfiltered) FSR sample of this frame.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

from softhand.contract import FINGERS, CalibrationModel, FingerState, SensorFrame
from softhand.filters import ContactDetector, FrameClock, make_filter
from softhand.fitting import Predictor
from softhand.slip import SlipDetector

LUT_SIZE = 1024  # the contract carries 10-bit ADC counts (0..1023)


def clip_finite(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Fill non-finite entries from the nearest finite neighbour, then clip."""
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    if not ok.any():
        return np.zeros_like(v)
    if not ok.all():
        idx = np.arange(v.size)
        good = idx[ok]
        nearest = good[np.clip(np.searchsorted(good, idx), 0, good.size - 1)]
        prev = good[np.clip(np.searchsorted(good, idx) - 1, 0, good.size - 1)]
        pick = np.where(np.abs(prev - idx) <= np.abs(nearest - idx), prev, nearest)
        v = np.where(ok, v, v[pick])
    return np.clip(v, lo, hi)


def build_luts(fcfg, fsr_fn: Callable | None = None, flex_fn: Callable | None = None):
    """(force_lut, saturated_lut, bend_lut) as Python lists indexed by ADC count."""
    if fsr_fn is None or flex_fn is None:
        from softhand import sensors

        fsr_fn = fsr_fn or sensors.fsr_adc_to_force
        flex_fn = flex_fn or sensors.flex_adc_to_bend
    force = np.full(LUT_SIZE, np.nan)
    sat = np.zeros(LUT_SIZE, dtype=bool)
    bend = np.full(LUT_SIZE, np.nan)
    for adc in range(LUT_SIZE):
        try:
            f, s = fsr_fn(adc, fcfg.fsr)
            force[adc] = float(f)
            sat[adc] = bool(s)
        except (ValueError, ArithmeticError):
            sat[adc] = True
        try:
            bend[adc] = float(flex_fn(adc, fcfg.flex))
        except (ValueError, ArithmeticError):
            pass
    sat |= ~np.isfinite(force)
    force = clip_finite(force, 0.0, 1000.0)
    bend = clip_finite(bend, -360.0, 360.0)
    return force.tolist(), sat.tolist(), bend.tolist()


class FingerChannel:
    """State of one finger: tables, filters, contact detector, model."""

    def __init__(self, finger: int, fcfg, est, sample_hz: float, fsr_fn=None, flex_fn=None):
        self.finger = finger
        self.force_lut, self.sat_lut, self.bend_lut = build_luts(fcfg, fsr_fn, flex_fn)
        self.force_filter = make_filter(est, sample_hz)
        self.bend_filter = make_filter(est, sample_hz)
        self.detector = ContactDetector(est.contact_on_n, est.contact_off_n)
        self.predictor: Predictor | None = None  # swapped atomically by set_model
        self.slip = SlipDetector()
        self.t_s = 0.0  # board time since start, from the frame clock (the slip detector's clock)

    @property
    def model(self) -> CalibrationModel | None:
        p = self.predictor
        return None if p is None else p.model

    def set_model(self, model: CalibrationModel | None) -> None:
        self.predictor = None if model is None else Predictor(model)

    def step(self, seq: int, t_ns: int, flex_adc: int, fsr_adc: int, dt_s: float,
             pressure_kpa: float = math.nan) -> FingerState:
        # filters can leave -2e-16 after a step to zero: clamp into the contract's ranges
        f_m = min(max(self.force_filter.update(self.force_lut[fsr_adc], dt_s), 0.0), 1000.0)
        bend = min(max(self.bend_filter.update(self.bend_lut[flex_adc], dt_s), -360.0), 360.0)
        p = self.predictor
        if p is None:
            f_i, degree = 0.0, -1
        else:
            f_i, degree = p(bend), p.degree
            if not math.isfinite(f_i):
                f_i = 0.0
            elif f_i > 1000.0:
                f_i = 1000.0
            elif f_i < -1000.0:
                f_i = -1000.0
        raw = f_m - f_i
        if raw > 1000.0:
            raw = 1000.0
        elif raw < -1000.0:
            raw = -1000.0
        f_c = raw if raw > 0.0 else 0.0
        contact = self.detector.update(f_c)
        self.t_s += dt_s
        sl = self.slip.update(self.t_s, f_c, bend, pressure_kpa, contact)
        rate = sl.rate_n_s if -1e4 < sl.rate_n_s < 1e4 else (1e4 if sl.rate_n_s > 0 else -1e4)
        return FingerState(
            finger=self.finger, seq=seq, t_ns=t_ns, bend_deg=bend, force_measured_n=f_m,
            force_internal_n=f_i, force_contact_n=f_c, force_contact_raw_n=raw,
            contact=contact, saturated=self.sat_lut[fsr_adc], model_degree=degree,
            slip=sl.slip, slip_rate_n_s=rate, slip_events=sl.events,
        )


class Estimator:
    """All fingers of one hand. `step(frame)` is the whole per-frame computation."""

    def __init__(self, cfg, fsr_fn=None, flex_fn=None, fingers=FINGERS):
        self.sample_hz = float(cfg.rates.sensor_hz)
        self.clock = FrameClock(self.sample_hz)
        self.channels = {i: FingerChannel(i, cfg.finger(i), cfg.estimator, self.sample_hz, fsr_fn, flex_fn)
                         for i in fingers}
        self._lock = threading.Lock()
        ch = next(iter(self.channels.values()))
        self.filter_description = ch.force_filter.describe()
        self.filter_delay_s = ch.force_filter.delay_s

    def set_model(self, finger: int, model: CalibrationModel | None) -> None:
        self.channels[finger].set_model(model)

    def model(self, finger: int) -> CalibrationModel | None:
        return self.channels[finger].model

    def step(self, frame: SensorFrame) -> list[FingerState]:
        with self._lock:  # one frame at a time: the filters are stateful
            dt = self.clock.dt(frame.board_us)
            seq, t_ns, flex, fsr, kpa = frame.seq, frame.t_ns, frame.flex_adc, frame.fsr_adc, frame.pressure_kpa
            return [ch.step(seq, t_ns, flex[i - 1], fsr[i - 1], dt, kpa[i - 1]) for i, ch in self.channels.items()]
