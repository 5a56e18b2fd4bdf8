"""Hand configuration: TOML files in deploy/hands, loaded into typed dataclasses.

Loading validates every key: unknown keys, wrong types and out-of-range values
raise `ConfigError` naming the file, the dotted key, the bad value and what was
expected, so a lab finds a typo before a valve moves.
"""

from __future__ import annotations

import enum
import math
import os
import tomllib
import typing
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path

from . import paths
from .contract import LAWS, Law

DEPLOY_DIR = paths.resources_root()  # bundled hand configs, scenes, Zenoh configs (softhand.paths)
REPO_ROOT = DEPLOY_DIR.parent
DEFAULT_HAND_FILE = DEPLOY_DIR / "hands" / "sim.toml"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class ConfigError(ValueError):
    def __init__(self, file: str | os.PathLike, key: str, value, expected: str):
        self.file, self.key, self.value, self.expected = str(file), key, value, expected
        super().__init__(f"{file}: key '{key}': bad value {value!r}: expected {expected}")


def rng(lo=None, hi=None, doc: str = ""):
    """Field metadata: inclusive numeric range."""
    return {"lo": lo, "hi": hi, "doc": doc}


def setting(default, lo=None, hi=None, choices=None):
    """A config field: its default, inclusive range and choice set (checked by load_section)."""
    md = {"lo": lo, "hi": hi, "choices": choices}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata=md)
    return field(default=default, metadata=md)


_f = setting  # the short name the sections below use


# ------------------------------------------------------------------ choice sets


class Drive(enum.StrEnum):
    """What steps a finger-controller: `state` every new finger state (lowest latency; the deadline
    loop is the watchdog); `tick` the control_hz clock with the newest state (RingChannel);
    `tick-cb` the same, callback-fed."""

    STATE = "state"
    TICK = "tick"
    TICK_CB = "tick-cb"


class Transfer(enum.StrEnum):
    """Switch to force control: `bumpless` (the first force output equals the current duty) or
    `paper` (duty_at_switch + Kp e_n + Ki T sum e)."""

    BUMPLESS = "bumpless"
    PAPER = "paper"


# ------------------------------------------------------------------ schema


@dataclass
class HandSection:
    id: str = _f("hand0")
    n_fingers: int = _f(3, 3, 3)
    kind: str = _f("sim", choices=("sim", "fcb"))


@dataclass
class SerialSection:
    # "sim" = the pty the sim-board creates in the runtime dir; else a device path or pyserial URL
    port: str = _f("sim")
    baud: int = _f(1_000_000, 1200, 4_000_000)
    reconnect_min_s: float = _f(0.2, 0.01, 60.0)
    reconnect_max_s: float = _f(5.0, 0.1, 600.0)
    hello_timeout_s: float = _f(1.0, 0.05, 30.0)
    keepalive_ms: float = _f(50.0, 5.0, 200.0)


@dataclass
class RatesSection:
    sensor_hz: int = _f(60, 1, 2000)
    control_hz: float = _f(60.0, 1.0, 2000.0)
    status_hz: float = _f(1.0, 0.1, 50.0)


