"""An experiment's config and metrics become recording properties (from its results.json, on stop)."""

from __future__ import annotations

import json

import pytest
from rerun.chunk import RrdReader

pytestmark = pytest.mark.timeout(60)


def properties(path) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        rb = chunk.to_record_batch()
        ent = (rb.schema.metadata or {}).get(b"rerun:entity_path", b"").decode()
        if not ent.startswith("/__properties/"):
            continue
        d = out.setdefault(ent.rsplit("/", 1)[-1], {})
        for f, col in zip(rb.schema, rb.columns):
            comp = (f.metadata or {}).get(b"rerun:component", b"").decode()
            if comp and col.null_count < len(col):
                v = col.to_pylist()[-1]
                d[comp.split(":")[-1]] = v[0] if isinstance(v, list) and len(v) == 1 else v
    return out


def test_config_and_metrics_are_recording_properties(stack_factory, bus, tmp_path):
    res = tmp_path / "results.json"
    res.write_text(json.dumps({"experiment": "contact-switch", "complete": True, "seed": 7,
                               "args": {"reps": 2, "finger": 3, "sim": True},
                               "config": {"rates": {"sensor_hz": 60, "control_hz": 60.0}, "hand": {"id": "x"}},
                               "metrics": {"overshoot_n": 0.25, "settle_s": [0.5, 0.75], "law": "positional-pct"},
                               "hand_ran": {"board_sensor_rate_hz": 60}}))
    path = tmp_path / "p.rrd"
    st = stack_factory(services=["recorder"], sim=False, record=str(path), restart=False,
                       recorder_args=["--properties-from", str(res)])
    bus().wait_running()
    st.stop()
    p = properties(path)
    assert p["config"]["rates.sensor_hz"] == 60 and p["config"]["hand.id"] == "x", p
    assert p["metrics"]["overshoot_n"] == 0.25 and p["metrics"]["settle_s"] == [0.5, 0.75]
    assert p["metrics"]["law"] == "positional-pct"
    assert p["experiment"]["experiment"] == "contact-switch" and p["experiment"]["seed"] == 7
    assert p["hand_ran"]["board_sensor_rate_hz"] == 60
    assert p["args"]["reps"] == 2 and p["args"]["finger"] == 3  # the experiment's typed config
