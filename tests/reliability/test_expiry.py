"""Commands that expire, end to end (issue 15 items 5 and 7): a SIGKILLed supervisor vents within
its lease + 250 ms, and a replayed command moves nothing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from softhand.contract import FingerCmd, FingerControl, Keys, SimTruth
from softhand.testing import wait_until

pytestmark = pytest.mark.timeout(120)

SERVICES = ["sim-board", "board-io", "force-estimator", "finger-controller"]

# a supervisor that drives every finger at 30 % duty (leased, as every experiment does), then waits
SUPERVISOR = """
import sys, time
from softhand.experiment_config import StepResponseConfig
from softhand_services.supervisor.framework import Supervisor
sup = Supervisor(StepResponseConfig(endpoint=sys.argv[1], hand_id=sys.argv[2]), "lease-test")
for i in (1, 2, 3):
    sup.command(i, "duty", duty_pct=30.0)
print("commanded", flush=True)
while True:  # an experiment re-commands a finger that went idle on its own (e.g. a stale-state vent under load)
    time.sleep(0.5)
    for i in (1, 2, 3):
        c = sup._latest.get(("control", i))
        if c is not None and c.mode == "idle":
            sup.command(i, "duty", duty_pct=30.0)
"""


class Truths:
    def __init__(self, session, keys: Keys):
        self.items: list[tuple[float, SimTruth]] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.sim_truth, self._on)

    def _on(self, sample):
        m = SimTruth.decode(sample.payload.to_bytes())
        with self.lock:
            self.items.append((time.time(), m))

    def after(self, t: float) -> list[tuple[float, SimTruth]]:
        with self.lock:
            return [(tt, m) for tt, m in self.items if tt > t]


def _lease_s() -> float:
    from softhand_services.supervisor.framework import LEASE_S

    return LEASE_S


def test_sigkilled_supervisor_mid_grasp_vents_within_lease(stack_factory, session, endpoint, hand_id):
    stack_factory(services=SERVICES)
    keys = Keys(hand_id)
    truths = Truths(session(), keys)
    sup = subprocess.Popen([sys.executable, "-c", SUPERVISOR, endpoint, hand_id], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        t_start = time.time()
        wait_until(lambda: [m for _, m in truths.after(t_start) if min(m.duty_pct) > 25.0], 30,
                   what="every valve at 30 % under the supervisor's leased command")
        time.sleep(2.5 * _lease_s())  # through several renewals
        # kill it while every valve is open (now, or once it re-commanded after a vent of its own)
        wait_until(lambda: (lambda r: r and min(r[-1][1].duty_pct) > 25.0)(truths.after(time.time() - 0.1)), 10,
                   what="every valve open before the kill")
        t_kill = time.time()
        os.killpg(sup.pid, signal.SIGKILL)
        sup.wait(10)
        hit = wait_until(lambda: [(t, m) for t, m in truths.after(t_kill) if max(m.duty_pct) == 0.0], 5,
                         what="every valve vented after the supervisor died")[0]
        dt = hit[1].t_ns / 1e9 - t_kill
        print(f"supervisor SIGKILL -> all valves vented: {dt * 1000:.0f} ms (lease {_lease_s():g} s)")
        assert dt <= _lease_s() + 0.25
        # and they stay vented (nobody renews, a renewal would be refused)
        time.sleep(0.5)
        late = truths.after(hit[0])
        assert late and all(max(m.duty_pct) == 0.0 for _, m in late)
    finally:
        if sup.poll() is None:
            os.killpg(sup.pid, signal.SIGKILL)
            sup.wait(10)


def test_replayed_and_old_commands_move_nothing(stack_factory, session, endpoint, hand_id):
    stack_factory(services=SERVICES)
    keys = Keys(hand_id)
    s = session()
    truths = Truths(s, keys)
    controls: list[FingerControl] = []
    s.declare_subscriber(keys.control(1), lambda smp: controls.append(FingerControl.decode(smp.payload.to_bytes())))
    pub = s.declare_publisher(keys.cmd(1))
    wait_until(lambda: truths.after(0), 20, what="sim/truth")
    # fresh state at the controller (an active command is refused before it)
    wait_until(lambda: controls and controls[-1].fault == "" and controls[-1].seq > 0, 20, what="fresh state")
    seq = time.time_ns() // 1000
    recorded = FingerCmd("duty", duty_pct=20.0, source="lab", seq=seq, issued_ns=time.time_ns())
    pub.put(recorded.encode())
    wait_until(lambda: [m for _, m in truths.after(0) if m.duty_pct[0] > 15.0], 10, what="finger 1 at 20 %")
    pub.put(FingerCmd("idle", source="lab", seq=seq + 1, issued_ns=time.time_ns()).encode())
    t_idle = time.time()
    wait_until(lambda: [m for _, m in truths.after(t_idle) if m.duty_pct[0] == 0.0], 10, what="finger 1 idle")
    n_rej = controls[-1].cmds_rejected
    # the recorded command, replayed at once (seq not above) and later (too old): rejected, nothing moves
    pub.put(recorded.encode())
    old = FingerCmd("duty", duty_pct=20.0, source="other", seq=1, issued_ns=time.time_ns() - 10_000_000_000)
    pub.put(old.encode())
    t_replay = time.time()
    wait_until(lambda: controls[-1].cmds_rejected >= n_rej + 2, 5, what="both replays rejected")
    time.sleep(0.5)
    assert all(m.duty_pct[0] == 0.0 for _, m in truths.after(t_replay))
