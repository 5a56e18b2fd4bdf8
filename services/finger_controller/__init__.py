"""finger-controller service."""
