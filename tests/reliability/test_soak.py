"""Soak: the full system at 60 Hz with the recorder, force target cycling every 3 s, 10 minutes.

No memory growth (RSS of every service from /proc every 5 s: least-squares slope after the
first fifth), no lost frames (board-io seq_gaps, state and duty seq continuity at a
subscriber, the recorder's sensor gaps and drops), the recording complete (`rerun rrd
verify`). CI-sized: `-m soak`. The hour-long run: `tools/reliability.py soak --minutes 60`.
"""

from __future__ import annotations

import json
import os

import pytest

from softhand.testing import soak as R

MINUTES = float(os.environ.get("SOFTHAND_SOAK_MINUTES", "10"))  # a shorter run to try the checks: 0.5
RSS_SLOPE_MAX_KB_PER_MIN = 200.0  # 12 MB/h: far above allocator noise, far below a leak per frame


@pytest.mark.soak
@pytest.mark.timeout(int(MINUTES * 60 + 180))
def test_soak_10_minutes(rig_factory, tmp_path):
    rrd = tmp_path / "soak.rrd"
    rig = rig_factory(record=str(rrd), proxy=False, truth_hz=100.0, max_on_s=2 * MINUTES * 60.0)
    res = R.run_soak(rig, MINUTES * 60.0)
    rig.close()
    ok, text = R.verify_rrd(rrd)
    print(json.dumps(res, indent=1, default=str))
    assert not res["launcher_events"], res["launcher_events"]
    # it measured something: every finger's states at the sensor rate (a soak that saw nothing must fail)
    want = 0.99 * 60 * res["seconds"]
    for i, n in res["states"].items():
        assert n >= want, f"finger {i}: {n} states in {res['seconds']} s, want >= {want:.0f} (0.99 x 60 Hz)"
    assert res["recorder"] is not None, "no status/recorder: the recorder never reported"
    assert res["recorder"].get("received", 0) > 0
    assert res["board_seq_gaps"] == 0, "board frames lost between the sim and board-io"
    assert not any(res["state_seq_gaps"].values()), f"finger states lost: {res['state_seq_gaps']}"
    assert not any(res["duty_seq_gaps"].values()), f"duties lost: {res['duty_seq_gaps']}"
    assert res["max_truth_duty_pct"] <= 85.0
    for name, r in res["rss_kb"].items():
        assert r["slope_kb_per_min"] < RSS_SLOPE_MAX_KB_PER_MIN, f"{name}: RSS grows {r['slope_kb_per_min']} kB/min"
    rec = res["recorder"] or {}
    assert rec.get("dropped", 0) == 0 and rec.get("sensor_seq_gaps", 0) == 0, rec
    assert ok, f"rerun rrd verify failed: {text}"
    # the recording itself, read back: every sensor frame of the run, in order, none lost or repeated
    from softhand_services.recorder.reader import read_recording

    rec_frames = read_recording(rrd, entities={"board/sensors"}, text=False).get("board/sensors", {})
    seqs = rec_frames.get("SensorFrame:seq", [])
    cont = R.seq_continuity(seqs)
    print("recording:", cont)
    assert cont["frames"] >= 0.99 * 60 * res["seconds"], f"{cont['frames']} sensor frames recorded"
    assert cont["lost"] == 0 and cont["backwards"] == 0, cont


def test_seq_continuity_counts_lost_and_repeated_frames():
    assert R.seq_continuity([5, 6, 7, 8]) == {"frames": 4, "lost": 0, "backwards": 0}
    assert R.seq_continuity([5, 6, 9, 10]) == {"frames": 4, "lost": 2, "backwards": 0}
    assert R.seq_continuity([5, 6, 6, 4, 5]) == {"frames": 5, "lost": 0, "backwards": 2}
    assert R.seq_continuity([]) == {"frames": 0, "lost": 0, "backwards": 0}
