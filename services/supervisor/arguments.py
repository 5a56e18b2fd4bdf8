"""Parsers of experiment arguments: finger lists, float lists, the gain profiles to run."""

from __future__ import annotations

from softhand import contract as C

from .client import Supervisor


def fingers_arg(text, default=(1, 2, 3)) -> list[int]:
    if not text:
        return list(default)
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        i = int(part)
        if i not in C.FINGERS:
            raise ValueError(f"finger {i} is not one of {C.FINGERS}")
        out.append(i)
    return out


def floats_arg(text, default) -> list[float]:
    if not text:
        return list(default)
    return [float(x) for x in str(text).split(",") if x.strip()]


def profiles_to_run(sup: Supervisor, args) -> list[str]:
    """--gains NAME: just that; none: the hand's profile and the paper's (side by side)."""
    if getattr(args, "gains", None):
        return [args.gains]
    own = sup.cfg.control.profile
    return [own] + (["paper"] if own != "paper" and "paper" in sup.cfg.control.profiles else [])
