"""Contact-quality signals from one finger's estimate: incipient slip and the object's stiffness.

Pure (no bus, no clock of their own: every update takes the sample's time `t_s`), so the
force-estimator runs them per frame and unit tests drive them on a fake clock.

Slip (`SlipDetector`). A grasped object that starts to slide, or is about to (the load nears
the friction limit during a lift or a shake), pulls on the fingers along their surface; on a
finger that points down that load opens the finger (docs/sim.md, "Inertial load on the
fingers"), so the contact force falls while the valve duty, hence the chamber pressure, stays
where it was. A controller lowering the force lowers the pressure first. The detector
therefore flags, while in contact:
  * a fast drop of the contact force: more than `drop_n` within `window_s`, while the
    pressure did not fall by more than `pressure_band_kpa` over the same window; or
  * a bend change of more than `bend_change_deg` between the window's halves (their means) at a
    steady pressure (the finger moves although its drive does not).
The flag is held for `hold_s` after the last detection (a 50 Hz client polling the latest
state cannot miss it) and every new episode increments `events`; `rate_n_s` is the force's
drop rate over the window (N/s, positive when the force falls, least squares).

Stiffness (`StiffnessProbe`), the paper's hardness method (section VI-E) made online: from the
first contact on, bend is fitted against contact force by least squares (force is the well-spread
regressor, as in the hardness experiment); the compliance (deg/N) and its standard error give
a stiffness and a conservative stiffness (compliance + 2 standard errors), so a noisy fit errs
towards "soft", i.e. towards a lower force limit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SlipParams:
    """Thresholds of the slip detector; the sources are beside each value."""

    #: shorter than a shake pulse (80-200 ms, docs/sim.md) and than the force loop's response (t63 ~0.5 s,
    #: docs/control.md), so a load pulse shows before the PI has answered it; 6 samples at 60 Hz
    window_s: float = 0.1
    #: the estimate's sample-to-sample noise after the 2-sample average is ~0.01 N (0.5 ADC counts, ~5 mN/count
    #: near 0.5 N) and the hysteresis / creep of the strip move it by percent over seconds, not 100 ms:
    #: 0.05 N within 0.1 s (0.5 N/s) is several noise widths and ~10 % of the lowest grasp force
    drop_n: float = 0.05
    #: the line pressure ripples 6-10 kPa peak to peak at the PWM's 30 Hz (docs/sim.md); two consecutive
    #: samples at 60 Hz average it out. A fall of more than this is the drive's doing: at k_p ~0.07 N/kPa
    #: (chamber area x offset / contact arm, docs/sim.md) 0.5 kPa lowers the force by 0.035 N, less than drop_n
    pressure_band_kpa: float = 0.5
    #: the flex sensor's noise (~1.4 deg per frame: 1.5 counts of valve-switching noise) and its 4 deg play:
    #: a bend change of more than this within the window at a steady drive is movement
    bend_change_deg: float = 3.0
    #: the flag is held this long after the last detection
    hold_s: float = 0.25
    #: at least this many samples in the window before anything is judged
    min_samples: int = 4


@dataclass
class SlipOut:
    slip: bool
    rate_n_s: float
    events: int


def window_stats(h, force_n: float) -> tuple[float, float, float, float]:
    """(rate, drop, dp, moved) of the window `h` of (t, force, bend, pressure), in two passes and no copies: the
    estimator runs this per finger per frame over 6 samples at 60 Hz and 100 at 1 kHz (the list-building
    version took 15-50 µs a call, a third of hand-core's frame at 1 kHz). The same sums in the same order as
    that version's least squares and half-window means, so the same results to the bit (tests/test_slip.py).

    rate: the force's least-squares drop rate (N/s); drop: from the window's peak to `force_n`; dp: the
    pressure's change from the mean of the first two samples to the mean of the last two (nan if any is
    nan); moved: |mean bend of the second half - mean bend of the first half|."""
    n = len(h)
    half = n // 2
    st = sf = ba = bb = 0.0
    fmax = -math.inf
    for k, (t, f, b, _) in enumerate(h):
        st += t
        sf += f
        if f > fmax:
            fmax = f
        if k < half:
            ba += b
        else:
            bb += b
    mt, my = st / n, sf / n
    sxx = sxy = 0.0
    for t, f, _, _ in h:
        d = t - mt
        sxx += d ** 2
        sxy += d * (f - my)
    rate = -(sxy / sxx) if sxx > 0.0 else -0.0
    p0, p1, p2, p3 = h[0][3], h[1][3], h[-2][3], h[-1][3]
    fin = math.isfinite
    dp = (p2 + p3) / 2.0 - (p0 + p1) / 2.0 if fin(p0) and fin(p1) and fin(p2) and fin(p3) else math.nan
    moved = abs(bb / (n - half) - ba / half)
    return rate, fmax - force_n, dp, moved


class SlipDetector:
    """Incipient slip of one finger (see the module docstring). `update` once per sample."""

    def __init__(self, params: SlipParams | None = None):
        self.p = params or SlipParams()
        self._hist: deque[tuple[float, float, float, float]] = deque()
        self._last_hit = -math.inf
        self._flag = False
        self.events = 0

    def reset(self) -> None:
        self._hist.clear()
        self._last_hit = -math.inf
        self._flag = False

    def update(self, t_s: float, force_n: float, bend_deg: float, pressure_kpa: float, contact: bool) -> SlipOut:
        p = self.p
        if not (math.isfinite(t_s) and math.isfinite(force_n) and math.isfinite(bend_deg)):
            return SlipOut(self._held(t_s), 0.0, self.events)
        if not math.isfinite(pressure_kpa):
            pressure_kpa = math.nan
        h = self._hist
        if h and t_s < h[-1][0]:  # time went back (a new clock): start again
            h.clear()
        h.append((t_s, force_n, bend_deg, pressure_kpa))
        while h and h[0][0] < t_s - p.window_s - 1e-9:
            h.popleft()
        rate = 0.0
        hit = False
        if contact and len(h) >= p.min_samples and t_s - h[0][0] >= 0.5 * p.window_s:
            rate, drop, dp, moved = window_stats(h, force_n)
            fast_drop = drop > p.drop_n and rate > p.drop_n / p.window_s
            # the force fell while the pressure did not (a vent or a lower set-point lowers the pressure first);
            # the bend moved while the pressure stood still
            hit = (fast_drop and dp > -p.pressure_band_kpa) or (moved > p.bend_change_deg and abs(dp) < p.pressure_band_kpa)
        elif not contact:
            h.clear()
            h.append((t_s, force_n, bend_deg, pressure_kpa))
        if hit:
            if not self._held(t_s):
                self.events += 1
            self._last_hit = t_s
        return SlipOut(self._held(t_s), rate, self.events)

    def _held(self, t_s: float) -> bool:
        return t_s - self._last_hit <= self.p.hold_s


# ---------------------------------------------------------------- stiffness


@dataclass
class Stiffness:
    """The result of a press: compliance (deg/N) with its standard error, stiffness (N/deg)."""

    n: int
    force_rise_n: float
    compliance_deg_per_n: float
    compliance_se_deg_per_n: float
    bend_at_contact_deg: float

    @property
    def stiffness_n_per_deg(self) -> float:
        c = self.compliance_deg_per_n
        return 1.0 / c if c > 0.0 else math.inf

    @property
    def stiffness_low_n_per_deg(self) -> float:
        """Conservative: the stiffness at compliance + 2 standard errors (towards soft)."""
        c = self.compliance_deg_per_n + 2.0 * self.compliance_se_deg_per_n
        return 1.0 / c if c > 0.0 else math.inf

    def to_dict(self) -> dict:
        f = (lambda x: None if not math.isfinite(x) else round(float(x), 5))  # noqa: E731
        return {"n": self.n, "force_rise_n": f(self.force_rise_n), "compliance_deg_per_n": f(self.compliance_deg_per_n),
                "compliance_se_deg_per_n": f(self.compliance_se_deg_per_n),
                "stiffness_n_per_deg": f(self.stiffness_n_per_deg),
                "stiffness_low_n_per_deg": f(self.stiffness_low_n_per_deg),
                "bend_at_contact_deg": f(self.bend_at_contact_deg)}


def fit_compliance(force_n, bend_deg) -> Stiffness | None:
    """Least-squares bend = a + c * force; None with fewer than 5 samples or no force spread."""
    f = np.asarray(force_n, float)
    b = np.asarray(bend_deg, float)
    ok = np.isfinite(f) & np.isfinite(b)
    f, b = f[ok], b[ok]
    n = int(f.size)
    if n < 5 or np.ptp(f) <= 0.0:
        return None
    fm = f.mean()
    sxx = float(np.sum((f - fm) ** 2))
    c = float(np.sum((f - fm) * (b - b.mean())) / sxx)
    a = float(b.mean() - c * fm)
    res = b - (a + c * f)
    s2 = float(np.sum(res ** 2) / (n - 2)) if n > 2 else 0.0
    se = math.sqrt(s2 / sxx)
    return Stiffness(n, float(f.max() - f.min()), c, se, float(b[0]))


class StiffnessProbe:
    """Collects (force, bend) from the first contact on; `result()` fits them (fit_compliance)."""

    def __init__(self, contact_on_n: float, max_samples: int = 600):
        self.contact_on_n = contact_on_n
        self.max_samples = max_samples
        self.force: list[float] = []
        self.bend: list[float] = []
        self.touched = False

    def update(self, force_n: float, bend_deg: float, contact: bool) -> None:
        if not self.touched:
            self.touched = bool(contact and force_n >= self.contact_on_n)
        if self.touched and len(self.force) < self.max_samples:
            self.force.append(float(force_n))
            self.bend.append(float(bend_deg))

    def result(self) -> Stiffness | None:
        return fit_compliance(self.force, self.bend)
