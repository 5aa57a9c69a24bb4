"""dyn3d.bench."""
