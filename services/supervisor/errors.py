"""What stops an experiment: services missing on the bus, or the operator's Ctrl-C."""

from __future__ import annotations

from collections.abc import Iterable


class MissingServices(RuntimeError):
    """Some services the experiment needs are not alive on the bus."""

    def __init__(self, missing: Iterable[str], endpoint: str = "", hand: str = "", hint: str = ""):
        self.missing = sorted(set(missing))
        where = f" on {endpoint} (hand {hand})" if endpoint else ""
        hint = hint or ("start them with `softhand up` (add --sim for the simulated hand), "
                        "or run the experiment with --sim")
        super().__init__(f"services not running{where}: {', '.join(self.missing)}; {hint}")


class Interrupted(KeyboardInterrupt):
    """The operator pressed Ctrl-C (or the process got SIGTERM) during an experiment."""
