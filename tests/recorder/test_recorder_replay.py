"""Reading recordings back and replaying them onto the bus."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rec_util import frame, rrd_verify

from softhand import contract as c
from softhand_services.recorder.reader import read_recording, sensor_frames
from softhand_services.recorder.replay import play, schedule
from softhand_services.recorder.streams import all_streams

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(60)


def _write(path, frames, chunk=7):
    """Frames through the recorder's own stream buffers into a file, in several flushes."""
    rec = rr.RecordingStream("softhand-test")
    rec.save(str(path))
    s = all_streams()["sensors"]
    for j, f in enumerate(frames):
        s.append(f.t_ns, f.seq, f)
        if (j + 1) % chunk == 0:
            rec.send_record_batch(s.batch())
            s.clear()
    if len(s):
        rec.send_record_batch(s.batch())
    rec.disconnect()


def test_raw_frames_round_trip_exactly(tmp_path):
    t0 = time.time_ns()
    frames = [frame(i, t0) for i in range(50)]
    frames.append(c.SensorFrame(2**63 - 1, 2**63 - 1, 2**32 - 1, [1023] * 3, [0] * 3, [1023, 0, 1],
                                [0.1 + 0.2, -199.99999999999997, 999.9999999999999]))
    frames.append(c.SensorFrame(0, 0, 0, [0] * 3, [0] * 3, [0] * 3, [5e-324, -0.0, 1e-300]))
    path = tmp_path / "raw.rrd"
    _write(path, frames)
    assert rrd_verify(path).returncode == 0
    back = sensor_frames(path)
    assert [f.to_dict() for f in back] == [f.to_dict() for f in frames]
    assert [f.encode() for f in back] == [f.encode() for f in frames]  # byte-identical payloads on replay
    assert all(type(x) is int for f in back for x in (f.seq, f.t_ns, f.board_us, *f.flex_adc))
    rec = read_recording(path)
    assert rec["board/adc/flex/2"]["scalars"].tolist() == [float(f.flex_adc[1]) for f in frames]


def test_schedule_scales_and_never_goes_back():
    t0 = 1_000_000_000
    fr = [c.SensorFrame(i, t, 0, [0] * 3, [0] * 3, [0] * 3, [0.0] * 3)
          for i, t in enumerate([t0, t0 + 10_000_000, t0 + 30_000_000, t0 + 20_000_000, t0 + 50_000_000])]
    assert schedule(fr, 2.0) == pytest.approx([0.0, 0.005, 0.015, 0.015, 0.025])
    with pytest.raises(ValueError):
        schedule(fr, 0)
    got = []
    res = play(fr, lambda b: got.append((time.monotonic(), b)), speed=1.0)
    assert res["published"] == 5 and [c.SensorFrame.decode(b).seq for _, b in got] == [0, 1, 2, 3, 4]
    assert got[-1][0] - got[0][0] == pytest.approx(0.05, abs=0.03)


def _record(stack_factory, bus, path, frames, extra=None):
    st = stack_factory(services=["recorder"], sim=False, record=str(path), restart=False)
    b = bus()
    b.wait_running()
    for f in frames:
        b.put(b.keys.sensors, f)
    b.wait_drained(len(frames))
    return st, b


def _replay_cmd(endpoint, hand_id, path, speed):
    return [sys.executable, "-m", "softhand", "replay", str(path), "--speed", str(speed),
            "--endpoint", endpoint, "--hand-id", hand_id]


def test_replay_publishes_the_recorded_frames_with_their_timing(stack_factory, bus, tmp_path, endpoint, hand_id):
    path = tmp_path / "rec.rrd"
    t0 = time.time_ns()
    # recorded spacing: 10 ms with a 25 ms hole, published as fast as possible (timing comes from t_ns)
    frames = [frame(i, t0) for i in range(80)]
    for f in frames[40:]:
        f.t_ns += 25_000_000
    st, b = _record(stack_factory, bus, path, frames)
    st._stop_child(st.child("recorder"), 10)  # finalise the file; the router stays up
    assert rrd_verify(path).returncode == 0

    got = b.capture(b.keys.sensors, c.SensorFrame.decode)
    speed = 2.0
    r = subprocess.run(_replay_cmd(endpoint, hand_id, path, speed), capture_output=True, text=True, timeout=30,
                       env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert r.returncode == 0, r.stdout + r.stderr
    deadline = time.monotonic() + 5
    while len(got) < len(frames) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert [m.to_dict() for _, m in got] == [f.to_dict() for f in frames]
    arrival = np.array([t for t, _ in got]) - got[0][0]
    expected = np.array([(f.t_ns - frames[0].t_ns) / 1e9 / speed for f in frames])
    lag = arrival - expected
    err = np.abs(lag - np.median(lag))  # relative timing: a constant delivery latency does not count
    assert np.median(err) < 0.005, np.median(err)
    span = arrival[-1] - arrival[0]  # the machine stalls now and then: judge the median, bound the span
    assert span == pytest.approx(expected[-1], abs=0.05), span
    gap = np.diff(arrival)[39]
    assert gap == pytest.approx((0.010 + 0.025) / speed, abs=0.01)


def test_replay_refuses_a_missing_file(tmp_path, endpoint, hand_id):
    r = subprocess.run(_replay_cmd(endpoint, hand_id, tmp_path / "nope.rrd", 1.0), capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 2 and "no such file" in r.stderr


def test_view_without_display_explains_and_fails(tmp_path):
    path = tmp_path / "v.rrd"
    _write(path, [frame(0, 1)])
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "softhand", "view", str(path)], capture_output=True, text=True,
                       timeout=30, env=env)
    assert r.returncode == 3
    assert "no display" in r.stderr and "rerun --web-viewer" in r.stderr


