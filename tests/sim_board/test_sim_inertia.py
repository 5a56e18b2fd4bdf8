"""The fingers' own mass under the arm's lift and shake (decision 0027; realistic / harsh, off in ideal).

Pure (no bus, no pty). The expected torques are computed here from a discretised arc (500 segments),
independently of the closed-form centroid the plant uses, and the signs from which way each finger bends.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest

from softhand.config import load_hand
from softhand_services.sim_board.fingers import arc_centroid, inertial_closing_n
from softhand_services.sim_board.physics import Hand
from softhand_services.sim_board.scene import apply_profile, load_scene

pytestmark = pytest.mark.timeout(60)

CFG = load_hand()
REAL = load_scene(profile="realistic")
DUTY = [68.0, 68.0, 70.0]  # 0.5-0.9 N on the paper cup: no finger lifts off at the test shake's 19 m/s^2 peaks


def _arc_moment_per_kg(length_mm: float, theta_deg: float, acc_axial: float, acc_toward: float) -> float:
    """Torque about the base per kg (N m / kg, > 0 closes), summed over 500 equal segments of the arc."""
    n = 500
    th = math.radians(theta_deg)
    tot = 0.0
    for k in range(n):
        phi = th * (k + 0.5) / n  # the tangent's angle at the segment's middle
        s = length_mm * 1e-3 * (k + 0.5) / n
        if th < 1e-9:
            x, y = s, 0.0
        else:
            r = length_mm * 1e-3 / th
            x, y = r * math.sin(phi), r * (1.0 - math.cos(phi))
        tot += (x * acc_toward - y * acc_axial) / n
    return tot


def test_arc_centroid_and_torque_signs():
    assert arc_centroid(0.0) == (0.5, 0.0)  # straight: half-way down the axis
    x, y = arc_centroid(math.pi / 2)
    assert x == pytest.approx(4.0 / math.pi ** 2) and y == pytest.approx((math.pi / 2 - 1.0) * 4.0 / math.pi ** 2)
    assert arc_centroid(1e-2 * (1 - 1e-9)) == pytest.approx(arc_centroid(1e-2 * (1 + 1e-9)), abs=1e-11)  # series | closed
    m, L, arm = 0.025, 90.0, 45.0
    for th in (0.0, 30.0, 55.0, 90.0):
        for ax, tw in ((10.0, 0.0), (0.0, 10.0), (-7.0, 4.0)):
            want = m * _arc_moment_per_kg(L, th, ax, tw) / (arm * 1e-3)
            assert inertial_closing_n(m, L, arm, th, ax, tw) == pytest.approx(want, rel=1e-3, abs=1e-9)
    assert inertial_closing_n(m, L, arm, 55.0, 10.0, 0.0) < 0.0  # a pull along the axis straightens: opens
    assert inertial_closing_n(m, L, arm, 0.0, 10.0, 0.0) == 0.0  # ... a straight finger not at all
    assert inertial_closing_n(m, L, arm, 55.0, 0.0, 10.0) > 0.0  # a push towards the object closes


def test_finger_mass_from_density_and_geometry_and_harsh_doubles():
    fi = REAL.finger_inertia
    for i, f in REAL.fingers.items():
        vol_cm3 = fi.section_mm2 * f.length_mm / 1000.0
        assert fi.mass_kg(f.length_mm) == pytest.approx((fi.density_g_cm3 * vol_cm3 + fi.extra_g) / 1000.0)
    h = Hand(REAL, CFG.fingers, seed=1)
    assert [f.mass_kg for f in h.fingers] == [fi.mass_kg(REAL.fingers[i].length_mm) for i in (1, 2, 3)]
    assert h.f3.mass_kg > h.f1.mass_kg  # the longer opposable finger is heavier
    assert apply_profile(REAL, "harsh").finger_inertia.torque_scale == 2.0 * fi.torque_scale


def _scene(movable: bool, inertia: bool, scale: float = 1.0):
    objs = dict(REAL.objects)
    objs["paper-cup"] = replace(objs["paper-cup"], movable=movable, yield_mean_n=0.0)  # no dent: the fingers' test
    return replace(REAL, objects=objs, finger_inertia=replace(REAL.finger_inertia, enabled=inertia, torque_scale=scale))


@pytest.fixture(scope="module")
def held():
    """Settled hands on the paper cup at a constant duty, keyed (movable, inertia on): the table carries it."""
    out = {}
    for movable in (False, True):
        for on in (False, True):
            h = Hand(_scene(movable, on), CFG.fingers, seed=3)
            h.place("paper-cup", trial_seed=5)
            h.set_duty(DUTY)
            h.run(2.5)
            assert all(f.in_contact for f in h.fingers)
            out[(movable, on)] = h
    a, b = out[(False, False)], out[(False, True)]
    assert [f.force for f in a.fingers] == [f.force for f in b.fingers]  # on the table the two are the same hand
    return out


def _shake(h0, tilt_tan: float, seconds: float = 1.9):
    """Lift and shake a copy of a settled hand along an axis tilt_tan sideways per unit up; per ms (F1, F2, F3,
    up, side, theta3)."""
    h = copy.deepcopy(h0)
    h.action("lift-shake", 0.3, 1.0, seed=6)  # peaks +19.2 / -19.0 m/s^2
    h._tilt_tan = tilt_tan  # white box: this trial's shake axis (drawn per trial from shake_tilt_max_deg)
    rows = []
    for _ in range(int(seconds * 1000)):
        h.step()
        rows.append((h.f1.force, h.f2.force, h.f3.force, h.acc_up_m_s2, h.acc_side_m_s2, h.f3.theta, h.f1.theta))
    assert not h.dropped
    return h, np.array(rows)


def test_sideways_load_towards_finger_3_opens_it_and_closes_1_and_2(held):
    """Cup held in place (not free to slide), constant duty: while the hand accelerates towards fingers 1 and 2
    the fingers' inertial load points towards finger 3: finger 3 swings away from the cup (its contact force
    falls), fingers 1 and 2 swing into it (theirs rises), by about the arc's torque over the contact arm."""
    h_on, on = _shake(held[(False, True)], 1.0)
    _, off = _shake(held[(False, False)], 1.0)
    side = on[:, 4]
    towards_3 = side < -8.0  # m/s^2: the hand towards fingers 1 and 2
    away = side > 8.0
    assert towards_3.sum() > 20 and away.sum() > 20
    d3 = on[:, 2] - off[:, 2]
    d12 = (on[:, 0] + on[:, 1]) - (off[:, 0] + off[:, 1])
    assert np.all(d3[towards_3] < 0.0) and np.all(d12[towards_3] > 0.0)
    assert np.all(d3[away] > 0.0) and np.all(d12[away] < 0.0)  # the other way round
    # size: finger 3's inertial force at the pulses' strongest millisecond, from the discretised arc
    k = int(np.argmin(side))
    f3 = h_on.f3
    want = -f3.mass_kg * _arc_moment_per_kg(f3.m.length_mm, on[k, 5], on[k, 3], on[k, 4]) / (f3.m.contact_arm_mm * 1e-3)
    assert want > 0.1  # N: a finger's mass swung sideways is not a small load next to a 0.5 N grip
    assert 0.7 * want < -d3[k] < 1.05 * want, (d3[k], want)  # most of it reaches the stiff cup


