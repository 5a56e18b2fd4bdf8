"""Reliability harness: a three-finger grasp on the sim, fault injection, vent timing, bus observation.

Used by tests/reliability/test_*.py and by tools/reliability.py (`from softhand.testing import
harness`). Everything runs as real processes on loopback through softhand.launcher.Stack.

Measurement of a vent: the fault is injected at wall time t0 (time.time_ns() just before the
signal); sim/truth carries the wall time of each physics report (t_ns) and the duty the sim's
valves apply. The vent time is reported as an interval: `lo` = last truth sample after t0 that
still shows an affected valve open, `hi` = the first one showing all affected valves at 0. The
resolution is the truth period (the fault runs use truth_hz = 500: 2 ms).
"""

from __future__ import annotations

import collections
import statistics
import threading
import time
from pathlib import Path

from softhand.bus import typed_subscriber
from softhand.config import DEPLOY_DIR, REPO_ROOT
from softhand.contract import (
    FINGERS,
    BoardStatus,
    FingerCmd,
    FingerControl,
    FingerDuty,
    FingerState,
    Keys,
    ServiceStatus,
    SimScene,
    SimTruth,
)
from softhand.topics import TOPICS

REPO = REPO_ROOT
SIM_HAND = DEPLOY_DIR / "hands" / "sim.toml"
VENT_BOUND_MS = 250.0
STOPCONT_S = 0.5  # stopcont faults: SIGSTOP, then SIGCONT this much later (shorter than the ~1 s lease)
HOLD_CHECK_S = 1.0  # peer_holds faults: the valves must stay open this long after the fault (lease ~1 s)
GRASP = {1: 1.0, 2: 1.0, 3: 2.0}  # the paper's grasp: finger 3 at 2 N, fingers 1 and 2 at 1 N
GRASP_DISTANCE_MM = [6.0, 6.0, 6.0]


def hand_file(dst_dir: Path, truth_hz: float = 500.0, sensor_hz: int | None = None, port: str | None = None,
              board_watchdog_ms: float | None = None, max_on_s: float | None = None,
              limits: dict | None = None) -> Path:
    """deploy/hands/sim.toml with absolute paths, a faster sim/truth (finer vent timing) and
    optionally board-io's serial port (the pty proxy) and the board watchdog changed."""
    text = SIM_HAND.read_text()
    text = text.replace('scene = "../scenes/default.toml"', f'scene = "{REPO / "deploy/scenes/default.toml"}"')
    text = text.replace('calibration_dir = "../../var/calibration/sim"',
                        f'calibration_dir = "{dst_dir / "calibration"}"')
    text = text.replace("truth_hz = 100.0", f"truth_hz = {float(truth_hz)}")
    if sensor_hz:
        text = text.replace("sensor_hz = 60 ", f"sensor_hz = {int(sensor_hz)} ")
    if port:
        text = text.replace('port = "sim" ', f'port = "{port}" ')
        assert f'port = "{port}"' in text
    if board_watchdog_ms:
        text = text.replace("board_watchdog_ms = 200 ", f"board_watchdog_ms = {int(board_watchdog_ms)} ")
        assert f"board_watchdog_ms = {int(board_watchdog_ms)} " in text
    if max_on_s:  # a soak holds force for its whole length: the board's on-time trip would end it
        text = text.replace("max_on_s = 600.0 ", f"max_on_s = {float(max_on_s)} ")
        assert f"max_on_s = {float(max_on_s)} " in text
    assert f"truth_hz = {float(truth_hz)}" in text
    for k, v in (limits or {}).items():  # further [limits] keys (e.g. frozen_s for the sensor-fault tests)
        text = text.replace("[limits]\n", f"[limits]\n{k} = {v!r}\n", 1)
    p = Path(dst_dir) / "reliability-hand.toml"
    p.write_text(text)
    return p


