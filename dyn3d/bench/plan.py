"""The question plan of a build, without rendering: ``dyn3d bench build --plan-only``.

The proportions of a profile (:mod:`dyn3d.bench.profiles`) are a function of the trajectories and the
per-video metadata, not of the pixels, so they can be checked on many scenes in about a second per
scene: :func:`plan_questions` makes each scene's trajectories (the build's own
``_default_trajectories``, the profile's durations included), the SE(3)-FPS keyframes (pose-only),
the metadata (visibility by the 8-corner rule, distances, directions) and the questions, then
applies the profile's balancing as the merge would.

* **B16** (occlusion) reads the rendered expected depth at each object's projected centroid in the
  first and last keyframe. The plan casts that one ray per object against the scene mesh instead
  (:func:`mesh_depths`, Möller–Trumbore, the first hit's camera z): the splat's surfaces lie on the
  mesh, so the plan's B16 is the build's except near an occluder's silhouette, where a Gaussian's
  blended depth and the mesh's disagree (``plan_b16=False`` leaves B16 out, as the plan did before).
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

__all__ = ["mesh_depths", "plan_questions", "plan_scene", "write_plan"]

_SYNTHETIC_MARKER = "synthetic_room.json"
#: rays × triangles per Möller–Trumbore block (about 100 MB of float64 temporaries)
_BLOCK = 1 << 21
#: the near distance of the visibility rule and of the build's depth lookup (metadata.py)
_MIN_DEPTH = 0.05


def mesh_depths(vertices: Any, faces: Any, origins: Any, directions: Any, eps: float = 1e-9) -> Any:
    """Distance parameter ``t`` of each ray's first hit on a triangle mesh (``inf`` for a miss).

    A ray is ``origin + t · direction`` with ``t > eps``; with a camera-frame direction of z = 1
    (``K⁻¹ [u, v, 1]``) ``t`` is the hit's camera z, the quantity a rendered expected-depth map holds.
    Möller–Trumbore over all triangles in blocks of :data:`_BLOCK` ray-triangle pairs, two-sided
    (a room's walls are seen from inside).

    Example:
        >>> import numpy as np
        >>> V = np.array([[-1.0, -1, 2], [1, -1, 2], [0, 1, 2]])  # a triangle in the plane z = 2
        >>> mesh_depths(V, [[0, 1, 2]], [[0, 0, 0], [5, 5, 0]], [[0, 0, 1], [0, 0, 1]]).tolist()
        [2.0, inf]
    """
    import numpy as np

    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    O = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    D = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    best = np.full(len(O), np.inf)
    if not len(O) or not len(F):
        return best
    v0 = V[F[:, 0]]
    e1, e2 = V[F[:, 1]] - v0, V[F[:, 2]] - v0
    step = max(1, _BLOCK // len(O))
    for s in range(0, len(F), step):
        a0, a1, a2 = v0[s:s + step][None], e1[s:s + step][None], e2[s:s + step][None]  # [1, T, 3]
        p = np.cross(D[:, None], a2)  # [R, T, 3]
        det = np.einsum("rtk,rtk->rt", p, np.broadcast_to(a1, p.shape))
        ok = np.abs(det) > 1e-12
        inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
        tv = O[:, None] - a0
        u = np.einsum("rtk,rtk->rt", tv, p) * inv
        q = np.cross(tv, np.broadcast_to(a1, tv.shape))
        v = np.einsum("rk,rtk->rt", D, q) * inv
        t = np.einsum("rtk,rtk->rt", q, np.broadcast_to(a2, q.shape)) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > eps)
        best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
    return best


def _add_mesh_depths(meta: dict[str, Any], c2w: Any, K: Any, vertices: Any, faces: Any) -> None:
    """Set ``rendered_depth_m`` of every object at the first and last keyframe (the frames B16 asks
    about) from the mesh, as :func:`dyn3d.bench.metadata.build_metadata` sets it from a depth map:
    the pixel of the projected centroid, None when the centroid is behind the camera or off the image."""
    import numpy as np

    kf = meta["keyframes"]["indices"]
    W, H = int(meta["width"]), int(meta["height"])
    frames = sorted({int(kf[0]), int(kf[-1])})
    entries, origins, dirs = [], [], []
    for f in frames:
        R, c = np.asarray(c2w[f][:3, :3], dtype=np.float64), np.asarray(c2w[f][:3, 3], dtype=np.float64)
        for o in meta["objects"]:
            e = next((p for p in o["per_keyframe"] if int(p["frame_index"]) == f), None)
            if e is None:
                continue
            x, y, z = (float(v) for v in e["cam_xyz"])
            e["rendered_depth_m"] = None
            if z <= _MIN_DEPTH:
                continue
            u, v = K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]
            if not (0.0 <= u < W and 0.0 <= v < H):
                continue
            # the centre of the pixel the build reads (``depth[int(v), int(u)]``)
            d_cam = np.array([(int(u) + 0.5 - K[0, 2]) / K[0, 0], (int(v) + 0.5 - K[1, 2]) / K[1, 1], 1.0])
            entries.append(e)
            origins.append(c)
            dirs.append(R @ d_cam)
    if entries:
        t = mesh_depths(vertices, faces, origins, dirs)
        for e, d in zip(entries, t, strict=True):
            e["rendered_depth_m"] = round(float(d), 6) if np.isfinite(d) else None


def plan_scene(
    scene_dir: str | Path, config: BuildConfig | None = None,
    trajectory_fn: Callable[[Any, BuildConfig], Mapping[str, Any]] | None = None, *, plan_b16: bool = True,
) -> list[dict[str, Any]]:
    """One scene's planned question rows (benchmark and extra types), before balancing.

    ``trajectory_fn`` is :func:`dyn3d.bench.build.build_scene`'s (default the paper's five videos);
    ``plan_b16`` plans B16 from mesh depths (:func:`mesh_depths`)."""
    import numpy as np
    import torch

    from dyn3d.bench.metadata import build_metadata
    from dyn3d.bench.scene_inputs import open_scene
    from dyn3d.geometry import BUILTIN_SAMPLERS

    cfg = config or BuildConfig()
    scene_dir = Path(scene_dir)
    scene, embedded = open_scene(scene_dir)  # a ScanNet++ scene, an embedded room or a capture
    W, H = cfg.resolution(embedded)
    if cfg.width is None and hasattr(scene, "render_size"):  # a capture: its own aspect ratio, as the build
        W, H = scene.render_size(max(W, H))
    K = np.asarray(scene.intrinsics.scaled(W, H).K, dtype=np.float64)
    trajs = {k: np.asarray(v, dtype=np.float64)
             for k, v in (trajectory_fn(scene, cfg) if trajectory_fn else _default_trajectories(scene, cfg)).items()}
    names = [n for n in (cfg.trajectories or tuple(trajs)) if n in trajs]
    sampler = cfg.frame_sets.get(DEFAULT_FRAME_SET, BUILTIN_SAMPLERS[DEFAULT_FRAME_SET])
    qcfg = cfg.question_config()
    metas = []
    mesh = None
    # only then read the mesh (a capture has none, and no objects to ask B16 about)
    if plan_b16 and "B16" in qcfg.types and qcfg.cap("B16") > 0 and getattr(scene, "mesh_path", None) is not None:
        m = scene.mesh
        mesh = (np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))
    for name in names:
        c2w = torch.as_tensor(trajs[name])
        kf = [int(i) for i in sampler(c2w, cfg.k)]
        ttype = name if name in TRAJECTORY_NAMES else ("rig" if name.startswith("rig_") else name)
        metas.append(build_metadata(scene, name, c2w, fps=cfg.fps, width=W, height=H, K=K, trajectory_type=ttype,
                                    keyframe_indices=kf, sampler=DEFAULT_FRAME_SET, alpha=cfg.alpha,
                                    include_poses=False))
        if mesh is not None:
            _add_mesh_depths(metas[-1], trajs[name], K, *mesh)
    return generate_scene_questions(metas, qcfg)


def plan_questions(
    scenes: Iterable[str | Path], config: BuildConfig | None = None, *, progress: bool = True,
    trajectory_fn: Callable[[Any, BuildConfig], Mapping[str, Any]] | None = None, plan_b16: bool = True,
) -> dict[str, Any]:
    """The question plan of a build of ``scenes`` with ``config`` (its profile included); B16 from
    mesh depths unless ``plan_b16`` is False.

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
        got = plan_scene(d, cfg, trajectory_fn, plan_b16=plan_b16)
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
    stats["b16_from_mesh"] = plan_b16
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
    b16 = "B16 from mesh depths" if stats.get("b16_from_mesh") else "B16 left out"
    md = md.replace("# Dyn-3D build statistics", f"# Dyn-3D question plan (no rendering: {b16}, the flow set "
                    "left out)", 1)
    atomic_write_text(pm, md)
    return pj, pm
