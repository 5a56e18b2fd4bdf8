"""`softhand`: the one console script. Parses arguments and hands off to a module.

Every command takes `--endpoint` (default tcp/127.0.0.1:7447 or $SOFTHAND_ENDPOINT),
`--hand FILE` (default deploy/hands/sim.toml or $SOFTHAND_HAND) and `--hand-id`
(overrides the file's hand id: the key prefix `softhand/<hand>`).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys

from . import __version__
from .bus import default_endpoint, setup_logging
from .config import DEFAULT_SIM_PROFILE, SIM_PROFILES, ConfigError, HandConfig, load_hand
from .registry import EXPERIMENTS, REALTIME_SERVICES, SERVICES
from .security import CredentialsError

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
BOARDS = ("python", "firmware")  # sim-board's board layer: Python protocol emulation, or the firmware in simavr
FIRMWARE_SIM_HAND = "fcb-sim.toml"  # the default hand of --board firmware: fcb.toml on the firmware's pty


def hand_config(args) -> HandConfig:
    """The hand config with the command line's overrides applied."""
    cfg = load_hand(args.hand)
    if getattr(args, "hand_id", None):
        cfg.hand.id = args.hand_id
    if getattr(args, "calibration_dir", None):
        cfg.estimator.calibration_dir = os.path.abspath(args.calibration_dir)
    if getattr(args, "sensor_hz", None):
        cfg.rates.sensor_hz = int(args.sensor_hz)
    if getattr(args, "control_hz", None):
        cfg.rates.control_hz = float(args.control_hz)
    return cfg