class Rig:
    """Router + every service (real processes) + a pty proxy under board-io + an observer session."""

    def __init__(self, endpoint: str, hand_id: str, workdir: Path, out=None, record: str | None = None,
                 proxy: bool = True, truth_hz: float = 500.0, sensor_hz: int | None = None,
                 board_watchdog_ms: float | None = None, max_restarts: int = 50, stack_factory=None,
                 max_on_s: float | None = None, limits: dict | None = None):
        from softhand.config import sim_pty_link

        self.endpoint, self.hand_id, self.workdir = endpoint, hand_id, Path(workdir)
        self.proxy = None
        port = None
        if proxy:
            from .ptyproxy import PtyProxy

            down = self.workdir / "board-io.pty"
            self.proxy = PtyProxy(sim_pty_link(hand_id, endpoint), down)
            port = str(down)
        self.hand = hand_file(self.workdir, truth_hz, sensor_hz, port, board_watchdog_ms, max_on_s, limits)
        kw = dict(hand_file=str(self.hand), record=record, max_restarts=max_restarts)
        if stack_factory is not None:
            self.stack = stack_factory(**kw)
        else:
            from softhand.launcher import Stack

            self.stack = Stack(endpoint, hand_id=hand_id, calibration_dir=str(self.workdir / "calibration"),
                               out=out, **kw).start()
        self._own_stack = stack_factory is None
        from softhand.bus import open_session

        self.session = open_session(endpoint, "client", wait_s=15.0)
        self.obs = Observer(self.session, hand_id)

    def close(self) -> None:
        # the services first (they vent and exit whatever happens to this process's sessions next)
        try:
            if self._own_stack:
                self.stack.stop()
        finally:
            try:
                if self.proxy is not None:
                    self.proxy.close()
            finally:
                self.obs.close()
                self.session.close()


class Observer:
    """A client session's view of the hand: truth, states, duties, controls, statuses."""

    def __init__(self, session, hand_id: str, keep: int = 20000):
        self.s = session
        self.k = Keys(hand_id)
        self.lock = threading.Lock()
        self.truth: collections.deque[tuple[float, SimTruth]] = collections.deque(maxlen=keep)
        self.control: dict[int, collections.deque] = {i: collections.deque(maxlen=2000) for i in FINGERS}
        self.status: dict[str, ServiceStatus] = {}
        self.board_status: BoardStatus | None = None
        self.board_status_hist: collections.deque[tuple[float, BoardStatus]] = collections.deque(maxlen=2000)
        # sequence continuity at this subscriber (counts only; no per-sample storage)
        self.n_states = {i: 0 for i in FINGERS}
        self.state_gaps = {i: 0 for i in FINGERS}
        self.state_backwards = {i: 0 for i in FINGERS}
        self._last_state_seq: dict[int, int] = {}
        self.n_duties = {i: 0 for i in FINGERS}
        self.duty_gaps = {i: 0 for i in FINGERS}
        self._last_duty_seq: dict[int, int] = {}
        self.last_state_t: dict[int, float] = {}
        self.state_times: dict[int, collections.deque] = {i: collections.deque(maxlen=4000) for i in FINGERS}
        self.max_truth_duty = [0.0, 0.0, 0.0]
        self.decode_errors = 0
        self.pubs_cmd = {i: session.declare_publisher(self.k.cmd(i)) for i in FINGERS}
        self.pub_scene = session.declare_publisher(self.k.sim_scene)
        self._subs = [typed_subscriber(session, topic, hand_id, cb, self._bad) for topic, cb in (
            (TOPICS.sim_truth, self._on_truth), (TOPICS.finger_state, self._on_state),
            (TOPICS.finger_duty, self._on_duty), (TOPICS.finger_control, self._on_control),
            (TOPICS.status, self._on_status), (TOPICS.board_status, self._on_board_status))]
        self._scene_id = 100

    # ------------------------------------------------------------ callbacks
    def _bad(self, _key: str, _err: Exception) -> None:
        """A payload the contract rejects (garbage injected by a flood test lands here): counted."""
        self.decode_errors += 1

    def _on_truth(self, m: SimTruth) -> None:
        with self.lock:
            self.truth.append((time.monotonic(), m))
            for j in range(3):
                if m.duty_pct[j] > self.max_truth_duty[j]:
                    self.max_truth_duty[j] = m.duty_pct[j]

    def _on_state(self, m: FingerState) -> None:
        i = m.finger
        now = time.monotonic()
        with self.lock:
            self.n_states[i] += 1
            last = self._last_state_seq.get(i)
            if last is not None:
                if m.seq > last + 1:
                    self.state_gaps[i] += m.seq - last - 1
                elif m.seq <= last:
                    self.state_backwards[i] += 1
            self._last_state_seq[i] = m.seq
            self.last_state_t[i] = now
            self.state_times[i].append(now)

    def _on_duty(self, m: FingerDuty) -> None:
        i = m.finger
        with self.lock:
            self.n_duties[i] += 1
            if m.seq:  # 0 = open loop / no state yet; repeats (keep-alive, commands) are fine
                last = self._last_duty_seq.get(i)
                if last is not None and m.seq > last + 1:
                    self.duty_gaps[i] += m.seq - last - 1
                if last is None or m.seq > last:
                    self._last_duty_seq[i] = m.seq

    def _on_control(self, m: FingerControl) -> None:
        with self.lock:
            self.control[m.finger].append((time.monotonic(), m))

    def _on_status(self, m: ServiceStatus) -> None:
        with self.lock:
            self.status[m.service] = m

    def _on_board_status(self, m: BoardStatus) -> None:
        with self.lock:
            self.board_status = m
            self.board_status_hist.append((time.monotonic(), m))

    # ------------------------------------------------------------ commands
    def cmd(self, i: int, mode: str, **kw) -> None:
        self.pubs_cmd[i].put(FingerCmd(mode, source="reliability", **kw).encode())

    def scene(self, obj: str, distance_mm=None) -> int:
        self._scene_id += 1
        self.pub_scene.put(SimScene(obj, distance_mm, 7, self._scene_id).encode())
        return self._scene_id

    # ------------------------------------------------------------ queries
    def last_truth(self) -> SimTruth | None:
        with self.lock:
            return self.truth[-1][1] if self.truth else None

    def truth_since(self, t_ns: int) -> list[SimTruth]:
        with self.lock:
            return [m for _, m in self.truth if m.t_ns >= t_ns]

    def controls_since(self, i: int, mono: float) -> list[FingerControl]:
        with self.lock:
            return [m for t, m in self.control[i] if t >= mono]

    def counter(self, service: str, name: str, default=0):
        with self.lock:
            st = self.status.get(service)
        return default if st is None else st.counters.get(name, default)

    def snapshot(self) -> dict:
        with self.lock:
            return {
                "n_states": dict(self.n_states), "state_gaps": dict(self.state_gaps),
                "state_backwards": dict(self.state_backwards), "n_duties": dict(self.n_duties),
                "duty_gaps": dict(self.duty_gaps), "max_truth_duty": list(self.max_truth_duty),
                "decode_errors": self.decode_errors,
            }

    def close(self):
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass


