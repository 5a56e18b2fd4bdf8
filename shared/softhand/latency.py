"""Raw per-message timestamps for the latency benchmarks (off unless SOFTHAND_LATENCY_LOG is set)."""

from __future__ import annotations

import logging
import os
import threading

log = logging.getLogger("softhand")


class LatencyLog:
    """Raw per-message timestamps for the benchmarks (tools/bench_latency.py), off by default.

    Enabled by the environment: `SOFTHAND_LATENCY_LOG=PATH` makes each service that
    supports it append fixed-size rows of little-endian int64 to `PATH` + `suffix`
    (board-io: `PATH` itself for its duty writes, `PATH.sensors` for its sensor
    publishes; force-estimator: `PATH.estimator`). Rows are kept in memory and
    written when 1 MB has gathered and on `close()` (the services call it on exit),
    so the hot path costs one `struct.pack_into`-sized append.
    """

    ENV = "SOFTHAND_LATENCY_LOG"

    def __init__(self, path: str, fields: tuple[str, ...]):
        import struct

        self.path = path
        self.fields = fields
        self._st = struct.Struct("<" + "q" * len(fields))
        self._buf = bytearray()
        self._lock = threading.Lock()
        self.rows = 0
        with open(path, "wb") as f:  # a fresh file per process start
            f.write(("#softhand-latency-log v1 " + ",".join(fields) + "\n").encode())

    @classmethod
    def from_env(cls, suffix: str, fields: tuple[str, ...]) -> LatencyLog | None:
        base = os.environ.get(cls.ENV)
        if not base:
            return None
        try:
            return cls(base + suffix, fields)
        except OSError as e:
            log.warning("latency log %s%s: %s (disabled)", base, suffix, e)
            return None

    def add(self, *row: int) -> None:
        with self._lock:
            self._buf += self._st.pack(*row)
            self.rows += 1
            if len(self._buf) >= 1 << 20:
                self._flush_locked()

    def _flush_locked(self) -> None:
        if self._buf:
            with open(self.path, "ab") as f:
                f.write(self._buf)
            self._buf.clear()

    def close(self) -> None:
        with self._lock:
            try:
                self._flush_locked()
            except OSError as e:
                log.warning("latency log %s: %s", self.path, e)


def read_latency_log(path: str):
    """(fields, rows as a list of tuples) of a file written by LatencyLog."""
    import struct

    with open(path, "rb") as f:
        data = f.read()
    head, _, body = data.partition(b"\n")
    fields = tuple(head.decode().split(" ", 2)[2].split(","))
    st = struct.Struct("<" + "q" * len(fields))
    n = len(body) // st.size
    return fields, [st.unpack_from(body, i * st.size) for i in range(n)]
