"""Internal-force model families beyond the paper's polynomial, their fits, evaluation and gates.

The paper's estimate is `F_c = F_m - P(bend)` (softhand.fitting, family `paper`). On a real
strip FSR that static subtraction carries three errors the families here address
(docs/decisions/0023, docs/estimation.md section 6):

- **Two contacts on one strip add conductances, not forces.** The bent layers touching and the
  object pressing are two contact patches in parallel: their conductances add. The FSR's law
  `R ~ F^-beta` (beta from the hand config's power law) makes conductance ~ `F^beta`, so the
  `conductance` families fit `P(bend)` to `F_m^beta` in free space and subtract there:
  `F_c = (F_m^beta - P(bend))^(1/beta)`.
- **Hysteresis of the bend sensor and of the layers.** The `branches` families fit a loading and
  an unloading polynomial; the branch follows the bend's direction of travel through a play
  (backlash) of `branch_deadband_deg`, so ripple does not flip it.
- **Per-part gain, pre-load, the strip flattened by the load, creep, FSR hysteresis.** From presses
  on a reference scale (`softhand calibrate --scale`): in contact
  `F_c = (g raw / (1 + a u) + offset + h F_i) / (1 + c log10(1 + t_load))`, where `raw` is the
  family's subtraction, `F_i` the internal force it subtracted, `t_load` the time since the contact
  began and `u` a rate-independent play on ln F_m (`LogPlay`: 0 loading, 1 unloading). Fitted by
  least squares on the scale readings (a, its span and c on grids).
- **Pressure as a second regressor** (`+pressure`, decision 0026). The valve pressure is on every
  sensor frame. In a quasi-static hold the actuator's torque balance makes the contact force
  proportional to the pressure above the one that holds the same bend in free space:
  `F_obj ~ k (P - P_free(bend))`, an estimate that shares no FSR error. `P_free` is a BIC
  polynomial of bend fitted on the free-space ramps; `k q` (q = P - P_free) is one more column of
  the scale correction's least squares, so the fit weighs the strip and the pressure by what each
  explains on the reference readings.

Everything is pure: numpy for fits, scalar Python for the per-frame path (`ModelEvaluator`).
No simulator parameter is read anywhere: beta comes from the hand config's FSR law, the rest is fitted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import fitting
from .contract import CalibrationModel, ModelFamily
from .error_stats import effective_n, error_stats, median_max_abs, paired_difference, prob_max_below  # noqa: F401

# the reference (scale) correction and the pressure regressor: softhand.force_corrections
from .force_corrections import (  # noqa: F401
    CREEP_GRID,
    HYST_GRID,
    HYST_SPANS,
    PRESSURE_TAUS_S,
    LogPlay,
    PressureFit,
    ScaleFit,
    _check_xy,
    _fit_pressure_free,
    fit_pressure_free,
    fit_scale_correction,
    hysteresis_series,
    lag_series,
)
from .force_domain import BranchTracker, _from_domain_scalar, branch_labels, from_domain, to_domain  # noqa: F401

BRANCHED = (ModelFamily.BRANCHES.value, ModelFamily.CONDUCTANCE_BRANCHES.value)
CONDUCTANCE = (ModelFamily.CONDUCTANCE.value, ModelFamily.CONDUCTANCE_BRANCHES.value)
DEFAULT_DEADBAND_DEG = 1.0  # play of the branch selector: above the flex noise (~0.3 deg), below a ramp's travel


def family_of(model) -> str:
    return str(getattr(model, "family", None) or "paper")


def model_name(model) -> str:
    """`<family>`, with a per-part correction from the scale `<family>+scale`, with the pressure
    regressor in that correction `<family>+pressure` (reports, files)."""
    if getattr(model, "pressure_coeffs", None) is not None:
        return family_of(model) + "+pressure"
    return family_of(model) + ("+scale" if (getattr(model, "scale_n", None) or 0) > 0 else "")


def opt(model, name: str, default: float) -> float:
    """A model field that is nil in files written before decision 0023: its neutral value."""
    v = getattr(model, name, None)
    return default if v is None else float(v)


# ------------------------------------------------------------------ fitting


@dataclass
class FamilyFit:
    """One family's fit on free-space data (the degree by BIC within the family)."""

    family: str
    degree: int
    coeffs: list[float]
    coeffs_unloading: list[float] | None
    x_offset_deg: float
    x_scale_deg: float
    bic: list[float]
    r2: float  # in force units, on the training data
    residual_std_n: float  # in force units
    n: int
    bend_min_deg: float
    bend_max_deg: float
    fsr_exponent: float = 1.0
    branch_deadband_deg: float = 0.0
    gain: float = 1.0
    offset_n: float = 0.0
    internal_gain: float = 0.0
    creep_per_decade: float = 0.0
    fsr_hyst: float = 0.0
    fsr_hyst_span: float = 0.0
    held_out_rms_n: float = -1.0
    scale_n: int = 0
    pressure_coeffs: list[float] | None = None  # P_free(bend) in kPa, the same scaled bend basis
    pressure_gain_n_per_kpa: float = 0.0
    pressure_tau_s: float = 0.0
    extra: dict = field(default_factory=dict)

    def to_model(self, finger: int, source: str = "", created_ns: int | None = None) -> CalibrationModel:
        return CalibrationModel(
            finger=int(finger), degree=int(self.degree), coeffs=[float(c) for c in self.coeffs],
            x_offset_deg=float(self.x_offset_deg), x_scale_deg=float(self.x_scale_deg),
            bic=[float(b) for b in self.bic], r2=float(max(min(self.r2, 1.0), -1e9)),
            residual_std_n=float(self.residual_std_n), n=int(self.n),
            bend_min_deg=float(self.bend_min_deg), bend_max_deg=float(self.bend_max_deg),
            created_ns=int(time.time_ns() if created_ns is None else created_ns), source=str(source)[:1024],
            family=self.family,
            coeffs_unloading=None if self.coeffs_unloading is None else [float(c) for c in self.coeffs_unloading],
            branch_deadband_deg=float(self.branch_deadband_deg), fsr_exponent=float(self.fsr_exponent),
            gain=float(self.gain), offset_n=float(self.offset_n), internal_gain=float(self.internal_gain),
            creep_per_decade=float(self.creep_per_decade),
            fsr_hyst=float(self.fsr_hyst) if self.fsr_hyst > 0.0 else None,
            fsr_hyst_span=float(self.fsr_hyst_span) if self.fsr_hyst > 0.0 else None,
            held_out_rms_n=float(self.held_out_rms_n) if self.held_out_rms_n >= 0.0 else None,
            scale_n=int(self.scale_n),
            pressure_coeffs=None if self.pressure_coeffs is None else [float(c) for c in self.pressure_coeffs],
            pressure_gain_n_per_kpa=float(self.pressure_gain_n_per_kpa) if self.pressure_coeffs is not None else None,
            pressure_tau_s=float(self.pressure_tau_s) if self.pressure_coeffs is not None else None,
        ).validate()