def _common(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("bus and hand")
    g.add_argument("--endpoint", default=argparse.SUPPRESS, metavar="tcp/HOST:PORT",
                   help="router endpoint (default: $SOFTHAND_ENDPOINT or tcp/127.0.0.1:7447)")
    g.add_argument("--hand", default=argparse.SUPPRESS, metavar="FILE",
                   help="hand config TOML (default: $SOFTHAND_HAND or the bundled hands/sim.toml)")
    g.add_argument("--hand-id", default=argparse.SUPPRESS, metavar="ID",
                   help="override the hand id, the key prefix softhand/<ID> (default: the file's [hand] id)")
    g.add_argument("--zenoh-config", default=argparse.SUPPRESS, metavar="FILE",
                   help="Zenoh JSON5 config (default: the bundled zenoh/ config for the role)")
    g.add_argument("--calibration-dir", default=argparse.SUPPRESS, metavar="DIR",
                   help="where internal-force models live (default: the hand file's estimator.calibration_dir,"
                        " under the data folder $SOFTHAND_DATA)")
    g.add_argument("--sensor-hz", type=int, default=argparse.SUPPRESS, metavar="HZ",
                   help="sensor frame rate in Hz, passed to every service started (default: the hand's rates.sensor_hz)")
    g.add_argument("--control-hz", type=float, default=argparse.SUPPRESS, metavar="HZ",
                   help="controller deadline-loop rate in Hz, passed to every service started"
                        " (default: the hand's rates.control_hz)")
    g.add_argument("--log", default=argparse.SUPPRESS, type=str.upper, choices=LOG_LEVELS, metavar="LEVEL",
                   help="log level DEBUG|INFO|WARNING|ERROR, passed to every service started; DEBUG also shows"
                        " tracebacks (default: $SOFTHAND_LOG or INFO)")
    g.add_argument("--insecure", action="store_true", default=argparse.SUPPRESS,
                   help="plain TCP, no authentication, no access control (development only; env SOFTHAND_INSECURE=1)")


def _sim_profile(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sim-profile", choices=SIM_PROFILES, default=DEFAULT_SIM_PROFILE,
                   help="simulated plant: realistic (default: every nuisance at datasheet size), "
                        "ideal (the exact first model, for unit tests), harsh (every nuisance doubled)")


def _experiment_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=1, help="random seed of the run and the simulated hand (default: 1)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="results folder (default: <data>/results/<name>-<time>; ./results in a source checkout)")
    p.add_argument("--duration-scale", type=float, default=1.0, metavar="X",
                   help="multiply every hold and ramp time by X, e.g. 0.1 for a quick check (default: 1.0)")
    p.add_argument("--sim", action="store_true", help="start a private simulated hand for this run")
    _board_arg(p)
    _viewer_args(p)
    p.add_argument("--gains", default=None, metavar="PROFILE",
                   help="gain profile, e.g. paper (default: the hand's control.profile)")
    _sim_profile(p)
    p.add_argument("--finger", type=int, default=3, choices=(1, 2, 3),
                   help="finger used by single-finger experiments (default: 3)")
    p.add_argument("--yes", action="store_true", help="do not prompt the operator (real hand)")


def _viewer_args(p: argparse.ArgumentParser) -> None:
    """Live viewing (the recorder's extra outputs; a file recording, where there is one, continues beside them)."""
    g = p.add_argument_group("live viewing (Rerun)")
    g.add_argument("--viewer", "--spawn", dest="spawn", action="store_true",
                   help="spawn a Rerun viewer and stream to it (port $SOFTHAND_RERUN_PORT, default 9876)")
    g.add_argument("--connect", default=None, metavar="URL",
                   help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy (default: none)")
    g.add_argument("--serve-web", action="store_true",
                   help="serve Rerun's web viewer on http://127.0.0.1:$SOFTHAND_WEB_PORT (default 9090), for a PC"
                        " without a display (open it through ssh -L 9090:127.0.0.1:9090)")


def viewer_args(args) -> list[str]:
    """The live-viewing options of `args` as recorder arguments."""
    out = ["--viewer"] if getattr(args, "spawn", False) else []
    if getattr(args, "connect", None):
        out += ["--connect", args.connect]
    if getattr(args, "serve_web", False):
        out += ["--serve-web"]
    return out


def _board_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--board", choices=BOARDS, default="python",
                   help="simulated board: python (sim-board's protocol emulation) or firmware (the FCB firmware "
                        f"in simavr; default hand deploy/hands/{FIRMWARE_SIM_HAND})")


class _Help(argparse.RawDescriptionHelpFormatter):
    """Every option's help ends with its default, unless the text already says it."""

    def _get_help_string(self, action):
        h = action.help or ""
        if "default" in h or action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return h
        return h + " (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="softhand", formatter_class=_Help,
                                 description="run, command and test the force-controlled pneumatic soft hand",
                                 epilog="exit codes: 0 ok, 1 failed or rejected, 2 usage or config error,"
                                        " 3 services missing, 130 interrupted (docs/cli.md)")
    ap.add_argument("--version", action="version", version=f"softhand {__version__}")
    _common(ap)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("up", help="start the router and every service as its own process")
    _common(p)
    p.add_argument("--sim", action="store_true", help="also start the sim-board (the simulated hand)")
    _sim_profile(p)
    p.add_argument("--record", default=None, metavar="FILE.rrd", help="also run the recorder into this file (default: none)")
    p.add_argument("--no-router", action="store_true", help="a router already runs at --endpoint (default: start one)")
    p.add_argument("--services", default=None, metavar="LIST",
                   help="comma list: start only these services, of " + ", ".join(sorted(SERVICES)) + " (default: all)")
    p.add_argument("--router-config", default=None,
                   help="Zenoh config of this host's router only (multi-host: deploy/zenoh/multihost/)")
    _board_arg(p)
    _viewer_args(p)

    p = sub.add_parser("run", help="run one service in the foreground")
    _common(p)
    p.add_argument("service", choices=sorted(SERVICES), help="the service to run")
    p.add_argument("--finger", type=int, default=None, help="finger 1..3 (finger-controller)")
    p.add_argument("--port", default=None, help="serial port override (board-io)")
    p.add_argument("--seed", type=int, default=None, help="sim seed override (sim-board)")
    p.add_argument("--scene", default=None, help="scene file override (sim-board)")
    _sim_profile(p)
    _board_arg(p)
    p.add_argument("--record", default=None, help="recorder: write this .rrd file")
    p.add_argument("--properties-from", default=None, metavar="RESULTS.json",
                   help="recorder: on stop, the config and metrics of this results.json become recording properties")
    _viewer_args(p)

    p = sub.add_parser("status", help="list live services, the board link and counters")
    _common(p)
    p.add_argument("--timeout", type=float, default=1.5, metavar="S",
                   help="seconds to wait for the services' status messages (default: 1.5)")
    p.add_argument("--json", action="store_true", help="print JSON, also when no router answers")
    p.add_argument("--check", action="store_true",
                   help="exit 1 unless board-io, the force-estimator and every finger-controller are alive and the"
                        " board link is up")

    p = sub.add_parser("echo", help="print each message on a key, decoded (like ros2 topic echo)")
    _common(p)
    p.add_argument("key", help="key relative to softhand/<hand>/, e.g. finger/3/state, board/status, finger/*/control"
                               " (or a full softhand/... key)")
    p.add_argument("--count", type=int, default=0, metavar="N", help="exit after N messages (default: 0, never)")
    p.add_argument("--json", action="store_true", help="one JSON object a line: key, t_rx_ns, msg")
    p.add_argument("--timeout", type=float, default=0.0, metavar="S",
                   help="with --count: give up after S seconds, exit 1 (default: 0, wait for ever)")

    p = sub.add_parser("hz", help="print the message rate on a key (like ros2 topic hz)")
    _common(p)
    p.add_argument("key", help="key relative to softhand/<hand>/, e.g. finger/*/state (wildcards: one line per key)")
    p.add_argument("--window", type=float, default=1.0, metavar="S", help="report every S seconds (default: 1.0)")
    p.add_argument("--count", type=int, default=0, metavar="N", help="exit after N reports (default: 0, never)")
    p.add_argument("--json", action="store_true", help="one JSON object per report")

    p = sub.add_parser("cmd", help="command one finger: force F | approach F | duty PCT | idle | reset (no lease: the command holds until the next one; `softhand grasp` leases)")
    _common(p)
    p.add_argument("finger", type=int, choices=(1, 2, 3), help="finger 1..3 (1 and 2 side by side, 3 opposable)")
    p.add_argument("mode", choices=("force", "approach", "duty", "idle", "reset"),
                   help="force: PI at once; approach: ramp until contact, then force; duty: open loop;"
                        " idle: vent; reset: clear a latched fault")
    p.add_argument("value", nargs="?", type=float, default=None,
                   help="force/approach: target contact force in N; duty: valve duty in %%; none for idle/reset")
    p.add_argument("--kp", type=float, default=None, metavar="PCT_PER_N",
                   help="proportional gain, %% duty per N (default: the controller's)")
    p.add_argument("--ki", type=float, default=None, metavar="PCT_PER_NS",
                   help="integral gain, %% duty per N*s (default: the controller's)")

    p = sub.add_parser("grasp", help="the paper's grasp: finger 3 at F, fingers 1 and 2 at F/2, by approach")
    _common(p)
    p.add_argument("--force", type=float, default=None, metavar="N",
                   help="contact force of finger 3 in N (fingers 1 and 2 get half each); required unless --adaptive")
    p.add_argument("--adaptive", action="store_true",
                   help="find the force: touch, stiffness, start low, raise on slip up to a stiffness-derived limit "
                        "(softhand.policy, docs/decisions/0024); holds with slip reactions until --hold-s / Ctrl-C")
    p.add_argument("--mode", choices=("approach", "force"), default="approach",
                   help="approach: ramp until contact first; force: PI at once (default: approach)")
    p.add_argument("--hold-s", type=float, default=0.0,
                   help="hold this long, then release (default 0: until Ctrl-C). The commands are leased (1 s) and "
                        "renewed while grasp runs: if it dies, the fingers vent within the lease")
    p.add_argument("--no-lease", action="store_true",
                   help="fire and forget (no lease, returns at once; `softhand release` vents)")

    p = sub.add_parser("release", help="vent every finger (idle)")
    _common(p)

    p = sub.add_parser("calibrate", help="fit the internal-force model of each finger (free space)")
    _common(p)
    _experiment_args(p)
    p.add_argument("--fingers", default="1,2,3", metavar="LIST", help="fingers to calibrate, comma list (default: 1,2,3)")
    p.add_argument("--reps", type=int, default=35, metavar="N", help="free-space pressure ramps per finger (default: 35)")
    p.add_argument("--pressure-kpa", type=float, default=60.0, metavar="KPA",
                   help="peak chamber pressure of each ramp in kPa (default: 60)")
    p.add_argument("--from-data", default=None, help="refit offline from a CSV of finger,bend_deg,force_measured_n")

    p = sub.add_parser("experiment", help="run one of the paper's experiments")
    _common(p)
    p.add_argument("name", choices=EXPERIMENTS, help="the experiment (docs/experiments.md)")
    _experiment_args(p)
    p.add_argument("--fingers", default="1,2,3", help="calibration: fingers")
    p.add_argument("--reps", type=int, default=None, help="calibration: ramps; step-response: repetitions")
    p.add_argument("--parallel-profiles", action="store_true",
                   help="step-response: run the two gain profiles at once, the second on another finger "
                        "(halves the wall time; `experiment all --sim` does this)")
    p.add_argument("--lanes", type=int, default=None,
                   help="all --sim: simulated hands running experiments side by side (default 2; 1 = one hand)")
    p.add_argument("--pressure-kpa", type=float, default=60.0, metavar="KPA", help="calibration: peak pressure in kPa")
    p.add_argument("--distances", default=None, help="estimation-accuracy: mm, comma list")
    p.add_argument("--reference-n", type=float, default=2.0, metavar="N", help="estimation-accuracy: scale reading in N")
    p.add_argument("--objects", default=None, help="safe-grasp: comma list")
    p.add_argument("--forces", default=None, help="safe-grasp: set-points of finger 3 in N, comma list")
    p.add_argument("--trials", type=int, default=None, help="safe-grasp: trials per set-point")
    p.add_argument("--baseline", choices=("none", "matched", "fixed", "both"), default=None,
                   help="safe-grasp: fixed-duty baselines without force control (default both)")
    p.add_argument("--baseline-duty", type=float, default=None, metavar="PCT",
                   help="safe-grasp: the one fixed duty in %% for all objects (default: the 2 N set-point's duty)")
    p.add_argument("--baseline-trials", type=int, default=None, help="safe-grasp: trials of the fixed baseline")
    p.add_argument("--matched-trials", type=int, default=None, help="safe-grasp: trials of the duty-matched baseline")
    p.add_argument("--shake-s", type=float, default=None, metavar="S", help="safe-grasp: shake duration in s")
    p.add_argument("--policy", choices=("fixed", "adaptive", "both"), default=None,
                   help="safe-grasp: fixed set-points (default), the adaptive grasp (one command for every object, "
                        "--trials per object; docs/decisions/0024) or both in one run")

    p = sub.add_parser("demo", help="start the simulated hand and run a short version of every experiment")
    _common(p)
    p.add_argument("--out", default=None, metavar="DIR", help="results folder (default: <data>/results/demo-<time>)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default: 1)")
    p.add_argument("--lanes", type=int, choices=(1, 2), default=2,
                   help="simulated hands side by side (2: step response and contact switch on a second hand)")
    _sim_profile(p)
    _board_arg(p)
    _viewer_args(p)

    p = sub.add_parser("replay", help="publish recorded board/sensors frames with their timing")
    _common(p)
    p.add_argument("file", help="a recording (.rrd) written by the recorder")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="replay speed, 2 = twice as fast (default: 1.0)")
    p.add_argument("--force", action="store_true", help="replay even though a board (or sim-board) runs on this hand")

    p = sub.add_parser("keys", help="the bus credentials: show where they are, create them, or rotate them")
    _common(p)
    p.add_argument("action", choices=("show", "create", "rotate"),
                   help="show: where the credentials are; create: make any that are missing; rotate: a new CA and"
                        " every identity")
    p.add_argument("--host", action="append", default=[],
                   help="rotate/create: also valid for this host name or address (multi-host; repeatable)")

    p = sub.add_parser("bus-config", help="write a Zenoh config with a role's credentials for an outside client")
    _common(p)
    p.add_argument("--role", choices=("viewer", "operator"), required=True,
                   help="viewer: read only; operator: may also command the hand")
    p.add_argument("--out", required=True, help="file to write (0600: it holds a private key)")

    p = sub.add_parser("view", help="open a recording in the Rerun viewer")
    _common(p)
    p.add_argument("file", help="a recording (.rrd)")
    p = sub.add_parser("doctor", help="check the set-up (package, hand file, serial port, firmware, credentials,"
                                      " bus) and say what to fix")
    _common(p)
    p.add_argument("--timeout", type=float, default=2.0, metavar="S", help="seconds to wait for the router and status")
    p.add_argument("--json", action="store_true", help="print the checks as JSON")

    p = sub.add_parser("completion", help="print a shell completion script or the man page, generated from this parser")
    p.add_argument("what", choices=("bash", "zsh", "tcsh", "man"),
                   help="bash: `softhand completion bash > /etc/bash_completion.d/softhand`; "
                        "man: `softhand completion man > /usr/local/share/man/man1/softhand.1`")

    for p in sub.choices.values():
        p.formatter_class = _Help
    return ap


