"""Sensor wiring faults of the simulated hand (sim/action `sensor-fault`): what a broken sensor reads.

A fault sits between the physics and the ADC, in the divider outputs V_out / V_cc that both
board layers read (`Hand.sensor_ratios`; the Python sim-board also for its 10 ms limit check,
the firmware board through simavr's ADC). Electrically (the circuits in softhand.sensors):

| sensor   | circuit                              | open (wire off)           | short (sensor bridged)     |
|----------|--------------------------------------|---------------------------|----------------------------|
| fsr      | V_out = V_cc R_m / (R_m + R_fsr)     | R_fsr = inf: 0 (reads 0 N) | R_fsr = 0: V_cc (top of range) |
| flex     | V_out = V_cc R_flex / (R_flex + R_m) | R_flex = inf: V_cc        | R_flex = 0: 0              |
| pressure | MPX5100-like output amplifier        | output off, pulled to 0   | output to the supply: V_cc |

`stuck` holds the first reading after the injection exactly (a frozen ADC or a latched
amplifier): live sensors always carry noise, so a reading that never moves is itself a sign.
A fault stays until `clear` (for that sensor, or every sensor of the finger).
"""

from __future__ import annotations

from softhand.contract import SENSOR_FAULTS, SENSORS

SENSOR_INDEX = {s: k for k, s in enumerate(SENSORS)}  # fsr, flex, pressure -> its place in a reading
_OPEN = {"fsr": 0.0, "flex": 1.0, "pressure": 0.0}
_SHORT = {"fsr": 1.0, "flex": 0.0, "pressure": 1.0}


class SensorWiring:
    """Per finger and sensor: intact, open, short or stuck. Pure; the board thread applies it."""

    def __init__(self, n_fingers: int):
        self.n = n_fingers
        self.faults: dict[tuple[int, str], str] = {}  # (finger 1-based, sensor) -> open | short | stuck
        self._stuck: dict[tuple[int, str], float] = {}
        self.injected = 0

    def __bool__(self) -> bool:
        return bool(self.faults)

    def set(self, finger: int, sensor: str, fault: str) -> None:
        """Inject `fault` (open, short, stuck) or `clear` it; sensor "" with clear: every sensor of the finger."""
        if not 1 <= finger <= self.n:
            raise ValueError(f"sensor-fault: finger {finger} outside 1..{self.n}")
        if fault not in SENSOR_FAULTS:
            raise ValueError(f"sensor-fault: fault {fault!r} is not one of {', '.join(SENSOR_FAULTS)}")
        if fault == "clear":
            for s in ((sensor,) if sensor else SENSORS):
                self.faults.pop((finger, s), None)
                self._stuck.pop((finger, s), None)
            return
        if sensor not in SENSORS:
            raise ValueError(f"sensor-fault: sensor {sensor!r} is not one of {', '.join(SENSORS)}")
        self.faults[(finger, sensor)] = fault
        self._stuck.pop((finger, sensor), None)  # stuck: at the next reading
        self.injected += 1

    def ratio(self, finger: int, sensor: str, x: float) -> float:
        """One divider output as the (possibly broken) wiring delivers it."""
        f = self.faults.get((finger, sensor))
        if f is None:
            return x
        if f == "open":
            return _OPEN[sensor]
        if f == "short":
            return _SHORT[sensor]
        return self._stuck.setdefault((finger, sensor), x)

    def apply(self, flex, fsr, press):
        """(flex, fsr, pressure) tuples of ratios per finger -> the same through the wiring."""
        if not self.faults:
            return flex, fsr, press
        return (tuple(self.ratio(i + 1, "flex", x) for i, x in enumerate(flex)),
                tuple(self.ratio(i + 1, "fsr", x) for i, x in enumerate(fsr)),
                tuple(self.ratio(i + 1, "pressure", x) for i, x in enumerate(press)))
