"""Typed experiment configs: one dataclass per experiment, registered by name (docs/decisions/0020).

Each field is declared once, with its default, unit and help (`options.opt`); the CLI
builds `softhand experiment <name>` from it (so `--help` lists only that experiment's
options), the experiment reads typed attributes, and results.json's `args` is the config.
Adding an option is adding a field here, as LeRobot's `@RobotConfig.register_subclass`
configs do:

    @ExperimentConfig.register("my-experiment", module="my_experiment", help="what it measures")
    @dataclass(kw_only=True)
    class MyExperimentConfig(SingleFingerConfig):
        target_n: float = opt(2.0, "contact-force set-point", unit="N")

The library declares the configs (the CLI reads them); softhand_services holds the code
that runs them (`module`, under softhand_services.supervisor.experiments).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

from .config import DEFAULT_SIM_PROFILE, SIM_PROFILES
from .contract import FINGERS
from .options import coerce, comma_list, from_namespace, opt

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
BOARDS = ("python", "firmware")  # sim-board's board layer: Python protocol emulation, or the firmware in simavr
FIRMWARE_SIM_HAND = "fcb-sim.toml"  # the default hand of --board firmware: fcb.toml on the firmware's pty

# the paper's sizes (section VI), the defaults of the experiments that take them
PAPER_FORCES_N = (4.0, 3.0, 2.0, 1.5, 1.0, 0.5)  # Table I set-points of finger 3
PAPER_OBJECTS = ("plastic-cup", "paper-cup", "eggshell")
PAPER_TRIALS = 10
SAFE_GRASP_OBJECTS = ("plastic-cup", "paper-cup", "eggshell", "spray-can", "woolly-hat")
BASELINES = ("none", "matched", "fixed", "both")
POLICIES = ("fixed", "adaptive", "both")  # safe-grasp: the set-points, the adaptive grasp (decision 0024), both
ESTIMATION_DISTANCES_MM = (20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0)  # finger 3: bend ~25-80 deg at contact
CONTACT_SWITCH_DISTANCE_MM = (38.4, 39.7, 41.4)  # deploy/scenes/default.toml: rigid object touched at ~27 % duty
RIGID_SLOPE_N_PER_DEG = 0.5  # hardness: rigid at or above this stiffness (docs/experiments.md)
HARDNESS_RAMP_MAX_PCT = 70.0
#: safe-grasp: the approach ramp starts at this duty, well short of contact with the cups (about 27 % in the
#: sim's scene); it saves about 0.6 s per grasp, the contact itself is still made by the slow approach ramp
PRESHAPE_PCT = 20.0


def trial_seed(seed: int, obj: str, k: int) -> int:
    """Common random numbers: cup k of an object is the same cup at every set-point and controller (safe-grasp,
    over the bus or in one process: softhand_services.sim_board.grasp_loop)."""
    import numpy as np  # the CLI reads this module at start-up: numpy only when a seed is drawn

    oi = sum(ord(c) * (31 ** j) for j, c in enumerate(obj)) % (2**31)
    return int(np.random.default_rng([seed, oi, k]).integers(1, 2**31 - 1))


def _finger(text: str) -> int:
    i = int(text)
    if i not in FINGERS:
        raise ValueError(f"finger {i} is not one of {FINGERS}")
    return i


fingers_list = comma_list(_finger)
floats_list = comma_list(float)
names_list = comma_list(str)


@dataclass(kw_only=True)
class BusOptions:
    """The bus-and-hand options every command takes (before or after the subcommand)."""

    endpoint: str | None = opt(None, "router endpoint (default: $SOFTHAND_ENDPOINT or tcp/127.0.0.1:7447)",
                               metavar="tcp/HOST:PORT")
    hand: str | None = opt(None, "hand config TOML (default: $SOFTHAND_HAND or the bundled hands/sim.toml)",
                           metavar="FILE")
    hand_id: str | None = opt(None, "override the hand id, the key prefix softhand/<ID> (default: the file's"
                                    " [hand] id)", metavar="ID")
    zenoh_config: str | None = opt(None, "Zenoh JSON5 config (default: the bundled zenoh/ config for the role)",
                                   metavar="FILE")
    calibration_dir: str | None = opt(None, "where internal-force models live (default: the hand file's"
                                            " estimator.calibration_dir, under the data folder $SOFTHAND_DATA)",
                                      metavar="DIR")
    sensor_hz: int | None = opt(None, "sensor frame rate in Hz, passed to every service started (default: the"
                                      " hand's rates.sensor_hz)", unit="Hz")
    control_hz: float | None = opt(None, "controller deadline-loop rate in Hz, passed to every service started"
                                         " (default: the hand's rates.control_hz)", unit="Hz")
    log: str | None = opt(None, "log level DEBUG|INFO|WARNING|ERROR, passed to every service started; DEBUG also"
                                " shows tracebacks (default: $SOFTHAND_LOG or INFO)", choices=LOG_LEVELS,
                          metavar="LEVEL", parse=str.upper)
    insecure: bool = opt(False, "plain TCP, no authentication, no access control (development only; env"
                                " SOFTHAND_INSECURE=1)")


@dataclass(kw_only=True)
class SimOptions:
    """Which simulated hand a command starts."""

    sim_profile: str = opt(DEFAULT_SIM_PROFILE, "simulated plant: realistic (every nuisance at datasheet size),"
                                                " ideal (the exact first model, for unit tests), harsh (every"
                                                " nuisance doubled)", choices=SIM_PROFILES)
    board: str = opt("python", "simulated board: python (sim-board's protocol emulation) or firmware (the FCB"
                               f" firmware in simavr; default hand deploy/hands/{FIRMWARE_SIM_HAND})", choices=BOARDS)


@dataclass(kw_only=True)
class ViewerOptions:
    """Live viewing: the recorder's extra outputs (a file recording, where there is one, continues beside them)."""

    spawn: bool = opt(False, "spawn a Rerun viewer and stream to it (port $SOFTHAND_RERUN_PORT, default 9876)",
                      flags=("--viewer", "--spawn"))
    connect: str | None = opt(None, "stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy"
                                    " (default: none)", metavar="URL")
    serve_web: bool = opt(False, "serve Rerun's web viewer on http://127.0.0.1:$SOFTHAND_WEB_PORT (default 9090),"
                                 " for a PC without a display (open it through ssh -L 9090:127.0.0.1:9090)")


