"""Plausibility faults (shared/softhand/plausibility.py) and their latch in the controller's logic."""

from __future__ import annotations

import random

from softhand.contract import FingerCmd, FingerState
from softhand.plausibility import Plausibility, PressureWatch
from test_control import T, logic

RNG = random.Random(15)


def st(seq, bend=30.0, fsr=0.5, contact_n=0.0, noise=True, fsr_noise=None):
    """A state; `noise` on both readings (live sensors), `fsr_noise` overrides it for the FSR."""
    b = bend + (RNG.gauss(0.0, 0.05) if noise else 0.0)
    f = fsr + (abs(RNG.gauss(0.0, 0.005)) if (noise if fsr_noise is None else fsr_noise) and fsr > 0 else 0.0)
    return FingerState(finger=1, seq=seq, t_ns=int(seq * T * 1e9), bend_deg=b, force_measured_n=f,
                       force_internal_n=0.0, force_contact_n=contact_n, force_contact_raw_n=contact_n, contact=False)


def _run(p, n, mode="force", sat=False, duty=30.0, **kw):
    for k in range(n):
        why = p.step(k * T, st(k, **kw), mode, sat, duty if not callable(duty) else duty(k))
        if why:
            return k * T, why
    return None, ""


def test_plausible_readings_raise_nothing():
    p = Plausibility()
    assert _run(p, 600, duty=lambda k: 20 + k % 40) == (None, "")  # 10 s, moving duty, live noise


def test_fsr_open_while_bent():
    t, why = _run(Plausibility(), 120, bend=90.0, fsr=0.0)
    assert why.startswith("fsr-open") and 0.25 <= t <= 0.3
    assert _run(Plausibility(), 120, bend=20.0, fsr=0.0) == (None, "")  # barely bent: 0 N is plausible


def test_flex_out_of_range():
    t, why = _run(Plausibility(), 60, bend=400.0)
    assert why.startswith("sensor-range") and t <= 0.3
    t, why = _run(Plausibility(), 60, bend=-120.0)
    assert why.startswith("sensor-range")


def test_frozen_sensor_while_the_duty_moves():
    t, why = _run(Plausibility(frozen_s=1.0), 200, noise=False, duty=lambda k: 10 + k * 0.2)
    assert why.startswith("sensor-frozen") and 1.0 <= t <= 1.1
    # frozen readings with a steady duty are a steady hold, not a fault
    assert _run(Plausibility(frozen_s=1.0), 200, noise=False, duty=30.0) == (None, "")


def test_one_frozen_reading_beside_a_live_one_is_a_fault():
    ramp = dict(duty=lambda k: 10 + k * 0.2)
    t, why = _run(Plausibility(frozen_s=1.0), 200, noise=False, fsr_noise=True, **ramp)  # flex stuck
    assert why.startswith("sensor-frozen: bend") and 1.0 <= t <= 1.1
    t, why = _run(Plausibility(frozen_s=1.0), 200, noise=True, fsr_noise=False, **ramp)  # FSR stuck at 0.5 N
    assert why.startswith("sensor-frozen: FSR") and 1.0 <= t <= 1.1
    # an FSR off contact reads its open-circuit 0 N, still by nature: no fault while the bend lives
    assert _run(Plausibility(frozen_s=1.0), 200, noise=True, fsr=0.0, **ramp) == (None, "")
    assert _run(Plausibility(frozen_s=0.0), 200, noise=False, **ramp) == (None, "")  # off


def test_pressure_open_and_frozen():
    def run(w, n, adc, duty=30.0):
        for k in range(n):
            why = w.step(k * T, adc(k) if callable(adc) else adc, duty(k) if callable(duty) else duty)
            if why:
                return k * T, why
        return None, ""
    live = lambda k: 300 + RNG.randint(-2, 2)  # noqa: E731
    assert run(PressureWatch(frozen_s=1.0), 300, live, duty=lambda k: 20 + k % 40) == (None, "")
    assert run(PressureWatch(), 300, 41) == (None, "")  # 0 kPa gauge: the sensor's offset, not open
    t, why = run(PressureWatch(), 60, 0)
    assert why.startswith("pressure-open") and 0.25 <= t <= 0.3
    t, why = run(PressureWatch(frozen_s=1.0), 200, 300, duty=lambda k: 10 + k * 0.2)
    assert why.startswith("pressure-frozen") and 1.0 <= t <= 1.1
    assert run(PressureWatch(frozen_s=1.0), 200, 300, duty=30.0) == (None, "")  # a steady hold
    assert run(PressureWatch(frozen_s=0.0), 200, 300, duty=lambda k: 10 + k * 0.2) == (None, "")  # off


def test_saturated_force_mode():
    t, why = _run(Plausibility(saturated_max_s=2.0), 200, sat=True)
    assert why.startswith("saturated") and 2.0 < t <= 2.05
    assert _run(Plausibility(saturated_max_s=2.0), 200, sat=True, mode="approach") == (None, "")


def test_the_controller_vents_and_latches_until_reset():
    lg = logic()
    t = 0.0
    lg.step(t, st(0, bend=0.0, fsr=0.0))
    assert lg.command(FingerCmd("duty", duty_pct=40.0), t).accepted
    out = None
    for k in range(1, 60):  # the FSR reads nothing although the finger is bent 90 deg: disconnected
        t = k * T
        out = lg.step(t, st(k, bend=90.0, fsr=0.0))
        if out.mode == "idle":
            break
    assert out.mode == "idle" and out.duty_pct == 0.0 and out.fault.startswith("fsr-open")
    assert t - T <= 0.25 + 2 * T  # vented within 250 ms of the first implausible frame
    assert not lg.command(FingerCmd("duty", duty_pct=40.0), t).accepted  # latched
    assert lg.step(t + T, st(k + 1, bend=0.0, fsr=0.0)).fault.startswith("fsr-open")
    assert lg.command(FingerCmd("reset"), t + T).accepted
    assert lg.step(t + 2 * T, st(k + 2, bend=0.0, fsr=0.0)).fault == ""
    assert lg.command(FingerCmd("duty", duty_pct=40.0), t + 2 * T).accepted
