"""recorder: every stream of one hand into Rerun (an .rrd file, a spawned or a running viewer).

Only this process logs to Rerun. Zenoh's callback does the least it can: copy
the payload and append `(key, bytes, recv_ns)` to a bounded deque (counting
`received`, and `dropped` when the deque is full). A worker thread decodes
(contract classes: full validation), appends rows to per-stream column buffers
(streams.py) and, every tick (100 ms with a live viewer, 1 s for a file only, or
early when `max_rows` rows are pending), turns each stream into one Arrow batch.
A live viewer gets the batches every 100 ms; the file gets them concatenated into
60 s chunks (fewer chunks: about 4 MB per minute at 60 Hz instead of about 55 with
100 ms chunks). Few chunks also keep memory flat: Rerun's FileSink holds one row of
footer manifest (~1.5 kB) per chunk until the file is closed, so 5 s chunks grew the
recorder by ~1 MB per recorded minute, 60 s chunks by < 0.1 MB (decision 0010).
One `send_record_batch` per stream and send. Events (mode changes,
contacts, controller events and faults, rejected commands, link changes, sim
outcomes, services up/down) go to `rr.TextLog` entities; bad payloads become an
ERROR entry under `bus/errors` and are counted, never fatal.

SIGTERM/SIGINT: stop subscribing, drain the deque, flush, `disconnect()` the
recording so the file gets its footer (`rerun rrd verify` passes).
"""

from __future__ import annotations

import logging
import os
import threading

from softhand.bus import Node

from .blueprint import default_blueprint
from .output import (
    APP_ID,
    DEFAULT_FILE_FLUSH_S,
    DEFAULT_FLUSH_S,
    DEFAULT_MAX_QUEUE,
    DEFAULT_MAX_ROWS,
    MAX_ERROR_ENTRIES_PER_FLUSH,
    MAX_TICK_S,
    OUTPUT_MAX_ROWS,
    POLL_S,
    Output,
    rerun_executable,
)
from .recorder import Recorder
from .sinks import Sinks

__all__ = ["APP_ID", "DEFAULT_FILE_FLUSH_S", "DEFAULT_FLUSH_S", "DEFAULT_MAX_QUEUE", "DEFAULT_MAX_ROWS",
           "MAX_ERROR_ENTRIES_PER_FLUSH", "MAX_TICK_S", "OUTPUT_MAX_ROWS", "POLL_S", "Output", "Recorder", "Sinks",
           "default_blueprint", "main", "rerun_executable"]


log = logging.getLogger("recorder")


def main(args) -> int:
    from softhand.cli import hand_config

    cfg = hand_config(args)
    flush_s = float(os.environ.get("SOFTHAND_RECORDER_FLUSH_MS", DEFAULT_FLUSH_S * 1000)) / 1000.0
    file_flush_s = float(os.environ.get("SOFTHAND_RECORDER_FILE_FLUSH_MS", DEFAULT_FILE_FLUSH_S * 1000)) / 1000.0
    # "0": no RRD footer, so Rerun keeps no per-chunk manifest in memory (for days-long recordings); the file
    # is valid but `rerun rrd verify` needs `--check-footers false`, and `rerun rrd optimize` adds the footer
    file_footer = os.environ.get("SOFTHAND_RECORDER_FILE_FOOTER", "1").strip().lower() not in ("0", "false", "no")
    node = Node("recorder", cfg.hand.id, args.endpoint, args.zenoh_config)
    attacher = None
    sinks = None
    try:
        sinks = Sinks(args, cfg.hand.id, flush_s, file_flush_s, file_footer)
        f = sinks.file_output()
        recorder = Recorder(node, [f] if f else [], tick_s=sinks.tick_s())
        recorder.properties_from = args.properties_from
        recorder.start()
        if sinks.live:
            def attach():
                out = sinks.live_output()
                if out is not None:
                    recorder.attach(out)
                    log.info("streaming to %s", sinks.where[-1])
                    node.info["sinks"] = "; ".join(sinks.where)
                elif f is None:
                    log.error("no viewer and no file: nothing is being recorded")
                    node.stop.set()
            attacher = threading.Thread(target=attach, name="recorder-live", daemon=True)
            attacher.start()
        node.info.update({"sinks": "; ".join(sinks.where), "flush_ms": int(recorder.flush_s * 1000),
                          "file_flush_ms": int(file_flush_s * 1000), "file_footer": file_footer})
        node.state = "running"
        log.info("recording softhand/%s/** to %s", cfg.hand.id,
                 ", ".join(sinks.where) or "a live viewer (connecting)")
        try:
            while True:
                with node._lock:
                    node.counters.update(recorder.counters())
                node.publish_status(force=False)
                if node.stop.wait(0.2):
                    break
        finally:
            node.state = "stopping"
            recorder.stop()
            c = recorder.counters()
            with node._lock:
                node.counters.update(c)
            log.info("stopped: received %d, logged %d, dropped %d, bad %d, unknown %d",
                     c["received"], c["logged"], c["dropped"], c["bad_msgs"], c["unknown"])
    finally:
        node.close()
        if sinks is not None:
            sinks.stop_web()
    if attacher is not None and (attacher.is_alive() or recorder.live_close_pending):
        # a viewer that is gone keeps Rerun's gRPC client retrying for ~5 s at exit; the file is
        # already complete (footer written) and the session closed, so do not wait for it
        log.warning("live viewer did not close in time; exiting without waiting for it")
        logging.shutdown()
        os._exit(0)
    return 0
