"""Unit tests of the pure control law and mode machine (shared/softhand/control.py)."""

from __future__ import annotations

import math

import pytest

from softhand.config import ControlSection, GainProfile, LimitsSection
from softhand.contract import FingerCmd, FingerState
from softhand.control import PI, FingerLogic
from softhand.testing.plant import FingerPlant, metrics, run_closed_loop

T = 1.0 / 60.0


def logic(kp=8.0, ki=60.0, transfer="bumpless", **lim):
    return FingerLogic(LimitsSection(**lim), ControlSection(approach_rate_pct_s=25.0), GainProfile(kp, ki), T, transfer)


def state(seq, t, force=0.0, contact=None):
    # a live flex sensor is never exactly constant (the plausibility check flags a frozen one)
    return FingerState(finger=1, seq=seq, t_ns=int(t * 1e9), bend_deg=1e-3 * (seq % 7), force_measured_n=force,
                       force_internal_n=0.0, force_contact_n=force, force_contact_raw_n=force,
                       contact=(force >= 0.15) if contact is None else contact)


class Clock:
    """Feeds a FingerLogic fresh states at 60 Hz on a fake clock."""

    def __init__(self, lg, force=0.0):
        self.lg, self.t, self.seq, self.force = lg, 0.0, 0, force

    def step(self, force=None, contact=None):
        self.t += T
        self.seq += 1
        if force is not None:
            self.force = force
        return self.lg.step(self.t, state(self.seq, self.t, self.force, contact))


# ------------------------------------------------------------------ PI law


def first_order(pi, target, gain=0.1, tau=0.1, n=600):
    y, u = 0.0, 0.0
    a = math.exp(-T / tau)
    out = []
    for _ in range(n):
        o = pi.step(target - y, T)
        u = o.duty_pct
        y = gain * u + (y - gain * u) * a
        out.append((u, y, o))
    return out


def test_pi_step_on_first_order_plant_reaches_target():
    pi = PI(kp=8.0, ki=60.0, max_duty=85.0)
    out = first_order(pi, 2.0)
    assert abs(out[-1][1] - 2.0) < 0.01
    settle = next(k for k in range(len(out)) if all(abs(y - 2.0) < 0.05 for _, y, _ in out[k:]))
    assert settle * T < 1.5
    assert max(y for _, y, _ in out) < 2.2


def test_pi_terms_units_and_sum():
    pi = PI(kp=10.0, ki=1.5, max_duty=85.0)
    o = pi.step(2.0, T)  # e = 2 N
    assert o.p_term == pytest.approx(20.0)  # 10 %/N * 2 N
    assert o.i_term == pytest.approx(1.5 * 2.0 * T)  # 1.5 %/(N s) * 2 N * T s
    assert o.duty_pct == pytest.approx(o.p_term + o.i_term)


def test_saturation_and_no_windup_then_quick_recovery():
    pi = PI(kp=8.0, ki=60.0, max_duty=50.0)
    # the plant cannot reach 10 N at 50 % duty (gain 0.1 -> 5 N): saturate for 10 s
    out = first_order(pi, 10.0, n=600)
    assert all(o.saturated for _, _, o in out[30:])
    i_limit = pi.offset + pi.ki * pi.integral
    assert i_limit <= 50.0 + 1e-9  # the integral did not grow while saturated
    # now a reachable target: duty leaves the clamp within a few samples
    y = out[-1][1]
    for k in range(1, 40):
        o = pi.step(2.0 - y, T)
        y = 0.1 * o.duty_pct + (y - 0.1 * o.duty_pct) * math.exp(-T / 0.1)
        if o.duty_pct < 50.0:
            break
    assert k <= 3, f"took {k} samples to leave saturation"


def test_windup_would_happen_without_conditional_integration():
    pi = PI(kp=8.0, ki=60.0, max_duty=50.0)
    for _ in range(100):
        pi.step(5.0, T)
    assert pi.ki * pi.integral <= 50.0
    assert pi.step(5.0, T).integrated is False


def test_lower_clamp_and_no_windup_below_zero():
    pi = PI(kp=8.0, ki=60.0, max_duty=85.0)
    for _ in range(200):
        o = pi.step(-3.0, T)
        assert o.duty_pct == 0.0
    assert pi.offset + pi.ki * pi.integral >= -1e-9