C = TypeVar("C", bound="ExperimentConfig")


@dataclass(kw_only=True)
class ExperimentConfig(BusOptions, SimOptions, ViewerOptions):
    """What every experiment run takes; a subclass per experiment adds its own options."""

    seed: int = opt(1, "random seed of the run and the simulated hand")
    out: str | None = opt(None, "results folder (default: <data>/results/<name>-<time>; ./results in a source"
                                " checkout)", metavar="DIR")
    duration_scale: float = opt(1.0, "multiply every hold and ramp time by X, e.g. 0.1 for a quick check",
                                metavar="X")
    sim: bool = opt(False, "start a private simulated hand for this run")
    gains: str | None = opt(None, "gain profile, e.g. paper (default: the hand's control.profile)",
                            metavar="PROFILE")
    yes: bool = opt(False, "do not prompt the operator (real hand)")
    reset_faults: bool = opt(False, "reset a controller fault latched before this run (logged in results.json "
                                    "`faults_reset`) instead of refusing to start; `experiment all` does this "
                                    "between its parts")

    name: ClassVar[str] = ""  # set by register
    module: ClassVar[str] = ""  # softhand_services.supervisor.experiments.<module>
    help: ClassVar[str] = ""
    REGISTRY: ClassVar[dict[str, type[ExperimentConfig]]] = {}

    def __post_init__(self) -> None:
        coerce(self)
        if self.duration_scale <= 0:
            raise ValueError(f"duration-scale {self.duration_scale}: expected > 0")

    @classmethod
    def register(cls, name: str, *, module: str, help: str) -> Callable[[type[C]], type[C]]:
        """Class decorator: `softhand experiment <name>` takes this config and runs `module`."""
        def deco(sub: type[C]) -> type[C]:
            if name in cls.REGISTRY:
                raise ValueError(f"experiment {name!r} registered twice")
            sub.name, sub.module, sub.help = name, module, help
            cls.REGISTRY[name] = sub
            return sub
        return deco

    @classmethod
    def from_namespace(cls: type[C], ns: Any, **over: Any) -> C:
        return from_namespace(cls, ns, **over)

    def replace(self: C, **over: Any) -> C:
        return dataclasses.replace(self, **over)

    def own(self) -> dict[str, Any]:
        """The options this experiment adds to ExperimentConfig's (tuples as lists), e.g. for its metrics."""
        base = {f.name for f in dataclasses.fields(ExperimentConfig)}
        return {f.name: list(v) if isinstance(v := self.__dict__[f.name], tuple) else v
                for f in dataclasses.fields(self) if f.name not in base}

    def shared(self) -> dict[str, Any]:
        """The options every experiment takes (ExperimentConfig's), for building another experiment's config."""
        return {f.name: self.__dict__[f.name] for f in dataclasses.fields(ExperimentConfig)}


