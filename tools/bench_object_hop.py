#!/usr/bin/env python3
"""hand-core's in-process hop, bytes vs message object, per hot message, side by side in one run (warm).

    .venv/bin/python tools/bench_object_hop.py --n 20000 --repeat 7

Per message type (SensorFrame, FingerState, FingerDuty), as the subscriber's decoder sees it:
- `bytes`: what the hop did before docs/decisions/0029's revision: the publisher encodes, the subscriber's
  decoder unpacks and checks (`decoder(topic)(LocalSample(key, msg.encode()))`);
- `object`: the decoder checks the publisher's message into a copy (`Message.checked`), no msgpack;
- `put+dec`: the whole hop, a real TypedPublisher with a LocalHop, nobody outside subscribed, one local
  subscriber decoding: `put(msg.encode())` (bytes) vs `put(msg)` (object);
- `wire`: a separate process's decoder on bus bytes, `--baseline`'s `pubsub.decoder` (loaded from git) vs
  this tree's (which first asks whether the sample is a LocalSample): the cost the object hop adds to the
  wire path.
Best (minimum) of `--repeat` rounds, modes interleaved round by round; ratios = new / old. Warm: the same
message in a tight loop, so this is not the cache-cold cost of a 60 Hz chain (tools/bench_latency.py is).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import zenoh

import bench_common as bc
from softhand.contract import FingerDuty, FingerState, SensorFrame
from softhand.pubsub import LocalHop, LocalSample, TypedPublisher, decoder
from softhand.topics import TOPICS

HAND = "hbench"
def baseline_decoder(rev: str):
    """`decoder` of `rev`'s softhand/pubsub.py, as a module inside the softhand package (its relative imports
    resolve to this tree's contract and topics, which it only reads)."""
    return bc.module_at(rev, "shared/softhand/pubsub.py", "softhand._pubsub_baseline").decoder


def samples():
    t_ns = 1_700_000_000_000_000_000
    return [
        (TOPICS.sensors, None, SensorFrame(7, t_ns, 123456, [1, 2, 3], [0, 512, 1023], [40, 41, 42],
                                           [0.5, -4.4, 106.7])),
        (TOPICS.finger_state, 2, FingerState(2, 9, t_ns, 45.5, 1.25, 0.5, 0.75, 0.7, True, False, 3)),
        (TOPICS.finger_duty, 3, FingerDuty(3, 9, t_ns, 42.0, "force", 11)),
    ]


def per_call_ns(fn, n: int) -> float:
    t0 = time.perf_counter_ns()
    for _ in range(n):
        fn()
    return (time.perf_counter_ns() - t0) / n


def best_of(pairs: dict, n: int, repeat: int) -> dict:
    """{name: (old_fn, new_fn)} -> {name: (best old ns, best new ns)}, the two interleaved each round."""
    out = {k: ([], []) for k in pairs}
    for _ in range(repeat):
        for k, (fo, fn) in pairs.items():
            out[k][0].append(per_call_ns(fo, n))
            out[k][1].append(per_call_ns(fn, n))
    return {k: (min(o), min(w)) for k, (o, w) in out.items()}


def _session():
    return zenoh.open(zenoh.Config.from_json5(
        '{mode:"peer", listen:{endpoints:["tcp/127.0.0.1:0"]}, connect:{endpoints:[]},'
        ' scouting:{multicast:{enabled:false}, gossip:{enabled:false}}}'))


def hop_pair(s, topic, finger, msg):
    """put+decode through a real LocalHop, bytes put vs object put (the local subscriber decodes both)."""
    hop = LocalHop([topic.key(HAND)])
    pub = TypedPublisher(s, topic, HAND, finger, local=hop)
    dec = decoder(topic, finger)
    hop.register(topic.key(HAND, finger), dec)
    assert not pub.remote
    return (lambda: pub.put(msg.encode())), (lambda: pub.put(msg))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=20000, help="calls per round")
    ap.add_argument("--repeat", type=int, default=7, help="rounds; the best of them is kept")
    ap.add_argument("--baseline", default="main", help="git revision whose decoder the `wire` row compares")
    a = ap.parse_args()
    old_decoder = baseline_decoder(a.baseline)
    s = _session()
    try:
        print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; best of {a.repeat} x {a.n} calls; "
              "ns per message")
        print(f"{'message':<12} {'path':<8} {'old':>8} {'new':>8} {'new/old':>8}")
        for topic, finger, msg in samples():
            key = topic.key(HAND, finger)
            dec = decoder(topic, finger)
            data = msg.encode()
            old_dec = old_decoder(topic, finger)
            raw = LocalSample(key, data)
            assert dec(LocalSample(key, msg)) == dec(raw) == old_dec(raw) == msg
            pairs = {
                "decode": (lambda: dec(LocalSample(key, msg.encode())), lambda: dec(LocalSample(key, msg))),
                "put+dec": hop_pair(s, topic, finger, msg),
                "wire": (lambda: old_dec(raw), lambda: dec(raw)),
            }
            for path, (old_ns, new_ns) in best_of(pairs, a.n, a.repeat).items():
                print(f"{type(msg).__name__:<12} {path:<8} {old_ns:8.0f} {new_ns:8.0f} {new_ns / old_ns:8.2f}")
    finally:
        s.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
