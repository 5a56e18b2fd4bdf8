"""The adaptive grasp (docs/decisions/0024-adaptive-grasp.md): find the force for an unknown object.

A pure state machine (no bus, no clock of its own), driven by `step(t_s, obs)` with the latest
state of each finger; it answers with new set-points when they change. The safe-grasp
experiment (`--policy adaptive`), `softhand grasp --adaptive` and `Hand.grasp(adaptive=True)`
all run this one class (`run_adaptive` is the loop they share).

Phases:
  touch   approach (slow ramp, then PI) to the floor force; from the first contact on, every
          finger's bend is fitted against its force (softhand.slip.StiffnessProbe: the paper's
          hardness method, made online);
  set     the stiffness gives the force limit (the force that would indent the object by
          `indent_mm` past the touch) and the starting force, half of that limit, never below the
          floor; PI to it, each finger at least at its own floor (`finger_floor_n`: its touch plus
          the in-contact error the calibration measured on it, or without a scale series a
          conservative prior from the FSR datasheet, `ContactErrorPrior`), finger 3 at fingers 1 + 2;
  hold    ready to lift: every new slip event (finger state `slip_events`) raises the force by one
          step, bounded by the limit; otherwise the force stays: the lowest that has not slipped.
Finger 3 (the opposable finger) gets the force F, fingers 1 and 2 F / 2 each (the paper's split);
from the set phase on a side finger whose own floor is above F / 2 gets its floor, and finger 3 the
sum of the side fingers' set-points: the statics of this grasp (finger 3 opposes 1 and 2, so
F3 = F1 + F2 once lifted) admit no other consistent set of three force set-points.

Every number comes from the hand config, the calibration or physics (PolicyParams), none from
the paper's Table I; `bounds()` never exceeds `limits.max_target_n`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field

from .slip import Stiffness, StiffnessProbe

FINGERS = (1, 2, 3)
SHARE = {1: 0.5, 2: 0.5, 3: 1.0}  # finger i's set-point per N of finger 3's (the paper's split)


def deflection_slope_mm_per_deg(bend_deg: float, length_mm: float) -> float:
    """d(contact-point deflection)/d(bend) of a constant-curvature finger, mm per degree (floored)."""
    t = math.radians(max(bend_deg, 0.0))
    if t < 1e-4:
        s = 0.5
    else:
        s = (t * math.sin(t) - (1.0 - math.cos(t))) / (t * t)
    return length_mm * max(s, 0.05) * math.pi / 180.0


@dataclass(frozen=True)
class PolicyParams:
    """What the policy may do; sources beside each value."""

    #: lowest force of finger 3 (N): fingers 1 and 2 at half of it must stay in contact whatever the estimate's
    #: error, i.e. F/2 >= contact_on_n + 3 x the calibration's residual standard deviation (from_config)
    floor_n: float = 0.5
    #: the hand's limit (limits.max_target_n); the policy never asks for more
    cap_n: float = 5.0
    #: contact flag threshold (estimator.contact_on_n): the force at the touch
    touch_n: float = 0.15
    #: allowed indentation past the touch (mm). A thin-walled cup (walls 0.2-0.5 mm, [datasheet] disposable
    #: cups) leaves its elastic range at a deflection of a few wall thicknesses (thin-shell dimpling, Pogorelov):
    #: 1 mm. The limit is the force the measured stiffness gives at this indentation
    indent_mm: float = 1.0
    #: finger length for the bend -> indentation geometry ([guess] RBO Hand 2 size; hardness.FINGER_LENGTH_MM)
    finger_length_mm: float = 90.0
    #: a slip raises the force by max(step_min_n, step_frac x force): the smallest change the estimate resolves
    #: (2 x the calibration's residual) or 15 % (a coarser step wastes margin against crushing)
    step_min_n: float = 0.1
    step_frac: float = 0.15
    #: after a raise, the next one waits this long: the force loop's t63 ~0.5 s (docs/control.md) on the
    #: realistic plant; one slip episode must not ratchet the force up several steps
    raise_cooldown_s: float = 0.5
    #: on target within max(0.08 N, 12 %) for hold_s (as the safe-grasp experiment) ends a phase
    hold_s: float = 0.3
    #: a phase that has not settled after this long goes on (a target out of reach); 0 = wait forever
    phase_timeout_s: float = 6.0
    #: each finger's own lowest set-point once touched (N; fingers 1, 2, 3): the finger's touch (touch_n x its
    #: share) plus the in-contact error the calibration measured on that finger (`contact_error_n`: the scale
    #: series' held-out RMS), so that at one RMS of error the finger still presses with its touch force; without
    #: a scale series the prior's (`ContactErrorPrior`, from_models). Zero: the uniform split at floor_n only
    #: (no model, or set so for comparison). Why (docs/decisions/0024, "Per-finger floors"):
    #: a side finger whose estimate reads high holds a true force near zero at F / 2 and loses the object
    #: when it is lifted
    finger_floor_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: where each finger's in-contact error came from (fingers 1, 2, 3): "measured" (the calibration's scale
    #: series, `contact_error_n`), "prior" (no in-contact error measured: `ContactErrorPrior`, the FSR
    #: datasheet's tolerances and the family's structural error) or "none" (no model, or set by hand)
    finger_error_source: tuple[str, str, str] = ("none", "none", "none")

    @classmethod
    def from_config(cls, cfg, residual_std_n: Mapping[int, float] | None = None,
                    contact_error_n: Mapping[int, float | None] | None = None,
                    error_source: Mapping[int, str] | None = None, **over) -> PolicyParams:
        """From the hand config (limits, contact threshold) and the calibration: the free-space residual std
        and the in-contact error per finger (`contact_error_n`: measured or prior, as `error_source` says;
        None or 0: no finger floor)."""
        touch = float(cfg.estimator.contact_on_n)
        cap = float(cfg.limits.max_target_n)
        res = max((float(v) for v in (residual_std_n or {}).values() if v is not None and math.isfinite(v)),
                  default=0.05)
        floor = 2.0 * (touch + 3.0 * res)  # fingers 1 and 2 get half of finger 3's force
        err = contact_error_n or {}
        ff = tuple(min(touch * SHARE[i] + _finite_or_zero(err.get(i)), cap) if _finite_or_zero(err.get(i)) > 0.0
                   else 0.0 for i in FINGERS)
        src = tuple(str((error_source or {}).get(i, "measured")) if ff[i - 1] > 0.0 else "none" for i in FINGERS)
        kw = {"floor_n": min(floor, cap), "cap_n": cap, "touch_n": touch, "step_min_n": max(0.05, 2.0 * res),
              "finger_floor_n": ff, "finger_error_source": src}
        kw.update(over)
        return cls(**kw)

    @classmethod
    def installed(cls, cfg, **over) -> PolicyParams:
        """From the hand config and the models installed in its calibration directory (a finger without a
        readable model gets none): what `softhand grasp --adaptive` and `Hand.grasp(adaptive=True)` use, so
        that both get the per-finger floors the calibration measured (or the datasheet prior)."""
        from .fitting import load_model

        models: dict[int, object | None] = {}
        for i in FINGERS:
            try:
                models[i] = load_model(cfg.calibration_path(i), i)
            except Exception:  # no model (or a broken file): no finger floor from it
                models[i] = None
        return cls.from_models(cfg, models, **over)

    @classmethod
    def from_models(cls, cfg, models: Mapping[int, object | None], **over) -> PolicyParams:
        """From the hand config and the installed calibration models (softhand.contract.CalibrationModel per
        finger, None where there is none): what the experiment, the CLI and the in-process loop all use.

        Each finger's in-contact error: the one its scale series measured (`scale_n` > 0), else the larger of
        the held-out figure (`contact_error_n`; an uncorrected family installed by `calibrate --scale` was
        scored on the scale too, plain `calibrate` gives a free-space mN) and the datasheet prior
        (`ContactErrorPrior`): without a reference nothing has measured the error in contact."""
        prior = ContactErrorPrior()
        res, err, src = {}, {}, {}
        for i, m in models.items():
            if m is None:
                continue
            res[i] = float(m.residual_std_n)
            measured = contact_error_n(m)
            if (getattr(m, "scale_n", None) or 0) > 0 and measured is not None:
                err[i], src[i] = measured, "measured"
                continue
            touch_i = float(cfg.estimator.contact_on_n) * SHARE[i]
            p = prior.error_n(m, touch_i, _fsr_exponent(cfg, i))
            err[i], src[i] = (measured, "measured") if measured is not None and measured > p else (p, "prior")
        return cls.from_config(cfg, res, err, src, **over)


def _fsr_exponent(cfg, i: int) -> float:
    """The hand config's FSR power law exponent of finger i (`[fingers.i.fsr] exponent`)."""
    return float(cfg.finger(i).fsr.exponent)


