"""`softhand demo` end to end: one private simulated hand, every experiment, REPRODUCTION.md."""

from __future__ import annotations

import json
import time

import pytest

from softhand.experiment_config import DemoConfig
from softhand_services.supervisor import demo as demo_mod


def _args(tmp_path, hand_id, **kw):
    return DemoConfig(**{"out": str(tmp_path / "demo"), "seed": 1, "hand_id": hand_id, "log": "WARNING", **kw})


def _check(root, parts):
    rep = (root / "REPRODUCTION.md").read_text()
    assert "| paper | paper value | project | difference |" in rep
    for name in parts:
        doc = json.loads((root / name / "results.json").read_text())
        assert doc["complete"] is True, (name, doc.get("error"))
        assert (root / name / "report.md").exists()
    return rep


@pytest.mark.extended
@pytest.mark.timeout(170)
def test_reduced_demo(tmp_path, runtime_dir, hand_id):
    """The demo's whole path with the smallest safe-grasp (1 object, 1 set-point, 1 trial)."""
    t0 = time.monotonic()
    rc = demo_mod.demo(_args(tmp_path, hand_id, objects="paper-cup", forces="2", trials=1))
    wall = time.monotonic() - t0
    assert rc == 0
    rep = _check(tmp_path / "demo", ("calibration", "estimation-accuracy", "step-response", "contact-switch",
                                     "safe-grasp", "hardness"))
    assert "Table I (project)" in rep
    print(f"reduced demo wall time {wall:.1f} s")


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_full_demo_under_three_minutes(tmp_path, runtime_dir, hand_id):
    t0 = time.monotonic()
    rc = demo_mod.demo(_args(tmp_path, hand_id))
    wall = time.monotonic() - t0
    assert rc == 0
    _check(tmp_path / "demo", ("calibration", "estimation-accuracy", "step-response", "contact-switch",
                               "safe-grasp", "hardness"))
    print(f"demo wall time {wall:.1f} s")
    assert wall < 180, wall