def with_defaults(args) -> argparse.Namespace:
    """Fill in the bus-and-hand options a command line left out (they are SUPPRESSed so a
    subcommand's value wins over the top level's)."""
    d = vars(args)
    d.setdefault("endpoint", default_endpoint())
    d.setdefault("hand", os.environ.get("SOFTHAND_HAND"))
    d.setdefault("hand_id", os.environ.get("SOFTHAND_HAND_ID"))
    d.setdefault("zenoh_config", None)
    d.setdefault("calibration_dir", None)
    d.setdefault("sensor_hz", None)
    d.setdefault("control_hz", None)
    d.setdefault("log", None)
    d.setdefault("insecure", False)
    if d.get("board") == "firmware" and not d["hand"]:
        from .config import DEPLOY_DIR

        d["hand"] = str(DEPLOY_DIR / "hands" / FIRMWARE_SIM_HAND)
    return args


_defaults = with_defaults  # the older name, for code written before the rename


def raise_priority(service: str) -> None:
    """Nice the real-time chain up (default -10, env SOFTHAND_NICE; 'off' disables).

    Needs root or CAP_SYS_NICE; without it the service runs at normal priority
    and says so once.
    """
    want = os.environ.get("SOFTHAND_NICE", "-10")
    if service not in REALTIME_SERVICES or want == "off":
        return
    try:
        os.setpriority(os.PRIO_PROCESS, 0, int(want))
    except (PermissionError, ValueError, OSError) as e:
        import logging

        logging.getLogger(service).info("running at normal priority (could not set nice %s: %s)", want, e)


