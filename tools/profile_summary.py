#!/usr/bin/env python3
"""Where the CPU goes: a summary of the py-spy profiles `tools/bench_latency.py --profile DIR` takes.

py-spy samples every thread of a service at 200 Hz without `--idle`, so a sample is a moment
the thread was running (on the CPU or runnable), in Python or native code (`--native`: Zenoh's
Rust frames too). Per file: the share of samples per thread, the frames that hold the most
samples themselves (self) and including their callees (total), and perf's counters.

    .venv/bin/python tools/profile_summary.py var/bench/profile-before [--top 12]
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import Counter
from pathlib import Path

_LOC = re.compile(r"\s*\((?P<where>[^()]*)\)\s*$")


def short(frame: str) -> str:
    """`put (softhand/bus.py:301)` -> `put (bus.py)`; a Rust symbol -> its last path segments."""
    m = _LOC.search(frame)
    name = frame[:m.start()] if m else frame
    where = m.group("where") if m else ""
    where = where.rsplit("/", 1)[-1].split(":", 1)[0]
    if "::" in name:  # demangled Rust: keep crate::...::fn, without generics
        name = re.sub(r"<[^<>]*>", "", name)
        parts = [p for p in name.split("::") if p and not p.startswith("{{")]
        name = "::".join(parts[-3:])
    return f"{name} ({where})" if where else name


def read(path: Path):
    """Collapsed stacks -> (samples per thread, self counts, total counts, total samples)."""
    threads, selfc, totalc = Counter(), Counter(), Counter()
    n = 0
    for line in path.read_text(errors="replace").splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        c = int(count)
        frames = stack.split(";")
        thread = frames[0] if frames[0].startswith(("thread", "process")) else "?"
        body = frames[1:] if thread != "?" else frames
        if thread.startswith("process") and len(body) > 0 and body[0].startswith("thread"):
            thread, body = body[0], body[1:]
        threads[re.sub(r"\s*\(0x[0-9a-f]+\)", "", thread)] += c
        n += c
        if body:
            selfc[short(body[-1])] += c
            for f in set(map(short, body)):
                totalc[f] += c
    return threads, selfc, totalc, n


def summarize(path: Path, top: int) -> str:
    threads, selfc, totalc, n = read(path)
    if not n:
        return f"### {path.stem}\n(no samples)\n"
    out = [f"### {path.stem}: {n} samples"]
    out.append("threads: " + ", ".join(f"{t} {100 * c / n:.0f} %" for t, c in threads.most_common(6)))
    perf = path.with_suffix(".perf")
    if perf.exists():
        vals = {}
        for line in perf.read_text().splitlines():
            parts = line.split(",")
            if len(parts) > 2 and parts[0].replace(".", "", 1).isdigit():
                vals[parts[2]] = float(parts[0])
        if vals:
            out.append("perf: " + ", ".join(f"{k} {v:g}" for k, v in vals.items()))
    out.append("")
    out.append("| self % | frame | | total % | frame |")
    out.append("|---|---|---|---|---|")
    s, t = selfc.most_common(top), totalc.most_common(top)
    for i in range(top):
        a = f"{100 * s[i][1] / n:.1f} | {s[i][0]}" if i < len(s) else " | "
        b = f"{100 * t[i][1] / n:.1f} | {t[i][0]}" if i < len(t) else " | "
        out.append(f"| {a} | | {b} |")
    return "\n".join(out) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dir")
    ap.add_argument("--top", type=int, default=12)
    a = ap.parse_args()
    files = sorted(Path(a.dir).glob("*.txt"))
    if not files:
        print(f"no py-spy profiles in {a.dir}", file=sys.stderr)
        return 1
    for f in files:
        print(summarize(f, a.top))
    return 0


if __name__ == "__main__":
    sys.exit(main())