def test_free_cup_follows_the_hand_sideways_and_the_lift_opens_every_finger(held):
    """Cup free to slide (as in every trial): sideways the fingers' forces differ by exactly m a_side (the cup goes
    along with the hand), and the fingers' common sideways swing moves the cup rather than the squeeze; upwards
    their mass straightens all three alike, so the contact forces dip together at the upward peaks."""
    h, on = _shake(held[(True, True)], 1.0)
    m = h.mass
    assert on[:, 0] + on[:, 1] - on[:, 2] == pytest.approx(m * on[:, 4], abs=1e-6)
    # the sideways part alone: tilts +1 and -1 share the vertical pulses; inertia on less off leaves the fingers'
    _, on_m = _shake(held[(True, True)], -1.0)
    _, off = _shake(held[(True, False)], 1.0)
    _, off_m = _shake(held[(True, False)], -1.0)
    lateral3 = (on[:, 2] - on_m[:, 2]) - (off[:, 2] - off_m[:, 2])  # twice the swing's effect on F3
    side = np.abs(on[:, 4]) > 8.0
    assert side.sum() > 40
    f3 = h.f3
    one_side = np.array([f3.mass_kg * _arc_moment_per_kg(f3.m.length_mm, t, 0.0, abs(a)) / (f3.m.contact_arm_mm * 1e-3)
                         for t, a in zip(on[side, 5], on[side, 4])])
    assert np.all(np.abs(lateral3[side]) < 0.5 * 2.0 * one_side)  # held in place it is ~0.9 x 2 x one_side
    # straight up (no tilt): every finger opens at the upward peaks by about m a y_c / arm
    _, up_on = _shake(held[(True, True)], 0.0)
    _, up_off = _shake(held[(True, False)], 0.0)
    k = int(np.argmax(up_on[:, 3]))
    assert up_on[k, 3] > 10.0
    for i in range(3):
        assert up_on[k, i] < up_off[k, i]
    want = -f3.mass_kg * _arc_moment_per_kg(f3.m.length_mm, up_on[k, 5], up_on[k, 3], 0.0) / (f3.m.contact_arm_mm * 1e-3)
    assert 0.5 * want < up_off[k, 2] - up_on[k, 2] < 1.6 * want, (up_off[k, 2] - up_on[k, 2], want)


