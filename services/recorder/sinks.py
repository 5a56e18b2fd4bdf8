"""Where the recording goes: a file, a spawned or a running viewer, Rerun's web viewer."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import time
import urllib.parse
import uuid
from pathlib import Path

import rerun as rr

from .blueprint import default_blueprint
from .output import APP_ID, DEFAULT_FILE_FLUSH_S, DEFAULT_FLUSH_S, MAX_TICK_S, Output, rerun_executable

log = logging.getLogger("recorder")


class Sinks:
    """Where the recording goes: the file output (synchronous) and live viewers (attached in the background).

    The file and the live viewers are two RecordingStreams with one recording id: the viewer
    gets rows every `flush_s`, the file in `file_flush_s` chunks (fewer, bigger chunks). Setting
    up a gRPC sink blocks about 5 s when nobody listens, so live outputs are attached from a
    thread once the recorder already records to the file.
    """

    def __init__(self, args, hand_id: str, flush_s: float = DEFAULT_FLUSH_S,
                 file_flush_s: float = DEFAULT_FILE_FLUSH_S, file_footer: bool = True):
        self.rec_id = str(uuid.uuid4())
        self.name = f"softhand {hand_id} {time.strftime('%Y-%m-%d %H:%M:%S')}"
        self.flush_s, self.file_flush_s = flush_s, file_flush_s
        self.file_footer = file_footer  # False: no chunk manifest in memory (flat RSS), file without footer
        self.path = args.record
        self.spawn = bool(args.spawn)
        self.url = args.connect
        self.serve_web = bool(args.serve_web)
        self.web_proc: subprocess.Popen | None = None
        self.web_url = ""
        if not self.path and not self.spawn and not self.url and not self.serve_web:
            self.path = str(Path("recordings") / f"{hand_id}-{time.strftime('%Y%m%d-%H%M%S')}.rrd")
            log.info("no --record/--spawn/--connect given: recording to %s", self.path)
        self.where: list[str] = []

    @property
    def live(self) -> bool:
        return self.spawn or bool(self.url) or self.serve_web

    def tick_s(self) -> float:
        return min(MAX_TICK_S, self.flush_s if self.live else self.file_flush_s)

    def _stream(self, sinks) -> rr.RecordingStream:
        rec = rr.RecordingStream(APP_ID, recording_id=self.rec_id)
        rec.set_sinks(*sinks, default_blueprint=default_blueprint())
        rec.send_recording_name(self.name)
        return rec

    def file_output(self) -> Output | None:
        if not self.path:
            return None
        Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self.where.append(f"file {self.path}")
        return Output("file", self._stream([rr.FileSink(str(self.path), write_footer=self.file_footer)]),
                      self.file_flush_s)

    def live_output(self) -> Output | None:
        sinks = []
        if self.spawn:
            port = int(os.environ.get("SOFTHAND_RERUN_PORT", "9876"))
            try:
                rr.RecordingStream(APP_ID).spawn(port=port, connect=False, executable_path=rerun_executable())
                sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
                self.where.append(f"spawned viewer on port {port}")
            except Exception as e:
                log.error("could not spawn a Rerun viewer (%s); use --record FILE and `softhand view FILE`", e)
        if self.url:
            sinks.append(rr.GrpcSink(self.url))
            self.where.append(f"viewer at {self.url}")
        if self.serve_web:
            url = self._start_web()
            if url:
                sinks.append(rr.GrpcSink(url))
        return Output("live", self._stream(sinks), self.flush_s) if sinks else None

    def _start_web(self) -> str | None:
        """Rerun's web viewer and its gRPC proxy as a child `rerun --serve-web`, bound to loopback.

        Not `rr.serve_web_viewer()`: that binds 0.0.0.0. A lab PC without a display opens
        http://127.0.0.1:PORT (through `ssh -L PORT:127.0.0.1:PORT` from another machine).
        """
        exe = rerun_executable()
        if exe is None:
            log.error("--serve-web needs the `rerun` executable (rerun-sdk) next to python or on PATH")
            return None
        grpc_port = int(os.environ.get("SOFTHAND_RERUN_GRPC_PORT", "9877"))
        web_port = int(os.environ.get("SOFTHAND_WEB_PORT", "9090"))
        mem = os.environ.get("SOFTHAND_WEB_MEMORY_LIMIT", "512MiB")
        self.web_proc = subprocess.Popen(
            [exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port), "--web-viewer-port", str(web_port),
             "--server-memory-limit", mem, "--hide-welcome-screen"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            if self.web_proc.poll() is not None:
                log.error("rerun --serve-web exited with code %s (ports %d/%d in use?)", self.web_proc.returncode,
                          grpc_port, web_port)
                return None
            try:
                with socket.create_connection(("127.0.0.1", grpc_port), timeout=0.2):
                    break
            except OSError:
                time.sleep(0.1)
        view = f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(url, safe='')}"
        self.where.append(f"web viewer at {view}")
        self.web_url = view
        return url

    def stop_web(self) -> None:
        p = self.web_proc
        if p is not None and p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
