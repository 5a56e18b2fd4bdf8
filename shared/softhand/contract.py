"""The bus contract: every key and every message that crosses a process boundary.

Each message is declared once, below, as a typed dataclass: its annotations carry
the unit, range, length, choice set and meaning of every field
(`Annotated[float, Range(0, 100), Unit("%"), "meaning"]`). From that one
declaration `softhand.schema` derives validation and encoding, `softhand.topics`
the keys and QoS, and `softhand.busdoc` the message tables of docs/bus.md. Payloads
are msgpack maps with string keys and a schema version `v`; decoding validates
types, ranges and lengths and raises `ContractError` (one specific type) so services
can count bad input and carry on.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import field
from typing import Annotated

from .choices import (
    LAWS,
    LINK_STATES,
    MODEL_FAMILIES,
    MODES,
    OBJECTS,
    SENSOR_FAULTS,
    SENSORS,
    SIM_ACTIONS,
    Law,
    LinkState,
    Mode,
    ModelFamily,
    ObjectKind,
    SensorFaultKind,
    SensorKind,
    SimActionKind,
)
from .schema import (
    MAX_PAYLOAD_BYTES,
    SCHEMA_VERSION,
    ContractError,
    F,
    Length,
    MaxLen,
    Message,
    Range,
    Unit,
    message,
    unpack,
)

__all__ = [
    "ALL_MESSAGES", "FINGERS", "MAX_PAYLOAD_BYTES", "N_FINGERS", "SCHEMA_VERSION", "BoardStatus",
    "CalibrationModel", "ContractError", "F", "FingerCmd", "FingerControl", "FingerDuty", "FingerState",
    "Keys", "LAWS", "LINK_STATES", "MODEL_FAMILIES", "MODES", "OBJECTS", "SENSORS", "SENSOR_FAULTS", "SIM_ACTIONS",
    "Law", "LinkState", "Message", "Mode", "ModelFamily", "ObjectKind", "SensorFaultKind", "SensorKind", "SensorFrame",
    "ServiceStatus", "SimAction", "SimActionKind", "SimScene", "SimTruth", "unpack",
]

N_FINGERS = 3
FINGERS = (1, 2, 3)


# ------------------------------------------------------------------- keys


class Keys:
    """Key-expression helpers for one hand: `softhand/<hand>/...` (patterns in softhand.topics)."""

    def __init__(self, hand: str = "hand0"):
        if not hand or any(c in hand for c in "/*?$#@ "):
            raise ValueError(f"hand id {hand!r} must be a plain key chunk (no / * ? $ # @ or space)")
        self.hand = hand
        self.prefix = f"softhand/{hand}"
        self.all = f"{self.prefix}/**"
        self.sensors = f"{self.prefix}/board/sensors"
        self.board_status = f"{self.prefix}/board/status"
        self.sim_truth = f"{self.prefix}/sim/truth"
        self.sim_scene = f"{self.prefix}/sim/scene"
        self.sim_action = f"{self.prefix}/sim/action"
        self.alive_all = f"{self.prefix}/alive/*"
        self.status_all = f"{self.prefix}/status/*"
        self.finger_all_state = f"{self.prefix}/finger/*/state"

    def _finger(self, i: int, leaf: str) -> str:
        if i not in FINGERS:
            raise ValueError(f"finger {i} is not one of {FINGERS}")
        return f"{self.prefix}/finger/{i}/{leaf}"

    def state(self, i: int) -> str:
        return self._finger(i, "state")

    def cmd(self, i: int) -> str:
        return self._finger(i, "cmd")

    def duty(self, i: int) -> str:
        return self._finger(i, "duty")

    def control(self, i: int) -> str:
        return self._finger(i, "control")

    def calibration(self, i: int) -> str:
        if i not in FINGERS:
            raise ValueError(f"finger {i} is not one of {FINGERS}")
        return f"{self.prefix}/calibration/{i}"

    def alive(self, service: str) -> str:
        return f"{self.prefix}/alive/{service}"

    def status(self, service: str) -> str:
        return f"{self.prefix}/status/{service}"

    def finger_of(self, key: str) -> int | None:
        """`softhand/h/finger/2/duty` -> 2 (None when the key names no finger)."""
        parts = key.split("/")
        try:
            i = parts.index("finger")
            f = int(parts[i + 1])
        except (ValueError, IndexError):
            return None
        return f if f in FINGERS else None


# ------------------------------------------------------- field types

TimeNs = Annotated[int, Range(0, 2**63 - 1), Unit("ns")]
Count = Annotated[int, Range(0, 2**63 - 1)]
Finger = Annotated[int, Range(1, N_FINGERS)]
DutyPct = Annotated[float, Range(0.0, 100.0), Unit("%")]
ForceN = Annotated[float, Range(-1000.0, 1000.0), Unit("N")]
ForcePosN = Annotated[float, Range(0.0, 1000.0), Unit("N")]
AngleDeg = Annotated[float, Range(-360.0, 360.0), Unit("degree")]
Adc3 = Annotated[list[int], Range(0, 1023), Length(N_FINGERS), Unit("ADC count")]
Duty3Pct = Annotated[list[float], Range(0.0, 100.0), Length(N_FINGERS), Unit("%")]
Pressure3Kpa = Annotated[list[float], Range(-200.0, 1000.0), Length(N_FINGERS), Unit("kPa")]
Text = Annotated[str, MaxLen(1024)]
Scalars = Mapping[str, int | float | str | bool]  # a msgpack map: str -> scalar


def _zeros() -> list[float]:
    return [0.0] * N_FINGERS


# ------------------------------------------------------------ messages


@message
class SensorFrame(Message):
    """board/sensors: one raw sensor frame as the board sent it."""

    seq: Annotated[Count, "sensor frame number: the board's frame counter (one counter over all its frame types) "
                          "unwrapped to 64 bit, minus the non-sensor frames (STATUS, HELLO) board-io received, so "
                          "it steps by exactly 1 per sensor frame; strictly increasing, also across reconnects. A "
                          "jump is a lost frame (on the serial link, or rejected by board-io); link losses are also "
                          "counted in `board/status` `seq_gaps`"]
    t_ns: Annotated[TimeNs, "`time.time_ns()` when the frame reached board-io (the latency origin)"]
    board_us: Annotated[int, Range(0, 2**32 - 1), Unit("µs"), "board clock when it sampled, wraps at 2^32"]
    flex_adc: Annotated[Adc3, "bend sensor divider, per finger 1..3"]
    fsr_adc: Annotated[Adc3, "FSR divider, per finger"]
    pressure_adc: Annotated[Adc3, "chamber pressure sensor, per finger"]
    pressure_kpa: Annotated[Pressure3Kpa, "gauge pressure from `pressure_adc` and `[fingers.i.pressure]` of the "
                                          "hand config"]


@message
class BoardStatus(Message):
    """board/status: link state and counters of board-io and the board."""

    t_ns: Annotated[TimeNs, "when published"]
    link: Annotated[LinkState, "serial link to the board"]
    port: Annotated[str, "serial device or URL board-io uses"]
    firmware: Annotated[str, "from the board's HELLO (empty before the first HELLO)"] = ""
    board_kind: Annotated[str, "`sim-board`, `fcb`, `fcb-simavr` (empty before HELLO)"] = ""
    protocol_version: Annotated[int, Range(0, 255), "serial protocol version of the board (0 before HELLO)"] = 0
    sensor_rate_hz: Annotated[int, Range(0, 100000), Unit("Hz"), "sensor rate the board announced"] = 0
    frames_good: Annotated[Count, "valid frames decoded"] = 0
    frames_bad: Annotated[Count, "frames dropped (CRC, length, COBS, type, overlong)"] = 0
    bytes_dropped: Annotated[Count, "bytes in dropped frames"] = 0
    seq_gaps: Annotated[Count, "board frames lost (seq jumps)"] = 0
    reconnects: Annotated[Count, "times the link came back after being lost"] = 0
    stale_vents: Annotated[Count, "fingers vented because their duty went stale (200 ms)"] = 0
    board_watchdog_trips: Annotated[Count, "from the board's STATUS: its 200 ms watchdog vented"] = 0
    board_watchdog_vented: Annotated[bool, "the board's watchdog holds the valves vented now"] = False
    board_rx_bad: Annotated[Count, "frames the board dropped (its counter, wraps at 65536)"] = 0
    bus_bad_msgs: Annotated[Count, "bad payloads board-io received on the bus"] = 0
    duty_pct: Annotated[Duty3Pct, "duty board-io last wrote, per finger (after clamp and stale rule)"] = field(
        default_factory=_zeros)
    board_duty_pct: Annotated[Duty3Pct, "duty the board reports it applies"] = field(default_factory=_zeros)
    last_error: Annotated[Text, "why the link went down or a connect failed"] = ""
    board_trip: Annotated[list[int], Range(0, 255), Length(N_FINGERS),
                          "the board's latched limit trips per finger (serial protocol `TRIP_*` bits: 1 "
                          "over-pressure, 2 on-time), until `reset`"] = field(default_factory=lambda: [0] * N_FINGERS)
    held: Annotated[list[int], Range(0, 1), Length(N_FINGERS),
                    "1: board-io holds the finger vented (after a stale duty, a board watchdog vent or trip, a "
                    "reconnect) until its controller sends duty 0"] = field(default_factory=lambda: [0] * N_FINGERS)
    duty_rejected: Annotated[Count, "non-zero duties answered with 0 because the finger was held"] = 0
    # issue 15: one writer per finger, and the pressure input checked by board-io
    writer_rejected: Annotated[Count, "duties never applied: not from finger-controller-<i>'s session (bound to "
                                      "the first stamped duty after its `alive/` token appears), or not newer "
                                      "than its last (a replay)"] = 0
    sensor_fault: Annotated[list[int], Range(0, 1), Length(N_FINGERS),
                            "1: board-io latched a sensor fault (pressure input open or frozen) and vents the "
                            "finger until `reset`"] = field(default_factory=lambda: [0] * N_FINGERS)
    sensor_fault_reason: Annotated[Text, "the newest latched sensor fault, `finger <i>: <reason>`"] = ""


@message
class FingerState(Message):
    """finger/<i>/state: the force estimate for one finger, one per sensor frame."""

    finger: Annotated[Finger, "1..3, same as in the key"]
    seq: Annotated[Count, "`seq` of the sensor frame it was computed from"]
    t_ns: Annotated[TimeNs, "`t_ns` of that sensor frame"]
    bend_deg: Annotated[AngleDeg, "bend from the flex sensor"]
    force_measured_n: Annotated[ForcePosN, "FSR reading"]
    force_internal_n: Annotated[ForceN, "modelled internal force at this bend (calibration)"]
    force_contact_n: Annotated[ForcePosN, "estimated contact force, filtered, >= 0"]
    force_contact_raw_n: Annotated[ForceN, "measured minus internal, unfiltered (may be negative)"]
    contact: Annotated[bool, "contact flag (with hysteresis)"]
    saturated: Annotated[bool, "the FSR reading is at its top of range"] = False
    model_degree: Annotated[int, Range(-1, 32), "degree of the internal-force model; -1 = no model"] = -1
    # contact quality (issue 19, softhand.slip): incipient slip at a steady drive
    slip: Annotated[bool, "incipient slip: the contact force fell fast (or the bend moved) while the chamber "
                          "pressure did not fall; held 0.25 s after the last detection"] = False
    slip_rate_n_s: Annotated[float, Range(-1e4, 1e4), Unit("N/s"),
                             "the contact force's drop rate over the last 0.1 s (least squares; > 0 falling)"] = 0.0
    slip_events: Annotated[Count, "slip episodes of this finger since the estimator started"] = 0


@message
class FingerCmd(Message):
    """finger/<i>/cmd: what a finger should do. Hand limits are checked by the controller."""

    mode: Annotated[Mode, "`idle` vents; `duty` open loop; `approach` ramps until contact then force control; "
                          "`force` PI at once; `reset` clears a latched fault"]
    target_n: Annotated[ForcePosN | None, "contact-force set-point; required for `force`, `approach`; the "
                                          "controller rejects it above `limits.max_target_n`"] = None
    duty_pct: Annotated[DutyPct | None, "required for `duty`; rejected above `limits.max_duty_pct`"] = None
    kp: Annotated[float | None, Range(0.0, 1e4), Unit("%/N"),
                  "proportional gain override, in the law's units per N (% duty per N for `positional-pct`)"] = None
    ki: Annotated[float | None, Range(0.0, 1e5), Unit("%/(N·s)"),
                  "integral gain override, in the law's units per N·s"] = None
    source: Annotated[str | None, "free text: who sent it (logs, events)"] = ""
    law: Annotated[Law | None, "how eq. 5 is read (docs/decisions/0017); absent keeps the controller's"] = None
    # commands that expire (issue 15)
    seq: Annotated[Count | None, "per-`source` counter; a command whose seq is not above the last one accepted "
                                 "from that source is rejected (a replay)"] = None
    issued_ns: Annotated[TimeNs | None, "wall clock when issued; older than `limits.cmd_max_age_s` (or as far in "
                                        "the future) is rejected"] = None
    lease_s: Annotated[float | None, Range(0.01, 3600.0), Unit("s"),
                       "the command holds only while the same `source` renews it (sends it again) within "
                       "`lease_s`; then the controller vents and goes idle. Absent: no lease (`softhand cmd`)"] = None

    def _post_validate(self) -> None:
        if self.source is None:
            self.source = ""
        if self.mode in ("force", "approach") and self.target_n is None:
            raise ContractError(f"mode {self.mode!r} needs target_n")
        if self.mode == "duty" and self.duty_pct is None:
            raise ContractError("mode 'duty' needs duty_pct")


@message
class FingerDuty(Message):
    """finger/<i>/duty: the valve duty the controller wants, answering state `seq`."""

    finger: Annotated[Finger, "1..3, same as in the key"]
    seq: Annotated[Count, "`seq` of the state/sensor frame it answers (0 when open loop)"]
    t_ns: Annotated[TimeNs, "`t_ns` of that frame (open loop: publish time)"]
    duty_pct: Annotated[DutyPct, "valve duty wanted; board-io clamps to `limits.max_duty_pct`"]
    mode: Annotated[Mode, "controller mode that produced it (`idle` is applied as 0)"]
    t_pub_ns: Annotated[TimeNs, "`time.time_ns()` at publish (bus-hop latency); 0 if unknown"] = 0


@message
class FingerControl(Message):
    """finger/<i>/control: the controller's internals and events, every step."""

    finger: Annotated[Finger, "1..3"]
    seq: Annotated[Count, "`seq` of the state it answers"]
    t_ns: Annotated[TimeNs, "`t_ns` of that state"]
    mode: Annotated[Mode, "current mode"]
    target_n: Annotated[ForcePosN, "current set-point (0 when none)"]
    force_contact_n: Annotated[ForcePosN, "force it controlled on"]
    error_n: Annotated[ForceN, "target minus force"]
    p_term: Annotated[float, Range(-1e6, 1e6), Unit("%"), "P term, % duty"]
    i_term: Annotated[float, Range(-1e6, 1e6), Unit("%"), "I term, % duty"]
    duty_pct: Annotated[DutyPct, "duty it published"]
    saturated: Annotated[bool, "duty at a limit (anti-windup active)"]
    contact: Annotated[bool, "contact flag it saw"]
    fault: Annotated[Text, "latched fault, empty when none (`reset` clears)"] = ""
    event: Annotated[Text, "what happened this step, `; `-joined; a rejected command reads "
                           "`rejected <mode>: <reason>`"] = ""
    cmds_accepted: Annotated[Count, "commands accepted so far"] = 0
    cmds_rejected: Annotated[Count, "commands rejected so far"] = 0
    bad_msgs: Annotated[Count, "bad payloads received"] = 0
    stale_vents: Annotated[Count, "vents because the finger state went stale (100 ms)"] = 0


