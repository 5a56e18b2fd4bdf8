"""hardness on the simulated hand: the spray can is rigid, the woolly hat soft."""

from __future__ import annotations

import json
import os
import uuid

import pytest

from softhand.experiment_config import ExperimentConfig
from softhand_services.supervisor.experiments import all as all_exp
from softhand_services.supervisor.experiments import hardness as hd


def test_deflection_matches_sim_geometry():
    from softhand_services.sim_board.physics import contact_bend_deg

    for bend in (20.0, 45.0, 72.0, 100.0):
        d = hd.deflection_mm(bend, 90.0)
        assert abs(contact_bend_deg(d, 90.0) - bend) < 0.01


@pytest.fixture(scope="module")
def hand(tmp_path_factory, sim_models):
    root = tmp_path_factory.mktemp("hd")
    sim_models(root / "cal", profile="ideal")  # models of the same plant: no quick calibration over the bus
    os.environ.setdefault("SOFTHAND_RUNTIME_DIR", str(root / "run"))
    # the exact first model: its contact-duty band (36-60 %) was derived on it. On the realistic plant the
    # woolly hat's first touch stays below the FSR's actuation (0.2 N over the strip, half the load on it)
    # until well past 40 %, and on some seeds only after the ramp (reported as 0 %): a finding, not a pass
    base = ExperimentConfig(hand_id="t" + uuid.uuid4().hex[:10], calibration_dir=str(root / "cal"), sim=True,
                              yes=True, log="WARNING", sim_profile="ideal")
    with all_exp.private_hand(base, root, "test") as extra:
        yield root, base, extra


def _run(root, base, extra, seed, **kw):
    out = root / f"seed{seed}"
    a = all_exp.experiment_args(base, "hardness", out, seed=seed, duration_scale=0.5, **extra, **kw)
    r = all_exp.run_one("hardness", a)
    assert r["rc"] == 0, r.get("error")
    return json.loads((out / "results.json").read_text())["metrics"], out


def _check_right(m, out):
    objs = m["objects"]
    assert objs["spray-can"]["class"] == "rigid", objs
    assert objs["woolly-hat"]["class"] == "soft", objs
    assert m["correct"] is True
    for v in objs.values():  # placed to be touched at about 40 % duty
        # commanded duty when contact was detected: 40 % plus the ramp rate times the pneumatic lag
        assert v["contact_duty_pct"] is not None and 36 <= v["contact_duty_pct"] <= 60, v
    assert (out / "hardness.png").exists() and (out / "report.md").exists()


@pytest.mark.timeout(120)
def test_hardness_right_on_the_sim(hand):
    _check_right(*_run(*hand, 1))


@pytest.mark.extended
@pytest.mark.timeout(120)
def test_hardness_right_on_another_seed(hand):
    """The same on a second seed (other object draws and noise): CI's second step; ten seeds are -m slow."""
    _check_right(*_run(*hand, 2))


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_hardness_ten_seeds(hand):
    root, base, extra = hand
    wrong = []
    for seed in range(10, 20):
        m, _ = _run(root, base, extra, seed)
        if not m["correct"]:
            wrong.append((seed, m["objects"]))
    assert not wrong
