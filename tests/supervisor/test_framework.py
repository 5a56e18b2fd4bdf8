"""Framework unit bits: Results folder, Progress output, MissingServices, CLI dispatch."""

from __future__ import annotations

import dataclasses
import io
import json
import subprocess
import sys

import pytest

from softhand.config import load_hand
from softhand.experiment_config import CalibrationConfig, EstimationAccuracyConfig, ExperimentConfig
from softhand_services.supervisor import framework as fw
from softhand_services.supervisor import main as sup_main


def _args(**kw) -> ExperimentConfig:
    return ExperimentConfig(**{"seed": 7, "yes": True, "endpoint": "tcp/127.0.0.1:1", **kw})


def test_results_writes_every_file(tmp_path):
    import matplotlib.pyplot as plt

    cfg = load_hand()
    r = fw.Results(tmp_path / "r1", "demo-exp", _args(), cfg)
    r.metrics["x"] = 1.5
    r.metrics["arr"] = [1, 2.0, float("nan")]
    r.write(complete=True)
    doc = json.loads((tmp_path / "r1" / "results.json").read_text())
    for k in ("experiment", "complete", "seed", "args", "config", "metrics", "started", "finished", "wall_time_s"):
        assert k in doc, k
    assert doc["experiment"] == "demo-exp" and doc["complete"] is True and doc["seed"] == 7
    assert doc["args"] == json.loads(json.dumps(dataclasses.asdict(_args())))  # args: the typed config
    assert doc["metrics"]["x"] == 1.5 and doc["metrics"]["arr"][2] is None  # NaN -> null, still valid JSON
    assert doc["config"]["hand"]["id"] == cfg.hand.id
    assert doc["config"]["control"]["profiles"]["paper"]["kp"] == 10.0
    r.report("# hi")
    assert (tmp_path / "r1" / "report.md").read_text().startswith("# hi")
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    r.plot(fig, "line")
    assert (tmp_path / "r1" / "line.png").read_bytes()[:4] == b"\x89PNG"
    r.csv("data", ("a", "b"), [(1, 2.5), (3, 4.25)])
    assert (tmp_path / "r1" / "data.csv").read_text().splitlines() == ["a,b", "1,2.5", "3,4.25"]
    assert r.recording_path == (tmp_path / "r1" / "recording.rrd").resolve()
    r.write(complete=False)
    assert json.loads((tmp_path / "r1" / "results.json").read_text())["complete"] is False


def test_results_default_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = fw.Results(None, "step-response", _args(), None)
    assert r.out.parent == (tmp_path / "results").resolve()
    assert r.out.name.startswith("step-response-") and r.out.is_dir()


def test_progress_plain_output():
    buf = io.StringIO()
    p = fw.Progress(3, "calib", stream=buf)
    p.step("ramp 1")
    p.step()
    p.step("last")
    lines = buf.getvalue().splitlines()
    assert lines == ["[calib] 1/3 ( 33%) ramp 1", "[calib] 2/3 ( 67%)", "[calib] 3/3 (100%) last"]
    assert "\r" not in buf.getvalue() and "\x1b" not in buf.getvalue()


def test_progress_raises_when_stopped():
    class S:
        def __bool__(self):
            return True

    p = fw.Progress(2, "x", stream=io.StringIO(), stop=S())
    with pytest.raises(fw.Interrupted):
        p.step()


def test_missing_services_message_lists_names():
    e = fw.MissingServices(["force-estimator", "board-io"], "tcp/127.0.0.1:9", "h1")
    assert "board-io, force-estimator" in str(e) and "tcp/127.0.0.1:9" in str(e)


def test_no_router_is_missing_services(tmp_path):
    from softhand.config import endpoint_port  # noqa: F401
    from softhand.testing import free_port

    args = _args(endpoint=f"tcp/127.0.0.1:{free_port()}", out=str(tmp_path / "o"))
    with pytest.raises(fw.MissingServices) as ei:
        fw.Supervisor(args, "t", connect_timeout_s=1.0)
    msg = str(ei.value)
    for name in ("router", "board-io", "force-estimator", "finger-controller-1"):
        assert name in msg


@pytest.mark.timeout(60)
def test_require_lists_missing_when_only_router_runs(stack_factory, endpoint, hand_id, tmp_path):
    stack_factory(services=["router"], timeout_s=10)  # just the router
    args = _args(endpoint=endpoint, hand_id=hand_id, out=str(tmp_path / "o"))
    with fw.Supervisor(args, "t") as sup:
        assert not sup.is_sim
        with pytest.raises(fw.MissingServices) as ei:
            sup.require(["sim-board", "board-io", "force-estimator", "router"], timeout_s=0.5)
        assert ei.value.missing == ["board-io", "force-estimator", "sim-board"]
        assert "board-io, force-estimator, sim-board" in str(ei.value)
        sup.require(["router"], timeout_s=2.0)
        assert not sup.wait_for(lambda: False, 0.05)
        with sup.capture() as cap:
            sup.sleep(0.05)
        assert cap.arrays("state", finger=1)["t_s"].size == 0


@pytest.mark.timeout(60)
def test_experiment_cli_reports_missing_services(endpoint, hand_id, tmp_path, stack_factory):
    stack_factory(services=["router"], timeout_s=10)
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "softhand", "calibrate", "--endpoint", endpoint,
                        "--hand-id", hand_id, "--out", str(out), "--yes"],
                       capture_output=True, text=True, timeout=50)
    assert p.returncode == 3, p.stderr
    assert "board-io" in p.stderr and "finger-controller-3" in p.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["complete"] is False and "board-io" in doc["error"]


def test_unknown_module_is_reported(capsys):
    assert sup_main.load("hardness") is not None or "not implemented" in capsys.readouterr().err
    assert sup_main.load("nope") is None


def test_list_options_parse_in_code_as_on_the_command_line():
    assert CalibrationConfig(fingers="1, 3").fingers == (1, 3)
    assert CalibrationConfig().fingers == (1, 2, 3)
    with pytest.raises(ValueError):
        CalibrationConfig(fingers="4")
    assert EstimationAccuracyConfig(distances="5,10.5").distances == (5.0, 10.5)


def test_results_json_is_checkpointed_after_every_trial(tmp_path):
    """A crash mid-run keeps every trial done so far in results.json (complete: false)."""
    seen = []

    def exp(_sup, results, _args):
        prog = fw.Progress(3, "demo", stream=io.StringIO())
        for k in range(3):
            prog.step(f"trial {k + 1}: 1.{k} N")
            doc = json.loads((results.out / "results.json").read_text())
            seen.append((doc["complete"], [s["text"] for s in doc["steps"]]))
        raise RuntimeError("the machine died here")

    r = fw.run_experiment(_args(out=str(tmp_path / "cp")), "demo", exp, hand=False)
    assert seen == [(False, ["trial 1: 1.0 N"]), (False, ["trial 1: 1.0 N", "trial 2: 1.1 N"]),
                    (False, ["trial 1: 1.0 N", "trial 2: 1.1 N", "trial 3: 1.2 N"])]
    doc = json.loads((r.out / "results.json").read_text())
    assert r.rc == 1 and doc["complete"] is False and len(doc["steps"]) == 3 and "died" in doc["error"]
    assert not [p for p in r.out.iterdir() if ".tmp" in p.name]  # atomic: no temporary left behind
    assert not fw._CHECKPOINT  # the hook ends with the run
