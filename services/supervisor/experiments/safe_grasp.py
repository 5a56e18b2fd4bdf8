"""Safe grasping (paper section VI-D, Table I), with the no-force-control baseline.

For each object and set-point F of the opposable finger: place the object, grasp
with finger 3 at F and fingers 1 and 2 at F/2 each (approach: ramp until contact,
then PI), wait until every finger is in force mode and on target for a short hold,
lift 30 cm and shake, read the outcome (sim truth: dropped / deformed / broken,
which the simulator derives from the forces the hand really applied), lower,
vent and wait for the fingers to open.

Baseline (the paper's "no force controller"): open-loop duty grasps, with
  * duty-matched: every finger at the mean final duty the force controller ended
    at for that set-point (per finger, over all objects), and
  * duty-fixed: one duty for every object (default: the duty-matched duty of the
    2 N set-point; `baseline_duty` overrides it with one duty for all fingers).

Trial seeds use common random numbers: trial k of an object draws the same cup
(yield force) at every set-point and for every controller, so the set-points and
controllers are compared on the same population of cups (paired comparison).

The options (objects, forces, trials, the baselines, preshape, shake, kp/ki overrides, the policy) are
declared once, with defaults and help, in softhand.experiment_config.SafeGraspConfig
(`softhand experiment safe-grasp --help`); `options()` adds the timings derived from them.
`policy`: fixed (the set-points and baselines) | adaptive (softhand.policy: one grasp for every object,
`trials` per object, metrics.adaptive) | both (fixed, then adaptive on the same cups, in one run).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from softhand.experiment_config import SafeGraspConfig, trial_seed

from .. import adaptive_tables as AT
from .. import tables as T
from . import safe_grasp_policy as P

log = logging.getLogger("supervisor.safe_grasp")

FINGERS = (1, 2, 3)
#: shake after the 1 s lift (the paper: "shook it randomly", no duration). The sim draws each trial's peak
#: acceleration once, so a longer shake adds little risk of a drop; 1 s keeps 180 grasps near 11 minutes
SHAKE_S = 1.0
#: a force-controlled finger held at the duty limit, still short of its target, for this long: the target is
#: out of reach (e.g. 4 N on a cup that has yielded); the grasp is lifted as it is ("target not reached")
SATURATED_S = 1.0
PHASES: list[dict] = []  # wall time of each trial's phases (this process), for metrics.phase_mean_s


# ------------------------------------------------------------------ options


def options(args: SafeGraspConfig, cfg=None) -> dict:
    """Every safe-grasp option of the config (one field each), and the timings derived from them."""
    scale = args.duration_scale
    o = args.own()
    o.update({
        "forces": sorted(args.forces, reverse=True),
        "seed": args.seed,
        "scale": scale,
        "shake_s": float(args.shake_s or max(0.5, SHAKE_S * scale)),
        "hold_s": max(0.15, 0.3 * scale),  # on target this long before the lift
        "settle_timeout_s": 10.0,
        "duty_settle_s": max(0.8, 1.5 * scale),  # open-loop grasp: wait this long after the step
        "open_timeout_s": 4.0,
        "baseline_trials": int(args.baseline_trials or args.trials),
        "matched_trials": int(args.matched_trials or max(1, args.trials // 5)),
    })
    kp, ki = args.kp, args.ki
    if cfg is not None:
        g = cfg.gains(args.gains)
        kp = g.kp if kp is None else kp
        ki = g.ki if ki is None else ki
    o["kp"], o["ki"] = kp, ki
    return o


# ------------------------------------------------------------------ hand steps


def targets_for(force_n: float) -> dict[int, float]:
    return {1: force_n / 2.0, 2: force_n / 2.0, 3: force_n}


def tolerance_n(target_n: float) -> float:
    return max(0.08, 0.12 * target_n)


def grasp_force(sup, force_n: float, o: dict) -> dict:
    """Approach + PI on every finger; wait until all are in force mode and on target for hold_s."""
    tg = targets_for(force_n)
    if o["preshape_pct"] > 0:  # start the approach ramp here instead of 0 % (free space: no contact yet)
        for i in FINGERS:
            sup.command(i, "duty", duty_pct=o["preshape_pct"])
        sup.sleep(0.06)
    for i in FINGERS:
        sup.command(i, "approach", target_n=tg[i], kp=o["kp"], ki=o["ki"])
    t0 = time.monotonic()
    ok_since = None
    duties: list[list[float]] = []
    deadline = t0 + o["settle_timeout_s"]
    reached = False
    active: set[int] = set()
    pinned_since = None
    max_duty = sup.cfg.limits.max_duty_pct
    while time.monotonic() < deadline:
        sup.check()
        cs = [sup.control(i) for i in FINGERS]
        good = all(c is not None and c.mode == "force" and abs(c.error_n) <= tolerance_n(tg[i])
                   for i, c in zip(FINGERS, cs))
        now = time.monotonic()
        # a finger pinned at the duty limit below its target cannot get there (a yielded cup): lift as it is
        # after SATURATED_S instead of waiting out settle_timeout_s
        pinned = any(c is not None and c.mode == "force" and c.duty_pct >= max_duty - 0.5 and c.error_n > 0
                     for c in cs)
        pinned_since = (pinned_since or now) if pinned else None
        if pinned_since is not None and now - pinned_since >= SATURATED_S:
            break
        if good:
            if ok_since is None:
                ok_since = now
                duties = []
            duties.append([c.duty_pct for c in cs])
            if now - ok_since >= o["hold_s"]:
                reached = True
                break
        else:
            ok_since = None
        for i, c in zip(FINGERS, cs):
            if c is not None and c.mode in ("approach", "force"):
                active.add(i)
        if any(c is not None and (c.fault or (c.mode == "idle" and i in active)) for i, c in zip(FINGERS, cs)):
            break  # a safety vent: lift as it is (hard limit) or the caller redoes the trial (stale state)
        sup.sleep(0.02)
    settle = (ok_since - t0) if reached else float("nan")
    cs = [sup.control(i) for i in FINGERS]
    if not duties:  # not reached: the duties it ended with
        duties = [[c.duty_pct if c is not None else float("nan") for c in cs]]
    d = np.nanmean(np.asarray(duties, float), axis=0)
    states = [sup.state(i) for i in FINGERS]
    return {"reached": reached, "settle_s": settle, "duty_pct": [float(x) for x in d],
            "force_n": [float(s.force_contact_n) if s is not None else float("nan") for s in states],
            "faults": [c.fault for c in cs if c is not None and c.fault]}


def grasp_duty(sup, duties: list[float], o: dict) -> dict:
    """Open-loop grasp: every valve at a fixed duty, no force feedback."""
    for i, d in zip(FINGERS, duties):
        sup.command(i, "duty", duty_pct=float(min(max(d, 0.0), sup.cfg.limits.max_duty_pct)))
    sup.sleep(o["duty_settle_s"])
    states = [sup.state(i) for i in FINGERS]
    return {"reached": True, "settle_s": float("nan"), "duty_pct": [float(d) for d in duties],
            "force_n": [float(s.force_contact_n) if s is not None else float("nan") for s in states], "faults": []}


def lift_and_judge(sup, o: dict, seed: int, tick=None) -> dict:
    """Lift 30 cm, shake, and read what happened (sim truth; the operator on a real hand).

    `tick` (the adaptive policy's hold step) is called on every poll while the arm moves."""
    if not sup.is_sim:
        sup.prompt("Lift the hand 30 cm and shake it randomly, then answer.")
        ans = (sup.prompt("Outcome: d = dropped, f = deformed, b = broken (several allowed), "
                          "Enter = held intact: ") or "").lower()
        return {"dropped": "d" in ans, "deformed": "f" in ans, "broken": "b" in ans, "lifted": True,
                "max_squeeze_n": float("nan"), "slip_mm": float("nan"), "true_force_n": [float("nan")] * 3}
    tk = tick or (lambda: None)
    sup.action("lift-shake", height_m=0.3, shake_s=o["shake_s"], seed=int(seed % (2**62)))
    started = sup.wait_for(lambda: (tk(), (t := sup.truth()) is not None and (t.shaking or t.dropped))[1], 3.0)
    if started:
        sup.wait_for(lambda: (tk(), (t := sup.truth()) is not None and not t.shaking)[1], o["shake_s"] + 5.0)
    sup.wait_for(lambda: (tk(), False)[1], 0.1)
    t = sup.truth()
    out = {"dropped": bool(t.dropped), "deformed": bool(t.deformed), "broken": bool(t.broken),
           "lifted": bool(t.lifted), "max_squeeze_n": float(t.max_squeeze_n), "slip_mm": float(t.slip_mm),
           "true_force_n": [float(x) for x in t.force_contact_n]}
    if not started:
        out["note"] = "lift-shake not seen in sim truth"
    return out


def release(sup, o: dict) -> None:
    if sup.is_sim:
        sup.action("lower")
    sup.vent_all()
    cfg = sup.cfg
    off = cfg.estimator.contact_off_n

    def opened():
        ss = [sup.state(i) for i in FINGERS]
        return all(s is not None and s.force_contact_n <= off and s.bend_deg < 15.0 for s in ss)

    sup.wait_for(opened, o["open_timeout_s"])
    # no release-object action: the next place() replaces the object, and an action published on
    # another key could overtake that scene on the bus and empty the hand


def vented_fingers(sup, active_mode: str) -> list[int]:
    """Fingers whose controller left the commanded mode by itself for a reason outside the grasp under
    test (stale state when the machine stalls). A hard-limit trip is the grasp's own overshoot: it counts."""
    out = []
    for i in FINGERS:
        c = sup.control(i)
        if c is None or c.fault.startswith("hard-limit"):
            continue
        if active_mode == "force" and c.mode not in ("approach", "force") or active_mode == "duty" and c.mode != "duty":
            out.append(i)
    return out


ABORTED: list[dict] = []  # trials redone because a controller vented on its own (metrics.aborted_trials)
POLICY_LOG: list[dict] = []  # the adaptive policy's summary per trial (metrics.adaptive_trials)
MAX_ATTEMPTS = 3


def one_trial(sup, obj: str, target_n: float, k: int, controller: str, o: dict,
              duties: list[float] | None = None) -> T.Trial:
    """One grasp; redone (same cup) when a controller vented by itself mid-trial (its safety rules:
    e.g. no finger state for 100 ms when the machine stalls), since that is not the grasp under test."""
    for attempt in range(MAX_ATTEMPTS):
        tr, vented = _attempt(sup, obj, target_n, k, controller, o, duties)
        if not vented or attempt == MAX_ATTEMPTS - 1:
            if vented:
                tr.note = "; ".join(filter(None, [tr.note, f"controller vented fingers {vented} (kept after "
                                                            f"{MAX_ATTEMPTS} attempts)"]))
            return tr
        ABORTED.append({"object": obj, "target_n": target_n, "trial": k, "controller": controller,
                        "vented_fingers": vented})
        sup.vent_all()
        sup.sleep(0.3)
    raise AssertionError


def _attempt(sup, obj, target_n, k, controller, o, duties):
    ts = trial_seed(o["seed"], obj, k)
    latched = [i for i in FINGERS if (c := sup.control(i)) is not None and c.fault]
    for i in latched:  # e.g. a hard-limit trip of the previous grasp: clear it before the next
        sup.command(i, "reset")
    if latched:
        sup.sleep(0.1)
    t0 = time.monotonic()
    sup.place(obj, trial_seed=ts)
    t1 = time.monotonic()
    mode = "force" if controller in ("force", "adaptive") else "duty"
    pol = None
    if controller == "force":
        g = grasp_force(sup, target_n, o)
    elif controller == "adaptive":
        g, pol = P.grasp_adaptive(sup, o)
    else:
        g = grasp_duty(sup, duties, o)
    vented = vented_fingers(sup, mode)
    t2 = time.monotonic()
    j = None
    if not vented:
        j = lift_and_judge(sup, o, ts, tick=pol.tick if pol is not None else None)
        vented = vented_fingers(sup, mode)
    if pol is not None:
        target_n = pol.policy.targets(pol.policy.force_n)[3]  # finger 3's set-point (finger floors included)
        POLICY_LOG.append({"object": obj, "trial": k, "trial_seed": ts, **pol.policy.summary()})
    t3 = time.monotonic()
    release(sup, o)
    t4 = time.monotonic()
    if j is None:
        j = {"dropped": False, "deformed": False, "broken": False, "lifted": False, "max_squeeze_n": float("nan"),
             "slip_mm": float("nan"), "true_force_n": [float("nan")] * 3}
    PHASES.append({"place": t1 - t0, "grasp": t2 - t1, "lift_shake": t3 - t2, "release": t4 - t3})
    note = "; ".join(filter(None, [j.get("note", ""), *g.get("faults", [])]))
    if controller in ("force", "adaptive") and not g["reached"]:
        note = "; ".join(filter(None, ["target not reached before the lift", note]))
    tr = T.Trial(obj, float(target_n), k, ts, controller=controller, reached=g["reached"], settle_s=g["settle_s"],
                 dropped=j["dropped"], deformed=j["deformed"], broken=j["broken"], lifted=j["lifted"],
                 max_squeeze_n=j["max_squeeze_n"], slip_mm=j["slip_mm"], duty_pct=g["duty_pct"],
                 force_n=g["force_n"], true_force_n=j["true_force_n"], note=note)
    return tr, vented


# ------------------------------------------------------------------ results


def summarize(trials: list[T.Trial], o: dict, fixed_duty=None, fixed_desc: str = "") -> dict:
    objs = o["objects"]
    rows = T.outcome_table(trials, objs, controller="force")
    best = T.best_setpoints(rows)
    duties = T.mean_duties(trials)
    matched = T.outcome_table(trials, objs, controller="duty-matched")
    fixed = T.outcome_table(trials, objs, controller="duty-fixed")
    m = {
        "table": rows,  # every percentage with its 95 % Wilson interval (*_ci95, [low, high] %)
        "paper_versus_ci95": T.paper_versus_ci(rows),
        "best": best,
        "trends": T.trends(rows),
        "mean_final_duty_pct": {T.fmt_force(f): d for f, d in duties.items()},
        "baseline_table": matched,
        "baseline_fixed_table": fixed,
        "baseline_fixed_duty_pct": fixed_duty,
        "baseline_fixed_duty_choice": fixed_desc,
        "trials_total": len(trials),
        "not_reached": sum(1 for t in trials if t.controller == "force" and not t.reached),
        "eggshell_broken_any": any(t.broken for t in trials if t.object == "eggshell" and t.controller == "force"),
        "options": {k: v for k, v in o.items()},
        "paper": {"table": {o_: {T.fmt_force(f): {"dropped_pct": d, "deformed_pct": g} for f, (d, g) in tab.items()}
                            for o_, tab in T.PAPER_TABLE_I.items()}, "best": T.PAPER_BEST,
                  "eggshell": "never broke, not even at 4 N"},
    }
    m["aborted_trials"] = list(ABORTED)
    if any(t.controller == "adaptive" for t in trials):
        m["adaptive"] = AT.adaptive_rows(trials, objs)
        m["adaptive_trials"] = list({(p["object"], p["trial"]): p for p in POLICY_LOG}.values())
        m["adaptive_floors"] = P.floors_metrics(POLICY_LOG)
        if rows:
            m["adaptive_versus"] = AT.adaptive_versus(m["adaptive"], rows)
    if PHASES:
        m["phase_mean_s"] = {k: round(float(np.mean([p[k] for p in PHASES])), 3) for k in PHASES[0]}
        m["trial_mean_s"] = round(float(np.mean([sum(p.values()) for p in PHASES])), 3)
    settles = [t.settle_s for t in trials if t.controller == "force" and t.reached]
    m["settle_s_median"] = round(float(np.median(settles)), 3) if settles else None
    if matched or fixed:
        m["comparison"] = T.comparison(rows, best, matched, fixed)
        m["comparison_text"] = T.comparison_sentence(m["comparison"], fixed_desc, fixed_duty or [])
    return m


def report_md(m: dict, o: dict) -> str:
    rows, best = m["table"], m["best"]
    objs = o["objects"]
    if not rows:  # --policy adaptive: no fixed set-points in this run
        return "\n".join(["# Safe grasping: the adaptive policy", "", *P.adaptive_md(m),
                           "Files: `trials.csv` (one row per grasp), `results.json`, `recording.rrd`.", ""])
    L = ["# Safe grasping (paper Table I)", "",
         f"{o['trials']} grasps per object and set-point; finger 3 at the set-point, fingers 1 and 2 at half of it "
         f"each (approach, then PI with kp={o['kp']}, ki={o['ki']}); lift 30 cm and shake {o['shake_s']:.1f} s. "
         "Outcomes come from the simulated forces the hand applied (sim truth), not from the targets. "
         "Bold: per object the set-point with no drops and the least damage (tie: lower force). "
         "Brackets: 95 % Wilson interval of each percentage.", "",
         "## Force control", "", T.table_i_markdown(rows, best, objs), ""]
    L.append("Best set-point: " + ", ".join(
        f"{T.label(ob)} {T.fmt_force(b) + ' N' if b is not None else 'none (every set-point dropped it)'}"
        for ob, b in best.items()) + ".")
    if "eggshell" in objs:
        L.append("Eggshell: " + ("broke at least once." if m["eggshell_broken_any"] else
                                 "never broke, not even at the highest set-point (paper: never broke)."))
    tr = m["trends"]
    L.append("Trends (rank correlation with force): " + "; ".join(
        f"{T.label(ob)}: drops {v['drop_vs_force_rho']:+.2f}, damage {v['damage_vs_force_rho']:+.2f}"
        for ob, v in tr.items()) + " (paper: drops fall, deformation rises).")
    if m.get("not_reached"):
        L.append(f"{m['not_reached']} force-controlled grasps did not settle on target before the lift (see trials.csv).")
    L += ["", "## Paper (Table I)", "", T.paper_table_markdown(), "",
          "## Project vs paper", "", T.side_by_side_markdown(rows, objs), "",
          f"The paper's percentage lies within the project's 95 % interval in {m['paper_versus_ci95']['within']} of "
          f"{m['paper_versus_ci95']['of']} cells.", ""]
    if m["baseline_table"] or m["baseline_fixed_table"]:
        L += ["## Baseline without force control (fixed duty, open loop)", "",
              "Duty-matched: every finger held at the mean final duty the force controller ended at for that "
              "set-point (mean over objects and trials, per finger). Fixed: one duty for all objects "
              f"({m['baseline_fixed_duty_choice']}).", "",
              T.baseline_markdown(m["baseline_table"], m["baseline_fixed_table"],
                                  {float(k): v for k, v in m["mean_final_duty_pct"].items()},
                                  m["baseline_fixed_duty_pct"] or [], objs), "",
              "**Comparison:** " + m.get("comparison_text", ""), ""]
    L += P.adaptive_md(m)
    L += ["Files: `trials.csv` (one row per grasp), `safe_grasp.png` (bars per object), `results.json`, "
          "`recording.rrd`.", ""]
    return "\n".join(L)


def plot(results, m: dict, o: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objs = o["objects"]
    fig, axes = plt.subplots(1, len(objs), figsize=(4.2 * len(objs), 3.6), squeeze=False, sharey=True)
    for ax, ob in zip(axes[0], objs):
        rs = sorted([r for r in m["table"] if r["object"] == ob], key=lambda r: r["target_n"])
        x = np.arange(len(rs))
        dmg = [r["broken_pct"] if ob == "eggshell" else r["deformed_pct"] for r in rs]
        ax.bar(x - 0.2, [r["dropped_pct"] for r in rs], 0.4, label="dropped", color="tab:blue")
        ax.bar(x + 0.2, dmg, 0.4, label=T.damage_word(ob), color="tab:red")
        b = m["best"].get(ob)
        ax.set_xticks(x, [("*" if b is not None and abs(r["target_n"] - b) < 1e-9 else "") + T.fmt_force(r["target_n"])
                          for r in rs])
        ax.set_title(T.label(ob))
        ax.set_xlabel("set-point of finger 3 (N)  (* best)")
        ax.set_ylim(0, 105)
        ax.legend(loc="upper center", fontsize=8)
    axes[0][0].set_ylabel("% of grasps")
    fig.suptitle("Safe grasping with force control")
    fig.tight_layout()
    results.plot(fig, "safe_grasp")
    plt.close(fig)


def publish(results, trials, o, fixed_duty=None, fixed_desc=""):
    m = summarize(trials, o, fixed_duty, fixed_desc)
    results.metrics.update(m)
    return m


# ------------------------------------------------------------------ the experiment


def run(sup, results, args: SafeGraspConfig) -> None:
    o = options(args, sup.cfg)
    PHASES.clear()
    ABORTED.clear()
    POLICY_LOG.clear()
    fixed_sp = o["policy"] in ("fixed", "both")
    adaptive = o["policy"] in ("adaptive", "both")
    n_force = len(o["objects"]) * len(o["forces"]) * o["trials"] if fixed_sp else 0
    n_match = len(o["objects"]) * len(o["forces"]) * o["matched_trials"] \
        if fixed_sp and o["baseline"] in ("matched", "both") else 0
    n_fixed = len(o["objects"]) * o["baseline_trials"] if fixed_sp and o["baseline"] in ("fixed", "both") else 0
    n_adapt = len(o["objects"]) * o["trials"] if adaptive else 0
    from ..framework import Progress
    from .calibration import ensure_calibrated

    results.metrics["calibration"] = ensure_calibrated(sup, results, list(FINGERS))
    prog = Progress(n_force + n_match + n_fixed + n_adapt, "safe-grasp", stop=sup.stop)
    trials: list[T.Trial] = []
    t_start = time.monotonic()
    fixed_duty, fixed_desc = None, ""
    for ob in o["objects"] if fixed_sp else []:
        for f in o["forces"]:
            for k in range(o["trials"]):
                sup.check()
                tr = one_trial(sup, ob, f, k, "force", o)
                trials.append(tr)
                prog.step(f"force {ob} {f:g} N #{k + 1}: " + _outcome_word(tr))
            publish(results, trials, o)
            write_trials(results, trials)
    duties = T.mean_duties(trials)
    if fixed_sp and o["baseline"] in ("matched", "both"):
        for ob in o["objects"]:
            for f in o["forces"]:
                if f not in duties:
                    continue
                for k in range(o["matched_trials"]):
                    sup.check()
                    tr = one_trial(sup, ob, f, k, "duty-matched", o, duties[f])
                    trials.append(tr)
                    prog.step(f"duty {'/'.join(f'{d:.0f}' for d in duties[f])} % {ob} #{k + 1}: " + _outcome_word(tr))
            publish(results, trials, o)
            write_trials(results, trials)
    if fixed_sp and o["baseline"] in ("fixed", "both") and (duties or o["baseline_duty"] is not None):
        fixed_duty, fixed_desc = T.fixed_duty_choice(duties, o["baseline_ref_n"], o["baseline_duty"])
        key = o["baseline_ref_n"] if o["baseline_duty"] is None else 0.0  # one row per object
        for ob in o["objects"]:
            for k in range(o["baseline_trials"]):
                sup.check()
                tr = one_trial(sup, ob, key, k, "duty-fixed", o, fixed_duty)
                trials.append(tr)
                prog.step(f"fixed duty {ob} #{k + 1}: " + _outcome_word(tr))
    for ob in o["objects"] if adaptive else []:
        for k in range(o["trials"]):
            sup.check()
            tr = one_trial(sup, ob, float("nan"), k, "adaptive", o)
            trials.append(tr)
            prog.step(f"adaptive {ob} #{k + 1}: final {tr.target_n:.2f} N, " + _outcome_word(tr))
        publish(results, trials, o, fixed_duty, fixed_desc)
        write_trials(results, trials)
    m = publish(results, trials, o, fixed_duty, fixed_desc)
    m["wall_s"] = round(time.monotonic() - t_start, 1)
    results.metrics["wall_s"] = m["wall_s"]
    write_trials(results, trials)
    results.report(report_md(m, o))
    if m["table"]:
        plot(results, m, o)


def write_trials(results, trials) -> None:
    results.csv("trials", list(T.Trial.CSV_HEADER), [t.csv_row() for t in trials])


def _outcome_word(t: T.Trial) -> str:
    w = [x for x, v in (("dropped", t.dropped), ("deformed", t.deformed), ("broken", t.broken)) if v]
    s = ", ".join(w) if w else "held intact"
    if t.controller == "force" and not t.reached:
        s += " (target not reached)"
    return s