@message
class CalibrationModel(Message):
    """calibration/<i> (queryable) and the per-finger model file: F_i(bend).

    F_i(x) = sum_d coeffs[d] * ((x - x_offset_deg) / x_scale_deg) ** d; the scaled
    basis keeps the fit well conditioned up to degree 8 on 0-120 degrees.
    """

    finger: Annotated[Finger, "1..3"]
    degree: Annotated[int, Range(0, 16), "polynomial degree chosen (by BIC)"]
    coeffs: Annotated[list[float], Range(-1e9, 1e9), MaxLen(17),
                      "`degree + 1` coefficients, lowest power first, of the scaled basis"]
    x_offset_deg: Annotated[AngleDeg, "basis offset"]
    x_scale_deg: Annotated[float, Range(1e-6, 1000.0), Unit("degree"),
                           "basis scale: x = (bend - x_offset_deg) / x_scale_deg"]
    bic: Annotated[list[float], Range(-1e12, 1e12), MaxLen(17), "BIC of each degree tried, index = degree"]
    r2: Annotated[float, Range(-1e9, 1.0), "coefficient of determination of the chosen fit"]
    residual_std_n: Annotated[float, Range(0.0, 1e6), Unit("N"), "residual standard deviation"]
    n: Annotated[int, Range(1, 2**31), "number of samples fitted"]
    bend_min_deg: Annotated[AngleDeg, "bend range of the data (lower)"]
    bend_max_deg: Annotated[AngleDeg, "bend range of the data (upper, >= bend_min_deg)"]
    created_ns: Annotated[TimeNs, "when fitted"]
    source: Annotated[Text, "what data it was fitted from"] = ""
    # issue 19 / decision 0023; absent (nil) in files written before: the paper's polynomial, no correction
    family: Annotated[ModelFamily | None, "model family (docs/decisions/0023); nil: `paper`"] = None
    coeffs_unloading: Annotated[list[float] | None, Range(-1e9, 1e9), MaxLen(17),
                                "`*branches` families: the unloading branch's coefficients (same degree)"] = None
    branch_deadband_deg: Annotated[float | None, Range(0.0, 90.0), Unit("degree"),
                                   "play of the branch selector: the bend must travel this far to switch"] = None
    fsr_exponent: Annotated[float | None, Range(0.1, 1.0),
                            "domain exponent beta: the polynomial is of F^beta; nil: 1 (force, the paper)"] = None
    gain: Annotated[float | None, Range(0.01, 100.0), "per-part gain from `calibrate --scale`; nil: 1"] = None
    offset_n: Annotated[ForceN | None, "per-part offset from `calibrate --scale` (pre-load), in contact; nil: 0"] = None
    internal_gain: Annotated[float | None, Range(-10.0, 10.0),
                             "share of F_i added back in contact (strip flattened by the load), --scale; nil: 0"] = None
    creep_per_decade: Annotated[float | None, Range(0.0, 1.0),
                                "FSR creep: reading / (1 + c log10(1 + load time in s)), --scale; nil: 0"] = None
    fsr_hyst: Annotated[float | None, Range(0.0, 1.0),
                        "FSR over-reading on the unloading branch: raw / (1 + a u), --scale; nil: 0"] = None
    fsr_hyst_span: Annotated[float | None, Range(0.001, 10.0),
                             "fall of ln F_m that crosses fully to the unloading branch; nil: none"] = None
    held_out_rms_n: Annotated[float | None, Range(0.0, 1e6), Unit("N"),
                              "held-out RMS error the family was chosen by; nil: not computed"] = None
    scale_n: Annotated[int | None, Range(0, 2**31), "reference (scale) readings behind the correction; nil: 0"] = None
    # decision 0026: the valve pressure as a second regressor of the scale correction; nil: none
    pressure_coeffs: Annotated[list[float] | None, Range(-1e9, 1e9), MaxLen(17),
                               "P_free(bend) in kPa, the pressure holding the bend in free space, on the same "
                               "scaled basis as `coeffs`; nil: no pressure term"] = None
    pressure_gain_n_per_kpa: Annotated[float | None, Range(-10.0, 10.0),
                                       "in contact + k (pressure - P_free(bend)), --scale; nil: 0"] = None
    pressure_tau_s: Annotated[float | None, Range(0.0, 10.0), Unit("s"),
                              "first-order lag from the valve's line pressure to the chamber's, fitted in free "
                              "space with P_free; nil: 0 (none)"] = None

    @property
    def family_name(self) -> str:
        return str(self.family or ModelFamily.PAPER.value)

    def _post_validate(self) -> None:
        if len(self.coeffs) != self.degree + 1:
            raise ContractError(f"coeffs: degree {self.degree} needs {self.degree + 1} coefficients, "
                                f"got {len(self.coeffs)}")
        if self.bend_max_deg < self.bend_min_deg:
            raise ContractError("bend_max_deg below bend_min_deg")
        fam = self.family_name
        branched = fam in (ModelFamily.BRANCHES, ModelFamily.CONDUCTANCE_BRANCHES)
        if branched != (self.coeffs_unloading is not None):
            raise ContractError(f"coeffs_unloading: family {fam} "
                                f"{'needs' if branched else 'takes no'} unloading coefficients")
        if self.coeffs_unloading is not None and len(self.coeffs_unloading) != self.degree + 1:
            raise ContractError(f"coeffs_unloading: degree {self.degree} needs {self.degree + 1} coefficients")
        if (self.pressure_coeffs is None) != (self.pressure_gain_n_per_kpa is None):
            raise ContractError("pressure_coeffs and pressure_gain_n_per_kpa: both or neither")
        if self.pressure_coeffs is not None and not self.pressure_coeffs:
            raise ContractError("pressure_coeffs: at least one coefficient")
        if fam in (ModelFamily.PAPER, ModelFamily.BRANCHES) and self.fsr_exponent not in (None, 1.0):
            raise ContractError(f"fsr_exponent: family {fam} works on force (1.0), got {self.fsr_exponent}")


