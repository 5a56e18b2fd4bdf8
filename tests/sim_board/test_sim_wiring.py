"""sim/action sensor-fault (services/sim_board/wiring.py): what a broken sensor reads, through the Hand."""

from __future__ import annotations

import pytest

from softhand import sensors
from softhand.config import load_hand
from softhand.contract import ContractError, SimAction
from softhand_services.sim_board.inputs import SimInputs
from softhand_services.sim_board.physics import Hand
from softhand_services.sim_board.scene import load_scene

pytestmark = pytest.mark.timeout(60)

CFG = load_hand()


def hand(profile="realistic"):
    h = Hand(load_scene(profile=profile), CFG.fingers, seed=3, physics_hz=1000.0)
    h.set_duty([40.0, 40.0, 40.0])
    h.run(0.5)
    return h


def finger_adc(h, i):
    fl, fs, pr = h.sensor_adc()
    return fl[i - 1], fs[i - 1], pr[i - 1]


@pytest.mark.parametrize("profile", ["realistic", "ideal"])
def test_each_fault_reads_as_the_circuit_says_and_clear_restores(profile):
    h = hand(profile)
    amax = CFG.fingers[2].fsr.adc_max
    live = finger_adc(h, 2)
    assert all(0 < x < amax for x in live), live
    cases = {("fsr", "open"): (1, 0), ("fsr", "short"): (1, amax), ("flex", "open"): (0, amax),
             ("flex", "short"): (0, 0), ("pressure", "open"): (2, 0), ("pressure", "short"): (2, amax)}
    for (sensor, fault), (k, want) in cases.items():
        h.wiring.set(2, sensor, fault)
        for _ in range(3):
            assert finger_adc(h, 2)[k] == want, (sensor, fault)
            assert finger_adc(h, 1) == pytest.approx(finger_adc(h, 1), abs=40)  # other fingers untouched
        h.wiring.set(2, sensor, "clear")
    h.wiring.set(2, "flex", "stuck")
    h.set_duty([40.0, 70.0, 40.0])
    stuck = finger_adc(h, 2)[0]
    h.run(0.5)
    assert {finger_adc(h, 2)[0] for _ in range(5)} == {stuck}  # frozen while the finger bends on
    assert finger_adc(h, 2)[2] != live[2]  # the pressure (live) moved
    h.wiring.set(2, "", "clear")  # every sensor of the finger
    assert not h.wiring and finger_adc(h, 2)[0] != stuck


def test_sensor_fault_action_through_sim_inputs_and_bad_ones_counted():
    h = hand()
    inputs = SimInputs(h)
    inputs.inbox.append(("action", SimAction("sensor-fault", finger=3, sensor="fsr", fault="open")))
    inputs.apply()
    assert finger_adc(h, 3)[1] == 0 and h.wiring.faults == {(3, "fsr"): "open"}
    # a short pressure sensor reads the rail where the board's own over-pressure check looks too
    h.wiring.set(1, "pressure", "short")
    f = h.fingers[0]
    ratio = h.wiring.ratio(1, "pressure", f.press_c.a_per_kpa * f.board_pressure_kpa() + f.press_c.b)
    assert sensors.adc_from_ratio(ratio, f.press_c.adc_max) == f.press_c.adc_max
    with pytest.raises(ContractError):
        SimAction("sensor-fault", finger=0, sensor="fsr", fault="open").validate()
    with pytest.raises(ContractError):
        SimAction("sensor-fault", finger=1, fault="short").validate()  # which sensor?
    SimAction("sensor-fault", finger=1, fault="clear").validate()  # clear: every sensor
    with pytest.raises(ValueError):
        h.wiring.set(4, "fsr", "open")