@dataclass(frozen=True)
class ContactErrorPrior:
    """A conservative in-contact error of a finger whose calibration has no reference (scale) series.

    The question a finger floor answers: which set-point keeps a true force of at least the touch on the
    object whatever the estimate's error? Without a scale series nothing measured that error, so the prior
    takes every datasheet tolerance in the direction that reads high (the true force below the estimate) and
    the family's known structural error. Sources beside each value; none from Table I or any grasp result.
    """

    #: [datasheet] Interlink FSR 400 Series Data Sheet (PDS-10004-C, covers the FSR 408 strip): force
    #: sensitivity range ~0.2-20 N, actuation force ~0.2 N min. Its tolerances are stated inside that range;
    #: below it the reading is unspecified, so the prior keeps the true force at least here
    range_min_n: float = 0.2
    #: [datasheet] ibid.: force repeatability part to part +/-6 % (single batch; of the resistance, 1 sd at 1 kg):
    #: without a reference the config's curve is not this part's
    part_spread: float = 0.06
    #: [datasheet] ibid.: hysteresis +10 % average, (R_F+ - R_F-) / R_F+: after the touch's overshoot the force
    #: settles from above (unloading branch), where the resistance is 10 % lower than on the fitted loading ramps
    hysteresis: float = 0.10
    #: [datasheet] ibid.: long-term drift < 5 % per log10(time) (1 kg, 35 days); taken as the resistance falling
    #: under load (reads high) over `load_time_s`, in the form of the model's own creep term (decision 0023)
    drift_per_decade: float = 0.05
    #: [policy] how long a finger is loaded in one grasp, at most: the touch and set phases time out after
    #: 2 x phase_timeout_s (12 s), then the hold, the lift and the safe-grasp experiment's 1 s shake: 20 s
    load_time_s: float = 20.0

    def low_factors(self) -> tuple[float, float]:
        """Worst-case resistance factors (< 1: reads high) of the object's contact patch and of the bent layers'.

        The contact's: part spread, hysteresis (it settles from above) and drift compound; the model was fitted on
        this part's bent layers in free space (their spread is in F_i already), so theirs is the drift only."""
        d_drift = self.drift_per_decade * math.log10(1.0 + self.load_time_s)
        return (1.0 - self.part_spread) * (1.0 - self.hysteresis) * (1.0 - d_drift), 1.0 - d_drift

    def estimate_n(self, force_true_n: float, internal_n: float, beta: float, family: str) -> float:
        """The estimate at a true contact force under every error read high (N).

        The strip's two contacts (the object, the bent layers) are in parallel: conductances add, G ~ F^beta
        (the config's power law, decision 0023), each divided by its resistance factor, so the reading is
        (F_c^b / l_c + F_i^b / l_i)^(1/b). The paper's families subtract forces, F_m - F_i, which over-reads in
        contact by itself (the structural error); the conductance families subtract in F^b."""
        b = beta
        l_c, l_i = self.low_factors()
        g = force_true_n ** b / l_c + internal_n ** b / l_i
        if family.startswith("conductance"):
            return max(g - internal_n ** b, 0.0) ** (1.0 / b)
        return g ** (1.0 / b) - internal_n

    def error_n(self, model, touch_n: float, beta: float) -> float:
        """The in-contact error for the finger floor (floor = touch + this): the estimate at which the true force
        is still max(touch, range_min_n), with the model's largest internal force over its calibrated bends."""
        fam = str(getattr(model, "family", None) or "paper")
        fi = internal_force_max_n(model)
        return max(self.estimate_n(max(touch_n, self.range_min_n), fi, beta, fam) - touch_n, 0.0)


