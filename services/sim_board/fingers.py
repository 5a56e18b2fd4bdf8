"""One finger of each plant (`Finger`: the first model, `RealFinger`: the physical one) and the
bend geometry they share (pure, no I/O; physics.py holds the hand around them)."""

from __future__ import annotations

import math
from dataclasses import replace

from softhand.config import FingerSection, FlexCircuit, FsrCircuit, PressureCircuit

from . import components as C
from .scene import FingerModel

_DEG = math.pi / 180.0
_F_PEAK_RAD = 2.3311223704144226  # argmax of (1 - cos t) / t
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


def arc_centroid(theta_rad: float) -> tuple[float, float]:
    """Centroid of a uniform constant-curvature finger bent by theta, per mm of its length.

    (along the straight finger's axis from the base, towards the side it bends to):
    ((1 - cos t) / t^2, (t - sin t) / t^2), from (1/2, 0) straight to (4/pi^2, (pi/2 - 1) 4/pi^2) at 90 deg.
    """
    t2 = theta_rad * theta_rad
    if theta_rad < 1e-2:  # series: the closed form loses digits to cancellation near 0
        return 0.5 - t2 / 24.0 + t2 * t2 / 720.0, theta_rad * (1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0)
    return (1.0 - math.cos(theta_rad)) / t2, (theta_rad - math.sin(theta_rad)) / t2


def inertial_closing_n(mass_kg: float, length_mm: float, contact_arm_mm: float, theta_deg: float,
                       acc_axial_m_s2: float, acc_toward_m_s2: float) -> float:
    """The finger's own mass under the arm's acceleration, as a contact force at the contact arm (N, > 0 closes).

    `acc_axial` / `acc_toward` are the pseudo-acceleration the finger feels (minus the hand's acceleration)
    along the straight finger's axis (base to tip) and across it towards the side it bends to (the object).
    Its torque about the base is m (x_c acc_toward - y_c acc_axial), (x_c, y_c) the arc's centroid: a pull
    along the axis straightens a bent finger (opens it), a push towards the object closes it. The torque is
    reacted where the pressure's is, at the contact arm (RealFinger's torque balance is written in N there).
    """
    x, y = arc_centroid(theta_deg * _DEG)
    return mass_kg * length_mm * (x * acc_toward_m_s2 - y * acc_axial_m_s2) / contact_arm_mm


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

    def board_pressure_kpa(self) -> float:
        """What the board's pressure sensor sees (the first model: the chamber and its ripple)."""
        return self.p + self.p_rip

    def internal_force(self, theta: float) -> float:
        if theta <= 0.0:
            return 0.0
        x = theta / self.fi_ref
        c1, c2, c3, c4 = self.fi_c
        f = (((c4 * x + c3) * x + c2) * x + c1) * x
        return f if f > 0.0 else 0.0


