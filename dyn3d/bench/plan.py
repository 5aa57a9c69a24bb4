"""The question plan of a build, without rendering: ``dyn3d bench build --plan-only``.

The proportions of a profile (:mod:`dyn3d.bench.profiles`) are a function of the trajectories and the
per-video metadata, not of the pixels, so they can be checked on many scenes in seconds per scene:
:func:`plan_questions` makes each scene's trajectories (the build's own
``_default_trajectories``, the profile's durations included), the SE(3)-FPS keyframes (pose-only),
the metadata (visibility by the 8-corner rule, distances, directions) and the questions, then
applies the profile's balancing as the merge would. Two things need renders and are left out:

* **B16** (occlusion) reads the rendered expected depth, so the plan has no B16 question (a real
  build adds up to ``max_per_video["B16"]`` per video);
* image-based frame sets (the flow proxy) are not sampled; the plan is the SE(3)-FPS question set.

:func:`write_plan` writes ``plan.json`` (the statistics of :func:`dyn3d.bench.stats.compute_stats`)
and ``plan.md`` (the same layout as ``stats.md``, headed as a plan) into the output folder.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from dyn3d.bench.build import BuildConfig, _default_trajectories, discover_scenes
from dyn3d.bench.profiles import balance_rows, get_profile
from dyn3d.bench.questions import EXTRA_TYPES, generate_scene_questions
from dyn3d.io.atomic import atomic_write_text
from dyn3d.spec import DEFAULT_FRAME_SET, TRAJECTORY_NAMES

__all__ = ["plan_questions", "plan_scene", "write_plan"]

_SYNTHETIC_MARKER = "synthetic_room.json"


def plan_scene(
    scene_dir: str | Path, config: BuildConfig | None = None,
    trajectory_fn: Callable[[Any, BuildConfig], Mapping[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """One scene's planned question rows (benchmark and extra types), before balancing.

    ``trajectory_fn`` is :func:`dyn3d.bench.build.build_scene`'s (default the paper's five videos)."""
    import numpy as np
    import torch

    from dyn3d.bench.metadata import build_metadata
    from dyn3d.geometry import BUILTIN_SAMPLERS
    from dyn3d.scenes import load_scene

    cfg = config or BuildConfig()
    scene_dir = Path(scene_dir)
    scene = load_scene(scene_dir)
    W, H = cfg.resolution((scene_dir / _SYNTHETIC_MARKER).is_file())
    K = np.asarray(scene.intrinsics.scaled(W, H).K, dtype=np.float64)
    trajs = {k: np.asarray(v, dtype=np.float64)
             for k, v in (trajectory_fn(scene, cfg) if trajectory_fn else _default_trajectories(scene, cfg)).items()}
    names = [n for n in (cfg.trajectories or tuple(trajs)) if n in trajs]
    sampler = cfg.frame_sets.get(DEFAULT_FRAME_SET, BUILTIN_SAMPLERS[DEFAULT_FRAME_SET])
    metas = []
    for name in names:
        c2w = torch.as_tensor(trajs[name])
        kf = [int(i) for i in sampler(c2w, cfg.k)]
        ttype = name if name in TRAJECTORY_NAMES else ("rig" if name.startswith("rig_") else name)
        metas.append(build_metadata(scene, name, c2w, fps=cfg.fps, width=W, height=H, K=K, trajectory_type=ttype,
                                    keyframe_indices=kf, sampler=DEFAULT_FRAME_SET, alpha=cfg.alpha))
    return generate_scene_questions(metas, cfg.question_config())


def plan_questions(
    scenes: Iterable[str | Path], config: BuildConfig | None = None, *, progress: bool = True,
    trajectory_fn: Callable[[Any, BuildConfig], Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """The question plan of a build of ``scenes`` with ``config`` (its profile included).

    Returns:
        ``{"rows": benchmark rows after the profile's balancing, "extra_rows": …, "stats": the
        statistics (with "balance" when the profile balances), "planned": True}``.

    Example:
        >>> plan_questions([], progress=False)["stats"]["num_questions"]
        0
    """
    from tqdm.auto import tqdm

    from dyn3d.bench.stats import compute_stats

    cfg = config or BuildConfig()
    scenes = list(scenes)
    dirs = discover_scenes(scenes) if scenes else []
    rows: list[dict[str, Any]] = []
    extra: list[dict[str, Any]] = []
    for d in tqdm(dirs, desc="bench plan", disable=not progress):
        got = plan_scene(d, cfg, trajectory_fn)
        rows += [r for r in got if r["type_id"] not in EXTRA_TYPES]
        extra += [r for r in got if r["type_id"] in EXTRA_TYPES]
    prof = get_profile(cfg.profile)
    balance = None
    if prof.max_answer_share is not None and rows:
        before = len(rows)
        rows, dropped = balance_rows(rows, prof.max_answer_share, min_group=prof.min_group, halves=True)  # type: ignore[assignment]
        balance = {"max_answer_share": prof.max_answer_share, "before": before, "dropped": dropped,
                   "dropped_total": before - len(rows)}
    stats = compute_stats(rows, extra_rows=extra) if rows else {"num_questions": 0}
    stats["profile"] = prof.name
    stats["planned"] = True
    if balance is not None:
        stats["balance"] = balance
    return {"rows": rows, "extra_rows": extra, "stats": stats, "planned": True}


def write_plan(plan: Mapping[str, Any], out: str | Path) -> tuple[Path, Path]:
    """Write ``plan.json`` and ``plan.md`` (``stats.md``'s layout, headed as a plan) into ``out``."""
    from dyn3d.bench.stats import stats_markdown

    out = Path(out)
    pj, pm = out / "plan.json", out / "plan.md"
    stats = plan["stats"]
    atomic_write_text(pj, json.dumps(stats, indent=1) + "\n")
    md = stats_markdown(stats) if stats.get("num_questions") else "# Dyn-3D question plan\n\nNo question.\n"
    md = md.replace("# Dyn-3D build statistics", "# Dyn-3D question plan (no rendering: B16 and the flow set "
                    "are left out)", 1)
    atomic_write_text(pm, md)
    return pj, pm
