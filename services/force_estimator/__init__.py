"""force-estimator service."""
