"""dyn3d.rl."""
