"""Choices an experiment makes from its config: the gain profiles to run."""

from __future__ import annotations

from softhand.experiment_config import ExperimentConfig

from .client import Supervisor


def profiles_to_run(sup: Supervisor, cfg: ExperimentConfig) -> list[str]:
    """--gains NAME: just that; none: the hand's profile and the paper's (side by side)."""
    if cfg.gains:
        return [cfg.gains]
    own = sup.cfg.control.profile
    return [own] + (["paper"] if own != "paper" and "paper" in sup.cfg.control.profiles else [])
