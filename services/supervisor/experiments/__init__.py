"""experiments service."""
