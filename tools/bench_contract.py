"""Benchmark the contract codec against an earlier revision, side by side in one run.

    .venv/bin/python tools/bench_contract.py                  # against addf19c (hand-written SPEC)
    .venv/bin/python tools/bench_contract.py --baseline main  # against another git revision

The baseline's contract.py is loaded from git (it imports only msgpack) into its own
module, so both codecs run in the same process, interleaved round by round, and the
ratios (this tree / baseline) cancel most of the machine's load. Hot path: encode
and decode of FingerState, SensorFrame and FingerDuty.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import bench_common as bc
from softhand import contract as new


def load_baseline(rev: str):
    return bc.module_at(rev, "shared/softhand/contract.py", "baseline_contract")


def samples(c):
    return {
        "FingerState": c.FingerState(2, 9, 1_700_000_000_000_000_000, 45.5, 1.25, 0.5, 0.75, 0.7, True, False, 3),
        "SensorFrame": c.SensorFrame(7, 1_700_000_000_000_000_000, 123456, [1, 2, 3], [0, 512, 1023],
                                     [40, 41, 42], [0.5, -4.4, 106.7]),
        "FingerDuty": c.FingerDuty(3, 9, 1_700_000_000_000_000_000, 42.0, "force", 11),
    }


def per_call_ns(fn, n: int) -> float:
    t0 = time.perf_counter_ns()
    for _ in range(n):
        fn()
    return (time.perf_counter_ns() - t0) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="addf19c", help="git revision to compare against")
    ap.add_argument("--n", type=int, default=20000, help="calls per round")
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args()
    old = load_baseline(a.baseline)
    sn, so = samples(new), samples(old)
    print(f"load average {os.getloadavg()[0]:.2f}; {a.rounds} rounds x {a.n} calls; median ns per call")
    print(f"{'message':<12} {'op':<7} {'baseline':>9} {'this tree':>9} {'ratio':>6}")
    worst = 0.0
    for name in sn:
        data, data_old = sn[name].encode(), so[name].encode()
        added = [f for f in type(sn[name]).SPEC if f not in type(so[name]).SPEC]
        if added:  # the message grew since the baseline (issue 19's slip fields): each codec on its own bytes
            print(f"{name}: fields added since {a.baseline}: {', '.join(added)} (each tree decodes its own bytes)")
        else:
            assert data == data_old, f"{name}: the two codecs encode differently"
        for op in ("encode", "decode"):
            if op == "encode":
                fo, fn = so[name].encode, sn[name].encode
            else:
                co, cn = type(so[name]), type(sn[name])
                fo, fn = (lambda co=co: co.decode(data_old)), (lambda cn=cn: cn.decode(data))
            t_old, t_new = [], []
            for _ in range(a.rounds):  # interleaved, so load hits both alike
                t_old.append(per_call_ns(fo, a.n))
                t_new.append(per_call_ns(fn, a.n))
            mo, mn = sorted(t_old)[a.rounds // 2], sorted(t_new)[a.rounds // 2]
            worst = max(worst, mn / mo)
            print(f"{name:<12} {op:<7} {mo:9.0f} {mn:9.0f} {mn / mo:6.2f}")
    print(f"worst ratio {worst:.2f} (1.00 = as fast as the baseline)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
