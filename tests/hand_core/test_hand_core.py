"""hand-core (docs/decisions/0025): the control chain as one process on a real bus, the sim-board on a pty.

Same topics and tokens as the separate processes; the safety chain whole: a foreign writer is refused,
and a killed or stalled hand-core leaves the board's own watchdog to vent."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest
import zenoh

from softhand.bus import live_services
from softhand.contract import FingerDuty, Keys
from softhand.registry import HAND_SERVICES
from softhand.testing import wait_until
from softhand.testing.rig import Observer, establish_grasp

pytestmark = pytest.mark.timeout(90)

WATCHDOG_S = 0.2  # limits.board_watchdog_ms of deploy/hands/sim.toml
SLACK_S = 0.15  # sim/truth at 100 Hz + this test's wake-up on a loaded machine


def _vented_after(obs: Observer, t_ns: int, finger: int = 1):
    """The first sim/truth at or after t_ns with the finger's valve shut, or None."""
    return next((m for m in obs.truth_since(t_ns) if m.duty_pct[finger - 1] == 0.0), None)


def _stray_duties(s, keys: Keys, n: int = 30, pct: float = 60.0) -> int:
    """A second writer for finger 1: its own session, stamped (as a second controller would be), no token."""
    pub = s.declare_publisher(keys.duty(1))
    try:
        for k in range(n):
            now = time.time_ns()
            pub.put(FingerDuty(1, 10**9 + k, now, pct, "duty", now).encode(),
                    source_info=zenoh.SourceInfo(pub.id, k + 1))
            time.sleep(0.01)
    finally:
        pub.undeclare()
    return n


def test_colocated_chain_drives_refuses_a_second_writer_and_vents_when_killed(stack_factory, session, hand_id):
    st = stack_factory(services=["sim-board", "hand-core"], restart=False)
    assert [c.name for c in st.children] == ["router", "sim-board", "hand-core"]
    s = session()
    keys = Keys(hand_id)
    assert set(HAND_SERVICES) <= set(live_services(s, keys)), "hand-core holds every node's token"
    obs = Observer(s, hand_id)
    try:
        wait_until(lambda: (obs.cmd(1, "duty", duty_pct=30.0) or True) and obs.last_truth() is not None
                   and obs.last_truth().duty_pct[0] > 25.0, 20, interval_s=0.3, what="finger 1 at 30 % through hand-core")
        wait_until(lambda: obs.board_status is not None and obs.board_status.writer_rejected == 0, 5,
                   what="board status")
        t0 = time.time_ns()
        sent = _stray_duties(s, keys)
        opened = [m.duty_pct[0] for m in obs.truth_since(t0) if m.duty_pct[0] > 35.0]
        assert not opened, f"a foreign duty moved finger 1 to {max(opened)} %"
        wait_until(lambda: obs.board_status.writer_rejected >= sent, 5, what=f"{sent} foreign duties refused")
        assert obs.last_truth().duty_pct[0] > 25.0, "the chain's own duty still applies"
        proc = st.child("hand-core").proc
        t_kill = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        hit = wait_until(lambda: _vented_after(obs, t_kill), 3, what="the sim-board's watchdog vents")
        dt = (hit.t_ns - t_kill) / 1e9
        print(f"killed hand-core: vented after {dt * 1e3:.0f} ms (sim/truth stamp)")
        assert dt < WATCHDOG_S + SLACK_S
    finally:
        obs.close()


@pytest.mark.extended
@pytest.mark.parametrize("hop", ["direct", "session"])
def test_colocated_chain_reaches_and_holds_a_force(stack_factory, session, hand_id, hop, monkeypatch):
    monkeypatch.setenv("SOFTHAND_COLOCATE_HOP", hop)
    st = stack_factory(colocate=True, restart=False)
    assert "hand-core" in [c.name for c in st.children] and "board-io" not in [c.name for c in st.children]
    s = session()
    obs = Observer(s, hand_id)
    try:
        took = establish_grasp(obs, timeout_s=30.0)
        print(f"hop {hop}: grasp holding after {took:.1f} s")
        time.sleep(1.0)
        from softhand.testing.rig import grasp_holding

        assert grasp_holding(obs, window_s=0.8), "the grasp did not hold for a second"
        assert obs.status["board-io"].info.get("hop") == hop
        assert obs.counter("finger-controller-1", "stale_vents") == 0
    finally:
        obs.close()


