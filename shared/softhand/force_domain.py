"""The force domain of the internal-force families (F^beta, conductance-like) and the branch tracker
(loading / unloading through a play on the bend): the pure pieces softhand.force_models builds on."""

from __future__ import annotations

import numpy as np


def to_domain(force_n, beta: float):
    """Force -> the fitted domain: F^beta (conductance-like for beta < 1), F for beta = 1."""
    f = np.maximum(np.asarray(force_n, dtype=float), 0.0)
    return f if beta == 1.0 else f ** beta


def from_domain(d, beta: float):
    """Inverse of to_domain, signed: a negative difference maps to a negative force."""
    d = np.asarray(d, dtype=float)
    return d if beta == 1.0 else np.sign(d) * np.abs(d) ** (1.0 / beta)


def _from_domain_scalar(d: float, inv_beta: float) -> float:
    if inv_beta == 1.0:
        return d
    return d ** inv_beta if d >= 0.0 else -((-d) ** inv_beta)


class BranchTracker:
    """Play operator on the bend: `unloading` turns on once the bend fell `deadband` below its peak."""

    __slots__ = ("deadband", "ref", "unloading")

    def __init__(self, deadband_deg: float):
        self.deadband = float(deadband_deg)
        self.ref: float | None = None
        self.unloading = False

    def update(self, bend_deg: float) -> bool:
        r = self.ref
        if r is None:
            self.ref = bend_deg
        elif bend_deg > r:
            self.ref = bend_deg
            self.unloading = False
        elif bend_deg < r - self.deadband:
            self.ref = bend_deg + self.deadband
            self.unloading = True
        return self.unloading


def branch_labels(bend_deg, deadband_deg: float) -> np.ndarray:
    """Per-sample `unloading` flags of a bend series, exactly as the estimator's tracker sets them."""
    tr = BranchTracker(deadband_deg)
    return np.array([tr.update(float(b)) for b in np.asarray(bend_deg, dtype=float)], dtype=bool)