def test_gain_change_is_bumpless():
    pi = PI(kp=8.0, ki=60.0, max_duty=85.0)
    pi.start(30.0, 1.0)
    for _ in range(10):
        o = pi.step(0.5, T)
    before = pi.output(0.5)
    pi.set_gains(2.0, 10.0)
    assert pi.output(0.5) == pytest.approx(before)
    pi.set_gains(2.0, 0.0)  # ki 0: the I term moves into the offset
    assert pi.output(0.5) == pytest.approx(before)
    pi.set_gains(5.0, 20.0)
    assert pi.output(0.5) == pytest.approx(before)
    assert abs(pi.step(0.5, T).duty_pct - o.duty_pct) < 20.0 * 0.5 * T + 1e-9


def test_bumpless_start_and_paper_start():
    pi = PI(kp=10.0, ki=1.5, max_duty=85.0)
    pi.start(40.0, 2.0, bumpless=True)
    assert pi.step(2.0, T).duty_pct == pytest.approx(40.0 + 1.5 * 2.0 * T)
    pi.start(40.0, 2.0, bumpless=False)  # the paper's literal "added to the current duty"
    assert pi.step(2.0, T).duty_pct == pytest.approx(40.0 + 20.0 + 1.5 * 2.0 * T)


# ------------------------------------------------------------ mode machine


def test_idle_and_duty_modes():
    lg = logic()
    c = Clock(lg)
    assert c.step().duty_pct == 0.0 and lg.mode == "idle"
    assert lg.command(FingerCmd("duty", duty_pct=30.0), c.t).accepted
    o = c.step()
    assert o.mode == "duty" and o.duty_pct == 30.0 and "duty 30" in o.event
    assert lg.command(FingerCmd("idle"), c.t).accepted
    assert c.step().duty_pct == 0.0


def test_approach_ramps_then_switches_bumpless_to_force():
    lg = logic()
    plant = FingerPlant()
    rows = run_closed_loop(lg, plant, [(0.05, FingerCmd("approach", target_n=2.5))], 5.0)
    k = next(i for i, r in enumerate(rows) if r[4] == "force")
    duties = [r[1] for r in rows]
    # ramp at 25 %/s before contact: per-sample increments of 25/60 %
    ramp = [b - a for a, b in zip(duties[5:k - 1], duties[6:k])]
    assert max(ramp) == pytest.approx(25.0 * T, abs=0.02)  # plant samples every 16-17 ms
    # no duty jump at the switch: the switch step holds, the next moves by less than Ki*T*e0 + P on the change
    assert duties[k] == duties[k - 1]  # the switch step holds the approach duty exactly
    assert abs(duties[k + 1] - duties[k]) < 60.0 * T * 2.5 + 8.0 * 0.5
    assert "contact at" in rows[k][5] and "force control" in rows[k][5]
    m = metrics(rows, rows[k][0], 2.5)
    assert m["overshoot_n"] < 0.1 and m["settling_s"] < 1.5
    assert abs(m["final_n"] - 2.5) < 0.02


def test_approach_cap_reports_no_contact():
    lg = logic()
    c = Clock(lg)
    c.step()
    lg.command(FingerCmd("approach", target_n=2.0), c.t)
    events = []
    for _ in range(60 * 5):
        o = c.step(force=0.0)
        events.append(o.event)
        assert o.duty_pct <= 80.0
    assert o.duty_pct == 80.0 and o.mode == "approach"
    assert sum("approach: no contact up to 80.0 %" in e for e in events) == 1
    o = c.step(force=0.5)  # the object arrives late: force control takes over
    assert o.mode == "force" and o.duty_pct == 80.0


def test_approach_without_contact_vents_after_the_hold():
    lg = logic()
    c = Clock(lg)
    c.step()
    lg.command(FingerCmd("approach", target_n=2.0), c.t)
    hold = lg.control.approach_hold_s
    t_cap = 80.0 / lg.control.approach_rate_pct_s  # the ramp starts at 0 %
    modes = []
    for _ in range(int(60 * (t_cap + hold + 0.5))):
        o = c.step(force=0.0)
        modes.append((c.t, o.mode, o.duty_pct, o.event))
    vent = [(t, e) for t, m, d, e in modes if m == "idle"]
    assert vent, "never vented"
    t_vent, ev = vent[0]
    assert "no contact" in ev and "vented" in ev
    assert t_cap + hold - 0.1 <= t_vent <= t_cap + hold + 0.1
    assert o.mode == "idle" and o.duty_pct == 0.0
    assert all(d == 80.0 for t, m, d, e in modes if t_cap + 0.05 < t < t_vent - 0.05)


