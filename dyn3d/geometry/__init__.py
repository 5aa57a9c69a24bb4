"""dyn3d.geometry."""
