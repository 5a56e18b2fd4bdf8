"""supervisor service."""