def fit_family(family: str, bend_deg, force_n, max_degree: int = 8, fsr_exponent: float = 0.8,
               deadband_deg: float = DEFAULT_DEADBAND_DEG) -> FamilyFit:
    """Fit one family to free-space (bend, F_m) data; the degree by BIC within the family.

    `paper` is softhand.fitting.fit_internal_force unchanged. The others fit in the domain F^beta
    (beta = fsr_exponent for the conductance families, 1 otherwise) and, for the branched ones,
    one polynomial per branch of the same degree (k = 2 (D + 1) + 1 in the BIC).
    """
    family = ModelFamily(family).value
    x, y = _check_xy(bend_deg, force_n)
    if family == ModelFamily.PAPER.value:
        r = fitting.fit_internal_force(x, y, max_degree)
        return FamilyFit(family, r.degree, r.coeffs, None, r.x_offset_deg, r.x_scale_deg, r.bic, r.r2,
                         r.residual_std_n, r.n, r.bend_min_deg, r.bend_max_deg)
    beta = float(fsr_exponent) if family in CONDUCTANCE else 1.0
    if not 0.1 <= beta <= 1.0:
        raise ValueError(f"fsr_exponent {beta} outside 0.1..1")
    branched = family in BRANCHED
    n = x.size
    need = (2 if branched else 1) * (max_degree + 1) + 1
    if n < need:
        raise ValueError(f"need at least {need} points for family {family} up to degree {max_degree}, got {n}")
    offset, scale = fitting.scaling(x)
    if not scale > 1e-9 * max(1.0, abs(offset)):
        raise ValueError(f"every bend value is {offset:g} deg: a zero bend range cannot fit F_i(bend)")
    u = (x - offset) / scale
    z = to_domain(y, beta)
    V = np.vander(u, max_degree + 1, increasing=True)
    unl = branch_labels(x, deadband_deg) if branched else np.zeros(n, dtype=bool)
    if branched and (unl.sum() < max_degree + 2 or (~unl).sum() < max_degree + 2):
        raise ValueError(f"family {family}: too few samples on one branch "
                         f"({int((~unl).sum())} loading, {int(unl.sum())} unloading)")
    var_floor = (1e-12 * max(float(np.max(np.abs(z))), 1e-12)) ** 2
    bics, fits = [], []
    for d in range(max_degree + 1):
        Vd = V[:, : d + 1]
        if branched:
            X = np.hstack([Vd * (~unl)[:, None], Vd * unl[:, None]])
        else:
            X = Vd
        w, *_ = np.linalg.lstsq(X, z, rcond=None)
        rss = float(np.sum((z - X @ w) ** 2))
        bics.append(fitting.bic_gaussian(rss, n, X.shape[1] + 1, var_floor))
        fits.append(w)
    best = int(np.argmin(bics))
    w = fits[best]
    c_load = [float(c) for c in w[: best + 1]]
    c_unl = [float(c) for c in w[best + 1:]] if branched else None
    # quality in force units: F_m against the model's free-space prediction
    pred_z = np.where(unl, V[:, : best + 1] @ (c_unl if branched else c_load), V[:, : best + 1] @ c_load)
    pred = np.maximum(from_domain(pred_z, beta), 0.0) if beta != 1.0 else pred_z
    res = y - pred
    rss_n = float(res @ res)
    tss = float(np.sum((y - y.mean()) ** 2))
    k = len(c_load) * (2 if branched else 1)
    return FamilyFit(family, best, c_load, c_unl, offset, scale, bics,
                     1.0 - rss_n / tss if tss > 0 else 1.0, math.sqrt(rss_n / max(n - k, 1)), n,
                     float(x.min()), float(x.max()), fsr_exponent=beta,
                     branch_deadband_deg=float(deadband_deg) if branched else 0.0)