def _call(module: str, func: str, args) -> int:
    mod = importlib.import_module(module)
    return int(getattr(mod, func)(args) or 0)


ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9.\-]*):(\d{1,5})$")


def check_endpoint(endpoint: str) -> str:
    """'' when `endpoint` looks like a Zenoh locator PROTO/HOST:PORT, else what is wrong with it."""
    m = ENDPOINT_RE.match(endpoint or "")
    if not m:
        return f"bad endpoint {endpoint!r}: expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447"
    if not 1 <= int(m.group(3)) <= 65535:
        return f"bad endpoint {endpoint!r}: port {m.group(3)} outside 1..65535"
    return ""


def service_args(args) -> list[str]:
    """The command line's --log/--sensor-hz/--control-hz, for every service a command starts."""
    out = []
    if getattr(args, "log", None):
        out += ["--log", str(args.log)]
    if getattr(args, "sensor_hz", None):
        out += ["--sensor-hz", str(int(args.sensor_hz))]
    if getattr(args, "control_hz", None):
        out += ["--control-hz", repr(float(args.control_hz))]
    return out


def _usage_error(args) -> str:
    """Checks argparse cannot make: '' or a one-line reason (exit 2)."""
    why = check_endpoint(args.endpoint)
    if why:
        return why
    if args.command == "up" and args.services:
        unknown = [s for s in args.services.split(",") if s not in SERVICES]
        if unknown:
            return (f"unknown service{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} in --services"
                    f" (known: {', '.join(sorted(SERVICES))})")
    return ""


