#!/usr/bin/env python3
"""End-to-end latency, sensor frame -> valve duty on the serial port, and where the time goes.

For every sensor frame: from board-io receiving it (`t_ns`) to board-io writing to the
serial port the duty computed from it, through force-estimator and the three
finger-controllers over Zenoh, with sim-board as the board (real processes,
softhand.launcher.Stack). board-io and force-estimator dump raw per-frame timestamps
when SOFTHAND_LATENCY_LOG is set (softhand.bus.LatencyLog); this tool joins them by
(seq, finger):

    t_ns        board-io has the frame (after the serial read + COBS/CRC decode)
    t_put       board-io: SensorFrame encoded and put on the bus
    t_recv      force-estimator callback entered
    t_decoded   SensorFrame decoded + validated
    t_computed  estimator core done (3 FingerStates)
    t_pub_i     FingerState i encoded and put
    t_pub_ns    finger-controller i: FingerDuty.t_pub_ns (decode + PI law done)
    t_recv_d    board-io duty callback entered
    t_write     board-io wrote the DUTY frame to the serial port

In the same run: a baseline with the same code in one process without the bus
(serial frame decode -> Estimator.step -> FingerLogic.step -> DUTY frame encode),
plain and with every msgpack encode/decode the bus path does, so the bus overhead
shows as a ratio.

    .venv/bin/python tools/bench_latency.py --rates 60,500 --frames 10000 --label before
    .venv/bin/python tools/bench_latency.py --rates 60 --frames 2000 --zenoh-config deploy/zenoh/peer.json5
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import bench_common as bc
from softhand import protocol as P
from softhand.bus import read_latency_log
from softhand.config import load_hand
from softhand.contract import FINGERS, FingerCmd, FingerDuty, FingerState, Keys, SensorFrame

STAGES = [
    ("bio_publish", "board-io: encode + put SensorFrame"),
    ("hop_sensors", "bus hop board-io -> estimator (transport + wake-up)"),
    ("est_decode", "estimator: decode + validate SensorFrame"),
    ("est_compute", "estimator: core (3 fingers)"),
    ("est_publish", "estimator: encode + put states up to finger i"),
    ("hop_state_ctl", "bus hop estimator -> controller + controller decode + PI"),
    ("hop_duty", "controller encode + put duty, bus hop -> board-io, wake-up"),
    ("bio_write", "board-io: decode duty + clamp + serial write"),
]


# ------------------------------------------------------------------ bus run
def run_stack(rate: int, frames: int, warmup_s: float, zenoh_config: str | None, tmp: Path,
              mode: str, extra_env: dict | None = None, profile: Path | None = None) -> dict:
    from softhand.bus import open_session
    from softhand.launcher import Stack

    endpoint, hand_id = bc.new_endpoint(), bc.new_hand_id("lat")
    log_base = str(tmp / f"lat-{rate}")
    env = {"SOFTHAND_LATENCY_LOG": log_base, "SOFTHAND_RUNTIME_DIR": str(tmp / "run"), **(extra_env or {})}
    out = open(tmp / f"stack-{rate}.log", "w")
    st = Stack(endpoint, hand_id=hand_id, sim=True, restart=False, out=out, calibration_dir=str(tmp / "cal"),
               extra_args=["--sensor-hz", str(rate), "--control-hz", str(rate)], env=env,
               zenoh_config=zenoh_config)
    seconds = frames / rate + warmup_s
    load = []
    try:
        st.start(timeout_s=30)
        s = open_session(endpoint, "client", wait_s=10)
        keys = Keys(hand_id)
        time.sleep(0.5)
        bc.command_fingers(s, keys, mode)
        pids = bc.stack_pids(st)
        sim_cpus = bc.pin_sim_board(pids)
        t_begin_ns = time.time_ns()
        c0 = bc.cpu_snapshot(pids)
        th0 = {n: bc.thread_cpu_snapshot(p) for n, p in pids.items()}
        t0 = time.monotonic()
        end = t0 + seconds + 0.5
        profilers = start_profilers(pids, profile or tmp / f"perf-{rate}", rate, seconds - 1.0, spy=bool(profile))
        while time.monotonic() < end:
            time.sleep(min(5.0, max(0.0, end - time.monotonic())))
            load.append(bc.loadavg()[0])
        c1 = bc.cpu_snapshot(pids)
        th1 = {n: bc.thread_cpu_snapshot(p) for n, p in pids.items()}
        t_end_ns = time.time_ns()  # frames after this meet the shutdown (controllers stop first): not counted
        prof = finish_profilers(profilers, rate * max(1, int(seconds - 1.0)))
        wall = time.monotonic() - t0
        rss = {n: round(bc.proc_rss_mb(p), 1) for n, p in pids.items() if _alive(p)}
        s.close()
    finally:
        st.stop()
        out.close()
    cpu = {n: round(100 * (c1[n] - c0[n]) / wall, 2) for n in c1 if n in c0}
    res = analyse(log_base, t_begin_ns + int(warmup_s * 1e9), frames, rate, t_end_ns)
    threads = {n: {t: round(100 * (v - th0[n].get(t, 0.0)) / wall, 2) for t, v in th1[n].items()
                   if v - th0[n].get(t, 0.0) > 0} for n in th1 if n in th0}
    res.update(rate_hz=rate, sim_board_cpus=sim_cpus, cpu_pct=cpu, cpu_threads_pct=threads, rss_mb=rss, loadavg_during=load, zenoh_config=zenoh_config or "default",
               wall_s=round(wall, 1))
    res["profile"] = prof
    res["ctx_switches_per_frame"] = {n: v["ctx_switches_per_frame"] for n, v in prof.items()
                                     if "ctx_switches_per_frame" in v}
    return res


PROFILED = ("board-io", "force-estimator", "finger-controller-1", "hand-core", "sim-board", "router")


def start_profilers(pids: dict[str, int], out: Path, rate: int, seconds: float, spy: bool) -> list:
    """`perf stat` (CPU time, context switches, migrations) on each hot-path process for `seconds` of the
    measuring window, and with `spy` py-spy too (every thread, native frames, collapsed stacks). py-spy
    stops the process at every sample (native frames need it): its runs' latency and perf figures are
    not the service's own, only its profile is."""
    import shutil
    import subprocess

    out.mkdir(parents=True, exist_ok=True)
    exe = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    procs = []
    d = str(max(1, int(seconds)))
    for name in PROFILED if spy else tuple(pids):
        pid = pids.get(name)
        if pid is None:
            continue
        if shutil.which("perf"):
            st = out / f"{name}-{rate}hz.perf"
            cmd = ["perf", "stat", "-x", ",", "-e", "task-clock,context-switches,cpu-migrations", "-p", str(pid),
                   "-o", str(st), "--", "sleep", d]
            procs.append((name, "perf", st, subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                                                              stderr=subprocess.DEVNULL)))
        if not spy:
            continue
        raw = out / f"{name}-{rate}hz.txt"
        cmd = [exe, "record", "--pid", str(pid), "--duration", d, "--rate", "200", "--format", "raw", "--native",
               "--threads", "--output", str(raw)]  # --native cannot be --nonblocking
        procs.append((name, "py-spy", raw, subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                                            text=True)))
    return procs