# ------------------------------------------------------------------ evaluation


def _horner(rcoeffs: Sequence[float], u: float) -> float:
    acc = 0.0
    for c in rcoeffs:
        acc = acc * u + c
    return acc


class ModelEvaluator:
    """A model bound for the per-frame path, with the little state the families need.

    `__call__(f_m, bend, dt_s, pressure_kpa) -> (f_i, raw)`: the internal force it attributes (N) and
    the signed contact force before the clamp at 0 (`force_internal_n = f_m - raw` for the non-paper
    families, `f_i` exactly the paper's `P(bend)` for `paper`). `pressure_kpa` (filtered like the
    bend) is used by `+pressure` models only; a frame without one (NaN) adds no pressure term.
    """

    __slots__ = ("model", "family", "degree", "lo", "hi", "off", "inv_scale", "r_load", "r_unl", "beta",
                 "inv_beta", "tracker", "gain", "offset", "h", "creep", "load_s", "corrected", "on_n", "last_fi",
                 "hyst", "play", "r_press", "k_press", "tau_press", "p_lag")

    def __init__(self, model, contact_on_n: float = 0.15):
        self.model = model
        self.family = family_of(model)
        self.degree = int(model.degree)
        self.lo = float(model.bend_min_deg)
        self.hi = float(model.bend_max_deg)
        self.off = float(model.x_offset_deg)
        self.inv_scale = 1.0 / float(model.x_scale_deg)
        self.r_load = tuple(float(c) for c in reversed(model.coeffs))
        cu = getattr(model, "coeffs_unloading", None)
        self.r_unl = tuple(float(c) for c in reversed(cu)) if cu else None
        self.beta = opt(model, "fsr_exponent", 1.0)
        self.inv_beta = 1.0 / self.beta
        self.tracker = BranchTracker(opt(model, "branch_deadband_deg", 0.0)) if self.r_unl else None
        self.gain = opt(model, "gain", 1.0)
        self.offset = opt(model, "offset_n", 0.0)
        self.h = opt(model, "internal_gain", 0.0)
        self.creep = opt(model, "creep_per_decade", 0.0)
        self.hyst = opt(model, "fsr_hyst", 0.0)
        span = opt(model, "fsr_hyst_span", 0.0)
        self.play = LogPlay(span) if self.hyst > 0.0 and span > 0.0 else None
        pc = getattr(model, "pressure_coeffs", None)
        self.r_press = tuple(float(c) for c in reversed(pc)) if pc else None
        self.k_press = opt(model, "pressure_gain_n_per_kpa", 0.0) if pc else 0.0
        self.tau_press = opt(model, "pressure_tau_s", 0.0) if pc else 0.0
        self.p_lag = math.nan  # the line pressure through the fitted lag: the chamber's, as P_free knows it
        self.corrected = not (self.gain == 1.0 and self.offset == 0.0 and self.h == 0.0 and self.creep == 0.0
                              and self.play is None and self.k_press == 0.0)
        self.load_s = 0.0
        self.on_n = float(contact_on_n)
        self.last_fi = 0.0  # the internal force (N) of the last call, before any correction

    def internal_domain(self, bend_deg: float, unloading: bool) -> float:
        x = self.lo if bend_deg < self.lo else self.hi if bend_deg > self.hi else bend_deg
        u = (x - self.off) * self.inv_scale
        return _horner(self.r_unl if (unloading and self.r_unl) else self.r_load, u)

    def pressure_free(self, bend_deg: float) -> float:
        """P_free(bend): the pressure (kPa) that holds this bend in free space (0 without a pressure fit)."""
        if self.r_press is None:
            return 0.0
        x = self.lo if bend_deg < self.lo else self.hi if bend_deg > self.hi else bend_deg
        return _horner(self.r_press, (x - self.off) * self.inv_scale)

    def __call__(self, f_m: float, bend_deg: float, dt_s: float = 0.0,
                 pressure_kpa: float = math.nan) -> tuple[float, float]:
        unl = self.tracker.update(bend_deg) if self.tracker is not None else False
        if self.r_press is not None and pressure_kpa == pressure_kpa:
            pl = self.p_lag
            if pl != pl or self.tau_press <= 0.0:
                pl = pressure_kpa
            elif dt_s > 0.0:
                pl += (pressure_kpa - pl) * (1.0 - math.exp(-dt_s / self.tau_press))
            self.p_lag = pl
        p = self.internal_domain(bend_deg, unl)
        if self.beta == 1.0:
            f_i = p
            raw = f_m - p
        else:
            f_i = _from_domain_scalar(p, self.inv_beta)
            raw = _from_domain_scalar((f_m if f_m > 0.0 else 0.0) ** self.beta - p, self.inv_beta)
        self.last_fi = f_i
        if not self.corrected:
            return f_i, raw
        u = self.play.update(f_m) if self.play is not None else 0.0
        if raw > 0.0:  # in contact: the per-part correction from the reference presses, never below 0
            raw = self.gain * raw / (1.0 + self.hyst * u) + self.offset + self.h * (f_i if f_i > 0.0 else 0.0)
            if self.k_press != 0.0 and pressure_kpa == pressure_kpa:  # not NaN
                raw += self.k_press * (self.p_lag - self.pressure_free(bend_deg))
            raw = raw if raw > 0.0 else 0.0
        if raw > self.on_n:
            self.load_s += dt_s
            if self.creep > 0.0:
                raw = raw / (1.0 + self.creep * math.log10(1.0 + self.load_s))
        else:
            self.load_s = 0.0
        return f_m - raw, raw


