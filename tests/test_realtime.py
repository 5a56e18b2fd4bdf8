"""softhand.realtime: CPU lists, the [realtime] config, what threads inherit, the frozen collector."""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys

import pytest

from softhand import realtime
from softhand.config import ConfigError, hand_from_dict


def test_parse_cpus():
    assert realtime.parse_cpus("") == set()
    assert realtime.parse_cpus("1") == {1}
    assert realtime.parse_cpus("0-2, 5") == {0, 1, 2, 5}
    for bad in ("2-1", "a", "1-", "-1"):
        with pytest.raises(ValueError):
            realtime.parse_cpus(bad)


def test_config_section_validated():
    cfg = hand_from_dict({"realtime": {"priority": 10, "cpus": "0-1", "gc_freeze": False}})
    assert (cfg.realtime.priority, cfg.realtime.cpus, cfg.realtime.gc_freeze) == (10, "0-1", False)
    assert hand_from_dict({}).realtime.priority == 0 and hand_from_dict({}).realtime.gc_freeze
    with pytest.raises(ConfigError, match="realtime.cpus"):
        hand_from_dict({"realtime": {"cpus": "one"}})
    with pytest.raises(ConfigError, match="realtime.priority"):
        hand_from_dict({"realtime": {"priority": 100}})


CHILD = r"""
import json, os, threading
from softhand import realtime
cpu = min(os.sched_getaffinity(0))
info = realtime.apply_scheduling(type("R", (), {"priority": 1, "cpus": str(cpu), "gc_freeze": True})())
seen = {}
def later():  # a thread started afterwards, as Zenoh's are once the session opens
    seen["policy"] = os.sched_getscheduler(0)
    seen["cpus"] = sorted(os.sched_getaffinity(0))
t = threading.Thread(target=later); t.start(); t.join()
print(json.dumps({"info": info, "seen": seen, "cpu": cpu, "fifo": os.SCHED_FIFO}))
"""


def test_threads_started_later_inherit_priority_and_cpus():
    """The reason apply_scheduling runs before the Zenoh session opens: new threads inherit both."""
    env = {k: v for k, v in os.environ.items() if k not in (realtime.ENV_PRIORITY, realtime.ENV_CPUS)}
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=30, env=env)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["seen"]["cpus"] == [r["cpu"]] and r["info"]["cpus"] == str(r["cpu"])
    if r["info"]["sched"] == "fifo:1":
        assert r["seen"]["policy"] == r["fifo"]
    else:  # no CAP_SYS_NICE here: refused, said so, and the process runs on at normal priority
        assert r["info"]["sched"].startswith("other (fifo:1 refused") and r["seen"]["policy"] != r["fifo"]


def test_after_startup_freezes_and_counts_collections():
    old, watch = gc.get_threshold(), None
    try:
        watch = realtime.after_startup(None)
        assert gc.get_freeze_count() > 0 and gc.get_threshold() == realtime.GC_THRESHOLDS
        gc.collect()
        assert watch.collections >= 1 and watch.info()["gc_pause_max_us"] > 0
    finally:
        if watch in gc.callbacks:
            gc.callbacks.remove(watch)
        gc.unfreeze()
        gc.set_threshold(*old)


def test_nice_and_priority_from_the_environment_accept_off_and_ignore_garbage(monkeypatch):
    """SOFTHAND_NICE=off (the launcher's and the multihost tests' way to say 'leave it') is 0, never a crash."""
    for text, want in (("off", 0), ("OFF", 0), ("", 0), ("5", 5), ("-3", -3), ("ten", 0)):
        monkeypatch.setenv(realtime.ENV_NICE, text)
        assert realtime.int_setting(None, "nice", realtime.ENV_NICE) == want, text
    monkeypatch.setenv(realtime.ENV_PRIORITY, "off")
    assert realtime.int_setting(None, "priority", realtime.ENV_PRIORITY) == 0