def test_force_mode_from_duty_is_bumpless_and_tracks_steps():
    lg = logic()
    plant = FingerPlant()
    cmds = [(0.02, FingerCmd("duty", duty_pct=45.0)), (1.5, FingerCmd("force", target_n=3.0)),
            (4.0, FingerCmd("force", target_n=2.0))]
    rows = run_closed_loop(lg, plant, cmds, 7.0)
    k = next(i for i, r in enumerate(rows) if r[4] == "force")
    assert abs(rows[k][1] - rows[k - 1][1]) < 60.0 * T * 3.0  # only the first integral increment
    assert metrics(rows, 1.5, 3.0, t1=4.0)["final_n"] == pytest.approx(3.0, abs=0.02)
    m = metrics(rows, 4.0, 2.0)
    assert m["final_n"] == pytest.approx(2.0, abs=0.02) and m["overshoot_n"] < 0.1


def test_gain_change_by_command_is_bumpless():
    lg = logic()
    c = Clock(lg)
    c.step(force=1.0)
    lg.command(FingerCmd("force", target_n=2.0), c.t)
    for _ in range(20):
        o = c.step(force=1.5)
    assert lg.command(FingerCmd("force", target_n=2.0, kp=2.0, ki=5.0), c.t).accepted
    o2 = c.step(force=1.5)
    assert abs(o2.duty_pct - o.duty_pct) <= 5.0 * 0.5 * T + 1e-9
    assert (lg.pi.kp, lg.pi.ki) == (2.0, 5.0) and "gains kp=2" in o2.event


@pytest.mark.parametrize("cmd, why", [
    (FingerCmd("force", target_n=float("nan")), "not a finite"),
    (FingerCmd("force", target_n=float("inf")), "not a finite"),
    (FingerCmd("force", target_n=-0.1), "outside"),
    (FingerCmd("force", target_n=5.01), "max_target_n"),
    (FingerCmd("approach", target_n=9.0), "max_target_n"),
    (FingerCmd("duty", duty_pct=85.5), "max_duty_pct"),
    (FingerCmd("duty", duty_pct=-1.0), "outside"),
    (FingerCmd("duty", duty_pct=float("nan")), "not a finite"),
    (FingerCmd("force", target_n=1.0, kp=-1.0), "negative"),
    (FingerCmd("force", target_n=1.0, ki=-0.5), "negative"),
    (FingerCmd("force", target_n=1.0, kp=float("inf")), "not a finite"),
    (FingerCmd("force", target_n=None), "needs target_n"),
    (FingerCmd("duty"), "needs duty_pct"),
    (FingerCmd("force", target_n=True), "not a finite"),
    (FingerCmd("force", target_n=1.0, kp=100.5), "max_cmd_kp_pct_per_n"),  # issue 15: gains bounded by the config
    (FingerCmd("force", target_n=1.0, ki=1e5), "max_cmd_ki_pct_per_n_s"),
    (FingerCmd("force", target_n=1.0, kp=1.5, law="positional-fraction"), "max_cmd_kp_pct_per_n"),  # 150 %/N
])
def test_command_validation_rejects_and_never_applies(cmd, why):
    lg = logic()
    c = Clock(lg)
    c.step()
    lg.command(FingerCmd("duty", duty_pct=20.0), c.t)
    c.step()
    gains = (lg.pi.kp, lg.pi.ki)
    r = lg.command(cmd, c.t)
    assert not r.accepted and why in r.reason
    o = c.step()
    assert o.mode == "duty" and o.duty_pct == 20.0 and (lg.pi.kp, lg.pi.ki) == gains
    assert o.event.startswith("rejected") and why in o.event
    assert lg.counters["cmds_rejected"] == 1