def evaluate_series(model, f_m, bend_deg, dt_s, contact_on_n: float = 0.15,
                    pressure_kpa=math.nan) -> tuple[np.ndarray, np.ndarray]:
    """ModelEvaluator over a recorded series (fits, experiments): arrays of (f_i, raw)."""
    ev = ModelEvaluator(model, contact_on_n)
    dts = np.broadcast_to(np.asarray(dt_s, dtype=float), np.shape(f_m))
    ps = np.broadcast_to(np.asarray(pressure_kpa, dtype=float), np.shape(f_m))
    out = [ev(float(a), float(b), float(d), float(p)) for a, b, d, p in zip(f_m, bend_deg, dts, ps)]
    if not out:
        return np.zeros(0), np.zeros(0)
    arr = np.array(out)
    return arr[:, 0], arr[:, 1]




def pressure_free_series(model_or_fit, bend_deg) -> np.ndarray:
    """P_free at each bend (kPa), clamped to the calibrated bend range like the evaluator."""
    ev = model_or_fit if isinstance(model_or_fit, ModelEvaluator) else ModelEvaluator(model_or_fit)
    return np.array([ev.pressure_free(float(b)) for b in np.asarray(bend_deg, dtype=float).reshape(-1)])




# ------------------------------------------------------------------ quality gates


@dataclass(frozen=True)
class Gates:
    """Limits a model must meet to be used (estimator.model_* in the hand config)."""

    r2_min: float = 0.0
    min_samples: int = 50
    residual_max_n: float = 0.3
    internal_min_n: float = -0.3
    internal_max_n: float = 10.0
    gain_min: float = 0.5
    gain_max: float = 2.0

    @classmethod
    def from_config(cls, est) -> Gates:
        return cls(r2_min=est.model_r2_min, min_samples=est.model_min_samples,
                   residual_max_n=est.model_residual_max_n, internal_min_n=est.model_internal_min_n,
                   internal_max_n=est.model_internal_max_n)


