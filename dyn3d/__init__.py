"""dyn3d: the Dyn-3D benchmark and Kinematic-GSPO as a PyTorch library.

Subpackages (import direction points down only):

* :mod:`dyn3d.rl` and :mod:`dyn3d.bench` -- rewards, GSPO trainer; scenes, questions, evaluation
* :mod:`dyn3d.models` -- VLM adapters shared by ``bench`` and ``rl``
* :mod:`dyn3d.render` -- differentiable 3D Gaussian Splatting rasterizer (CPU and CUDA)
* :mod:`dyn3d.geometry` -- SE(3) ops, kinematics, keyframe samplers, trajectories, cameras
"""

__version__ = "0.1.0"
