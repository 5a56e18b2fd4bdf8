"""The recorder's tunables and one output (a RecordingStream with its flush period)."""

from __future__ import annotations

import logging
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr

from .streams import TIME

log = logging.getLogger("recorder")

APP_ID = "softhand"
DEFAULT_FLUSH_S = 0.1  # live viewers (--spawn, --connect) get new rows every 100 ms
# the .rrd file gets them in big chunks: ~10x smaller files than 100 ms chunks (decision 0005), and Rerun's
# in-memory footer manifest (one row per chunk, kept until the file closes) stays small (decision 0010)
DEFAULT_FILE_FLUSH_S = 60.0
MAX_TICK_S = 1.0  # rows leave the Python buffers (as Arrow batches) at least this often
POLL_S = 0.02  # the worker drains the queue this often between ticks
DEFAULT_MAX_ROWS = 4096  # rows in the Python buffers (all streams) that force an early tick
OUTPUT_MAX_ROWS = 65536  # rows waiting in an output that force an early send (60 Hz: ~42k rows per 60 s)
DEFAULT_MAX_QUEUE = 200_000  # samples waiting for the worker before the callback drops
MAX_ERROR_ENTRIES_PER_FLUSH = 50


def rerun_executable() -> str | None:
    """The `rerun` CLI/viewer of this environment (next to python), else on PATH."""
    cand = Path(sys.executable).parent / "rerun"
    if cand.exists():
        return str(cand)
    return shutil.which("rerun")



class Output:
    """One RecordingStream and how often it gets rows. Batches wait here between its flushes."""

    def __init__(self, name: str, rec: rr.RecordingStream, flush_s: float):
        self.name, self.rec, self.flush_s = name, rec, flush_s
        self.batches: dict[str, list[pa.RecordBatch]] = {}
        self.texts: dict[str, tuple[list, list, list]] = {}
        self.rows = 0
        self.next_due = time.monotonic() + flush_s

    def add(self, stream: str, batch: pa.RecordBatch) -> None:
        self.batches.setdefault(stream, []).append(batch)
        self.rows += batch.num_rows

    def add_text(self, entity: str, ts: list, texts: list, levels: list) -> None:
        t, x, lv = self.texts.setdefault(entity, ([], [], []))
        t.extend(ts)
        x.extend(texts)
        lv.extend(levels)

    def send(self) -> int:
        """Everything pending to Rerun; returns the number of send errors."""
        errors = 0
        for name, bs in self.batches.items():
            if not bs:
                continue
            try:
                self.rec.send_record_batch(bs[0] if len(bs) == 1 else pa.concat_batches(bs))
            except Exception as e:
                errors += 1
                log.error("%s: sending %s failed: %s", self.name, name, e)
        self.batches.clear()
        for ent, (ts, texts, levels) in self.texts.items():
            if not ts:
                continue
            try:
                self.rec.send_columns(ent, indexes=[rr.TimeColumn(TIME, timestamp=np.array(ts, dtype="datetime64[ns]"))],
                                      columns=rr.TextLog.columns(text=texts, level=levels))
            except Exception as e:
                errors += 1
                log.error("%s: sending text %s failed: %s", self.name, ent, e)
        self.texts.clear()
        self.rows = 0
        self.next_due = time.monotonic() + self.flush_s
        return errors