def test_harsh_scale_doubles_the_fingers_inertial_force(held):
    h1 = copy.deepcopy(held[(False, True)])
    h2 = copy.deepcopy(held[(False, True)])
    h2._inertia_scale = Hand(_scene(False, True, scale=2.0), CFG.fingers, seed=3)._inertia_scale  # the scene's 2x
    for h in (h1, h2):
        h.action("lift-shake", 0.3, 1.0, seed=4)
        h._tilt_tan = 0.5
        h.run(1.1)  # into the shake
    assert h1.acc_up_m_s2 == h2.acc_up_m_s2 != 0.0
    for a, b in zip(h1.fingers, h2.fingers):
        assert a.inertia_n != 0.0
        assert b.inertia_n == pytest.approx(2.0 * a.inertia_n, rel=0.05)  # the same pulse, twice the torque


def test_ideal_profile_is_unchanged_by_the_finger_inertia():
    """The first model has no torque balance: neither the fingers' mass nor the shake's tilt changes a bit of it."""
    def trace(scene):
        h = Hand(scene, CFG.fingers, seed=2)
        h.place("paper-cup", trial_seed=5)
        h.set_duty([55.0, 55.0, 60.0])
        h.run(1.5)
        h.action("lift-shake", 0.3, 1.0, seed=3)  # peaks +25.5 / -19.1 m/s^2
        out = []
        for _ in range(100):
            h.run(0.02)
            out.append((h.sensor_adc(), tuple(f.force for f in h.fingers), h.dropped, h.slip_mm))
        assert h.slip_mm > 0.0
        return out
    ideal = load_scene(profile="ideal")
    objs = dict(ideal.objects)
    objs["paper-cup"] = replace(objs["paper-cup"], friction=0.02)  # slips at the shake's peaks: any change shows
    ideal = replace(ideal, objects=objs)
    off = replace(ideal, finger_inertia=replace(ideal.finger_inertia, enabled=False),
                  arm=replace(ideal.arm, shake_tilt_max_deg=0.0))
    big = replace(ideal, finger_inertia=replace(ideal.finger_inertia, torque_scale=5.0),
                  arm=replace(ideal.arm, shake_tilt_max_deg=80.0))
    assert trace(ideal) == trace(off) == trace(big)


@pytest.mark.extended  # two calibrations and grasps in one process, one at 4 kHz: ~10 s quiet
@pytest.mark.timeout(300)
def test_a_light_eggshell_grasp_under_the_shake_does_not_depend_on_the_step():
    """The eggshell (20 N/mm) at the 0.5 N set-point, in one process with the estimator and controllers: the
    outcome and the slip are the same at 1 kHz and at 4 kHz. With the object's balance split from the fingers'
    step (no balance.balance_step passes) the grasp collapsed in one 1 ms step (contact lost, slip 0) and held
    at 4 and 8 kHz."""
    from softhand_services.sim_board.grasp_loop import GraspLoop

    out = {}
    for hz in (1000.0, 4000.0):
        lp = GraspLoop(seed=1)
        lp.hand = Hand(lp.scene, lp.cfg.fingers, seed=1, physics_hz=hz)
        lp.calibrate(ramps=3)
        out[hz] = lp.trial("eggshell", 1, seed=1, fixed_n=0.5)
    a, b = out[1000.0], out[4000.0]
    assert a["dropped"] == b["dropped"], (a, b)
    assert a["slip_mm"] == pytest.approx(b["slip_mm"], abs=1.0)
    assert a["max_squeeze_n"] == pytest.approx(b["max_squeeze_n"], abs=0.05)
