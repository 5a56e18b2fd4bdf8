#!/usr/bin/env python3
"""Zenoh transport choices side by side in one run: peer vs client, TLS vs TCP vs unix socket, shared memory.

Two Python processes on this machine, `ping` (finger-controller-1's identity) and `pong`
(board-io's); `ping` puts a payload of the size of a FingerDuty (about 60 B) or a
SensorFrame (about 110 B) on `softhand/hb/finger/1/duty`, `pong` puts it back on
`.../board/sensors` from its subscriber callback, and `ping` times the round trip. The
variants alternate `--repeat` times, so a load drift hits all of them alike:

    peer-tls      peer to peer over mutual TLS with the access-control list (the default bus, 0012)
    client-tls    both through a router (a third process), TLS + ACL on every link
    peer-tcp      peer to peer, plain TCP, no authentication (--insecure)
    client-tcp    through a router, plain TCP
    peer-unix     peer to peer over `unixsock-stream` (no TLS exists for it: no authentication)
    client-unix   through a router over unix sockets
    peer-tls-shm  peer-tls with the payload in Zenoh shared memory (zenoh.shm, unstable API)
    peer-tcp-shm  peer-tcp with shared memory
    peer-tls-direct  peer-tls with both callbacks in Zenoh's receiving thread (every other variant uses
                  zenoh-python's default helper thread per subscriber, as the services do)

    .venv/bin/python tools/bench_transport.py --n 2000 --repeat 3
    .venv/bin/python tools/bench_transport.py --variants peer-tls,peer-unix --n 500 --repeat 1
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

import bench_common as bc  # this script's folder (its own credentials folder)
from softhand import security

PING, PONG = "softhand/hb/finger/1/duty", "softhand/hb/board/sensors"
SEEN: dict[str, list] = {}  # per variant: what pong received, and how much of it in shared memory
VARIANTS = ("peer-tls", "client-tls", "peer-tcp", "client-tcp", "peer-unix", "client-unix", "peer-tls-shm",
            "peer-tcp-shm", "peer-tls-direct")


def parse(variant: str) -> tuple[str, str, bool, bool]:
    """'peer-tls-shm' -> ('peer', 'tls', shm True, direct False)."""
    parts = variant.split("-")
    if variant not in VARIANTS:
        raise SystemExit(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    return parts[0], parts[1], "shm" in parts[2:], "direct" in parts[2:]


def handler(fn, direct: bool):
    """zenoh-python's default, the callback handed through a channel to a helper thread (as the services run
    theirs), or with `direct` in Zenoh's receiving thread."""
    import zenoh

    return zenoh.handlers.Callback(fn, indirect=not direct)


def config(mode: str, link: str, shm: bool, identity: str, listen: list[str], connect: list[str]):
    """A session config for one end: secured (TLS + ACL) for `tls`, plain otherwise (SOFTHAND_INSECURE set)."""
    from softhand.bus import make_config

    cfg = make_config(connect[0] if connect else listen[0], mode, identity=identity)
    if link == "tls":
        listen = [security.secure_endpoint(e) for e in listen]
        connect = [security.secure_endpoint(e) for e in connect]
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
    return cfg


def endpoint_for(link: str, tmp: str, name: str) -> str:
    if link == "unix":
        return f"unixsock-stream/{tmp}/{name}.sock"
    return bc.new_endpoint()


def role_main(role: str, args: dict) -> None:
    """One end of the hop (or the router), in its own process; prints `ready`, runs until stdin closes."""
    import zenoh

    mode, link, shm, direct = args["mode"], args["link"], args["shm"], args["direct"]
    if role == "router":
        cfg = config("router", link, False, "router", [args["router"]], [])
        cfg.insert_json5("connect/endpoints", "[]")
        s = zenoh.open(cfg)
        print("ready", flush=True)
        sys.stdin.read()
        s.close()
        return
    # pong: in peer mode it listens and ping connects to it; in client mode both connect to the router
    if mode == "peer":
        cfg = config("peer", link, shm, "board-io", [args["pong"]], [])
    else:
        cfg = config("client", link, shm, "board-io", [], [args["router"]])
    s = zenoh.open(cfg)
    pub = s.declare_publisher(PONG, express=True, priority=zenoh.Priority.REAL_TIME,
                              congestion_control=zenoh.CongestionControl.DROP)
    seen = {"n": 0, "shm": 0}

    def echo(x):
        seen["n"] += 1
        seen["shm"] += x.payload.as_shm() is not None  # did it really arrive in shared memory?
        pub.put(x.payload)  # zero copy when it is in shared memory
    s.declare_subscriber(PING, handler(echo, direct))
    print("ready", flush=True)
    sys.stdin.read()
    s.close()
    print(json.dumps(seen), flush=True)


