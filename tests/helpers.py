"""Test helpers, importable from any test folder as `from helpers import ...`.

(Not in conftest.py: several folders have their own conftest, and `import conftest`
would pick whichever came first.)
"""

from __future__ import annotations

import io
import socket
import sys
import threading
import time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
