"""Every injected sensor fault (sim/action sensor-fault) vents the affected finger, soon after it is
detectable, and keeps it vented until reset (issue 15, items 2 and 7).

One stack (the Python sim-board) for the nine faults in turn, on finger 3 of the paper's grasp
(spray can, 1/1/2 N); `limits.frozen_s = 1` so the stuck sensors are detectable. For each fault:
hold the grasp, inject, for the stuck ones step the target (the duty must move for a frozen
reading to be implausible), then measure on sim/truth (the valves) and on the layer that
detects it (finger/3/control `fault` for the controller's checks; board/status `sensor_fault`
for board-io's pressure checks; `board_trip` for the board's over-pressure trip):
- the fault is reported, and the valve is at 0 within 250 ms of the report;
- the valve stays at 0 for 1 s (latched), with the fault still injected and after it is cleared;
then clear it, `reset` and re-grasp for the next one. The firmware board's own over-pressure
trip on a shorted pressure sensor is in tests/firmware/test_firmware_mode.py.
"""

from __future__ import annotations

import time

import pytest

from softhand.contract import SimAction
from softhand.control import FAULT_STALE
from softhand.testing import harness as H

pytestmark = [pytest.mark.extended, pytest.mark.timeout(240)]

FINGER = 3
STAY_S = 1.0
FROZEN_S = 1.0
# (sensor, fault) -> (who reports it, the bound from injection to the report, s): the rule's own hold time
# (fsr-open and sensor-range 0.25 s, pressure-open 0.25 s, over-pressure 10 x 10 ms, frozen_s) plus slack
# for a loaded machine; an open FSR off the bend threshold is caught as the wind-up (saturated_max_s 2 s)
FAULTS = {
    ("fsr", "short"): ("controller", 1.0),  # reads the top of range: the hard force limit
    ("flex", "open"): ("controller", 1.5),  # bend far out of range
    ("flex", "short"): ("controller", 1.5),
    ("pressure", "open"): ("board-io", 1.5),
    ("pressure", "short"): ("board", 1.5),  # the rail: the board's over-pressure trip
    ("fsr", "open"): ("controller", 8.0),  # fsr-open if bent past 75 deg, else the wind-up
    ("fsr", "stuck"): ("controller", FROZEN_S + 2.0),
    ("flex", "stuck"): ("controller", FROZEN_S + 2.0),
    ("pressure", "stuck"): ("board-io", FROZEN_S + 2.0),
}


def _reported(obs: H.Observer, who: str, since_mono: float) -> tuple[int, str] | None:
    """(wall time ns, reason) of the detecting layer's first report after since_mono, else None."""
    if who == "controller":
        for c in obs.controls_since(FINGER, since_mono):
            if c.fault and not c.fault.startswith(FAULT_STALE):  # a stall of this machine is not the fault
                return c.t_ns, c.fault
        return None
    with obs.lock:
        hist = [(t, m) for t, m in obs.board_status_hist if t >= since_mono]
    for _, m in hist:
        if who == "board-io" and m.sensor_fault[FINGER - 1]:
            return m.t_ns, m.sensor_fault_reason
        if who == "board" and m.board_trip[FINGER - 1]:
            return m.t_ns, f"board trip {m.board_trip[FINGER - 1]}"
    return None


def _inject(rig: H.Rig, pub, sensor: str, fault: str) -> None:
    pub.put(SimAction("sensor-fault", finger=FINGER, sensor=sensor or None, fault=fault).encode())


def _stalled(obs: H.Observer, since_mono: float) -> bool:
    """A stale-state vent of finger 3 since then: this shared machine stalled, not the sensor."""
    return any(c.fault.startswith(FAULT_STALE) for c in obs.controls_since(FINGER, since_mono))


def _one(rig: H.Rig, pub, sensor: str, fault: str, who: str, bound_s: float) -> tuple[dict, list[str]]:
    """Inject one fault into a holding grasp and measure it; (row, errors). row["void"]: a stall spoiled it."""
    obs = rig.obs
    name = f"{sensor}:{fault}"
    errors: list[str] = []
    t_mono = time.monotonic()
    t_inj = time.time_ns()
    _inject(rig, pub, sensor, fault)
    if fault == "stuck":  # the duty must move for a frozen reading to stand out
        H.command_grasp(obs, {FINGER: H.GRASP[FINGER] + 1.0})
    rep = H.poll(lambda: _reported(obs, who, t_mono), bound_s + 1.0)
    rep_ns = rep[0] if rep else None
    vent = H.poll(lambda: next((m for m in obs.truth_since(t_inj) if m.duty_pct[FINGER - 1] == 0.0), None),
                  bound_s + 1.0)
    row = {"fault": name, "by": who, "reported_ms": None if rep_ns is None else round((rep_ns - t_inj) / 1e6),
           "vented_ms": None if vent is None else round((vent.t_ns - t_inj) / 1e6),
           "reason": rep[1][:60] if rep else None}
    if _stalled(obs, t_mono) and (rep_ns is None or vent is None or vent.t_ns < rep_ns):
        row["void"] = True  # vented by a stale-state vent before the check could see the fault
        return row, errors
    if rep_ns is None or vent is None:
        errors.append(f"{name}: reported {rep_ns is not None}, vented {vent is not None} within {bound_s + 1} s")
        return row, errors
    row["vent_after_report_ms"] = round((vent.t_ns - rep_ns) / 1e6)
    if vent.t_ns - rep_ns > H.VENT_BOUND_MS * 1e6:
        errors.append(f"{name}: vented {row['vent_after_report_ms']} ms after the report (> 250)")
    if rep_ns - t_inj > bound_s * 1e9:
        errors.append(f"{name}: reported {row['reported_ms']} ms after the injection (> {bound_s} s)")
    # latched: still vented a while later, with the fault in place and after the sensor is mended
    time.sleep(STAY_S / 2)
    _inject(rig, pub, sensor, "clear")
    time.sleep(STAY_S / 2)
    after = obs.truth_since(vent.t_ns)
    row["stayed_vented"] = bool(after) and all(m.duty_pct[FINGER - 1] == 0.0 for m in after)
    if not row["stayed_vented"]:
        errors.append(f"{name}: the valve re-opened after the vent (not latched)")
    return row, errors


def test_each_sensor_fault_vents_its_finger_and_stays_vented(rig_factory):
    rig = rig_factory(limits={"frozen_s": FROZEN_S})
    obs = rig.obs
    pub = rig.session.declare_publisher(obs.k.sim_action)
    H.establish_grasp(obs)
    rows, errors = [], []
    for (sensor, fault), (who, bound_s) in FAULTS.items():
        name = f"{sensor}:{fault}"
        for attempt in range(3):  # a stall of this shared machine (stale-state vent) voids an attempt
            if H.recommand(obs, timeout_s=30.0) is None:
                row, errs = {"fault": name, "void": True}, []
            else:
                row, errs = _one(rig, pub, sensor, fault, who, bound_s)
            _inject(rig, pub, "", "clear")
            if not row.get("void"):
                break
            print(f"{name}: attempt {attempt + 1} void (a stall or no grasp): {row}")
        rows.append(row)
        errors += errs or ([f"{name}: every attempt void"] if row.get("void") else [])
        print(row)
    print("\n".join(f"| {r['fault']} | {r.get('by')} | {r.get('reported_ms')} | {r.get('vented_ms')} | "
                    f"{r.get('vent_after_report_ms')} | {r.get('stayed_vented')} | {r.get('reason')} |" for r in rows))
    assert not errors, errors
