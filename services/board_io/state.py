"""board-io's pure policy: per-finger duty with the stale rule, and a latency histogram."""

from __future__ import annotations

import threading
from collections import deque

from softhand import protocol as p


class DutyTable:
    """Latest duty per finger and when it arrived (monotonic ns).

    `wire(now)` applies the safety rules: a finger whose duty is older than
    `stale_ns` is vented (0) and counted once per lapse (`stale_vents`). A vented
    finger is *held* (latched): it stays at 0 until its controller itself sends a
    duty of 0 (it went idle, restarted, or was reset), so a controller or board-io
    that resumes after a stall never re-inflates a finger with a stale duty. The
    same hold follows a board watchdog vent, a board limit trip and a reconnect,
    mirroring the firmware, which re-arms a finger only on a DUTY of 0. Duties
    are clamped to `max_duty_pct`.
    """

    def __init__(self, n_fingers: int, max_duty_pct: float, stale_ms: float):
        self.n = n_fingers
        self.max_duty_pct = max_duty_pct
        self.stale_ns = int(stale_ms * 1e6)
        self.duty = [0.0] * n_fingers
        self.arrived_ns: list[int | None] = [None] * n_fingers
        self.stale = [False] * n_fingers
        self.held = [True] * n_fingers  # from start: the board boots unarmed too
        self.held_reason = ["start"] * n_fingers
        self.faulted = [""] * n_fingers  # a sensor fault board-io saw: held until `reset`, not until a 0
        self.stale_vents = 0
        self.held_refused = 0  # non-zero duties answered with 0 because the finger was held
        self.clamped = 0
        self._lock = threading.Lock()

    def set(self, finger: int, duty_pct: float, now_ns: int) -> None:
        d = duty_pct
        if not d == d or d < 0.0:
            d = 0.0
        if d > self.max_duty_pct:
            d = self.max_duty_pct
            self.clamped += 1
        with self._lock:
            i = finger - 1
            if d == 0.0:
                if not self.faulted[i]:
                    self.held[i] = False
                    self.held_reason[i] = ""
            elif self.held[i]:
                self.held_refused += 1
            self.duty[i] = d
            self.arrived_ns[i] = now_ns
            self.stale[i] = False

    def hold(self, finger: int, reason: str) -> bool:
        """Vent finger (1-based) and hold it until its controller sends 0. True if newly held."""
        with self._lock:
            i = finger - 1
            new = not self.held[i]
            self.held[i] = True
            self.held_reason[i] = reason
            return new

    def fault(self, finger: int, reason: str) -> bool:
        """Vent finger and latch `reason` until `clear_fault` (a `reset`); True if newly faulted."""
        with self._lock:
            i = finger - 1
            new = not self.faulted[i]
            self.faulted[i] = reason
            self.held[i] = True
            self.held_reason[i] = reason
            return new

    def clear_fault(self, finger: int) -> bool:
        """`reset`: the fault latch goes; the finger stays held until its controller sends 0 (it does, idle)."""
        with self._lock:
            i = finger - 1
            was = bool(self.faulted[i])
            self.faulted[i] = ""
            return was

    def vent_all(self, reason: str = "reconnect") -> None:
        """Forget every duty (reconnect, shutdown) and hold every finger: only a fresh 0 re-arms."""
        with self._lock:
            self.duty = [0.0] * self.n
            self.arrived_ns = [None] * self.n
            self.stale = [False] * self.n
            self.held = [True] * self.n
            self.held_reason = [f or reason for f in self.faulted]

    def applied(self, now_ns: int) -> list[float]:
        """Duty % per finger as it should be on the valves now (stale -> 0)."""
        out = []
        with self._lock:
            for i in range(self.n):
                t = self.arrived_ns[i]
                if t is None:
                    out.append(0.0)
                elif now_ns - t > self.stale_ns:
                    if not self.stale[i]:
                        self.stale[i] = True
                        self.stale_vents += 1
                        if self.duty[i] > 0.0:  # an idle finger (duty 0) has nothing to re-inflate
                            self.held[i] = True
                            self.held_reason[i] = "stale duty"
                    out.append(0.0)
                elif self.held[i]:
                    out.append(0.0)
                else:
                    out.append(self.duty[i])
        return out

    def wire(self, now_ns: int) -> tuple[list[float], tuple[int, ...]]:
        pct = self.applied(now_ns)
        return pct, tuple(p.duty_pct_to_wire(d) for d in pct)

    def next_stale_ns(self) -> int | None:
        """Monotonic time when the next fresh finger goes stale (None: none is fresh)."""
        with self._lock:
            ts = [t + self.stale_ns for t, s in zip(self.arrived_ns, self.stale) if t is not None and not s]
        return min(ts) if ts else None


