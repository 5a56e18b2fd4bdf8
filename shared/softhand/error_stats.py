"""Statistics of single-reading estimation errors: block-bootstrap intervals, paired comparisons, noise floors.

Pure numpy. Consecutive readings of one hold are correlated (the estimator's filter, the valve ripple), so
intervals resample blocks, and a max over N readings is judged against the number of independent ones
(decision 0026).
"""

from __future__ import annotations

import math

import numpy as np


def error_stats(err, block: int = 30, n_boot: int = 2000, seed: int = 1, level: float = 0.95) -> dict:
    """RMS, max |e|, p95 |e| of single-reading errors, RMS and max with moving-block bootstrap intervals.

    Successive readings are correlated (filters, hysteresis, a hold's bias), so blocks of `block`
    readings (0.5 s at 60 Hz) are resampled, circularly, not single readings. The max's interval is
    the bootstrap of a maximum: its upper end never exceeds the sample max, so read it as the spread
    between resamples, not as a bound on a longer run.
    """
    e = np.abs(np.asarray(err, dtype=float).reshape(-1))
    e = e[np.isfinite(e)]
    if not e.size:
        return {"n": 0}
    n = e.size
    b = max(1, min(int(block), n))
    k = int(math.ceil(n / b))
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, n, size=(n_boot, k))
    idx = (starts[:, :, None] + np.arange(b)[None, None, :]).reshape(n_boot, -1)[:, :n] % n
    s = e[idx]
    rms_b = np.sqrt(np.mean(s ** 2, axis=1))
    max_b = np.max(s, axis=1)
    lo, hi = 100.0 * (1.0 - level) / 2.0, 100.0 * (1.0 + level) / 2.0
    return {"n": int(n), "rms_n": float(np.sqrt(np.mean(e ** 2))), "max_n": float(np.max(e)),
            "p95_n": float(np.percentile(e, 95)),
            "rms_ci95_n": [float(np.percentile(rms_b, lo)), float(np.percentile(rms_b, hi))],
            "max_ci95_n": [float(np.percentile(max_b, lo)), float(np.percentile(max_b, hi))]}


def paired_difference(err_a, err_b, block: int = 30, n_boot: int = 2000, seed: int = 1, level: float = 0.95) -> dict:
    """Model a against model b on the SAME readings: RMS(a) - RMS(b) and max(a) - max(b), with
    intervals from one moving-block bootstrap that resamples both alike (so the readings' shared
    difficulty cancels), and the word: `lower` / `higher` when the interval excludes 0, else
    `indistinguishable`."""
    a = np.abs(np.asarray(err_a, dtype=float).reshape(-1))
    b = np.abs(np.asarray(err_b, dtype=float).reshape(-1))
    if a.shape != b.shape or not a.size:
        raise ValueError(f"paired errors need the same readings, got {a.size} and {b.size}")
    n = a.size
    bl = max(1, min(int(block), n))
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, n, size=(n_boot, int(math.ceil(n / bl))))
    idx = (starts[:, :, None] + np.arange(bl)[None, None, :]).reshape(n_boot, -1)[:, :n] % n
    d_rms = np.sqrt(np.mean(a[idx] ** 2, axis=1)) - np.sqrt(np.mean(b[idx] ** 2, axis=1))
    d_max = np.max(a[idx], axis=1) - np.max(b[idx], axis=1)
    lo, hi = 100.0 * (1.0 - level) / 2.0, 100.0 * (1.0 + level) / 2.0

    def word(ci):
        return "lower" if ci[1] < 0.0 else "higher" if ci[0] > 0.0 else "indistinguishable"

    rms_ci = [float(np.percentile(d_rms, lo)), float(np.percentile(d_rms, hi))]
    max_ci = [float(np.percentile(d_max, lo)), float(np.percentile(d_max, hi))]
    return {"rms_diff_n": float(np.sqrt(np.mean(a ** 2)) - np.sqrt(np.mean(b ** 2))), "rms_diff_ci95_n": rms_ci,
            "rms_word": word(rms_ci), "max_diff_n": float(np.max(a) - np.max(b)), "max_diff_ci95_n": max_ci,
            "max_word": word(max_ci)}


def prob_max_below(limit_n: float, sigma_n: float, n_independent: float) -> float:
    """P(max |e| <= limit over n independent zero-mean Gaussian errors of std sigma): (2 Phi(l/s) - 1)^n."""
    if not sigma_n > 0.0:
        return 1.0
    p1 = math.erf(limit_n / (sigma_n * math.sqrt(2.0)))
    return float(p1 ** n_independent)


def median_max_abs(sigma_n: float, n_independent: float) -> float:
    """The median of max |e| over n independent zero-mean Gaussian errors of std sigma."""
    from statistics import NormalDist

    return float(sigma_n * NormalDist().inv_cdf(0.5 * (1.0 + 0.5 ** (1.0 / n_independent))))


def effective_n(err, max_lag: int = 200) -> float:
    """Independent readings a correlated series is worth: n / (1 + 2 sum of its autocorrelations),
    summed until the first non-positive one (a standard, conservative estimate)."""
    e = np.asarray(err, dtype=float).reshape(-1)
    e = e[np.isfinite(e)] - np.mean(e[np.isfinite(e)])
    n = e.size
    v = float(e @ e)
    if n < 3 or v <= 0.0:
        return float(n)
    tau = 1.0
    for lag in range(1, min(max_lag, n - 1)):
        r = float(e[:-lag] @ e[lag:]) / v
        if r <= 0.0:
            break
        tau += 2.0 * r
    return n / tau