def finish_profilers(procs: list, frames: int) -> dict:
    """Per process: perf's counters (and context switches per sensor frame), where py-spy's stacks are."""
    out: dict[str, dict] = {}
    for name, kind, path, p in procs:
        try:
            _, err = p.communicate(timeout=60)
        except Exception:
            p.kill()
            err = "timeout"
        o = out.setdefault(name, {})
        if kind == "perf":
            o["perf"] = read_perf_stat(path)
            if "context-switches" in o["perf"]:
                o["ctx_switches_per_frame"] = round(o["perf"]["context-switches"] / max(1, frames), 2)
        else:
            o["py_spy"] = str(path) if path.exists() else "failed: " + str(err or "")[-300:]
    return out


def read_perf_stat(path: Path) -> dict:
    """`perf stat -x ,` output -> {event: value}."""
    res = {}
    try:
        for line in path.read_text().splitlines():
            parts = line.split(",")
            if len(parts) > 2 and parts[0].replace(".", "", 1).isdigit():
                res[parts[2]] = float(parts[0])
    except OSError:
        pass
    return res


def _alive(pid):
    try:
        os.kill(pid, 0)
        return True
    except OSError:
        return False


def analyse(log_base: str, t_from_ns: int, frames: int, rate: int, t_until_ns: int | None = None) -> dict:
    """Join the logs. Frames board-io had from t_from_ns to t_until_ns, at most `frames` of them: a frame
    after the end of the measurement meets the stack's shutdown (the controllers stop first, so board-io's
    last frames get no duty) and would count as unanswered when a slow sim left fewer than `frames`."""
    _, duty_rows = read_latency_log(log_base)
    _, sens_rows = read_latency_log(log_base + ".sensors")
    _, est_rows = read_latency_log(log_base + ".estimator")
    sens = {r[0]: r for r in sens_rows}
    est = {r[0]: r for r in est_rows}
    first: dict[tuple[int, int], tuple] = {}
    for r in duty_rows:  # seq, t_ns, t_write, finger, t_pub_ns, t_recv
        if r[1] < t_from_ns or r[0] == 0:
            continue
        k = (r[0], r[3])
        if k not in first:
            first[k] = r
    until = t_until_ns if t_until_ns is not None else 2**63
    frames_seen = sorted(s for s, r in sens.items() if t_from_ns <= r[1] < until)[:frames]
    e2e, per_finger = [], {i: [] for i in FINGERS}
    stages = {k: [] for k, _ in STAGES}
    answered = 0
    missing = 0
    late = 0
    period_ns = 1e9 / rate
    for seq in frames_seen:
        for i in FINGERS:
            r = first.get((seq, i))
            if r is None:
                missing += 1
                continue
            answered += 1
            lat = r[2] - r[1]
            e2e.append(lat)
            per_finger[i].append(lat)
            if lat > period_ns:
                late += 1
            s, e = sens.get(seq), est.get(seq)
            if s is None or e is None:
                continue
            # est: seq, t_ns, t_recv, t_decoded, t_computed, t_pub1..3
            t_pub_i = e[4 + i]
            stages["bio_publish"].append(s[2] - s[1])
            stages["hop_sensors"].append(e[2] - s[2])
            stages["est_decode"].append(e[3] - e[2])
            stages["est_compute"].append(e[4] - e[3])
            stages["est_publish"].append(t_pub_i - e[4])
            if r[4]:
                stages["hop_state_ctl"].append(r[4] - t_pub_i)
                stages["hop_duty"].append(r[5] - r[4])
            stages["bio_write"].append(r[2] - r[5])
    return {"_e2e_us": [v / 1e3 for v in e2e], "frames": len(frames_seen), "answered": answered, "unanswered": missing,
            "later_than_period": late, "e2e": bc.summary_us(e2e),
            "per_finger": {i: bc.summary_us(v) for i, v in per_finger.items()},
            "stages": {k: bc.summary_us(v) for k, v in stages.items()}}


