"""Real-time tuning of the hot-path services: scheduling priority, CPU affinity, garbage collector.

Why (docs/decisions/0022-transport-and-hot-path.md): most of a sensor-to-valve bus hop is
waking a sleeping thread, and a 2-core host runs dozens of them. A fixed-priority
(SCHED_FIFO) thread is woken ahead of every ordinary one; a CPU mask keeps a hand off
cores given to something else; a frozen, quiet garbage collector cannot stop a callback
for a full collection of the start-up objects.

`apply_scheduling` runs BEFORE the Zenoh session opens: Linux threads inherit the
policy and the mask of the thread that creates them, so Zenoh's own threads get them
too. `after_startup` runs once the service is set up: `gc.freeze()` moves every object
made so far out of the collector's reach and raises the thresholds. Neither needs
privileges to be safe: a priority the OS refuses (no CAP_SYS_NICE, a container) is
reported in the service status and the service runs at normal priority.

The hand config's `[realtime]` section sets them; `SOFTHAND_RT_PRIORITY`, `SOFTHAND_NICE`,
`SOFTHAND_CPUS` and `SOFTHAND_GC_FREEZE` override it (benchmarks compare settings side by side).
"""

from __future__ import annotations

import gc
import logging
import os
import threading
import time

log = logging.getLogger("softhand.realtime")

ENV_PRIORITY = "SOFTHAND_RT_PRIORITY"
ENV_NICE = "SOFTHAND_NICE"
ENV_CPUS = "SOFTHAND_CPUS"
ENV_GC_FREEZE = "SOFTHAND_GC_FREEZE"

# gen0 threshold after freeze: the hot path frees almost everything by reference count, so the
# young generation only fills with objects that live on; a collection every 20,000 of them is rare.
GC_THRESHOLDS = (20_000, 50, 1000)


def parse_cpus(text: str) -> set[int]:
    """`"0"`, `"0,1"`, `"0-3,6"` -> a CPU set; empty text -> empty set (no pinning). ValueError if malformed."""
    out: set[int] = set()
    for part in text.replace(" ", "").split(","):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        a = int(lo)
        b = int(hi) if sep else a
        if a < 0 or b < a:
            raise ValueError(f"bad CPU range {part!r}")
        out.update(range(a, b + 1))
    return out


def _setting(cfg, name: str, env: str, default):
    v = os.environ.get(env)
    if v is not None and v.strip() != "":
        return v.strip()
    return getattr(cfg, name, default) if cfg is not None else default


def int_setting(cfg, name: str, env: str) -> int:
    """An integer setting (env var over config); `off` or empty is 0, anything else not an integer
    is reported and ignored (0), so a mistyped variable never stops a service."""
    v = _setting(cfg, name, env, 0)
    if isinstance(v, str) and v.lower() == "off":
        return 0
    try:
        return int(v)
    except (TypeError, ValueError):
        log.warning("%s=%r is not an integer (or 'off'): ignored", env if os.environ.get(env) else name, v)
        return 0


def apply_scheduling(rt_cfg, *, priority: bool = True) -> dict[str, str]:
    """Priority and CPU mask of the calling thread and every thread it starts later (called first
    thing in a service: the whole process).

    `priority=False` applies only the mask: hand-core starts up at normal priority and takes the
    priority afterwards (`promote_process`), so its second of imports and TLS never runs ahead of
    another hand's chain (docs/decisions/0030).
    Returns what was applied, for the service's status (`sched`, `cpus`): `fifo:N`, or `other`
    with the reason a priority was not given."""
    info: dict[str, str] = apply_priority(rt_cfg) if priority else {}
    info.update(_apply_cpus(rt_cfg))
    return info