GATE_GRID = 101  # bends at which the internal force is checked over the calibrated range


def check_gates(model, gates: Gates) -> list[str]:
    """Every gate `model` fails, as `gate: reason` strings (empty: the model may be used)."""
    out = []
    if not model.r2 >= gates.r2_min:
        out.append(f"r2: R² {model.r2:.4g} below the floor {gates.r2_min:g}")
    if model.n < gates.min_samples:
        out.append(f"samples: fitted on {model.n} samples, fewer than {gates.min_samples}")
    if not model.residual_std_n <= gates.residual_max_n:
        out.append(f"residual: residual std {model.residual_std_n:.4g} N above {gates.residual_max_n:g} N")
    gain = opt(model, "gain", 1.0)
    if not gates.gain_min <= gain <= gates.gain_max:
        out.append(f"gain: per-part gain {gain:.4g} outside {gates.gain_min:g}..{gates.gain_max:g}")
    ev = ModelEvaluator(model)
    bends = np.linspace(model.bend_min_deg, model.bend_max_deg, GATE_GRID)
    lo, hi = math.inf, -math.inf
    for unl in ((False, True) if ev.r_unl else (False,)):
        for b in bends:
            p = ev.internal_domain(float(b), unl)
            f = _from_domain_scalar(p, ev.inv_beta)
            lo, hi = min(lo, f), max(hi, f)
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < gates.internal_min_n or hi > gates.internal_max_n:
        out.append(f"internal-force: F_i spans {lo:.4g}..{hi:.4g} N over the calibrated bends "
                   f"{model.bend_min_deg:.1f}..{model.bend_max_deg:.1f} deg, outside the physical bound "
                   f"{gates.internal_min_n:g}..{gates.internal_max_n:g} N")
    return out


class ModelRejected(ValueError):
    """A model that fails a quality gate; the message names the file and every gate failed."""


def require_gates(model, gates: Gates, where: str) -> None:
    failed = check_gates(model, gates)
    if failed:
        raise ModelRejected(f"{where}: model rejected by quality gate(s): " + "; ".join(failed))


# ------------------------------------------------------------------ candidates and the choice


def load_time(t_s, raw_n, on_n: float) -> np.ndarray:
    """Seconds since the contact began (raw above on_n without a break), 0 out of contact."""
    t = np.asarray(t_s, dtype=float)
    r = np.asarray(raw_n, dtype=float)
    out = np.zeros(t.size)
    start = None
    for j in range(t.size):
        if r[j] > on_n:
            if start is None:
                start = t[j]
            out[j] = t[j] - start
        else:
            start = None
    return out


def blocks(n: int, k: int) -> list[np.ndarray]:
    """k contiguous blocks of indices 0..n-1 (held-out folds that keep whole ramps together)."""
    edges = np.linspace(0, n, k + 1).astype(int)
    return [np.arange(edges[j], edges[j + 1]) for j in range(k)]


def free_space_held_out(family: str, bend, force, max_degree: int, beta: float, folds: int = 4,
                        deadband_deg: float = DEFAULT_DEADBAND_DEG) -> float:
    """RMS of the signed contact estimate on free-space data held out by contiguous blocks (truth: 0 N)."""
    x, y = _check_xy(bend, force)
    sq, cnt = 0.0, 0
    for idx in blocks(x.size, folds):
        train = np.ones(x.size, dtype=bool)
        train[idx] = False
        fit = fit_family(family, x[train], y[train], max_degree, beta, deadband_deg)
        _fi, raw = evaluate_series(fit, y[idx], x[idx], 0.0)
        sq += float(np.sum(raw ** 2))
        cnt += raw.size
    return math.sqrt(sq / max(cnt, 1))


def choose(fits: dict, wanted: str = "auto") -> str:
    """The family to install: `wanted`, or with auto the smallest held-out RMS (ties: the paper)."""
    if wanted != "auto":
        if wanted + "+scale" in fits:  # the family asked for, with its per-part correction when fitted
            return wanted + "+scale"
        if wanted not in fits:
            raise ValueError(f"model family {wanted!r} was not fitted (have {sorted(fits)})")
        return wanted
    order = [f for f in fits if fits[f].held_out_rms_n >= 0.0]
    if not order:
        return ModelFamily.PAPER.value
    return min(order, key=lambda f: (round(fits[f].held_out_rms_n, 6), f != ModelFamily.PAPER.value))
