"""Time series of the messages a Supervisor receives while a capture is active."""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from softhand import contract as C
from softhand.topics import TOPICS

if TYPE_CHECKING:
    from .client import Supervisor


#: what a capture records, by kind: the topic, hence the message class, whether it is per finger,
#: and which of its list fields hold one value per finger
_KINDS = {"state": TOPICS.finger_state, "control": TOPICS.finger_control, "duty": TOPICS.finger_duty,
          "truth": TOPICS.sim_truth, "sensors": TOPICS.sensors}


def _per_finger_lists(topic) -> tuple[str, ...]:
    return tuple(n for n, f in topic.message.SPEC.items() if f.kind in ("ints", "floats") and f.length == C.N_FINGERS)


class Capture:
    """Time series of every state/control/duty/truth/sensors message while active.

    `arrays(kind, finger=None)` -> {field: np.ndarray} with `t_s` (message `t_ns`
    relative to the capture start; for truth the sim's own wall clock stamp) and
    `t_rx_s` (when the supervisor received it). For truth and sensors, per-finger
    list fields become 2-D (n, 3) arrays, or with `finger=i` that finger's column.
    `mark(label)` notes an event time (`marks`: list of (t_s, label)).
    """

    def __init__(self, sup: Supervisor):
        self.sup = sup
        self.t0_ns = time.time_ns()
        self.t_end_ns: int | None = None
        self._lock = threading.Lock()
        self._rows: dict[tuple[str, int], list] = {}
        self.marks: list[tuple[float, str]] = []
        self.active = False

    def __enter__(self):
        self.active = True
        self.sup._add_capture(self)
        return self

    def __exit__(self, *exc):
        self.stop()

    def stop(self):
        if self.active:
            self.active = False
            self.t_end_ns = time.time_ns()
            self.sup._remove_capture(self)

    def now_s(self) -> float:
        return (time.time_ns() - self.t0_ns) / 1e9

    def mark(self, label: str) -> float:
        t = self.now_s()
        self.marks.append((t, label))
        return t

    def _add(self, kind: str, finger: int, msg, t_rx_ns: int) -> None:
        with self._lock:
            self._rows.setdefault((kind, finger), []).append((t_rx_ns, msg))

    def count(self, kind: str, finger: int | None = None) -> int:
        with self._lock:
            return len(self._rows.get((kind, finger or 0), []))

    def messages(self, kind: str, finger: int | None = None) -> list:
        with self._lock:
            return [m for _, m in self._rows.get((kind, finger or 0), [])]

    def arrays(self, kind: str, finger: int | None = None) -> dict[str, np.ndarray]:
        if kind not in _KINDS:
            raise ValueError(f"kind {kind!r} is not one of {tuple(_KINDS)}")
        topic = _KINDS[kind]
        per_finger = topic.per_finger
        if per_finger and finger is None:
            raise ValueError(f"arrays({kind!r}) needs finger=1..3")
        with self._lock:
            rows = list(self._rows.get((kind, finger if per_finger else 0), []))
        names = list(topic.message.SPEC)
        out: dict[str, np.ndarray] = {}
        if not rows:
            out["t_s"] = np.zeros(0)
            out["t_rx_s"] = np.zeros(0)
            for n in names:
                out[n] = np.zeros((0, C.N_FINGERS)) if n in _per_finger_lists(topic) and finger is None \
                    else np.zeros(0)
            return out
        t_rx = np.array([r[0] for r in rows], dtype=np.int64)
        msgs = [r[1] for r in rows]
        for n in names:
            vals = [getattr(m, n) for m in msgs]
            if isinstance(vals[0], list):
                a = np.array(vals, dtype=float)
                if finger is not None and a.ndim == 2 and a.shape[1] == C.N_FINGERS:
                    a = a[:, finger - 1]
                out[n] = a
            elif isinstance(vals[0], str):
                out[n] = np.array(vals, dtype=object)
            else:
                out[n] = np.array(vals)
        tn = out.get("t_ns")
        out["t_s"] = (tn.astype(np.int64) - self.t0_ns) / 1e9 if tn is not None else (t_rx - self.t0_ns) / 1e9
        out["t_rx_s"] = (t_rx - self.t0_ns) / 1e9
        return out


# ------------------------------------------------------------------ supervisor
