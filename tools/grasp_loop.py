"""Safe-grasp trials in one process, faster than real time: three fingers on the simulator's physics.

    sim physics (services/sim_board/physics.Hand, the scene file) -> sensor ADC at
    rates.sensor_hz -> the estimator (one model per finger, fitted here by the project's own
    BIC fit from free-space ramps) -> one FingerLogic per finger -> Hand.set_duty.

The three-finger companion of tools/sim_loop.py (one finger): the grasp of
services/supervisor/experiments/safe_grasp.py (approach to F3 = F, F1 = F2 = F / 2, on target
within its tolerance for hold_s, then lift and shake), without the bus, so that the grasp's
mechanics (the object's balance between the fingers, the estimate against the truth) can be
studied without the machine's load. An analysis tool, not the measurement the experiment reports.

    .venv/bin/python tools/grasp_loop.py eggshell 4,2,1 3
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from softhand.config import load_hand
from softhand.contract import FingerCmd, SensorFrame
from softhand.control import FingerLogic
from softhand.fitting import fit_internal_force
from softhand_services.force_estimator.core import Estimator
from softhand_services.sim_board.physics import Hand
from softhand_services.sim_board.scene import load_scene

FINGERS = (1, 2, 3)


def targets_for(force_n: float) -> dict[int, float]:
    """As safe_grasp.targets_for: finger 3 at the set-point, fingers 1 and 2 at half of it."""
    return {1: force_n / 2.0, 2: force_n / 2.0, 3: force_n}


def tolerance_n(target_n: float) -> float:
    """As safe_grasp.tolerance_n."""
    return max(0.08, 0.12 * target_n)


@dataclass
class Trial:
    obj: str
    force_n: float
    reached: bool
    settle_s: float  # from the approach command to the start of the on-target hold (nan: not reached)
    dropped: bool
    max_squeeze_n: float
    y_mm: float  # the object's slide towards finger 3 at the lift
    est_n: list
    true_n: list
    duty_pct: list
    faults: list


class Rig:
    """One hand, the estimator and a FingerLogic per finger, on the simulated clock."""

    def __init__(self, seed: int = 1, profile: str = "realistic", gains: str | None = None):
        self.cfg = load_hand()
        self.gains = self.cfg.gains(gains)
        self.period_s = 1.0 / self.cfg.rates.sensor_hz
        self.hand = Hand(load_scene(None, profile), self.cfg.fingers, seed=seed)
        self.est = Estimator(self.cfg)
        self.logic = {i: FingerLogic(self.cfg.limits, self.cfg.control, self.gains, self.period_s, "bumpless")
                      for i in FINGERS}
        self.seq = 0
        self.next_s = self.period_s
        self.duty = [0.0, 0.0, 0.0]
        self.outs: list = []

    def _frame(self):
        h = self.hand
        flex, fsr, press = h.sensor_adc()
        self.seq += 1
        return self.est.step(SensorFrame(seq=self.seq, t_ns=int(h.t * 1e9), board_us=int(h.t * 1e6) & 0xFFFFFFFF,
                                         flex_adc=list(flex), fsr_adc=list(fsr), pressure_adc=list(press),
                                         pressure_kpa=[0.0, 0.0, 0.0]))

    def calibrate(self, ramps: int = 4, kpa: float = 60.0) -> None:
        """Free-space ramps per finger (as tools/sim_loop.Loop.calibrate), the BIC fit, models in."""
        h = self.hand
        h.place("none")
        every = int(round(h.hz * self.period_s))
        for i in FINGERS:
            bend, force = [], []
            for _ in range(ramps):
                d = 0.0
                while d < 80.0 and h.fingers[i - 1].p < kpa:
                    d += 40.0 / h.hz
                    duty = [0.0, 0.0, 0.0]
                    duty[i - 1] = d
                    h.set_duty(duty)
                    h.step()
                    if h.steps % every == 0:
                        st = self._frame()[i - 1]
                        bend.append(st.bend_deg)
                        force.append(st.force_measured_n)
                h.set_duty([0.0, 0.0, 0.0])
                h.run(1.5)
            fit = fit_internal_force(np.array(bend), np.array(force), self.cfg.estimator.max_degree)
            self.est.set_model(i, fit.to_model(i, "grasp_loop"))

    def command(self, i: int, cmd: FingerCmd) -> None:
        lg = self.logic[i]
        lg.command(cmd, self.hand.t)
        self.duty[i - 1] = lg.step(self.hand.t, None).duty_pct
        self.hand.set_duty(self.duty)

    def run(self, seconds: float) -> None:
        h = self.hand
        for _ in range(int(round(seconds * h.hz))):
            h.step()
            if h.t >= self.next_s - 1e-9:
                self.next_s += self.period_s
                states = self._frame()
                self.outs = [self.logic[i].step(h.t, states[i - 1]) for i in FINGERS]
                self.duty = [o.duty_pct for o in self.outs]
                h.set_duty(self.duty)

    def trial(self, obj: str, force_n: float, trial_seed: int, hold_s: float = 0.3, timeout_s: float = 10.0,
              shake_s: float = 1.0) -> Trial:
        """Open, place, approach and hold on target (or time out), lift and shake: the outcome."""
        h = self.hand
        for i in FINGERS:
            self.command(i, FingerCmd("reset"))
        h.action("lower")
        self.run(2.0)
        h.place(obj, trial_seed=trial_seed)
        self.run(0.2)
        tg = targets_for(force_n)
        for i in FINGERS:
            self.command(i, FingerCmd("approach", target_n=tg[i], kp=self.gains.kp, ki=self.gains.ki))
        t0 = h.t
        ok_since = None
        reached = False
        while h.t - t0 < timeout_s:
            self.run(0.02)
            o = self.outs
            if any(x.fault for x in o):
                break
            if all(x.mode == "force" and abs(x.error_n) <= tolerance_n(tg[i]) for i, x in zip(FINGERS, o)):
                ok_since = h.t if ok_since is None else ok_since
                if h.t - ok_since >= hold_s:
                    reached = True
                    break
            else:
                ok_since = None
        o = self.outs
        pre = dict(y_mm=h._y_mm, est_n=[x.force_contact_n for x in o], true_n=[f.force for f in h.fingers],
                   duty_pct=[x.duty_pct for x in o], faults=[x.fault for x in o if x.fault])
        h.action("lift-shake", 0.3, shake_s, seed=trial_seed)
        self.run(h.scene.arm.lift_s + shake_s + 0.2)
        return Trial(obj, force_n, reached, (ok_since - t0) if reached else float("nan"), h.dropped,
                     h.max_squeeze, **pre)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("object")
    ap.add_argument("forces", help="set-points of finger 3, N, comma-separated")
    ap.add_argument("trials", type=int)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--profile", default="realistic")
    a = ap.parse_args(argv)
    rig = Rig(a.seed, a.profile)
    rig.calibrate()
    for f in (float(x) for x in a.forces.split(",")):
        for k in range(a.trials):
            r = rig.trial(a.object, f, trial_seed=1000 * a.seed + k)
            fmt = lambda v: "/".join(f"{x:.2f}" for x in v)  # noqa: E731
            print(f"{r.obj} {r.force_n:g} N #{k}: reached={int(r.reached)} settle={r.settle_s:.2f} s "
                  f"dropped={int(r.dropped)} max_squeeze={r.max_squeeze_n:.2f} N y={r.y_mm:.1f} mm "
                  f"est={fmt(r.est_n)} true={fmt(r.true_n)} N duty={fmt(r.duty_pct)} % {'; '.join(r.faults)}",
                  flush=True)


if __name__ == "__main__":
    main()
