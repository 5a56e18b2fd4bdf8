"""The paper's discrete PI (eq. 5) and gain scheduling: pure code, no bus, no clock.

Units (everywhere in this module):
  e       force error target - measured contact force, in N
  kp      law units per N (positional-pct, the default: duty-% per N)
  ki      law units per (N * s)
  dt / T  sampling period, in s
  duty    valve PWM duty cycle, in % (0..100)

The law is the paper's discrete PI (eq. 5, section V). `law` (a contract.Law) says
how it is read (docs/decisions/0017): positional, added to the duty the valve had
when force control started (section VI-C: "the output ... added to the current duty
cycle"),

    duty_n = clamp(offset + s * (Kp * e_n + Ki * sum_k(e_k * T_k)), 0, max_duty)

or incremental, duty_n = clamp(duty_(n-1) + s * (Kp e_n + Ki sum e_k T_k), 0, max_duty),
with s the duty-% per unit of the gains (%, fraction of full duty, 8-bit counts).

`offset` is set once, when force control starts (bumpless transfer, see
`PI.start`); T_k is the measured interval between the samples the law used (the
paper's fixed T = 1/60 s when the sensor runs at 60 Hz).

Anti-windup is conditional integration: a sample is not integrated when the
output is saturated and the error pushes further into that saturation.
Gain changes at run time keep the output continuous: the integral is rescaled
and the proportional difference folded into it (`PI.set_gains`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .contract import Law


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)



@dataclass
class PIOut:
    duty_pct: float  # clamped output
    error_n: float
    p_term: float  # Kp * e_n, duty-%
    i_term: float  # offset + Ki * sum(e*T), duty-%: duty = clamp(p_term + i_term)
    saturated: bool  # the unclamped output was outside [0, max_duty]
    integrated: bool  # False when conditional integration held the integral


#: the size of one unit of the gains' output, in duty-%
LAW_UNIT_PCT = {"pct": 1.0, "fraction": 100.0, "counts": 100.0 / 255.0}


def law_parts(law: str) -> tuple[str, float]:
    """('positional' | 'incremental', duty-% per unit of the law's output) of a Law value."""
    form, unit = Law(law).value.split("-")
    return form, LAW_UNIT_PCT[unit]


@dataclass
class PI:
    """Discrete PI, positional or incremental (`law`), with clamp and conditional integration.

    positional:  duty = offset + s*(Kp e_n + Ki S_n), S_n = sum e_k T_k
    incremental: duty_n = duty_(n-1) + s*(Kp e_n + Ki S_n) * T_n / period_s
    s = duty-% per unit of the gains (law_parts). The incremental step is scaled by
    T_n/period_s so that at the nominal rate it is the paper's per-sample law and a
    batched frame (T_n = 0) adds nothing; the duty itself is then the integrator.
    """

    kp: float  # law units per N
    ki: float  # law units per N*s
    max_duty: float  # %, upper clamp (the lower clamp is 0)
    offset: float = 0.0  # duty-% at the moment force control started (minus Kp*e0 when bumpless)
    integral: float = 0.0  # sum of e_k * T_k, N*s
    last_error: float = 0.0
    last_duty: float = 0.0
    law: str = Law.POSITIONAL_PCT
    period_s: float = 1.0 / 60.0  # nominal T of the incremental law (the paper's 60 Hz)

    def __post_init__(self):
        self.form, self.unit_pct = law_parts(self.law)
        self.law = Law(self.law)

    @property
    def incremental(self) -> bool:
        return self.form == "incremental"

    def start(self, duty_now: float, error_n: float, bumpless: bool = True) -> None:
        """Begin force control from the duty the valve has now.

        bumpless: offset = duty_now - Kp*e0, so the first output equals duty_now and
        the P term acts on the change of the error from here (the velocity-form
        reading of "added to the current duty cycle"). paper: offset = duty_now, so
        the first output jumps by Kp*e0 (the literal reading). The incremental law
        always starts from duty_now (it is bumpless by construction).
        """
        self.integral = 0.0
        bump = bumpless and not self.incremental
        self.offset = float(duty_now) - (self.unit_pct * self.kp * error_n if bump else 0.0)
        self.last_error = float(error_n)
        self.last_duty = float(duty_now)

    def output(self, error_n: float) -> float:
        s = self.unit_pct
        if self.incremental:
            return self.last_duty + s * (self.kp * error_n + self.ki * self.integral)
        return self.offset + s * (self.kp * error_n + self.ki * self.integral)

    def step(self, error_n: float, dt_s: float) -> PIOut:
        """One sample: integrate (unless that winds up), clamp, report the terms."""
        s = self.unit_pct
        kp, ki = s * self.kp, s * self.ki  # duty-% per N and per N*s
        if self.incremental:
            w = dt_s / self.period_s if self.period_s > 0 else 1.0
            kp, ki = kp * w, ki * w  # this sample's share
            base = self.last_duty + kp * error_n
        else:
            base = self.offset + kp * error_n
        candidate = base + ki * (self.integral + error_n * dt_s)
        winding = (candidate > self.max_duty and error_n > 0) or (candidate < 0.0 and error_n < 0)
        if not winding:
            self.integral += error_n * dt_s
        elif ki > 0 and not self.incremental:
            # integrate only up to the clamp (never past it, never backwards)
            edge = ((self.max_duty if error_n > 0 else 0.0) - base) / ki
            if error_n > 0 and edge > self.integral or error_n < 0 and edge < self.integral:
                self.integral = edge
        p = kp * error_n
        i = (self.last_duty if self.incremental else self.offset) + ki * self.integral
        u = p + i
        duty = min(max(u, 0.0), self.max_duty)
        self.last_error, self.last_duty = error_n, duty
        sat = u < -1e-9 or u > self.max_duty + 1e-9 or winding
        return PIOut(duty, error_n, p, i, sat, not winding)

    def set_gains(self, kp: float, ki: float) -> None:
        """Change gains without a bump: the unclamped output at the last error is kept.

        The I term Ki*S is kept by rescaling S (or folded into the offset when the new
        Ki is 0), and the change of Kp*e is folded into the offset. (Incremental: the
        duty is the state, so only the I term's rescaling matters.)
        """
        i_term = self.ki * self.integral
        self.offset += self.unit_pct * (self.kp - kp) * self.last_error
        if ki > 0:
            self.integral = i_term / ki
        else:
            self.offset += self.unit_pct * i_term
            self.integral = 0.0
        self.kp, self.ki = float(kp), float(ki)

    def setpoint_step(self, delta_target_n: float, weight: float = 1.0) -> None:
        """A set-point change while in force mode, with set-point weighting `weight` (b, 0..1).

        Positional: the P term acts on b*r - y instead of r - y, i.e. a step of r moves the
        output by b*Kp*dr at once instead of Kp*dr (folded into the offset, so the output
        is continuous otherwise); the integral still removes the whole error. b = 1 is the
        plain PI. The incremental law has no proportional kick to weight: unchanged.
        """
        if not self.incremental:
            self.offset -= (1.0 - float(weight)) * self.unit_pct * self.kp * float(delta_target_n)

    def set_law(self, law: str) -> None:
        """Switch the reading without a bump: the next output continues from the last duty."""
        law = Law(law)
        if law == self.law:
            return
        self.law = law
        self.form, self.unit_pct = law_parts(law)
        self.integral = 0.0
        self.offset = self.last_duty - (0.0 if self.incremental else self.unit_pct * self.kp * self.last_error)


@dataclass
class GainSchedule:
    """Gain scheduling on the measured plant gain (docs/control.md, "Robustness").

    g_hat = contact force / (duty - duty at contact): the secant of the finger's force per
    duty-% since it touched, low-passed over tau_s and measured only once the duty is
    min_span_pct above the contact duty and the force above min_force_n. The PI's gains
    are scaled by clamp(g_ref / g_hat, lo, hi): a stiffer plant (object, finger, supply)
    gets proportionally less gain, so the loop gain stays near the one tuned. g_ref = 0: off.
    """

    g_ref: float  # N per duty-%: the plant gain the profile was tuned on
    tau_s: float = 0.3
    lo: float = 0.5
    hi: float = 1.5
    min_span_pct: float = 5.0
    min_force_n: float = 0.3
    duty_contact: float | None = None
    g_hat: float | None = None

    def contact(self, made: bool, duty_pct: float) -> None:
        self.duty_contact = float(duty_pct) if made else None
        self.g_hat = None

    def update(self, duty_pct: float, force_n: float, dt_s: float) -> float | None:
        """This sample's gain scale, or None while the plant gain is not measurable."""
        if self.g_ref <= 0 or self.duty_contact is None:
            return None
        span = duty_pct - self.duty_contact
        if span < self.min_span_pct or force_n < self.min_force_n:
            return None if self.g_hat is None else min(max(self.g_ref / self.g_hat, self.lo), self.hi)
        g = force_n / span
        a = 1.0 if self.g_hat is None else min(1.0, max(dt_s, 0.0) / self.tau_s)
        self.g_hat = g if self.g_hat is None else self.g_hat + a * (g - self.g_hat)
        return min(max(self.g_ref / self.g_hat, self.lo), self.hi)
