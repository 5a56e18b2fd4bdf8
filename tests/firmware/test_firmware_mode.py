"""The whole stack on the real firmware: `softhand up --sim --board firmware` (issue 20).

sim-board runs the FCB firmware in simavr (services/sim_board/firmware_board.py) with
the simulator's physics on its pins; board-io, the estimator and the controllers are
the real processes on a real bus, with deploy/hands/fcb-sim.toml. One stack for the
whole test (it takes ~1 min on a quiet 2-core machine, most of it the experiments).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import statistics
import threading
import time

import pytest
from fcb_sim import missing_tools

from softhand import contract as C
from softhand.config import DEPLOY_DIR, load_hand
from softhand.experiment_config import ExperimentConfig
from softhand.testing import wait_until

FCB = DEPLOY_DIR / "hands" / "fcb.toml"
FCB_SIM = DEPLOY_DIR / "hands" / "fcb-sim.toml"
_missing = missing_tools()


def test_fcb_sim_hand_is_the_fcb_hand_but_port_and_calibration():
    """The firmware mode runs board-io with the real board's config: only the port differs
    (and the calibration folder, so a simulated calibration never replaces the real hand's)."""
    real, sim = load_hand(FCB), load_hand(FCB_SIM)
    assert sim.serial.port == "sim" and real.serial.port != "sim"
    assert sim.estimator.calibration_dir != real.estimator.calibration_dir
    sim.serial.port = real.serial.port
    sim.estimator.calibration_dir = real.estimator.calibration_dir
    a, b = dataclasses.asdict(real), dataclasses.asdict(sim)
    diff = sorted(k for k in set(a) | set(b) if k != "source" and a.get(k) != b.get(k))  # source: the file path
    assert diff == [], diff


class Truth:
    """Every sim/truth message with its arrival time."""

    def __init__(self, session, keys):
        self.items: list[tuple[float, C.SimTruth]] = []
        self.lock = threading.Lock()
        self.on_next = None  # callback(index, message) run once, in Zenoh's thread, on the next message
        self.sub = session.declare_subscriber(keys.sim_truth, self._on)

    def _on(self, sample):
        m = C.SimTruth.decode(sample.payload.to_bytes())
        with self.lock:
            self.items.append((time.monotonic(), m))
            act, self.on_next = self.on_next, None
        if act is not None:
            act(len(self.items) - 1, m)

    def wait(self, pred, timeout: float, start: int = 0) -> tuple[int, C.SimTruth] | None:
        deadline = time.monotonic() + timeout
        i = start
        while time.monotonic() < deadline:
            with self.lock:
                items = list(self.items)
            while i < len(items):
                if pred(items[i][1]):
                    return i, items[i][1]
                i += 1
            time.sleep(0.01)
        return None


def _sensor_window(session, keys, seconds: float):
    frames, lock = [], threading.Lock()

    def on(sample):
        with lock:
            frames.append(C.SensorFrame.decode(sample.payload.to_bytes()))

    sub = session.declare_subscriber(keys.sensors, on)
    time.sleep(seconds)
    sub.undeclare()
    with lock:
        return list(frames)


@pytest.mark.firmware
@pytest.mark.skipif(_missing is not None, reason=_missing or "")
@pytest.mark.timeout(300)
def test_whole_stack_on_the_firmware(fw_build, stack_factory, endpoint, hand_id, session, tmp_path):
    from softhand_services.supervisor.experiments import all as all_exp

    cal = tmp_path / "cal"
    cal.mkdir()
    st = stack_factory(hand_file=str(FCB_SIM), board="firmware", restart=False, calibration_dir=cal, timeout_s=40.0)
    keys = C.Keys(hand_id)
    s = session()
    truth = Truth(s, keys)

    # -- the firmware's sensor stream through board-io: rate on the board clock, no seq gap
    frames = []
    for _attempt in range(3):  # a stall of this shared machine may cost a window; one must be clean
        frames = _sensor_window(s, keys, 2.0)
        assert len(frames) > 20, f"{len(frames)} sensor frames in 2 s"
        pairs = list(zip(frames, frames[1:]))
        gaps = [b.seq - a.seq for a, b in pairs if b.seq - a.seq != 1]
        periods = sorted((b.board_us - a.board_us) & 0xFFFFFFFF for a, b in pairs if b.seq - a.seq == 1)
        board_hz = 1e6 / statistics.median(periods)
        # a hole in board time with consecutive seq: board-io reconnected (its SensorFrame.seq restarts
        # contiguous), e.g. after pyserial's write timeout on a stalled host
        holes = [x for x in periods if x > 1.5 * statistics.median(periods)]
        print(f"\nfirmware mode: {len(frames)} sensor frames in 2 s, {board_hz:.2f} Hz on the board clock, "
              f"seq steps != 1: {gaps}, holes in board time (us): {holes}")
        assert board_hz == pytest.approx(60.0, rel=0.01)  # the firmware's own clock: exact, load or not
        # the wall rate is the host's: simavr is throttled to the wall clock, yet a machine loaded far past
        # its 2 cores slows it down (docs/sim.md, real time); here it only has to show a live stream
        if not gaps and not holes and len(frames) >= 0.5 * 2.0 * 60:
            break
    else:
        raise AssertionError(f"no clean window of sensor frames in 3 ({gaps}, {holes}, {len(frames)} frames)")

    # -- contact switch to 2.5 N, on the hand's gains
    base = ExperimentConfig(hand=str(FCB_SIM), hand_id=hand_id, calibration_dir=str(cal), seed=3, yes=True,
                            log="WARNING", endpoint=endpoint, sim=False)
    # (the experiment repeats a repetition the controllers vented on a stall; a machine loaded far past its
    # 2 cores can exhaust those retries: one more whole run then, which must succeed)
    for attempt in range(2):
        # reset_faults: a repetition that latched a vent (an approach pinned at the duty cap) is this test's to
        # clear before the next run, as `experiment all` does between its parts
        a = all_exp.experiment_args(base, "contact-switch", tmp_path / f"cs{attempt}", reps=1, duration_scale=0.3,
                                    gains="sim", reset_faults=True)
        r = all_exp.run_one("contact-switch", a)
        if r["rc"] == 0 or "ControllerVented" not in str(r.get("error")):
            break
        print(f"contact-switch attempt {attempt + 1}: {r.get('error')}")
    assert r["rc"] == 0, r.get("error")
    m = r["metrics"]
    pm = m["profiles"]["sim"]
    print(f"contact-switch on the firmware: switched {pm.get('switched_all')}, contact {m.get('contact_time_s')} s, "
          f"settling {m.get('settling_time_s')} s, RMS {m.get('rms_error_n')} N, overshoot {m.get('overshoot_n')} N")
    assert pm["switched_all"] and 0.2 < m["contact_time_s"] < 5.0
    for k in ("settling_time_s", "rms_error_n", "overshoot_n", "duty_range_pct"):
        assert k in m, k
    assert m["rms_error_n"] is not None and m["rms_error_n"] < 0.35

    # -- a short safe grasp of the plastic cup: the three fingers settle on 1 N / 0.5 N / 0.5 N, lift, shake.
    # Not 1.5 N: half the plastic cups yield below it (Table I on the sim: deformed 50 % [24, 76] at 1.5 N, squeeze
    # 1.43 N; 0 % [0, 28] at 1 N), and a yielding cup holds finger 3 just short of its set-point (CI 2026-12-16: both
    # trials "deformed, target not reached" at 1.485 N); 2 N pinned finger 3 at the 85 % duty cap for some cups.
    # This trial's cup (seed 3) is a weak one: it deforms at 1 N too, but only once the squeeze is past 1 N
    # (1.006-1.084 N in 9 runs, 8 of them reached on the first trial).
    # A controller's stale-state vent (this shared machine stalling > 100 ms) lifts an unsettled grasp (up to 3 trials):
    # another trial then, and one of them must reach the target
    for attempt in range(3):
        a = all_exp.experiment_args(base, "safe-grasp", tmp_path / f"sg{attempt}", objects="plastic-cup", forces="1",
                                    trials=1, duration_scale=0.3, baseline="none", seed=3 + attempt, reset_faults=True)
        r = all_exp.run_one("safe-grasp", a)
        assert r["rc"] == 0, r.get("error")
        row = r["metrics"]["table"][0]
        print(f"safe-grasp on the firmware (attempt {attempt + 1}): {row}")
        assert (row["object"], row["target_n"], row["trials"]) == ("plastic-cup", 1.0, 1)
        assert {"dropped_pct", "deformed_pct", "broken_pct"} <= set(row)
        if row["reached_pct"] == 100.0:
            break
    assert row["reached_pct"] == 100.0, "no safe grasp reached its set-point in 3 trials"
    assert 0.8 <= row["max_squeeze_mean_n"] <= 2.0, row  # the squeeze max(F3, F1 + F2) near the 1 N set-point

    # -- kill board-io: the firmware's own watchdog vents every valve, seen on the pins in sim/truth
    cmd_pub = [s.declare_publisher(keys.cmd(i)) for i in C.FINGERS]
    last = {}  # the latest finger/<i>/control and board/status: what a finger that never opens was latched on
    watch = [s.declare_subscriber(k, lambda smp, k=k: last.__setitem__(k, smp.payload.to_bytes()))
             for k in [*(keys.control(i) for i in C.FINGERS), keys.board_status]]
    # reset, then idle: the experiments above may leave a latch (a plausibility fault in a controller, a
    # board-io hold after a stall); an operator resets it, and board-io re-arms a finger on its controller's 0.
    # Commanded again while not open (a stale-state vent on a stalled machine idles a controller)
    for mode in ("reset", "idle"):
        for p in cmd_pub:
            p.put(C.FingerCmd(mode=mode, source="test").encode())
        time.sleep(0.3)
    hit = None
    for _ in range(10):
        n0 = len(truth.items)
        for p in cmd_pub:
            p.put(C.FingerCmd(mode="duty", duty_pct=30.0, source="test").encode())
        hit = truth.wait(lambda t: all(d > 25.0 for d in t.duty_pct), 1.0, n0)
        if hit is not None:
            break
    if hit is None:
        ctl = [C.FingerControl.decode(last[keys.control(i)]) for i in C.FINGERS if keys.control(i) in last]
        bs = C.BoardStatus.decode(last[keys.board_status]) if keys.board_status in last else None
        raise AssertionError(f"valves never opened: {truth.items[-1:]}; controllers "
                             f"{[(c.finger, c.mode, c.fault, c.event) for c in ctl]}; board-io "
                             f"{bs and (bs.held, bs.board_trip, bs.sensor_fault, bs.sensor_fault_reason)}")
    for w in watch:
        w.undeclare()
    time.sleep(0.3)
    with truth.lock:
        assert any(t.valve_pin != [0, 0, 0] for _, t in truth.items[hit[0]:]), "sim/truth shows no pin high"
    # kill as a truth arrives (in the subscriber's own thread): its sim time is a lower bound of the board
    # time at the kill (so the measured vent time can only come out long, never short), by the bus latency
    # plus the MCU's lead over the physics (<= 10 ms)
    killed = {}
    pid = st.child("board-io").proc.pid

    def kill(i, m):
        os.kill(pid, signal.SIGKILL)
        killed.update(i=i, sim=m.sim_time_s)

    truth.on_next = kill
    deadline = time.monotonic() + 3.0
    while not killed and time.monotonic() < deadline:
        time.sleep(0.01)
    assert killed, "sim/truth stopped"
    k_before, sim_before = killed["i"], killed["sim"]
    for p in cmd_pub:
        p.undeclare()
    # the physics applies the pins' duty over the last PWM period: 0 one period (33.28 ms) after the last fall
    duty = truth.wait(lambda t: all(d == 0.0 for d in t.duty_pct), 3.0, k_before)
    assert duty is not None, f"the physics never saw a vent after board-io died: {truth.items[-1:]}"
    with truth.lock:
        seen = [t for _, t in truth.items[k_before:duty[0] + 1]]
    # pins at 30 % are low 70 % of each period: the vent is the first sample after the last one with a pin
    # high (an upper bound of the pin's fall, by at most one 10 ms truth period)
    last_high = max((j for j, t in enumerate(seen) if any(t.valve_pin)), default=-1)
    assert 0 <= last_high < len(seen) - 1, [t.valve_pin for t in seen]
    vent_ms = (seen[last_high + 1].sim_time_s - sim_before) * 1000.0
    duty_ms = (duty[1].sim_time_s - sim_before) * 1000.0
    print(f"board-io killed -> every valve pin low for good after {vent_ms:.1f} ms of board time, applied duty 0 "
          f"after {duty_ms:.1f} ms (sim/truth at 100 Hz)")
    assert vent_ms <= 250.0
    assert duty_ms <= 250.0 + 33.3
    # and it was the firmware's watchdog latching the vent: the pins stay low
    time.sleep(0.3)
    with truth.lock:
        after = [t for _, t in truth.items[duty[0]:]]
    assert all(t.valve_pin == [0, 0, 0] for t in after) and after[-1].duty_pct == [0.0, 0.0, 0.0]
    truth.sub.undeclare()


def test_board_option_reaches_sim_board(monkeypatch):
    """`--board firmware` on up/experiment/demo: the fcb-sim hand by default, and sim-board alone gets the flag."""
    from softhand.cli import build_parser
    from softhand.cli import with_defaults as _defaults
    from softhand.launcher import Stack

    monkeypatch.delenv("SOFTHAND_HAND", raising=False)
    for argv in (["up", "--board", "firmware"], ["experiment", "safe-grasp", "--sim", "--board", "firmware"],
                 ["demo", "--board", "firmware"], ["calibrate", "--sim", "--board", "firmware"]):
        a = _defaults(build_parser().parse_args(argv))
        assert a.board == "firmware" and a.hand == str(FCB_SIM), argv
    a = _defaults(build_parser().parse_args(["run", "sim-board", "--board", "firmware", "--hand", "x.toml"]))
    assert a.board == "firmware" and a.hand == "x.toml"
    assert _defaults(build_parser().parse_args(["up"])).board == "python"
    st = Stack("tcp/127.0.0.1:1", hand_id="h", board="firmware", router=False)
    argv = {c.name: c.argv for c in st.children}
    sb = argv["sim-board"]
    assert sb[sb.index("--board") + 1] == "firmware"
    assert all("--board" not in v for k, v in argv.items() if k != "sim-board")


@pytest.mark.firmware
@pytest.mark.extended
@pytest.mark.skipif(_missing is not None, reason=_missing or "")
@pytest.mark.timeout(180)
def test_the_firmware_trips_on_a_shorted_pressure_sensor(fw_build, stack_factory, hand_id, session, tmp_path):
    """sim/action sensor-fault through the firmware board: the shorted sensor reads the rail on the MCU's ADC,
    the firmware's own over-pressure trip vents the finger and latches it until reset (CLEAR), also after
    the sensor is mended (issue 15)."""
    stack_factory(hand_file=str(FCB_SIM), board="firmware", restart=False, calibration_dir=tmp_path / "cal",
                  timeout_s=40.0, services=["sim-board", "board-io", "force-estimator", "finger-controller"])
    keys = C.Keys(hand_id)
    s = session()
    truth = Truth(s, keys)
    boards: list[C.BoardStatus] = []
    s.declare_subscriber(keys.board_status, lambda m: boards.append(C.BoardStatus.decode(m.payload.to_bytes())))
    cmd = s.declare_publisher(keys.cmd(2))
    act = s.declare_publisher(keys.sim_action)

    def open_finger(timeout_s=20.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:  # re-sent: a controller rejects it until its state is fresh
            n0 = len(truth.items)
            cmd.put(C.FingerCmd("duty", duty_pct=30.0, source="test").encode())
            if truth.wait(lambda t: t.duty_pct[1] > 25.0, 1.0, n0) is not None:
                return
        raise AssertionError("finger 2 never opened")

    open_finger()
    n0 = len(truth.items)
    t0 = time.time_ns()
    act.put(C.SimAction("sensor-fault", finger=2, sensor="pressure", fault="short").encode())
    hit = truth.wait(lambda t: t.duty_pct[1] == 0.0, 3.0, n0)
    assert hit is not None, "finger 2 never vented"
    vent_ms = (hit[1].t_ns - t0) / 1e6
    wait_until(lambda: boards and boards[-1].board_trip[1] & 1, 3, what="the board's over-pressure trip on finger 2")
    print(f"firmware: pressure sensor shorted -> finger 2 vented after {vent_ms:.0f} ms (10 x 10 ms checks), "
          f"board_trip {boards[-1].board_trip}")
    assert vent_ms <= 100 + 250  # the trip's own 100 ms, then the vent
    time.sleep(0.5)
    act.put(C.SimAction("sensor-fault", finger=2, fault="clear").encode())
    time.sleep(0.7)
    with truth.lock:
        after = [t for _, t in truth.items[hit[0]:]]
    assert all(t.duty_pct[1] == 0.0 for t in after), "the valve re-opened before reset (the trip did not latch)"
    assert boards[-1].board_trip[1] & 1
    cmd.put(C.FingerCmd("reset", source="test").encode())
    wait_until(lambda: boards[-1].board_trip[1] == 0, 5, what="CLEAR on reset")
    open_finger()
    cmd.put(C.FingerCmd("idle", source="test").encode())
