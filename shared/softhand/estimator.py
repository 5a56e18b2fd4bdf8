"""The estimator itself, free of any bus: SensorFrame in, one FingerState per finger out.

Per finger and per frame (docs/estimation.md):
  1. ADC -> physical units through look-up tables built once from softhand.sensors
     (flex ADC -> bend_deg; FSR ADC -> force_measured_n and a saturated flag);
  2. the bend and the measured force are low-pass filtered with the SAME filter
     (so they carry the same delay and the subtraction stays aligned in time);
  3. F_i = model(bend_filtered), clamped to the measured bend range (0 without a model);
     any family of softhand.force_models (the paper's polynomial, branches, conductance domain,
     per-part correction, the frame's valve pressure through the same filter for `+pressure`
     models), with F_m re-zeroed while the finger is open and idle;
  4. F_c_raw = F_m_filtered - F_i;  F_c = max(F_c_raw, 0);
  5. contact flag with hysteresis on F_c.
`saturated` comes from the raw (unfiltered) FSR sample of this frame.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

from .contract import FINGERS, CalibrationModel, FingerState, SensorFrame
from .filters import ContactDetector, FrameClock, make_filter
from .force_models import ModelEvaluator
from .slip import SlipDetector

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
    """State of one finger: tables, filters, contact detector, model (any family), re-zero."""

    def __init__(self, finger: int, fcfg, est, sample_hz: float, fsr_fn=None, flex_fn=None):
        self.finger = finger
        self.force_lut, self.sat_lut, self.bend_lut = build_luts(fcfg, fsr_fn, flex_fn)
        self.force_filter = make_filter(est, sample_hz)
        self.bend_filter = make_filter(est, sample_hz)
        self.pressure_filter = make_filter(est, sample_hz)  # the same delay as F_m and bend (+pressure models)
        self.pressure_kpa = math.nan  # the filtered valve pressure of the last frame (NaN: none yet)
        self.detector = ContactDetector(est.contact_on_n, est.contact_off_n)
        self.contact_on_n = float(est.contact_on_n)
        self.predictor: ModelEvaluator | None = None  # swapped atomically by set_model / at idle
        self.pending: ModelEvaluator | None = None  # a new model waiting for the finger to be open and idle
        self.rezero_s = float(getattr(est, "rezero_s", 0.0))
        self.rezero_bend_deg = float(getattr(est, "rezero_bend_deg", 5.0))
        self.rezero_max_n = float(getattr(est, "rezero_max_n", 0.1))
        self.zero_n = 0.0  # free-space offset of F_m, re-zeroed while open and idle
        self.idle_s = 0.0  # how long the finger has been open and out of contact
        self.swaps = 0
        self._contact = False
        self.slip = SlipDetector()
        self.t_s = 0.0  # board time since start, from the frame clock (the slip detector's clock)

    @property
    def model(self) -> CalibrationModel | None:
        p = self.predictor
        return None if p is None else p.model

    @property
    def pending_model(self) -> CalibrationModel | None:
        p = self.pending
        return None if p is None else p.model

    def set_model(self, model: CalibrationModel | None, now: bool = False) -> None:
        """Use `model` from the next frame, or, when a model is in use and `now` is false, from the
        frame after the first one at which the finger is open and idle (never mid-grasp: issue 15.3)."""
        ev = None if model is None else ModelEvaluator(model, self.contact_on_n)
        if now or self.predictor is None or ev is None:
            self.predictor, self.pending = ev, None
        else:
            self.pending = ev

    def is_idle(self, bend: float) -> bool:
        """Open and out of contact: the bend near the calibrated minimum and no contact flag."""
        p = self.predictor
        lo = p.lo if p is not None else 0.0
        return (not self._contact) and bend <= lo + self.rezero_bend_deg

    def step(self, seq: int, t_ns: int, flex_adc: int, fsr_adc: int, dt_s: float,
             pressure_kpa: float = math.nan) -> FingerState:
        # filters can leave -2e-16 after a step to zero: clamp into the contract's ranges
        f_m = min(max(self.force_filter.update(self.force_lut[fsr_adc], dt_s), 0.0), 1000.0)
        bend = min(max(self.bend_filter.update(self.bend_lut[flex_adc], dt_s), -360.0), 360.0)
        if pressure_kpa == pressure_kpa and -1e4 < pressure_kpa < 1e4:  # a NaN or absurd reading is skipped
            self.pressure_kpa = self.pressure_filter.update(pressure_kpa, dt_s)
        p = self.predictor
        if p is None:
            f_i, degree, raw = 0.0, -1, f_m
        else:
            degree = p.degree
            f_adj = f_m - self.zero_n
            f_i, raw = p(f_adj if f_adj > 0.0 else 0.0, bend, dt_s, self.pressure_kpa)
            f_i += f_m - f_adj  # report F_m - F_c_raw, the re-zero offset included
            if not math.isfinite(f_i) or not math.isfinite(raw):
                f_i, raw = 0.0, f_m
        f_i = 1000.0 if f_i > 1000.0 else -1000.0 if f_i < -1000.0 else f_i
        raw = 1000.0 if raw > 1000.0 else -1000.0 if raw < -1000.0 else raw
        f_c = raw if raw > 0.0 else 0.0
        self._contact = self.detector.update(f_c)
        if p is not None:
            idle = self.is_idle(bend)  # this frame: open and out of contact
            if self.rezero_s > 0.0:
                self._rezero(idle, f_m, p, bend, dt_s)
            if idle and self.pending is not None:  # a new model from the next frame on
                self.predictor, self.pending = self.pending, None
                self.zero_n = 0.0
                self.idle_s = 0.0
                self.swaps += 1
        self.t_s += dt_s
        sl = self.slip.update(self.t_s, f_c, bend, pressure_kpa, self._contact)
        rate = sl.rate_n_s if -1e4 < sl.rate_n_s < 1e4 else (1e4 if sl.rate_n_s > 0 else -1e4)
        return FingerState(
            finger=self.finger, seq=seq, t_ns=t_ns, bend_deg=bend, force_measured_n=f_m,
            force_internal_n=f_i, force_contact_n=f_c, force_contact_raw_n=raw,
            contact=self._contact, saturated=self.sat_lut[fsr_adc], model_degree=degree,
            slip=sl.slip, slip_rate_n_s=rate, slip_events=sl.events,
        )

    def _rezero(self, idle: bool, f_m: float, p: ModelEvaluator, bend: float, dt_s: float) -> None:
        """While open and idle for rezero_s, F_m's free-space offset follows F_m - F_i(bend) (EMA, rezero_s),
        within 0..rezero_max_n; it is subtracted from F_m in every frame (drift of the strip's zero)."""
        if not idle:
            self.idle_s = 0.0
            return
        self.idle_s += dt_s
        if self.idle_s < self.rezero_s:
            return
        unl = p.tracker.unloading if p.tracker is not None else False
        resid = f_m - free_space_force(p, bend, unl)
        a = dt_s / self.rezero_s if dt_s < self.rezero_s else 1.0
        z = self.zero_n + a * (resid - self.zero_n)
        # only upward: F_m cannot read below 0 (an open FSR), so a negative residual is the clamp, not drift
        m = self.rezero_max_n
        self.zero_n = m if z > m else 0.0 if z < 0.0 else z


def free_space_force(p: ModelEvaluator, bend: float, unloading: bool) -> float:
    """The F_m the model expects in free space at this bend (N)."""
    d = p.internal_domain(bend, unloading)
    if p.beta == 1.0:
        return d
    return d ** p.inv_beta if d > 0.0 else 0.0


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

    def set_model(self, finger: int, model: CalibrationModel | None, now: bool = False) -> None:
        self.channels[finger].set_model(model, now)

    def model(self, finger: int) -> CalibrationModel | None:
        return self.channels[finger].model

    def step(self, frame: SensorFrame) -> list[FingerState]:
        with self._lock:  # one frame at a time: the filters are stateful
            dt = self.clock.dt(frame.board_us)
            seq, t_ns, flex, fsr, kpa = frame.seq, frame.t_ns, frame.flex_adc, frame.fsr_adc, frame.pressure_kpa
            return [ch.step(seq, t_ns, flex[i - 1], fsr[i - 1], dt, kpa[i - 1]) for i, ch in self.channels.items()]
