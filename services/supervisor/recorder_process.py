"""The recorder as a child process of an experiment run, on the supervisor's bus."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from softhand.bus import (
    live_services,
)

from .client import Supervisor


class RecorderProcess:
    """`softhand run recorder --record FILE` on the supervisor's bus, stopped by SIGTERM."""

    def __init__(self, sup: Supervisor, path: Path):
        self.sup, self.path, self.proc = sup, Path(path), None

    @staticmethod
    def available() -> bool:
        try:
            return importlib.util.find_spec("softhand_services.recorder.main") is not None
        except ModuleNotFoundError:
            return False

    def spawn(self) -> None:
        """Start the process; it takes a second or two to come up (imports, the bus), so a caller may do
        other set-up before wait_ready()."""
        a = self.sup.args
        argv = [sys.executable, "-m", "softhand", "--log", "WARNING", "run", "recorder", "--record", str(self.path),
                "--endpoint", self.sup.endpoint, "--hand-id", self.sup.hand_id]
        if a.hand:
            argv += ["--hand", str(a.hand)]
        if a.zenoh_config:
            argv += ["--zenoh-config", a.zenoh_config]
        from softhand.cli import viewer_args

        argv += viewer_args(a)  # --viewer/--connect/--serve-web: live beside the file
        if self.sup.out:  # the run's config and metrics become recording properties when it stops
            argv += ["--properties-from", str(self.sup.out / "results.json")]
        log = (self.sup.out / "recorder.log") if self.sup.out else Path(os.devnull)
        self._log = open(log, "a")
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True)

    def wait_ready(self, timeout_s: float = 15.0) -> bool:
        """Until its token is up, so that the run is recorded from the start (False: it exited or never came up)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                return False
            if "recorder" in live_services(self.sup.session, self.sup.keys, 0.3):
                return True
            time.sleep(0.1)
        return False

    def stop(self, timeout_s: float = 20.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            try:
                os.kill(self.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        try:
            self._log.close()
        except Exception:
            pass
        return self.proc.returncode


# ------------------------------------------------------------------ running
