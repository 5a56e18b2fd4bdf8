"""Per-finger scalar filters against the PWM vibration, and the contact detector.

The valves are switched by PWM; the ripple shakes the finger and shows up on
the FSR and the flex sensor (paper, section VI-A). These filters run on every
sensor frame in the force-estimator, one instance per finger and per signal.

- `Ema`: first-order low-pass y += alpha (x - y), alpha = 1 - exp(-dt / tau),
  tau = 1 / (2 pi f_c). Its group delay at frequencies well below f_c is tau
  (8 Hz -> 19.9 ms). With variable dt (frame timestamps) alpha is recomputed
  per sample, so the time constant holds whatever the frame rate.
- `MovingAverage`: mean of the last N samples; delay (N - 1) / 2 samples
  (N = 4 at 60 Hz -> 25 ms). Sample based: it ignores dt.
- `PassThrough`: no filtering, no delay.

All filters start at the first sample (no ramp from zero) and accept
`update(x, dt_s=None)`; dt_s None or not positive means the nominal period.
`make_filter(estimator_section, sample_hz)` picks one from the hand config.
"""

from __future__ import annotations

import math
from collections import deque

BOARD_US_WRAP = 1 << 32  # board_us is an unsigned 32-bit microsecond counter (wraps every 71.6 min)


class PassThrough:
    kind = "none"

    def __init__(self, *_a, **_k):
        self.value: float | None = None

    @property
    def delay_s(self) -> float:
        return 0.0

    def reset(self) -> None:
        self.value = None

    def update(self, x: float, dt_s: float | None = None) -> float:
        self.value = x
        return x

    def describe(self) -> str:
        return "none (no filter, no delay)"


class Ema:
    """First-order low-pass (exponential moving average) with cutoff `cutoff_hz`."""

    kind = "ema"

    def __init__(self, cutoff_hz: float, sample_hz: float):
        if not cutoff_hz > 0 or not sample_hz > 0:
            raise ValueError(f"EMA needs cutoff_hz > 0 and sample_hz > 0, got {cutoff_hz}, {sample_hz}")
        self.cutoff_hz = float(cutoff_hz)
        self.sample_hz = float(sample_hz)
        self.tau_s = 1.0 / (2.0 * math.pi * self.cutoff_hz)
        self.nominal_dt_s = 1.0 / self.sample_hz
        self.alpha_nominal = self.alpha(self.nominal_dt_s)
        self.value: float | None = None

    def alpha(self, dt_s: float) -> float:
        return 1.0 - math.exp(-dt_s / self.tau_s)

    @property
    def delay_s(self) -> float:
        """Group delay at low frequency: tau = 1 / (2 pi f_c)."""
        return self.tau_s

    def reset(self) -> None:
        self.value = None

    def update(self, x: float, dt_s: float | None = None) -> float:
        y = self.value
        if y is None:
            self.value = x
            return x
        a = self.alpha_nominal if dt_s is None or dt_s <= 0.0 else 1.0 - math.exp(-dt_s / self.tau_s)
        y += a * (x - y)
        self.value = y
        return y

    def describe(self) -> str:
        return f"ema {self.cutoff_hz:g} Hz (tau = group delay {self.tau_s * 1e3:.1f} ms)"


class MovingAverage:
    """Mean of the last `n` samples (fewer while it fills)."""

    kind = "moving_average"
    _RESUM_EVERY = 4096  # recompute the running sum now and then against float drift

    def __init__(self, n: int, sample_hz: float):
        if int(n) < 1 or not sample_hz > 0:
            raise ValueError(f"moving average needs n >= 1 and sample_hz > 0, got {n}, {sample_hz}")
        self.n = int(n)
        self.sample_hz = float(sample_hz)
        self._buf: deque[float] = deque(maxlen=self.n)
        self._sum = 0.0
        self._k = 0
        self.value: float | None = None

    @property
    def delay_s(self) -> float:
        """(N - 1) / 2 samples at the nominal rate."""
        return 0.5 * (self.n - 1) / self.sample_hz

    def reset(self) -> None:
        self._buf.clear()
        self._sum = 0.0
        self._k = 0
        self.value = None

    def update(self, x: float, dt_s: float | None = None) -> float:
        buf = self._buf
        if len(buf) == self.n:
            self._sum -= buf[0]
        buf.append(x)
        self._sum += x
        self._k += 1
        if self._k >= self._RESUM_EVERY:
            self._k = 0
            self._sum = math.fsum(buf)
        y = self._sum / len(buf)
        # the running sum drifts by ulps (a free finger at exactly 0 N read -4.7e-16):
        # a mean never leaves the range of what it averages
        lo, hi = min(buf), max(buf)
        y = lo if y < lo else hi if y > hi else y
        self.value = y
        return y

    def describe(self) -> str:
        return f"moving_average N={self.n} (delay {(self.n - 1) / 2:g} samples = {self.delay_s * 1e3:.1f} ms)"


def make_filter(est, sample_hz: float):
    """A new filter from a config.EstimatorSection (`filter`, `filter_cutoff_hz`, `moving_average_n`)."""
    kind = est.filter
    if kind == "none":
        return PassThrough()
    if kind == "ema":
        return Ema(est.filter_cutoff_hz, sample_hz)
    if kind == "moving_average":
        return MovingAverage(est.moving_average_n, sample_hz)
    raise ValueError(f"estimator.filter {kind!r} is not one of none, ema, moving_average")


class FrameClock:
    """dt between frames from the board's microsecond counter (wrap-safe), else nominal.

    A dt that is zero, negative after unwrapping, or longer than `max_gap_s`
    (board reset, reconnect) gives the nominal period: the filter then neither
    freezes nor jumps.
    """

    def __init__(self, sample_hz: float, max_gap_s: float = 1.0):
        self.nominal_dt_s = 1.0 / float(sample_hz)
        self.max_gap_s = float(max_gap_s)
        self._last_us: int | None = None
        self.irregular = 0  # frames that fell back to the nominal period (after the first)

    def reset(self) -> None:
        self._last_us = None

    def dt(self, board_us: int) -> float:
        last = self._last_us
        self._last_us = board_us
        if last is None:
            return self.nominal_dt_s
        d = ((board_us - last) % BOARD_US_WRAP) * 1e-6
        if d <= 0.0 or d > self.max_gap_s:
            self.irregular += 1
            return self.nominal_dt_s
        return d


class ContactDetector:
    """Contact flag with hysteresis: on when F > on_n, off when F < off_n."""

    def __init__(self, on_n: float, off_n: float):
        if off_n > on_n:
            raise ValueError(f"contact_off_n ({off_n}) must be <= contact_on_n ({on_n})")
        self.on_n = float(on_n)
        self.off_n = float(off_n)
        self.contact = False
        self.transitions = 0

    def reset(self) -> None:
        self.contact = False

    def update(self, force_n: float) -> bool:
        c = self.contact
        if not c and force_n > self.on_n:
            self.contact = c = True
            self.transitions += 1
        elif c and force_n < self.off_n:
            self.contact = c = False
            self.transitions += 1
        return c