# ------------------------------------------------------------------ in-process baseline
def baselines(rate: int, frames: int) -> dict:
    """The in-process baselines of one rate: paced at 2 ms (the chain warm) and, below 500 Hz, at the rate itself
    (the same idle between frames as the bus path), each plain and with the bus path's msgpack + validation."""
    out = {"baseline_plain": baseline(rate, min(frames, 10000), serialise=False),
           "baseline_msgpack": baseline(rate, min(frames, 10000), serialise=True)}
    if 1.0 / rate > 0.002 + 1e-9:
        n = min(frames, max(600, 20 * rate))  # ~20 s of frames at the rate
        out["baseline_paced_plain"] = baseline(rate, n, serialise=False, pace_s=1.0 / rate)
        out["baseline_paced_msgpack"] = baseline(rate, n, serialise=True, pace_s=1.0 / rate)
    return out


def baseline(rate: int, frames: int, serialise: bool, pace_s: float | None = None) -> dict:
    """The same code as the bus path, called in one process, paced at min(1/rate, 2 ms) by default.

    `pace_s=1/rate` paces it as the board does: on this VM a chain that idles 16.7 ms between frames runs
    cache-cold and 3-4x slower than one that idles 2 ms (docs/performance.md, issue 18 fourth pass), so only
    the baseline at the bus path's own pace says what the bus costs at 60 Hz."""
    from softhand.control import FingerLogic
    from softhand.estimator import Estimator
    from softhand_services.board_io.main import encode_sensor_frame

    cfg = load_hand()
    cfg.rates.sensor_hz = rate
    est = Estimator(cfg)
    logic = {i: FingerLogic(cfg.limits, cfg.control, cfg.gains(), 1.0 / rate, "bumpless") for i in FINGERS}
    now = time.monotonic()
    for i in FINGERS:
        logic[i].command(FingerCmd(mode="force", target_n=1.0, source="bench"), now)
    dec = P.FrameDecoder(3)
    duties = [0.0, 0.0, 0.0]
    lat = []
    pace = min(1.0 / rate, 0.002) if pace_s is None else pace_s
    tx = 0
    for k in range(frames + 200):
        # a plausible, varying frame as the sim-board sends it
        a = 300 + (k * 7) % 200
        raw = P.encode_frame(P.Sensors(k * 1_000_000 // rate, (a, a + 5, a + 9), (900 - a // 4, 880, 870),
                                       (200 + k % 50, 210, 220)), k & 0xFFFF)
        time.sleep(pace)
        t0 = time.perf_counter_ns()
        (seq16, m), = dec.feed(raw)
        t_ns = time.time_ns()
        if serialise:
            kpa = [float(x) / 10 for x in m.pressure_adc]
            frame = SensorFrame.decode(encode_sensor_frame(k, t_ns, m.board_us, m.flex_adc, m.fsr_adc,
                                                           m.pressure_adc, kpa))
        else:
            frame = SensorFrame(k, t_ns, m.board_us, list(m.flex_adc), list(m.fsr_adc), list(m.pressure_adc),
                                [0.0, 0.0, 0.0])
        states = est.step(frame)
        t_now = time.monotonic()
        row = []
        for st in states:
            if serialise:
                st = FingerState.decode(st.encode())
            out = logic[st.finger].step(t_now, st)
            d = FingerDuty(st.finger, out.seq, out.t_ns, out.duty_pct, out.mode, time.time_ns())
            if serialise:
                d = FingerDuty.decode(d.encode())
            duties[st.finger - 1] = min(d.duty_pct, cfg.limits.max_duty_pct)
            P.encode_frame(P.Duty(tuple(P.duty_pct_to_wire(x) for x in duties)), tx)
            tx += 1
            row.append(time.perf_counter_ns() - t0)
        if k >= 200:
            lat.extend(row)
    return bc.summary_us(lat)


