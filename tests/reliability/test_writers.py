"""One writer per finger, and nothing outlives its launcher (issue 15, items 4 and 6)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from softhand.contract import BoardStatus, FingerCmd, FingerDuty, Keys, SimTruth
from softhand.testing import wait_until

pytestmark = pytest.mark.timeout(90)


def _pids_of(hand_id: str) -> list[int]:
    """Every process whose command line names this test's hand id."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
            state = (d / "stat").read_text().split(") ", 1)[1][0]
        except OSError:
            continue
        if state != "Z" and hand_id.encode() in cmd:
            out.append(int(d.name))
    return out


def test_a_second_controller_for_a_finger_refuses_to_start(stack_factory, endpoint, hand_id, runtime_dir):
    st = stack_factory(services=["sim-board", "board-io", "force-estimator", "finger-controller"])
    argv = st.child("finger-controller-2").argv
    t0 = time.monotonic()
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60, env=dict(os.environ))
    print(f"duplicate finger-controller-2: exit {r.returncode} after {time.monotonic() - t0:.2f} s")
    assert r.returncode == 3, (r.returncode, r.stderr[-2000:])
    assert "already held" in r.stderr
    # the original still runs, unrestarted
    assert st.child("finger-controller-2").proc.poll() is None
    assert not [e for e in st.events if e[1] == "finger-controller-2"]


def test_services_die_with_a_sigkilled_launcher(endpoint, hand_id, runtime_dir, tmp_path):
    up = subprocess.Popen([sys.executable, "-m", "softhand", "up", "--sim", "--endpoint", endpoint,
                           "--hand-id", hand_id, "--calibration-dir", str(tmp_path / "cal"),
                           "--services", "sim-board,board-io,finger-controller"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        # router + sim-board + board-io + 3 controllers, all up
        wait_until(lambda: len(_pids_of(hand_id)) >= 7, 40, what="the launcher and its 6 services")
        children = [p for p in _pids_of(hand_id) if p != up.pid]
        time.sleep(1.0)
        os.kill(up.pid, signal.SIGKILL)
        up.wait(10)
        t0 = time.monotonic()
        wait_until(lambda: not [p for p in children if p in _pids_of(hand_id)], 15,
                   what="every service gone after the launcher was SIGKILLed")
        print(f"{len(children)} services gone {time.monotonic() - t0:.2f} s after SIGKILL of the launcher")
    finally:
        for p in _pids_of(hand_id):
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass


class _Watch:
    """sim/truth, board/status and finger 1's duty samples (with their source info), as they arrive."""

    def __init__(self, s, keys: Keys):
        import threading

        self.lock = threading.Lock()
        self.truth: list[SimTruth] = []
        self.board: list[BoardStatus] = []
        self.duties: list[tuple[bytes, object, FingerDuty]] = []
        self.subs = [s.declare_subscriber(keys.sim_truth, lambda m: self._add(self.truth, SimTruth, m)),
                     s.declare_subscriber(keys.board_status, lambda m: self._add(self.board, BoardStatus, m)),
                     s.declare_subscriber(keys.duty(1), self._on_duty)]

    def _add(self, lst, cls, sample):
        m = cls.decode(sample.payload.to_bytes())
        with self.lock:
            lst.append(m)

    def _on_duty(self, sample):
        raw = sample.payload.to_bytes()
        with self.lock:
            self.duties.append((raw, sample.source_info, FingerDuty.decode(raw)))

    def truth_after(self, t_ns: int) -> list[SimTruth]:
        with self.lock:
            return [m for m in self.truth if m.t_ns > t_ns]


@pytest.mark.extended
def test_a_duty_from_a_second_publisher_or_replayed_is_never_applied(stack_factory, session, hand_id):
    """Only the session holding alive/finger-controller-1 writes finger 1, each duty newer than the last:
    a stray publisher (unstamped), a second "controller" (stamped with its own session) and a replay of
    the controller's own open duty (its bytes and source info) are refused, counted, and move nothing."""
    import zenoh

    stack_factory(services=["sim-board", "board-io", "force-estimator", "finger-controller"])
    keys = Keys(hand_id)
    s = session()
    w = _Watch(s, keys)
    cmd = s.declare_publisher(keys.cmd(1))
    wait_until(lambda: w.truth and w.board and w.duties, 20, what="truth, board status, finger 1's duties")
    # record one of the controller's own duties while it drives the valve at 30 %
    wait_until(lambda: (cmd.put(FingerCmd("duty", duty_pct=30.0, source="t").encode()) or True) and
               [d for d in w.truth_after(0) if d.duty_pct[0] > 25.0], 20, interval_s=0.3, what="finger 1 at 30 %")
    with w.lock:
        rec_raw, rec_si, rec = next((r, si, d) for r, si, d in reversed(w.duties) if d.duty_pct == 30.0)
    assert rec_si is not None, "the controller's duties carry no source info"
    cmd.put(FingerCmd("idle", source="t").encode())
    t_idle = time.time_ns()
    wait_until(lambda: [d for d in w.truth_after(t_idle) if d.duty_pct[0] == 0.0], 10, what="finger 1 vented")
    time.sleep(0.2)  # the idle controller's 0 duties re-arm finger 1 at board-io and at the board
    n0 = w.board[-1].writer_rejected
    stray = s.declare_publisher(keys.duty(1))
    t0 = time.time_ns()
    sent = 0
    for k in range(100):  # 1 s at 100 Hz, between the controller's 50 ms keep-alives
        now = time.time_ns()
        d = FingerDuty(1, rec.seq + 10_000 + k, now, 60.0, "duty", now).encode()
        if k % 3 == 0:
            stray.put(d)  # a stray tool
        elif k % 3 == 1:
            stray.put(d, source_info=zenoh.SourceInfo(stray.id, k))  # a second controller, its own session
        else:
            stray.put(rec_raw, source_info=rec_si)  # the controller's own duty replayed, source forged
        sent += 1
        time.sleep(0.01)
    time.sleep(0.3)
    opened = [m.duty_pct[0] for m in w.truth_after(t0) if m.duty_pct[0] > 0.0]
    print(f"{sent} foreign duties on finger 1: valve open in {len(opened)} truth samples")
    assert not opened, f"finger 1 opened to {max(opened)} % by a duty not from its controller"
    wait_until(lambda: w.board[-1].writer_rejected >= n0 + sent, 5, what=f"{sent} foreign duties counted")
