"""Scene files (deploy/scenes/*.toml): finger models, the object catalogue, the arm.

Loaded into typed dataclasses and validated like the hand config: an unknown
key, a wrong type or an out-of-range value raises `softhand.config.ConfigError`
naming the file, the dotted key, the value and what was expected.
"""

from __future__ import annotations

import copy
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from softhand import paths
from softhand.config import DEFAULT_SIM_PROFILE, SIM_PROFILES, ConfigError, load_section
from softhand.config import setting as _f
from softhand.contract import N_FINGERS, OBJECTS

SCENES_DIR = paths.resource("scenes")
DEFAULT_SCENE = SCENES_DIR / "default.toml"

# Simulator profiles (docs/decisions/0018-sim-profiles.md):
#   realistic  the physical plant with every nuisance at datasheet size (the default)
#   ideal      the first model (first-order pneumatics, sine ripple, quartic internal force,
#              no hysteresis or part spread): exact, for unit tests
#   harsh      the physical plant with every nuisance doubled
PROFILES = SIM_PROFILES
DEFAULT_PROFILE = DEFAULT_SIM_PROFILE
# nuisance parameters that `harsh` doubles: sizes (x2) and part deviations from nominal (1 + 2 (x - 1))
FINGER_NUISANCE = ("valve_delay_on_ms", "valve_delay_off_ms", "act_hyst_pct", "act_creep_pct", "fsr_hyst_pct",
                   "fsr_creep_pct_per_decade", "fsr_noise_counts", "fsr_preload_n", "fi_flatten",
                   "flex_hyst_deg", "flex_relax_pct", "flex_switch_noise_counts", "flex_noise_counts")
FINGER_SPREAD = ("fsr_sensitivity", "flex_span_scale", "flex_r_scale")
OBJECT_NUISANCE = ("placement_jitter_mm",)
OBJECT_SPREAD = ("fsr_share",)