# ------------------------------------------------------------------ router restart (peer mode)
def router_kill_test(tmp: Path, rate: int = 60) -> dict:
    """Peer mode: does control data keep flowing when the router dies, and after it is back?

    An observer (itself a peer) counts duties per finger and board-io's stale vents per
    phase: normal; router SIGKILLed; router restarted by the launcher; then
    finger-controller-1 SIGKILLed and restarted (a new peer must find the others
    through the new router)."""
    import signal
    import threading

    from softhand.bus import open_session
    from softhand.contract import BoardStatus
    from softhand.launcher import Stack

    os.environ["SOFTHAND_BUS_MODE"] = "peer"
    endpoint, hand_id = bc.new_endpoint(), bc.new_hand_id("rk")
    out = open(tmp / "router-kill.log", "w")
    st = Stack(endpoint, hand_id=hand_id, sim=True, restart=True, out=out, calibration_dir=str(tmp / "cal"),
               extra_args=["--sensor-hz", str(rate), "--control-hz", str(rate)],
               env={"SOFTHAND_RUNTIME_DIR": str(tmp / "run"), "SOFTHAND_BUS_MODE": "peer"})
    counts = {i: 0 for i in FINGERS}
    status = {}
    lock = threading.Lock()
    phases = []
    try:
        st.start(timeout_s=30)
        obs = open_session(endpoint, "peer", wait_s=10)
        keys = Keys(hand_id)

        def on_duty(sample):
            m = FingerDuty.decode(sample.payload.to_bytes())
            if m.seq:
                with lock:
                    counts[m.finger] += 1

        def on_status(sample):
            status["last"] = BoardStatus.decode(sample.payload.to_bytes())

        subs = [obs.declare_subscriber(f"{keys.prefix}/finger/*/duty", on_duty),
                obs.declare_subscriber(keys.board_status, on_status)]
        time.sleep(1.0)
        bc.command_fingers(obs, keys)

        def phase(name, seconds):
            with lock:
                c0 = dict(counts)
            v0 = status["last"].stale_vents if "last" in status else 0
            time.sleep(seconds)
            with lock:
                c1 = dict(counts)
            v1 = status["last"].stale_vents if "last" in status else 0
            phases.append({"phase": name, "seconds": seconds,
                           "duty_hz_per_finger": {i: round((c1[i] - c0[i]) / seconds, 1) for i in FINGERS},
                           "stale_vents": v1 - v0})

        phase("normal", 3)
        os.killpg(st.child("router").proc.pid, signal.SIGKILL)
        phase("router killed (launcher restarts it after ~0.1 s)", 0.1)
        phase("router restarting", 3)
        phase("router back", 3)
        os.killpg(st.child("finger-controller-1").proc.pid, signal.SIGKILL)
        time.sleep(0.5)
        phase("controller-1 killed and restarted (a new peer)", 4)
        phase("after", 3)
        for x in subs:
            x.undeclare()
        obs.close()
    finally:
        st.stop()
        out.close()
        os.environ.pop("SOFTHAND_BUS_MODE", None)
    events = [(round(t, 2), c, w) for t, c, w in st.events]
    return {"rate_hz": rate, "phases": phases, "launcher_events": events}


