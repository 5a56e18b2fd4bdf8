"""The object between the fingers: where it comes to rest (the balance of their forces) and how its load
is shared among the fingers that hold it (pure functions of the fingers' state)."""

from __future__ import annotations

import math

from .fingers import _DEG, reach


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
