"""The "Adaptive grasp" block of docs/results.md from two safe-grasp runs (adaptive, fixed set-points).

    python tools/adaptive_report.py ADAPTIVE/results.json FIXED/results.json [more FIXED ...]
    python tools/adaptive_report.py --loop ADAPTIVE.json FIXED.json [...]     # tools/grasp_loop.py --json files

`safe-grasp --policy both` puts both in one results.json (metrics.adaptive_versus); this joins two
runs made apart (e.g. 20 adaptive grasps per object and the fixed set-points at 10 per cell, the same
seed, so trial k is the same cup in both). Every word comes from softhand's tables
(tables.adaptive_versus: the 95 % Wilson intervals), nothing is written by hand.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from softhand_services.supervisor import adaptive_tables as AT
from softhand_services.supervisor import tables as T


def block(adaptive_doc: dict, fixed_docs: list[dict]) -> str:
    ma = adaptive_doc["metrics"]
    fixed_rows = [r for d in fixed_docs for r in d["metrics"].get("table", [])]
    v = AT.adaptive_versus(ma["adaptive"], fixed_rows)
    o = ma.get("options", {})
    fo = [d["metrics"].get("options", {}) for d in fixed_docs]
    L = [f"Adaptive: {o.get('trials')} grasps per object, seed {adaptive_doc.get('seed')}, profile "
         f"{ma.get('sim_profile')}; fixed set-points "
         + ", ".join(f"{'/'.join(T.fmt_force(f) for f in x.get('forces', []))} N at {x.get('trials')} per cell, seed "
                     f"{d.get('seed')}" for x, d in zip(fo, fixed_docs)) + ".", "",
         AT.adaptive_markdown(ma["adaptive"]), "", AT.adaptive_versus_markdown(v)]
    return "\n".join(L)


def loop_trials(rows: list[dict], controller: str) -> list[T.Trial]:
    """tools/grasp_loop.py --json rows as safe-grasp Trials (the same outcome fields)."""
    return [T.Trial(r["object"], float(r["final_force_n"]), int(r["trial"]), int(r["trial_seed"]), controller=controller,
                    dropped=bool(r["dropped"]), deformed=bool(r["deformed"]), broken=bool(r["broken"]), lifted=True,
                    max_squeeze_n=float(r["max_squeeze_n"]), slip_mm=float(r["slip_mm"])) for r in rows]


def loop_block(adaptive_rows: list[dict], fixed_rows: list[list[dict]]) -> str:
    ad = loop_trials(adaptive_rows, "adaptive")
    fx = [t for rows in fixed_rows for t in loop_trials(rows, "force")]
    objs = list(dict.fromkeys(t.object for t in ad))
    a = AT.adaptive_rows(ad, objs)
    v = AT.adaptive_versus(a, T.outcome_table(fx, objs))
    return "\n".join([AT.adaptive_markdown(a), "", AT.adaptive_versus_markdown(v)])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    loop = bool(argv) and argv[0] == "--loop"
    argv = argv[1:] if loop else argv
    if len(argv) < 2:
        print(__doc__)
        return 2
    docs = [json.loads(Path(p).read_text()) for p in argv]
    print(loop_block(docs[0], docs[1:]) if loop else block(docs[0], docs[1:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
