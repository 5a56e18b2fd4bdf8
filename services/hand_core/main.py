"""hand-core: board-io, force-estimator and the finger-controllers as nodes of ONE process.

`softhand run hand-core` (or `softhand up --colocate`, or `[deploy] colocate = true` in the hand
config). Each node is the service's own class (BoardIo, ForceEstimatorService, FingerController)
with its own Node: its own liveliness token `alive/<service>`, `status/<service>`, counters and
topics, exactly as when it runs alone; they share one Zenoh session (identity `hand-core`, whose
access-control row is the union of the five) and one stop flag. The hot path's hops stay inside the
process (`[deploy] hop`): `direct` (default) makes a put call this process's subscriber in the
putting thread with the message object, which the subscriber's decoder checks as it checks bus bytes
(docs/decisions/0029 item 7; msgpack only for a bus copy someone outside reads), so one sensor frame
runs board-io -> estimator -> controller i -> board-io's serial write in board-io's serial thread;
`session` leaves it to Zenoh's same-session delivery. docs/decisions/0025-colocated-hand-core.md has the measurements.

Safety: every node keeps its checks (board-io's stale-duty rule and WriterGate, bound here to this
session as each finger's writer; the controllers' stale-state vent; the bus decoders on every
payload, in-process ones too). Any node's thread ending stops the whole process: the controllers
vent, then board-io vents the board and closes the serial port; a process killed outright leaves
the board's own watchdog to vent (200 ms), and the launcher restarts it.
"""

from __future__ import annotations

import logging
import os
import sys
import threading

from softhand import realtime
from softhand.bus import LocalHop, Node, StopFlag, bus_mode, open_session
from softhand.config import COLOCATE_HOPS, Drive, Transfer
from softhand.contract import FINGERS
from softhand.estimator import Estimator
from softhand.topics import TOPICS

from ..board_io.main import BoardIo
from ..finger_controller.main import FingerController, _setting
from ..force_estimator.main import ForceEstimatorService

log = logging.getLogger("hand-core")

IDENTITY = "hand-core"
HOP_ENV = "SOFTHAND_COLOCATE_HOP"  # overrides deploy.hop (benchmarks compare the two)


def hop_setting(cfg) -> str:
    hop = (os.environ.get(HOP_ENV) or cfg.deploy.hop).strip().lower()
    if hop not in COLOCATE_HOPS:
        raise ValueError(f"{HOP_ENV}={hop!r}: expected one of {', '.join(COLOCATE_HOPS)}")
    return hop


def hot_keys(hand: str) -> list[str]:
    """The hops kept inside the process: sensors -> estimator, states -> controllers, duties -> board-io."""
    return [TOPICS.sensors.key(hand), TOPICS.finger_state.key(hand), TOPICS.finger_duty.key(hand)]


class HandCore:
    """The five nodes on one session; `run()` until a signal, the launcher's end, or any node's end."""

    def __init__(self, cfg, args, hop: str):
        self.cfg, self.hop = cfg, hop
        hand = cfg.hand.id
        self.stop = StopFlag()  # signals and the launcher's life pipe: stops the controllers and the estimator
        self.bio_stop = StopFlag(install=False)  # board-io stops last, after the controllers vented
        est = Estimator(cfg)  # the ADC tables before touching the bus
        self.session = _open(args, self.stop)
        self.zid = str(self.session.info.zid())
        self.local = LocalHop(hot_keys(hand)) if hop == "direct" else None
        hz = cfg.rates.status_hz

        def node(name, stop):
            return Node(name, hand, args.endpoint, status_hz=hz, session=self.session, stop=stop, local=self.local)

        self.nodes: list[Node] = []
        try:
            self.nodes.append(node("board-io", self.bio_stop))
            self.bio = BoardIo(cfg, args.endpoint, args.port, node=self.nodes[-1])
            self.nodes.append(node("force-estimator", self.stop))
            self.est = ForceEstimatorService(cfg, self.nodes[-1], est)
            drive = _setting(cfg, "drive", Drive.STATE)
            transfer = _setting(cfg, "transfer", Transfer.BUMPLESS)
            self.ctls: list[FingerController] = []
            for i in FINGERS:
                self.nodes.append(node(f"finger-controller-{i}", self.stop))
                self.ctls.append(FingerController(self.nodes[-1], cfg, i, drive, transfer))
        except BaseException:
            self._close_nodes()
            self.session.close()
            raise
        for i in FINGERS:  # this session writes every finger (its token holder); a foreign one stays refused
            self.bio.gate.owner(i, self.zid)
        for n in self.nodes:
            n.info.update(colocated=IDENTITY, hop=hop)

    def _thread(self, name: str, fn) -> threading.Thread:
        def run():
            realtime.name_os_thread(name.replace("finger-controller-", "controller-"))
            try:
                fn()
            except Exception:
                log.exception("%s failed: stopping hand-core (every valve vents)", name)
            if not self.stop:  # a node ended by itself: the whole process stops, and the launcher restarts it
                self.failed.append(name)
                self.stop.set()
        return threading.Thread(target=run, name=name, daemon=True)

    def run(self) -> int:
        self.failed: list[str] = []
        threads = [self._thread("force-estimator", self.est.run)]
        threads += [self._thread(f"finger-controller-{c.finger}", c.run) for c in self.ctls]
        bio = self._thread("board-io", self.bio.run)
        for t in (*threads, bio):
            t.start()
        log.info("hand %s: board-io, force-estimator, finger-controllers %s in one process (pid %d), hop %s",
                 self.cfg.hand.id, ",".join(map(str, FINGERS)), os.getpid(), self.hop)
        try:
            while not self.stop.wait(0.5) and not self.bio_stop:
                pass
        finally:
            self.stop.set()
            for c in self.ctls:  # the controllers vent first (duty 0, mode idle), as the launcher's stop order does
                try:
                    c.shutdown()
                except Exception:
                    log.exception("finger %d: shutdown failed", c.finger)
            for t in threads:
                t.join(timeout=2.0)
            self.est.close()
            self.bio_stop.set()  # then board-io: it vents the board and closes the serial port
            bio.join(timeout=5.0)
            if bio.is_alive():
                log.error("board-io did not stop in 5 s")
            self._close_nodes()
            try:
                self.session.close()
            except Exception:
                pass
        if self.failed:
            log.error("stopped because %s ended", ", ".join(self.failed))
            return 1
        return 0

    def _close_nodes(self) -> None:
        for n in reversed(self.nodes):
            n.close()


def _open(args, stop: StopFlag):
    """The shared session, retried until the router answers or a signal comes (as Node does)."""
    while True:
        try:
            return open_session(args.endpoint, bus_mode(), args.zenoh_config, wait_s=1.0, identity=IDENTITY)
        except ConnectionError as e:
            if stop:
                raise
            log.warning("%s; retrying", e)


def main(args) -> int:
    from softhand.cli import hand_config

    cfg = hand_config(args)
    hop = hop_setting(cfg)
    # the CPU mask before the session (Zenoh's threads inherit it); the priority once the nodes are set up
    # (decision 0030): start-up's imports, TLS and tables at normal priority, then every thread at the
    # real-time one, and the nodes' threads, started afterwards, inherit it
    rt = realtime.apply_scheduling(cfg.realtime, priority=False)
    core = HandCore(cfg, args, hop)
    rt.update(realtime.promote_process(cfg.realtime))
    for n in core.nodes:
        n.info.update(rt)
    rc = core.run()
    sys.stdout.flush()
    return rc
