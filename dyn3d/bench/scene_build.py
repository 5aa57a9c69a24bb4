"""One scene of the benchmark build: trajectories, frames, metadata, questions, QC, scene files.

:func:`build_scene` is the per-scene pipeline of :func:`dyn3d.bench.build.build` (the steps and the
output layout are in that module's docstring). The per-video work (frame sets, renders, frame
files) is :func:`dyn3d.bench.video_frames.render_video_frames`, run for ``BuildConfig.workers``
videos at once; poses, metadata, questions and QC follow here, in the order of the videos, so the
outputs do not depend on the number of workers.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dyn3d.bench.build_config import (
    BUILD_VERSION,
    EMBEDDED_FLOW_MAX_CANDIDATES,
    EMBEDDED_FLOW_MAX_SIDE,
    FLOW_MAX_CANDIDATES,
    FLOW_MAX_SIDE,
    BuildConfig,
)
from dyn3d.bench.frame_sets import scene_samplers
from dyn3d.bench.profiles import get_profile, scene_frames, scene_translation_view
from dyn3d.bench.questions import EXTRA_TYPES, generate_scene_questions
from dyn3d.bench.scene_inputs import open_scene, scene_inputs_digest
from dyn3d.bench.video_frames import (
    RenderSetup,
    VideoFrames,
    drop_video_outputs,
    render_video_frames,
)
from dyn3d.bench.workers import ordered_map, resolve_workers, worker_threads
from dyn3d.io.atomic import atomic_write_text
from dyn3d.io.jsonl import write_jsonl
from dyn3d.spec import DEFAULT_FRAME_SET, TRAJECTORY_NAMES

if TYPE_CHECKING:
    from dyn3d.geometry import FrameSampler

__all__ = ["build_scene", "default_trajectories"]

logger = logging.getLogger(__name__)


def default_trajectories(
    scene: Any, cfg: BuildConfig, infeasible: dict[str, str] | None = None
) -> dict[str, np.ndarray]:
    """The paper's five videos (+ rig videos); types without clearance are left out and their reasons
    put into ``infeasible`` (the build reports them per scene and type)."""
    from dyn3d.geometry import counterfactual_trajectories

    kw = dict(cfg.trajectory_kwargs)
    varied = scene_frames(get_profile(cfg.profile), scene.scene_id, cfg.seed)
    if varied and "frames" not in kw:  # the balanced profile: durations that do not name the type
        kw["frames"] = varied
    if "translation_view_offset" not in kw:
        kw["translation_view_offset"] = scene_translation_view(get_profile(cfg.profile), scene.scene_id, cfg.seed)
    defaults = getattr(scene, "trajectory_defaults", None)
    if defaults is not None:  # a capture: a rotation centre in free space, the splat's support for a mesh
        kw = {**defaults(), **kw}
    if "vertices" not in kw:
        try:  # exact scene depth along the translation direction (geometry.md §5.5)
            kw["vertices"] = np.asarray(scene.mesh.vertices, dtype=np.float64)
        except Exception:  # noqa: BLE001 - without a readable mesh the bounds' corners are used
            logger.warning("scene %s: mesh not readable, translation depth from the bounds", scene.scene_id)
    info: dict[str, Any] = {}
    out = counterfactual_trajectories(
        scene.capture_c2w, scene.bounds[0], scene.bounds[1], fps=cfg.fps, seed=cfg.seed, info=info, **kw
    )
    for name, why in info.get("infeasible", {}).items():
        out.pop(name, None)
        if infeasible is not None:
            infeasible[name] = why
    problems = getattr(scene, "trajectory_problems", None)
    for name, why in (problems(out, k=cfg.k) if problems is not None else {}).items():
        out.pop(name, None)  # a capture: the video leaves the splat's support
        if infeasible is not None:
            infeasible[name] = why
    if cfg.rig_trajectories:
        from dyn3d.geometry import embodied_trajectory

        for i in range(cfg.rig_trajectories):
            out[f"rig_{i}"], _ = embodied_trajectory(scene.bounds[0], scene.bounds[1], num_frames=cfg.rig_frames,
                                                     fps=cfg.fps, seed=cfg.seed + i)
    return {str(k): np.asarray(v.detach().cpu() if hasattr(v, "detach") else v, dtype=np.float64) for k, v in out.items()}



@dataclass
class _SceneVideos:
    """What the videos of one scene accumulate, in the order of the videos."""

    metas: list[dict[str, Any]] = field(default_factory=list)
    sets: dict[str, dict[str, list[int]]] = field(default_factory=dict)  # passing videos only
    keyframe_depths: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)  # SE(3)-FPS frames
    depths: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)  # every frame shown
    sheets: dict[str, list[tuple[int, np.ndarray]]] = field(default_factory=dict)
    set_metas: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)  # set -> video -> metadata
    render_failed: dict[str, str] = field(default_factory=dict)  # video -> why its frames failed QC
    clock: dict[str, float] = field(default_factory=lambda: dict.fromkeys(
        ("flow_proxy", "render", "write_frames", "metadata"), 0.0))
    counts: dict[str, int] = field(default_factory=lambda: {"rendered_full": 0, "rendered_low_res": 0})


def _render_setup(scene: Any, embedded: bool, scene_dir: Path, out: Path, cfg: BuildConfig) -> tuple[RenderSetup, float | None]:
    """The scene's Gaussians (registration-checked), render sizes and samplers; and the
    registration error (None when not checked)."""
    W, H = cfg.resolution(embedded)
    if cfg.width is None and hasattr(scene, "render_size"):  # a capture: its own aspect ratio
        W, H = scene.render_size(max(W, H))
    K = np.asarray(scene.intrinsics.scaled(W, H).K, dtype=np.float64)
    gaussians = scene.load_gaussians(device=cfg.device)
    reg_err = None
    # a capture has no mesh to register against (its cameras-see-the-splat check ran on load)
    if cfg.check_registration and getattr(scene, "mesh_path", None) is not None:
        from dyn3d.scenes import REGISTRATION_TOLERANCE_M, registration_error

        reg_err = registration_error(scene, gaussians)
        if not reg_err <= REGISTRATION_TOLERANCE_M:
            raise ValueError(
                f"{scene_dir}: Gaussians and mesh disagree (median distance {reg_err:.3f} m > "
                f"{REGISTRATION_TOLERANCE_M} m): wrong dataparser_transforms.json or axis convention?"
            )
    samplers = scene_samplers(cfg.frame_sets, alpha=cfg.alpha, flow_max_candidates=cfg.flow_max_candidates or (
        EMBEDDED_FLOW_MAX_CANDIDATES if embedded else FLOW_MAX_CANDIDATES))
    side = cfg.flow_max_side or (EMBEDDED_FLOW_MAX_SIDE if embedded else FLOW_MAX_SIDE)
    shrink = min(1.0, side / max(W, H))
    wl, hl = max(8, round(W * shrink)), max(8, round(H * shrink))
    Kl = np.asarray(scene.intrinsics.scaled(wl, hl).K, dtype=np.float64)
    # The embedded rooms' low-resolution pass holds 2-7 Gaussians per pixel, where GaussianScene's
    # rule picks 16-px tiles; 8-px tiles render it 1.6-2.3x faster (docs/benchmarks.md, issue 23).
    # Real scenes keep the rule (not measured there).
    low_tile = 8 if embedded else None
    setup = RenderSetup(gaussians, W, H, K, wl, hl, Kl, samplers, cfg.k, out, scene.scene_id, cfg.jpeg_quality,
                        low_tile)
    return setup, reg_err


def _scene_trajectories(
    scene: Any, scene_dir: Path, cfg: BuildConfig, trajectory_fn: Callable[[Any, BuildConfig], Mapping[str, Any]] | None,
) -> tuple[dict[str, np.ndarray], list[str], dict[str, str]]:
    """``(trajectories, names to build in order, {type: why it does not fit})``."""
    infeasible: dict[str, str] = {}
    trajs = dict(trajectory_fn(scene, cfg) if trajectory_fn else default_trajectories(scene, cfg, infeasible))
    infeasible = {k: v for k, v in infeasible.items() if k in (cfg.trajectories or tuple(infeasible))}
    for name, why in infeasible.items():
        logger.warning("scene %s: no %s video: %s", scene.scene_id, name, why)
    names = [n for n in (cfg.trajectories or tuple(trajs)) if n in trajs]
    names += [f"rig_{i}" for i in range(cfg.rig_trajectories) if f"rig_{i}" in trajs and f"rig_{i}" not in names]
    missing = [n for n in (cfg.trajectories or ()) if n not in trajs and n not in infeasible]
    if missing:
        raise ValueError(f"{scene_dir}: trajectory function returned no {missing} (got {sorted(trajs)})")
    if not names:
        raise ValueError(f"{scene_dir}: no trajectory type fits this scene: "
                         + "; ".join(f"{k}: {v}" for k, v in infeasible.items()))
    return trajs, names, infeasible


def _add_video(acc: _SceneVideos, v: VideoFrames, scene: Any, c2w: np.ndarray, setup: RenderSetup,
               cfg: BuildConfig, gen: dict[str, Any]) -> None:
    """Record one rendered video: its poses file and metadata (of every frame set), or, when its
    frames failed the render QC, the reason (and no files)."""
    import torch

    from dyn3d.bench.metadata import build_metadata, metadata_path, save_metadata
    from dyn3d.geometry import save_poses_json

    out, sid, name, sets = setup.out, setup.scene_id, v.name, v.sets
    for stage in ("flow_proxy", "render", "write_frames"):
        acc.clock[stage] += v.seconds.get(stage, 0.0)
    acc.counts["rendered_low_res"] += v.rendered_low_res
    acc.counts["rendered_full"] += len(v.union)
    if v.failure is not None:  # no questions about frames that show nothing; the other videos still count
        acc.render_failed[name] = v.failure
        logger.warning("scene %s: no %s video: QC failed: %s", sid, name, v.failure)
        drop_video_outputs(out, sid, name, setup.samplers)  # a rebuild leaves no stale frames of it
        return
    t0 = time.perf_counter()
    acc.sets[name] = sets  # only passing videos: every later step (and row) sees these
    depths = {i: v.depth[i] for i in sets[DEFAULT_FRAME_SET]}
    acc.depths[name] = v.depth
    acc.keyframe_depths[name] = depths
    acc.sheets[name] = v.keyframes_rgb
    W, H, K = setup.width, setup.height, setup.K
    pose_rel = f"{sid}_hq/video_{name}.json"
    ttype = name if name in TRAJECTORY_NAMES else ("rig" if name.startswith("rig_") else name)
    save_poses_json(out / "videos" / pose_rel, c2w, fps=cfg.fps, width=W, height=H,
                    intrinsics={"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]},
                    trajectory_type=ttype, generator=gen)
    meta = build_metadata(
        scene, name, torch.as_tensor(c2w), fps=cfg.fps, width=W, height=H, K=K, trajectory_type=ttype,
        keyframe_indices=sets[DEFAULT_FRAME_SET], sampler=DEFAULT_FRAME_SET, alpha=cfg.alpha, poses_file=pose_rel,
        generator={**gen, "parameters": {"frame_sets": sets}}, keyframe_depths=depths,
    )
    save_metadata(metadata_path(out / "metadata", sid, name), meta)
    acc.metas.append(meta)
    for set_name, idx in sets.items():  # the other sets' view: their frames, visibility, depth
        if set_name != DEFAULT_FRAME_SET:
            acc.set_metas.setdefault(set_name, {})[name] = build_metadata(
                scene, name, torch.as_tensor(c2w), fps=cfg.fps, width=W, height=H, K=K, trajectory_type=ttype,
                keyframe_indices=idx, sampler=set_name, alpha=None, poses_file=pose_rel,
                generator={**gen, "parameters": {"frame_sets": sets}},
                keyframe_depths={i: v.depth[i] for i in idx})
    acc.clock["metadata"] += time.perf_counter() - t0


def _scene_questions(acc: _SceneVideos, names: list[str], out: Path, sid: str, anno: Path, cfg: BuildConfig,
                     ) -> tuple[list[dict[str, Any]], dict[str, list[dict[str, Any]]]]:
    """The scene's questions (SE(3)-FPS frames) and every other set's, each QC-checked."""
    from dyn3d.bench.metadata import metadata_path
    from dyn3d.bench.qc import VideoEvidence, check_questions

    rows = generate_scene_questions(acc.metas, cfg.question_config(),
                                    sources=[str(metadata_path(out / "metadata", sid, m["trajectory_name"])) for m in acc.metas])
    for name in names:
        vrows = [r for r in rows if r["trajectory_name"] == name]
        for r in vrows:
            r["frame_sets"] = {k: list(v) for k, v in acc.sets[name].items()}
        ev = VideoEvidence.from_files(out / "videos" / f"{sid}_hq" / f"video_{name}.json", anno, acc.keyframe_depths[name])
        check_questions(vrows, ev, cfg.question_config())
    per_set = _frame_set_questions(rows, acc.set_metas, acc.sets, out, sid, anno, acc.depths, cfg)
    return rows, per_set


def _frame_set_questions(
    rows: list[dict[str, Any]], set_metas: Mapping[str, Mapping[str, dict[str, Any]]],
    sets_by_video: Mapping[str, Mapping[str, list[int]]], out: Path, sid: str, anno: Path,
    depths: Mapping[str, Mapping[int, np.ndarray]], cfg: BuildConfig,
) -> dict[str, list[dict[str, Any]]]:
    """Every non-SE(3)-FPS set's rows (:mod:`dyn3d.bench.questions.per_frame_set`), each checked by QC
    against the set's own frames and depth maps."""
    from dyn3d.bench.qc import VideoEvidence, check_questions
    from dyn3d.bench.questions.per_frame_set import frame_set_rows

    first = {name: int(s[DEFAULT_FRAME_SET][0]) for name, s in sets_by_video.items()}
    result: dict[str, list[dict[str, Any]]] = {}
    for set_name, by_traj in set_metas.items():
        names = list(by_traj)
        gen_rows = generate_scene_questions(
            [by_traj[n] for n in names], cfg.question_config(), sources=[f"{sid}/video_{n} ({set_name})" for n in names])
        srows = frame_set_rows(rows, gen_rows, by_traj, first)
        for name in names:
            vrows = [r for r in srows if r["trajectory_name"] == name]
            for r in vrows:
                r["frame_sets"] = {k: list(v) for k, v in sets_by_video[name].items()}
                r["qc"] = {"recomputed": False, "validation_passed": False}
            ev = VideoEvidence.from_files(out / "videos" / f"{sid}_hq" / f"video_{name}.json", anno, depths[name])
            check_questions(vrows, ev, cfg.question_config())
        result[set_name] = srows
    return result


