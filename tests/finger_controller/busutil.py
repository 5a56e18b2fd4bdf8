"""Test-side bus helpers for the finger-controller tests: publish state/cmd, collect duty/control."""

from __future__ import annotations

import threading
import time

from softhand.contract import FingerCmd, FingerControl, FingerDuty, FingerState, Keys, ServiceStatus


class FingerBus:
    def __init__(self, session, hand_id: str, finger: int):
        self.s, self.k, self.finger = session, Keys(hand_id), finger
        self.lock = threading.Lock()
        self.duty: list[tuple[float, FingerDuty]] = []  # (monotonic receive time, msg)
        self.control: list[tuple[float, FingerControl]] = []
        self.status: list[ServiceStatus] = []
        self.seq = 0
        self.pub_state = session.declare_publisher(self.k.state(finger))
        self.pub_cmd = session.declare_publisher(self.k.cmd(finger))
        self._subs = [
            session.declare_subscriber(self.k.duty(finger), self._on_duty),
            session.declare_subscriber(self.k.control(finger), self._on_control),
            session.declare_subscriber(self.k.status(f"finger-controller-{finger}"), self._on_status),
        ]
        self.on_duty = None

    def _on_duty(self, sample):
        m = FingerDuty.decode(sample.payload.to_bytes())
        with self.lock:
            self.duty.append((time.monotonic(), m))
        if self.on_duty:
            self.on_duty(m)

    def _on_control(self, sample):
        m = FingerControl.decode(sample.payload.to_bytes())
        with self.lock:
            self.control.append((time.monotonic(), m))

    def _on_status(self, sample):
        with self.lock:
            self.status.append(ServiceStatus.decode(sample.payload.to_bytes()))

    def state(self, force: float = 0.0, contact: bool | None = None, bend: float = 10.0) -> float:
        self.seq += 1
        c = force >= 0.15 if contact is None else contact
        self.pub_state.put(FingerState(self.finger, self.seq, time.time_ns(), bend, force, 0.0, force, force, c).encode())
        return time.monotonic()

    def cmd(self, mode: str, **kw) -> None:
        self.pub_cmd.put(FingerCmd(mode, source="test", **kw).encode())

    def raw_cmd(self, payload: bytes) -> None:
        self.pub_cmd.put(payload)

    def last_duty(self) -> FingerDuty | None:
        with self.lock:
            return self.duty[-1][1] if self.duty else None

    def controls(self) -> list[FingerControl]:
        with self.lock:
            return [m for _, m in self.control]

    def events(self) -> list[str]:
        return [m.event for m in self.controls() if m.event]

    def feed(self, force_fn, hz: float, stop: threading.Event) -> threading.Thread:
        """Publish states at `hz` in a thread, force from force_fn() each frame."""
        def run():
            period, nxt = 1.0 / hz, time.monotonic()
            while not stop.is_set():
                self.state(force_fn())
                nxt += period
                time.sleep(max(0.0, nxt - time.monotonic()))
        t = threading.Thread(target=run, daemon=True)
        t.start()
        return t

    def close(self):
        for s in self._subs:
            s.undeclare()
