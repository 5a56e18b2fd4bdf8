"""hand-core: the co-located control chain (docs/decisions/0025)."""