@dataclass
class LimitsSection:
    max_duty_pct: float = _f(85.0, 0.0, 100.0)
    max_target_n: float = _f(5.0, 0.0, 100.0)
    hard_force_limit_n: float = _f(6.0, 0.1, 200.0)
    state_stale_ms: float = _f(100.0, 5.0, 10000.0)
    duty_stale_ms: float = _f(200.0, 5.0, 10000.0)
    board_watchdog_ms: float = _f(200.0, 10.0, 10000.0)
    # the board's own limits (issue 15; the firmware's limits.h, reported in HELLO and checked by board-io)
    max_on_s: float = _f(600.0, 0.01, 86400.0)  # a valve open without a break this long trips (latched)
    pressure_trip_adc: int = _f(1020, 1, 1023)  # pressure counts at or above this ...
    pressure_trip_samples: int = _f(10, 1, 255)  # ... this many 10 ms checks in a row trip (latched)
    cmd_max_age_s: float = _f(2.0, 0.01, 3600.0)  # a FingerCmd issued longer ago than this is rejected
    saturated_max_s: float = _f(2.0, 0.1, 600.0)  # force mode at the duty cap this long: latched fault
    # bend and FSR exactly unchanged this long while the duty moves >= 5 %: latched fault. 0 = off (the default
    # until every synthetic test feed carries sensor noise; real and simulated sensors always do)
    frozen_s: float = _f(0.0, 0.0, 600.0)
    # gains a FingerCmd may set (the profile's own gains are the config's): in duty-% per N and per N*s, i.e.
    # the law's units times its duty-% per unit (counts 100/255, fraction 100), so one bound fits every law
    max_cmd_kp_pct_per_n: float = _f(100.0, 0.0, 1e4)
    max_cmd_ki_pct_per_n_s: float = _f(1000.0, 0.0, 1e5)


@dataclass
class EstimatorSection:
    filter: str = _f("ema", choices=("none", "ema", "moving_average"))
    filter_cutoff_hz: float = _f(8.0, 0.1, 1000.0)
    moving_average_n: int = _f(4, 1, 256)
    contact_on_n: float = _f(0.15, 0.0, 100.0)
    contact_off_n: float = _f(0.08, 0.0, 100.0)
    calibration_dir: str = _f("../../var/calibration/sim")
    max_degree: int = _f(8, 0, 12)
    # which family `softhand calibrate` installs: auto = the smallest held-out error (decision 0023)
    model_family: str = _f("auto", choices=("auto", "paper", "branches", "conductance", "conductance-branches"))
    # quality gates (issue 15.3): a model failing any is refused by calibrate and by the estimator
    model_r2_min: float = _f(0.0, -1e9, 1.0)  # below 0 the model is worse than a constant
    model_min_samples: int = _f(50, 1, 2**31)
    model_residual_max_n: float = _f(0.3, 0.0, 1e6)
    model_internal_min_n: float = _f(-0.3, -1000.0, 0.0)  # an FSR reads >= 0: F_i far below 0 is unphysical
    model_internal_max_n: float = _f(10.0, 0.0, 1000.0)  # the bent strip alone: well below the FSR's range
    # re-zero in free space: the finger open (bend within rezero_bend_deg of the calibrated minimum) and no
    # contact for rezero_s: the residual F_c_raw becomes the offset (0: off). Limited to +-rezero_max_n
    rezero_s: float = _f(1.0, 0.0, 3600.0)
    rezero_bend_deg: float = _f(5.0, 0.0, 90.0)
    rezero_max_n: float = _f(0.1, 0.0, 10.0)


#: how the `paper` profile reads eq. 5 (docs/decisions/0017): the output "added to the current duty"
#: every sample, in the Arduino's 8-bit PWM counts
PAPER_LAW = Law.INCREMENTAL_COUNTS.value


@dataclass
class GainProfile:
    kp: float = _f(10.0, 0.0, 1e4)  # law units (duty % for *-pct) per N of force error
    ki: float = _f(1.5, 0.0, 1e5)  # law units per (N * s) of integrated error
    # how eq. 5 is read: positional|incremental x pct|fraction|counts (contract.Law, decision 0017)
    law: str = _f(Law.POSITIONAL_PCT.value, choices=LAWS)
    # set-point weighting b: a target step in force mode moves the P term by b * Kp * step (1: plain PI;
    # 0: no kick, the integral alone moves; docs/control.md, robustness)
    setpoint_weight: float = _f(1.0, 0.0, 1.0)
    # gain scheduling: the plant gain (N per duty-%) the gains were tuned on; Kp, Ki are scaled by
    # that / the measured one, within 0.5-1.5 (softhand.control.GainSchedule). 0: off
    schedule_n_per_pct: float = _f(0.0, 0.0, 10.0)


