"""Object hardness from bend and contact force (paper section VI-E, Fig. 11).

One finger (`--finger`, default 3: the opposable finger, the CLI default for
single-finger experiments) is ramped slowly in duty mode (open loop, no force
control) three times:

1. in free space, 0 -> --ramp-max-pct (70 %), holding 40 % duty for a moment to read the
   bend the finger has there;
2. against a spray can (rigid) and 3. against a woolly hat (soft), each placed
   so that the finger touches it at about 40 % duty: the distance is the
   contact-point deflection of the finger at the 40 % bend, d = L (1 - cos t) / t
   (constant curvature, t the bend in radians, L the finger length; the
   sim-board reports L from its scene, FINGER_LENGTH_MM otherwise). The duty at which contact
   was really detected is reported (`contact_duty_pct`).

From the finger state (bend_deg, estimated contact force, contact flag) the part
after contact (contact flag and F_c > contact_on_n held for 3 samples, up to the
force maximum) is fitted: bend against force by least squares (force is the
well-spread variable; a force-on-bend fit would be dominated by bend noise when
the bend hardly moves), and the stiffness slope_n_per_deg = 1 / (deg per N).
Rule: rigid when the stiffness is at least RIGID_SLOPE_N_PER_DEG (0.5 N/deg),
soft below; "unknown" without a contact or when the force rose by less than
0.3 N. metrics.objects.<name>: slope_n_per_deg, class, expected, correct ...;
metrics.correct: both objects right.
"""

from __future__ import annotations

import math
import time

import numpy as np

from softhand.experiment_config import HardnessConfig

from .. import tables as T

RAMP_RATE_PCT_S = 12.0  # slow: the paper's "kept actuating" past contact
HOLD_AT_40_S = 1.2
CONTACT_DUTY_PCT = 40.0
FINGER_LENGTH_MM = 90.0
CMD_HZ = 25.0
OBJECTS = ("spray-can", "woolly-hat")


def options(args: HardnessConfig) -> dict:
    scale = args.duration_scale
    return {
        "finger": args.finger,
        "seed": args.seed,
        "rate": min(RAMP_RATE_PCT_S / min(max(scale, 0.3), 1.0), 30.0),
        "ramp_max": float(args.ramp_max_pct),
        "threshold": float(args.rigid_slope),
        "hold40": max(0.6, HOLD_AT_40_S * min(scale, 1.0)),
        "objects": list(OBJECTS),
    }


def deflection_mm(bend_deg: float, length_mm: float) -> float:
    """Contact-point deflection of a constant-curvature finger bent by bend_deg."""
    t = math.radians(bend_deg)
    if abs(t) < 1e-6:
        return 0.0
    return float(length_mm * (1.0 - math.cos(t)) / t)


def finger_length_mm(sup, finger: int) -> tuple[float, str]:
    """The simulated finger's length as the running sim-board reports it (its scene), else the nominal one."""
    if sup.is_sim:
        v = sup.sim_status(f"finger{finger}_length_mm")
        if isinstance(v, (int, float)) and v > 0:
            return float(v), "the sim-board's scene (its status)"
        return FINGER_LENGTH_MM, "nominal (the sim-board did not report its finger length)"
    return FINGER_LENGTH_MM, "nominal"


def _wait_open(sup, finger: int, timeout_s: float = 4.0) -> None:
    off = sup.cfg.estimator.contact_off_n
    sup.wait_for(lambda: sup.state(finger).force_contact_n <= off and sup.state(finger).bend_deg < 10.0, timeout_s)


