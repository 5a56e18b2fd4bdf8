"""Zenoh sessions on loopback: the config (multicast scouting off, short lease), endpoints, free ports."""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import time
from pathlib import Path

import zenoh

from . import paths, security
from .config import DEFAULT_ENDPOINT

log = logging.getLogger("softhand")

ZENOH_DIR = paths.resource("zenoh")
_FALLBACK = {
    "client": '{mode:"client", connect:{endpoints:[]}, scouting:{multicast:{enabled:false}, gossip:{enabled:false}},'
    ' transport:{link:{tx:{lease:1000, keep_alive:4, queue:{size:{real_time:16}}}}}}',
    "router": '{mode:"router", listen:{endpoints:[]}, scouting:{multicast:{enabled:false}, gossip:{enabled:false}},'
    ' transport:{link:{tx:{lease:1000, keep_alive:4, queue:{size:{real_time:16}}}}}}',
}


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (a private bus: tests, --sim runs, benchmarks)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def default_endpoint() -> str:
    return os.environ.get("SOFTHAND_ENDPOINT") or DEFAULT_ENDPOINT


BUS_MODES = ("client", "peer")


def bus_mode() -> str:
    """How services join the bus: `peer` (default) or `client` of the router (env SOFTHAND_BUS_MODE).

    peer: each service also listens on its own loopback port and links directly to the
    peers it learns of by gossip through the router (deploy/zenoh/peer.json5); one TCP
    hop per message instead of two, and control data keeps flowing while the router
    restarts. client: every message through the router (deploy/zenoh/service.json5).
    docs/decisions/0011-peer-mode-default.md has the measurements and the trade-offs.
    """
    m = (os.environ.get("SOFTHAND_BUS_MODE") or "peer").strip().lower()
    if m not in BUS_MODES:
        raise ValueError(f"SOFTHAND_BUS_MODE={m!r}: expected one of {', '.join(BUS_MODES)}")
    return m


def make_config(endpoint: str | None = None, mode: str = "client", config_file: str | None = None,
                identity: str | None = None) -> zenoh.Config:
    """A Zenoh config from deploy/zenoh (or `config_file`), endpoint overridden, secured.

    Multicast scouting is forced off whatever the file says: this machine must
    never send discovery traffic off loopback. Unless the insecure development mode
    was asked for (`--insecure`), the session gets `identity`'s mTLS certificate and
    the access-control table, and every tcp/ endpoint becomes tls/ (softhand.security).
    """
    endpoint = endpoint or default_endpoint()
    default_file = {"router": "router.json5", "peer": "peer.json5"}.get(mode, "service.json5")
    path = Path(config_file) if config_file else ZENOH_DIR / default_file
    if path.exists():
        cfg = zenoh.Config.from_file(str(path))
    else:
        cfg = zenoh.Config.from_json5(_FALLBACK["router" if mode == "router" else "client"])
        if mode == "peer":
            cfg.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
            cfg.insert_json5("scouting/gossip", '{enabled: true, multihop: false}')
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if mode == "router" and bus_mode() == "peer":
        cfg.insert_json5("scouting/gossip/enabled", "true")  # tell peers each other's listeners
    if mode == "router" and config_file is not None:  # a host's router: its LAN listeners and the hand's
        eps = security.config_endpoints(cfg, "listen/endpoints")
        cfg.insert_json5("listen/endpoints", json.dumps(eps + [endpoint] * (endpoint not in eps)))
    elif config_file is None or endpoint != DEFAULT_ENDPOINT:
        key = "listen/endpoints" if mode == "router" else "connect/endpoints"
        cfg.insert_json5(key, json.dumps([endpoint]))
    if security.insecure():
        for key in ("listen/endpoints", "connect/endpoints"):
            for ep in security.config_endpoints(cfg, key):
                security.check_endpoint(ep)
    else:
        ident = "router" if mode == "router" else security.identity_for(identity or security.default_identity())
        security.ensure_credentials()
        security.apply_security(cfg, ident)
    return cfg


def open_session(endpoint: str | None = None, mode: str = "client", config_file: str | None = None,
                 wait_s: float | None = 30.0, identity: str | None = None) -> zenoh.Session:
    """Open a session as `identity` (default: the operator, or $SOFTHAND_IDENTITY); a client
    retries until the router answers (services may start first).

    Once open, a client reconnects by itself when the router restarts (about 1 s here).
    """
    deadline = None if wait_s is None else time.monotonic() + wait_s
    delay = 0.05
    while True:
        try:
            return zenoh.open(make_config(endpoint, mode, config_file, identity))
        except zenoh.ZError as e:
            if mode == "router" or deadline is not None and time.monotonic() + delay > deadline:
                raise ConnectionError(f"cannot reach the softhand router at {endpoint or default_endpoint()}: "
                                      f"{zenoh_error_text(e)}") from None
            time.sleep(delay)
            delay = min(delay * 2, 0.5)


_RUST_AT = re.compile(r"\s*\bat /\S+?\.rs:\d+(?::\d+)?\.?")


def zenoh_error_text(e: BaseException) -> str:
    """A Zenoh error for people: without the Rust source paths (`at /root/.cargo/...rs:447.`)."""
    text = _RUST_AT.sub("", str(e)).strip()
    m = re.search(r'msg: "(.*?)"', text)  # Json5Err(Message { msg: "...", location: ... })
    return m.group(1) if m else text