def config_class(name: str) -> type[ExperimentConfig]:
    try:
        return ExperimentConfig.REGISTRY[name]
    except KeyError:
        raise ValueError(f"no experiment called {name!r} (have: {', '.join(ExperimentConfig.REGISTRY)})") from None


def part_config(name: str, base: ExperimentConfig, **over: Any) -> ExperimentConfig:
    """`name`'s config with the shared options of `base` and `over` (None: the part's own default).

    An override the part does not declare is an error: a plan that sets it is wrong."""
    cls = config_class(name)
    own = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(over) - own)
    if unknown:
        raise ValueError(f"{name} has no option {', '.join(unknown)}")
    return cls(**{**base.shared(), **{k: v for k, v in over.items() if v is not None}})


@dataclass(kw_only=True)
class SingleFingerConfig(ExperimentConfig):
    finger: int = opt(3, "the finger used (1 and 2 side by side, 3 opposable)", choices=FINGERS)


@ExperimentConfig.register("calibration", module="calibration",
                           help="fit the internal-force model of each finger (free space)")
@dataclass(kw_only=True)
class CalibrationConfig(ExperimentConfig):
    fingers: tuple[int, ...] = opt(FINGERS, "fingers to calibrate, comma list", metavar="LIST", parse=fingers_list)
    reps: int = opt(35, "free-space pressure ramps per finger, the paper's 35 (with --duration-scale < 1: scaled,"
                        " at least 4)", metavar="N")
    pressure_kpa: float = opt(60.0, "peak chamber pressure of each ramp", unit="kPa")
    from_data: str | None = opt(None, "refit offline from a CSV of finger,bend_deg,force_measured_n (no hand)",
                                metavar="CSV")
    scale: bool = opt(False, "then press each finger on the (simulated or real) scale at a few forces: per-part"
                             " gain, and the model family chosen on held-out scale error (docs/estimation.md)")


@ExperimentConfig.register("estimation-accuracy", module="estimation_accuracy",
                           help="estimated vs scale force at several distances")
@dataclass(kw_only=True)
class EstimationAccuracyConfig(SingleFingerConfig):
    distances: tuple[float, ...] = opt(ESTIMATION_DISTANCES_MM, "object distances from the finger, comma list",
                                       unit="mm", metavar="MM,...", parse=floats_list)
    reference_n: float = opt(2.0, "the scale reading to hold at each distance", unit="N")


@ExperimentConfig.register("step-response", module="step_response",
                           help="force steps under PI control, two gain profiles")
@dataclass(kw_only=True)
class StepResponseConfig(SingleFingerConfig):
    reps: int = opt(5, "repetitions of the 0 -> 3 -> 2 N steps per gain profile", metavar="N")
    parallel_profiles: bool = opt(False, "run the two gain profiles at once, the second on another finger (halves"
                                         " the wall time; `experiment all --sim` does this)")


@ExperimentConfig.register("contact-switch", module="contact_switch",
                           help="approach, contact and the switch to force control")
@dataclass(kw_only=True)
class ContactSwitchConfig(SingleFingerConfig):
    reps: int | None = opt(None, "approaches per gain profile (default: 3; 1 with --duration-scale < 1)",
                           metavar="N")