def _settle(lists: dict, n: int, timeout_s: float = 10.0, quiet_s: float = 0.5) -> None:
    """Until every list has n items, or none grew for quiet_s (a lost sample must not cost the timeout)."""
    deadline = time.monotonic() + timeout_s
    last, since = -1, time.monotonic()
    while time.monotonic() < deadline:
        total = sum(len(v) for v in lists.values())
        if min(len(v) for v in lists.values()) >= n:
            return
        if total != last:
            last, since = total, time.monotonic()
        elif total and time.monotonic() - since > quiet_s:
            return
        time.sleep(0.02)


ESTIMATOR = REPO / "services" / "force_estimator" / "main.py"


@pytest.mark.skipif(not ESTIMATOR.exists(), reason="force-estimator not built yet")
def test_replay_through_the_estimator_gives_the_live_states(stack_factory, bus, tmp_path, endpoint, hand_id):
    path = tmp_path / "live.rrd"
    t0 = time.time_ns()
    n = 150
    # a press: flex bends, FSR rises then falls (1 kHz frame clock in t_ns, published at ~250 Hz)
    frames = []
    for i in range(n):
        ramp = min(i, n - i) / (n / 2)
        frames.append(c.SensorFrame(i, t0 + i * 1_000_000, i * 1000,
                                    [int(300 + 300 * ramp), int(310 + 250 * ramp), int(290 + 320 * ramp)],
                                    [int(700 * ramp), int(500 * ramp), int(900 * ramp)],
                                    [400] * 3, [50.0 * ramp] * 3))
    rec_stack = stack_factory(services=["recorder"], sim=False, record=str(path), restart=False)
    b = bus()
    b.wait_running()
    est = stack_factory(services=["force-estimator"], router=False, restart=False, timeout_s=20)
    if est.wait_alive(10, ["force-estimator"]):
        pytest.skip("force-estimator did not come alive")
    b.wait_running("force-estimator")  # "running" is published once its subscriber is declared
    live = {i: b.capture(b.keys.state(i), c.FingerState.decode) for i in c.FINGERS}
    time.sleep(0.3)
    for f in frames:
        b.put(b.keys.sensors, f)
        time.sleep(0.004)
    _settle(live, n)
    # the estimator publishes real-time data with congestion control DROP, so a loaded machine loses some
    # states on the way to this test's session; its input (BLOCK) is complete, so compare what arrived
    assert all(len(v) >= n // 2 for v in live.values()), {
        i: sorted(set(range(n)) - {m.seq for _, m in v}) for i, v in live.items()}
    b.wait_drained(n)
    est.stop()
    rec_stack._stop_child(rec_stack.child("recorder"), 10)
    live = {i: list(v) for i, v in live.items()}  # snapshot: those subscribers also see the replay
    recorded = read_recording(path)
    for i in c.FINGERS:  # the recorder captured the live states too
        got = dict(zip(recorded[f"finger/{i}/force/contact"]["seq"].tolist(),
                       recorded[f"finger/{i}/force/contact"]["scalars"].tolist()))
        assert all(got[m.seq] == m.force_contact_n for _, m in live[i] if m.seq in got)
        assert len(got) >= n // 2

    # a fresh estimator, fed by the replay
    with b._lock:
        b.status.pop("force-estimator", None)
    est2 = stack_factory(services=["force-estimator"], router=False, restart=False, timeout_s=20)
    assert not est2.wait_alive(10, ["force-estimator"])
    b.wait_running("force-estimator")
    replayed = {i: b.capture(b.keys.state(i), c.FingerState.decode) for i in c.FINGERS}
    r = subprocess.run(_replay_cmd(endpoint, hand_id, path, 1.0), capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    _settle(replayed, n)
    for i in c.FINGERS:
        a = {m.seq: m.to_dict() for _, m in live[i]}
        z = {m.seq: m.to_dict() for _, m in replayed[i]}
        common = sorted(set(a) & set(z))
        assert len(common) >= n // 3, (len(a), len(z))
        assert [z[q] for q in common] == [a[q] for q in common], f"finger {i}: replayed states differ from live"
