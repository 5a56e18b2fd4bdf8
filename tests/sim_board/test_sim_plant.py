"""The realistic plant (profiles realistic / harsh): components, pneumatics, sensors' nuisance, objects.

Pure (no bus, no pty). Each test checks a physical property the model must have, not a
number copied from the model's own parameters where a law can be checked instead.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from softhand import sensors
from softhand.config import ConfigError, load_hand
from softhand_services.sim_board import components as C
from softhand_services.sim_board.physics import SCALE_RESOLUTION_KG, Finger, Hand, RealFinger
from softhand_services.sim_board.scene import apply_profile, load_scene, scene_from_dict

pytestmark = pytest.mark.timeout(60)

CFG = load_hand()
REAL = load_scene(profile="realistic")


def hand(scene=REAL, seed=1, obj=None, **kw):
    h = Hand(scene, CFG.fingers, seed=seed, physics_hz=1000.0)
    if obj:
        h.place(obj, **kw)
    return h


def run(h, duty, s):
    h.set_duty(duty if isinstance(duty, list) else [duty] * 3)
    h.run(s)
    return h


# ------------------------------------------------------------------ components


def test_firmware_pwm_matches_hw_c():
    pwm = C.FirmwarePwm()
    assert pwm.period_s == pytest.approx(0.03328)  # 130 us x 256: 30.05 Hz
    assert pwm.set_duty(0.5) == 0.5 and pwm.set_duty(0.3) == pytest.approx(77 / 256)  # 1/256 steps
    edges = []
    for k in range(3328 * 3 - 1):  # three periods in 10 us steps
        pwm.coil_edges(k * 1e-5, (k + 1) * 1e-5, edges)
    on = [t for t, e in edges if e]
    off = [t for t, e in edges if not e]
    assert len(on) == len(off) == 3
    assert [b - a for a, b in zip(on, off)] == pytest.approx([77 * 130e-6] * 3)
    assert on[1] - on[0] == pytest.approx(pwm.period_s)
    full = C.FirmwarePwm()
    full.set_duty(1.0)
    edges = []
    full.coil_edges(0.0, 0.1, edges)
    assert edges == [(0.0, True)]  # 256 steps: the coil never drops


def test_valve_dead_times_and_short_pulse():
    v = C.Valve(0.007, 0.005)
    # energised at 0, released at 30 ms (current saturated): open from 7 ms to 35 ms, 28 of 40 ms
    assert v.step(0.0, 0.040, [(0.0, True), (0.030, False)]) == pytest.approx(0.7, abs=1e-3)
    assert v.step(0.040, 0.060, []) == 0.0
    w = C.Valve(0.007, 0.005)
    assert w.step(0.0, 0.02, [(0.0, True), (0.002, False)]) == 0.0  # a 2 ms pulse never pulls in
    x = C.Valve(0.0, 0.0)
    assert x.step(0.0, 0.01, [(0.002, True), (0.006, False)]) == pytest.approx(0.4)  # no dead time


def test_orifice_flow_choked_and_symmetric():
    a = C.orifice_area_cd(0.6, 0.7)
    up = 201.325
    choked = [C.orifice_mass_flow(up, d, a) for d in (20.0, 60.0, 100.0)]  # below 0.528 x up
    assert choked[0] == pytest.approx(choked[2], rel=1e-9)
    sub = C.orifice_mass_flow(up, 150.0, a)
    assert 0 < sub < choked[0]
    assert C.orifice_mass_flow(150.0, up, a) == pytest.approx(-sub)
    assert C.orifice_mass_flow(100.0, 100.0, a) == 0.0
    # continuous at the edge of the linear band
    pr = 1.0 - C.LIN_BAND
    assert C.orifice_mass_flow(100.0, 100.0 * (pr - 1e-9), a) == pytest.approx(
        C.orifice_mass_flow(100.0, 100.0 * (pr + 1e-9), a), rel=1e-5)


def test_fsr_datasheet_curve():
    assert C.fsr_resistance_datasheet_ohm(0.2) == pytest.approx(30_000)
    assert C.fsr_resistance_datasheet_ohm(1.0) == pytest.approx(6_000)
    assert C.fsr_resistance_datasheet_ohm(10.0) == pytest.approx(1_000)
    assert C.fsr_resistance_datasheet_ohm(0.09) == math.inf  # open below actuation
    assert C.fsr_conductance_s(0.0) == 0.0
    fs = np.linspace(0.05, 50, 400)
    r = [C.fsr_resistance_datasheet_ohm(f) for f in fs]
    assert all(b <= a for a, b in zip(r, r[1:]))


# ------------------------------------------------------------------ profiles


def test_profiles_select_model_and_double_nuisance():
    assert isinstance(hand(load_scene(profile="ideal")).f1, Finger)
    assert isinstance(hand().f1, RealFinger)
    harsh = load_scene(profile="harsh")
    for i in (1, 2, 3):
        r, h = REAL.fingers[i], harsh.fingers[i]
        assert h.valve_delay_on_ms == 2 * r.valve_delay_on_ms and h.fsr_hyst_pct == 2 * r.fsr_hyst_pct
        assert h.fsr_sensitivity - 1 == pytest.approx(2 * (r.fsr_sensitivity - 1))
    assert harsh.objects["plastic-cup"].placement_jitter_mm == 2 * REAL.objects["plastic-cup"].placement_jitter_mm
    with pytest.raises(ConfigError, match="sim_profile"):
        apply_profile(REAL, "perfect")
    with pytest.raises(ConfigError, match="--sim-profile"):
        scene_from_dict({"profile": "ideal"})


# ------------------------------------------------------------------ pneumatics


def test_dead_time_then_orifice_fill_not_duty_times_supply():
    h = hand()
    h.set_duty([0.0, 0.0, 100.0])
    line = []
    for _ in range(40):
        h.step()
        line.append(h.f3.p_line)
    d_on = REAL.fingers[3].valve_delay_on_ms
    assert max(line[: int(d_on) - 1]) == 0.0 and line[int(d_on) + 2] > 0.5
    # the steady pressure is not proportional to duty (orifice flow in, exhaust out)
    p = {d: run(hand(), [0.0, 0.0, d], 4.0).f3.p for d in (25.0, 50.0, 75.0)}
    assert p[25.0] < 0.4 * p[50.0] and p[75.0] > 1.3 * p[50.0]
    # fill rate depends on the pressure difference: a lower supply fills more slowly
    lo = apply_profile(REAL, "realistic")
    lo.supply.p_set_kpa = 50.0
    a, b = run(hand(), [0.0, 0.0, 100.0], 0.15).f3.p, run(hand(lo), [0.0, 0.0, 100.0], 0.15).f3.p
    assert b < 0.8 * a


def test_supply_droops_when_several_valves_draw():
    one = run(hand(), [0.0, 0.0, 60.0], 3.0)
    three = run(hand(), [60.0, 60.0, 60.0], 3.0)
    assert three.p_supply < one.p_supply - 10.0 and three.f3.p < one.f3.p


def test_ripple_is_a_filtered_square_wave_at_the_firmware_pwm():
    h = run(hand(), [0.0, 0.0, 50.0], 3.0)
    ps = []
    for _ in range(2000):
        h.step()
        ps.append(h.f3.p_line)
    x = np.array(ps) - np.mean(ps)
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    freq = np.fft.rfftfreq(len(x), 1e-3)
    f0 = freq[np.argmax(spec)]
    assert abs(f0 - 1 / 0.03328) < 1.0
    k2 = np.argmin(abs(freq - 2 * f0))
    k3 = np.argmin(abs(freq - 3 * f0))
    assert max(spec[k2 - 1:k2 + 2].max(), spec[k3 - 1:k3 + 2].max()) > 0.02 * spec.max()  # not a pure sine
    assert 0.2 < x.max() - x.min() < 20.0


def test_coil_pin_input_for_firmware_in_the_loop():
    a = hand()
    b = hand()
    a.set_duty([0.0, 0.0, 100.0])
    for _ in range(500):
        a.step()
        b.step(coil_on=(False, False, True))
    assert b.f3.p == pytest.approx(a.f3.p, rel=1e-9) and b.f1.p == 0.0
    c = hand()
    for k in range(3000):
        c.step(coil_on=(0.0, 0.0, k % 33 < 16))  # the pin's own 33 ms PWM
    assert 0.0 < c.f3.p < b.f3.p
    d = hand()
    for _ in range(500):
        d.step(coil_on=(0.0, 0.0, 0.9))  # 0.1 ms gaps are shorter than the valve's dead times
    assert d.f3.p == pytest.approx(b.f3.p, rel=0.01)


# ------------------------------------------------------------------ sensors' nuisance


def fsr_force(h, i=3):
    return sensors.fsr_adc_to_force(h.sensor_adc()[1][i - 1], CFG.fingers[i].fsr)[0]


def test_fsr_hysteresis_unloading_reads_higher_and_creep_rises():
    sc = apply_profile(REAL, "realistic")
    sc.fingers[3].fsr_noise_counts = 0.0
    sc.fingers[3].flex_switch_noise_counts = 0.0
    up = run(hand(sc, obj="scale"), [0.0, 0.0, 65.0], 2.0)
    f_up, true_up = fsr_force(up), up.f3.force
    down = run(hand(sc, obj="scale"), [0.0, 0.0, 85.0], 2.0)
    run(down, [0.0, 0.0, 65.0], 2.0)
    f_down, true_down = fsr_force(down), down.f3.force
    assert true_down > 1.0 and true_up > 1.0  # (the silicone's own hysteresis makes them differ)
    ratio = (f_down / true_down) / (f_up / true_up)
    assert 1.04 < ratio < 1.2, ratio
    a = fsr_force(run(up, [0.0, 0.0, 65.0], 1.0))
    b = fsr_force(run(up, [0.0, 0.0, 65.0], 20.0))
    assert 1.01 < b / a < 1.1


def test_internal_force_is_not_a_quartic_and_adds_in_conductance():
    h = hand()
    rows = []
    for k in range(4000):
        h.set_duty([0.0, 0.0, min(100.0, k / 25.0)])
        h.step()
        if k % 17 == 0:
            rows.append((h.f3.theta, h.f3.internal_force(h.f3.theta)))
    x, y = np.array(rows).T
    assert y[x < REAL.fingers[3].fi_onset_deg].max() == 0.0 and y.max() > 0.3
    w = np.polyfit(x, y, 4)
    assert np.abs(y - np.polyval(w, x)).max() > 0.003  # a quartic cannot follow the onset
    # loads in parallel: the combined reading exceeds the sum a force-additive model predicts
    f = h.f3
    g = f.fsr_conductance_s(1.0)
    f.force, f.theta = 2.0, 60.0
    g_both = f.fsr_conductance_s(1.0)
    f_both = sensors.fsr_force_from_resistance(1.0 / g_both, CFG.fingers[3].fsr)
    f.force = 0.0
    f_int = sensors.fsr_force_from_resistance(1.0 / f.fsr_conductance_s(1.0), CFG.fingers[3].fsr)
    assert g > 0 and f_both > 2.0 + f_int + 0.05


def test_flex_hysteresis_and_part_spread():
    sc = apply_profile(REAL, "realistic")
    fm = sc.fingers[1]
    fm.flex_noise_counts = fm.flex_switch_noise_counts = 0.0
    fm.flex_relax_pct = 0.0
    h = hand(sc)
    f = h.f1
    for th in np.linspace(0, 60, 60):
        f.theta = th
        f.sensor_tick(1.0, 0.01)
    up = f.flex_bend_read_deg()
    for th in np.linspace(80, 60, 40):
        f.theta = th
        f.sensor_tick(1.0, 0.01)
    down = f.flex_bend_read_deg()
    assert down - up == pytest.approx(fm.flex_hyst_deg, abs=0.01)
    # the config's two-point calibration does not know this part's span
    read = sensors.flex_adc_to_bend(sensors.adc_from_ratio(f.flex_ratio(0.0), 1023), CFG.fingers[1].flex)
    assert abs(read - down) > 5.0


# ------------------------------------------------------------------ objects and the scale


def test_scale_reads_total_normal_force_in_grams_whatever_the_strip_sees():
    h = run(hand(obj="scale"), [0.0, 0.0, 70.0], 2.0)
    q = SCALE_RESOLUTION_KG * REAL.arm.g_m_s2
    reading = h.truth()["object_reading_n"]
    assert reading == pytest.approx(round(reading / q) * q, abs=1e-12)
    assert abs(reading - h.f3.force) <= q / 2 + 1e-12 and h.f3.force > 0.5
    assert REAL.objects["scale"].fsr_share != 1.0  # the strip sees a share, the scale all of it


def test_cup_slides_until_forces_balance_and_placement_jitters():
    # all valves full open: no exhaust flow, so the supply recovers and every finger reaches the cup;
    # fingers 1 and 2 together push harder than finger 3 until the cup has slid towards it
    h = run(hand(obj="plastic-cup", trial_seed=2), [100.0, 100.0, 100.0], 4.0)
    assert h._y_mm > 1.0
    assert h.f3.in_contact and h.f1.in_contact
    assert h.f1.force + h.f2.force == pytest.approx(h.f3.force, abs=h.mu * h.mass * 9.81 + 0.02)
    dists = {tuple(hand(obj="plastic-cup", trial_seed=s)._dist) for s in range(5)}
    nominal = REAL.objects["plastic-cup"].distance_mm
    assert len(dists) == 5
    assert all(abs(d[2] - nominal[2]) <= REAL.objects["plastic-cup"].placement_jitter_mm for d in dists)


def test_stiff_object_stays_balanced_when_lifted():
    # the eggshell (20 N/mm) squeezed, then lifted: the table's friction is gone and nothing but the
    # balance holds it; the first version's fixed relaxation step diverged here (the net force
    # doubled with alternating sign every 1 ms step and the shell dropped within 10 ms)
    h = run(hand(obj="eggshell", trial_seed=5), [60.0, 60.0, 70.0], 2.5)
    assert all(f.in_contact for f in h.fingers) and h.f3.force > 0.2
    h.action("lift-shake", 0.3, 1.0, seed=3)
    nets = []
    for _ in range(200):
        h.step()
        nets.append(abs(h.f1.force + h.f2.force - h.f3.force))
    assert not h.dropped and all(f.in_contact for f in h.fingers)
    assert max(nets) < 1e-6
    assert h.max_squeeze < 1.5 * h.f3.force


def test_solve_balance_finds_the_nearest_balance():
    from softhand_services.sim_board.physics import solve_balance
    k = 60.0  # N/mm: F1 + F2 - F3 = 1 N at y = 0, falling with y; a contact lost beyond y = 0.5
    def net(y):
        return (max(0.0, 2.0 - k * y) - 1.0, -k if y < 2.0 / k else 0.0)
    y = solve_balance(net, 0.0, 0.0, 30.0)
    assert net(y)[0] == pytest.approx(0.0, abs=1e-9) and y == pytest.approx(1.0 / k)
    assert solve_balance(net, 0.0, 0.5, 30.0) == pytest.approx(0.5 / k)  # friction holds 0.5 N
    assert solve_balance(lambda y: (5.0, 0.0), 0.0, 0.0, 30.0) == 30.0  # nothing balances it: the limit


def test_realistic_is_deterministic():
    def trace(seed):
        h = hand(seed=seed, obj="paper-cup", trial_seed=4)
        h.set_duty([40.0, 40.0, 60.0])
        out = []
        for _ in range(30):
            h.run(0.0167)
            out.append(h.sensor_adc())
        return out
    assert trace(3) == trace(3) and trace(3) != trace(4)


# ------------------------------------------------------------------ the object's load on the fingers (issue 19)


def _held_cup(scene, duty=(64.0, 64.0, 66.0), seed=3):  # ~0.5 N on finger 3
    h = hand(scene, seed=seed, obj="paper-cup", trial_seed=5)
    run(h, list(duty), 3.0)
    assert all(f.in_contact for f in h.fingers)
    return h


def _lift_trace(h, seconds=3.0):
    """(true F3, FSR counts of finger 3, hand acceleration) every 10 ms through lift and shake."""
    h.action("lift-shake", 0.3, 2.0, seed=4)
    f3, fsr, acc = [], [], []
    for k in range(int(seconds * 1000)):
        h.step()
        if k % 10 == 0:
            f3.append(h.f3.force)
            fsr.append(h.sensor_adc()[1][2])
            acc.append(h._arm_accel() if h.lifted else 0.0)
    return np.array(f3), np.array(fsr), np.array(acc)


def test_the_objects_load_opens_the_fingers_and_the_strip_sees_it():
    """At a constant duty the pull of the cup's load m (g + a) on the pads lowers the contact force (and what
    the FSR reads) when the hand accelerates upwards; without the finger load the force does not move."""
    from dataclasses import replace

    off = replace(REAL, arm=replace(REAL.arm, finger_load=False))
    h_on, h_off = _held_cup(REAL), _held_cup(off)
    before = h_on.f3.force
    assert before == pytest.approx(h_off.f3.force, rel=1e-9)  # on the table the two are the same hand
    f_on, fsr_on, acc = _lift_trace(h_on)
    f_off, _, _ = _lift_trace(h_off)
    assert not h_on.dropped and not h_off.dropped
    shake = acc > 0.5 * acc.max()  # the upward peak of the shake
    # the load on finger 3: its share of m (g + a) times the lever L reach(theta) / contact arm (~0.9)
    m = REAL.objects["paper-cup"].mass_kg
    expect = m * (REAL.arm.g_m_s2 + acc[shake]) / 2.0 * 0.9  # finger 3 carries about half the normal force
    drop = f_off[shake] - f_on[shake]
    assert np.all(drop > 0.3 * expect) and np.all(drop < 2.0 * expect), (drop, expect)
    i = int(np.argmax(acc))
    quiet = acc == 0.0  # between the pulses
    assert fsr_on[i] < np.median(fsr_on[quiet]) - 3  # ADC counts: the strip reads the drop