@dataclass
class ControlSection:
    profile: str = _f("paper")
    drive: Drive = _f(Drive.STATE)
    transfer: Transfer = _f(Transfer.BUMPLESS)
    approach_rate_pct_s: float = _f(20.0, 0.1, 1000.0)
    approach_start_duty_pct: float = _f(0.0, 0.0, 100.0)
    approach_max_duty_pct: float = _f(80.0, 0.0, 100.0)
    # no contact this long after the ramp reached approach_max_duty_pct: vent (idle) and say so. 0: hold there
    approach_hold_s: float = _f(5.0, 0.0, 3600.0)
    profiles: dict = _f({"paper": {"kp": 10.0, "ki": 1.5, "law": "incremental-counts"}})


@dataclass
class FsrCircuit:
    """FSR in a divider: V_out = V_cc * R_m / (R_m + R_fsr); R_fsr = r_at_1n * F^-exponent."""

    v_cc: float = _f(5.0, 0.5, 24.0)
    r_divider_ohm: float = _f(10_000.0, 1.0, 1e8)
    r_at_1n_ohm: float = _f(6_000.0, 1.0, 1e8)
    exponent: float = _f(0.8, 0.05, 5.0)
    adc_max: int = _f(1023, 1, 65535)
    force_max_n: float = _f(50.0, 0.1, 10000.0)


@dataclass
class FlexCircuit:
    """Flex sensor on the high side of a divider: V_out = V_cc * R_flex / (R_flex + R_m).

    Two-point calibration: r_flat_ohm at 0 deg, r_bent_ohm at bent_deg, linear between.
    """

    v_cc: float = _f(5.0, 0.5, 24.0)
    r_divider_ohm: float = _f(10_000.0, 1.0, 1e8)
    r_flat_ohm: float = _f(10_000.0, 1.0, 1e8)
    r_bent_ohm: float = _f(15_000.0, 1.0, 1e8)
    bent_deg: float = _f(90.0, 1.0, 360.0)
    adc_max: int = _f(1023, 1, 65535)


@dataclass
class PressureCircuit:
    """Ratiometric pressure sensor (MPX5100-like): V = V_s * (a * P + b)."""

    a_per_kpa: float = _f(0.009, 1e-6, 10.0)
    b: float = _f(0.04, -1.0, 1.0)
    adc_max: int = _f(1023, 1, 65535)


@dataclass
class FingerSection:
    flex_channel: int = _f(0, 0, 15)
    fsr_channel: int = _f(3, 0, 15)
    pressure_channel: int = _f(6, 0, 15)
    valve_pin: int = _f(2, 0, 69)
    calibration_file: str = _f("")
    fsr: FsrCircuit = field(default_factory=FsrCircuit)
    flex: FlexCircuit = field(default_factory=FlexCircuit)
    pressure: PressureCircuit = field(default_factory=PressureCircuit)


# the sim-board's plant profiles (services/sim_board/scene.py, docs/decisions/0018-sim-profiles.md)
SIM_PROFILES = ("realistic", "ideal", "harsh")
DEFAULT_SIM_PROFILE = "realistic"


@dataclass
class SimSection:
    scene: str = _f("../scenes/default.toml")
    seed: int = _f(1, 0, 2**63 - 1)
    physics_hz: float = _f(1000.0, 100.0, 20000.0)
    truth_hz: float = _f(100.0, 1.0, 2000.0)


@dataclass
class RealtimeSection:
    """Scheduling of the hot-path services (board-io, force-estimator, finger-controllers; softhand.realtime)."""

    # SCHED_FIFO priority where the OS permits it (CAP_SYS_NICE; refused: normal priority, said in the status);
    # 0 = the ordinary scheduler (the default: under a garbage flood on a loaded host, FIFO services starved
    # the router and the test's own session). 10: above every ordinary process, below the kernel's RT threads
    priority: int = _f(0, 0, 99)
    nice: int = _f(0, -20, 19)  # with priority 0: the ordinary scheduler's nice value (below 0 needs CAP_SYS_NICE)
    cpus: str = _f("")  # CPU list for them, e.g. "1" or "0-1"; "" = any CPU
    gc_freeze: bool = _f(True)  # gc.freeze() after start-up and rare young collections


