"""Plausibility of one finger's sensors and control (issue 15): pure checks, no I/O.

A disconnected FSR reads 0 N without any error, and force control then winds up to
the duty cap and holds it; the hard force limit uses the same estimate, so it never
fires. These checks look for readings that physics does not allow. Each returns ''
or a reason; the controller latches the first reason as a fault (vent, idle, until
`reset`) and reports it on finger/<i>/control.

From a FingerState alone (what the controller has):
- saturated: force mode at the duty cap without reaching the target for longer than
  `limits.saturated_max_s` (the free-space wind-up);
- FSR open: the FSR below its actuation force while the bend says the finger is
  loaded (bent this far, the internal force alone presses the strip);
- out of range: bend outside what the finger can do (flex open or shorted);
- frozen: the bend, or the FSR (above its open-circuit reading), exactly the same for
  `frozen_s` while the duty moved (a stuck ADC or amplifier; live sensors always carry noise).

From a sensor frame (`PressureWatch`, board-io: the controllers never see the pressure):
- pressure open: the pressure input at the ground rail (an MPX5100-like output never goes
  below ~0.2 V, even at the part's offset tolerance);
- pressure frozen: the same count for `frozen_s` while the applied duty moved.
A shorted pressure sensor reads the top rail: the board's own over-pressure trip vents it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .contract import FingerState

FSR_OPEN_N = 0.02  # below the FSR 400's ~0.2 N actuation by a factor 10: no contact, no internal force
BEND_LOADED_DEG = 75.0  # bent this far the strip carries internal force well above the FSR actuation (sim: ~0.4 N)
BEND_MIN_DEG = -45.0  # the finger cannot bend backwards this far: a flex reading here is a broken sensor
BEND_MAX_DEG = 250.0
FROZEN_DUTY_SPAN_PCT = 5.0  # the duty moved at least this much while the readings stood still


PRESSURE_OPEN_FRAC = 0.005  # of the ADC range (5 of 1023 counts): 0 kPa reads ~4 % (the offset spec: 1.8-6.3 %)


@dataclass
class _Still:
    """How long one reading has stood exactly still, and how far the duty moved meanwhile."""

    value: float | None = None
    since: float = 0.0
    lo: float = math.inf
    hi: float = -math.inf

    def step(self, now: float, v: float, duty: float) -> float:
        """Seconds `v` has not changed while the duty spanned >= FROZEN_DUTY_SPAN_PCT (else 0)."""
        if v != self.value:
            self.value, self.since, self.lo, self.hi = v, now, duty, duty
            return 0.0
        self.lo, self.hi = min(self.lo, duty), max(self.hi, duty)
        return now - self.since if self.hi - self.lo >= FROZEN_DUTY_SPAN_PCT else 0.0


@dataclass
class Plausibility:
    """Per-finger watch; call `step` on every fresh state with the controller's mode and duty."""

    saturated_max_s: float = 2.0
    frozen_s: float = 1.0
    open_s: float = 0.25  # a reading must stay implausible this long (one odd frame is noise)
    _sat_since: float | None = None
    _open_since: float | None = None
    _range_since: float | None = None
    _bend_still: _Still = field(default_factory=_Still)
    _fsr_still: _Still = field(default_factory=_Still)
    counters: dict = field(default_factory=lambda: {"saturated": 0, "fsr_open": 0, "range": 0, "frozen": 0})

    def reset(self) -> None:
        self._sat_since = self._open_since = self._range_since = None
        self._bend_still, self._fsr_still = _Still(), _Still()

    def step(self, now: float, st: FingerState, mode: str, saturated: bool, duty_pct: float) -> str:
        """'' while plausible, else the reason (counted once per fault)."""
        for check in (self._range, self._fsr_open, self._frozen_check):
            why = check(now, st, duty_pct)
            if why:
                return why
        return self._saturation(now, st, mode, saturated)

    # ------------------------------------------------------------ the checks
    def _held(self, attr: str, now: float, bad: bool) -> float:
        """How long `bad` has held (0 when it does not); keeps the start time in `attr`."""
        if not bad:
            setattr(self, attr, None)
            return 0.0
        if getattr(self, attr) is None:
            setattr(self, attr, now)
        return now - getattr(self, attr)

    def _range(self, now: float, st: FingerState, _duty: float) -> str:
        bad = not BEND_MIN_DEG <= st.bend_deg <= BEND_MAX_DEG
        if self._held("_range_since", now, bad) >= self.open_s:
            self.counters["range"] += 1
            return (f"sensor-range: bend {st.bend_deg:.0f} deg outside {BEND_MIN_DEG:g}..{BEND_MAX_DEG:g} "
                    "(flex sensor open or shorted)")
        return ""

    def _fsr_open(self, now: float, st: FingerState, _duty: float) -> str:
        bad = st.force_measured_n < FSR_OPEN_N and st.bend_deg > BEND_LOADED_DEG
        if self._held("_open_since", now, bad) >= self.open_s:
            self.counters["fsr_open"] += 1
            return (f"fsr-open: FSR reads {st.force_measured_n:.3f} N while bent {st.bend_deg:.0f} deg "
                    f"(> {BEND_LOADED_DEG:g} deg: it must carry internal force): sensor disconnected?")
        return ""

    def _frozen_check(self, now: float, st: FingerState, duty: float) -> str:
        if self.frozen_s <= 0.0:
            return ""  # off
        # each reading on its own: a stuck flex beside a live FSR is as broken as both stuck. The FSR at its
        # open-circuit reading is exempt (0 N stands still by nature off contact; fsr-open watches it)
        fsr = st.force_measured_n if st.force_measured_n >= FSR_OPEN_N else None
        for name, still, v in (("bend", self._bend_still, st.bend_deg), ("FSR", self._fsr_still, fsr)):
            if v is None:
                still.value = None
                continue
            held = still.step(now, v, duty)
            if held >= self.frozen_s:
                self.counters["frozen"] += 1
                return (f"sensor-frozen: {name} reading {v:.3f} unchanged for {held:.1f} s while the duty moved "
                        f"{still.lo:.0f}..{still.hi:.0f} % (bend {st.bend_deg:.2f} deg, FSR "
                        f"{st.force_measured_n:.3f} N)")
        return ""

    def _saturation(self, now: float, st: FingerState, mode: str, saturated: bool) -> str:
        held = self._held("_sat_since", now, mode == "force" and saturated)
        if held > self.saturated_max_s:
            self.counters["saturated"] += 1
            return (f"saturated: force mode at the duty cap for {held:.1f} s without reaching the target "
                    f"(contact {st.force_contact_n:.2f} N; limits.saturated_max_s={self.saturated_max_s:g}): "
                    "nothing to grasp, or the FSR reads too low")
        return ""