@message
class SimTruth(Message):
    """sim/truth: what the simulated hand really does (sim-board only)."""

    t_ns: Annotated[TimeNs, "wall clock when published"]
    sim_time_s: Annotated[float, Range(0.0, 1e9), Unit("s"), "simulated time"]
    duty_pct: Annotated[Duty3Pct, "valve duty the sim applies per finger (after its own watchdog)"]
    pressure_kpa: Annotated[Pressure3Kpa, "true chamber pressure"]
    bend_deg: Annotated[list[float], Range(-360.0, 360.0), Length(N_FINGERS), Unit("degree"), "true bend"]
    force_contact_n: Annotated[list[float], Range(0.0, 1000.0), Length(N_FINGERS), Unit("N"),
                               "true contact force on the object"]
    object: Annotated[ObjectKind, "object in the hand"]
    object_reading_n: Annotated[ForcePosN, "what the scale reads (0 for other objects)"]
    deformed: Annotated[bool, "permanently deformed (cups)"]
    broken: Annotated[bool, "broken (eggshell)"]
    dropped: Annotated[bool, "fell out of the grasp"]
    lifted: Annotated[bool, "arm is up"]
    shaking: Annotated[bool, "arm is shaking"]
    max_squeeze_n: Annotated[ForcePosN, "largest squeeze force so far in this scene"] = 0.0
    slip_mm: Annotated[float, Range(0.0, 1e6), Unit("mm"), "slip of the object in the grasp"] = 0.0
    scene_id: Annotated[Count, "`scene_id` of the last SimScene applied"] = 0
    valve_pin: Annotated[list[int] | None, Range(0, 1), Length(N_FINGERS),
                         "`--board firmware`: each valve pin's level on the simulated MCU now (1 = open); nil with "
                         "the Python board"] = None


