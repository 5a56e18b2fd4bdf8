"""Helpers shared by tools/bench_*.py: percentiles, machine facts, /proc sampling, stacks, JSON.

Not a test module: benchmarks print a table and write JSON (docs/performance.md).
"""

from __future__ import annotations

import importlib.util
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from softhand.bus import free_port
from softhand.security import use_private_harness_credentials

# benchmarks start their own stacks and some feed services fake data: their own keys, the harness identity
use_private_harness_credentials()

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "var" / "bench"
CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")


# ------------------------------------------------------------------ numbers
def pct(values, q: float) -> float:
    """Percentile q (0..100) by nearest rank on sorted data; nan when empty."""
    v = values if getattr(values, "_sorted", False) else sorted(values)
    if not v:
        return float("nan")
    k = min(len(v) - 1, max(0, int(round(q / 100.0 * (len(v) - 1)))))
    return v[k]


def summary_us(ns_values) -> dict:
    """p50/p90/p99/p99.9/max/mean in microseconds of a list of nanosecond samples."""
    v = sorted(ns_values)
    if not v:
        return {"n": 0}
    return {"n": len(v), "p50_us": round(pct(v, 50) / 1e3, 1), "p90_us": round(pct(v, 90) / 1e3, 1),
            "p99_us": round(pct(v, 99) / 1e3, 1), "p99.9_us": round(pct(v, 99.9) / 1e3, 1),
            "max_us": round(v[-1] / 1e3, 1), "mean_us": round(sum(v) / len(v) / 1e3, 1)}


def loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


# ------------------------------------------------------------------ machine
def machine() -> dict:
    model = ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from importlib.metadata import version

        import zenoh  # noqa: F401

        zv = version("eclipse-zenoh")
    except Exception:
        zv = "?"
    try:
        from importlib.metadata import version

        mv = version("msgpack")
    except Exception:
        mv = "?"
    mem_kb = 0
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemTotal"):
                mem_kb = int(line.split()[1])
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu_model": model, "python": platform.python_version(),
            "zenoh": zv, "msgpack": mv, "kernel": platform.release(), "mem_total_mb": mem_kb // 1024,
            "hostname": socket.gethostname()}


# ------------------------------------------------------------------ /proc
def proc_cpu_s(pid: int) -> float:
    """utime + stime of a process, seconds (raises OSError when it is gone)."""
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / CLK_TCK


def proc_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


def proc_pss_mb(pid: int) -> float | None:
    """Proportional set size (shared pages split between processes), when readable."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def cpu_snapshot(pids: dict[str, int]) -> dict[str, float]:
    out = {}
    for name, pid in pids.items():
        try:
            out[name] = proc_cpu_s(pid)
        except OSError:
            pass
    return out


def thread_cpu_snapshot(pid: int) -> dict[str, float]:
    """CPU seconds (user + system) per thread NAME of one process (/proc/<pid>/task/*/stat; threads of one
    name, e.g. Zenoh's tokio workers, summed)."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                raw = f.read()
        except OSError:
            continue
        name = raw[raw.index("(") + 1:raw.rindex(")")]
        rest = raw[raw.rindex(")") + 2:].split()
        name = name.rstrip("0123456789-") or name  # tokio-runtime-w 1..n, Thread-12 -> one row
        out[name] = out.get(name, 0.0) + (int(rest[11]) + int(rest[12])) / tick
    return out


def stack_pids(stack) -> dict[str, int]:
    return {c.name: c.proc.pid for c in stack.children if c.proc is not None and c.proc.poll() is None}


SIM_CPUS_ENV = "SOFTHAND_BENCH_SIM_CPUS"  # a variant's CPU list for the simulated board (the harness, not the hand)


def pin_sim_board(pids: dict[str, int]) -> str | None:
    """Pin every thread of the stack's sim-board to the CPUs of SOFTHAND_BENCH_SIM_CPUS (e.g. "0"), so a variant
    can keep the simulated board off the hand's core (`[realtime] cpus`): a real board runs on its own
    processor. Returns the list applied, or None when unset or when there is no sim-board."""
    text = os.environ.get(SIM_CPUS_ENV, "").strip()
    pid = pids.get("sim-board")
    if not text or pid is None:
        return None
    from softhand.realtime import parse_cpus

    cpus = parse_cpus(text)
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except ProcessLookupError:
            pass
    return text


# ------------------------------------------------------------------ stacks
def new_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def new_hand_id(prefix: str = "bench") -> str:
    return prefix + uuid.uuid4().hex[:6]


def command_fingers(session, keys, mode: str = "force", target_n: float = 1.0) -> None:
    """Put every controller in a mode that runs its real law (PI) on every state."""
    from softhand.contract import FINGERS, FingerCmd

    for i in FINGERS:
        cmd = FingerCmd(mode=mode, target_n=target_n if mode in ("force", "approach") else None,
                        duty_pct=target_n if mode == "duty" else None, source="bench")
        session.put(keys.cmd(i), cmd.encode())


# ------------------------------------------------------------------ output
def write_json(path: str | os.PathLike, obj) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "w") as f:
        json.dump(obj, f, indent=1, default=str)
    return p


def header(argv=None) -> dict:
    return {"command": " ".join([Path(sys.executable).name] + (argv or sys.argv)), "started": time.strftime(
        "%Y-%m-%dT%H:%M:%S"), "machine": machine(), "loadavg_start": loadavg(), "git": git_rev()}


def git_rev() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=5).stdout.strip()
    except Exception:
        return "?"


def table(rows: list[dict], cols: list[tuple[str, str]]) -> str:
    """Markdown table of rows, cols = [(key, title)]."""
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
        return str(v)
    out = ["| " + " | ".join(t for _, t in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(fmt(r.get(k, "")) for k, _ in cols) + " |")
    return "\n".join(out)


def module_at(rev: str, path: str, name: str):
    """The file `path` of git revision `rev` imported as module `name` (registered in sys.modules, so its
    dataclasses resolve): an earlier revision's code run beside this tree's in one benchmark."""
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:{path}"],
                         check=True, capture_output=True, text=True).stdout
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(src)
    try:
        spec = importlib.util.spec_from_file_location(name, f.name)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    finally:
        os.unlink(f.name)
    return mod
