"""sim/scene and sim/action for either board layer (Python protocol emulation or the firmware).

Messages arrive on Zenoh's threads, already decoded and validated by the typed subscription
(a bad payload is counted there); they wait in a bounded queue and are applied to the
physics between steps, on the board's own thread, so the physics never runs concurrently.
"""

from __future__ import annotations

import collections
import logging

from softhand.contract import ContractError, SimAction, SimScene
from softhand.topics import TOPICS

from .physics import Hand

log = logging.getLogger("sim-board")


class SimInputs:
    """The bus inputs of the simulated hand: one queue, one place that applies them."""

    def __init__(self, hand: Hand, node=None, maxlen: int = 64):
        self.hand = hand
        self.node = node
        # bounded, so that a flood of valid scenes cannot grow memory
        self.inbox: collections.deque = collections.deque(maxlen=maxlen)
        self.subs = []
        if node is not None:
            self.subs = [node.subscribe(TOPICS.sim_scene, self._on_scene),
                         node.subscribe(TOPICS.sim_action, self._on_action)]

    def _on_scene(self, msg: SimScene) -> None:
        self.inbox.append(("scene", msg))

    def _on_action(self, msg: SimAction) -> None:
        self.inbox.append(("action", msg))

    def __bool__(self) -> bool:
        return bool(self.inbox)

    def apply(self) -> None:
        """Apply every queued input; one the physics refuses is counted as bad input, not raised."""
        while self.inbox:
            kind, msg = self.inbox.popleft()
            try:
                if kind == "scene":
                    self.hand.place(msg.object, msg.distance_mm, msg.trial_seed, msg.scene_id)
                    log.info("scene %d: %s at %s mm", msg.scene_id, msg.object, msg.distance_mm or "default")
                elif msg.action == "sensor-fault":
                    self.hand.wiring.set(msg.finger, msg.sensor or "", msg.fault)
                    log.warning("sensor-fault: finger %d %s %s", msg.finger, msg.sensor or "every sensor", msg.fault)
                else:
                    self.hand.action(msg.action, msg.height_m, msg.shake_s, msg.seed)
                    log.info("action %s", msg.action)
            except (ValueError, ContractError) as e:
                if self.node is not None:
                    self.node.bad_input(f"sim/{kind}", e)
