"""Corrections of an internal-force model from reference presses (`softhand calibrate --scale`).

The scale correction (per-part gain, pre-load, F_i share, creep, FSR hysteresis through a play on
ln F_m) and the valve pressure as a second regressor (decision 0026): in a quasi-static hold the
actuator's torque balance makes the contact force proportional to the pressure above the one that
holds the same bend in free space, `F_obj ~ k (P - P_free(bend))`; the board reads the line pressure,
ahead of the chamber on a ramp, so P_free is fitted through a first-order lag. Pure numpy; used by
softhand.force_models (docs/decisions/0023, 0026).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import fitting


def _check_xy(bend_deg, force_n) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(bend_deg, dtype=float).reshape(-1)
    y = np.asarray(force_n, dtype=float).reshape(-1)
    if x.shape != y.shape:
        raise ValueError(f"bend_deg has {x.size} values but force_n has {y.size}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("non-finite value(s) (NaN/inf) in the calibration data")
    return x, y

# ------------------------------------------------------------------ reference (scale) correction


@dataclass
class ScaleFit:
    gain: float
    offset_n: float
    internal_gain: float
    creep_per_decade: float
    n: int
    rms_before_n: float
    rms_after_n: float
    fsr_hyst: float = 0.0
    fsr_hyst_span: float = 0.0
    pressure_gain_n_per_kpa: float = 0.0


CREEP_GRID = tuple(i * 0.01 for i in range(0, 16))  # 0 .. 15 % per decade
HYST_GRID = tuple(i * 0.02 for i in range(0, 11))  # 0 .. 20 % over-reading on the unloading branch
HYST_SPANS = (0.05, 0.1, 0.2, 0.4, 0.8)  # the fall of ln F_m that crosses fully to unloading


class LogPlay:
    """Rate-independent FSR hysteresis state u in 0..1 (Preisach-like play on ln F_m).

    u rises as the reading falls (by -d ln F / span) and falls as it rises: 0 on the loading
    branch, 1 fully on the unloading branch, where a strip over-reads. Resets below 0.05 N.
    """

    __slots__ = ("span", "prev", "u")

    def __init__(self, span: float):
        self.span = float(span)
        self.prev: float | None = None
        self.u = 0.0

    def update(self, f_m: float) -> float:
        if not f_m > 0.05:
            self.prev, self.u = None, 0.0
            return 0.0
        lf = math.log(f_m)
        if self.prev is not None:
            u = self.u - (lf - self.prev) / self.span
            self.u = 0.0 if u < 0.0 else 1.0 if u > 1.0 else u
        self.prev = lf
        return self.u


def hysteresis_series(f_m, span: float) -> np.ndarray:
    lp = LogPlay(span)
    return np.array([lp.update(float(f)) for f in np.asarray(f_m, dtype=float)])


def fit_scale_correction(raw_n, internal_n, load_s, reference_n, min_n: int = 20,
                         hyst_u: dict | None = None, pressure_q_kpa=None) -> ScaleFit:
    """Least squares of the reference on (raw, F_i, 1) in contact, creep and hysteresis on a grid.

    raw_n: the uncorrected family estimate per reading; internal_n: the F_i it subtracted; load_s:
    time since that contact began; reference_n: the scale at the same moment; hyst_u: {span: the
    LogPlay state per reading} to fit the unloading over-reading (None: none); pressure_q_kpa:
    P - P_free(bend) per reading, one more column (the `+pressure` correction; None: none).
    Readings whose reference is below 0.2 N are left out (touching: the strip's actuation
    threshold decides there).
    """
    raw = np.asarray(raw_n, dtype=float)
    fi = np.maximum(np.asarray(internal_n, dtype=float), 0.0)
    ts = np.asarray(load_s, dtype=float)
    ref = np.asarray(reference_n, dtype=float)
    q = None if pressure_q_kpa is None else np.asarray(pressure_q_kpa, dtype=float)
    ok = np.isfinite(raw) & np.isfinite(fi) & np.isfinite(ref) & np.isfinite(ts) & (ref > 0.2) & (raw > 0.0)
    if q is not None:
        ok &= np.isfinite(q)
    n = int(ok.sum())
    if n < min_n:
        raise ValueError(f"scale correction: {n} usable reference readings (need {min_n})")
    raw, fi, ts, ref = raw[ok], fi[ok], ts[ok], ref[ok]
    q = None if q is None else q[ok]
    hyst = {0.0: np.zeros(n)} if not hyst_u else {sp: np.asarray(u, dtype=float)[ok] for sp, u in hyst_u.items()}
    rms_before = float(np.sqrt(np.mean((raw - ref) ** 2)))
    use_h = np.ptp(fi) >= 0.02  # only identify h when F_i varies over the presses; else it is the offset
    best = None
    for span, u in hyst.items():
        for a in (HYST_GRID if hyst_u else (0.0,)):
            if a > 0.0 and not u.any():
                continue
            r = raw / (1.0 + a * u)
            cols = [r, np.ones_like(r)] + ([fi] if use_h else []) + ([q] if q is not None else [])
            X = np.column_stack(cols)
            for c in CREEP_GRID:
                k = 1.0 + c * np.log10(1.0 + ts)
                # ref * k = g r + offset + h fi: linear in g, offset, h for fixed a, span, c
                w, *_ = np.linalg.lstsq(X, ref * k, rcond=None)
                rms = float(np.sqrt(np.mean(((X @ w) / k - ref) ** 2)))
                if best is None or rms < best[0] - 1e-9:
                    best = (rms, c, w, a, span)
    rms, c, w, a, span = best
    return ScaleFit(float(w[0]), float(w[1]), float(w[2]) if use_h else 0.0, float(c), n, rms_before, rms,
                    float(a), float(span) if a > 0.0 else 0.0, float(w[-1]) if q is not None else 0.0)


@dataclass
class PressureFit:
    """P_free(bend) in kPa on a given scaled bend basis, the degree by BIC, the line-to-chamber lag."""

    degree: int
    coeffs: list[float]
    bic: list[float]
    residual_std_kpa: float
    n: int
    tau_s: float = 0.0


PRESSURE_TAUS_S = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.45, 0.7)  # line -> restriction -> chamber: tens to hundreds of ms


def lag_series(pressure_kpa, t_s, tau_s: float) -> np.ndarray:
    """First-order lag of a sampled pressure (the evaluator's, vectorised over a recording)."""
    p = np.asarray(pressure_kpa, dtype=float).reshape(-1)
    if tau_s <= 0.0 or p.size == 0:
        return p.copy()
    dt = np.diff(np.asarray(t_s, dtype=float).reshape(-1), prepend=float(np.asarray(t_s).reshape(-1)[0]))
    a = 1.0 - np.exp(-np.maximum(dt, 0.0) / tau_s)
    out = np.empty_like(p)
    acc = p[0]
    for j in range(p.size):
        acc += (p[j] - acc) * a[j]
        out[j] = acc
    return out


def fit_pressure_free(bend_deg, pressure_kpa, x_offset_deg: float, x_scale_deg: float,
                      max_degree: int = 8, t_s=None, taus_s=PRESSURE_TAUS_S) -> PressureFit:
    """The pressure that holds each bend in free space: least squares on the free-space ramps.

    On the basis of the force model it joins (x_offset_deg, x_scale_deg), so one clamped `u`
    serves both polynomials per frame. The board reads the valve's line pressure, which on a ramp
    runs ahead of the chamber behind its restriction: with the sample times `t_s`, the line
    pressure is lagged by each tau of `taus_s` and the tau whose P_free fits tightest (residual
    std) is kept. The silicone's hysteresis scatters around P_free; it is not part of it.
    """
    if t_s is None:
        return _fit_pressure_free(bend_deg, pressure_kpa, x_offset_deg, x_scale_deg, max_degree)
    fits = [_fit_pressure_free(bend_deg, lag_series(pressure_kpa, t_s, tau), x_offset_deg, x_scale_deg,
                               max_degree, tau) for tau in taus_s]
    return min(fits, key=lambda f: f.residual_std_kpa)


def _fit_pressure_free(bend_deg, pressure_kpa, x_offset_deg, x_scale_deg, max_degree, tau_s=0.0) -> PressureFit:
    x, y = _check_xy(bend_deg, pressure_kpa)
    if not x_scale_deg > 0.0:
        raise ValueError(f"x_scale_deg {x_scale_deg} must be > 0")
    if x.size < max_degree + 2:
        raise ValueError(f"need at least {max_degree + 2} free-space samples for P_free, got {x.size}")
    V = np.vander((x - x_offset_deg) / x_scale_deg, max_degree + 1, increasing=True)
    var_floor = (1e-12 * max(float(np.max(np.abs(y))), 1e-12)) ** 2
    bics, fits = [], []
    for d in range(max_degree + 1):
        w, *_ = np.linalg.lstsq(V[:, : d + 1], y, rcond=None)
        rss = float(np.sum((y - V[:, : d + 1] @ w) ** 2))
        bics.append(fitting.bic_gaussian(rss, x.size, d + 2, var_floor))
        fits.append((w, rss))
    best = int(np.argmin(bics))
    w, rss = fits[best]
    return PressureFit(best, [float(c) for c in w], bics, math.sqrt(rss / max(x.size - best - 1, 1)), int(x.size),
                       float(tau_s))
