"""dyn3d: the Dyn-3D benchmark and Kinematic-GSPO as a PyTorch library.

Layers, lowest first; a module imports only its own layer and those below it
(``docs/architecture.md``, checked by ``tests/test_layers.py``):

* :mod:`dyn3d.spec` -- the shared constants: motion fields, bin edges, Δd buckets, letters, sectors
* :mod:`dyn3d.io` -- file formats: atomic writes, JSON Lines, PLY, pose files, video frames
* :mod:`dyn3d.geometry`, :mod:`dyn3d.render` -- SE(3), kinematics, samplers, trajectories; the
  differentiable 3D Gaussian Splatting rasterizer (CPU and CUDA)
* :mod:`dyn3d.scenes` -- ScanNet++ scenes and embedded synthetic rooms
* :mod:`dyn3d.bench` -- the benchmark build: metadata, questions B1–B19, QC, statistics, export
* :mod:`dyn3d.models` -- the VLM contract (:class:`~dyn3d.models.HFPolicy`) and adapters
* :mod:`dyn3d.eval` -- evaluation, answer parsing, reports, baselines, VSI-Bench
* :mod:`dyn3d.rl` -- response parsing, rewards, GSPO loss, the trainers
* apps -- :mod:`dyn3d.cli`, :mod:`dyn3d.experiments`, :mod:`dyn3d.demo`, :mod:`dyn3d.plots`
"""

__version__ = "0.1.0"
