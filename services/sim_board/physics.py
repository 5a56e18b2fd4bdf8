"""The simulated hand: pneumatics, bending, contact, sensors, objects, arm (pure, no I/O).

Fixed-step (dt = 1 / physics_hz) and scalar so that 1 kHz with three fingers
costs a few percent of one core in pure Python. Everything random comes from
generators seeded from `seed` (and from `trial_seed` / `action.seed` for
per-trial object properties and shakes), so the same inputs give the same
trajectory. docs/sim.md describes the model and its sources.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numpy as np

from softhand import sensors
from softhand.config import FingerSection, FlexCircuit, FsrCircuit, PressureCircuit

from .scene import FingerModel, ObjectModel, Scene

_TWO_PI = 2.0 * math.pi
_DEG = math.pi / 180.0
_F_PEAK_RAD = 2.3311223704144226  # argmax of (1 - cos t) / t
REST_DEG = 1.0  # a finger below this bend is at rest (between repetitions)
_F_PEAK = (1.0 - math.cos(_F_PEAK_RAD)) / _F_PEAK_RAD  # 0.7246: the farthest a finger reaches, per mm of length


def reach(theta_rad: float) -> float:
    """Lateral deflection of the contact point per mm of finger length (constant curvature)."""
    if theta_rad < 1e-6:
        return 0.5 * theta_rad
    return (1.0 - math.cos(theta_rad)) / theta_rad


def reach_slope(theta_rad: float) -> float:
    """d reach / d theta (per rad), > 0 on [0, _F_PEAK_RAD)."""
    if theta_rad < 1e-4:
        return 0.5
    s, c = math.sin(theta_rad), math.cos(theta_rad)
    return (theta_rad * s - (1.0 - c)) / (theta_rad * theta_rad)


def contact_bend_deg(distance_mm: float, length_mm: float) -> float:
    """The bend at which a finger touches an object `distance_mm` from its flat surface (inf: out of reach)."""
    q = distance_mm / length_mm
    if q <= 0.0:
        return 0.0
    if q >= _F_PEAK:
        return math.inf
    lo, hi = 0.0, _F_PEAK_RAD
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if reach(mid) < q:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) / _DEG


class Finger:
    """State and precomputed constants of one finger."""

    __slots__ = (
        "i", "m", "dt", "a_fill", "a_vent", "a_bend", "p_supply", "inv_p0", "th_max", "kf", "rip_gain",
        "ripple_kpa", "duty", "p_cmd", "rip_amp", "p", "p_rip", "th_d", "theta", "force",
        "th_c", "ka", "kb", "mm_per_deg", "in_contact", "fi_c", "fi_ref", "scatter", "at_rest", "fsr_c", "flex_c", "press_c",
    )

    def __init__(self, i: int, m: FingerModel, fc: FingerSection, dt: float):
        self.i, self.m, self.dt = i, m, dt
        self.a_fill = 1.0 - math.exp(-dt / m.tau_fill_s)
        self.a_vent = 1.0 - math.exp(-dt / m.tau_vent_s)
        self.a_bend = 1.0 - math.exp(-dt / m.tau_bend_s)
        self.p_supply = m.p_supply_kpa
        self.inv_p0 = 1.0 / m.p0_kpa
        self.th_max = m.theta_max_deg
        self.kf = m.k_f_n_per_deg
        self.rip_gain = m.ripple_bend_gain
        self.ripple_kpa = m.ripple_kpa
        self.fi_c = tuple(m.internal_force_n)
        self.fi_ref = m.internal_ref_deg
        # the real parts: the hand config's circuits with this finger's part-to-part deviation
        self.fsr_c: FsrCircuit = replace(fc.fsr, r_at_1n_ohm=fc.fsr.r_at_1n_ohm * m.fsr_r_scale)
        self.flex_c: FlexCircuit = replace(fc.flex, r_flat_ohm=fc.flex.r_flat_ohm * m.flex_r_scale,
                                           r_bent_ohm=fc.flex.r_bent_ohm * m.flex_r_scale)
        self.press_c: PressureCircuit = fc.pressure
        self.duty = 0.0
        self.p_cmd = 0.0
        self.rip_amp = 0.0
        self.p = 0.0
        self.p_rip = 0.0
        self.th_d = 0.0
        self.theta = 0.0
        self.force = 0.0
        self.scatter = 1.0
        self.in_contact = False
        self.clear_contact()

    def clear_contact(self) -> None:
        self.th_c = math.inf
        self.ka = 0.0
        self.kb = 0.0
        self.mm_per_deg = 1.0

    def set_contact(self, distance_mm: float, k_n_per_mm: float, h_n_per_mm2: float) -> None:
        th_c = contact_bend_deg(distance_mm, self.m.length_mm)
        if th_c == math.inf:
            self.clear_contact()
            return
        # local mm of indentation per degree of bend past contact (floored near the reach limit)
        self.mm_per_deg = self.m.length_mm * max(reach_slope(th_c * _DEG), 0.05) * _DEG
        self.th_c = th_c
        self.set_stiffness(k_n_per_mm, h_n_per_mm2)

    def set_stiffness(self, k_n_per_mm: float, h_n_per_mm2: float) -> None:
        self.ka = k_n_per_mm * self.mm_per_deg
        self.kb = h_n_per_mm2 * self.mm_per_deg * self.mm_per_deg

    def set_duty(self, duty_frac: float) -> None:
        d = 0.0 if not duty_frac > 0.0 else (1.0 if duty_frac > 1.0 else duty_frac)
        self.duty = d
        self.p_cmd = d * self.p_supply
        self.rip_amp = self.ripple_kpa * 4.0 * d * (1.0 - d)

    def step(self, phase_sin: float) -> None:
        p = self.p
        pc = self.p_cmd
        p += (pc - p) * (self.a_fill if pc > p else self.a_vent)
        self.p = p
        e = math.exp(-p * self.inv_p0)
        th_free = self.th_max * (1.0 - e)
        th_d = self.th_d + (th_free - self.th_d) * self.a_bend
        self.th_d = th_d
        rip = self.rip_amp * phase_sin
        if rip < -p:  # the chamber never drops below ambient
            rip = -p
        self.p_rip = rip
        # the ripple shakes the finger: a share of the quasi-static bend response d theta_free / dP
        th_in = th_d + self.rip_gain * self.th_max * self.inv_p0 * e * rip
        thc = self.th_c
        if th_in > thc:
            # finger spring (kf, towards th_in) in series with the object (ka x + kb x^2, x = th - thc)
            dd = th_in - thc
            kf = self.kf
            s = self.ka + kf
            kb = self.kb
            if kb == 0.0:
                x = kf * dd / s
            else:
                x = 2.0 * kf * dd / (s + math.sqrt(s * s + 4.0 * kb * kf * dd))
            self.theta = thc + x
            self.force = self.ka * x + kb * x * x
            self.in_contact = True
        else:
            self.theta = th_in
            self.force = 0.0
            self.in_contact = False

    def internal_force(self, theta: float) -> float:
        if theta <= 0.0:
            return 0.0
        x = theta / self.fi_ref
        c1, c2, c3, c4 = self.fi_c
        f = (((c4 * x + c3) * x + c2) * x + c1) * x
        return f if f > 0.0 else 0.0


class Hand:
    """Three fingers, one object, one arm. Drive it with set_duty() and step()."""

    def __init__(self, scene: Scene, fingers_cfg: dict, seed: int = 1, physics_hz: float = 1000.0):
        self.scene = scene
        self.hz = float(physics_hz)
        self.dt = 1.0 / self.hz
        self.seed = seed
        root = np.random.default_rng(seed)
        s_phys, s_sens, s_obj = (int(x) for x in root.integers(0, 2**63 - 1, size=3))
        self._rng_phys = random.Random(s_phys)  # scatter random walk
        self._rng_sens = random.Random(s_sens)  # sensor noise, drawn per sensor frame
        self._rng_obj = np.random.default_rng(s_obj)  # per-trial object draws without trial_seed
        self.fingers = [Finger(i, scene.fingers[i], fingers_cfg[i], self.dt) for i in (1, 2, 3)]
        self.f1, self.f2, self.f3 = self.fingers
        self.steps = 0
        self.t = 0.0
        self._phase = 0.0
        self._phase_inc = scene.fingers[1].pwm_hz * self.dt
        self._rest_every = max(1, int(round(0.01 * self.hz)))  # repetition bookkeeping at 100 Hz
        for f in self.fingers:
            f.scatter = 1.0 + f.m.scatter_pct / 100.0 * self._rng_phys.gauss(0.0, 1.0)
            f.at_rest = True
        self.scene_id = 0
        self._reset_object("none", None)
        self._arm_idle()
        if scene.sim.default_object != "none":
            self.place(scene.sim.default_object)

    # ------------------------------------------------------------ inputs
    def set_duty(self, duty_pct) -> None:
        for f, d in zip(self.fingers, duty_pct):
            f.set_duty(d / 100.0)

    def _reset_object(self, kind: str, om: ObjectModel | None) -> None:
        self.kind = kind
        self.om = om
        self.deformed = False
        self.broken = False
        self.dropped = False
        self.max_squeeze = 0.0
        self.slip_mm = 0.0
        self._slip_v = 0.0
        self.yield_n = math.inf
        self.break_n = math.inf
        self.mass = 0.0
        self.mu = 0.0
        self._k = 0.0
        self._h = 0.0
        for f in self.fingers:
            f.clear_contact()

    def place(self, kind: str, distance_mm=None, trial_seed: int | None = None, scene_id: int = 0) -> None:
        """Put an object (or none) in the hand's reach; per-trial properties from trial_seed."""
        if kind == "none":
            self._reset_object("none", None)
            self.scene_id = scene_id
            return
        om = self.scene.object(kind)
        dist = list(om.distance_mm) if distance_mm is None else [float(x) for x in distance_mm]
        if len(dist) != 3:
            raise ValueError(f"distance_mm needs 3 values, got {dist!r}")
        rng = np.random.default_rng(trial_seed) if trial_seed is not None else self._rng_obj
        draws = rng.standard_normal(2)
        u = rng.random()
        self._reset_object(kind, om)
        self.scene_id = scene_id
        self.mass, self.mu = om.mass_kg, om.friction
        jitter = max(0.05, 1.0 + om.stiffness_jitter_pct / 100.0 * float(draws[1]))
        self._k = om.stiffness_n_per_mm * jitter
        self._h = om.hardening_n_per_mm2 * jitter
        if om.yield_mean_n > 0.0:
            self.yield_n = max(om.yield_min_n, om.yield_mean_n + om.yield_sd_n * float(draws[0]))
        if om.break_max_n > 0.0:
            self.break_n = om.break_min_n + (om.break_max_n - om.break_min_n) * float(u)
        self._dist = dist
        for f, d in zip(self.fingers, dist):
            f.set_contact(d, self._k, self._h)
        self._arm_idle()

    def _arm_idle(self) -> None:
        self.lifted = False
        self.shaking = False
        self._arm_t = 0.0
        self._lift_s = 0.0
        self._height = 0.0
        self._pulses: list[tuple[float, float, float]] = []  # (t_start, duration, amplitude)
        self._pulse_i = 0
        self._shake_end = 0.0

    def action(self, action: str, height_m: float = 0.3, shake_s: float = 2.0, seed: int = 0) -> None:
        if action == "lift-shake":
            arm = self.scene.arm
            self._arm_idle()
            self.lifted = True
            self._lift_s = arm.lift_s
            self._height = height_m
            rng = np.random.default_rng(seed)
            peak = max(0.0, float(arm.shake_peak_mean_m_s2 + arm.shake_peak_sd_m_s2 * rng.standard_normal()))
            pulses = []
            t = arm.lift_s
            sign = 1.0 if rng.random() < 0.5 else -1.0
            while t < arm.lift_s + shake_s:
                dur = float(rng.uniform(arm.shake_pulse_min_s, arm.shake_pulse_max_s))
                dur = min(dur, arm.lift_s + shake_s - t)
                if dur < 0.01:
                    break
                pulses.append([t, dur, sign * peak * float(rng.uniform(0.4, 1.0))])
                sign = -sign
                t += dur
            if pulses:  # the trial's peak acceleration, upwards (adds to the load), once
                up = [p for p in pulses if p[2] > 0] or pulses
                up[int(rng.integers(len(up)))][2] = peak
            self._pulses = [tuple(p) for p in pulses]
            self._shake_end = arm.lift_s + shake_s
            if self.kind != "none" and not self.dropped and not all(f.in_contact for f in self.fingers):
                self._drop()
        elif action == "lower":
            self._arm_idle()
        elif action == "release-object":
            self._reset_object("none", None)
            self._arm_idle()
        else:
            raise ValueError(f"unknown action {action!r}")

    def _drop(self) -> None:
        self.dropped = True
        self._slip_v = 0.0
        for f in self.fingers:
            f.clear_contact()

    # ------------------------------------------------------------ dynamics
    def _arm_accel(self) -> float:
        """Vertical acceleration of the hand (m/s^2, up positive) at arm time _arm_t."""
        t = self._arm_t
        if t < self._lift_s:
            tau = t / self._lift_s
            return self._height / (self._lift_s ** 2) * (60.0 * tau - 180.0 * tau * tau + 120.0 * tau ** 3)
        pulses = self._pulses
        i = self._pulse_i
        while i < len(pulses) and t >= pulses[i][0] + pulses[i][1]:
            i += 1
        self._pulse_i = i
        if i >= len(pulses):
            self.shaking = False
            return 0.0
        t0, dur, amp = pulses[i]
        if t < t0:
            return 0.0
        self.shaking = True
        return amp * math.sin(math.pi * (t - t0) / dur)

    def step(self) -> None:
        self.steps += 1
        self.t = self.steps * self.dt
        ph = self._phase + self._phase_inc
        if ph >= 1.0:
            ph -= 1.0
        self._phase = ph
        s = math.sin(_TWO_PI * ph)
        f1, f2, f3 = self.f1, self.f2, self.f3
        f1.step(s)
        f2.step(s)
        f3.step(s)
        if self.steps % self._rest_every == 0:
            self._check_rest()
        if self.om is None or self.dropped:
            if self.lifted:
                self._arm_t += self.dt
                self._arm_accel()
            return
        a, b, c = f1.force, f2.force, f3.force
        sq = a + b if a + b > c else c
        if sq > self.max_squeeze:
            self.max_squeeze = sq
            if not self.deformed and sq > self.yield_n:
                self._deform()
            if not self.broken and sq > self.break_n:
                self.broken = True
                for f in self.fingers:  # the shell gives way: nothing left to press on
                    f.clear_contact()
        if self.lifted:
            self._arm_t += self.dt
            acc = self._arm_accel()
            if not (f1.in_contact and f2.in_contact and f3.in_contact):
                self._drop()
                return
            m = self.mass
            excess = m * (self.scene.arm.g_m_s2 + acc) - self.mu * (a + b + c)
            v = self._slip_v
            if excess > 0.0 or v > 0.0:
                v += excess / m * self.dt
                if v < 0.0:
                    v = 0.0
                self._slip_v = v
                self.slip_mm += v * self.dt * 1000.0
                if self.slip_mm > self.scene.arm.slip_drop_mm:
                    self._drop()

    def _check_rest(self) -> None:
        """A repetition ends when the finger is back at rest; the next one gets a new scatter gain.

        The gain is an AR(1) sequence over repetitions (correlation scatter_rho), constant
        within a repetition, so every ramp is the same quartic scaled by a few percent.
        """
        g = self._rng_phys.gauss
        for f in self.fingers:
            rest = f.theta < REST_DEG
            if f.at_rest and not rest:
                m = f.m
                rho = m.scatter_rho
                f.scatter = 1.0 + rho * (f.scatter - 1.0) + m.scatter_pct / 100.0 * math.sqrt(1.0 - rho * rho) * g(0.0, 1.0)
            f.at_rest = rest

    def _deform(self) -> None:
        om = self.om
        self.deformed = True
        self._k *= om.deformed_stiffness_factor
        self._h *= om.deformed_stiffness_factor
        for f, d in zip(self.fingers, self._dist):
            if f.th_c == math.inf:
                continue
            f.set_stiffness(self._k, self._h)
            f.th_c += om.dent_mm / f.mm_per_deg  # permanent dent: the wall sits further in

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds * self.hz))):
            self.step()

    # ------------------------------------------------------------ outputs
    def sensor_adc(self) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
        """One sensor frame: (flex, fsr, pressure) ADC counts per finger, with fresh noise."""
        g = self._rng_sens.gauss
        flex, fsr, press = [], [], []
        for f in self.fingers:
            m = f.m
            fc = f.flex_c
            r = sensors.flex_resistance_ohm(f.theta, fc)
            flex.append(sensors.adc_from_ratio(r / (r + fc.r_divider_ohm) + g(0.0, m.flex_noise_counts) / fc.adc_max,
                                               fc.adc_max))
            ft = f.force + f.internal_force(f.theta) * f.scatter
            sd = m.noise_n * (ft / m.noise_ramp_n if ft < m.noise_ramp_n else 1.0)
            fsr.append(sensors.fsr_force_to_adc(ft + g(0.0, sd) if sd > 0.0 else ft, f.fsr_c))
            press.append(sensors.pressure_kpa_to_adc(f.p + f.p_rip, f.press_c))
        return tuple(flex), tuple(fsr), tuple(press)

    def squeeze_n(self) -> float:
        a, b, c = self.f1.force, self.f2.force, self.f3.force
        return max(c, a + b)

    def truth(self) -> dict:
        """The fields of contract.SimTruth except t_ns."""
        fs = self.fingers
        if self.kind == "scale":
            reading = sum(f.force for f in fs)
        elif self.kind == "none" or self.dropped:
            reading = 0.0
        else:
            reading = self.squeeze_n()
        return {
            "sim_time_s": self.t,
            "duty_pct": [f.duty * 100.0 for f in fs],
            "pressure_kpa": [f.p + f.p_rip for f in fs],
            "bend_deg": [f.theta for f in fs],
            "force_contact_n": [f.force for f in fs],
            "object": self.kind,
            "object_reading_n": min(reading, 1000.0),
            "deformed": self.deformed,
            "broken": self.broken,
            "dropped": self.dropped,
            "lifted": self.lifted,
            "shaking": self.shaking,
            "max_squeeze_n": min(self.max_squeeze, 1000.0),
            "slip_mm": self.slip_mm,
            "scene_id": self.scene_id,
        }