@ExperimentConfig.register("safe-grasp", module="safe_grasp", help="Table I: grasp, lift and shake fragile objects")
@dataclass(kw_only=True)
class SafeGraspConfig(ExperimentConfig):
    objects: tuple[str, ...] = opt(PAPER_OBJECTS, "objects, comma list of " + ", ".join(SAFE_GRASP_OBJECTS),
                                   metavar="LIST", parse=names_list)
    forces: tuple[float, ...] = opt(PAPER_FORCES_N, "set-points of finger 3 (fingers 1 and 2 get half), comma list",
                                    unit="N", metavar="N,...", parse=floats_list)
    trials: int = opt(PAPER_TRIALS, "trials per object and set-point", metavar="N")
    baseline: str = opt("both", "fixed-duty baselines without force control", choices=BASELINES)
    baseline_duty: float | None = opt(None, "the one fixed duty for all objects (default: the duty the"
                                            " --baseline-ref-n set-point ended at)", unit="%", metavar="PCT")
    baseline_ref_n: float = opt(2.0, "the set-point whose duty the fixed baseline copies", unit="N")
    baseline_trials: int | None = opt(None, "trials per object of the fixed baseline (default: --trials)",
                                      metavar="N")
    matched_trials: int | None = opt(None, "trials per object and set-point of the duty-matched baseline (default:"
                                           " --trials / 5, at least 1)", metavar="N")
    shake_s: float | None = opt(None, "shake duration (default: 1 s x --duration-scale, at least 0.5 s)",
                                unit="s")
    preshape_pct: float = opt(PRESHAPE_PCT, "duty the approach ramp starts from", unit="%", metavar="PCT")
    kp: float | None = opt(None, "proportional gain override on top of --gains, duty-% per N", metavar="PCT_PER_N")
    ki: float | None = opt(None, "integral gain override on top of --gains, duty-% per N*s", metavar="PCT_PER_NS")
    policy: str = opt("fixed", "fixed set-points; adaptive: one grasp that finds the force, --trials per object "
                               "(docs/decisions/0024); both: the set-points, then the adaptive grasp on the same cups",
                      choices=POLICIES)

    def __post_init__(self) -> None:
        super().__post_init__()
        bad = [x for x in self.objects if x not in SAFE_GRASP_OBJECTS]
        if bad:
            raise ValueError(f"safe-grasp objects {bad}: expected some of {', '.join(SAFE_GRASP_OBJECTS)}")


@ExperimentConfig.register("hardness", module="hardness", help="tell a hard from a soft object by bend vs force")
@dataclass(kw_only=True)
class HardnessConfig(SingleFingerConfig):
    ramp_max_pct: float = opt(HARDNESS_RAMP_MAX_PCT, "the duty ramp's end", unit="%", metavar="PCT")
    rigid_slope: float = opt(RIGID_SLOPE_N_PER_DEG, "rigid at or above this stiffness", metavar="N_PER_DEG")


@ExperimentConfig.register("all", module="all", help="every experiment above, then REPRODUCTION.md")
@dataclass(kw_only=True)
class AllConfig(ExperimentConfig):
    """`experiment all`: the parts at the paper's sizes; a size given here goes to the parts that take it."""

    lanes: int | None = opt(None, "--sim: simulated hands running experiments side by side (default 2; 1 = one"
                                  " hand)", choices=(1, 2), metavar="N")
    finger: int | None = opt(None, "the single-finger parts' finger (default: theirs, 3)", choices=FINGERS)
    reps: int | None = opt(None, "calibration ramps and step-response repetitions (default: each part's)",
                           metavar="N")
    distances: tuple[float, ...] | None = opt(None, "estimation-accuracy distances, comma list (default: its own)",
                                              unit="mm", metavar="MM,...", parse=floats_list)
    objects: tuple[str, ...] | None = opt(None, "safe-grasp objects, comma list (default: the paper's)",
                                          metavar="LIST", parse=names_list)
    forces: tuple[float, ...] | None = opt(None, "safe-grasp set-points, comma list (default: the paper's)",
                                           unit="N", metavar="N,...", parse=floats_list)
    trials: int | None = opt(None, "safe-grasp trials per set-point (default: the paper's 10)", metavar="N")


@dataclass(kw_only=True)
class DemoConfig(AllConfig):
    """`softhand demo`: `experiment all` on the simulated hand at short sizes (not an experiment of its own)."""

    lanes: int | None = opt(2, "simulated hands side by side (2: step response and contact switch on a second"
                               " hand)", choices=(1, 2), metavar="N")
    sim: bool = True


#: what `experiment all` runs, in order (the calibration first: its model is what the others use)
PAPER_EXPERIMENTS = tuple(n for n in ExperimentConfig.REGISTRY if n != "all")