def ramp(sup, o: dict, hold_at: float | None = None) -> dict:
    """One slow duty ramp 0 -> ramp_max of the finger; returns its state arrays with the commanded duty."""
    i = o["finger"]
    period = 1.0 / CMD_HZ
    hold = {}
    with sup.capture() as cap:
        t0 = time.monotonic()
        duty = 0.0
        held = False
        while duty < o["ramp_max"]:
            sup.check()
            duty = min(o["rate"] * (time.monotonic() - t0), o["ramp_max"])
            if hold_at is not None and not held and duty >= hold_at:
                sup.command(i, "duty", duty_pct=hold_at)
                ts = cap.now_s()
                sup.sleep(o["hold40"])
                te = cap.now_s()
                hold = {"t0": ts, "t1": te}
                held = True
                t0 = time.monotonic() - hold_at / o["rate"]
                continue
            sup.command(i, "duty", duty_pct=duty)
            sup.sleep(period)
        sup.sleep(0.3)
        sup.vent_all()
    st = cap.arrays("state", finger=i)
    du = cap.arrays("duty", finger=i)
    tr = cap.arrays("truth")
    out = {k: st[k] for k in ("t_s", "bend_deg", "force_contact_n", "force_measured_n", "contact")}
    if len(du["t_s"]) and len(st["t_s"]):
        out["duty_pct"] = np.interp(st["t_s"], du["t_s"], du["duty_pct"])
    else:
        out["duty_pct"] = np.full(len(st["t_s"]), np.nan)
    out["truth_t_s"] = tr["t_s"]
    out["truth_bend_deg"] = tr["bend_deg"][:, i - 1] if len(tr["t_s"]) else np.zeros(0)
    out["truth_force_n"] = tr["force_contact_n"][:, i - 1] if len(tr["t_s"]) else np.zeros(0)
    out["hold"] = hold
    _wait_open(sup, i)
    return out


def bend_in_hold(r: dict, use_truth: bool) -> float:
    h = r.get("hold") or {}
    if not h:
        return T.bend_at_duty(r["duty_pct"], r["bend_deg"], CONTACT_DUTY_PCT)
    t1 = h["t1"]
    t0 = max(h["t0"], t1 - 0.4)  # the last 0.4 s of the hold: settled
    if use_truth and len(r["truth_t_s"]):
        m = (r["truth_t_s"] >= t0) & (r["truth_t_s"] <= t1)
        if m.any():
            return float(np.mean(r["truth_bend_deg"][m]))
    m = (r["t_s"] >= t0) & (r["t_s"] <= t1)
    return float(np.mean(r["bend_deg"][m])) if m.any() else float("nan")


def analyse(r: dict, contact_on_n: float, threshold: float) -> dict:
    fit = T.hardness_fit(r["bend_deg"], r["force_contact_n"], r["contact"], contact_on_n)
    cls = T.classify_hardness(fit, threshold)
    i0 = fit.get("onset_index")
    fit["contact_duty_pct"] = float(r["duty_pct"][i0]) if i0 is not None and len(r["duty_pct"]) > i0 else None
    fit["max_force_n"] = float(np.max(r["force_contact_n"])) if len(r["force_contact_n"]) else None
    fit["class"] = cls
    return fit


def report_md(m: dict) -> str:
    L = ["# Object hardness (paper section VI-E)", "",
         f"Finger {m['finger']} ramped slowly in duty mode ({m['ramp_rate_pct_s']:g} %/s up to "
         f"{m['ramp_max_pct']:g} %) in free space, against a spray can and a woolly hat placed "
         f"{m['distance_mm']:.1f} mm away (the contact-point deflection at the {m['bend_at_40_deg']:.1f} deg bend "
         f"of 40 % duty; finger length {m['finger_length_mm']:g} mm, {m['finger_length_source']}).", "",
         f"Rule: stiffness = 1 / (least-squares slope of bend on estimated contact force after contact); "
         f"rigid if >= {m['rigid_slope_n_per_deg']:g} N/deg, else soft.", "",
         "| object | contact at duty | bend change after contact (deg) | force rise (N) | stiffness (N/deg) | "
         "class | expected | right |", "|---|---|---|---|---|---|---|---|"]
    for name, v in m["objects"].items():
        cd = v.get("contact_duty_pct")
        sl = v.get("slope_n_per_deg")
        L.append(f"| {T.label(name)} | {'-' if cd is None else f'{cd:.0f} %'} | {_f(v.get('bend_change_deg'))} | "
                 f"{_f(v.get('force_rise_n'))} | {'-' if sl is None else ('>100' if sl >= 100 else f'{sl:.3g}')} | "
                 f"{v['class']} | {v['expected']} | {'yes' if v['correct'] else 'NO'} |")
    L += ["", f"Free space: largest estimated contact force during the ramp {m['free_space_max_force_n']:.2f} N "
              "(the internal force is compensated).",
          "", f"Both right: **{'yes' if m['correct'] else 'no'}**. Paper: the spray can stops the bend while the "
              "force keeps rising; with the woolly hat bend and force rise together.",
          "", "Files: `hardness.png` (estimated contact force vs bend, like the paper's figure), "
              "`hardness_curves.csv`, `results.json`, `recording.rrd`.", ""]
    return "\n".join(L)