@message
class SimScene(Message):
    """sim/scene: place an object (or none) for the next trial.

    `distance_mm` is the gap between each finger's flat surface and the object;
    nil keeps the scene file's default. `trial_seed` draws this object's random
    properties (a cup's yield force) reproducibly.
    """

    object: Annotated[ObjectKind, "object to place (`none`: free space)"]
    distance_mm: Annotated[list[float] | None, Range(0.0, 500.0), Length(N_FINGERS), Unit("mm"),
                           "gap between each finger and the object; nil = scene file default"] = None
    trial_seed: Annotated[Count | None, "draws the object's random properties reproducibly; nil = from the "
                                        "sim seed"] = None
    scene_id: Annotated[Count, "echoed in sim/truth so a client knows the scene took effect"] = 0


@message
class SimAction(Message):
    """sim/action: move the simulated arm (lift 30 cm and shake, lower, drop the object), or break a sensor."""

    action: Annotated[SimActionKind, "move the simulated arm, or `sensor-fault`"]
    height_m: Annotated[float, Range(0.0, 2.0), Unit("m"), "lift height"] = 0.3
    shake_s: Annotated[float, Range(0.0, 60.0), Unit("s"), "how long to shake"] = 2.0
    seed: Annotated[Count, "shake pattern seed"] = 0
    # sensor-fault (issue 15): what the board reads from a broken sensor (services/sim_board/wiring.py)
    finger: Annotated[int, Range(0, N_FINGERS), "sensor-fault: the finger (1..3); 0 with other actions"] = 0
    sensor: Annotated[SensorKind | None, "sensor-fault: which sensor; absent with `clear`: all of the finger's"] = None
    fault: Annotated[SensorFaultKind | None, "sensor-fault: `open`, `short`, `stuck`, or `clear` (latched "
                                             "faults stay latched: `reset` the finger too)"] = None

    def _post_validate(self) -> None:
        if self.action != "sensor-fault":
            return
        if not 1 <= self.finger <= N_FINGERS:
            raise ContractError(f"sensor-fault needs finger 1..{N_FINGERS}, not {self.finger}")
        if self.fault is None:
            raise ContractError("sensor-fault needs fault (open, short, stuck or clear)")
        if self.sensor is None and self.fault != "clear":
            raise ContractError(f"sensor-fault {self.fault} needs sensor (fsr, flex or pressure)")