def internal_force_max_n(model, n: int = 65) -> float:
    """The largest internal force F_i (N, >= 0) a model gives over its calibrated bend range (both branches)."""
    from types import SimpleNamespace

    from .fitting import predict

    lo, hi = float(model.bend_min_deg), float(model.bend_max_deg)
    inv = 1.0 / float(getattr(model, "fsr_exponent", None) or 1.0)  # conductance families: a polynomial of F^b
    branches = [model.coeffs] + ([model.coeffs_unloading] if getattr(model, "coeffs_unloading", None) else [])
    best = 0.0
    for c in branches:
        m = SimpleNamespace(coeffs=c, bend_min_deg=lo, bend_max_deg=hi, x_offset_deg=model.x_offset_deg,
                            x_scale_deg=model.x_scale_deg)
        for k in range(n):
            v = predict(m, lo + (hi - lo) * k / (n - 1))
            if math.isfinite(v) and v > 0.0:
                best = max(best, v ** inv)
    return best


def contact_error_n(model) -> float | None:
    """The in-contact RMS error of a finger's estimate that its calibration measured, N (None: not measured).

    `softhand calibrate --scale` chooses the family on held_out_rms_n = sqrt((scale_rms^2 + free_rms^2) / 2)
    (services/supervisor/experiments/scale_calibration.py): the RMS against the scale over the held-out presses
    (0.9-3.4 N) pooled with the free-space held-out RMS. So scale_rms = sqrt(2 h^2 - free_rms^2) <= sqrt(2) h:
    sqrt(2) h bounds the in-contact error from above (free_rms is a few mN: the bound is tight). Without a
    scale series held_out_rms_n is the free-space error only (a few mN), which bounds nothing in contact: the
    finger floor is then the touch plus that (the uniform floor_n still applies).
    """
    h = getattr(model, "held_out_rms_n", None)
    if h is None or not math.isfinite(float(h)) or float(h) < 0.0:
        return None
    return math.sqrt(2.0) * float(h)


