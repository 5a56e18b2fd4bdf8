#!/usr/bin/env python3
"""Recorder memory: RSS against recorded minutes, one hand at 60 Hz, time-accelerated, no Zenoh.

Drives `softhand_services.recorder.main.Recorder` in this process the way its worker does
(`_route` every message, `flush()` every tick) with synthetic messages of one
three-finger hand at 60 Hz: per sensor frame one board/sensors, three finger
states, three controls, three duties; sim truth at 100 Hz; board status at 1 Hz
(701 messages per recorded second, like tools/bench_recorder.py). Time is
simulated: the 1 s tick and the file's chunk interval (`--file-flush-s`)
follow the messages' timestamps, so an hour of recording takes a few minutes.
RSS (/proc/self/status) is sampled every `--sample-min` recorded minutes after
a blocking `rec.flush()` (nothing queued inside Rerun), and the slope is fitted
after the warm-up.

Variants (each runs in its own fresh process, one after the other):

    buffers       decode + route into the column buffers, cleared every tick (no Arrow)
    batches       + one pa.RecordBatch per stream per tick, concatenated per chunk, dropped
    file          + rerun send_record_batch/send_columns to a FileSink, footer on (Rerun's default)
    file-nofooter + the same FileSink with write_footer=False (SOFTHAND_RECORDER_FILE_FOOTER=0)
    recorder      what services/recorder builds: Sinks(...).file_output() (its default chunk interval)

`file`, `file-nofooter` and `batches` use `--file-flush-s` (default: the recorder's
DEFAULT_FILE_FLUSH_S). The reported slope is kB of RSS per *recorded* minute.

    .venv/bin/python tools/bench_recorder_rss.py                          # all variants, 60 recorded minutes each
    .venv/bin/python tools/bench_recorder_rss.py --variants file --file-flush-s 5 --output-max-rows 32768  # before 0010
    .venv/bin/python tools/bench_recorder_rss.py --variants file,recorder --minutes 120
    .venv/bin/python tools/bench_recorder_rss.py --variants file --minutes 30 --trim  # malloc_trim(0) before samples
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

REPO = Path(__file__).resolve().parents[1]

VARIANTS = ("buffers", "batches", "file", "file-nofooter", "recorder")
RATE_HZ = 60
TRUTH_HZ = 100


# ------------------------------------------------------------------ memory probes
def rss_kb() -> dict[str, int]:
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            k, _, v = line.partition(":")
            if k in ("VmRSS", "RssAnon", "RssFile", "VmHWM"):
                out[k] = int(v.split()[0])
    return out


class _Mallinfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                 "fsmblks", "uordblks", "fordblks", "keepcost")]


try:
    _libc = ctypes.CDLL("libc.so.6")
    _libc.mallinfo2.restype = _Mallinfo2
except (OSError, AttributeError):
    _libc = None


def malloc_stats() -> dict[str, int]:
    """glibc heap: in use (uordblks + mmapped hblkhd) and free-but-held (fordblks), kB. Main arena only
    counts for `arena`; mallinfo2 sums all arenas for the others."""
    if _libc is None:
        return {}
    m = _libc.mallinfo2()
    return {"heap_used_kb": (m.uordblks + m.hblkhd) // 1024, "heap_free_kb": m.fordblks // 1024}


def malloc_trim() -> None:
    if _libc is not None:
        _libc.malloc_trim(0)


# ------------------------------------------------------------------ synthetic hand
def second_of_messages(c, keys, s: int, t0: int) -> list[tuple[str, bytes, int]]:
    """All messages of recorded second `s`: (key, payload, recv_ns), in time order."""
    out = []
    for j in range(RATE_HZ):
        k = s * RATE_HZ + j
        t_ns = t0 + k * (10**9 // RATE_HZ)
        out.append((t_ns, keys.sensors, c.SensorFrame(k, t_ns, (k * 16667) % 2**32, [300 + k % 200, 310, 320 - k % 9],
                                                      [k % 1024, 20, 30], [400, 410 + k % 3, 420],
                                                      [50.0 + k % 7, 51.0, 52.0 + (k % 13) / 10]).encode()))
        for i in c.FINGERS:
            out.append((t_ns, keys.state(i), c.FingerState(i, k, t_ns, 30.0 + i + (k % 50) / 10, 1.2, 0.4, 0.8, 0.8,
                                                            k % 500 > 250).encode()))
            out.append((t_ns, keys.control(i), c.FingerControl(i, k, t_ns, "force", 1.0, 0.8, 0.2, 2.0, 1.0,
                                                                35.0, False, True).encode()))
            out.append((t_ns, keys.duty(i), c.FingerDuty(i, k, t_ns, 35.0 + (k % 10), "force").encode()))
    for j in range(TRUTH_HZ):
        t_ns = t0 + (s * TRUTH_HZ + j) * (10**9 // TRUTH_HZ)
        out.append((t_ns, keys.sim_truth, c.SimTruth(t_ns, s + j / TRUTH_HZ, [35.0] * 3, [50.0] * 3, [30.0] * 3,
                                                     [0.8] * 3, "scale", 0.8, False, False, False, False,
                                                     False).encode()))
    out.append((t0 + s * 10**9, keys.board_status, c.BoardStatus(t0 + s * 10**9, "up", "/dev/pts/0",
                                                                 frames_good=s * RATE_HZ).encode()))
    out.sort(key=lambda m: m[0])
    return [(key, data, t_ns) for t_ns, key, data in out]


class CountingRec:
    """Wraps a RecordingStream and counts the chunks sent: one per entity of a record batch, one per send_columns."""

    def __init__(self, rec):
        self.rec, self.chunks = rec, 0

    def send_record_batch(self, batch):
        self.chunks += len({f.metadata[b"rerun:entity_path"] for f in batch.schema
                            if f.metadata and f.metadata.get(b"rerun:kind") == b"data"})
        return self.rec.send_record_batch(batch)

    def send_columns(self, *a, **k):
        self.chunks += 1
        return self.rec.send_columns(*a, **k)

    def __getattr__(self, name):
        return getattr(self.rec, name)


class NullRec:
    """A RecordingStream that drops everything (variant `batches`)."""

    def log(self, *a, **k):
        pass

    def send_record_batch(self, batch):
        pass

    def send_columns(self, *a, **k):
        pass

    def flush(self, *a, **k):
        pass

    def disconnect(self):
        pass


def make_outputs(variant: str, path: str, file_flush_s: float, hand: str):
    import rerun as rr

    from softhand_services.recorder import main as m

    if variant == "batches":
        return [m.Output("file", NullRec(), file_flush_s)]
    if variant in ("file", "file-nofooter"):
        rec = rr.RecordingStream(m.APP_ID, recording_id="bench-rss")
        sink = rr.FileSink(path) if variant == "file" else rr.FileSink(path, write_footer=False)
        rec.set_sinks(sink, default_blueprint=m.default_blueprint())
        rec.send_recording_name("bench rss")
        return [m.Output("file", rec, file_flush_s)]
    if variant == "recorder":
        sinks = m.Sinks(SimpleNamespace(record=path, spawn=False, connect=None, serve_web=False), hand, file_flush_s=file_flush_s)
        return [sinks.file_output()]
    return []


# ------------------------------------------------------------------ one variant, in this process
def run_variant(variant: str, minutes: float, sample_min: float, file_flush_s: float, trim: bool,
                path: str) -> dict:
    from softhand import contract as c
    from softhand_services.recorder import main as m

    hand = "rss"
    keys = c.Keys(hand)
    node = SimpleNamespace(keys=keys, rlog=lambda *a, **k: None)
    if file_flush_s is None:
        file_flush_s = m.DEFAULT_FILE_FLUSH_S
    outputs = make_outputs(variant, path, file_flush_s, hand)
    for o in outputs:
        o.rec = CountingRec(o.rec)
    rec = m.Recorder(node, outputs, tick_s=1.0)
    rec._log_static()
    t0 = 1_700_000_000 * 10**9
    seconds = int(minutes * 60)
    sample_every = max(1, int(sample_min * 60))
    chunk_every = max(1, int(round(file_flush_s)))
    samples = []
    wall0 = time.monotonic()
    cpu0 = time.process_time()

    def sample(s: int) -> None:
        for o in rec.outputs:
            o.rec.flush()  # nothing queued inside Rerun's pipeline when we look
        if trim:
            malloc_trim()
        import pyarrow as pa

        row = {"min": s / 60, "msgs": rec.popped, "logged": rec.logged,
               "chunks": sum(o.rec.chunks for o in rec.outputs),
               **rss_kb(), **malloc_stats(),
               "pa_kb": pa.total_allocated_bytes() // 1024,
               "file_kb": os.path.getsize(path) // 1024 if os.path.exists(path) else 0,
               "wall_s": round(time.monotonic() - wall0, 1)}
        samples.append(row)
        print(f"  {variant:14s} {row['min']:6.1f} min  {row['msgs']:9d} msgs  RSS {row['VmRSS'] / 1024:7.1f} MB  "
              f"anon {row['RssAnon'] / 1024:7.1f} MB  heap used {row.get('heap_used_kb', 0) / 1024:7.1f} MB "
              f"free {row.get('heap_free_kb', 0) / 1024:6.1f} MB  arrow {row['pa_kb'] / 1024:5.1f} MB  "
              f"file {row['file_kb'] / 1024:7.1f} MB  ({row['wall_s']:.0f} s)", file=sys.stderr, flush=True)

    sample(0)
    for s in range(seconds):
        for key, data, t_ns in second_of_messages(c, keys, s, t0):
            rec.popped += 1
            rec._route(key, data, t_ns)
        # the 1 s tick; the outputs' chunk interval follows recorded time, not the wall clock
        due = (s + 1) % chunk_every == 0
        for o in rec.outputs:
            o.next_due = -math.inf if due else math.inf
        if variant == "buffers":
            for st in rec.streams.values():
                st.clear()
            for lists in rec.texts.values():
                for x in lists:
                    x.clear()
            rec.logged += rec._pending_msgs
            rec._pending_msgs = 0
        else:
            rec.flush()
        if (s + 1) % sample_every == 0:
            sample(s + 1)
    cpu_s = time.process_time() - cpu0
    close_t = time.monotonic()
    for o in rec.outputs:
        o.next_due = -math.inf
    rec.flush(final=True)
    for o in rec.outputs:
        m.Recorder._close(o, 30.0)
    close_s = time.monotonic() - close_t
    after_close = {**rss_kb(), **malloc_stats()}
    malloc_trim()
    after_trim = rss_kb()
    size = os.path.getsize(path) if os.path.exists(path) else 0
    verify = None
    if size:
        rerun = m.rerun_executable()
        p = subprocess.run([rerun, "rrd", "verify", path], capture_output=True, text=True, timeout=600)
        verify = p.returncode == 0
    return {"variant": variant, "minutes": minutes, "file_flush_s": file_flush_s, "trim": trim,
            "msgs": rec.popped, "logged": rec.logged, "log_errors": rec.log_errors, "bad": rec.bad_msgs,
            "cpu_s": round(cpu_s, 1), "close_s": round(close_s, 2), "bytes": size, "verify": verify,
            "rss_after_close_kb": after_close["VmRSS"], "rss_after_trim_kb": after_trim["VmRSS"],
            "samples": samples, **fit(samples, minutes)}


def fit(samples: list[dict], minutes: float, key: str = "VmRSS") -> dict:
    """Least-squares RSS slope in kB per recorded minute, after the warm-up (the first quarter, at least 2 min)."""
    warm = max(2.0, minutes / 4)
    pts = [(r["min"], r[key]) for r in samples if r["min"] >= warm]
    if len(pts) < 2:
        return {"slope_kb_per_min": float("nan"), "warmup_min": warm}
    n = len(pts)
    mx = sum(p[0] for p in pts) / n
    my = sum(p[1] for p in pts) / n
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    slope = sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx
    heap = [(r["min"], r.get("heap_used_kb", 0)) for r in samples if r["min"] >= warm]
    hy = sum(p[1] for p in heap) / n
    hslope = sum((p[0] - mx) * (p[1] - hy) for p in heap) / sxx
    w = [r for r in samples if r["min"] >= warm]
    chunks_per_min = (w[-1]["chunks"] - w[0]["chunks"]) / (w[-1]["min"] - w[0]["min"])
    return {"slope_kb_per_min": round(slope, 1), "heap_slope_kb_per_min": round(hslope, 1), "warmup_min": warm,
            "rss_start_kb": pts[0][1], "rss_end_kb": pts[-1][1], "chunks_per_min": round(chunks_per_min, 1),
            "bytes_per_chunk": round(slope * 1024 / chunks_per_min) if chunks_per_min else None}


# ------------------------------------------------------------------ driver
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    ap.add_argument("--minutes", type=float, default=60.0, help="recorded minutes per variant")
    ap.add_argument("--sample-min", type=float, default=2.0, help="sample RSS every this many recorded minutes")
    ap.add_argument("--file-flush-s", type=float, default=None,
                    help="file chunk interval in recorded seconds (default: the recorder's DEFAULT_FILE_FLUSH_S)")
    ap.add_argument("--output-max-rows", type=int, default=None,
                    help="override the recorder's OUTPUT_MAX_ROWS (rows that force an early send)")
    ap.add_argument("--trim", action="store_true", help="malloc_trim(0) before every sample")
    ap.add_argument("--json", default=None, help="write all results here")
    ap.add_argument("--keep", default=None, help="directory to keep the .rrd files in")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.child:  # one variant in this (fresh) process; the result as JSON on stdout
        if args.output_max_rows:
            from softhand_services.recorder import recorder as m  # the module whose Recorder reads it

            m.OUTPUT_MAX_ROWS = args.output_max_rows
        r = run_variant(args.child, args.minutes, args.sample_min, args.file_flush_s, args.trim, args.keep)
        print(json.dumps(r))
        return 0

    results = []
    tmp = args.keep or tempfile.mkdtemp(prefix="bench-rss-")
    for v in args.variants.split(","):
        if v not in VARIANTS:
            ap.error(f"unknown variant {v!r}")
        path = os.path.join(tmp, f"{v}.rrd")
        cmd = [sys.executable, __file__, "--child", v, "--minutes", str(args.minutes), "--sample-min",
               str(args.sample_min), "--keep", path]
        if args.file_flush_s is not None:
            cmd += ["--file-flush-s", str(args.file_flush_s)]
        if args.trim:
            cmd.append("--trim")
        if args.output_max_rows:
            cmd += ["--output-max-rows", str(args.output_max_rows)]
        p = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO)
        if p.returncode:
            print(f"{v}: failed (exit {p.returncode})", file=sys.stderr)
            continue
        results.append(json.loads(p.stdout.strip().splitlines()[-1]))
        if not args.keep and os.path.exists(path):
            os.unlink(path)
    hdr = ("variant", "chunk s", "rec. min", "msgs", "logged", "RSS start MB", "RSS end MB", "slope kB/min",
           "chunks/min", "B/chunk", "heap slope kB/min", "after close MB", "after trim MB", "file MB", "MB/min",
           "verify", "CPU s")
    print("| " + " | ".join(hdr) + " |\n|" + "---|" * len(hdr))
    for r in results:
        print("| " + " | ".join([
            r["variant"], f"{r['file_flush_s']:g}", f"{r['minutes']:g}", str(r["msgs"]), str(r["logged"]),
            f"{r.get('rss_start_kb', 0) / 1024:.1f}", f"{r.get('rss_end_kb', 0) / 1024:.1f}",
            f"{r['slope_kb_per_min']:.0f}", f"{r.get('chunks_per_min', 0):.0f}", str(r.get("bytes_per_chunk") or "-"),
            f"{r.get('heap_slope_kb_per_min', float('nan')):.0f}",
            f"{r['rss_after_close_kb'] / 1024:.1f}", f"{r['rss_after_trim_kb'] / 1024:.1f}",
            f"{r['bytes'] / 1e6:.2f}", f"{r['bytes'] / 1e6 / r['minutes']:.2f}",
            {None: "-", True: "ok", False: "FAIL"}[r["verify"]], f"{r['cpu_s']:.0f}"]) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    if not args.keep:
        try:
            os.rmdir(tmp)
        except OSError:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
