"""router: the Zenoh router every service connects to (no zenohd binary ships for Python)."""

from __future__ import annotations

import logging

from softhand.bus import StopFlag, open_session

log = logging.getLogger("router")


def main(args) -> int:
    stop = StopFlag()
    session = open_session(args.endpoint, mode="router", config_file=args.zenoh_config)
    log.info("listening on %s", args.endpoint)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
        log.info("stopped")
    return 0
