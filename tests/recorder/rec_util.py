"""Helpers for the recorder tests: a bus client that publishes contract messages and watches status."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

from softhand import contract as c

RERUN = Path(sys.executable).parent / "rerun"


def rrd_verify(path) -> subprocess.CompletedProcess:
    return subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=30)


class Bus:
    """One client session on the test's bus: publishers, status watching, sample capture."""

    def __init__(self, session, hand_id: str):
        self.s = session
        self.keys = c.Keys(hand_id)
        self._pubs = {}
        self.status: dict[str, c.ServiceStatus] = {}
        self._lock = threading.Lock()
        self._subs = [self.s.declare_subscriber(self.keys.status_all, self._on_status)]

    def _on_status(self, sample):
        try:
            st = c.ServiceStatus.decode(sample.payload.to_bytes())
        except c.ContractError:
            return
        with self._lock:
            self.status[st.service] = st

    def pub(self, key: str):
        p = self._pubs.get(key)
        if p is None:
            import zenoh

            p = self._pubs[key] = self.s.declare_publisher(key, express=True,
                                                           congestion_control=zenoh.CongestionControl.BLOCK)
        return p

    def put(self, key: str, msg) -> None:
        self.pub(key).put(msg if isinstance(msg, (bytes, bytearray)) else msg.encode())

    def counters(self, service: str = "recorder") -> dict:
        with self._lock:
            st = self.status.get(service)
        return dict(st.counters) if st else {}

    def wait_running(self, service: str = "recorder", timeout_s: float = 15.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                st = self.status.get(service)
            if st is not None and st.state == "running":
                time.sleep(0.2)  # the subscriber was declared before "running": let routes settle
                return
            time.sleep(0.02)
        raise AssertionError(f"{service} not running after {timeout_s} s")

    def wait_drained(self, at_least: int, timeout_s: float = 20.0) -> dict:
        """Until the recorder has received >= at_least samples and then handled all it had received.

        Handled = logged + bad + dropped + unknown. Status messages keep arriving, so the check is
        "a later snapshot has handled everything an earlier one had received", not equality.
        """
        deadline = time.monotonic() + timeout_s
        last, target = {}, None
        while time.monotonic() < deadline:
            last = self.counters()
            if last:
                handled = last["logged"] + last["bad_msgs"] + last["dropped"] + last["unknown"]
                if target is None and last.get("received", 0) >= at_least:
                    target = last["received"]
                if target is not None and handled >= target:
                    return last
            time.sleep(0.05)
        raise AssertionError(f"recorder did not drain {at_least} samples in {timeout_s} s: {last}")

    def capture(self, key: str, decode):
        """Subscribe `key`; returns a list that fills with (monotonic_time, decoded message)."""
        out: list = []

        def cb(sample):
            out.append((time.monotonic(), decode(sample.payload.to_bytes())))

        self._subs.append(self.s.declare_subscriber(key, cb))
        return out



def frame(i: int, t0: int, dt_ns: int = 10_000_000) -> c.SensorFrame:
    """A deterministic, varied sensor frame (edge values included)."""
    return c.SensorFrame(seq=i, t_ns=t0 + i * dt_ns + (i % 3) * 137, board_us=(i * 9973) % (2**32),
                         flex_adc=[(i * 7) % 1024, 1023, (i * 13 + 5) % 1024],
                         fsr_adc=[0, (i * 31) % 1024, (i * 3) % 1024],
                         pressure_adc=[i % 1024, 512, 1023 - i % 1024],
                         pressure_kpa=[0.1 + 0.2 * i, -12.5, 1.0 / 3.0 + i])
