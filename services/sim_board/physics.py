"""The simulated hand: pneumatics, bending, contact, sensors, objects, arm (pure, no I/O).

Two plants behind one API, chosen by the scene's profile (docs/decisions/0018-sim-profiles.md):
`realistic` / `harsh` run the physical plant (`RealFinger`, parts in components.py), `ideal`
the first model (`Finger`). docs/sim.md describes both and lists every parameter's source.

Public API (stable; the firmware-in-the-loop board and the sim-board use only this):

    hand = Hand(scene, hand_cfg.fingers, seed=1, physics_hz=1000.0)   # dt = 1 / physics_hz
    hand.place(kind, distance_mm=None, trial_seed=None, scene_id=0)   # an object, or "none"
    hand.action("lift-shake" | "lower" | "release-object", height_m, shake_s, seed)
    hand.wiring.set(finger, "fsr" | "flex" | "pressure", "open" | "short" | "stuck" | "clear")  # broken sensors
    hand.set_duty([d1, d2, d3])        # valve duty %, through the firmware's PWM (1/256 steps)
    hand.step()                        # one dt with the duties above ...
    hand.step(coil_on=(b1, b2, b3))    # ... or with the valve coils' pin states (bool, or the
                                       #     energised fraction of the step), realistic / harsh
    hand.run(seconds)                  # step() repeatedly
    hand.sensor_volts() / sensor_ratios() / sensor_adc()   # (flex, fsr, pressure) per finger
    hand.truth()                       # contract.SimTruth fields except t_ns
    hand.t, hand.steps, hand.fingers   # sim time (s), step count, per-finger state (read only)

Inputs are only the valve drive (duty or coil pins) and time; outputs only the sensor
voltages and the truth. Fixed-step and scalar so that 1 kHz with three fingers costs a
few percent of one core in pure Python (the physical plant about ten times the first
model). Everything random comes from generators seeded from `seed` (and from
`trial_seed` / `action.seed` for per-trial object properties and shakes), so the same
inputs give the same trajectory.
"""

from __future__ import annotations

import math
import random

import numpy as np

from softhand import sensors

from . import components as C
from .balance import BALANCE_MAX_MM, balance_step, share_load, solve_balance  # noqa: F401 (re-exported)
from .fingers import _DEG, Finger, RealFinger, contact_bend_deg, inertial_closing_n, reach, reach_slope  # noqa: F401 (re-exported)
from .scene import ObjectModel, Scene
from .wiring import SensorWiring