@dataclass
class PressureWatch:
    """One finger's pressure input, checked by board-io on every sensor frame (pure)."""

    adc_max: int = 1023
    open_s: float = 0.25
    frozen_s: float = 0.0  # 0 = off (limits.frozen_s)
    _open_since: float | None = None
    _still: _Still = field(default_factory=_Still)
    counters: dict = field(default_factory=lambda: {"pressure_open": 0, "pressure_frozen": 0})

    def reset(self) -> None:
        self._open_since = None
        self._still = _Still()

    def step(self, now: float, adc: int, duty_pct: float) -> str:
        """'' while plausible, else the reason (once per fault: `reset` re-arms)."""
        if adc <= PRESSURE_OPEN_FRAC * self.adc_max:
            if self._open_since is None:
                self._open_since = now
            if now - self._open_since >= self.open_s:
                self.counters["pressure_open"] += 1
                return (f"pressure-open: pressure input at {adc} counts (the ground rail) for "
                        f"{now - self._open_since:.2f} s: sensor disconnected?")
        else:
            self._open_since = None
        if self.frozen_s > 0.0 and self._still.step(now, adc, duty_pct) >= self.frozen_s:
            self.counters["pressure_frozen"] += 1
            return (f"pressure-frozen: pressure input at {adc} counts unchanged for {now - self._still.since:.1f} s "
                    f"while the duty moved {self._still.lo:.0f}..{self._still.hi:.0f} %")
        return ""