COLOCATE_HOPS = ("direct", "session")


@dataclass
class DeploySection:
    """Where the hand's services run (docs/decisions/0025-colocated-hand-core.md)."""

    # false: board-io, force-estimator and each finger-controller are processes of their own; true: one
    # process, hand-core, runs them as nodes on one Zenoh session (`softhand up --colocate` says the same)
    colocate: bool = _f(False)
    # hand-core's in-process hop: `direct` (the put calls the subscriber in the putting thread) or
    # `session` (Zenoh's same-session delivery, on its callback threads)
    hop: str = _f("direct", choices=COLOCATE_HOPS)


@dataclass
class HandConfig:
    hand: HandSection = field(default_factory=HandSection)
    serial: SerialSection = field(default_factory=SerialSection)
    rates: RatesSection = field(default_factory=RatesSection)
    limits: LimitsSection = field(default_factory=LimitsSection)
    estimator: EstimatorSection = field(default_factory=EstimatorSection)
    control: ControlSection = field(default_factory=ControlSection)
    fingers: dict = field(default_factory=dict)  # int -> FingerSection
    sim: SimSection = field(default_factory=SimSection)
    realtime: RealtimeSection = field(default_factory=RealtimeSection)
    deploy: DeploySection = field(default_factory=DeploySection)
    source: str = ""

    # -------------------------------------------------------------- helpers
    def finger(self, i: int) -> FingerSection:
        return self.fingers[i]

    def resolve(self, p: str) -> Path:
        """A path from the file, relative to the file's own folder (`var/` beside the bundle: the data folder)."""
        path = Path(os.path.expanduser(p))
        if not path.is_absolute() and self.source:
            path = paths.redirect_data(Path(self.source).parent / path)
        return path.resolve()

    def calibration_path(self, i: int) -> Path:
        f = self.fingers[i].calibration_file or f"finger{i}.json"
        p = Path(os.path.expanduser(f))
        if p.is_absolute():
            return p
        return self.resolve(self.estimator.calibration_dir) / p

    def gains(self, profile: str | None = None) -> GainProfile:
        name = profile or self.control.profile
        try:
            return self.control.profiles[name]
        except KeyError:
            raise ConfigError(self.source, f"control.profiles.{name}", None,
                              f"a gain profile (have: {', '.join(self.control.profiles)})") from None


# ------------------------------------------------------------------ loading


