"""The object between the fingers: where it comes to rest (the balance of their forces) and how its load
is shared among the fingers that hold it (pure functions of the fingers' state)."""

from __future__ import annotations

import math

from .fingers import _DEG, reach

BALANCE_MAX_MM = 30.0  # the object never slides further than this from where it was placed
BALANCE_PASSES = 4  # object balance <-> fingers' implicit bend, per step (balance_step) ...
BALANCE_TOL_MM = 1e-5  # ... until the object moves less than this (0.2 mN on the eggshell's 20 N/mm)


def balance_step(fingers, y_mm: float, centre_n: float, hold_n: float, dt: float) -> float:
    """The object's balance and the fingers' bends of this step, solved together; returns the object's y (mm).

    The fingers (1, 2, 3; realistic / harsh) have stepped with the object where it was; the object then
    goes to its balance at their bends (`balance_once`). On a stiff object (the eggshell, 20 N/mm:
    14 N/deg at the finger) that split is not enough once a side's drive nears zero (a light grasp under
    the shake's load): a finger that would open retreats from the unmoved object by more than its
    indentation within the step (its viscous step stiffness b / dt ~1.7 N/deg against the contact's 14),
    loses contact, and the object's move then takes the opposite finger's indentation too: the grasp
    collapsed in one step at 1 kHz and held at 4 and 8 kHz. So each step alternates the two, re-solving
    the fingers' implicit bends from the step's start with the object moved (Gauss-Seidel), until the
    object moves less than BALANCE_TOL_MM (decision 0027).
    """
    for _ in range(BALANCE_PASSES):
        y_new = balance_once(fingers, y_mm, centre_n, hold_n)
        moved, y_mm = abs(y_new - y_mm), y_new
        if moved < BALANCE_TOL_MM:
            return y_mm
        for f in fingers:
            if f.th_c != math.inf:
                f.rebend(dt)
    return balance_once(fingers, y_mm, centre_n, hold_n)


def balance_once(fingers, y0: float, centre_n: float, hold_n: float) -> float:
    """The object slides across (towards finger 3 is +y) until F1 + F2 - F3 is within hold_n of centre_n.

    On the table, friction mu m g (hold_n) holds it against a small imbalance (it slides until the
    imbalance is down to mu m g); lifted, nothing does, and the imbalance is what accelerates it sideways
    with the hand (centre_n = m a_side). The object is light (a few grams between contacts of up to
    ~60 N/mm: its own resonance is far above the 1 kHz step), so it is quasi-static: it moves to where
    the forces balance with the fingers' bends as they are, found by a bracketed Newton search (the
    imbalance falls monotonically with y). The first version moved it a fixed tenth of a 0.3 N/mm guess
    each step: on a stiff object (the eggshell) that step overshoots and diverges once the table's
    friction is gone (docs/sim.md, "Object balance"). Returns the new y (mm).
    """
    f1, f2, f3 = fingers
    if not (f1.in_contact or f2.in_contact or f3.in_contact):
        return y0
    net = f1.force + f2.force - f3.force
    if centre_n - hold_n <= net <= centre_n + hold_n:
        return y0
    goal = centre_n + hold_n if net > centre_n + hold_n else centre_n - hold_n

    def net_at(y: float) -> tuple[float, float]:  # (F1 + F2 - F3, d/dy) with the object at y, the bends as they are
        a, da = f1.force_at(-y)
        b, db = f2.force_at(-y)
        c, dc = f3.force_at(y)
        return a + b - c, -da - db - dc

    y = solve_balance(net_at, y0, goal, BALANCE_MAX_MM)
    if y != y0:
        f3.shift(y)
        f1.shift(-y)
        f2.shift(-y)
    return y


def solve_balance(net_at, y0: float, goal: float, y_max: float, tol_n: float = 1e-9) -> float:
    """The y (mm) nearest y0 where net_at(y)[0] == goal, for a net force that falls with y.

    `net_at(y)` returns (net force N, d net / dy N/mm). Bracketed Newton (bisection where a
    Newton step leaves the bracket or the slope is flat), clamped to +-y_max.
    """
    g0 = net_at(y0)[0] - goal
    if g0 == 0.0:
        return y0
    lim = y_max if g0 > 0.0 else -y_max
    if (net_at(lim)[0] - goal) * g0 > 0.0:
        return lim  # no balance within reach: it slides to the limit
    lo, hi = (y0, lim) if g0 > 0.0 else (lim, y0)  # g(lo) > 0 >= g(hi)
    y = y0
    for _ in range(60):
        g, dg = net_at(y)
        g -= goal
        if abs(g) <= tol_n:
            return y
        if g > 0.0:
            lo = y
        else:
            hi = y
        yn = y - g / dg if dg < 0.0 else 0.5 * (lo + hi)
        if not lo < yn < hi:
            yn = 0.5 * (lo + hi)
        if hi - lo < 1e-9:
            return yn
        y = yn
    return y


def share_load(fingers, normal_n: tuple[float, float, float], load_total_n: float) -> None:
    """The object's load on the fingers (realistic / harsh; docs/sim.md "Inertial load on the fingers").

    The fingers point down at the object (the hand above it, arm.finger_load): the load the
    pads carry by friction (m (g + a) while the object sticks, the kinetic mu N while it slides)
    pulls each pad down, shared in proportion to the normal forces (friction ~ normal force).
    On a finger bent towards the object that pull has a moment arm equal to the contact point's
    lateral deflection L reach(theta), and opens the finger: in the torque balance it acts as a
    contact force T_i L reach(theta) / contact_arm against the pressure's.
    """
    tot = sum(normal_n)
    for f, fi in zip(fingers, normal_n):
        if tot <= 0.0 or f.th_c == math.inf:
            f.load_n = 0.0
            continue
        lever = f.m.length_mm * reach(f.theta * _DEG) / f.m.contact_arm_mm
        f.load_n = load_total_n * fi / tot * lever
