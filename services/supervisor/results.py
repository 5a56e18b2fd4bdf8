"""One run's folder (results.json, report, plots, CSV), written atomically, and its progress lines."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from softhand import paths
from softhand.bus import (
    StopFlag,
)
from softhand.config import HandConfig
from softhand.experiment_config import ExperimentConfig

from .errors import Interrupted


def _jsonable(v):
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return _jsonable(dataclasses.asdict(v))
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.floating,)):
        v = float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, float):
        return v if np.isfinite(v) else None
    if v is None or isinstance(v, (str, int, bool)):
        return v
    if isinstance(v, Path):
        return str(v)
    return repr(v)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: Path, text: str) -> None:
    """Write, fsync, rename, fsync the folder: a crash or power cut leaves the old file or the new one."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


#: results.checkpoint of the experiment that runs now (set by run_experiment): every Progress.step calls it
_CHECKPOINT: list = []


# ------------------------------------------------------------------ progress


class Progress:
    """A progress bar on a tty, one plain line per step otherwise (logs, CI)."""

    def __init__(self, total: int, label: str, stream=None, stop: StopFlag | None = None):
        self.total = max(int(total), 1)
        self.label = label
        self.n = 0
        self.stream = stream or sys.stdout
        self.stop = stop
        self.t0 = time.monotonic()
        try:
            self.tty = self.stream.isatty()
        except Exception:
            self.tty = False

    def step(self, text: str = "") -> None:
        """One step done; `text` is the step's one-line result (printed as its own line)."""
        if self.stop is not None and self.stop:
            raise Interrupted()
        self.n = min(self.n + 1, self.total)
        pct = 100.0 * self.n / self.total
        el = time.monotonic() - self.t0
        eta = el / self.n * (self.total - self.n) if self.n else 0.0
        line = f"[{self.label}] {self.n}/{self.total} ({pct:3.0f}%)" + (f" {text}" if text else "")
        if self.tty:
            width = 30
            fill = int(round(width * self.n / self.total))
            bar = f"\r\x1b[2K{line}\n[{'#' * fill}{'.' * (width - fill)}] {self.label} {self.n}/{self.total}" \
                  f" {el:5.1f} s, eta {eta:5.1f} s"
            self.stream.write(bar if self.n < self.total else f"\r\x1b[2K{line}\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        for cp in list(_CHECKPOINT):  # results.json after every trial: a crash keeps what was measured
            cp(self.label, self.n, self.total, text)

    def note(self, text: str) -> None:
        """A line that is not a step (e.g. a warning), without breaking the bar."""
        self.stream.write(("\r\x1b[2K" if self.tty else "") + f"[{self.label}] {text}\n")
        self.stream.flush()


def say(text: str) -> None:
    print(text, flush=True)


# ------------------------------------------------------------------ results


class Results:
    """One experiment's folder: results.json, report.md, PNG plots, CSV data, recording.rrd."""

    def __init__(self, out_dir, name: str, args: ExperimentConfig | None = None, cfg: HandConfig | None = None):
        self.name = name
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        self.out = Path(out_dir) if out_dir else paths.results_dir() / f"{name}-{stamp}"
        self.out.mkdir(parents=True, exist_ok=True)
        self.out = self.out.resolve()
        self.args = args  # the experiment's typed config: results.json `args`
        self.cfg = cfg
        self.metrics: dict = {}
        self.started = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
        self._t0 = time.monotonic()
        self.finished: str | None = None
        self.complete = False
        self.error: str | None = None
        self.rc = 0
        self.files: list[str] = []
        self.hand_ran: dict | None = None  # rates, gains and board as the running services report them
        self.steps: list[dict] = []  # every Progress step (trial) so far, checkpointed to results.json

    @property
    def recording_path(self) -> Path:
        return self.out / "recording.rrd"

    @property
    def seed(self):
        return None if self.args is None else self.args.seed

    def write(self, complete: bool = True) -> Path:
        self.complete = complete
        self.finished = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
        doc = {
            "experiment": self.name,
            "complete": bool(complete),
            "seed": self.seed,
            "args": _jsonable(self.args) if self.args is not None else {},
            "config": _jsonable(self.cfg) if self.cfg is not None else None,
            "hand_ran": _jsonable(self.hand_ran),
            "metrics": _jsonable(self.metrics),
            "started": self.started,
            "finished": self.finished,
            "wall_time_s": round(time.monotonic() - self._t0, 3),
        }
        if self.steps:
            doc["steps"] = self.steps
        if self.error:
            doc["error"] = self.error
        p = self.out / "results.json"
        _atomic_write(p, json.dumps(doc, indent=2, allow_nan=False) + "\n")
        return p

    def checkpoint(self, label: str, n: int, total: int, text: str) -> None:
        """After each trial: results.json with complete=false and every step's one-line result so far."""
        self.steps.append({"label": label, "n": n, "total": total, "text": text,
                           "t_s": round(time.monotonic() - self._t0, 3)})
        try:
            self.write(complete=False)
        except (OSError, ValueError) as e:  # a full disk must not stop the experiment (the hand is live)
            say(f"[{self.name}] warning: checkpoint of results.json failed: {e}")

    def report(self, md_text: str) -> Path:
        p = self.out / "report.md"
        _atomic_write(p, md_text if md_text.endswith("\n") else md_text + "\n")
        return p

    def plot(self, fig, name: str) -> Path:
        import matplotlib.pyplot as plt

        p = self.out / (name if name.endswith(".png") else f"{name}.png")
        tmp = p.with_name(f".{p.stem}.tmp{os.getpid()}.png")
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
        plt.close(fig)
        os.replace(tmp, p)  # atomic: a reader never sees half a PNG
        self.files.append(p.name)
        return p

    def csv(self, name: str, header, rows) -> Path:
        p = self.out / (name if name.endswith(".csv") else f"{name}.csv")
        lines = [",".join(str(h) for h in header)]
        for r in rows:
            lines.append(",".join(_csv_cell(x) for x in r))
        _atomic_write(p, "\n".join(lines) + "\n")
        self.files.append(p.name)
        return p


def _csv_cell(x) -> str:
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    return str(x)
