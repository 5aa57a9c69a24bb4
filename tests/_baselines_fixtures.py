"""A built benchmark with a rotation and a translation video (B4 and B5) for the baseline tests.

One embedded room, three short videos at 48×32: ``smooth`` and ``translation`` walk the same
straight line between two capture poses, ``rotation`` spins in place through 360·(m−1)/m degrees
(a whole turn would put the first and last views on top of each other, which QC refuses). About a
minute on 2 shared cores, built once per session.
"""

from __future__ import annotations

from pathlib import Path

import _build_fixtures as bf
import numpy as np

_CACHE: dict[str, Path] = {}


def trap_trajectories(scene, cfg) -> dict[str, np.ndarray]:
    t = bf.short_trajectories(scene, cfg)
    rot = t["rotation"]
    m = len(rot)
    for i in range(m):
        psi = 2 * np.pi * i / m
        rot[i, :3, 0] = (np.sin(psi), -np.cos(psi), 0.0)
        rot[i, :3, 2] = (np.cos(psi), np.sin(psi), 0.0)
    t["translation"] = t["smooth"].copy()
    return t


def built_trap_benchmark(tmp_path_factory) -> Path:
    if "bench" not in _CACHE:
        from dyn3d.bench.build import build

        tmp = tmp_path_factory.mktemp("trap_bench")
        rooms = bf.make_rooms(tmp / "rooms", seeds=(0,))
        # profile "all": every question is kept (the default "paper" profile subsamples B4 and B5)
        cfg = bf.tiny_config(trajectories=("smooth", "rotation", "translation"), profile="all")
        report = build(rooms, tmp / "out", cfg, trajectory_fn=trap_trajectories, progress=False)
        assert not report.failed, report.failed
        _CACHE["bench"] = tmp / "out"
    return _CACHE["bench"]
