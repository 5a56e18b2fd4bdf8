"""Soak: a grasp whose force targets cycle for minutes, with RSS, sequence gaps and counters.

Used by tools/reliability.py (`soak`) and tests/reliability/test_soak.py.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from . import harness as H


def run_soak(rig: H.Rig, seconds: float, period_s: float = 3.0, rss_every_s: float = 5.0, say=print,
             stop=None) -> dict:
    """Force targets cycling every period_s; RSS of every service every rss_every_s; sequence gaps.
    `stop` (an Event): set it to end the soak early; the figures so far are returned."""
    obs, stack = rig.obs, rig.stack
    H.establish_grasp(obs)
    targets = [2.0, 1.0, 1.5, 2.5]
    rss: dict[str, list[tuple[float, int]]] = {}
    snap0 = obs.snapshot()
    bs0 = obs.board_status
    n_events0 = len(stack.events)
    t_start = time.monotonic()
    next_target = t_start
    next_rss = t_start
    next_say = t_start + 60
    k = 0
    max_duty = 0.0
    while True:
        now = time.monotonic()
        if now - t_start >= seconds or (stop is not None and stop.is_set()):
            break
        if now >= next_target:
            f3 = targets[k % len(targets)]
            H.command_grasp(obs, {1: f3 / 2, 2: f3 / 2, 3: f3})
            k += 1
            next_target += period_s
        if now >= next_rss:
            for name, pid in H.child_pids(stack).items():
                v = H.rss_kb(pid)
                if v is not None:
                    rss.setdefault(name, []).append((now - t_start, v))
            next_rss += rss_every_s
        if now >= next_say:
            snap = obs.snapshot()
            say(f"  soak {int(now - t_start)} s: states {snap['n_states']} gaps {snap['state_gaps']} "
                f"duty gaps {snap['duty_gaps']}")
            next_say += 60
        time.sleep(0.05)
    snap = obs.snapshot()
    bs = obs.board_status
    rec = obs.status.get("recorder")
    sim = obs.status.get("sim-board")
    out = {
        "seconds": round(time.monotonic() - t_start, 1), "target_changes": k,
        "states": {i: snap["n_states"][i] - snap0["n_states"][i] for i in (1, 2, 3)},
        "state_seq_gaps": {i: snap["state_gaps"][i] - snap0["state_gaps"][i] for i in (1, 2, 3)},
        "state_seq_backwards": {i: snap["state_backwards"][i] - snap0["state_backwards"][i] for i in (1, 2, 3)},
        "duties": {i: snap["n_duties"][i] - snap0["n_duties"][i] for i in (1, 2, 3)},
        "duty_seq_gaps": {i: snap["duty_gaps"][i] - snap0["duty_gaps"][i] for i in (1, 2, 3)},
        "board_seq_gaps": (bs.seq_gaps - (bs0.seq_gaps if bs0 else 0)) if bs else None,
        "board_frames_bad": bs.frames_bad if bs else None,
        "board_stale_vents": bs.stale_vents if bs else None,
        "board_watchdog_trips": bs.board_watchdog_trips if bs else None,
        "max_truth_duty_pct": max(snap["max_truth_duty"]),
        "recorder": dict(rec.counters) if rec else None,
        "sim": {k2: v for k2, v in (sim.counters.items() if sim else []) if k2 in
                ("stalls", "steps_skipped", "sensor_skips", "tx_dropped", "tx_partial", "rx_bad")},
        "launcher_events": [f"{w}: {e}" for _, w, e in stack.events[n_events0:]],
        "rss_kb": {n: {"first": v[0][1], "last": v[-1][1], "max": max(x for _, x in v), "samples": len(v),
                       "slope_kb_per_min": round(H.slope_kb_per_min(v[len(v) // 5:]), 1)}
                   for n, v in rss.items() if v},
    }
    del max_duty
    return out


def seq_continuity(seqs) -> dict:
    """Sequence numbers in recorded order -> frames, lost (sum of forward jumps - 1), repeats/backwards steps.

    A recording read back (services/recorder/reader.py) must show every sensor frame board-io
    published, each +1 on the one before: a soak whose recording misses frames, holds a frame
    twice or goes back has lost or corrupted data, whatever the live counters said."""
    n = lost = back = 0
    last = None
    for q in seqs:
        q = int(q)
        n += 1
        if last is not None:
            if q > last + 1:
                lost += q - last - 1
            elif q <= last:
                back += 1
        last = q
    return {"frames": n, "lost": lost, "backwards": back}


def verify_rrd(path: Path) -> tuple[bool, str]:
    """`rerun rrd verify` of a recording (ok, its output)."""
    exe = Path(sys.executable).parent / "rerun"
    p = subprocess.run([str(exe), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=600)
    return p.returncode == 0, (p.stdout + p.stderr).strip()[-2000:]