@dataclass
class FingerModel:
    """One hand-made finger: pneumatics, bending, stiffness, geometry, FSR internal force."""

    # pneumatics: P_cmd = duty * p_supply_kpa, chamber follows through a first-order lag
    p_supply_kpa: float = _f(130.0, 1.0, 1000.0)
    tau_fill_s: float = _f(0.10, 0.001, 10.0)
    tau_vent_s: float = _f(0.10, 0.001, 10.0)
    ripple_kpa: float = _f(1.5, 0.0, 100.0)  # chamber ripple amplitude at 50 % duty (scales with 4d(1-d))
    pwm_hz: float = _f(30.0, 0.1, 1000.0)
    ripple_bend_gain: float = _f(0.3, 0.0, 2.0)  # share of the quasi-static bend response the ripple reaches
    # free-space bend theta_free(P) = theta_max * (1 - exp(-P / p0)), lagged by tau_bend
    theta_max_deg: float = _f(130.0, 1.0, 300.0)
    p0_kpa: float = _f(65.0, 1.0, 1000.0)
    tau_bend_s: float = _f(0.05, 0.001, 10.0)
    k_f_n_per_deg: float = _f(0.1, 1e-4, 100.0)
    # geometry: contact-point deflection d(theta) = length * (1 - cos theta) / theta (constant curvature)
    length_mm: float = _f(90.0, 10.0, 500.0)
    # FSR internal force F_i = sum_k c_k * (bend / internal_ref_deg)^k, k = 1..4
    internal_force_n: list = _f([0.8, -2.4, 3.2, -1.1])
    internal_ref_deg: float = _f(80.0, 1.0, 360.0)
    scatter_pct: float = _f(3.0, 0.0, 50.0)  # repetition-to-repetition gain scatter of F_i (1 sigma)
    scatter_rho: float = _f(0.5, 0.0, 0.99)  # correlation of that gain from one repetition to the next
    noise_n: float = _f(0.012, 0.0, 10.0)  # FSR noise (1 sigma) once loaded above noise_ramp_n
    noise_ramp_n: float = _f(0.2, 1e-3, 10.0)  # below this force the noise shrinks in proportion
    flex_noise_counts: float = _f(0.15, 0.0, 50.0)
    # part-to-part deviations of the real parts from the hand config's circuit constants
    fsr_r_scale: float = _f(1.0, 0.1, 10.0)
    flex_r_scale: float = _f(1.0, 0.1, 10.0)

    # ---- realistic / harsh profiles only (docs/sim.md "The physical plant") ----
    # valve: 3/2 solenoid, supply -> line when open, line -> exhaust when closed, driven by the
    # firmware's PWM (130 us x 256 ticks); opening / closing dead time after the coil edge
    valve_orifice_mm: float = _f(0.6, 0.05, 10.0)
    valve_cd: float = _f(0.7, 0.1, 1.0)
    valve_delay_on_ms: float = _f(7.0, 0.0, 100.0)
    valve_delay_off_ms: float = _f(5.0, 0.0, 100.0)
    # line (tubing + pneumatic low-pass filter volume) -> restriction -> finger chamber
    line_volume_ml: float = _f(8.0, 0.1, 1000.0)
    line_orifice_mm: float = _f(0.8, 0.05, 20.0)
    chamber_volume_ml: float = _f(12.0, 0.1, 1000.0)
    chamber_compliance_ml_per_kpa: float = _f(0.08, 0.0, 100.0)
    # torque of the pressure about the inextensible layer, reacted at the contact point
    chamber_area_mm2: float = _f(320.0, 1.0, 1e5)
    chamber_offset_mm: float = _f(10.0, 0.1, 100.0)
    contact_arm_mm: float = _f(45.0, 1.0, 1000.0)
    # silicone actuator: hysteresis loop +-act_hyst_pct % of the pressure, creep act_creep_pct % with act_creep_s
    act_hyst_pct: float = _f(3.0, 0.0, 50.0)
    act_hyst_span_kpa: float = _f(10.0, 0.1, 1000.0)  # pressure change that crosses from one branch to the other
    act_creep_pct: float = _f(5.0, 0.0, 50.0)
    act_creep_s: float = _f(3.0, 0.01, 1000.0)
    # FSR 408 part: datasheet R(F) curve, this part's sensitivity and pre-load, hysteresis, creep
    fsr_sensitivity: float = _f(1.0, 0.2, 5.0)
    fsr_preload_n: float = _f(0.0, 0.0, 10.0)
    fsr_hyst_pct: float = _f(10.0, 0.0, 100.0)
    fsr_hyst_span: float = _f(0.3, 0.01, 10.0)  # relative load change that crosses from one branch to the other
    fsr_creep_pct_per_decade: float = _f(5.0, 0.0, 100.0)
    fsr_noise_counts: float = _f(0.5, 0.0, 50.0)
    # internal force (strip bending): the layers touch past fi_onset_deg; power law, not a polynomial
    fi_onset_deg: float = _f(10.0, 0.0, 180.0)
    fi_ref_n: float = _f(0.5, 0.0, 100.0)  # internal force at internal_ref_deg
    fi_exp: float = _f(1.7, 0.1, 10.0)
    fi_flatten: float = _f(0.2, 0.0, 1.0)  # share of the internal contact an object flattens away ...
    fi_flatten_n: float = _f(0.5, 0.01, 100.0)  # ... once it presses this hard
    # flex sensor part: span deviation, hysteresis (play width), relaxation, valve-switching noise
    flex_span_scale: float = _f(1.0, 0.2, 5.0)
    flex_hyst_deg: float = _f(4.0, 0.0, 60.0)
    flex_relax_pct: float = _f(5.0, 0.0, 100.0)
    flex_relax_s: float = _f(2.0, 0.01, 1000.0)
    flex_switch_noise_counts: float = _f(1.5, 0.0, 50.0)


@dataclass
class SupplyModel:
    """The pressure supply shared by the valves (realistic / harsh profiles)."""

    p_set_kpa: float = _f(100.0, 1.0, 1000.0)  # regulator set-point (gauge)
    regulator_band_kpa: float = _f(5.0, 0.1, 100.0)  # proportional band: fully open this far below the set-point
    pump_free_flow_l_min: float = _f(5.0, 0.01, 1000.0)  # normal litres per minute at 0 kPa
    pump_max_kpa: float = _f(207.0, 1.0, 2000.0)  # dead-head pressure
    volume_ml: float = _f(20.0, 0.1, 10000.0)  # regulator outlet + manifold