def promote_process(rt_cfg) -> dict[str, str]:
    """`apply_priority` for every thread this process has now (Zenoh's, the caller's) and, by inheritance,
    the ones they start later: the priority once start-up is over. Every thread that takes the GIL gets it,
    so a normal-priority thread preempted while it holds the GIL cannot stall a real-time one (priority
    inversion through the GIL)."""
    me = threading.get_native_id()
    info = apply_priority(rt_cfg)
    if not info["sched"].startswith("fifo") and not int_setting(rt_cfg, "nice", ENV_NICE):
        return info
    for tid in _thread_ids():
        if tid != me:
            apply_priority(rt_cfg, tid)  # a thread that ended meanwhile is reported refused, and ignored
    return info


def _thread_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def apply_priority(rt_cfg, tid: int = 0) -> dict[str, str]:
    """The `[realtime]` priority (SCHED_FIFO) or nice value of thread `tid` (0: the calling one) and the
    threads it starts later."""
    info: dict[str, str] = {}
    prio = int_setting(rt_cfg, "priority", ENV_PRIORITY)
    if prio > 0:
        prio = min(prio, os.sched_get_priority_max(os.SCHED_FIFO))
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
            info["sched"] = f"fifo:{prio}"
        except (PermissionError, OSError) as e:  # no CAP_SYS_NICE, or a container without RT budget
            info["sched"] = f"other (fifo:{prio} refused: {e.strerror or e})"
            log.info("real-time priority %d refused (%s): running at normal priority", prio, e.strerror or e)
    else:
        info["sched"] = "other"
    nice = int_setting(rt_cfg, "nice", ENV_NICE)
    if nice and not info["sched"].startswith("fifo"):  # a nice value means nothing to a SCHED_FIFO thread
        try:
            os.setpriority(os.PRIO_PROCESS, tid, nice)  # Linux: this thread, inherited by the ones it starts
            info["sched"] += f" nice:{nice}"
        except (PermissionError, OSError) as e:
            info["sched"] += f" (nice:{nice} refused: {e.strerror or e})"
            log.warning("nice %d refused (%s)", nice, e.strerror or e)
    return info


def _apply_cpus(rt_cfg) -> dict[str, str]:
    info: dict[str, str] = {}
    cpus_text = str(_setting(rt_cfg, "cpus", ENV_CPUS, ""))
    if cpus_text:
        try:
            cpus = parse_cpus(cpus_text) & os.sched_getaffinity(0)
            if not cpus:
                raise ValueError(f"none of CPUs {cpus_text!r} is available to this process")
            os.sched_setaffinity(0, cpus)
            info["cpus"] = ",".join(map(str, sorted(cpus)))
        except (ValueError, OSError) as e:
            info["cpus"] = f"any ({e})"
            log.warning("CPU mask %r not applied: %s", cpus_text, e)
    return info


_PR_SET_NAME = 15


def name_os_thread(name: str) -> None:
    """Give the calling thread `name` in the OS too (Linux prctl, 15 bytes): `top -H`, /proc/<pid>/task and
    the benchmarks' CPU per thread then tell hand-core's threads apart (Python names only its own copy)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the Python name still shows in py-spy


class GcWatch:
    """Counts collections of the cyclic collector and the longest pause (for the service status)."""

    def __init__(self):
        self.collections = 0
        self.pause_max_ns = 0
        self._t0 = 0

    def __call__(self, phase: str, _info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter_ns()
        else:
            self.collections += 1
            dt = time.perf_counter_ns() - self._t0
            if dt > self.pause_max_ns:
                self.pause_max_ns = dt

    def info(self) -> dict[str, float]:
        return {"gc_collections": self.collections, "gc_pause_max_us": round(self.pause_max_ns / 1e3, 1)}


def after_startup(rt_cfg) -> GcWatch:
    """Freeze the start-up heap and raise the collector's thresholds (unless `gc_freeze` is off).

    Call once the service's tables, models, sessions and publishers exist. Returns the watch
    that counts later collections."""
    watch = GcWatch()
    freeze = str(_setting(rt_cfg, "gc_freeze", ENV_GC_FREEZE, True)).lower() not in ("0", "false", "no", "off")
    if freeze:
        gc.collect()
        gc.freeze()
        gc.set_threshold(*GC_THRESHOLDS)
    gc.callbacks.append(watch)
    return watch
