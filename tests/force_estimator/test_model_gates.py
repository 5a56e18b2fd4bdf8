"""Model quality gates (issue 15.3) in the estimator's file watcher and in `softhand calibrate`.

Each gate has a test that fails without it: a model breaking it is refused with an error naming
the file and the gate, counted, and the model in use (or none) is kept.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from softhand import force_models as FM
from softhand.config import load_hand
from softhand.fitting import fit_internal_force, load_model, save_model
from softhand_services.force_estimator.models import ModelWatcher
from softhand_services.supervisor.experiments import calibration as CAL


def model(finger=1, **over):
    b = np.linspace(0.0, 100.0, 400)
    m = fit_internal_force(b, 0.004 * b + 2e-5 * b ** 2, 4).to_model(finger, "test")
    d = m.to_dict()
    d.update(over)
    return type(m).from_dict(d)


GATES = FM.Gates()

BAD = {
    "r2": {"r2": -1e9},
    "samples": {"n": 5},
    "residual": {"residual_std_n": 2.0},
    "internal-force": {"degree": 0, "coeffs": [1e9], "bic": [0.0]},
}


@pytest.mark.parametrize("gate", sorted(BAD))
def test_watcher_refuses_a_model_failing_a_gate_and_keeps_the_previous(tmp_path, gate):
    path = tmp_path / "finger1.json"
    got = []
    w = ModelWatcher({1: path}, lambda f, m: got.append(m), GATES)
    good = model()
    save_model(good, path)
    assert w.poll() == [1] and got == [good]
    save_model(model(**BAD[gate]), path)
    assert w.poll() == []  # refused, never crashes
    slot = w.slots[1]
    assert got == [good] and slot.model == good
    assert str(path) in slot.error and f"{gate}:" in slot.error and "quality gate" in slot.error
    assert slot.errors == 1 and slot.rejected == 1 and slot.file_state == "bad"


def test_watcher_without_any_model_stays_without(tmp_path):
    path = tmp_path / "finger2.json"
    save_model(model(2, **BAD["internal-force"]), path)
    got = []
    w = ModelWatcher({2: path}, lambda f, m: got.append(m), GATES)
    w.poll()
    assert got == [] and w.slots[2].model is None and w.slots[2].rejected == 1


def synthetic(seed=1):
    rng = np.random.default_rng(seed)
    up = np.linspace(0.0, 90.0, 100)
    b = np.concatenate([np.concatenate([up, up[::-1]]) for _ in range(8)])
    return {1: (b, 0.5 * (b / 90.0) ** 1.7 + rng.normal(0, 0.005, b.size))}


@pytest.fixture
def cfg(tmp_path):
    c = load_hand()
    c.estimator.calibration_dir = str(tmp_path / "cal")
    return c


def test_calibrate_installs_the_chosen_family_keeps_a_backup_and_every_candidate(cfg):
    data = synthetic()
    fits = CAL.fit_all(data, cfg.estimator.max_degree)
    cands = CAL.fit_candidates(cfg, data)
    assert set(cands[1]) == {"paper", "branches", "conductance", "conductance-branches"}
    path = cfg.calibration_path(1)
    p1 = CAL.write_models(cfg, fits, "first", cands)
    first = path.read_text()
    assert p1[1][1].family_name == FM.choose(cands[1])
    for fam in cands[1]:
        assert load_model(CAL.candidate_path(path, fam), 1).family_name == fam
    assert not CAL.backup_path(path).exists()
    CAL.write_models(cfg, fits, "second", cands)
    assert CAL.backup_path(path).read_text() == first  # the previous model, kept
    assert json.loads(path.read_text())["source"] == "second"


def test_calibrate_refuses_a_model_below_the_r2_floor_and_leaves_the_previous(cfg):
    data = synthetic()
    fits = CAL.fit_all(data, cfg.estimator.max_degree)
    cands = CAL.fit_candidates(cfg, data)
    CAL.write_models(cfg, fits, "good", cands)
    before = cfg.calibration_path(1).read_text()
    cfg.estimator.model_r2_min = 0.99999999  # no noisy fit reaches this
    with pytest.raises(FM.ModelRejected, match=r"finger1\.json.*quality gates.*r2:"):
        CAL.write_models(cfg, fits, "bad", cands)
    assert cfg.calibration_path(1).read_text() == before


def test_calibrate_falls_back_to_a_family_that_passes(cfg):
    """auto: when the best family fails a gate, the next one by held-out error that passes is installed."""
    data = synthetic()
    fits = CAL.fit_all(data, cfg.estimator.max_degree)
    cands = CAL.fit_candidates(cfg, data)
    best = FM.choose(cands[1])
    cands[1][best].gain = 5.0  # outside the gain gate
    p = CAL.write_models(cfg, fits, "x", cands)
    assert p[1][1].family_name != best
    assert FM.check_gates(p[1][1], FM.Gates.from_config(cfg.estimator)) == []


def test_calibrate_leaves_out_a_family_the_model_file_cannot_hold(cfg):
    """A full-size run fitted an F_i share of -13.7 (ill-conditioned: in free space the strip reads almost
    nothing), outside CalibrationModel's declared range: that family is left out with its reason, and the
    calibration still installs the best family that is a valid model (it used to raise and install nothing)."""
    data = synthetic()
    fits = CAL.fit_all(data, cfg.estimator.max_degree)
    cands = CAL.fit_candidates(cfg, data)
    best = FM.choose(cands[1])
    cands[1][best].internal_gain = -13.75
    p = CAL.write_models(cfg, fits, "x", cands)
    assert p[1][1].family_name != best
    assert not CAL.candidate_path(cfg.calibration_path(1), best).exists()
