"""dyn3d.render."""
