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
from .config import ConfigError, HandConfig, load_hand
from .experiment_config import (
    BOARDS,
    FIRMWARE_SIM_HAND,
    LOG_LEVELS,
    BusOptions,
    CalibrationConfig,
    DemoConfig,
    ExperimentConfig,
    SimOptions,
    ViewerOptions,
)
from .options import add_options, options_of
from .registry import REALTIME_SERVICES, SERVICES
from .security import CredentialsError

__all__ = ["BOARDS", "FIRMWARE_SIM_HAND", "LOG_LEVELS", "build_parser", "hand_config", "main", "service_args",
           "viewer_args", "with_defaults"]


def hand_config(args) -> HandConfig:
    """The hand config with the command line's overrides applied."""
    cfg = load_hand(args.hand)
    if args.hand_id:
        cfg.hand.id = args.hand_id
    if args.calibration_dir:
        cfg.estimator.calibration_dir = os.path.abspath(args.calibration_dir)
    if args.sensor_hz:
        cfg.rates.sensor_hz = int(args.sensor_hz)
    if args.control_hz:
        cfg.rates.control_hz = float(args.control_hz)
    return cfg


def _common(p: argparse.ArgumentParser) -> None:
    add_options(p.add_argument_group("bus and hand"), BusOptions, suppress=True)


def _sim_profile(p: argparse.ArgumentParser) -> None:
    add_options(p, SimOptions, only=("sim_profile",))


def _viewer_args(p: argparse.ArgumentParser) -> None:
    add_options(p.add_argument_group("live viewing (Rerun)"), ViewerOptions)


def _board_arg(p: argparse.ArgumentParser) -> None:
    add_options(p, SimOptions, only=("board",))


def _config_args(p: argparse.ArgumentParser, cls: type[ExperimentConfig], skip: tuple[str, ...] = ()) -> None:
    """The options of one experiment's config: its own first, then the run's, then live viewing."""
    shared = {f.name for f, _ in options_of(ExperimentConfig)}
    bus = {f.name for f, _ in options_of(BusOptions)}
    viewer = {f.name for f, _ in options_of(ViewerOptions)}
    own = [f.name for f, _ in options_of(cls) if f.name not in shared and f.name not in skip]
    if own:
        add_options(p.add_argument_group(f"{cls.name or 'demo'} options"), cls, only=own)
    add_options(p.add_argument_group("run"), cls, skip=(*bus, *viewer, *own, *skip))
    _viewer_args(p)


def viewer_args(args) -> list[str]:
    """The live-viewing options of `args` as recorder arguments."""
    out = ["--viewer"] if args.spawn else []
    if args.connect:
        out += ["--connect", args.connect]
    if args.serve_web:
        out += ["--serve-web"]
    return out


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
    p.add_argument("--colocate", action="store_true",
                   help="run board-io, force-estimator and the finger-controllers as one process, hand-core "
                        "(same topics and tokens; the hand config's deploy.colocate says the same; "
                        "docs/decisions/0025)")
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

    p = sub.add_parser("calibrate", help=CalibrationConfig.help)
    _common(p)
    _config_args(p, CalibrationConfig)

    p = sub.add_parser("experiment", help="run one of the paper's experiments (`experiment NAME --help`: its options)")
    _common(p)
    exps = p.add_subparsers(dest="name", required=True, metavar="NAME",
                            help=", ".join(ExperimentConfig.REGISTRY) + " (docs/experiments.md)")
    for name, cls in ExperimentConfig.REGISTRY.items():
        e = exps.add_parser(name, help=cls.help, description=f"{name}: {cls.help}", formatter_class=_Help)
        _common(e)
        _config_args(e, cls)

    p = sub.add_parser("demo", help="start the simulated hand and run a short version of every experiment")
    _common(p)
    _config_args(p, DemoConfig, skip=("duration_scale", "sim", "reps", "finger", "gains", "yes"))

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
    for f, _ in options_of(BusOptions):
        d.setdefault(f.name, f.default)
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
    if args.log:
        out += ["--log", str(args.log)]
    if args.sensor_hz:
        out += ["--sensor-hz", str(int(args.sensor_hz))]
    if args.control_hz:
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
