"""The contract's choice sets (StrEnums: modes, link states, objects, sim actions, sensors and their faults,
laws, model families), re-exported by softhand.contract, where the messages that carry them are declared."""

from __future__ import annotations

from enum import StrEnum


class Mode(StrEnum):
    """What a finger does: `idle` vents, `duty` open loop, `approach` then force, `force` PI, `reset`."""

    IDLE = "idle"
    DUTY = "duty"
    APPROACH = "approach"
    FORCE = "force"
    RESET = "reset"


class LinkState(StrEnum):
    UP = "up"
    DOWN = "down"
    CONNECTING = "connecting"


class ObjectKind(StrEnum):
    NONE = "none"
    SCALE = "scale"
    SPRAY_CAN = "spray-can"
    WOOLLY_HAT = "woolly-hat"
    PLASTIC_CUP = "plastic-cup"
    PAPER_CUP = "paper-cup"
    EGGSHELL = "eggshell"


class SimActionKind(StrEnum):
    LIFT_SHAKE = "lift-shake"
    LOWER = "lower"
    RELEASE_OBJECT = "release-object"
    SENSOR_FAULT = "sensor-fault"  # break a sensor's wiring (tests of the plausibility checks, issue 15)


class SensorKind(StrEnum):
    """A finger's sensors (sim/action sensor-fault)."""

    FSR = "fsr"
    FLEX = "flex"
    PRESSURE = "pressure"


class SensorFaultKind(StrEnum):
    """open: wire off; short: sensor bridged; stuck: the reading frozen; clear: intact again."""

    OPEN = "open"
    SHORT = "short"
    STUCK = "stuck"
    CLEAR = "clear"


# the string tuples older code reads
MODES = tuple(m.value for m in Mode)
LINK_STATES = tuple(m.value for m in LinkState)
OBJECTS = tuple(m.value for m in ObjectKind)
SIM_ACTIONS = tuple(m.value for m in SimActionKind)
SENSORS = tuple(m.value for m in SensorKind)
SENSOR_FAULTS = tuple(m.value for m in SensorFaultKind)


class Law(StrEnum):
    """Readings of the paper's eq. 5 (docs/decisions/0017): form x duty unit of the gains.

    positional-*: duty = offset + s*(Kp e_n + Ki sum e_k T); incremental-*: duty_n = duty_(n-1)
    + s*(Kp e_n + Ki sum e_k T) * T_n/T0 (the paper's "added to the current duty", per sample).
    s is the size of one unit of the gains in duty-%: pct 1, fraction 100, counts 100/255.
    """

    POSITIONAL_PCT = "positional-pct"
    POSITIONAL_FRACTION = "positional-fraction"
    POSITIONAL_COUNTS = "positional-counts"
    INCREMENTAL_PCT = "incremental-pct"
    INCREMENTAL_FRACTION = "incremental-fraction"
    INCREMENTAL_COUNTS = "incremental-counts"


LAWS = tuple(x.value for x in Law)


class ModelFamily(StrEnum):
    """Internal-force model families (docs/decisions/0023): the paper's polynomial and its extensions.

    `paper`: F_c = F_m - P(bend). `branches`: a loading and an unloading polynomial, picked by the
    bend's direction of travel (a play of `branch_deadband_deg`). `conductance*`: the same, subtracted
    in the FSR's conductance domain F^beta (two contacts on one strip add conductances, not forces).
    """

    PAPER = "paper"
    BRANCHES = "branches"
    CONDUCTANCE = "conductance"
    CONDUCTANCE_BRANCHES = "conductance-branches"


MODEL_FAMILIES = tuple(x.value for x in ModelFamily)
