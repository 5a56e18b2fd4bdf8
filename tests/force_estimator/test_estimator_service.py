"""force-estimator as a real process: SensorFrames in, FingerStates out, models hot-swapped."""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np
import pytest

from softhand.config import load_hand
from softhand.contract import CalibrationModel, FingerState, Keys, SensorFrame, ServiceStatus
from softhand.fitting import fit_internal_force, predict, save_model
from softhand.sensors import flex_adc_to_bend, fsr_adc_to_force
from softhand.testing import wait_until

pytestmark = pytest.mark.timeout(60)


class Bus:
    """The test's side of the bus: publish frames, collect states and status."""

    def __init__(self, session, hand_id):
        self.s = session
        self.keys = Keys(hand_id)
        self.pub = self.s.declare_publisher(self.keys.sensors)
        self.states: list[FingerState] = []
        self.status: list[ServiceStatus] = []
        self.lock = threading.Lock()
        self.seq = 0
        self.subs = [
            self.s.declare_subscriber(self.keys.finger_all_state, self._on_state),
            self.s.declare_subscriber(self.keys.status("force-estimator"), self._on_status),
        ]

    def _on_state(self, sample):
        st = FingerState.decode(sample.payload.to_bytes())
        with self.lock:
            self.states.append(st)

    def _on_status(self, sample):
        with self.lock:
            self.status.append(ServiceStatus.decode(sample.payload.to_bytes()))

    def send(self, flex, fsr):
        self.seq += 1
        f = SensorFrame(seq=self.seq, t_ns=time.time_ns(), board_us=self.seq * 16667, flex_adc=list(flex),
                        fsr_adc=list(fsr), pressure_adc=[100, 100, 100], pressure_kpa=[0.0] * 3)
        self.pub.put(f.encode())
        return self.seq

    def state_for(self, finger, seq):
        with self.lock:
            return next((s for s in reversed(self.states) if s.finger == finger and s.seq == seq), None)

    def roundtrip(self, flex, fsr, timeout_s=5.0):
        """Send frames until all three states of one frame came back; returns {finger: state}."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            seq = self.send(flex, fsr)
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:
                got = {i: self.state_for(i, seq) for i in (1, 2, 3)}
                if all(got.values()):
                    return got
                time.sleep(0.005)
        raise AssertionError("no finger states came back")

    def last_status(self, pred=lambda st: True, timeout_s=6.0):
        def f():
            with self.lock:
                return next((st for st in reversed(self.status) if pred(st)), None)
        return wait_until(f, timeout_s, what="a force-estimator status matching the condition")

    def query(self, finger):
        replies = list(self.s.get(self.keys.calibration(finger), timeout=2.0))
        assert len(replies) == 1
        return replies[0]


def make_model(finger, k=0.004):
    b = np.linspace(0.0, 100.0, 400)
    f = k * b + 2e-5 * b ** 2
    return fit_internal_force(b, f, 4).to_model(finger, f"test finger {finger}")


def test_estimator_end_to_end(stack_factory, session, hand_id, tmp_path):
    cal = tmp_path / "cal"
    m2 = make_model(2)
    save_model(m2, cal / "finger2.json")  # present at start
    stack_factory(services=["force-estimator"], sim=False, calibration_dir=cal)
    bus = Bus(session(), hand_id)
    cfg = load_hand()

    flex, fsr = [560, 580, 600], [400, 500, 0]
    got = bus.roundtrip(flex, fsr)
    for i in (1, 2, 3):
        s = got[i]
        bend = flex_adc_to_bend(flex[i - 1], cfg.finger(i).flex)
        force, sat = fsr_adc_to_force(fsr[i - 1], cfg.finger(i).fsr)
        assert s.bend_deg == pytest.approx(bend, abs=1e-9)
        assert s.force_measured_n == pytest.approx(force, abs=1e-9)
        assert s.saturated is sat
        assert s.t_ns > 0
    # finger 1 and 3: no model -> F_i = 0, degree -1; finger 2: model from the start
    assert got[1].model_degree == -1 and got[1].force_internal_n == 0.0
    assert got[1].force_contact_n == pytest.approx(got[1].force_measured_n) and got[1].contact
    assert got[3].force_measured_n == 0.0 and not got[3].contact
    assert got[2].model_degree == m2.degree
    assert got[2].force_internal_n == pytest.approx(predict(m2, got[2].bend_deg), abs=1e-9)
    assert got[2].force_contact_raw_n == pytest.approx(got[2].force_measured_n - got[2].force_internal_n, abs=1e-9)
    assert got[2].force_contact_n == pytest.approx(max(0.0, got[2].force_contact_raw_n), abs=1e-9)

    # queryable: model in use, or an error reply when none
    r = bus.query(2)
    assert r.ok is not None and CalibrationModel.decode(r.ok.payload.to_bytes()) == m2
    r = bus.query(1)
    assert r.ok is None and "no internal-force model" in r.err.payload.to_string()

    st = bus.last_status(lambda st: st.state == "running")
    assert st.info["finger1_model"] == "none" and st.info["finger2_model"] == f"degree {m2.degree}"
    assert st.counters["finger1_model_degree"] == -1 and st.counters["finger2_model_degree"] == m2.degree

    # a calibration finishes: finger1.json appears -> used without restart, served on calibration/1
    m1 = make_model(1, k=0.006)
    save_model(m1, cal / "finger1.json")

    def picked_up():
        g = bus.roundtrip(flex, fsr)
        return g if g[1].model_degree == m1.degree else None
    g = wait_until(picked_up, 5.0, interval_s=0.05, what="finger 1 model picked up")
    assert g[1].force_internal_n == pytest.approx(predict(m1, g[1].bend_deg), abs=1e-9)
    assert CalibrationModel.decode(bus.query(1).ok.payload.to_bytes()) == m1

    # a bad file: reported, previous model kept
    (cal / "finger1.json").write_text("{ this is not a model")
    st = bus.last_status(lambda st: st.info.get("finger1_model_error", "") != "", timeout_s=6.0)
    assert "finger1.json" in st.info["finger1_model_error"] and st.counters["model_errors"] >= 1
    assert st.info["finger1_model"] == f"degree {m1.degree}"
    assert bus.roundtrip(flex, fsr)[1].model_degree == m1.degree
    assert CalibrationModel.decode(bus.query(1).ok.payload.to_bytes()) == m1

    # a replacement model for finger 1 after the bad one, while finger 1 is bent and in contact: it
    # waits (never mid-grasp, issue 15.3) ...
    m1b = make_model(1, k=0.001)
    save_model(m1b, cal / "finger1.json")
    st = bus.last_status(lambda st: st.info.get("finger1_model_pending", ""), timeout_s=6.0)
    assert "open and idle" in st.info["finger1_model_pending"]
    assert bus.roundtrip(flex, fsr)[1].force_internal_n == pytest.approx(predict(m1, got[1].bend_deg), abs=1e-9)
    # ... and is used once the finger is open (0.4 deg) and idle (a few frames: the filter's memory)
    opened = ([512, 512, 512], [0, 0, 0])
    for _ in range(4):
        bus.roundtrip(*opened)

    def swapped():
        bus.roundtrip(*opened)
        s1 = bus.roundtrip(flex, fsr)[1]
        return s1.force_internal_n == pytest.approx(predict(m1b, s1.bend_deg), abs=1e-9)
    wait_until(swapped, 5.0, interval_s=0.05, what="second finger 1 model")


def test_garbage_on_sensors_counted_service_survives(stack_factory, session, hand_id, tmp_path):
    stack_factory(services=["force-estimator"], sim=False, calibration_dir=tmp_path / "cal")
    bus = Bus(session(), hand_id)
    bus.roundtrip([512, 512, 512], [0, 0, 0])
    good = SensorFrame(seq=1, t_ns=1, board_us=1, flex_adc=[1, 2, 3], fsr_adc=[1, 2, 3], pressure_adc=[0] * 3,
                       pressure_kpa=[0.0] * 3).to_dict()
    garbage = [
        b"\x00\xffnot msgpack",
        msgpack.packb([1, 2, 3]),
        msgpack.packb({**good, "v": 99}),
        msgpack.packb({**good, "fsr_adc": [1, 2]}),
        msgpack.packb({**good, "flex_adc": [1, 2, 5000]}),
        msgpack.packb({**good, "seq": "x"}),
        b"",
    ]
    for g in garbage:
        bus.pub.put(g)
    st = bus.last_status(lambda st: st.counters.get("bad_msgs", 0) >= len(garbage), timeout_s=6.0)
    assert st.state == "running"
    got = bus.roundtrip([512, 512, 512], [300, 300, 300])
    assert all(s.force_measured_n > 0 for s in got.values())
    assert bus.last_status(lambda st: st.counters.get("frames", 0) >= 2).counters["bad_msgs"] >= len(garbage)


def test_1khz_stream_latency_and_cost(stack_factory, session, hand_id, tmp_path, capsys):
    save_model(make_model(1), tmp_path / "cal" / "finger1.json")
    stack_factory(services=["force-estimator"], sim=False, calibration_dir=tmp_path / "cal")
    bus = Bus(session(), hand_id)
    bus.roundtrip([560, 560, 560], [300, 300, 300])
    lat: dict[int, int] = {}
    sent: dict[int, int] = {}

    def on_state(sample):
        st = FingerState.decode(sample.payload.to_bytes())
        if st.finger == 3 and st.seq in sent:
            lat[st.seq] = time.perf_counter_ns() - sent[st.seq]
    sub = bus.s.declare_subscriber(bus.keys.state(3), on_state)
    n = 2000
    t_next = time.perf_counter()
    for k in range(n):
        d = t_next - time.perf_counter()
        if d > 0:
            time.sleep(d)  # no busy wait: this machine has 2 cores for router, service and test
        t_next += 0.001
        seq = bus.seq + 1
        sent[seq] = time.perf_counter_ns()
        bus.send([500 + k % 100, 560, 600], [200 + k % 300, 300, 400])
    time.sleep(0.5)
    sub.undeclare()
    got = sorted(lat.values())
    st = bus.last_status(lambda s: s.counters.get("frames", 0) >= n)
    with capsys.disabled():
        p50, p99 = got[len(got) // 2] / 1e3, got[int(len(got) * 0.99)] / 1e3
        print(f"\n[timing] 1 kHz: {len(got)}/{n} frames answered; frame->state latency p50 {p50:.0f} us, "
              f"p99 {p99:.0f} us; service step_us_avg {st.info.get('step_us_avg')} (cpu {st.info.get('step_cpu_us_avg')}) max {st.info.get('step_us_max')}")
    # the service processed every frame (status counter); states are published with
    # drop-on-congestion, so how many reach this test's subscriber is load, not correctness
    assert st is not None and st.counters.get("frames", 0) >= n
    assert got