def test_gains_at_the_config_bound_are_accepted_and_out_of_bound_ones_counted():
    lg = logic()
    c = Clock(lg)
    c.step(force=1.0)
    assert lg.command(FingerCmd("force", target_n=2.0, kp=100.0, ki=1000.0), c.t).accepted
    assert lg.command(FingerCmd("force", target_n=2.0, kp=255.0, law="positional-counts"), c.t).accepted  # 100 %/N
    r = lg.command(FingerCmd("force", target_n=2.0, kp=256.0, law="positional-counts"), c.t)
    assert not r.accepted and "100.39" in r.reason and "hand config" in r.reason
    assert lg.counters["gains_out_of_bounds"] == 1 and lg.pi.kp == 255.0


def test_hard_limit_fault_latches_until_reset():
    lg = logic()
    c = Clock(lg)
    c.step(force=1.0)
    lg.command(FingerCmd("force", target_n=4.0), c.t)
    c.step()
    o = c.step(force=6.5)
    assert o.duty_pct == 0.0 and o.mode == "idle" and o.fault.startswith("hard-limit")
    o = c.step(force=0.5)  # force back to normal: still latched
    assert o.fault.startswith("hard-limit") and o.duty_pct == 0.0
    r = lg.command(FingerCmd("force", target_n=1.0), c.t)
    assert not r.accepted and "send reset" in r.reason
    assert lg.command(FingerCmd("reset"), c.t).accepted
    o = c.step()
    assert o.fault == "" and o.mode == "idle" and "reset" in o.event
    assert lg.command(FingerCmd("force", target_n=1.0), c.t).accepted
    assert lg.counters["hard_limit_trips"] == 1


def test_stale_state_vents_to_idle_and_clears_on_fresh_state():
    lg = logic()
    c = Clock(lg)
    c.step(force=1.0)
    lg.command(FingerCmd("force", target_n=2.0), c.t)
    for _ in range(10):
        o = c.step()
    assert o.duty_pct > 0
    t_last = c.t
    # watchdog ticks at 1 kHz without state
    t = t_last
    while True:
        t += 0.001
        o = lg.step(t)
        if o.duty_pct == 0.0:
            break
    assert 0.100 < t - t_last <= 0.102
    assert o.mode == "idle" and o.fault == "stale-state" and "vent: no finger state" in o.event
    assert lg.counters["stale_vents"] == 1
    assert not lg.command(FingerCmd("force", target_n=2.0), t).accepted  # not while stale
    c.t = t
    o = c.step()
    assert o.fault == "" and o.mode == "idle" and o.duty_pct == 0.0  # not latched; operator re-commands
    assert lg.command(FingerCmd("force", target_n=2.0), c.t).accepted


def test_a_stalled_controller_restarts_from_idle_not_from_its_integrator():
    """SIGSTOP 0.5 s then SIGCONT: the first thing it sees is a backlog of states, with no watchdog tick
    in between. It must go idle (board-io vented the finger meanwhile), never carry on at its old duty."""
    lg = logic()
    c = Clock(lg)
    c.step(force=1.0)
    lg.command(FingerCmd("force", target_n=2.0), c.t)
    for _ in range(10):
        o = c.step()
    assert o.mode == "force" and o.duty_pct > 0
    c.t += 0.5  # stalled; the next call is a state, not a tick
    o = c.step()
    assert o.mode == "idle" and o.duty_pct == 0.0 and "vent: no finger state for 5" in o.event
    assert lg.counters["stale_vents"] == 1
    o = c.step()
    assert o.mode == "idle" and o.duty_pct == 0.0  # stays idle until re-commanded
    assert lg.command(FingerCmd("force", target_n=2.0), c.t).accepted


def test_no_state_yet_rejects_active_commands():
    lg = logic()
    r = lg.command(FingerCmd("duty", duty_pct=10.0), 0.0)
    assert not r.accepted and "stale" in r.reason
    assert lg.command(FingerCmd("idle"), 0.0).accepted
    assert lg.step(0.01).duty_pct == 0.0


def test_reset_returns_to_idle_from_any_mode():
    lg = logic()
    c = Clock(lg)
    c.step()
    lg.command(FingerCmd("duty", duty_pct=30.0), c.t)
    c.step()
    lg.command(FingerCmd("reset"), c.t)
    assert c.step().duty_pct == 0.0 and lg.mode == "idle"
