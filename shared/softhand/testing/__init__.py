"""Helpers shared by the tests and the tools: free ports, polling with deadlines, log capture.

Submodules: `plant` (a pure finger model for control tests and tuning), `rig` and `faults`
(the reliability harness on real processes; `harness` is both in one namespace), `garbage`
(fuzz payloads), `ptyproxy` (a pty pair that can drop, stall or hang up a serial link).
"""

from __future__ import annotations

import io
import sys
import threading
import time

from softhand.bus import free_port

__all__ = ["ControllerStandIn", "LogBuffer", "free_port", "wait_until"]


class LogBuffer(io.TextIOBase):
    """Collects the launcher's prefixed child logs (printed on failure by pytest's capture)."""

    def __init__(self):
        self.lines: list[str] = []
        self._lock = threading.Lock()

    def write(self, s: str) -> int:
        with self._lock:
            self.lines.extend(s.splitlines())
        sys.stdout.write(s)
        return len(s)

    def text(self) -> str:
        with self._lock:
            return "\n".join(self.lines)


def wait_until(pred, timeout_s: float, interval_s: float = 0.02, what: str = "condition"):
    """Poll `pred` until it returns a truthy value or the deadline passes (then fail)."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(interval_s)


class ControllerStandIn:
    """A test's stand-in for finger-controller-<i> on finger/<i>/duty.

    board-io binds a finger's writer to the session of the first duty stamped with its Zenoh source
    info after the controller's liveliness token appeared (docs/decisions/0015): so this declares
    the token and stamps every put, as the real controller does. One per finger and session.
    """

    def __init__(self, session, keys, finger: int):
        import zenoh

        self._zenoh = zenoh
        self.token = session.liveliness().declare_token(keys.alive(f"finger-controller-{finger}"))
        self.pub = session.declare_publisher(keys.duty(finger))
        self._sn = 0

    def put(self, payload: bytes) -> None:
        self._sn += 1
        self.pub.put(payload, source_info=self._zenoh.SourceInfo(self.pub.id, self._sn))

    def close(self) -> None:
        for x in (self.pub, self.token):
            try:
                x.undeclare()
            except Exception:
                pass