# ------------------------------------------------------------------ main
def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rates", default="60,500")
    ap.add_argument("--frames", type=int, default=10000, help="sensor frames measured per rate")
    ap.add_argument("--warmup-s", type=float, default=2.0)
    ap.add_argument("--mode", default="force", help="controller mode during the run (force, approach, idle)")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh config of every service (default deploy/zenoh)")
    ap.add_argument("--label", default="run")
    ap.add_argument("--json", default=None, help="default var/bench/latency-<label>.json")
    ap.add_argument("--no-bus", action="store_true", help="only the in-process baseline")
    ap.add_argument("--security", default="on",
                    help="on (mTLS + access control, the default bus), off (--insecure plain TCP), or on,off: "
                         "both, alternating --repeat times per rate in this one run, with their ratio")
    ap.add_argument("--repeat", type=int, default=1,
                    help="with --security on,off or --variants: alternations per rate")
    ap.add_argument("--variants", default=None,
                    help="settings compared side by side in this one run, alternating --repeat times per rate: "
                         "'NAME:ENV=V ENV2=V2;NAME2:...' (e.g. 'base:;fifo:SOFTHAND_RT_PRIORITY=10;"
                         "client:SOFTHAND_BUS_MODE=client'), each with the in-process baseline's ratio")
    ap.add_argument("--colocate", action="store_true",
                    help="compare the deployments side by side: separate processes, hand-core with the direct "
                         "in-process hop, hand-core with Zenoh's same-session hop (--variants "
                         f"'{COLOCATE_VARIANTS}'), each beside the in-process baseline; ratios against the first")
    ap.add_argument("--profile", default=None, metavar="DIR",
                    help="py-spy (collapsed stacks, native frames) and perf stat of each service during the "
                         "window, into DIR (tools/profile_summary.py DIR prints where the time goes)")
    ap.add_argument("--router-kill-test", action="store_true",
                    help="peer mode: kill and restart the router (and a controller) mid-run; count duties")
    a = ap.parse_args()
    if a.router_kill_test:
        with tempfile.TemporaryDirectory(prefix="softhand-rk-") as td:
            r = router_kill_test(Path(td))
        for ph in r["phases"]:
            print(f"{ph['phase']:55s} duty Hz per finger {ph['duty_hz_per_finger']}, stale vents {ph['stale_vents']}")
        for e in r["launcher_events"]:
            print("  launcher:", e[1], e[2])
        bc.write_json(a.json or bc.RESULTS / "router-kill.json", {**bc.header(), **r})
        return 0
    res = {**bc.header(), "label": a.label, "runs": []}
    with tempfile.TemporaryDirectory(prefix="softhand-lat-") as td:
        tmp = Path(td)
        sec = [x.strip() for x in a.security.split(",")]
        variants = parse_variants(a.variants or COLOCATE_VARIANTS) if a.variants or a.colocate else None
        for rate in [int(x) for x in a.rates.split(",")]:
            if variants and not a.no_bus:
                res["runs"].append(compare_variants(rate, a, tmp, variants))
                continue
            if len(sec) > 1 and not a.no_bus:
                res["runs"].append(security_compare(rate, a, tmp, sec))
                continue
            r = {"rate_hz": rate}
            if not a.no_bus:
                with security_mode(sec[0]):
                    r = run_stack(rate, a.frames, a.warmup_s, a.zenoh_config, tmp, a.mode,
                                  profile=Path(a.profile) if a.profile else None)
                r["security"] = sec[0]
                r.pop("_e2e_us", None)
            r.update(baselines(rate, a.frames))
            r["loadavg_end"] = bc.loadavg()
            if not a.no_bus and r["e2e"].get("n"):
                r["ratio_p50_vs_plain"] = round(r["e2e"]["p50_us"] / r["baseline_plain"]["p50_us"], 1)
                r["ratio_p50_vs_msgpack"] = round(r["e2e"]["p50_us"] / r["baseline_msgpack"]["p50_us"], 1)
                if "baseline_paced_msgpack" in r:
                    r["ratio_p50_vs_paced_msgpack"] = round(r["e2e"]["p50_us"] / r["baseline_paced_msgpack"]["p50_us"], 2)
            res["runs"].append(r)
            report(r)
    path = a.json or bc.RESULTS / f"latency-{a.label}.json"
    bc.write_json(path, res)
    print(f"\nwrote {path}")
    return 0