@dataclass
class ObjectModel:
    """One object of the catalogue (a kind from the bus contract)."""

    stiffness_n_per_mm: float = _f(50.0, 1e-5, 1e7)
    hardening_n_per_mm2: float = _f(0.0, 0.0, 1e7)  # F = k x + h x^2 (x = indentation, mm)
    stiffness_jitter_pct: float = _f(0.0, 0.0, 50.0)  # per trial, 1 sigma
    mass_kg: float = _f(0.05, 1e-4, 100.0)
    friction: float = _f(0.5, 0.0, 5.0)
    distance_mm: list = _f([40.0, 40.0, 40.0])
    # elastic-plastic (cups): deformed once max(F3, F1 + F2) exceeds a yield force drawn per trial
    yield_mean_n: float = _f(0.0, 0.0, 1e4)  # 0: never deforms
    yield_sd_n: float = _f(0.0, 0.0, 1e4)
    yield_min_n: float = _f(0.05, 0.0, 1e4)  # draws are clipped to at least this
    deformed_stiffness_factor: float = _f(0.4, 0.01, 1.0)
    dent_mm: float = _f(2.0, 0.0, 100.0)
    # brittle (eggshell): broken once the squeeze exceeds a force drawn uniformly per trial
    break_min_n: float = _f(0.0, 0.0, 1e5)  # 0: never breaks
    break_max_n: float = _f(0.0, 0.0, 1e5)
    # realistic / harsh: share of the normal load carried by the strip FSR (contact area), placement jitter
    fsr_share: float = _f(1.0, 0.0, 2.0)
    placement_jitter_mm: float = _f(5.0, 0.0, 100.0)  # uniform +- this, per trial, along the finger-3 axis
    movable: bool = _f(False)  # slides between the fingers until their forces balance (else held in place)


@dataclass
class ArmModel:
    """The arm that lifts and shakes (sim/action lift-shake)."""

    g_m_s2: float = _f(9.81, 0.0, 100.0)
    lift_s: float = _f(1.0, 0.01, 60.0)  # minimum-jerk lift of height_m in this time
    shake_peak_mean_m_s2: float = _f(13.0, 0.0, 1000.0)
    shake_peak_sd_m_s2: float = _f(6.0, 0.0, 1000.0)
    shake_pulse_min_s: float = _f(0.08, 0.005, 10.0)
    shake_pulse_max_s: float = _f(0.20, 0.005, 10.0)
    slip_drop_mm: float = _f(5.0, 0.01, 1000.0)
    # realistic / harsh: the load the pads carry by friction opens the fingers (the hand above the object,
    # fingers pointing down); false: the load acts on the slip only (docs/sim.md "Inertial load on the fingers")
    finger_load: bool = _f(True)
    # realistic / harsh: each trial's shake runs along one axis in the fingers' bending plane, tilted from the
    # vertical by U(-max, +max): its sideways component is tan(tilt) x the vertical pulses above, which stay as
    # they are (docs/decisions/0027-finger-inertia-under-shake.md); 0: a vertical shake only
    shake_tilt_max_deg: float = _f(45.0, 0.0, 80.0)


@dataclass
class FingerInertiaModel:
    """The fingers' own mass shaken by the arm (realistic / harsh; docs/decisions/0027-finger-inertia-under-shake.md).

    Each finger is a uniform silicone arc (constant curvature) of its length, mass density x section x
    length + extra, pointing down from the palm. The hand's acceleration puts the opposite pseudo-force on
    that mass at its centroid; its torque about the finger's base enters the torque balance as a contact
    force at the contact arm (opening or closing). Only the arm's accelerations count: the fingers' static
    weight is taken as part of the free-bend curve (a [guess] measured in the hand's working pose).
    """

    enabled: bool = _f(True)
    density_g_cm3: float = _f(1.10, 0.1, 20.0)  # cured silicone
    section_mm2: float = _f(230.0, 1.0, 1e4)  # silicone in the finger's cross-section (outer less the chamber)
    extra_g: float = _f(2.0, 0.0, 1000.0)  # inextensible fabric layer, fibre winding, sensors, glue
    torque_scale: float = _f(1.0, 0.0, 10.0)  # the nuisance's size: harsh doubles it

    def mass_kg(self, length_mm: float) -> float:
        """One finger's mass (kg) from its length: density x section x length + extra."""
        return (self.density_g_cm3 * self.section_mm2 * length_mm * 1e-3 + self.extra_g) * 1e-3


@dataclass
class SimModel:
    """Loop-level settings."""

    catchup_max_ms: float = _f(200.0, 1.0, 10000.0)
    default_object: str = _f("none", choices=OBJECTS)


@dataclass
class Scene:
    fingers: dict = field(default_factory=dict)  # int -> FingerModel
    objects: dict = field(default_factory=dict)  # str -> ObjectModel
    arm: ArmModel = field(default_factory=ArmModel)
    sim: SimModel = field(default_factory=SimModel)
    supply: SupplyModel = field(default_factory=SupplyModel)
    finger_inertia: FingerInertiaModel = field(default_factory=FingerInertiaModel)
    source: str = ""
    profile: str = DEFAULT_PROFILE

    def object(self, kind: str) -> ObjectModel:
        try:
            return self.objects[kind]
        except KeyError:
            raise ValueError(f"scene {self.source or '<dict>'} has no object {kind!r} "
                             f"(has: {', '.join(sorted(self.objects)) or 'none'})") from None


