"""safe-grasp's adaptive policy (softhand.policy) on the supervisor, and its report section (issue 19)."""

from __future__ import annotations

import time

from .. import adaptive_tables as AT

FINGERS = (1, 2, 3)
POLICY_INDENT_TEXT = "1 mm (PolicyParams.indent_mm)"


class _PolicyDriver:
    """softhand.policy.AdaptiveGrasp on the supervisor: observe the fingers, command on change."""

    def __init__(self, sup, o: dict):
        from softhand.policy import AdaptiveGrasp

        self.sup, self.o = sup, o
        self.policy = AdaptiveGrasp(adaptive_params(sup, o))
        self.last = None

    def observe(self):
        from softhand.policy import FingerObs

        out = {}
        for i in FINGERS:
            s, c = self.sup.state(i), self.sup.control(i)
            if s is None or c is None:
                return None
            out[i] = FingerObs(s.force_contact_n, s.bend_deg, s.contact, c.mode, s.slip_events)
        return out

    def command(self, targets, mode):
        for i, f in targets.items():
            self.sup.command(i, mode, target_n=f, kp=self.o["kp"], ki=self.o["ki"])

    def tick(self) -> None:
        obs = self.observe()
        if obs:
            d = self.policy.step(time.monotonic(), obs)
            if d.targets:
                self.command(d.targets, d.mode)
            self.last = d


def adaptive_params(sup, o: dict):
    """PolicyParams from the hand config and this run's calibration (per finger: the residual std and the
    in-contact error of the scale series, softhand.policy.contact_error_n)."""
    from softhand.fitting import load_model
    from softhand.policy import PolicyParams

    models = {}
    for i in FINGERS:
        try:
            models[i] = load_model(sup.cfg.calibration_path(i), i)
        except Exception:  # no model file: PolicyParams' default residual, no finger floor
            models[i] = None
    return PolicyParams.from_models(sup.cfg, models)


def grasp_adaptive(sup, o: dict):
    """The adaptive policy's touch and set phases (softhand.policy); returns (grasp dict, driver)."""
    from softhand.policy import run_adaptive

    drv = _PolicyDriver(sup, o)
    if o["preshape_pct"] > 0:
        for i in FINGERS:
            sup.command(i, "duty", duty_pct=o["preshape_pct"])
        sup.sleep(0.06)
    t0 = time.monotonic()

    def sleep(s):
        sup.check()
        sup.sleep(s)

    def until(d):
        cs = [sup.control(i) for i in FINGERS]
        if any(c is not None and c.fault for c in cs):
            return True  # a safety vent: lift as it is, or the caller redoes the trial
        return d.ready

    d = run_adaptive(drv.policy, drv.observe, drv.command, until=until, sleep=sleep,
                     timeout_s=2.0 * drv.policy.params.phase_timeout_s + 2.0)
    drv.last = d
    reached = d.ready and drv.policy.log[-1][2] == "on target"
    cs = [sup.control(i) for i in FINGERS]
    states = [sup.state(i) for i in FINGERS]
    g = {"reached": reached, "settle_s": time.monotonic() - t0 if reached else float("nan"),
         "duty_pct": [float(c.duty_pct) if c is not None else float("nan") for c in cs],
         "force_n": [float(s.force_contact_n) if s is not None else float("nan") for s in states],
         "faults": [c.fault for c in cs if c is not None and c.fault]}
    return g, drv


def floors_metrics(policy_log: list[dict]) -> dict:
    """metrics.adaptive_floors: each finger's floor (N) and whether its in-contact error was measured by the
    scale series or is the datasheet prior (softhand.policy.ContactErrorPrior); the calibration is one per run."""
    if not policy_log:
        return {}
    s = policy_log[0]
    return {str(i): {"floor_n": s["finger_floor_n"][i], "error_source": s["finger_error_source"][i]}
            for i in s.get("finger_floor_n", {})}


def _floors_text(m: dict) -> str:
    f = m.get("adaptive_floors") or {}
    if not f:
        return ""
    return (" Finger floors this run: " + ", ".join(f"finger {i} {v['floor_n']:.3f} N ({v['error_source']})"
                                                   for i, v in sorted(f.items())) +
            " (measured: the scale series' error; prior: no scale series, the FSR datasheet's tolerances).")


def adaptive_md(m: dict) -> list[str]:
    if not m.get("adaptive"):
        return []
    L = ["## Adaptive grasp (softhand.policy, one command for every object)", "",
         f"{m['adaptive'][0]['trials']} grasps per object. Touch at the floor force, the object's stiffness from "
         "bend against force since the first contact, start at half the force that would indent it by "
         f"{POLICY_INDENT_TEXT}, each side finger at least at its own floor (its touch plus the in-contact error "
         "of its calibration's scale series, or without one a prior from the FSR datasheet) and finger 3 at "
         "their sum, raise on each slip event (bounded by that force and the hand's limit)." + _floors_text(m) + " "
         "Same trial seeds (the same cups) and outcome rules as the fixed set-points. Brackets: 95 % Wilson "
         "interval.", "", AT.adaptive_markdown(m["adaptive"]), ""]
    if m.get("adaptive_versus"):
        L += [AT.adaptive_versus_markdown(m["adaptive_versus"]), ""]
    return L