class security_mode:
    """`on`: the default secure bus; `off`: SOFTHAND_INSECURE=1 (this process and the stack's children)."""

    def __init__(self, which: str):
        if which not in ("on", "off"):
            raise SystemExit(f"--security: {which!r} is not on or off")
        self.which = which

    def __enter__(self):
        from softhand.security import INSECURE_ENV

        self.old = os.environ.pop(INSECURE_ENV, None)
        if self.which == "off":
            os.environ[INSECURE_ENV] = "1"

    def __exit__(self, *exc):
        from softhand.security import INSECURE_ENV

        os.environ.pop(INSECURE_ENV, None)
        if self.old is not None:
            os.environ[INSECURE_ENV] = self.old


def security_compare(rate: int, a, tmp: Path, modes: list[str]) -> dict:
    """The same chain with security on and off, alternating (on, off, on, off...), pooled per mode."""
    import numpy as np

    pooled: dict[str, list] = {m: [] for m in modes}
    loads, runs = [], []
    for rep in range(a.repeat):
        for m in modes:
            d = tmp / f"{m}{rep}"
            d.mkdir()
            with security_mode(m):
                r = run_stack(rate, a.frames, a.warmup_s, a.zenoh_config, d, a.mode)
            loads.append(bc.loadavg()[0])
            pooled[m] += r.pop("_e2e_us", [])
            runs.append({"security": m, "rep": rep, "e2e": r["e2e"], "cpu_pct": r["cpu_pct"],
                         "loadavg_during": r.get("loadavg_during"), "unanswered": r["unanswered"]})
            print(f"  {rate} Hz security {m} rep {rep}: p50 {r['e2e'].get('p50_us')} µs, p99 {r['e2e'].get('p99_us')} µs, "
                  f"load {r.get('loadavg_during')}", flush=True)
    out = {"rate_hz": rate, "runs": runs, "loadavg": loads, "pooled": {}}
    for m, xs in pooled.items():
        x = np.asarray(xs, float)
        out["pooled"][m] = {"n": int(x.size), **{f"p{q}_us": round(float(np.percentile(x, q)), 1)
                                                  for q in (50, 90, 99)}} if x.size else {"n": 0}
    if all(out["pooled"][m].get("n") for m in modes) and len(modes) == 2:
        on, off = out["pooled"]["on"], out["pooled"]["off"]
        out["ratio_on_off"] = {k: round(on[k] / off[k], 3) for k in ("p50_us", "p90_us", "p99_us")}
    print(f"\n## {rate} Hz, security on vs off (pooled over {a.repeat} alternations; load avg {loads})")
    rows = [{"what": f"security {m}", **out["pooled"][m]} for m in modes]
    if "ratio_on_off" in out:
        rows.append({"what": "on / off", "n": "", **out["ratio_on_off"]})
    print(bc.table(rows, [("what", "bus"), ("n", "n"), ("p50_us", "p50 µs"), ("p90_us", "p90 µs"), ("p99_us", "p99 µs")]))
    return out


#: docs/decisions/0025: the chain as 5 processes, as hand-core (direct calls), as hand-core (same-session Zenoh)
COLOCATE_VARIANTS = ("separate:SOFTHAND_COLOCATE=0;colocated:SOFTHAND_COLOCATE=1 SOFTHAND_COLOCATE_HOP=direct;"
                     "colocated-session:SOFTHAND_COLOCATE=1 SOFTHAND_COLOCATE_HOP=session")


def parse_variants(text: str) -> list[tuple[str, dict[str, str]]]:
    """'base:;fifo:SOFTHAND_RT_PRIORITY=10 SOFTHAND_CPUS=1' -> [(name, env), ...]."""
    out = []
    for part in text.split(";"):
        if not part.strip():
            continue
        name, _, envs = part.partition(":")
        env = {}
        for kv in envs.split():
            k, sep, v = kv.partition("=")
            if not sep:
                raise SystemExit(f"--variants: {kv!r} in {name!r} is not ENV=VALUE")
            env[k] = v
        out.append((name.strip(), env))
    if len({n for n, _ in out}) != len(out):
        raise SystemExit("--variants: names must differ")
    return out


