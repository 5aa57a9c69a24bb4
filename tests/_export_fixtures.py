"""A one-room tiny build shared by the export tests (48×32 px, one 20-frame walk, a few seconds)."""

from __future__ import annotations

from pathlib import Path

import _build_fixtures as BF

from dyn3d.bench.build import build


def _trajectories(scene, cfg):
    # the straight walk only: its questions cover all three dimensions, and one video keeps it fast
    return {"smooth": BF.short_trajectories(scene, cfg)["smooth"]}


def tiny_bench(root: Path, name: str = "dyn3d_bench") -> Path:
    """Build one embedded room into ``root / name`` and return that folder."""
    rooms = BF.make_rooms(root / "rooms", seeds=(0,), num_gaussians=2000)
    out = root / name
    cfg = BF.tiny_config(trajectories=("smooth",))
    rep = build(rooms, out, cfg, trajectory_fn=_trajectories, progress=False)
    assert rep.built == ["synth_00000"] and not rep.failed, rep.failed
    return out
