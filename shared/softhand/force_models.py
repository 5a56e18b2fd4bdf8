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


def _check_xy(bend_deg, force_n) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(bend_deg, dtype=float).reshape(-1)
    y = np.asarray(force_n, dtype=float).reshape(-1)
    if x.shape != y.shape:
        raise ValueError(f"bend_deg has {x.size} values but force_n has {y.size}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("non-finite value(s) (NaN/inf) in the calibration data")
    return x, y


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


# ------------------------------------------------------------------ pressure: the second regressor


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


def pressure_free_series(model_or_fit, bend_deg) -> np.ndarray:
    """P_free at each bend (kPa), clamped to the calibrated bend range like the evaluator."""
    ev = model_or_fit if isinstance(model_or_fit, ModelEvaluator) else ModelEvaluator(model_or_fit)
    return np.array([ev.pressure_free(float(b)) for b in np.asarray(bend_deg, dtype=float).reshape(-1)])


# ------------------------------------------------------------------ error statistics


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