@message
class ServiceStatus(Message):
    """status/<service>: 1 Hz health of any service (counters are free-form)."""

    t_ns: Annotated[TimeNs, "when published"]
    service: Annotated[str, "service name (as in `alive/<service>`)"]
    state: Annotated[str, "free text, e.g. `running`, `up`, `down`, `stopped`"]
    counters: Annotated[Scalars, MaxLen(64), "free-form counters (`bad_msgs` always present)"] = field(
        default_factory=dict)
    info: Annotated[Scalars, MaxLen(64), "free-form scalars (board-io: port, latency p50/p99 in µs, measured "
                                         "sensor rate)"] = field(default_factory=dict)


@message
class CmdVerdict(Message):
    """The reply to a query on finger/<i>/cmd (payload: a FingerCmd): this command's own verdict.

    A query, not a put, so two clients commanding at once each get the answer to
    their own command (like a ROS 2 service); a rejected command was not applied.
    """

    finger: Annotated[Finger, "the finger that decided"]
    accepted: Annotated[bool, "true: applied; false: not applied (see `reason`)"]
    reason: Annotated[Text, "why it was rejected (limits, stale state, latched fault, a bad payload); empty when "
                            "accepted"] = ""
    mode: Annotated[Mode, "the controller's mode right after the command"] = Mode.IDLE
    t_ns: Annotated[TimeNs, "when the controller decided (wall clock)"] = 0


ALL_MESSAGES: tuple[type[Message], ...] = (
    SensorFrame,
    BoardStatus,
    FingerState,
    FingerCmd,
    FingerDuty,
    FingerControl,
    CalibrationModel,
    SimTruth,
    SimScene,
    SimAction,
    ServiceStatus,
    CmdVerdict,
)
