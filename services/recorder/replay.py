"""`softhand replay FILE [--speed X]` and `softhand view FILE`.

replay: read the raw board/sensors frames of a recording (lossless: every
SensorFrame field, see streams.py) and publish them on `softhand/<hand>/board/sensors`
with their recorded spacing (`t_ns` differences divided by --speed), so the
force estimator, the controllers and a fresh recorder can be re-run on a real
recording. The frames are published exactly as recorded (same seq, t_ns,
board_us, values): downstream messages then carry the recorded t_ns, and a new
recording of a replay lines up with the original on the `time` timeline.
Do not run board-io on the same hand at the same time (two publishers on one key).

view: open a recording in the Rerun viewer of this environment; without a
display, say how to open it elsewhere and exit 3.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from softhand.contract import SensorFrame

from .reader import read_recording, sensor_frames  # noqa: F401 (re-exported for callers)

log = logging.getLogger("replay")


def schedule(frames: list[SensorFrame], speed: float) -> list[float]:
    """Seconds after the start at which each frame is due (recorded t_ns spacing / speed)."""
    if speed <= 0:
        raise ValueError("--speed must be > 0")
    if not frames:
        return []
    t0 = frames[0].t_ns
    out, last = [], 0.0
    for f in frames:
        due = max((f.t_ns - t0) / 1e9 / speed, last)  # never go back in time (t_ns is wall clock)
        out.append(due)
        last = due
    return out


def play(frames: list[SensorFrame], put: Callable[[bytes], None], speed: float = 1.0,
         should_stop: Callable[[], bool] = lambda: False) -> dict:
    """Publish `frames` through `put` on their schedule; returns counters (published, late_ms_max)."""
    due = schedule(frames, speed)
    start = time.monotonic()
    late_max = 0.0
    n = 0
    for f, d in zip(frames, due):
        if should_stop():
            break
        target = start + d
        while True:
            now = time.monotonic()
            wait = target - now
            if wait <= 0:
                break
            time.sleep(min(wait, 0.05) if wait > 0.002 else wait)
            if should_stop():
                break
        late_max = max(late_max, time.monotonic() - target)
        put(f.encode())
        n += 1
    return {"published": n, "frames": len(frames), "late_ms_max": round(late_max * 1000, 3),
            "duration_s": round(time.monotonic() - start, 3)}


def replay(args) -> int:
    import zenoh

    from softhand.bus import Node
    from softhand.cli import hand_config

    path = Path(args.file)
    if not path.exists():
        print(f"softhand replay: {path}: no such file", file=sys.stderr)
        return 2
    speed = float(args.speed)
    if speed <= 0:
        print("softhand replay: --speed must be > 0", file=sys.stderr)
        return 2
    try:
        frames = sensor_frames(path)
    except Exception as e:
        print(f"softhand replay: cannot read {path}: {e}", file=sys.stderr)
        return 2
    if not frames:
        print(f"softhand replay: {path} holds no board/sensors frames", file=sys.stderr)
        return 2
    cfg = hand_config(args)
    node = Node("replay", cfg.hand.id, args.endpoint, args.zenoh_config)
    from softhand.bus import live_services

    boards = [s for s in live_services(node.session, node.keys, 1.0) if s in ("board-io", "sim-board")]
    if boards and not args.force:
        # recorded frames on a live hand would keep its controllers "fresh" with old data
        print(f"softhand replay: {', '.join(boards)} running on hand {cfg.hand.id}: replay needs a hand "
              "without a board (use another --hand-id, or --force)", file=sys.stderr)
        node.close()
        return 2
    try:
        pub = node.session.declare_publisher(node.keys.sensors, priority=zenoh.Priority.REAL_TIME, express=True,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + float(os.environ.get("SOFTHAND_REPLAY_WAIT_S", "3"))
        while not pub.matching_status.matching and time.monotonic() < deadline and not node.stop:
            time.sleep(0.02)
        if not pub.matching_status.matching:
            log.warning("nobody subscribes to %s yet; replaying anyway", node.keys.sensors)
        time.sleep(0.1)  # let the routes to every matching subscriber settle
        node.state = "running"
        span = (frames[-1].t_ns - frames[0].t_ns) / 1e9
        log.info("replaying %d frames (%.1f s recorded, speed %g) from %s", len(frames), span, speed, path)
        node.publish_status(force=True)

        def put(b: bytes) -> None:
            pub.put(b)
            node.count("published")
            if node.status_due():
                node.publish_status()

        res = play(frames, put, speed, should_stop=lambda: bool(node.stop))
        node.info.update(res)
        log.info("replayed %d/%d frames in %.2f s (latest frame %.1f ms late)", res["published"], res["frames"],
                 res["duration_s"], res["late_ms_max"])
        time.sleep(0.2)  # let the last samples leave before the session closes
        node.state = "done"
        return 0 if res["published"] == res["frames"] else 130
    finally:
        node.close()


def _has_display() -> bool:
    if sys.platform == "darwin" or os.name == "nt":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def how_to_open(path: Path) -> str:
    return (f"To look at {path}:\n"
            f"  - on a machine with a display: pip install 'rerun-sdk==0.41.*' and run `rerun {path.name}`\n"
            f"  - in a browser from here: `rerun --web-viewer {path}` (then open the printed URL;"
            f" forward the port over ssh if needed)\n"
            f"  - or drag the file onto the web viewer at https://rerun.io/viewer (version 0.41)")


def view(args) -> int:
    from .main import rerun_executable

    path = Path(args.file)
    if not path.exists():
        print(f"softhand view: {path}: no such file", file=sys.stderr)
        return 2
    exe = rerun_executable()
    if not _has_display():
        print(f"softhand view: no display here (DISPLAY and WAYLAND_DISPLAY are unset), so no viewer window "
              f"can open.\n{how_to_open(path)}", file=sys.stderr)
        return 3
    if exe is None:
        print(f"softhand view: the `rerun` viewer is not installed in this environment.\n{how_to_open(path)}",
              file=sys.stderr)
        return 3
    return subprocess.call([exe, str(path)])


def frames_of(items: Iterable[SensorFrame]) -> list[dict]:
    """Frames as plain dicts (for comparisons in tests and notebooks)."""
    return [f.to_dict() for f in items]
