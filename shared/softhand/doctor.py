"""`softhand doctor`: check what a lab PC needs to run the hand, and say what to fix.

Checks, in the order a new set-up fails: the package and its bundled files, the hand
config, the data and runtime folders, the serial port (exists, is a device, this user
may open it, the udev rule), the firmware's HELLO on it (only when no board-io holds
the port), the bus credentials, and the Zenoh link (router, services, board link).
Each check is `ok`, `warn` or `FAIL` with a fix; exit 1 when any check fails.
"""

from __future__ import annotations

import grp
import json
import os
import stat
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from . import __version__, paths

UDEV_RULE = Path("/etc/udev/rules.d/99-softhand-fcb.rules")


@dataclass
class Check:
    name: str
    level: str  # ok | warn | FAIL | skip
    detail: str
    fix: str = ""


def _package() -> list[Check]:
    out = [Check("package", "ok", f"softhand {__version__} at {Path(__file__).parent}"
                 + (" (source checkout)" if paths.source_checkout() else ""))]
    missing = [f"{k}/{n}" for k, n in (("hands", "sim.toml"), ("scenes", "default.toml"), ("zenoh", "router.json5"))
               if not paths.resource(k, n).is_file()]
    out.append(Check("bundled files", "FAIL" if missing else "ok",
                     f"missing: {', '.join(missing)}" if missing else str(paths.resources_root()),
                     "reinstall softhand (the wheel ships them in softhand/resources)" if missing else ""))
    return out


def _writable(name: str, d: Path, fix: str) -> Check:
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".doctor-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
        return Check(name, "ok", str(d))
    except OSError as e:
        return Check(name, "FAIL", f"{d}: {e.strerror}", fix)


def _serial(cfg) -> tuple[list[Check], bool]:
    """Checks of the serial port; the bool says whether opening it makes sense."""
    port = cfg.serial.port
    if cfg.hand.kind == "sim" or port == "sim":
        return [Check("serial port", "skip", "simulated hand: the sim-board makes a pty")], False
    if "://" in port:
        return [Check("serial port", "ok", f"pyserial URL {port}")], True
    p = Path(port)
    out = []
    if not p.exists():
        fix = ("plug the board in; " if "softhand-fcb" in port else "") + (
            f"install the udev rule: sudo cp {paths.resource('udev', '99-softhand-fcb.rules')} /etc/udev/rules.d/ && "
            "sudo udevadm control --reload && sudo udevadm trigger" if "softhand-fcb" in port and not UDEV_RULE.exists()
            else f"check [serial] port in {cfg.source} (ls /dev/ttyACM* /dev/ttyUSB* /dev/serial/by-id/)")
        return [Check("serial port", "FAIL", f"{port} does not exist", fix)], False
    real = p.resolve()
    try:
        st = real.stat()
    except OSError as e:
        return [Check("serial port", "FAIL", f"{port}: {e.strerror}", "check the cable and the port name")], False
    if not stat.S_ISCHR(st.st_mode):
        return [Check("serial port", "FAIL", f"{port} -> {real} is not a character device",
                      f"set [serial] port in {cfg.source} to the board's tty")], False
    out.append(Check("serial port", "ok", f"{port}" + (f" -> {real}" if real != p else "")))
    if not os.access(real, os.R_OK | os.W_OK):
        try:
            group = grp.getgrgid(st.st_gid).gr_name
        except KeyError:
            group = str(st.st_gid)
        out.append(Check("port permissions", "FAIL", f"{real} is {stat.filemode(st.st_mode)} group {group}; "
                         f"this user may not open it",
                         f"sudo usermod -aG {group} $USER, then log out and in (the systemd units add {group})"))
        return out, False
    out.append(Check("port permissions", "ok", "readable and writable by this user"))
    if "softhand-fcb" not in port:
        out.append(Check("udev rule", "warn", f"{port} may change name when replugged",
                         "install deploy/udev/99-softhand-fcb.rules and use port = \"/dev/softhand-fcb\""))
    return out, True


def _hello(cfg, board_io_alive: bool) -> Check:
    if board_io_alive:
        return Check("firmware HELLO", "skip", "board-io holds the port (its board/status is checked below)")
    from softhand.hardware import BoardHardware

    hw = BoardHardware(cfg.serial.port, cfg.serial.baud, cfg.hand.n_fingers, cfg.rates.sensor_hz,
                       cfg.serial.hello_timeout_s)
    try:
        hw.open()
        hw.handshake(attempts=2)
        i = hw.info
        return Check("firmware HELLO", "ok", f"{i.board_kind} {i.firmware!r}, protocol v{i.protocol_version}, "
                                             f"{i.n_fingers} fingers, {i.sensor_rate_hz} Hz")
    except Exception as e:  # a board that does not answer, or a busy port
        return Check("firmware HELLO", "FAIL", f"{type(e).__name__}: {e}",
                     "flash the firmware: make -C deploy/firmware flash PORT=... (deploy/firmware/README.md); "
                     "check the baud rate in the hand file; is another program holding the port?")
    finally:
        hw.close()


