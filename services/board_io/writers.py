"""Who may write a finger's duty: finger-controller-<i>'s session (issue 15, item 4; decision 0015).

A duty names its session in its Zenoh source info (`TypedPublisher.stamp_source`; Zenoh does
not add it by itself). Zenoh 1.10 tells a liveliness subscriber that `alive/finger-controller-<i>`
appeared, not which session declared it, so the binding is made at the token: when it appears
the next stamped duty binds its session as the finger's writer (`WriterGate`). The admin space
would name the declaring session, but querying it every second wedged routers under load here
(2026-12-16), so it is not used.

Source info is the sender's claim: this stops the accidents (a second controller, a stray tool,
a replayed recording, an old process); the bus's mTLS access control (decision 0012) keeps a
hostile client from writing at all.
"""

from __future__ import annotations

import logging

import zenoh

from softhand.contract import Keys

from .state import WriterGate

log = logging.getLogger("board-io")

PREFIX = "finger-controller-"


def source_zid(sample) -> str | None:
    """The zid of the session that published `sample` (its source info), or None."""
    si = sample.source_info
    return None if si is None else str(si.source_id.zid)


class WriterWatch:
    """Opens a finger to a new writer whenever its controller's liveliness token appears."""

    def __init__(self, session: zenoh.Session, keys: Keys, gate: WriterGate, on_change=None):
        self.gate = gate
        self.on_change = on_change or (lambda: None)
        self.sub = session.liveliness().declare_subscriber(keys.alive_all, self._on_token, history=True)

    def _on_token(self, sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind != zenoh.SampleKind.PUT or not name.startswith(PREFIX):
            return
        try:
            finger = int(name[len(PREFIX):])
        except ValueError:
            return
        if 1 <= finger <= self.gate.n:
            self.gate.token(finger)
            log.info("finger %d: %s appeared: its next duty binds the writer", finger, name)
            self.on_change()

    def close(self) -> None:
        try:
            self.sub.undeclare()
        except Exception:
            pass
