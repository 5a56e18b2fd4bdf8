"""CLI conventions (issue 17): one-line errors with exit 2, JSON always, --check, help, echo/hz, options reaching services."""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys

import pytest

from softhand.testing import free_port, wait_until

pytestmark = pytest.mark.timeout(90)


def cli(*argv, timeout=30, env=None):
    r = subprocess.run([sys.executable, "-m", "softhand", *argv], capture_output=True, text=True, timeout=timeout,
                       env=dict(os.environ, **(env or {})))
    return r.returncode, r.stdout, r.stderr


def one_line_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and ".rs:" not in err and "/root/.cargo" not in err, err
    return lines[0]


def test_unknown_service_is_one_line_exit_2(endpoint):
    rc, out, err = cli("up", "--services", "foo,board-io", "--endpoint", endpoint)
    assert rc == 2
    assert "unknown service 'foo'" in one_line_error(err)


@pytest.mark.parametrize("bad", ["foo", "tcp/127.0.0.1:99999", "tcp/127.0.0.1", "tcp//x:1"])
def test_bad_endpoint_is_one_line_exit_2(bad):
    rc, out, err = cli("status", "--endpoint", bad)
    assert rc == 2, (rc, err)
    assert "bad endpoint" in one_line_error(err)


def test_no_router_error_has_no_rust_source_paths(endpoint):
    rc, out, err = cli("status", "--endpoint", endpoint)
    assert rc == 1
    assert "cannot reach the softhand router" in one_line_error(err)


def test_status_json_without_router_is_json(endpoint):
    rc, out, err = cli("status", "--json", "--endpoint", endpoint)
    assert rc == 1
    doc = json.loads(out)
    assert doc["ok"] is False and doc["alive"] == [] and "cannot reach" in doc["error"]
    assert "finger-controller-3" in doc["missing"]


def test_status_check_with_only_a_router_fails(stack_factory, endpoint, hand_id):
    stack_factory(services=["router"], sim=False)
    rc, out, err = cli("status", "--check", "--endpoint", endpoint, "--hand-id", hand_id)
    assert rc == 1, out
    assert "check failed" in err and "board-io" in err and "force-estimator" in err
    rc, out, err = cli("status", "--check", "--json", "--endpoint", endpoint, "--hand-id", hand_id)
    doc = json.loads(out)
    assert rc == 1 and doc["ok"] is False and doc["alive"] == ["router"] and doc["link_up"] is False


def _walk(parser: argparse.ArgumentParser, path=("softhand",)):
    yield path, parser
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, p in a.choices.items():
                yield from _walk(p, path + (name,))