def _credentials(endpoint: str) -> Check:
    try:
        from . import security
    except ImportError:
        return Check("credentials", "skip", "this build has no bus security module")
    d = security.credentials_dir()
    if security.insecure():
        return Check("credentials", "warn", "insecure mode (SOFTHAND_INSECURE): plain TCP, no access control",
                     "unset SOFTHAND_INSECURE outside development")
    if not d.exists():
        lvl = "warn" if security.is_loopback_endpoint(endpoint) else "FAIL"
        return Check("credentials", lvl, f"no credentials folder {d}", "run `softhand up` once or `softhand keys rotate`")
    try:
        security.check_private_dir(d)
    except Exception as e:
        return Check("credentials", "FAIL", str(e), "fix the folder's permissions (chmod 700, files 600)")
    if not (d / "ca.pem").exists():
        return Check("credentials", "FAIL", f"{d} has no ca.pem", "softhand keys rotate")
    return Check("credentials", "ok", str(d))


def _bus(args, cfg) -> tuple[list[Check], bool]:
    from .hand import Hand, HandError

    try:
        hand = Hand(args.endpoint, cfg.hand.id, zenoh_config=args.zenoh_config,
                    connect_timeout_s=args.timeout)
    except HandError as e:
        return [Check("zenoh link", "FAIL", str(e), "start the hand: softhand up (or systemctl start softhand.target)")
                ], False
    with hand:
        st = hand.status(args.timeout)
    out = [Check("zenoh link", "ok", f"router at {args.endpoint}; alive: {', '.join(st.alive) or 'nothing'}")]
    missing = st.missing(cfg.hand.n_fingers)
    out.append(Check("services", "FAIL" if missing else "ok",
                     f"not alive: {', '.join(missing)}" if missing else "board-io, force-estimator, 3 controllers",
                     "softhand up (or systemctl status 'softhand-*'; journalctl -u softhand-board-io)" if missing else ""))
    if "board-io" in st.alive:
        b = st.board
        link = b.link if b else "no board/status"
        out.append(Check("board link", "ok" if st.link_up else "FAIL",
                         f"{link}" + (f" on {b.port}: {b.board_kind} {b.firmware!r}" if b else "")
                         + (f"; last error: {b.last_error}" if b and b.last_error else ""),
                         "" if st.link_up else "check the port and the firmware (the checks above)"))
    return out, "board-io" in st.alive


def run_checks(args) -> list[Check]:
    from .cli import hand_config
    from .config import ConfigError

    checks = _package()
    try:
        cfg = hand_config(args)
        checks.append(Check("hand config", "ok", f"{cfg.source} (hand {cfg.hand.id}, {cfg.hand.kind})"))
    except ConfigError as e:
        checks.append(Check("hand config", "FAIL", str(e), "fix the key it names (docs in deploy/hands/*.toml)"))
        return checks
    checks.append(_writable("data folder", paths.data_dir(), "set SOFTHAND_DATA to a folder you may write"))
    checks.append(_writable("runtime folder", paths.runtime_base(), "set SOFTHAND_RUNTIME_DIR to a folder you may write"))
    bus, board_io_alive = _bus(args, cfg)
    serial_checks, can_open = _serial(cfg)
    checks += serial_checks
    if can_open:
        checks.append(_hello(cfg, board_io_alive))
    checks.append(_credentials(args.endpoint))
    checks += bus
    return checks


def main(args) -> int:
    t0 = time.monotonic()
    checks = run_checks(args)
    failed = [c for c in checks if c.level == "FAIL"]
    if args.json:
        print(json.dumps({"ok": not failed, "checks": [asdict(c) for c in checks],
                          "elapsed_s": round(time.monotonic() - t0, 2)}, indent=2))
    else:
        w = max(len(c.name) for c in checks)
        for c in checks:
            print(f"{c.level:>4}  {c.name:<{w}}  {c.detail}")
            if c.fix and c.level in ("FAIL", "warn"):
                print(f"{'':>4}  {'':<{w}}  fix: {c.fix}")
        print(f"{len(failed)} problem{'s' if len(failed) != 1 else ''} found" if failed else "all checks passed",
              file=sys.stderr if failed else sys.stdout)
    return 1 if failed else 0
