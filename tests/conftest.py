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

    Fitted once per run and profile in one process (softhand_services.sim_board.grasp_loop: free-space ramps
    of all three fingers on the same physics, the project's BIC fit), so an experiment on the sim finds its
    models and skips the quick calibration over the bus (about 8 s a run on 2 cores). The quick calibration
    itself stays covered: `softhand calibrate` (test_calibration), estimation-accuracy and the firmware run
    still calibrate over the bus.
    """
    import shutil

    made: dict[str, Path] = {}

    def install(dst: Path, profile: str = "realistic", fingers=(1, 2, 3)) -> Path:
        if profile not in made:
            from softhand.fitting import save_model
            from softhand_services.sim_board.grasp_loop import GraspLoop

            d = tmp_path_factory.mktemp(f"sim-models-{profile}")
            lp = GraspLoop(seed=1, profile=profile)
            lp.calibrate(ramps=3)
            for i in (1, 2, 3):
                save_model(lp.est.model(i), d / f"finger{i}.json")
            made[profile] = d
        dst = Path(dst)
        dst.mkdir(parents=True, exist_ok=True)
        for i in fingers:
            shutil.copy(made[profile] / f"finger{i}.json", dst / f"finger{i}.json")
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