_TWO_PI = 2.0 * math.pi
SCALE_RESOLUTION_KG = 0.001  # the estimation-accuracy reference: a kitchen scale reading in grams
REST_DEG = 1.0  # a finger below this bend is at rest (between repetitions)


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
        self.profile = scene.profile
        self.real = scene.profile != "ideal"
        cls = RealFinger if self.real else Finger
        self.fingers = [cls(i, scene.fingers[i], fingers_cfg[i], self.dt) for i in (1, 2, 3)]
        sup = scene.supply
        self.p_supply = sup.p_set_kpa  # gauge, kPa (realistic / harsh)
        self._c_supply = C.capacitance_kg_per_kpa(sup.volume_ml, 0.0, 0.0)
        self._pump_kg_s = sup.pump_free_flow_l_min / 60000.0 * C.RHO_N
        self._edges: list = []
        self._y_mm = 0.0  # object offset towards finger 3 (placement jitter), realistic / harsh
        self._share = 1.0
        self.f1, self.f2, self.f3 = self.fingers
        fi = scene.finger_inertia
        self._inertia = self.real and fi.enabled and fi.torque_scale > 0.0  # the fingers' own mass shaken (0027)
        self._inertia_scale = fi.torque_scale
        if self.real:
            for f in self.fingers:
                f.mass_kg = fi.mass_kg(f.m.length_mm)
        self.steps = 0
        self.t = 0.0
        self._phase = 0.0
        self._phase_inc = scene.fingers[1].pwm_hz * self.dt
        self._rest_every = max(1, int(round(0.01 * self.hz)))  # repetition bookkeeping at 100 Hz
        for f in self.fingers:
            f.scatter = 1.0 + f.m.scatter_pct / 100.0 * self._rng_phys.gauss(0.0, 1.0)
            f.at_rest = True
        self.scene_id = 0
        self.wiring = SensorWiring(len(self.fingers))  # sim/action sensor-fault: broken sensors (wiring.py)
        self._reset_object("none", None)
        self._arm_idle()
        if scene.sim.default_object != "none":
            self.place(scene.sim.default_object)

    # ------------------------------------------------------------ inputs
    def set_duty(self, duty_pct) -> None:
        """The valve duty per finger (%), as the board applies it (realistic: the firmware's 1/256 steps)."""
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
        self._unload()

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
        self._y_mm = 0.0
        self.scene_id = scene_id
        self.mass, self.mu = om.mass_kg, om.friction
        jitter = max(0.05, 1.0 + om.stiffness_jitter_pct / 100.0 * float(draws[1]))
        self._k = om.stiffness_n_per_mm * jitter
        self._h = om.hardening_n_per_mm2 * jitter
        if om.yield_mean_n > 0.0:
            self.yield_n = max(om.yield_min_n, om.yield_mean_n + om.yield_sd_n * float(draws[0]))
        if om.break_max_n > 0.0:
            self.break_n = om.break_min_n + (om.break_max_n - om.break_min_n) * float(u)
        if self.real:  # placement jitter: the object sits y mm nearer finger 3 (further from 1 and 2)
            y = om.placement_jitter_mm * (2.0 * float(rng.random()) - 1.0)
            dist = [dist[0] + y, dist[1] + y, max(0.0, dist[2] - y)]
            self._share = om.fsr_share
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
        self._tilt_tan = 0.0  # the shake's sideways component per unit of its vertical one (this trial's axis)
        self.acc_up_m_s2 = 0.0  # the hand's acceleration now: upwards ...
        self.acc_side_m_s2 = 0.0  # ... and sideways in the bending plane, towards finger 3
        if self.real:
            for f in self.fingers:
                f.inertia_n = 0.0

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
            # the shake's axis in the bending plane, drawn after the vertical pulses (which stay as they were)
            tilt_deg = arm.shake_tilt_max_deg * (2.0 * float(rng.random()) - 1.0)
            self._tilt_tan = math.tan(tilt_deg * _DEG)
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
        self._unload()

    def _unload(self) -> None:
        if self.real:
            for f in self.fingers:
                f.load_n = 0.0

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

    def _arm_step(self) -> None:
        """Advance the arm by dt: the hand's acceleration now, and the fingers' own mass under it (0027).

        The fingers point down from the palm (the hand above the object, as for arm.finger_load). Hand
        acceleration a gives the pseudo-acceleration -a: upwards a pulls along each finger's axis towards its
        tip (opens all three alike); sideways towards finger 3 it pushes fingers 1 and 2 away from the object
        (opens them) and finger 3 towards it (closes it). Set here, used by the fingers' next step (1 ms later).
        """
        self._arm_t += self.dt
        up = self._arm_accel()
        side = self._tilt_tan * up if self._arm_t >= self._lift_s else 0.0  # the lift is straight up
        self.acc_up_m_s2, self.acc_side_m_s2 = up, side
        if self._inertia:
            sc = self._inertia_scale
            for f, towards in zip(self.fingers, (-side, -side, side)):  # 1 and 2 bend towards +y, 3 towards -y
                m = f.m
                f.inertia_n = -sc * inertial_closing_n(f.mass_kg, m.length_mm, m.contact_arm_mm, f.theta, up, towards)

    def step(self, coil_on=None) -> None:
        """Advance one physics step (dt = 1 / physics_hz).

        Without `coil_on` the valves follow the duties of set_duty() through the firmware's
        PWM (realistic / harsh) or the first model's averaged valve (ideal). A
        firmware-in-the-loop board passes `coil_on` instead: per finger the coil's pin
        state during this step (bool, or the energised fraction 0..1), realistic / harsh only.
        """
        if self.real:
            self._step_real(coil_on)
            return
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
        self._objects_step()

    def _step_real(self, coil_on) -> None:
        t0 = self.t
        dt = self.dt
        self.steps += 1
        self.t = t1 = self.steps * dt
        edges = self._edges
        ps = self.p_supply
        draw = 0.0
        for k, f in enumerate(self.fingers):
            edges.clear()
            if coil_on is None:
                f.pwm.coil_edges(t0, t1, edges)
            else:
                on = coil_on[k]
                frac = float(on)
                if frac >= 1.0 or frac <= 0.0:
                    if (frac >= 1.0) != f.pwm.coil:
                        f.pwm.coil = frac >= 1.0
                        edges.append((t0, f.pwm.coil))
                else:  # energised for the first `frac` of the step
                    if not f.pwm.coil:
                        edges.append((t0, True))
                    edges.append((t0 + frac * dt, False))
                    f.pwm.coil = False
            f.step(t0, dt, ps, edges)
            draw += f.m_in
        # supply: pump through the regulator (proportional band) into the manifold, valves draw from it
        sup = self.scene.supply
        opening = (sup.p_set_kpa - ps) / sup.regulator_band_kpa
        opening = 0.0 if opening < 0.0 else (1.0 if opening > 1.0 else opening)
        pump = self._pump_kg_s * max(0.0, 1.0 - ps / sup.pump_max_kpa) * opening
        self.p_supply = min(max(ps + (pump - draw) * dt / self._c_supply, 0.0), sup.pump_max_kpa)
        if self.steps % self._rest_every == 0:
            self._check_rest()
            share = self._share if self.om is not None and not self.dropped else 1.0
            for f in self.fingers:
                f.sensor_tick(share, self._rest_every * dt)
        self._objects_step()

    def _objects_step(self) -> None:
        """Squeeze, yield and break, lift, shake and slip (the same for every profile)."""
        f1, f2, f3 = self.f1, self.f2, self.f3
        if self.lifted:
            self._arm_step()
        if self.om is None or self.dropped:
            return
        if self.real and self.om.movable:  # on the table its friction holds it; lifted, it goes along sideways
            hold = 0.0 if self.lifted else self.mu * self.mass * self.scene.arm.g_m_s2  # with the hand (0027)
            centre = self.mass * self.acc_side_m_s2 if self.lifted else 0.0
            self._y_mm = balance_step(self.fingers, self._y_mm, centre, hold, self.dt)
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
            acc = self.acc_up_m_s2
            if not (f1.in_contact and f2.in_contact and f3.in_contact):
                self._drop()
                return
            m = self.mass
            weight = m * (self.scene.arm.g_m_s2 + acc)
            excess = weight - self.mu * (a + b + c)
            v = self._slip_v
            if excess > 0.0 or v > 0.0:
                v += excess / m * self.dt
                if v < 0.0:
                    v = 0.0
                self._slip_v = v
                self.slip_mm += v * self.dt * 1000.0
                if self.slip_mm > self.scene.arm.slip_drop_mm:
                    self._drop()
                    return
            if self.real and self.scene.arm.finger_load:
                cap = self.mu * (a + b + c)  # friction carries at most mu N, either way (upwards: not a slip)
                share_load(self.fingers, (a, b, c), cap if self._slip_v > 0.0 else max(-cap, min(weight, cap)))
        elif self.real:
            self._unload()  # on the table: the table carries the weight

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
            if self.real:
                f.th_c0 += om.dent_mm / f.mm_per_deg

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds * self.hz))):
            self.step()

    # ------------------------------------------------------------ outputs
    def sensor_ratios(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """One sensor frame as divider outputs V_out / V_cc (flex, fsr, pressure) per finger, fresh noise.

        Multiply by the circuit's v_cc for volts (`sensor_volts`); the ADC is ratiometric.
        """
        g = self._rng_sens.gauss
        flex, fsr, press = [], [], []
        if self.real:
            share = self._share if self.om is not None and not self.dropped else 1.0
            for f in self.fingers:
                m = f.m
                sd = math.hypot(m.flex_noise_counts, m.flex_switch_noise_counts)
                flex.append(f.flex_ratio(g(0.0, sd) if sd > 0.0 else 0.0))
                fsr.append(f.fsr_ratio(share, g(0.0, m.fsr_noise_counts) if m.fsr_noise_counts > 0.0 else 0.0))
                # the board's pressure sensor sits on the valve manifold: it sees the line pressure
                press.append(f.press_c.a_per_kpa * f.board_pressure_kpa() + f.press_c.b)
            return self.wiring.apply(tuple(flex), tuple(fsr), tuple(press))
        for f in self.fingers:
            m = f.m
            fc = f.flex_c
            r = sensors.flex_resistance_ohm(f.theta, fc)
            flex.append(r / (r + fc.r_divider_ohm) + g(0.0, m.flex_noise_counts) / fc.adc_max)
            ft = f.force + f.internal_force(f.theta) * f.scatter
            sd = m.noise_n * (ft / m.noise_ramp_n if ft < m.noise_ramp_n else 1.0)
            fr = ft + g(0.0, sd) if sd > 0.0 else ft
            rf = sensors.fsr_resistance_ohm(fr, f.fsr_c)
            rm = f.fsr_c.r_divider_ohm
            fsr.append(0.0 if rf == math.inf else rm / (rm + rf))
            press.append(f.press_c.a_per_kpa * f.board_pressure_kpa() + f.press_c.b)
        return self.wiring.apply(tuple(flex), tuple(fsr), tuple(press))

    def sensor_volts(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """`sensor_ratios` in volts (each circuit's v_cc; the pressure sensor at the FSR's supply)."""
        fl, fs, pr = self.sensor_ratios()
        fg = self.fingers
        return (tuple(x * f.flex_c.v_cc for x, f in zip(fl, fg)), tuple(x * f.fsr_c.v_cc for x, f in zip(fs, fg)),
                tuple(x * f.fsr_c.v_cc for x, f in zip(pr, fg)))

    def sensor_adc(self) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
        """One sensor frame: (flex, fsr, pressure) ADC counts per finger, with fresh noise."""
        fl, fs, pr = self.sensor_ratios()
        fg = self.fingers
        return (tuple(sensors.adc_from_ratio(x, f.flex_c.adc_max) for x, f in zip(fl, fg)),
                tuple(sensors.adc_from_ratio(x, f.fsr_c.adc_max) for x, f in zip(fs, fg)),
                tuple(sensors.adc_from_ratio(x, f.press_c.adc_max) for x, f in zip(pr, fg)))

    def squeeze_n(self) -> float:
        a, b, c = self.f1.force, self.f2.force, self.f3.force
        return max(c, a + b)

    def truth(self) -> dict:
        """The fields of contract.SimTruth except t_ns."""
        fs = self.fingers
        if self.kind == "scale":
            reading = sum(f.force for f in fs)
            if self.real:  # a kitchen scale: the total normal force at 1 g resolution
                q = SCALE_RESOLUTION_KG * self.scene.arm.g_m_s2
                reading = round(reading / q) * q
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