class RealFinger:
    """One finger of the physical plant (realistic / harsh profiles).

    Valve (firmware PWM, dead times) -> line volume -> restriction -> chamber (orifice
    flow, isothermal, compliant) -> silicone play and creep -> torque balance with the
    finger's own free-bend stiffness, a viscous bend rate and the object's spring
    (implicit step, so a rigid object is stable at 1 ms). Sensor states (FSR
    hysteresis and creep, flex play and relaxation) advance in `sensor_tick`.
    """

    def __init__(self, i: int, m: FingerModel, fc: FingerSection, dt: float):
        self.i, self.m, self.dt = i, m, dt
        self.pwm = C.FirmwarePwm()
        self.valve = C.Valve(m.valve_delay_on_ms / 1000.0, m.valve_delay_off_ms / 1000.0)
        self.a_valve = C.orifice_area_cd(m.valve_orifice_mm, m.valve_cd)
        self.a_line = C.orifice_area_cd(m.line_orifice_mm, m.valve_cd)
        self.c_line = C.capacitance_kg_per_kpa(m.line_volume_ml, 0.0, 0.0)
        self.th_max = m.theta_max_deg
        self.p0 = m.p0_kpa
        # N of contact force per kPa of pressure: P * A * e is the torque, reacted at the contact arm
        self.k_p = m.chamber_area_mm2 * 1e-6 * m.chamber_offset_mm * 1e-3 * 1000.0 / (m.contact_arm_mm * 1e-3)
        # viscous bend rate: free-space small-signal time constant tau_bend at 0 deg
        self.b = m.tau_bend_s * self.k_p * self.p0 / self.th_max
        self.hyst = C.Branch(m.act_hyst_pct / 100.0, m.act_hyst_span_kpa)
        self.a_creep = 1.0 - math.exp(-dt / m.act_creep_s)
        self.creep_c = m.act_creep_pct / 100.0
        self.fsr_c: FsrCircuit = fc.fsr
        self.flex_c: FlexCircuit = fc.flex
        self.press_c: PressureCircuit = fc.pressure
        self.duty = 0.0
        self.p_line = 0.0
        self.p = 0.0
        self.p_rip = 0.0  # the ideal model's ripple term; the plant's ripple is in p itself
        self.p_eff = 0.0
        self.z_creep = 0.0
        self.theta = 0.0
        self.force = 0.0
        self.in_contact = False
        self.scatter = 1.0
        self.at_rest = True
        self.m_in = 0.0  # supply draw of the last step, kg/s
        self.theta0 = 0.0  # the bend at the start of the step (the implicit step's start)
        self.load_n = 0.0  # the object's load on this finger, as an opening contact force (balance.share_load)
        self.mass_kg = 0.0  # the finger's own mass (Hand, from the scene's finger_inertia)
        self.inertia_n = 0.0  # that mass under the arm's acceleration, as an opening contact force (Hand._arm_step)
        # sensor states
        self.fsr_load = 0.0
        self.fsr_u = 0.0  # 0 = loading branch, 1 = unloading branch
        self.fsr_age_s = 0.0
        self.flex_play = C.Play(h=m.flex_hyst_deg / 2.0)
        self.flex_z = 0.0
        self.clear_contact()

    clear_contact = Finger.clear_contact
    set_stiffness = Finger.set_stiffness

    def set_contact(self, distance_mm: float, k_n_per_mm: float, h_n_per_mm2: float) -> None:
        Finger.set_contact(self, distance_mm, k_n_per_mm, h_n_per_mm2)
        self.th_c0 = self.th_c

    def shift(self, y_mm: float) -> None:
        """The object moved y_mm nearer to this finger: contact comes earlier (linearised reach).

        The contact force follows at once (the bend is the same; the indentation changed)."""
        if self.th_c != math.inf:
            self.th_c = self.th_c0 - y_mm / self.mm_per_deg
            x = self.theta - self.th_c
            self.in_contact = x > 0.0
            self.force = self.ka * x + self.kb * x * x if x > 0.0 else 0.0

    def force_at(self, y_mm: float) -> tuple[float, float]:
        """(contact force N, d force / d y_mm) were the object y_mm nearer, at the present bend."""
        if self.th_c == math.inf:
            return 0.0, 0.0
        x = self.theta - self.th_c0 + y_mm / self.mm_per_deg
        if x <= 0.0:
            return 0.0, 0.0
        return self.ka * x + self.kb * x * x, (self.ka + 2.0 * self.kb * x) / self.mm_per_deg

    def set_duty(self, duty_frac: float) -> None:
        self.duty = self.pwm.set_duty(duty_frac)

    def step(self, t0: float, dt: float, p_supply_kpa: float, edges: list) -> None:
        """Advance by dt from t0; `edges` are this step's coil transitions (t, on)."""
        frac = self.valve.step(t0, t0 + dt, edges)
        atm = C.P_ATM_KPA
        pl = self.p_line + atm
        pc = self.p + atm
        m_in = frac * C.orifice_mass_flow(p_supply_kpa + atm, pl, self.a_valve) if frac > 0.0 else 0.0
        m_out = (1.0 - frac) * C.orifice_mass_flow(pl, atm, self.a_valve) if frac < 1.0 else 0.0
        m_r = C.orifice_mass_flow(pl, pc, self.a_line)
        m = self.m
        self.p_line = max(self.p_line + (m_in - m_out - m_r) * dt / self.c_line, -0.5)
        c_ch = C.capacitance_kg_per_kpa(m.chamber_volume_ml, m.chamber_compliance_ml_per_kpa, self.p)
        self.p = max(self.p + m_r * dt / c_ch, 0.0)
        self.m_in = m_in
        # silicone: hysteresis (a loading and an unloading branch) on the pressure's torque, and
        # stress relaxation of the finger's own elastic torque (standard linear solid: act_creep_pct
        # of it relaxes with act_creep_s), so the bend creeps under constant pressure and the force
        # on a rigid object rises a little while the pressure stands still
        self.p_eff = self.hyst.update(self.p)
        self.theta0 = self.theta
        self._bend(dt)
        self.z_creep += (self.p_free(self.theta) - self.z_creep) * self.a_creep

    def rebend(self, dt: float) -> None:
        """Solve this step's bend again from its start (the object moved within the step: balance.balance_step)."""
        self._bend(dt)

    def p_free(self, theta: float) -> float:
        """The pressure that holds `theta` in free space (inverse of theta_max (1 - exp(-P / p0)))."""
        return -self.p0 * math.log(1.0 - theta / self.th_max)

    def _bend(self, dt: float) -> None:
        """Implicit step of b dtheta/dt = k_p (P_eff - P_free(theta) + c z) - F_obj(theta) - load - inertia.

        The finger's rotational inertia (I d2theta/dt2, I ~ m L^2 / 3 ~ 7e-5 kg m^2) is left out: against a
        cup's contact stiffness it resonates near 20-25 Hz, 4x above the shake's 2.5-6 Hz (the quasi-static
        torque is within ~7 %), and in free space it is near critically damped (ratio ~0.7-0.9 with `b`), so the
        arm's pulses act through the quasi-static `inertia_n` (docs/decisions/0027-finger-inertia-under-shake.md)."""
        th0 = self.theta0
        kp, b_dt, p0, thm = self.k_p, self.b / dt, self.p0, self.th_max
        pe = self.p_eff + self.creep_c * self.z_creep
        thc, ka, kb = self.th_c, self.ka, self.kb
        load = (self.load_n if thc != math.inf else 0.0) + self.inertia_n
        hi = thm * (1.0 - 1e-9)
        th = th0
        for _ in range(30):
            x = th - thc
            if x > 0.0:
                fo, dfo = ka * x + kb * x * x, ka + 2.0 * kb * x
            else:
                fo, dfo = 0.0, 0.0
            g = kp * (pe + p0 * math.log(1.0 - th / thm)) - fo - load - b_dt * (th - th0)
            dg = -kp * p0 / (thm - th) - dfo - b_dt
            step = g / dg
            th_new = th - step
            if th_new >= hi:
                th_new = 0.5 * (th + hi)
            if abs(th_new - th) < 1e-7:
                th = th_new
                break
            th = th_new
        self.theta = th
        x = th - thc
        if x > 0.0:
            self.force = ka * x + kb * x * x
            self.in_contact = True
        else:
            self.force = 0.0
            self.in_contact = False

    # ------------------------------------------------------------ sensors
    def board_pressure_kpa(self) -> float:
        """The board's pressure sensor sits on the valve manifold: it sees the line, ripple and all."""
        return self.p_line

    def internal_force(self, theta: float) -> float:
        """Strip bending: the layers touch past fi_onset; a power law of the excess bend (not a polynomial)."""
        m = self.m
        x = theta - m.fi_onset_deg
        if x <= 0.0:
            return 0.0
        return m.fi_ref_n * (x / (m.internal_ref_deg - m.fi_onset_deg)) ** m.fi_exp

    def fsr_conductance_s(self, share: float) -> float:
        """The strip's conductance now, before hysteresis and creep: both contacts in parallel."""
        m = self.m
        fc = self.force
        flat = 1.0 - m.fi_flatten * (fc / m.fi_flatten_n if fc < m.fi_flatten_n else 1.0)
        g_int = C.fsr_conductance_s(self.internal_force(self.theta) * flat)
        g_ext = C.fsr_conductance_s(share * fc + m.fsr_preload_n) if fc > 0.0 or m.fsr_preload_n > 0.0 else 0.0
        return m.fsr_sensitivity * (g_int + g_ext)

    def sensor_tick(self, share: float, dt: float) -> None:
        """Advance the sensors' memory (FSR branch and creep age, flex play and relaxation) by dt."""
        m = self.m
        g = self.fsr_conductance_s(share)
        g0 = self.fsr_load
        if g <= 0.0:
            self.fsr_u = 0.0
            self.fsr_age_s = 0.0
        else:
            if g0 > 0.0:
                dl = math.log(g / g0)
                u = self.fsr_u - dl / m.fsr_hyst_span
                self.fsr_u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
                self.fsr_age_s = self.fsr_age_s * math.exp(-abs(dl) / 0.05) + dt
            else:
                self.fsr_age_s = dt
        self.fsr_load = g
        th = self.flex_play.update(self.theta)
        self.flex_z += (th - self.flex_z) * (1.0 - math.exp(-dt / m.flex_relax_s))

    def fsr_ratio(self, share: float, noise: float) -> float:
        m = self.m
        g = self.fsr_conductance_s(share)
        if g > 0.0:
            f = (1.0 + m.fsr_hyst_pct / 100.0 * self.fsr_u) * (
                1.0 + m.fsr_creep_pct_per_decade / 100.0 * math.log10(1.0 + self.fsr_age_s))
            g *= f ** 0.8  # the reading's force error, in conductance (R ~ F^-0.8)
        c = self.fsr_c
        rm = c.r_divider_ohm
        return rm * g / (rm * g + 1.0) + noise / c.adc_max  # V/Vcc = Rm / (Rm + R) = Rm G / (Rm G + 1)

    def flex_bend_read_deg(self) -> float:
        th = self.flex_play.y
        return th + self.m.flex_relax_pct / 100.0 * (th - self.flex_z)

    def flex_ratio(self, noise: float) -> float:
        c = self.flex_c
        m = self.m
        r = c.r_flat_ohm * m.flex_r_scale + (c.r_bent_ohm - c.r_flat_ohm) * m.flex_span_scale * (
            self.flex_bend_read_deg() / c.bent_deg)
        r = r if r > 1.0 else 1.0
        return r / (r + c.r_divider_ohm) + noise / c.adc_max