class env_set:
    """Set environment variables for one variant (this process, so the stack's children, too)."""

    def __init__(self, env: dict[str, str]):
        self.env = env

    def __enter__(self):
        self.old = {k: os.environ.get(k) for k in self.env}
        os.environ.update(self.env)

    def __exit__(self, *exc):
        for k, v in self.old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def compare_variants(rate: int, a, tmp: Path, variants: list[tuple[str, dict]]) -> dict:
    """The same chain under each variant's environment, alternating (A, B, C, A, B, C, ...), pooled per variant,
    beside the in-process baseline of the same run."""
    import numpy as np

    pooled: dict[str, list] = {n: [] for n, _ in variants}
    acc = {n: {"frames": 0, "answered": 0, "unanswered": 0, "later_than_period": 0, "cpu": [], "load": [],
               "stages": [], "ctx": []} for n, _ in variants}
    runs = []
    for rep in range(a.repeat):
        for name, env in variants:
            d = tmp / f"{name}{rep}-{rate}hz"
            d.mkdir()
            with env_set(env):
                r = run_stack(rate, a.frames, a.warmup_s, a.zenoh_config, d, a.mode)
            x = acc[name]
            pooled[name] += r.pop("_e2e_us", [])
            for k in ("frames", "answered", "unanswered", "later_than_period"):
                x[k] += r[k]
            x["cpu"].append(r["cpu_pct"])
            x["ctx"].append(r.get("ctx_switches_per_frame", {}))
            x["load"] += r.get("loadavg_during", [])
            x["stages"].append(r["stages"])
            runs.append({"variant": name, "rep": rep, "e2e": r["e2e"], "stages": r["stages"], "cpu_pct": r["cpu_pct"],
                         "cpu_threads_pct": r.get("cpu_threads_pct"),
                         "loadavg_during": r.get("loadavg_during"), "unanswered": r["unanswered"],
                         "later_than_period": r["later_than_period"]})
            print(f"  {rate} Hz {name} rep {rep}: p50 {r['e2e'].get('p50_us')} µs, p99 {r['e2e'].get('p99_us')} µs, "
                  f"late {r['later_than_period']}, unanswered {r['unanswered']}, CPU {r['cpu_pct']}, "
                  f"load {r.get('loadavg_during')}", flush=True)
    bases = baselines(rate, a.frames)
    base_plain, base_mp = bases["baseline_plain"], bases["baseline_msgpack"]
    paced_mp = bases.get("baseline_paced_msgpack")
    out = {"rate_hz": rate, "variants": dict(variants), "runs": runs, **bases, "loadavg_end": bc.loadavg(),
           "pooled": {}}
    rows = []
    for name, _ in variants:
        v = np.asarray(pooled[name], float)
        x = acc[name]
        cpu = {}
        for c in x["cpu"]:
            for k, val in c.items():
                cpu.setdefault(k, []).append(val)
        cpu_avg = {k: round(sum(vs) / len(vs), 2) for k, vs in cpu.items()}
        hand = round(sum(val for k, val in cpu_avg.items() if k != "sim-board"), 2)  # router included
        ctx: dict[str, list] = {}
        for c in x["ctx"]:
            for k, val in c.items():
                ctx.setdefault(k, []).append(val)
        ctx_avg = {k: round(sum(vs) / len(vs), 1) for k, vs in ctx.items()}
        stage_p50 = {k: round(float(np.median([s[k].get("p50_us", np.nan) for s in x["stages"]])), 1)
                     for k, _ in STAGES}
        pv = {"n": int(v.size)}
        if v.size:
            pv.update({f"p{q}_us": round(float(np.percentile(v, q)), 1) for q in (50, 90, 99, 99.9)})
            pv["max_us"] = round(float(v.max()), 1)
        pv.update(frames=x["frames"], unanswered=x["unanswered"], later_than_period=x["later_than_period"],
                  late_pct=round(100.0 * x["later_than_period"] / max(1, x["frames"] * len(FINGERS)), 3),
                  cpu_pct=cpu_avg, cpu_hand_services_pct=hand, ctx_switches_per_frame=ctx_avg,
                  ctx_hand_per_frame=round(sum(v for k, v in ctx_avg.items() if k != "sim-board"), 1), cpu_sim_board_pct=cpu_avg.get("sim-board"),
                  stage_p50_us=stage_p50, loadavg=[min(x["load"], default=0), max(x["load"], default=0)])
        if v.size:
            pv["ratio_p50_vs_plain"] = round(pv["p50_us"] / base_plain["p50_us"], 2)
            pv["ratio_p50_vs_msgpack"] = round(pv["p50_us"] / base_mp["p50_us"], 2)
            if paced_mp:
                pv["ratio_p50_vs_paced_msgpack"] = round(pv["p50_us"] / paced_mp["p50_us"], 2)
        first = out["pooled"].get(variants[0][0]) if name != variants[0][0] else None
        if first is not None and v.size and first.get("p50_us"):  # this variant against the first, same run
            pv["vs_first"] = {k: round(pv[k] / first[k], 2) for k in ("p50_us", "p99_us", "cpu_hand_services_pct")
                              if pv.get(k) and first.get(k)}
        out["pooled"][name] = pv
        pv["vs_first_txt"] = " / ".join(f"{x:g}x" for x in pv.get("vs_first", {}).values())
        rows.append({"what": name, **pv, "load": f"{pv['loadavg'][0]:g}-{pv['loadavg'][1]:g}"})
    print(f"\n## {rate} Hz, variants side by side (pooled over {a.repeat} alternations)")
    rows.append({"what": "in-process baseline", **base_plain})
    rows.append({"what": "in-process + msgpack", **base_mp})
    rows += paced_rows(bases, rate)
    print(bc.table(rows, [("what", "variant"), ("n", "n"), ("p50_us", "p50 µs"), ("p90_us", "p90 µs"),
                          ("p99_us", "p99 µs"), ("p99.9_us", "p99.9 µs"), ("late_pct", "late %"),
                          ("unanswered", "unanswered"), ("ratio_p50_vs_plain", "p50 / plain"),
                          ("ratio_p50_vs_paced_msgpack", f"p50 / +msgpack at {rate} Hz"),
                          ("cpu_hand_services_pct", "CPU hand %"), ("cpu_sim_board_pct", "CPU sim %"),
                          ("ctx_hand_per_frame", "ctx sw/frame"),
                          ("vs_first_txt", f"p50 / p99 / CPU vs {variants[0][0]}"),
                          ("load", "load avg")]))
    print("\nstage p50 (µs, median over repetitions):")
    print(bc.table([{"what": n, **out["pooled"][n]["stage_p50_us"]} for n, _ in variants],
                   [("what", "variant")] + [(k, k) for k, _ in STAGES]))
    return out


