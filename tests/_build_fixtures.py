"""Tiny build fixtures: embedded rooms and short trajectories so that build tests stay fast."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dyn3d.bench.build import BuildConfig

#: low resolution, few frames: a build of one room takes a few seconds on 2 cores
TINY = dict(width=48, height=32, trajectories=("smooth", "rotation"), flow_max_side=48)


def tiny_config(**kw) -> BuildConfig:
    return BuildConfig(**{**TINY, **kw})


def short_trajectories(scene, cfg) -> dict[str, np.ndarray]:
    """A 20-frame straight walk between two capture poses and a 16-frame spin at the room centre
    (16 steps of 22.5°, as :func:`dyn3d.geometry.rotation_in_place` spaces them: the last view is
    not the first, and QC rejects a spin that repeats it).

    Used instead of :func:`dyn3d.geometry.counterfactual_trajectories` so that the build tests do not
    depend on the full-length (150–900 frame) trajectories.
    """
    cap = np.asarray(scene.capture_c2w, dtype=np.float64)
    a, b = cap[0, :3, 3], cap[len(cap) // 3, :3, 3]
    n = 20
    smooth = np.tile(cap[0], (n, 1, 1))
    smooth[:, :3, 3] = a + (b - a) * np.linspace(0, 1, n)[:, None]
    m = 16
    centre = 0.5 * (scene.bounds[0] + scene.bounds[1]) + np.array([0.0, 0.0, 0.1])
    centre[2] = 1.3
    rot = np.tile(np.eye(4), (m, 1, 1))
    for i in range(m):
        psi = 2 * np.pi * i / m
        rot[i, :3, 0] = (np.sin(psi), -np.cos(psi), 0.0)
        rot[i, :3, 1] = (0.0, 0.0, -1.0)
        rot[i, :3, 2] = (np.cos(psi), np.sin(psi), 0.0)
        rot[i, :3, 3] = centre
    return {"smooth": smooth, "rotation": rot}


def make_rooms(root: Path, seeds=(0, 1), num_gaussians: int = 3000) -> list[Path]:
    from dyn3d.scenes import make_room

    root.mkdir(parents=True, exist_ok=True)
    return [make_room(s, root, num_gaussians=num_gaussians) for s in seeds]
