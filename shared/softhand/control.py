"""The per-finger mode machine: pure code, no bus, no clock.

`FingerLogic` is the mode machine of one finger (idle, duty, approach, force,
reset), command validation against the hand limits, and the controller's safety
rules (docs/control.md, "Validation and safety"). It takes a time `now` (monotonic seconds) on every call,
so tests drive it with a fake clock. docs/control.md describes the design.
The PI law it runs is in pi_law.py (re-exported here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .config import ControlSection, GainProfile, LimitsSection, Transfer
from .contract import LAWS, FingerCmd, FingerState, Law, Mode
from .leases import ACTIVE, CommandGuard
from .pi_law import LAW_UNIT_PCT, PI, GainSchedule, PIOut, _finite, law_parts
from .plausibility import Plausibility

__all__ = ["FAULT_HARD_LIMIT", "FAULT_STALE", "LAW_UNIT_PCT", "PI", "TRANSFERS", "CmdResult", "FingerLogic",
           "GainSchedule", "PIOut", "StepOut", "law_parts"]


TRANSFERS = tuple(t.value for t in Transfer)
FAULT_STALE = "stale-state"
FAULT_HARD_LIMIT = "hard-limit"


@dataclass
class CmdResult:
    accepted: bool
    reason: str = ""  # why it was rejected, or what it did


@dataclass
class StepOut:
    """Everything one control step decided (the service maps it onto FingerDuty/FingerControl)."""

    mode: str
    duty_pct: float
    target_n: float
    force_contact_n: float
    error_n: float
    p_term: float
    i_term: float
    saturated: bool
    contact: bool
    fault: str
    event: str
    seq: int
    t_ns: int
    fresh: bool  # this step used a new FingerState


@dataclass
class FingerLogic:
    """One finger's controller: modes, validation, safety. Not thread-safe (lock outside).

    Call `command(cmd, now)` when a command arrives and `step(now, state)` on every
    new FingerState (state-driven) and on every watchdog tick (`state=None`).
    """

    limits: LimitsSection
    control: ControlSection
    gains: GainProfile
    sensor_period_s: float = 1.0 / 60.0  # nominal T, used when the measured one is implausible
    transfer: Transfer | str = Transfer.BUMPLESS

    mode: Mode | str = Mode.IDLE
    target_n: float = 0.0
    duty_cmd: float = 0.0  # duty mode set-point, %
    duty_pct: float = 0.0  # last output, %
    fault: str = ""
    latched: bool = False
    stale: bool = True  # no state yet counts as stale
    last_state: FingerState | None = None
    last_rx: float = -math.inf  # `now` of the last fresh state
    approach_t0: float = 0.0
    approach_d0: float = 0.0
    approach_capped: bool = False
    approach_capped_t: float = 0.0
    pi: PI = field(init=False)
    sched: GainSchedule = field(init=False)
    base_gains: tuple = (0.0, 0.0)  # (kp, ki) the schedule scales: the profile's, or the last command's
    gain_scale: float = 1.0
    _events: list[str] = field(default_factory=list)
    counters: dict = field(default_factory=lambda: {
        "cmds_accepted": 0, "cmds_rejected": 0, "stale_vents": 0, "faults": 0, "hard_limit_trips": 0,
        "gains_out_of_bounds": 0})
    _last_pi: PIOut | None = None
    guard: CommandGuard = field(init=False)  # replay, age and lease rules (softhand.leases)
    plaus: Plausibility = field(init=False)  # sensor and wind-up plausibility (softhand.plausibility)

    def __post_init__(self):
        if self.transfer not in TRANSFERS:
            raise ValueError(f"transfer {self.transfer!r} is not one of {TRANSFERS}")
        self.transfer = Transfer(self.transfer)
        self.guard = CommandGuard(getattr(self.limits, "cmd_max_age_s", 2.0))
        self.plaus = Plausibility(saturated_max_s=getattr(self.limits, "saturated_max_s", 2.0),
                                  frozen_s=getattr(self.limits, "frozen_s", 0.0))
        self.pi = PI(self.gains.kp, self.gains.ki, self.limits.max_duty_pct,
                     law=getattr(self.gains, "law", Law.POSITIONAL_PCT), period_s=self.sensor_period_s)
        self.sched = GainSchedule(float(getattr(self.gains, "schedule_n_per_pct", 0.0) or 0.0))
        self.base_gains = (self.pi.kp, self.pi.ki)

    # ------------------------------------------------------------ commands
    def validate(self, cmd: FingerCmd) -> str:
        """'' when `cmd` may be applied, else the reason it is rejected."""
        lim = self.limits
        if cmd.mode not in tuple(Mode):
            return f"unknown mode {cmd.mode!r}"
        for name in ("target_n", "duty_pct", "kp", "ki"):
            v = getattr(cmd, name)
            if v is not None and not _finite(v):
                return f"{name}={v!r} is not a finite number"
        if cmd.law is not None and cmd.law not in LAWS:
            return f"law={cmd.law!r} is not one of {', '.join(LAWS)}"
        if cmd.target_n is not None and not 0.0 <= cmd.target_n <= lim.max_target_n:
            return f"target_n={cmd.target_n:g} N outside 0..limits.max_target_n={lim.max_target_n:g} N"
        if cmd.duty_pct is not None and not 0.0 <= cmd.duty_pct <= lim.max_duty_pct:
            return f"duty_pct={cmd.duty_pct:g} % outside 0..limits.max_duty_pct={lim.max_duty_pct:g} %"
        for name in ("kp", "ki"):
            v = getattr(cmd, name)
            if v is not None and v < 0:
                return f"{name}={v:g} is negative"
        why = self._gain_bounds(cmd)
        if why:
            return why
        if cmd.mode in ("force", "approach") and cmd.target_n is None:
            return f"mode {cmd.mode} needs target_n"
        if cmd.mode == "duty" and cmd.duty_pct is None:
            return "mode duty needs duty_pct"
        if cmd.mode in ("duty", "approach", "force"):
            if self.latched:
                return f"fault latched ({self.fault}): send reset first"
            if self.stale:
                return "no fresh finger state (stale-state): the controller will not actuate"
        return self.guard.check(cmd)

    def _gain_bounds(self, cmd: FingerCmd) -> str:
        """Gains from a command stay within the hand config's limits (in duty-% units of the law they run under)."""
        if cmd.kp is None and cmd.ki is None:
            return ""
        law = cmd.law if cmd.law is not None else self.pi.law
        unit = law_parts(law)[1]
        lim = self.limits
        for name, v, what in (("kp", cmd.kp, "max_cmd_kp_pct_per_n"), ("ki", cmd.ki, "max_cmd_ki_pct_per_n_s")):
            bound = getattr(lim, what, math.inf)
            if v is not None and v * unit > bound:
                self.counters["gains_out_of_bounds"] += 1
                return (f"{name}={v:g} ({law}: {v * unit:g} duty-% units) above limits.{what}={bound:g}: "
                        "gains from a command are bounded by the hand config")
        return ""

    def command(self, cmd: FingerCmd, now: float) -> CmdResult:
        reason = self.validate(cmd)
        if reason:
            self.counters["cmds_rejected"] += 1
            self._events.append(f"rejected {cmd.mode}: {reason}")
            return CmdResult(False, reason)
        if self.guard.is_renewal(cmd):
            self.guard.renew(cmd, now)  # the lease moves on; nothing else changes
            return CmdResult(True, "")
        self.guard.accept(cmd, now)
        self.plaus.reset()
        self.counters["cmds_accepted"] += 1
        if cmd.law is not None and cmd.law != self.pi.law:
            self.pi.set_law(cmd.law)
            self._events.append(f"law {cmd.law}")
        if cmd.kp is not None or cmd.ki is not None:
            kp = self.base_gains[0] if cmd.kp is None else float(cmd.kp)
            ki = self.base_gains[1] if cmd.ki is None else float(cmd.ki)
            self.base_gains = (kp, ki)
            self.pi.set_gains(kp * self.gain_scale, ki * self.gain_scale)
            self._events.append(f"gains kp={kp:g} ki={ki:g} ({self.pi.law})")
        m = cmd.mode
        src = f" from {cmd.source}" if cmd.source else ""
        if m == "reset":
            was = self.fault
            self.latched = False
            # a reset clears the latched fault; a stale input stays reported until fresh state
            self.fault = FAULT_STALE if self.stale else ""
            self._enter("idle", f"reset{src}" + (f" (cleared {was})" if was else ""))
        elif m == "idle":
            self._enter("idle", f"idle{src}")
        elif m == "duty":
            self.duty_cmd = float(cmd.duty_pct)
            self._enter("duty", f"duty {self.duty_cmd:g} %{src}")
        elif m == "approach":
            self.target_n = float(cmd.target_n)
            self.approach_t0 = now
            self.approach_d0 = min(max(self.control.approach_start_duty_pct, self.duty_pct),
                                   self.control.approach_max_duty_pct)
            self.approach_capped = False
            self._enter("approach", f"approach to {self.target_n:g} N from {self.approach_d0:.1f} %{src}")
        elif m == "force":
            new_target = float(cmd.target_n)
            if self.mode == "force":
                # the PI carries on (a set-point step), its P kick weighted by the profile's setpoint_weight
                self.pi.setpoint_step(new_target - self.target_n, getattr(self.gains, "setpoint_weight", 1.0))
                self.target_n = new_target
                self._events.append(f"force target {new_target:g} N{src}")
            else:
                self.target_n = new_target
                self._start_force(f"force to {new_target:g} N{src}")
        return CmdResult(True, "")

    def _enter(self, mode: str, event: str) -> None:
        if mode != "force":
            self._last_pi = None
        if mode == "idle":
            self.target_n = 0.0
        self.mode = mode
        self._events.append(event)

    def _force_now(self) -> float:
        return self.last_state.force_contact_n if self.last_state is not None else 0.0

    def _start_force(self, event: str) -> None:
        e0 = self.target_n - self._force_now()
        self.pi.start(self.duty_pct, e0, bumpless=self.transfer == "bumpless")
        self._enter("force", f"{event} (from duty {self.duty_pct:.1f} %, {self.transfer})")

    # ------------------------------------------------------------ safety
    def vent(self, reason: str) -> None:
        """Go to idle (duty 0) now, e.g. on shutdown."""
        self._enter("idle", reason)
        self.duty_pct = 0.0

    def _check_state(self, now: float, state: FingerState | None) -> None:
        if state is not None and not self.stale and (now - self.last_rx) * 1000.0 > self.limits.state_stale_ms:
            # this process was stalled (SIGSTOP, swap) past the stale limit and a backlog of states arrives:
            # board-io has vented the finger meanwhile; restart from idle, never from the old integrator
            self._check_state(now, None)
        if state is not None:
            self.last_state = state
            self.last_rx = now
            if self.stale:
                self.stale = False
                if self.fault == FAULT_STALE:
                    self.fault = ""
                    self._events.append("fresh state: stale-state cleared (mode stays idle)")
            if state.force_contact_n > self.limits.hard_force_limit_n and not self.latched:
                self.latched = True
                self.fault = (f"{FAULT_HARD_LIMIT}: contact force {state.force_contact_n:.2f} N above "
                              f"limits.hard_force_limit_n={self.limits.hard_force_limit_n:g} N")
                self.counters["faults"] += 1
                self.counters["hard_limit_trips"] += 1
                self._enter("idle", f"vent: {self.fault} (latched until reset)")
        elif not self.stale and (now - self.last_rx) * 1000.0 > self.limits.state_stale_ms:
            self.stale = True
            vented = self.mode != "idle"
            if not self.latched:
                self.fault = FAULT_STALE
            self.counters["stale_vents"] += 1
            self.counters["faults"] += 1
            self._enter("idle", f"vent: no finger state for {(now - self.last_rx) * 1000.0:.0f} ms "
                                f"(limits.state_stale_ms={self.limits.state_stale_ms:g})"
                                + ("; mode was active, re-command after fresh state" if vented else ""))

    def _dt(self, state: FingerState) -> float:
        prev = self.last_state
        if prev is None:
            return self.sensor_period_s
        dt = (state.t_ns - prev.t_ns) * 1e-9
        if dt == 0.0:
            return 0.0  # frames read in one batch share t_ns: the first one's dt covered the gap
        if not 0.0 < dt <= self.limits.state_stale_ms / 1000.0:
            return self.sensor_period_s
        return dt

    def _schedule(self, force: float, dt: float) -> None:
        k = self.sched.update(self.duty_pct, force, dt)
        if k is not None and abs(k - self.gain_scale) > 0.05:
            self.gain_scale = k
            self.pi.set_gains(self.base_gains[0] * k, self.base_gains[1] * k)  # bumpless

    # ------------------------------------------------------------ stepping
    def step(self, now: float, state: FingerState | None = None) -> StepOut:
        dt = self._dt(state) if state is not None else 0.0
        prev_contact = self.last_state.contact if self.last_state is not None else False
        self._check_state(now, state)
        if self.mode in ACTIVE:
            lapsed = self.guard.expired(now)
            if lapsed:
                self._enter("idle", lapsed)
        else:
            self.guard.end()
        s = self.last_state
        contact = bool(s.contact) if s is not None else False
        force = s.force_contact_n if s is not None else 0.0
        if state is not None and contact != prev_contact:
            self._events.append(f"contact {'made' if contact else 'lost'} at {force:.2f} N")
            self.sched.contact(contact, self.duty_pct)
            if not contact and self.gain_scale != 1.0:  # a new object may be another plant: start unscaled
                self.gain_scale = 1.0
                self.pi.set_gains(*self.base_gains)
        p = i = 0.0
        err = self.target_n - force if self.mode in ("approach", "force") else 0.0
        sat = False
        if self.mode == "idle":
            duty = 0.0
        elif self.mode == "duty":
            duty = self.duty_cmd
        elif self.mode == "approach":
            if contact:
                self._start_force(f"contact at {force:.2f} N during approach: force control to {self.target_n:g} N")
                duty = self.duty_pct  # the switch step holds the duty: no jump
            else:
                c = self.control
                duty = self.approach_d0 + c.approach_rate_pct_s * (now - self.approach_t0)
                if duty >= c.approach_max_duty_pct:
                    duty = c.approach_max_duty_pct
                    sat = True
                    if not self.approach_capped:
                        self.approach_capped = True
                        self.approach_capped_t = now
                        self._events.append(f"approach: no contact up to {duty:.1f} % (holding there"
                                            + (f" for {c.approach_hold_s:g} s)" if c.approach_hold_s > 0 else ")"))
                    elif c.approach_hold_s > 0 and now - self.approach_capped_t >= c.approach_hold_s:
                        # nothing to grasp where the finger reached: do not hold the valve open blindly
                        self._enter("idle", f"approach: no contact {c.approach_hold_s:g} s after reaching "
                                            f"{duty:.1f} %: vented (control.approach_hold_s)")
                        duty = 0.0
                duty = max(duty, 0.0)
        else:  # force
            if state is not None:
                self._schedule(force, dt)
                out = self.pi.step(err, dt)
                self._last_pi = out
            out = self._last_pi
            if out is None:  # just started, no new sample yet: hold
                duty, p, i = self.duty_pct, 0.0, self.duty_pct
            else:
                duty, p, i, sat = out.duty_pct, out.p_term, out.i_term, out.saturated
        duty = min(max(duty, 0.0), self.limits.max_duty_pct)
        if state is not None and self.mode in ACTIVE:
            why = self.plaus.step(now, state, self.mode, sat, duty)
            if why and not self.latched:  # implausible: vent, latched until reset (like the hard limit)
                self.latched = True
                self.fault = why
                self.counters["faults"] += 1
                self._enter("idle", f"vent: {why} (latched until reset)")
                duty = 0.0
        self.duty_pct = duty
        event = "; ".join(self._events)
        self._events.clear()
        return StepOut(self.mode, duty, self.target_n, force, err, p, i, sat, contact, self.fault, event,
                       s.seq if s is not None else 0, s.t_ns if s is not None else 0, state is not None)
