"""Benchmark the sim-board process: frame rate, CPU, duty-to-pressure reaction latency.

    python -m softhand_services.sim_board.bench [--rates 60,1000] [--seconds 10]

Starts its own router + sim-board (private port, hand id and runtime dir), plays
host: CONFIG, a 50 Hz DUTY keep-alive that steps 0 <-> 50 % every second, and
reads the pty. CPU is the sim-board's utime + stime from /proc over the window.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import uuid

from softhand.bus import free_port


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def run(rate: int, seconds: float) -> dict:
    import serial

    from softhand import protocol as P
    from softhand.bus import open_session, typed_subscriber
    from softhand.config import sim_pty_link
    from softhand.launcher import Stack
    from softhand.topics import TOPICS

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hand_id = "bench" + uuid.uuid4().hex[:6]
    os.environ["SOFTHAND_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="simbench-")
    log = open(os.devnull, "w")
    st = Stack(endpoint, hand_id=hand_id, services=["sim-board"], out=log, restart=False)
    st.start(timeout_s=20)
    try:
        link = sim_pty_link(hand_id, endpoint)
        t_end = time.monotonic() + 10
        while not link.exists() and time.monotonic() < t_end:
            time.sleep(0.02)
        ser = serial.Serial(str(link), timeout=0)
        dec = P.FrameDecoder(3)
        seq = 0

        def send(m):
            nonlocal seq
            ser.write(P.encode_frame(m, seq))
            seq += 1
            return time.monotonic()

        send(P.Config(rate))
        time.sleep(0.3)
        ser.read(1 << 16)
        pid = st.child("sim-board").proc.pid
        status = []
        sess = open_session(endpoint, "client", wait_s=10)
        sub = typed_subscriber(sess, TOPICS.status, hand_id, status.append, lambda _k, e: print(f"bad status: {e}"),
                               service="sim-board")
        cpu0, t0 = _cpu_s(pid), time.monotonic()
        n_frames, us_first, us_last = 0, None, None
        duty, t_change, armed, latencies = 0, t0, False, []
        rest_adc = 41 + 3  # vented chamber reads 41 counts (0.04 * 1023); 3 counts = 0.33 kPa
        next_keep = t0
        while time.monotonic() - t0 < seconds:
            now = time.monotonic()
            if now >= next_keep:
                want = 5000 if int(now - t0) % 2 == 1 else 0
                if want != duty:
                    duty = want
                    t_change = send(P.Duty((duty,) * 3))
                    armed = bool(duty)
                else:
                    send(P.Duty((duty,) * 3))
                next_keep = now + 0.02
            data = ser.read(1 << 16)
            if not data:
                time.sleep(0.0003)
                continue
            t_rx = time.monotonic()
            for _, m in dec.feed(data):
                if isinstance(m, P.Sensors):
                    n_frames += 1
                    us_first = m.board_us if us_first is None else us_first
                    us_last = m.board_us
                    if armed and m.pressure_adc[0] >= rest_adc:
                        latencies.append((t_rx - t_change) * 1000)
                        armed = False
        elapsed = time.monotonic() - t0
        cpu = (_cpu_s(pid) - cpu0) / elapsed
        ser.close()
        sub.undeclare()
        sess.close()
        board_s = ((us_last - us_first) & 0xFFFFFFFF) / 1e6 if us_first is not None else 0.0
        return {
            "rate_cfg_hz": rate,
            "frames_per_s_arrival": round(n_frames / elapsed, 1),
            "frames_per_s_board_clock": round((n_frames - 1) / board_s, 1) if board_s else 0.0,
            "cpu_pct_of_one_core": round(100 * cpu, 1),
            "reaction_ms": [round(x, 2) for x in latencies],
            "reaction_ms_median": round(statistics.median(latencies), 2) if latencies else None,
            "loadavg": open("/proc/loadavg").read().split()[:3],
            "sim_counters": {k: v for k, v in (status[-1].counters if status else {}).items()
                             if k in ("sensor_skips", "stalls", "steps_skipped", "tx_dropped", "tx_frames")},
        }
    finally:
        st.stop()
        log.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rates", default="60,1000")
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args(argv)
    for r in (int(x) for x in a.rates.split(",")):
        print(run(r, a.seconds), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