@pytest.mark.extended
def test_a_stalled_hand_core_vents_and_a_second_controller_refuses_to_start(stack_factory, session, hand_id):
    st = stack_factory(services=["sim-board", "hand-core"], restart=False)
    s = session()
    obs = Observer(s, hand_id)
    try:
        # a second finger-controller-2 process: refused (its token is held by hand-core's node)
        argv = [a for a in st.child("hand-core").argv]
        argv[argv.index("hand-core")] = "finger-controller"
        r = subprocess.run(argv + ["--finger", "2"], capture_output=True, text=True, timeout=60, env=dict(os.environ))
        assert r.returncode == 3 and "already held" in r.stderr, (r.returncode, r.stderr[-2000:])
        wait_until(lambda: (obs.cmd(1, "duty", duty_pct=30.0) or True) and obs.last_truth() is not None
                   and obs.last_truth().duty_pct[0] > 25.0, 20, interval_s=0.3, what="finger 1 at 30 %")
        proc = st.child("hand-core").proc
        t_stop = time.time_ns()
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            hit = wait_until(lambda: _vented_after(obs, t_stop), 3, what="the sim-board's watchdog vents")
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        dt = (hit.t_ns - t_stop) / 1e9
        print(f"stalled hand-core: vented after {dt * 1e3:.0f} ms")
        assert dt < WATCHDOG_S + SLACK_S
    finally:
        obs.close()


def _thread_policies(pid: int) -> dict[str, set[int]]:
    """OS thread name -> the scheduling policies of the threads with that name (hand-core names its own)."""
    out: dict[str, set[int]] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = open(f"/proc/{pid}/task/{tid}/comm").read().strip()
            out.setdefault(name, set()).add(os.sched_getscheduler(int(tid)))
        except (FileNotFoundError, ProcessLookupError):
            continue  # a thread that ended meanwhile
    return out


def test_hand_core_takes_the_priority_after_start_up_on_every_thread(stack_factory, session, hand_id, monkeypatch):
    """Decision 0030: hand-core starts up at normal priority and then puts every thread it has (Zenoh's too)
    at `[realtime] priority`; the nodes' threads, started afterwards, inherit it. Every thread that takes the
    GIL is at the chain's priority, so none can stall the chain by being preempted while it holds the GIL."""
    monkeypatch.setenv("SOFTHAND_RT_PRIORITY", "1")
    st = stack_factory(services=["sim-board", "hand-core"], restart=False)
    s = session()
    obs = Observer(s, hand_id)
    try:
        wait_until(lambda: all("sched" in getattr(obs.status.get(n), "info", {}) for n in ("board-io", "force-estimator")),
                   10, what="the statuses of board-io and force-estimator")
        sched = obs.status["board-io"].info["sched"]
        assert obs.status["force-estimator"].info["sched"] == sched
        pol = _thread_policies(st.child("hand-core").proc.pid)
        assert {"board-io-serial", "board-io", "controller-1", "controller-3", "force-estimator"} <= set(pol), pol
        want = os.SCHED_FIFO if sched == "fifo:1" else os.SCHED_OTHER
        if sched != "fifo:1":  # no CAP_SYS_NICE here: refused and said so, and nothing runs at real-time priority
            assert sched.startswith("other (fifo:1 refused"), sched
        wrong = {n: p for n, p in pol.items() if p != {want}}
        assert not wrong, f"threads not at {sched}: {wrong}"
    finally:
        obs.close()