def main(argv: list[str] | None = None) -> int:
    args = with_defaults(build_parser().parse_args(argv))
    name = args.command if args.command != "run" else args.service
    if args.command == "run" and args.service == "finger-controller" and args.finger:
        name = f"finger-controller-{args.finger}"
    setup_logging(name, args.log)
    why = _usage_error(args)
    if why:
        print(f"softhand: {why}", file=sys.stderr)
        return 2
    if args.insecure:
        from .security import INSECURE_ENV, warn_insecure

        os.environ[INSECURE_ENV] = "1"  # every child process inherits it
        warn_insecure(name)
    try:
        return _dispatch(args)
    except ConfigError as e:
        print(f"softhand: config error: {e}", file=sys.stderr)
        return 2
    except (PermissionError, CredentialsError) as e:
        print(f"softhand: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as e:
        from .bus import AlreadyRunning, zenoh_error_text

        if isinstance(e, AlreadyRunning):
            print(f"softhand: {e}", file=sys.stderr)
            return 3
        if (args.log or os.environ.get("SOFTHAND_LOG", "")).upper() == "DEBUG":
            raise
        print(f"softhand: {args.command}: {type(e).__name__}: {zenoh_error_text(e)} (--log DEBUG shows the traceback)",
              file=sys.stderr)
        return 1


def _dispatch(args) -> int:
    if args.command == "run":
        raise_priority(args.service)
        return _call(SERVICES[args.service].module, "main", args)
    if args.command == "up":
        return _call("softhand.launcher", "main", args)
    if args.command in ("status", "cmd", "grasp", "release", "echo", "hz"):
        return _call("softhand.client", args.command, args)
    if args.command in ("calibrate", "experiment", "demo"):
        return _call("softhand_services.supervisor.main", args.command, args)
    if args.command in ("keys", "bus-config"):
        return _call("softhand.security", args.command.replace("-", "_") + "_command", args)
    if args.command == "doctor":
        return _call("softhand.doctor", "main", args)
    if args.command == "completion":
        return _call("softhand.manpage", "main", args)
    if args.command in ("replay", "view"):
        return _call("softhand_services.recorder.replay", args.command, args)
    raise AssertionError(args.command)


if __name__ == "__main__":
    sys.exit(main())
