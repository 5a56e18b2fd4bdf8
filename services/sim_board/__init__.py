"""sim-board service."""
