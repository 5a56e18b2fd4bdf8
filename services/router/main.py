"""router: the Zenoh router every service connects to (no zenohd binary ships for Python)."""

from __future__ import annotations

import logging

from softhand.bus import StopFlag, open_session
from softhand.contract import Keys

log = logging.getLogger("router")


def main(args) -> int:
    from softhand.cli import hand_config

    keys = Keys(hand_config(args).hand.id)
    stop = StopFlag()
    session = open_session(args.endpoint, mode="router", config_file=args.zenoh_config)
    token = session.liveliness().declare_token(keys.alive("router"))
    log.info("listening on %s", args.endpoint)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        token.undeclare()
        session.close()
        log.info("stopped")
    return 0