def _expect(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(file, key, value, tp, md):
    choices = md.get("choices") if md else None
    lo = md.get("lo") if md else None
    hi = md.get("hi") if md else None
    if isinstance(tp, type) and issubclass(tp, enum.StrEnum):
        names = [m.value for m in tp]
        if not isinstance(value, str) or value not in names:
            raise ConfigError(file, key, value, f"one of {', '.join(names)}")
        return tp(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, key, value, "true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(file, key, value, f"an integer{_range_txt(lo, hi)}")
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(file, key, value, f"a finite number{_range_txt(lo, hi)}")
        value = float(value)
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(file, key, value, "a string" + (f" ({'|'.join(choices)})" if choices else ""))
        if choices and value not in choices:
            raise ConfigError(file, key, value, f"one of {', '.join(choices)}")
        return value
    if lo is not None and value < lo or hi is not None and value > hi:
        raise ConfigError(file, key, value, f"a value{_range_txt(lo, hi)}")
    return value


def _range_txt(lo, hi) -> str:
    if lo is not None and hi is not None:
        return f" in [{lo}, {hi}]"
    if lo is not None:
        return f" >= {lo}"
    if hi is not None:
        return f" <= {hi}"
    return ""


def load_section(cls, table, file, prefix: str):
    """Build dataclass `cls` from a TOML table, validating every key."""
    if not isinstance(table, dict):
        raise ConfigError(file, prefix, table, f"a table [{prefix}]")
    hints = typing.get_type_hints(cls)
    names = {f_.name for f_ in fields(cls)}
    for k in table:
        if k not in names or k == "source":
            raise ConfigError(file, f"{prefix}.{k}" if prefix else k, table[k],
                              f"no such key (known: {', '.join(sorted(names - {'source'}))})")
    kwargs = {}
    for f_ in fields(cls):
        if f_.name not in table:
            continue
        key = f"{prefix}.{f_.name}" if prefix else f_.name
        tp = hints[f_.name]
        val = table[f_.name]
        if is_dataclass(tp):
            kwargs[f_.name] = load_section(tp, val, file, key)
        elif tp is dict or typing.get_origin(tp) is dict:
            kwargs[f_.name] = val  # handled by the caller
        else:
            kwargs[f_.name] = _coerce(file, key, val, tp, f_.metadata)
    return cls(**kwargs)


def load_hand(path: str | os.PathLike | None = None) -> HandConfig:
    """Load and validate a hand config (default: deploy/hands/sim.toml)."""
    path = Path(path or os.environ.get("SOFTHAND_HAND") or DEFAULT_HAND_FILE)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(path, "", None, f"a readable file ({e.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, "", None, f"valid TOML ({e})") from None
    return hand_from_dict(data, path)


def hand_from_dict(data: dict, path: str | os.PathLike = "<dict>") -> HandConfig:
    raw_fingers = data.get("fingers", {})
    raw_profiles = data.get("control", {}).get("profiles", None) if isinstance(data.get("control"), dict) else None
    cfg = load_section(HandConfig, {k: v for k, v in data.items()}, path, "")
    cfg.source = str(Path(path).resolve()) if path != "<dict>" else ""
    # fingers: [fingers.1] ... [fingers.N], exactly 1..n_fingers
    if not isinstance(raw_fingers, dict):
        raise ConfigError(path, "fingers", raw_fingers, "tables [fingers.1] .. [fingers.3]")
    fingers = {}
    for k, v in raw_fingers.items():
        if not (isinstance(k, str) and k.isdigit() and 1 <= int(k) <= cfg.hand.n_fingers):
            raise ConfigError(path, f"fingers.{k}", v, f"finger numbers 1..{cfg.hand.n_fingers}")
        fingers[int(k)] = load_section(FingerSection, v, path, f"fingers.{k}")
    for i in range(1, cfg.hand.n_fingers + 1):
        fingers.setdefault(i, FingerSection(flex_channel=i - 1, fsr_channel=i + 2, pressure_channel=i + 5, valve_pin=i + 1))
    cfg.fingers = dict(sorted(fingers.items()))
    # gain profiles: [control.profiles.NAME] kp, ki
    profiles = {"paper": GainProfile(10.0, 1.5, law=PAPER_LAW)}
    if raw_profiles is not None:
        if not isinstance(raw_profiles, dict):
            raise ConfigError(path, "control.profiles", raw_profiles, "tables [control.profiles.NAME]")
        for name, tbl in raw_profiles.items():
            profiles[name] = load_section(GainProfile, tbl, path, f"control.profiles.{name}")
    cfg.control.profiles = profiles
    if cfg.control.profile not in profiles:
        raise ConfigError(path, "control.profile", cfg.control.profile, f"one of the profiles: {', '.join(profiles)}")
    # cross-field checks
    try:
        from .realtime import parse_cpus

        parse_cpus(cfg.realtime.cpus)
    except ValueError as err:
        raise ConfigError(path, "realtime.cpus", cfg.realtime.cpus, f"a CPU list like \"1\" or \"0-1,3\" ({err})") from None
    e = cfg.estimator
    if e.contact_off_n > e.contact_on_n:
        raise ConfigError(path, "estimator.contact_off_n", e.contact_off_n, f"<= estimator.contact_on_n ({e.contact_on_n}) for hysteresis")
    lim = cfg.limits
    if lim.max_target_n >= lim.hard_force_limit_n:
        raise ConfigError(path, "limits.max_target_n", lim.max_target_n, f"< limits.hard_force_limit_n ({lim.hard_force_limit_n})")
    if cfg.control.approach_max_duty_pct > lim.max_duty_pct:
        raise ConfigError(path, "control.approach_max_duty_pct", cfg.control.approach_max_duty_pct,
                          f"<= limits.max_duty_pct ({lim.max_duty_pct})")
    # the safety chain's timing must nest, or the watchdogs trip during normal work
    period_ms = 1000.0 / cfg.rates.sensor_hz
    if 2 * cfg.serial.keepalive_ms > lim.board_watchdog_ms:
        raise ConfigError(path, "serial.keepalive_ms", cfg.serial.keepalive_ms,
                          f"<= half of limits.board_watchdog_ms ({lim.board_watchdog_ms}): two keep-alives per window")
    if lim.duty_stale_ms < 2 * max(50.0, period_ms):
        raise ConfigError(path, "limits.duty_stale_ms", lim.duty_stale_ms,
                          f">= {2 * max(50.0, period_ms):g} (two controller keep-alives of 50 ms or sensor periods)")
    if lim.state_stale_ms < 2 * period_ms:
        raise ConfigError(path, "limits.state_stale_ms", lim.state_stale_ms,
                          f">= {2 * period_ms:g} (two sensor periods at rates.sensor_hz {cfg.rates.sensor_hz})")
    if cfg.serial.reconnect_min_s > cfg.serial.reconnect_max_s:
        raise ConfigError(path, "serial.reconnect_min_s", cfg.serial.reconnect_min_s, "<= serial.reconnect_max_s")
    chans = []
    for i, f_ in cfg.fingers.items():
        chans += [f_.flex_channel, f_.fsr_channel, f_.pressure_channel]
        if f_.flex.r_bent_ohm == f_.flex.r_flat_ohm:
            raise ConfigError(path, f"fingers.{i}.flex.r_bent_ohm", f_.flex.r_bent_ohm, "a value different from r_flat_ohm")
    if len(set(chans)) != len(chans):
        raise ConfigError(path, "fingers.*.*_channel", chans, "each ADC channel used once")
    return cfg


# ------------------------------------------------------------ runtime paths


def endpoint_port(endpoint: str) -> int:
    try:
        return int(endpoint.rsplit(":", 1)[1])
    except (IndexError, ValueError):
        raise ConfigError("--endpoint", "endpoint", endpoint, "tcp/HOST:PORT") from None


def runtime_dir(hand_id: str, endpoint: str) -> Path:
    """Per-hand, per-bus scratch folder (sim pty link, pid files): unique per test."""
    base = paths.runtime_base()
    d = base / f"{hand_id}-{endpoint_port(endpoint)}"
    if not base.exists():
        base.mkdir(parents=True, exist_ok=True, mode=0o700)
    d.mkdir(exist_ok=True, mode=0o700)
    for p in (base, d):
        _check_not_planted(p)
    return d


def _check_not_planted(p: Path) -> None:
    """A predictable /tmp name can be made first by another user, with a board.pty link to their own
    pty inside: refuse a runtime folder that is not ours or that others may write to."""
    import stat as _stat

    st = os.lstat(p)
    if not _stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o022:
        raise ConfigError(str(p), "runtime folder", f"uid {st.st_uid} mode {_stat.S_IMODE(st.st_mode):04o}",
                          f"a directory owned by uid {os.getuid()} that only its owner may write to")


def sim_pty_link(hand_id: str, endpoint: str) -> Path:
    return runtime_dir(hand_id, endpoint) / "board.pty"