def _finite_or_zero(x) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return 0.0
    return v if math.isfinite(v) and v > 0.0 else 0.0


@dataclass
class FingerObs:
    """What the policy reads of one finger (FingerState + FingerControl)."""

    force_n: float
    bend_deg: float
    contact: bool
    mode: str = ""  # the controller's mode: approach | force | ...
    slip_events: int = 0


@dataclass
class Decision:
    phase: str
    targets: dict[int, float] | None = None  # new set-points to command (None: no change)
    mode: str = "force"  # how to command them: approach (first) or force
    ready: bool = False  # lift now
    event: str = ""


def tolerance_n(target_n: float) -> float:
    return max(0.08, 0.12 * target_n)


@dataclass
class AdaptiveGrasp:
    """The state machine (module docstring). `start(t)` then `step(t, obs)` per control tick."""

    params: PolicyParams = field(default_factory=PolicyParams)
    phase: str = "idle"
    force_n: float = 0.0  # the grip F: finger 3's set-point where no finger floor binds (targets())
    limit_n: float = math.nan
    start_n: float = math.nan
    stiffness: dict = field(default_factory=dict)  # finger -> Stiffness.to_dict()
    raises: list = field(default_factory=list)  # (t_s, from_n, to_n, fingers)
    log: list = field(default_factory=list)  # (t_s, phase, event)

    def __post_init__(self):
        self._probes: dict[int, StiffnessProbe] = {}
        self._t_phase = 0.0
        self._ok_since: float | None = None
        self._slip0: dict[int, int] = {}
        self._t_raise = -math.inf
        self._bend_touch: dict[int, float] = {}

    # ------------------------------------------------------------ helpers
    def targets(self, force_n: float) -> dict[int, float]:
        """Set-points for the grip F: the paper's split (F to finger 3, F / 2 to fingers 1 and 2) while touching;
        from the set phase on each side finger at max(F / 2, its own floor) and finger 3 at their sum
        (F3 = F1 + F2, at least its own floor); all within cap_n. Finger 3's set-point is F where no floor binds."""
        p = self.params
        if self.phase == "touch":
            return {i: min(force_n * SHARE[i], p.cap_n) for i in FINGERS}
        ff = p.finger_floor_n
        t = {1: max(0.5 * force_n, ff[0]), 2: max(0.5 * force_n, ff[1])}
        t[3] = t[1] + t[2]
        if ff[2] > t[3]:  # finger 3's own floor: the side fingers share the rise
            t = {1: t[1] + 0.5 * (ff[2] - t[3]), 2: t[2] + 0.5 * (ff[2] - t[3]), 3: ff[2]}
        if t[3] > p.cap_n:  # never above the hand's limit: scale the side fingers down with finger 3
            k = p.cap_n / t[3]
            t = {i: v * k for i, v in t.items()}
        return {i: t[i] for i in FINGERS}

    def _enter(self, t_s: float, phase: str, event: str = "") -> None:
        self.phase = phase
        self._t_phase = t_s
        self._ok_since = None
        self.log.append((round(t_s, 3), phase, event))

    def _settled(self, t_s: float, obs: Mapping[int, FingerObs]) -> bool:
        tg = self.targets(self.force_n)
        good = all(i in obs and obs[i].mode == "force" and abs(obs[i].force_n - tg[i]) <= tolerance_n(tg[i])
                   for i in FINGERS)
        if not good:
            self._ok_since = None
            return False
        if self._ok_since is None:
            self._ok_since = t_s
        return t_s - self._ok_since >= self.params.hold_s

    def _timed_out(self, t_s: float) -> bool:
        to = self.params.phase_timeout_s
        return to > 0 and t_s - self._t_phase >= to

    # ------------------------------------------------------------ the machine
    def start(self, t_s: float) -> Decision:
        p = self.params
        self.force_n = min(p.floor_n, p.cap_n)
        self._probes = {i: StiffnessProbe(p.touch_n * SHARE[i] if i != 3 else p.touch_n) for i in FINGERS}
        self._enter(t_s, "touch", f"approach to {self.force_n:.3f} N")
        return Decision("touch", self.targets(self.force_n), "approach", event=self.log[-1][2])

    def step(self, t_s: float, obs: Mapping[int, FingerObs]) -> Decision:
        if self.phase == "touch":
            for i, o in obs.items():
                if i in self._probes:
                    self._probes[i].update(o.force_n, o.bend_deg, o.contact)
            settled = self._settled(t_s, obs)
            if settled or self._timed_out(t_s):
                return self._choose(t_s, obs, timed_out=not settled)
            return Decision("touch")
        if self.phase == "set":
            settled = self._settled(t_s, obs)
            if settled or self._timed_out(t_s):
                self._slip0 = {i: o.slip_events for i, o in obs.items()}
                ev = "on target" if settled else "not settled: ready as it is"
                self._enter(t_s, "hold", ev)
                return Decision("hold", ready=True, event=ev)
            return Decision("set")
        if self.phase == "hold":
            return self._hold(t_s, obs)
        return Decision(self.phase)

    def _choose(self, t_s: float, obs: Mapping[int, FingerObs], timed_out: bool) -> Decision:
        p = self.params
        fits: dict[int, Stiffness | None] = {i: pr.result() for i, pr in self._probes.items()}
        self.stiffness = {i: (f.to_dict() if f is not None else None) for i, f in fits.items()}
        self.limit_n = self.limit_from(fits)
        self.start_n = min(max(0.5 * self.limit_n, p.floor_n), self.limit_n, p.cap_n)
        self.force_n = self.start_n
        self._enter(t_s, "set")
        tg = self.targets(self.force_n)
        ev = (f"stiffness(low) {', '.join(_fmt_k(f) for f in fits.values())} N/deg -> limit {self.limit_n:.3f} N, "
              f"start {self.start_n:.3f} N (fingers {', '.join(f'{tg[i]:.3f}' for i in FINGERS)})"
              + (f"; finger floors {self.floors_text()}" if any(p.finger_floor_n) else "")
              + (" (touch not settled)" if timed_out else ""))
        self.log[-1] = (self.log[-1][0], "set", ev)
        return Decision("set", self.targets(self.force_n), "force", event=ev)

    def limit_from(self, fits: Mapping[int, Stiffness | None]) -> float:
        """Finger 3's force at which some finger would indent the object by indent_mm past the touch.

        Per finger: limit_i = (touch_i + k_low_i x indent_deg_i) / share_i, with k_low the conservative
        stiffness (N/deg) and indent_deg = indent_mm / (mm of indentation per degree at the touch bend).
        No fit (too few samples): the floor (nothing is known, so nothing more is risked). The finger floors
        apply on top (`targets`): they keep every finger on the object; the limit is the fit's conservative
        guess at the crush bound.
        """
        p = self.params
        lim = p.cap_n
        floor = min(p.floor_n, p.cap_n)
        for i in FINGERS:
            f = fits.get(i)
            if f is None:
                return floor
            k = f.stiffness_low_n_per_deg
            if not math.isfinite(k):
                continue
            mmpd = deflection_slope_mm_per_deg(f.bend_at_contact_deg, p.finger_length_mm)
            touch_i = p.touch_n * SHARE[i] if i != 3 else p.touch_n
            lim = min(lim, (touch_i + k * p.indent_mm / mmpd) / SHARE[i])
        return max(min(lim, p.cap_n), floor)

    def floors_text(self) -> str:
        """The finger floors and where their error came from, e.g. `0.333 (prior), 0.361 (measured), -`."""
        p = self.params
        return ", ".join(f"{f:.3f} ({src})" if f > 0.0 else "-" for f, src in zip(p.finger_floor_n,
                                                                                   p.finger_error_source))

    def step_n(self) -> float:
        p = self.params
        return max(p.step_min_n, p.step_frac * self.force_n)

    def _hold(self, t_s: float, obs: Mapping[int, FingerObs]) -> Decision:
        p = self.params
        slipped = [i for i, o in obs.items() if o.slip_events > self._slip0.get(i, o.slip_events)]
        for i, o in obs.items():
            self._slip0[i] = max(self._slip0.get(i, 0), o.slip_events)
        if not slipped or t_s - self._t_raise < p.raise_cooldown_s:
            return Decision("hold", ready=True)
        new = min(self.force_n + self.step_n(), self.limit_n, p.cap_n)
        if new <= self.force_n + 1e-9:
            ev = f"slip on fingers {slipped}: at the limit {self.limit_n:.3f} N"
            self.log.append((round(t_s, 3), "hold", ev))
            return Decision("hold", ready=True, event=ev)
        self.raises.append((round(t_s, 3), round(self.force_n, 4), round(new, 4), slipped))
        ev = f"slip on fingers {slipped}: {self.force_n:.3f} -> {new:.3f} N"
        self.force_n = new
        self._t_raise = t_s
        self.log.append((round(t_s, 3), "hold", ev))
        return Decision("hold", self.targets(new), "force", ready=True, event=ev)

    def summary(self) -> dict:
        tg = self.targets(self.force_n)
        return {"phase": self.phase, "final_force_n": round(tg[3], 4), "grip_n": round(self.force_n, 4),
                "start_n": _r(self.start_n), "final_targets_n": {i: round(v, 4) for i, v in tg.items()},
                "limit_n": _r(self.limit_n), "raises": len(self.raises), "raise_log": list(self.raises),
                "finger_floor_n": {i: round(v, 4) for i, v in zip(FINGERS, self.params.finger_floor_n)},
                "finger_error_source": dict(zip(FINGERS, self.params.finger_error_source)),
                "stiffness": self.stiffness, "params": asdict(self.params), "log": list(self.log)}


def _r(x: float):
    return None if not math.isfinite(x) else round(float(x), 4)


def _fmt_k(f: Stiffness | None) -> str:
    if f is None:
        return "?"
    k = f.stiffness_low_n_per_deg
    return "inf" if not math.isfinite(k) else f"{k:.2f}"


# ---------------------------------------------------------------- the shared loop


def run_adaptive(policy: AdaptiveGrasp, observe: Callable[[], Mapping[int, FingerObs] | None],
                 command: Callable[[dict[int, float], str], None], *, until: Callable[[Decision], bool],
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 period_s: float = 0.02, timeout_s: float = 30.0) -> Decision:
    """Drive `policy` until `until(decision)` is true (or timeout_s): observe, step, command on change."""
    t0 = clock()
    d = policy.start(t0)
    command(d.targets, d.mode)
    while True:
        t = clock()
        obs = observe()
        if obs:
            d = policy.step(t, obs)
            if d.targets:
                command(d.targets, d.mode)
            if until(d):
                return d
        if t - t0 >= timeout_s:
            return d
        sleep(period_s)