def poll(pred, timeout_s: float, interval_s: float = 0.005):
    """Poll pred until truthy (returned) or the deadline (None)."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() >= deadline:
            return None
        time.sleep(interval_s)


# ------------------------------------------------------------------ grasp


def command_grasp(obs: Observer, forces: dict[int, float] = GRASP) -> None:
    for i, f in forces.items():
        obs.cmd(i, "force", target_n=f)


def grasp_holding(obs: Observer, forces: dict[int, float] = GRASP, window_s: float = 0.3, tol_n: float = 0.25):
    """Every finger in force mode, valve open (truth duty > 0) and the mean error over the last
    window within tol_n (the controller controls on the estimate; uncalibrated: F_i = 0)."""
    tr = obs.last_truth()
    if tr is None or any(tr.duty_pct[i - 1] <= 0.0 for i in forces):
        return False
    since = time.monotonic() - window_s
    for i, f in forces.items():
        cs = obs.controls_since(i, since)
        if len(cs) < 5 or any(c.mode != "force" or c.fault for c in cs):
            return False
        err = statistics.fmean(c.error_n for c in cs)
        if abs(err) > tol_n:
            return False
    return True


def establish_grasp(obs: Observer, forces: dict[int, float] = GRASP, timeout_s: float = 20.0) -> float:
    """Place the spray can, command the grasp, wait until it holds; returns seconds it took."""
    t0 = time.monotonic()
    placed = False
    for _ in range(20):  # a service's token can be visible before its subscribers are: repeat
        sid = obs.scene("spray-can", GRASP_DISTANCE_MM)
        if poll(lambda: (obs.last_truth() is not None and obs.last_truth().scene_id == sid), 0.5):
            placed = True
            break
    if not placed:
        raise AssertionError("sim/scene (spray-can) did not take effect")
    if recommand(obs, forces, timeout_s) is None:
        raise AssertionError(f"the grasp {forces} does not hold after {timeout_s:.0f} s")
    return time.monotonic() - t0


def recommand(obs: Observer, forces: dict[int, float] = GRASP, timeout_s: float = 20.0) -> float | None:
    """reset + force once, then wait; the force command is re-sent (never another reset, which would
    restart the integrator) to a finger that is not in force mode, e.g. a controller that rejected it
    as stale-state while it restarted. Seconds until holding, or None."""
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    for i in forces:
        obs.cmd(i, "reset")
    command_grasp(obs, forces)
    while time.monotonic() < deadline:
        if poll(lambda: grasp_holding(obs, forces), min(1.0, max(0.0, deadline - time.monotonic()))):
            return time.monotonic() - t0
        for i, f in forces.items():
            cs = obs.controls_since(i, time.monotonic() - 0.3)
            if not cs or cs[-1].mode != "force" or cs[-1].fault:
                if cs and cs[-1].fault:
                    obs.cmd(i, "reset")
                obs.cmd(i, "force", target_n=f)
    return None