class WriterGate:
    """One writer per finger: a duty counts only from the session of finger-controller-<i>.

    Zenoh 1.10 names no token's declaring session to a subscriber (liveliness samples carry no
    source info), so the owner is bound on trust, at the token: when `alive/finger-controller-<i>`
    appears (`token(i)`: at start, and when a controller restarts) the next duty stamped with a
    session (its Zenoh source info) binds that session as the owner; from then on only the owner
    writes, until the token appears again. A token that lapses keeps the owner (a dead session
    writes nothing; a router restarting in peer mode must not vent a live controller's finger).
    `check` also wants each (seq, t_pub_ns) above the owner's last: the state a duty answers never
    goes back, and repeats of one seq (keep-alives, command steps) carry a newer publish time.
    Everything else is rejected and counted by reason; a rejected duty never reaches the table.
    """

    REASONS = ("no_owner", "no_source", "not_owner", "replay")

    def __init__(self, n_fingers: int):
        self.n = n_fingers
        self.owners: list[str | None] = [None] * n_fingers
        self.open_to_bind = [False] * n_fingers  # the token (re)appeared: the next stamped writer binds
        self._last: list[tuple[int, int] | None] = [None] * n_fingers
        self.rejected = dict.fromkeys(self.REASONS, 0)
        self.bound = 0
        self._lock = threading.Lock()

    def token(self, finger: int) -> None:
        """finger-controller-<finger>'s liveliness token appeared (a controller started)."""
        with self._lock:
            self.open_to_bind[finger - 1] = True

    def owner(self, finger: int, zid: str | None) -> None:
        """Bind (or, None, unbind) a finger's writer by hand (tests, tools)."""
        with self._lock:
            i = finger - 1
            self.owners[i], self._last[i], self.open_to_bind[i] = zid, None, False

    def check(self, finger: int, src: str | None, seq: int, t_pub_ns: int) -> str:
        """'' when accepted (and remembered), else the reason (counted)."""
        with self._lock:
            i = finger - 1
            own = self.owners[i]
            if src is None:
                why = "no_source"
            elif src != own and self.open_to_bind[i]:
                self.owners[i], self._last[i], self.open_to_bind[i] = src, (seq, t_pub_ns), False
                self.bound += 1
                return ""
            elif own is None:
                why = "no_owner"
            elif src != own:
                why = "not_owner"
            else:
                self.open_to_bind[i] = False  # the owner is still there (a token that flapped)
                key = (seq, t_pub_ns)
                last = self._last[i]
                if last is not None and key <= last:
                    why = "replay"
                else:
                    self._last[i] = key
                    return ""
            self.rejected[why] += 1
            return why

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())


class LatencyStats:
    """Rolling window of latencies (ns) -> p50/p99 in microseconds."""

    def __init__(self, maxlen: int = 4096):
        self.samples: deque[int] = deque(maxlen=maxlen)
        self.total = 0

    def add(self, ns: int) -> None:
        self.samples.append(ns)
        self.total += 1

    def percentiles(self) -> dict[str, float]:
        s = sorted(self.samples)
        if not s:
            return {}
        def q(x):
            return s[min(len(s) - 1, int(x * len(s)))] / 1000.0
        return {"p50_us": round(q(0.50), 1), "p99_us": round(q(0.99), 1), "max_us": round(s[-1] / 1000.0, 1),
                "n": len(s)}
