#!/usr/bin/env python3
"""Scale: N simulated hands on one machine, each a full set of processes under its own hand id.

Every hand is sim-board + board-io + force-estimator + 3 finger-controllers
(softhand.launcher.Stack, hand_id=bench<i>), each with its own router on its own
loopback port as `softhand up` runs a hand (--shared-router: all on one router, which
the first stack starts). The bus mode is softhand.bus.bus_mode() (peer by default;
SOFTHAND_BUS_MODE=client for the other). Per N: CPU per process and per finger (/proc/<pid>/stat over the
measuring window), RSS and PSS per process (/proc/<pid>/statm, smaps_rollup),
end-to-end latency p50/p99 (board-io's SOFTHAND_LATENCY_LOG, as bench_latency),
frames answered later than one period, the controllers' own deadline misses and
the sim-boards' stalls (status/<service> counters, deltas over the window).

    .venv/bin/python tools/bench_scale.py --hands 1,2,4,8 --seconds 30 --label before
    .venv/bin/python tools/bench_scale.py --deployments separate,colocated --cpu-rates 60 --hands 1,2,4,8

`--deployments separate,colocated` runs every N (and every --cpu-rates rate) both ways, one after the
other in this one run: the chain as 5 processes per hand, or as one hand-core process per hand
(SOFTHAND_COLOCATE=1; docs/decisions/0025), with the ratios colocated / separate.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import bench_common as bc
from bench_latency import analyse, env_set, parse_variants
from softhand.contract import Keys, ServiceStatus


class StatusWatch:
    """Last ServiceStatus of every service of every hand (softhand/*/status/*)."""

    def __init__(self, session):
        self.last: dict[str, ServiceStatus] = {}
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber("softhand/*/status/*", self._on)

    def _on(self, sample):
        try:
            m = ServiceStatus.decode(sample.payload.to_bytes())
        except Exception:
            return
        hand = str(sample.key_expr).split("/")[1]
        with self.lock:
            self.last[f"{hand}/{m.service}"] = m

    def counters(self) -> dict[str, dict]:
        with self.lock:
            return {k: dict(v.counters) for k, v in self.last.items()}


def delta(c0: dict, c1: dict, suffix: str, name: str) -> int:
    tot = 0
    for k, v in c1.items():
        if (k.endswith(suffix) or suffix in k) and name in v:
            tot += int(v[name]) - int(c0.get(k, {}).get(name, 0))
    return tot


def run(n_hands: int, rate: int, seconds: float, warmup_s: float, zenoh_config: str | None, tmp: Path,
        router_per_hand: bool = False) -> dict:
    from softhand.bus import open_session
    from softhand.launcher import Stack

    endpoint = bc.new_endpoint()
    stacks, logs, start_s, router_s = [], [], [], []
    out = open(tmp / f"scale-{n_hands}.log", "w")
    t_start = time.monotonic()
    try:
        for h in range(n_hands):
            hand_id = f"bench{h}"
            base = str(tmp / f"lat-n{n_hands}-h{h}")
            logs.append(base)
            env = {"SOFTHAND_LATENCY_LOG": base, "SOFTHAND_RUNTIME_DIR": str(tmp / "run")}
            ep = bc.new_endpoint() if router_per_hand else endpoint
            st = Stack(ep, hand_id=hand_id, sim=True, restart=False, out=out, router=(h == 0 or router_per_hand),
                       calibration_dir=str(tmp / "cal"), env=env, zenoh_config=zenoh_config,
                       extra_args=["--sensor-hz", str(rate), "--control-hz", str(rate)])
            stacks.append(st)
            t_hand = time.monotonic()
            st.start(timeout_s=60)
            start_s.append(round(time.monotonic() - t_hand, 2))
            router_s.append(None if st.router_listen_s is None else round(st.router_listen_s, 2))
        startup_s = time.monotonic() - t_start
        sessions = [open_session(st.endpoint, "client", wait_s=10) for st in (stacks if router_per_hand else stacks[:1])]
        watches = [StatusWatch(x) for x in sessions]
        for h in range(n_hands):
            bc.command_fingers(sessions[h if router_per_hand else 0], Keys(f"bench{h}"))
        time.sleep(warmup_s)
        pids = {}
        for h, st in enumerate(stacks):
            for name, pid in bc.stack_pids(st).items():
                pids[name if name == "router" and not router_per_hand else f"bench{h}/{name}"] = pid
        cnt0 = {k: v for w in watches for k, v in w.counters().items()}
        c0 = bc.cpu_snapshot(pids)
        t_begin_ns = time.time_ns()
        t0 = time.monotonic()
        load = []
        end = t0 + seconds
        while time.monotonic() < end:
            time.sleep(min(5.0, max(0.0, end - time.monotonic())))
            load.append(bc.loadavg()[0])
        c1 = bc.cpu_snapshot(pids)
        wall = time.monotonic() - t0
        time.sleep(1.2)  # one more status round
        cnt1 = {k: v for w in watches for k, v in w.counters().items()}
        rss = {k: bc.proc_rss_mb(p) for k, p in pids.items()}
        pss = {k: bc.proc_pss_mb(p) for k, p in pids.items()}
        for w, x in zip(watches, sessions):
            w.sub.undeclare()
            x.close()
    finally:
        for st in reversed(stacks):
            st.stop()
        out.close()
    cpu = {k: 100 * (c1[k] - c0[k]) / wall for k in c1 if k in c0}
    lat = [analyse(b, t_begin_ns, int(seconds * rate), rate) for b in logs]
    by_kind = {}
    for k, v in cpu.items():
        kind = k.split("/", 1)[-1]
        kind = "finger-controller" if kind.startswith("finger-controller") else kind
        by_kind.setdefault(kind, []).append(v)
    total_cpu = sum(cpu.values())
    fingers = 3 * n_hands
    sim_cpu = sum(by_kind.get("sim-board", []))
    res = {
        "hands": n_hands, "routers": n_hands if router_per_hand else 1, "processes": len(pids), "rate_hz": rate, "seconds": round(wall, 1),
        "startup_s": round(startup_s, 1),
        "start_s_by_hand": start_s,  # each hand's Stack.start: its router listening, then every token alive
        "router_listen_s_by_hand": router_s,
        "cpu_total_pct": round(total_cpu, 1), "cpu_per_finger_pct": round(total_cpu / fingers, 2),
        "cpu_by_kind_avg_pct": {k: round(sum(v) / len(v), 2) for k, v in by_kind.items()},
        # one hand's services (board-io, estimator, 3 controllers, its router), sim-board apart
        "cpu_hand_services_pct": round((total_cpu - sim_cpu) / n_hands, 2),
        "cpu_sim_board_pct": round(sim_cpu / n_hands, 2),
        "rss_total_mb": round(sum(rss.values()), 1), "rss_per_process_avg_mb": round(sum(rss.values()) / len(rss), 1),
        "pss_total_mb": round(sum(x for x in pss.values() if x), 1),
        "rss_by_kind_mb": {k: round(sum(rss[p] for p in rss if p.split("/", 1)[-1].startswith(k)) /
                                    max(1, sum(1 for p in rss if p.split("/", 1)[-1].startswith(k))), 1)
                           for k in ("router", "sim-board", "board-io", "force-estimator", "finger-controller", "hand-core")},
        "latency_p50_us_by_hand": [x["e2e"].get("p50_us") for x in lat],
        "latency_p99_us_by_hand": [x["e2e"].get("p99_us") for x in lat],
        "latency_p50_us_worst": max((x["e2e"].get("p50_us", 0) for x in lat), default=None),
        "latency_p99_us_worst": max((x["e2e"].get("p99_us", 0) for x in lat), default=None),
        "frames": sum(x["frames"] for x in lat), "unanswered": sum(x["unanswered"] for x in lat),
        "e2e_later_than_period": sum(x["later_than_period"] for x in lat),
        "ctl_deadline_misses": delta(cnt0, cnt1, "finger-controller", "deadline_misses"),
        "sim_stalls": delta(cnt0, cnt1, "sim-board", "stalls"),
        "sim_sensor_skips": delta(cnt0, cnt1, "sim-board", "sensor_skips"),
        "board_seq_gaps": delta(cnt0, cnt1, "board-io", "seq_gaps"),
        "board_stale_vents": delta(cnt0, cnt1, "board-io", "stale_vents"),
        "loadavg_during": load, "loadavg_end": bc.loadavg(),
    }
    return res


#: how a hand's chain is placed (docs/decisions/0025): the environment each deployment runs under
DEPLOYMENTS = {"separate": {"SOFTHAND_COLOCATE": "0"},
               "colocated": {"SOFTHAND_COLOCATE": "1", "SOFTHAND_COLOCATE_HOP": "direct"},
               "colocated-session": {"SOFTHAND_COLOCATE": "1", "SOFTHAND_COLOCATE_HOP": "session"}}


def _ratios(rows: list[dict], key: str, deps: list[str]) -> None:
    """Each row's CPU, p50 and p99 against the first deployment's row of the same `key` (same run)."""
    first = {r[key]: r for r in rows if r.get("deployment") == deps[0] and "start_error" not in r}
    for r in rows:
        f = first.get(r.get(key))
        if f is None or f is r or "start_error" in r:
            continue
        parts = [r[k] / f[k] if f.get(k) and r.get(k) is not None else None
                 for k in ("cpu_hand_services_pct", "latency_p50_us_worst", "latency_p99_us_worst")]
        r["vs_first"] = " / ".join("-" if x is None else f"{x:.2f}x" for x in parts)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hands", default="1,2,4,8")
    ap.add_argument("--rate", type=int, default=60)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--warmup-s", type=float, default=3.0)
    ap.add_argument("--zenoh-config", default=None)
    ap.add_argument("--router-per-hand", dest="router_per_hand", action="store_true", default=True,
                    help="one router per hand, own port (the default: what `softhand up` does for each hand)")
    ap.add_argument("--shared-router", dest="router_per_hand", action="store_false",
                    help="every hand on one router (in peer mode gossip then links every peer of every hand)")
    ap.add_argument("--cpu-rates", default=None, metavar="HZ,HZ",
                    help="first, one hand at each of these rates (e.g. 60,250,1000): CPU per hand by rate")
    ap.add_argument("--until-miss", action="store_true",
                    help="stop the --hands series at the first N with a deadline miss, late or unanswered frame")
    ap.add_argument("--label", default="run")
    ap.add_argument("--json", default=None)
    ap.add_argument("--deployments", default="separate",
                    help=f"comma list of {', '.join(DEPLOYMENTS)}: each N (and rate) run every way, side by side")
    ap.add_argument("--variants", default=None,
                    help="instead of --deployments: 'NAME:ENV=V ...;NAME2:...' (bench_latency's form), e.g. a tree "
                         "before a change: 'before:SOFTHAND_COLOCATE=1 PYTHONPATH=/tmp/before/pp;after:SOFTHAND_COLOCATE=1'")
    a = ap.parse_args()
    if a.variants:
        DEPLOYMENTS.update(parse_variants(a.variants))
        deps = [n for n, _ in parse_variants(a.variants)]
    else:
        deps = [x.strip() for x in a.deployments.split(",") if x.strip()]
    bad = [x for x in deps if x not in DEPLOYMENTS]
    if bad:
        raise SystemExit(f"--deployments: unknown {bad}; known: {', '.join(DEPLOYMENTS)}")
    res = {**bc.header(), "label": a.label, "runs": [], "cpu_by_rate": []}
    with tempfile.TemporaryDirectory(prefix="softhand-scale-") as td:
        for hz, dep in [(int(x), d) for x in a.cpu_rates.split(",") for d in deps] if a.cpu_rates else []:
            d = Path(td) / f"rate{hz}-{dep}"
            d.mkdir()
            with env_set(DEPLOYMENTS[dep]):
                r = run(1, hz, a.seconds, a.warmup_s, a.zenoh_config, d, a.router_per_hand)
            r["deployment"] = dep
            res["cpu_by_rate"].append(r)
            print(f"1 hand at {hz} Hz, {dep}: services {r['cpu_hand_services_pct']}% of one core, sim-board "
                  f"{r['cpu_sim_board_pct']}%, by kind {r['cpu_by_kind_avg_pct']}, late {r['e2e_later_than_period']}"
                  f"/{r['frames'] * 3}, ctl misses {r['ctl_deadline_misses']}, load {r['loadavg_during']}", flush=True)
        if res["cpu_by_rate"]:
            print()
            _ratios(res["cpu_by_rate"], "rate_hz", deps)
            print(bc.table(res["cpu_by_rate"], [
                ("rate_hz", "Hz"), ("deployment", "deployment"), ("vs_first", f"CPU / p50 / p99 vs {deps[0]}"),
                ("cpu_hand_services_pct", "hand services CPU % (sim-board apart)"),
                ("cpu_sim_board_pct", "sim-board CPU %"), ("latency_p50_us_worst", "p50 µs"),
                ("latency_p99_us_worst", "p99 µs"), ("e2e_later_than_period", "frames > 1 period"),
                ("unanswered", "unanswered"), ("ctl_deadline_misses", "ctl misses"), ("loadavg_end", "load avg")]))
        carried, failed = dict.fromkeys(deps, 0), dict.fromkeys(deps, False)
        for n, dep in [(int(x), d) for x in a.hands.split(",") for d in deps] if a.hands else []:
            if failed[dep] and a.until_miss:
                continue
            d = Path(td) / f"n{n}-{dep}"
            d.mkdir()
            with env_set(DEPLOYMENTS[dep]):
                try:
                    r = run(n, a.rate, a.seconds, a.warmup_s, a.zenoh_config, d, a.router_per_hand)
                except RuntimeError as e:  # a stack that does not start is a result too (8 hands, separate)
                    r = {"hands": n, "start_error": str(e)[:300], "loadavg_end": bc.loadavg(), "frames": 0}
            r["deployment"] = dep
            r["no_miss"] = "start_error" not in r and not (
                r["ctl_deadline_misses"] or r["e2e_later_than_period"] or r["unanswered"])
            failed[dep] = failed[dep] or not r["no_miss"]
            if not failed[dep]:  # the largest N below the first that missed
                carried[dep] = n
            res["runs"].append(r)
            if "start_error" in r:
                print(f"{n} hands, {dep}: did not start: {r['start_error']}", flush=True)
                continue
            print(f"{n} hands, {dep}: {r['processes']} procs, CPU {r['cpu_total_pct']}% ({r['cpu_per_finger_pct']}%/finger), "
                  f"RSS {r['rss_total_mb']} MB (PSS {r['pss_total_mb']}), p50 worst {r['latency_p50_us_worst']} us, "
                  f"p99 worst {r['latency_p99_us_worst']} us, late {r['e2e_later_than_period']}/{r['frames'] * 3}, "
                  f"unanswered {r['unanswered']}, ctl misses {r['ctl_deadline_misses']}, load {r['loadavg_end']}; "
                  f"start s per hand {r['start_s_by_hand']} (router listening {r['router_listen_s_by_hand']})",
                  flush=True)
    res["hands_carried_no_miss"] = carried
    _ratios(res["runs"], "hands", deps)
    cols = [("hands", "hands"), ("deployment", "deployment"), ("vs_first", f"CPU / p50 / p99 vs {deps[0]}"),
            ("processes", "procs"), ("cpu_total_pct", "CPU total %"),
            ("cpu_per_finger_pct", "CPU/finger %"), ("rss_total_mb", "RSS MB"), ("pss_total_mb", "PSS MB"),
            ("latency_p50_us_worst", "p50 µs (worst hand)"), ("latency_p99_us_worst", "p99 µs (worst hand)"),
            ("e2e_later_than_period", "frames > 1 period"), ("unanswered", "unanswered"),
            ("ctl_deadline_misses", "ctl misses"), ("sim_stalls", "sim stalls")]
    if res["runs"]:
        print()
        print(bc.table(res["runs"], cols + [("no_miss", "no miss"), ("loadavg_end", "load avg")]))
        for dep in deps:
            print(f"\n{dep}: hands carried at {a.rate} Hz with no deadline miss, late or unanswered frame: "
                  f"{carried[dep]} (of {', '.join(str(r['hands']) for r in res['runs'] if r['deployment'] == dep)} tried)")
    path = a.json or bc.RESULTS / f"scale-{a.label}.json"
    bc.write_json(path, res)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