def paced_rows(bases: dict, rate: int) -> list[dict]:
    return [{"what": f"in-process{' + msgpack' if k.endswith('msgpack') else ''}, paced at {rate} Hz", **bases[k]}
            for k in ("baseline_paced_plain", "baseline_paced_msgpack") if k in bases]


def report(r: dict) -> None:
    print(f"\n## {r['rate_hz']} Hz  (load avg {r.get('loadavg_during', [])} -> {r['loadavg_end']})")
    rows = []
    if "e2e" in r:
        print(f"frames {r['frames']}, answered {r['answered']}, unanswered {r['unanswered']}, "
              f"later than one period {r['later_than_period']}; CPU % {r['cpu_pct']}")
        for proc, th in (r.get("cpu_threads_pct") or {}).items():
            if proc != "sim-board":
                print(f"  CPU % by thread, {proc}: {dict(sorted(th.items(), key=lambda kv: -kv[1]))}")
        rows.append({"what": "bus end-to-end (all fingers)", **r["e2e"]})
        for i, s in r["per_finger"].items():
            rows.append({"what": f"  finger {i}", **s})
    rows.append({"what": "in-process baseline", **r["baseline_plain"]})
    rows.append({"what": "in-process + msgpack", **r["baseline_msgpack"]})
    rows += paced_rows(r, r["rate_hz"])
    cols = [("what", "path"), ("n", "n"), ("p50_us", "p50 µs"), ("p90_us", "p90 µs"), ("p99_us", "p99 µs"),
            ("p99.9_us", "p99.9 µs"), ("max_us", "max µs")]
    print(bc.table(rows, cols))
    if "stages" in r:
        print("\nstages (µs):")
        print(bc.table([{"what": f"{k}: {d}", **r["stages"][k]} for k, d in STAGES],
                       [("what", "stage"), ("p50_us", "p50"), ("p90_us", "p90"), ("p99_us", "p99"),
                        ("mean_us", "mean")]))
    if "ratio_p50_vs_plain" in r:
        print(f"bus/in-process at p50: {r['ratio_p50_vs_plain']}x (plain), {r['ratio_p50_vs_msgpack']}x (with msgpack)"
              + (f", {r['ratio_p50_vs_paced_msgpack']}x (with msgpack, paced at the rate)"
                 if "ratio_p50_vs_paced_msgpack" in r else ""))


if __name__ == "__main__":
    sys.exit(main())