def _write_scene_files(sdir: Path, rows: list[dict[str, Any]], per_set: Mapping[str, list[dict[str, Any]]],
                       done: dict[str, Any]) -> None:
    """``questions.jsonl``, ``extra_questions.jsonl``, the per-set pairs, and ``DONE.json`` last."""
    bench_rows = [r for r in rows if r["type_id"] not in EXTRA_TYPES]
    extra_rows = [r for r in rows if r["type_id"] in EXTRA_TYPES]
    write_jsonl(sdir / "questions.jsonl", bench_rows)
    write_jsonl(sdir / "extra_questions.jsonl", extra_rows)
    for set_name, srows in per_set.items():
        write_jsonl(sdir / f"questions_{set_name}.jsonl", (r for r in srows if r["type_id"] not in EXTRA_TYPES))
        write_jsonl(sdir / f"extra_questions_{set_name}.jsonl", (r for r in srows if r["type_id"] in EXTRA_TYPES))
    (sdir / "FAILED.json").unlink(missing_ok=True)
    done = {**done, "num_questions": len(bench_rows), "num_extra_questions": len(extra_rows)}
    atomic_write_text(sdir / "DONE.json", json.dumps(done, indent=1) + "\n")


def build_scene(
    scene_dir: str | Path,
    out: str | Path,
    config: BuildConfig | None = None,
    *,
    frame_sets: Mapping[str, FrameSampler] | None = None,
    trajectory_fn: Callable[[Any, BuildConfig], Mapping[str, Any]] | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Build one scene into ``out`` (see :mod:`dyn3d.bench.build`) and return its question rows.

    Args:
        scene_dir: a scene directory (ScanNet++ layout with a splatfacto run, or an embedded room).
        out: output root.
        config: :class:`~dyn3d.bench.build_config.BuildConfig` (its ``workers`` videos are
            rendered at once).
        frame_sets: ``{name: sampler}``, replacing ``config.frame_sets``.
        trajectory_fn: ``fn(scene, config) -> {name: c2w [N, 4, 4]}``; default the paper's five
            counterfactual trajectories (:func:`dyn3d.geometry.counterfactual_trajectories`). Use it
            for custom or robot-rig trajectories.
        progress: tqdm bars.

    Raises:
        dyn3d.bench.qc.QCError: an answer disagrees with the independent recomputation, or every
            video has a rendered frame that is entirely background or non-finite
            (:func:`~dyn3d.bench.qc.render_problems`). One such video alone is left out: its reason
            goes to ``DONE.json``'s ``skipped_trajectories`` and the scene's other videos are built.
    """
    from tqdm.auto import tqdm

    from dyn3d.bench.qc import QCError

    cfg = config or BuildConfig()
    if frame_sets is not None:
        cfg = dataclasses.replace(cfg, frame_sets=frame_sets)
    out, scene_dir = Path(out), Path(scene_dir)
    t_start = time.perf_counter()
    scene, embedded = open_scene(scene_dir)
    sid = scene.scene_id
    setup, reg_err = _render_setup(scene, embedded, scene_dir, out, cfg)
    trajs, names, infeasible = _scene_trajectories(scene, scene_dir, cfg, trajectory_fn)
    gen = {"name": "dyn3d.bench.build", "version": BUILD_VERSION, "seed": cfg.seed, "config_sha256": cfg.digest()}

    acc = _SceneVideos()
    workers = resolve_workers(cfg.workers, len(names))
    with worker_threads(workers), tqdm(total=len(names), desc=f"{sid}", leave=False, disable=not progress) as bar:
        for v in ordered_map(lambda n: render_video_frames(setup, n, trajs[n]), names, workers):
            _add_video(acc, v, scene, trajs[v.name], setup, cfg, gen)
            bar.update(1)
    if acc.render_failed:
        if not acc.metas:
            raise QCError(f"QC failed for every video of {sid}: "
                          + "; ".join(f"{k}: {v}" for k, v in acc.render_failed.items()))
        # the skip record of a type that does not fit (DONE.json, build_report.json): one mechanism
        infeasible.update({k: f"QC failed: {v}" for k, v in acc.render_failed.items()})
        names = [n for n in names if n not in acc.render_failed]
    t0 = time.perf_counter()
    anno = getattr(scene, "annotations_path", scene_dir / "scans" / "segments_anno.json")  # None: a capture
    rows, per_set = _scene_questions(acc, names, out, sid, anno, cfg)
    acc.clock["questions_and_qc"] = time.perf_counter() - t0
    if cfg.contact_sheets:
        from dyn3d.bench.stats import contact_sheet

        t0 = time.perf_counter()
        for name in names:
            contact_sheet(acc.sheets[name], out / "contact_sheets" / sid / f"video_{name}.png", title=f"{sid} / {name}")
        acc.clock["contact_sheets"] = time.perf_counter() - t0
    acc.clock["total_wall"] = time.perf_counter() - t_start
    done = {"scene_id": sid, "scene_dir": str(scene_dir), "config_sha256": cfg.digest(),
            "inputs_sha256": scene_inputs_digest(scene_dir), "skipped_trajectories": infeasible, "trajectories": names,
            "resolution": [setup.width, setup.height], "frame_sets": acc.sets, "rendered_frames": acc.counts,
            "profile": cfg.profile, "registration_error_m": None if reg_err is None else round(float(reg_err), 6),
            "workers": workers, "timings_s": {k: round(v, 3) for k, v in acc.clock.items()}}
    if getattr(scene, "skipped_types", None):  # a capture: the types it cannot answer, with reasons
        done["skipped_types"] = dict(scene.skipped_types)
        done["world"] = dict(scene.world)
    _write_scene_files(out / "scenes" / sid, rows, per_set, done)
    return rows