def _numbers(file, key, value, length, lo, hi) -> list[float]:
    ok = isinstance(value, list) and len(value) == length and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi for v in value)
    if not ok:
        raise ConfigError(file, key, value, f"a list of {length} finite numbers in [{lo}, {hi}]")
    return [float(v) for v in value]


def scene_from_dict(data: dict, path: str | os.PathLike = "<dict>") -> Scene:
    if not isinstance(data, dict):
        raise ConfigError(path, "", data, "a TOML document")
    if "profile" in data:
        raise ConfigError(path, "profile", data["profile"], "no profile in a scene file (choose it with --sim-profile)")
    scene = load_section(Scene, data, path, "")
    scene.source = str(Path(path).resolve()) if path != "<dict>" else ""
    raw_f = data.get("fingers", {})
    if not isinstance(raw_f, dict):
        raise ConfigError(path, "fingers", raw_f, f"tables [fingers.1] .. [fingers.{N_FINGERS}]")
    fingers = {}
    for k, v in raw_f.items():
        if not (isinstance(k, str) and k.isdigit() and 1 <= int(k) <= N_FINGERS):
            raise ConfigError(path, f"fingers.{k}", v, f"finger numbers 1..{N_FINGERS}")
        fm = load_section(FingerModel, v, path, f"fingers.{k}")
        fm.internal_force_n = _numbers(path, f"fingers.{k}.internal_force_n", fm.internal_force_n, 4, -1e3, 1e3)
        fingers[int(k)] = fm
    for i in range(1, N_FINGERS + 1):
        fingers.setdefault(i, FingerModel())
    scene.fingers = dict(sorted(fingers.items()))
    raw_o = data.get("objects", {})
    if not isinstance(raw_o, dict):
        raise ConfigError(path, "objects", raw_o, "tables [objects.KIND]")
    objects = {}
    for k, v in raw_o.items():
        if k not in OBJECTS or k == "none":
            raise ConfigError(path, f"objects.{k}", v,
                              f"an object kind of the bus contract ({', '.join(o for o in OBJECTS if o != 'none')})")
        om = load_section(ObjectModel, v, path, f"objects.{k}")
        om.distance_mm = _numbers(path, f"objects.{k}.distance_mm", om.distance_mm, N_FINGERS, 0.0, 500.0)
        if om.break_max_n < om.break_min_n:
            raise ConfigError(path, f"objects.{k}.break_max_n", om.break_max_n, f">= break_min_n ({om.break_min_n})")
        objects[k] = om
    scene.objects = objects
    if scene.arm.shake_pulse_max_s < scene.arm.shake_pulse_min_s:
        raise ConfigError(path, "arm.shake_pulse_max_s", scene.arm.shake_pulse_max_s,
                          f">= arm.shake_pulse_min_s ({scene.arm.shake_pulse_min_s})")
    if scene.sim.default_object != "none" and scene.sim.default_object not in objects:
        raise ConfigError(path, "sim.default_object", scene.sim.default_object, "none or an object defined in [objects]")
    return scene


def apply_profile(scene: Scene, profile: str) -> Scene:
    """A copy of `scene` for a profile: `harsh` doubles every nuisance, `ideal` selects the first model."""
    if profile not in PROFILES:
        raise ConfigError(scene.source or "<scene>", "sim_profile", profile, f"one of {', '.join(PROFILES)}")
    out = copy.deepcopy(scene)
    out.profile = profile
    if profile == "harsh":
        for fm in out.fingers.values():
            _double(fm, FINGER_NUISANCE, FINGER_SPREAD)
        for om in out.objects.values():
            _double(om, OBJECT_NUISANCE, OBJECT_SPREAD)
        out.supply.pump_free_flow_l_min /= 2.0  # twice the supply droop
        out.finger_inertia.torque_scale *= 2.0  # twice the fingers' inertial torque under the arm's pulses
    return out


def _double(obj, sizes, spreads) -> None:
    for k in sizes:
        setattr(obj, k, 2.0 * getattr(obj, k))
    for k in spreads:
        setattr(obj, k, max(0.05, 1.0 + 2.0 * (getattr(obj, k) - 1.0)))


def load_scene(path: str | os.PathLike | None = None, profile: str = DEFAULT_PROFILE) -> Scene:
    """Load and validate a scene file and apply a profile (realistic, ideal, harsh)."""
    return apply_profile(_load_scene_file(path), profile)


def _load_scene_file(path: str | os.PathLike | None = None) -> Scene:
    path = Path(path or DEFAULT_SCENE)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(path, "", None, f"a readable scene file ({e.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, "", None, f"valid TOML ({e})") from None
    return scene_from_dict(data, path)
