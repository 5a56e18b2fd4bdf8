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

__all__ = ["ControllerStandIn", "LogBuffer", "free_port", "wait_board_io_writer", "wait_until"]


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

    board-io applies a finger's duty only from the session that holds its controller's liveliness
    token, stamped with that session in the Zenoh source info (docs/decisions/0015): so this holds
    the token and stamps every put, as the real controller does. One per finger and session;
    `close()` (or a session close) gives the finger back.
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


def wait_board_io_writer(session, keys, fingers=(1, 2, 3), timeout_s: float = 10.0) -> None:
    """Until board-io reports `session` as the writer of `fingers` (status/board-io, info `writer_<i>`;
    sent at once when a writer changes, and at 1 Hz)."""
    from softhand.contract import ServiceStatus

    me = str(session.zid())
    seen: dict = {}

    def on(sample):
        try:
            seen["info"] = ServiceStatus.decode(sample.payload.to_bytes()).info
        except Exception:
            pass
    sub = session.declare_subscriber(keys.status("board-io"), on)
    try:
        try:
            wait_until(lambda: all(seen.get("info", {}).get(f"writer_{i}") == me for i in fingers), timeout_s,
                       what=f"board-io taking fingers {list(fingers)}' duties from this session")
        except AssertionError as e:
            info = seen.get("info", {})
            raise AssertionError(f"{e}: this session {me}, board-io's writers "
                                 f"{[info.get(f'writer_{i}') for i in fingers]}") from None
    finally:
        sub.undeclare()
