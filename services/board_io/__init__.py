"""board-io service."""