def _f(x, nd=2):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def plot(results, curves: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    colors = {"none": "tab:blue", "spray-can": "tab:orange", "woolly-hat": "tab:green"}
    for name, r in curves.items():
        ax.plot(r["bend_deg"], r["force_contact_n"], ".-", ms=2, lw=0.8, color=colors.get(name),
                label=T.label(name))
    ax.set_xlabel("bend angle (deg)")
    ax.set_ylabel("estimated contact force (N)")
    ax.set_title("Hardness: contact force vs bend")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    results.plot(fig, "hardness")


def run(sup, results, args: HardnessConfig) -> None:
    o = options(args)
    i = o["finger"]
    from ..framework import Progress
    from .calibration import ensure_calibrated

    results.metrics["calibration"] = ensure_calibrated(sup, results, [i])
    prog = Progress(1 + len(o["objects"]), "hardness", stop=sup.stop)
    t_start = time.monotonic()
    sup.place("none")
    free = ramp(sup, o, hold_at=CONTACT_DUTY_PCT)
    b40 = bend_in_hold(free, sup.is_sim)
    length, src = finger_length_mm(sup, i)
    dist = deflection_mm(b40, length)
    prog.step(f"free space: bend {b40:.1f} deg at 40 % duty -> objects at {dist:.1f} mm")
    curves = {"none": free}
    objs = {}
    for k, name in enumerate(o["objects"]):
        seed = int(np.random.default_rng([o["seed"], k]).integers(1, 2**31 - 1))
        sup.place(name, distance_mm=dist, trial_seed=seed)
        r = ramp(sup, o)
        curves[name] = r
        a = analyse(r, sup.cfg.estimator.contact_on_n, o["threshold"])
        a["expected"] = T.EXPECTED_CLASS[name]
        a["correct"] = a["class"] == a["expected"]
        a["trial_seed"] = seed
        objs[name] = a
        prog.step(f"{name}: {a['class']} (stiffness {a['slope_n_per_deg']:.3g} N/deg, contact at "
                  f"{a['contact_duty_pct'] if a['contact_duty_pct'] is None else round(a['contact_duty_pct'])} %)")
    sup.place("none")
    m = {
        "finger": i,
        "objects": objs,
        "correct": all(v["correct"] for v in objs.values()),
        "rigid_slope_n_per_deg": o["threshold"],
        "bend_at_40_deg": b40,
        "distance_mm": dist,
        "finger_length_mm": length,
        "finger_length_source": src,
        "ramp_rate_pct_s": o["rate"],
        "ramp_max_pct": o["ramp_max"],
        "free_space_max_force_n": float(np.max(free["force_contact_n"])) if len(free["force_contact_n"]) else None,
        "wall_s": round(time.monotonic() - t_start, 1),
    }
    results.metrics.update(m)
    rows = []
    for name, r in curves.items():
        for j in range(len(r["t_s"])):
            rows.append([name, round(float(r["t_s"][j]), 4), round(float(r["duty_pct"][j]), 3),
                         round(float(r["bend_deg"][j]), 3), round(float(r["force_contact_n"][j]), 4),
                         int(bool(r["contact"][j]))])
    results.csv("hardness_curves", ["object", "t_s", "duty_pct", "bend_deg", "force_contact_n", "contact"], rows)
    results.report(report_md(m))
    plot(results, curves)
