"""Shared fixtures: every test gets its own Zenoh port and hand id (key prefix)."""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import pytest

from softhand.testing import LogBuffer, free_port

REPO = Path(__file__).resolve().parents[1]


def pytest_configure(config):
    """The secure bus needs credentials: one private folder per test run, inherited by every child process.

    Tests that feed a service fake data (sensor frames, duties, states) open their sessions as the
    test-only `harness` identity, which may put anything; services and CLI children keep their own.
    """
    from softhand import security

    made = not os.environ.get(security.CREDS_ENV)
    d = security.use_private_harness_credentials()
    config._softhand_keys_dir = str(d) if made else None


def pytest_unconfigure(config):
    import shutil

    d = getattr(config, "_softhand_keys_dir", None)
    if d:
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def hand_id() -> str:
    return "t" + uuid.uuid4().hex[:10]


@pytest.fixture
def runtime_dir(tmp_path, monkeypatch) -> Path:
    d = tmp_path / "run"
    d.mkdir()
    monkeypatch.setenv("SOFTHAND_RUNTIME_DIR", str(d))
    return d


@pytest.fixture
def stack_factory(endpoint, hand_id, runtime_dir, tmp_path):
    """Start real processes (router + services) on this test's own port and prefix."""
    from softhand.launcher import Stack

    stacks = []

    def make(services=None, sim=True, record=None, calibration_dir=None, timeout_s=30.0, **kw):
        logs = LogBuffer()
        st = Stack(endpoint, hand_id=hand_id, sim=sim, record=record, services=services,
                   calibration_dir=str(calibration_dir or tmp_path / "calibration"), out=logs, **kw)
        st.logs = logs
        stacks.append(st)
        st.start(timeout_s=timeout_s)
        return st

    yield make
    for st in stacks:
        st.stop()


@pytest.fixture(scope="session")
def sim_models(tmp_path_factory):
    """Install internal-force models of the simulated hand into a calibration dir: `sim_models(dst, profile)`.

    Fitted once per run in one process on the same physics (softhand_services.sim_board.grasp_loop), so an
    experiment on the sim finds its models and skips the quick calibration over the bus (about 8 s a run on 2
    cores, and on a loaded machine its ramps can lose frames). kind "quick": what a quick calibration installs
    (every family's candidate on free-space ramps and returns, the one chosen on held-out error, the same
    quality gates: supervisor.experiments.calibration). kind "paper": the paper's polynomial on the loading
    ramps (what the adaptive-grasp tests were tuned with). The models are not the bus calibration's: the
    ramps here are slower (the safe-grasp short run missed its 1 N target with them, so it calibrates over the
    bus); calibration over the bus stays covered by test_calibration, estimation-accuracy, safe-grasp and the
    firmware run.
    """
    import shutil

    made: dict[tuple[str, str], Path] = {}

    def fit(profile: str, kind: str) -> Path:
        from softhand.config import load_hand
        from softhand.fitting import save_model
        from softhand_services.sim_board.grasp_loop import GraspLoop
        from softhand_services.supervisor.experiments.calibration import fit_all, fit_candidates, write_models

        d = tmp_path_factory.mktemp(f"sim-models-{profile}-{kind}")
        cfg = load_hand()
        cfg.estimator.calibration_dir = str(d)
        if kind == "paper":
            lp = GraspLoop(seed=3, profile=profile, hand_cfg=cfg)
            lp.calibrate(ramps=3)
            for i in (1, 2, 3):
                save_model(lp.est.model(i), d / f"finger{i}.json")
            return d
        lp = GraspLoop(seed=1, profile=profile, hand_cfg=cfg)
        lp.calibrate(ramps=3, unloading=True)  # the whole cycle, as a quick calibration captures it
        data = lp.calibration_data
        write_models(cfg, fit_all(data, cfg.estimator.max_degree),
                     f"tests: {len(data[3][0])} free-space readings in one process", fit_candidates(cfg, data))
        return d

    def install(dst, profile: str = "realistic", fingers=(1, 2, 3), kind: str = "quick") -> Path:
        if (profile, kind) not in made:
            made[(profile, kind)] = fit(profile, kind)
        src, dst = made[(profile, kind)], Path(dst)
        (dst / "candidates").mkdir(parents=True, exist_ok=True)
        for i in fingers:
            shutil.copy(src / f"finger{i}.json", dst / f"finger{i}.json")
            for c in src.glob(f"candidates/finger{i}.*.json"):
                shutil.copy(c, dst / "candidates" / c.name)
        return dst

    return install


@pytest.fixture
def session(endpoint):
    """A plain client session on the test's bus (the router must be started by the test)."""
    from softhand.bus import open_session

    sessions = []

    def make():
        s = open_session(endpoint, "client", wait_s=15.0)
        sessions.append(s)
        return s

    yield make
    for s in sessions:
        s.close()


