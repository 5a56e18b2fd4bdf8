"""Who may write a finger's duty: the session that holds `alive/finger-controller-<i>` (issue 15, item 4).

Zenoh says which session declared a liveliness token only in its admin space: every node
answers `@/<zid>/<peer|router|client>/token/<key>` with the zids it learnt the token from
(`{"routers": [...], "peers": [...], "clients": [...]}`). In peer mode board-io's own node
knows the declaring peer; in client mode the router does. The union of the peers and clients
named by every reply, less the routers (a peer's view names the router that relayed a client's
token), is the holder; a single holder becomes the finger's owner (until another
single holder replaces it: a restarted controller); before the first, every duty is refused.

A duty names its session in its Zenoh source info (`TypedPublisher.stamp_source`; Zenoh does
not add it by itself). Source info is the sender's claim: this guards against the accidents
(a second controller, a stray tool, a replayed recording, an old process) while the bus's
mTLS access control (decision 0012) is what keeps a hostile client from writing at all.
"""

from __future__ import annotations

import json
import logging
import threading

import zenoh

from softhand.contract import FINGERS, Keys

from .state import WriterGate

log = logging.getLogger("board-io")

REFRESH_S = 1.0  # owners are re-asked this often as well as on every token change
QUERY_TIMEOUT_S = 0.5


def source_zid(sample) -> str | None:
    """The zid of the session that published `sample` (its source info), or None."""
    si = sample.source_info
    return None if si is None else str(si.source_id.zid)


def token_holders(session: zenoh.Session, keys: Keys, timeout_s: float = QUERY_TIMEOUT_S) -> dict[str, set[str]]:
    """Service name -> zids of the sessions that declared its `alive/<name>` token, from every admin space
    that answers (one query for all the hand's tokens)."""
    out: dict[str, set[str]] = {}
    # never a holder: this node, and every router (they relay tokens; a peer's view can name a router that
    # re-declared a client's token, e.g. right after it restarted and before its own admin space answers)
    routers = {str(session.zid()), *(str(z) for z in session.info.routers_zid())}
    for reply in session.get(f"@/*/*/token/{keys.alive_all}", timeout=timeout_s):
        ok = reply.ok
        if ok is None:
            continue
        try:
            key = str(ok.key_expr)
            parts = key.split("/")  # @ / <zid> / <peer|router|client> / token / <token key>
            if parts[2] == "router":
                routers.add(parts[1])
            d = json.loads(ok.payload.to_bytes())
            routers.update(str(z) for z in d.get("routers", ()))
            zids = {str(z) for z in (*d.get("peers", ()), *d.get("clients", ()))}
            out.setdefault(key.rsplit("/", 1)[1], set()).update(zids)
        except (ValueError, TypeError, AttributeError, IndexError):
            continue
    return {name: zids - routers for name, zids in out.items()}


class WriterWatch:
    """Keeps a WriterGate's owners up to date from liveliness events and the admin space."""

    def __init__(self, session: zenoh.Session, keys: Keys, gate: WriterGate, stop: threading.Event, count=None,
                 on_change=None):
        self.session, self.keys, self.gate, self.stop = session, keys, gate, stop
        self.count = count or (lambda name: None)
        self.on_change = on_change or (lambda: None)
        self._kick = threading.Event()
        self._kick.set()  # ask at once
        self.names = {i: f"finger-controller-{i}" for i in FINGERS[:gate.n]}
        self.sub = session.liveliness().declare_subscriber(keys.alive_all, self._on_token, history=True)
        self.thread = threading.Thread(target=self._run, name="board-io-writers", daemon=True)

    def start(self) -> None:
        """After the service's declarations: no query runs while the session is still declaring."""
        self.thread.start()

    def _on_token(self, sample) -> None:
        if str(sample.key_expr).rsplit("/", 1)[-1].startswith("finger-controller-"):
            self._kick.set()  # the owner is asked off Zenoh's thread (a query from a callback can stall it)

    def _run(self) -> None:
        while not self.stop.is_set():
            self._kick.wait(REFRESH_S)
            self._kick.clear()
            if self.stop.is_set():
                break
            try:
                self.refresh()
            except Exception as e:  # a closed session at shutdown, a bus hiccup: keep the last owners
                if not self.stop.is_set():
                    log.warning("writer owners: %s", e)

    def refresh(self) -> None:
        """Exactly one holder that is not the owner: it becomes the owner. No holder or two keep the owner
        as it is: a dead owner's session writes nothing, a restarted controller is a new single holder, a
        twin (which exits 3 before publishing, or raced it) never takes over, and a view that lost the token
        for a moment (the router restarting) does not vent a finger whose controller is alive and linked."""
        changed = False
        held = token_holders(self.session, self.keys)
        for i, name in self.names.items():
            zids = held.get(name, set())
            if len(zids) > 1:
                self.count("writer_ambiguous")
                log.warning("finger %d: %d sessions hold alive/%s: the writer stays %s", i, len(zids), name,
                            self.gate.owners[i - 1] or "none")
            if len(zids) != 1:
                continue
            own = next(iter(zids))
            if own != self.gate.owners[i - 1]:
                log.info("finger %d: writer %s", i, own)
                self.count("writer_changes")
                self.gate.owner(i, own)
                changed = True
        if changed:
            self.on_change()

    def close(self) -> None:
        self._kick.set()
        try:
            self.sub.undeclare()
        except Exception:
            pass