def ping(args: dict, n: int, size: int) -> list[float]:
    import zenoh

    mode, link, shm, direct = args["mode"], args["link"], args["shm"], args["direct"]
    if mode == "peer":
        cfg = config("peer", link, shm, "finger-controller-1", [], [args["pong"]])
    else:
        cfg = config("client", link, shm, "finger-controller-1", [], [args["router"]])
    deadline = time.monotonic() + 15
    while True:
        try:
            s = zenoh.open(cfg)
            break
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    got = threading.Event()
    s.declare_subscriber(PONG, handler(lambda x: got.set(), direct))
    pub = s.declare_publisher(PING, express=True, priority=zenoh.Priority.REAL_TIME,
                              congestion_control=zenoh.CongestionControl.DROP)
    provider = zenoh.shm.ShmProvider.default_backend(1 << 20) if shm else None

    def payload():
        if provider is None:
            return b"x" * size
        buf = provider.alloc(size)
        buf[0:size] = b"x" * size
        return buf

    rtts = []
    deadline = time.monotonic() + 15
    while not got.is_set() and time.monotonic() < deadline:  # link up and both declared
        pub.put(payload())
        got.wait(0.1)
    if not got.is_set():
        s.close()
        raise RuntimeError("no answer from pong")
    for _ in range(n):
        p = payload()  # allocated before the clock starts: the hot path would reuse a buffer
        got.clear()
        t0 = time.perf_counter_ns()
        pub.put(p)
        if got.wait(1.0):
            rtts.append((time.perf_counter_ns() - t0) / 1e3)
        time.sleep(0.002)
    s.close()
    return rtts


def one(variant: str, n: int, size: int, tmp: str) -> list[float]:
    mode, link, shm, direct = parse(variant)
    env = dict(os.environ)
    env.pop(security.INSECURE_ENV, None)
    if link != "tls":
        env[security.INSECURE_ENV] = "1"
    args = {"mode": mode, "link": link, "shm": shm, "direct": direct, "pong": endpoint_for(link, tmp, f"pong-{variant}"),
            "router": endpoint_for(link, tmp, f"router-{variant}")}
    procs = []
    try:
        roles = (["router"] if mode == "client" else []) + ["pong"]
        for role in roles:
            p = subprocess.Popen([sys.executable, __file__, "--role", role, json.dumps(args)], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, env=env, text=True)
            procs.append(p)
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError(f"{variant}: {role} did not start")
        old = os.environ.get(security.INSECURE_ENV)
        os.environ.pop(security.INSECURE_ENV, None)
        if link != "tls":
            os.environ[security.INSECURE_ENV] = "1"
        try:
            return ping(args, n, size)
        finally:
            os.environ.pop(security.INSECURE_ENV, None)
            if old is not None:
                os.environ[security.INSECURE_ENV] = old
    finally:
        for p in reversed(procs):
            p.stdin.close()
            try:
                tail = p.stdout.read()
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                tail = ""
            if tail.strip().startswith("{"):
                SEEN.setdefault(variant, []).append(json.loads(tail.strip().splitlines()[-1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--n", type=int, default=2000, help="round trips per variant and repetition")
    ap.add_argument("--size", type=int, default=110, help="payload bytes (a SensorFrame is about 110)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--label", default="run")
    ap.add_argument("--role", default=None, help=argparse.SUPPRESS)
    ap.add_argument("role_args", nargs="?", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.role:
        role_main(a.role, json.loads(a.role_args))
        return 0
    import numpy as np

    variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    for v in variants:
        parse(v)
    pooled: dict[str, list] = {v: [] for v in variants}
    loads: dict[str, list] = {v: [] for v in variants}
    errors: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="softhand-tr-") as tmp:
        for rep in range(a.repeat):
            for v in variants:
                if v in errors:
                    continue
                try:
                    pooled[v] += one(v, a.n, a.size, tmp)
                except Exception as e:  # a variant this wheel cannot do is reported, not fatal
                    errors[v] = f"{type(e).__name__}: {e}"[:300]
                    print(f"{v}: {errors[v]}", flush=True)
                loads[v].append(bc.loadavg()[0])
                print(f"  rep {rep} {v}: {len(pooled[v])} round trips so far, load {loads[v][-1]}", flush=True)
    res = {**bc.header(), "label": a.label, "n": a.n, "size": a.size, "repeat": a.repeat, "variants": {},
           "errors": errors}
    rows = []
    base = None
    for v in variants:
        x = np.asarray(pooled[v])
        if not x.size:
            rows.append({"what": v, "n": 0, "note": errors.get(v, "no samples")})
            continue
        r = {"n": int(x.size), **{f"p{q}_us": round(float(np.percentile(x, q)), 1) for q in (50, 90, 99)},
             "loadavg": loads[v], "pong_received": sum(d["n"] for d in SEEN.get(v, [])),
             "pong_in_shm": sum(d["shm"] for d in SEEN.get(v, []))}
        base = base or (v, r)
        r["p50_vs_first"] = round(r["p50_us"] / base[1]["p50_us"], 3)
        res["variants"][v] = r
        rows.append({"what": v, **r, "load": f"{min(loads[v]):g}-{max(loads[v]):g}"})
    print(f"\none hop round trip ({a.size} B), pooled over {a.repeat} alternations; ratio against {base[0] if base else '-'}")
    print(bc.table(rows, [("what", "variant"), ("n", "n"), ("p50_us", "p50 µs"), ("p90_us", "p90 µs"),
                          ("p99_us", "p99 µs"), ("p50_vs_first", "p50 ratio"), ("pong_in_shm", "in shm"),
                          ("load", "load avg"), ("note", "note")]))
    path = bc.write_json(bc.RESULTS / f"transport-{a.label}.json", res)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