def test_every_argument_has_help_and_options_show_their_default():
    from softhand.cli import build_parser

    missing, no_default = [], []
    for path, p in _walk(build_parser()):
        fmt = p._get_formatter()
        for a in p._actions:
            if isinstance(a, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
                continue
            name = " ".join(path) + " " + (a.option_strings[0] if a.option_strings else a.dest)
            if not (a.help or "").strip():
                missing.append(name)
            elif a.option_strings and a.default not in (None, False, argparse.SUPPRESS):
                if "default" not in fmt._expand_help(a):
                    no_default.append(name)
    assert not missing, f"arguments without help: {missing}"
    assert not no_default, f"options whose help does not show the default: {no_default}"


def test_cmd_help_names_units():
    rc, out, _ = cli("cmd", "--help")
    assert rc == 0
    assert re.search(r"value .*\bN\b", out, re.S) and "%" in out and "per N" in out


def test_version():
    from softhand import __version__

    rc, out, _ = cli("--version")
    assert rc == 0 and out.strip() == f"softhand {__version__}"


@pytest.mark.sim
def test_echo_and_hz_on_a_running_hand(stack_factory, endpoint, hand_id):
    stack_factory()
    rc, out, err = cli("echo", "finger/3/state", "--count", "3", "--json", "--timeout", "10",
                       "--endpoint", endpoint, "--hand-id", hand_id)
    assert rc == 0, err
    lines = [json.loads(ln) for ln in out.splitlines()]
    assert len(lines) == 3 and all(ln["key"].endswith("/finger/3/state") and ln["msg"]["finger"] == 3 for ln in lines)
    rc, out, err = cli("echo", "board/status", "--count", "1", "--timeout", "10", "--endpoint", endpoint,
                       "--hand-id", hand_id)
    assert rc == 0 and "link=up" in out, (out, err)
    rc, out, err = cli("hz", "finger/*/state", "--count", "2", "--window", "1", "--json",
                       "--endpoint", endpoint, "--hand-id", hand_id)
    assert rc == 0, err
    last = json.loads(out.splitlines()[-1])["rates"]
    assert sorted(k.rsplit("/", 2)[-2] for k in last) == ["1", "2", "3"]
    for r in last.values():  # 60 Hz sensor frames; a loaded machine bunches them, it does not lose many
        assert 40 <= r["rate_hz"] <= 80, last
    rc, out, err = cli("echo", "finger/3/nothing", "--count", "1", "--timeout", "0.5", "--endpoint", endpoint,
                       "--hand-id", hand_id)
    assert rc == 1 and "0 of 1 messages" in err


@pytest.mark.sim
def test_up_passes_log_and_rates_to_every_service(tmp_path, runtime_dir, hand_id):
    """`up --log DEBUG --sensor-hz 120 --control-hz 90`: each service runs with them (its status says so)."""
    from softhand import Hand

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.Popen([sys.executable, "-m", "softhand", "up", "--sim", "--endpoint", endpoint, "--hand-id", hand_id,
                           "--calibration-dir", str(tmp_path / "cal"), "--log", "DEBUG", "--sensor-hz", "120",
                           "--control-hz", "90"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          start_new_session=True)
    try:
        with Hand(endpoint, hand_id, connect_timeout_s=20) as hand:
            need = {"sim-board", "board-io", "force-estimator", "finger-controller-1", "finger-controller-2",
                    "finger-controller-3"}

            def ready():
                st = hand.status(1.5)
                return st if need <= set(st.services) and st.board is not None and st.link_up else None

            st = wait_until(ready, 40.0, interval_s=0.2, what="every service's status")
        for n in need:
            assert st.services[n].info.get("log_level") == "DEBUG", (n, st.services[n].info)
        assert st.board.sensor_rate_hz == 120
        assert st.services["sim-board"].info["sensor_rate_hz"] == 120
        for i in (1, 2, 3):
            assert st.services[f"finger-controller-{i}"].info["control_hz"] == 90.0
    finally:
        os.killpg(up.pid, signal.SIGINT)
        out = up.communicate(timeout=30)[0].decode(errors="replace")
    assert up.returncode == 0, out[-2000:]
    assert re.search(r"\[board-io\] .* DEBUG logging at DEBUG", out), out[-3000:]


def test_completion_and_man_page_come_from_the_parser():
    from softhand.cli import build_parser

    cmds = sorted(next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices)
    rc, bash, err = cli("completion", "bash")
    assert rc == 0, err
    assert "complete " in bash and all(c in bash for c in cmds)
    rc, man, err = cli("completion", "man")
    assert rc == 0, err
    assert man.startswith(".TH SOFTHAND 1") and ".SH EXIT STATUS" in man
    for c in cmds:
        assert ".SS " + c.replace("-", "\\-") in man, c  # roff escapes every hyphen
    assert "\\-\\-sensor\\-hz" in man and "\\-\\-duration\\-scale" in man


@pytest.mark.parametrize("cmd", [["up", "--sim"], ["experiment", "contact-switch"], ["demo"], ["calibrate"]])
def test_live_viewing_options_reach_the_recorder(cmd):
    from softhand.cli import build_parser, viewer_args
    from softhand.cli import with_defaults as _defaults
    from softhand.launcher import Stack

    args = _defaults(build_parser().parse_args(cmd + ["--viewer", "--serve-web", "--connect", "rerun+http://127.0.0.1:1/proxy"]))
    va = viewer_args(args)
    assert va == ["--viewer", "--connect", "rerun+http://127.0.0.1:1/proxy", "--serve-web"]
    st = Stack("tcp/127.0.0.1:1", hand_id="x", sim=True, recorder_args=va)  # not started: its plan only
    rec = st.child("recorder").argv
    assert rec[rec.index("run") + 1] == "recorder" and rec[-len(va):] == va


@pytest.mark.parametrize("argv,msg", [(["grasp"], "grasp needs --force N (or --adaptive)"),
                                      (["grasp", "--adaptive", "--force", "1"], "drop --force")])
def test_grasp_needs_a_force_or_adaptive_never_both(argv, msg, endpoint):
    rc, out, err = cli(*argv, "--endpoint", endpoint)
    assert rc == 2
    assert msg in one_line_error(err)
