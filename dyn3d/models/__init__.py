"""dyn3d.models."""
