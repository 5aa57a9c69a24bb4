"""The benchmark build: counterfactual videos, frame sets, metadata, questions and QC, per scene.

This module is the many-scene driver (resume, shards, rebuild detection, the output lock) and the
build's public face. Its parts live by concept: :mod:`dyn3d.bench.build_config` (options, report,
defaults), :mod:`dyn3d.bench.scene_inputs` (finding and opening scenes, input digests: the seam for
new scene sources), :mod:`dyn3d.bench.scene_build` (one scene), :mod:`dyn3d.bench.video_frames`
(one video's frame sets, renders and frame files), :mod:`dyn3d.bench.workers` (videos rendered side
by side without oversubscribing the cores), :mod:`dyn3d.bench.frame_sets` and
:mod:`dyn3d.bench.merge`.

For every scene directory (ScanNet++ layout + splatfacto run, or an embedded room of
:func:`dyn3d.scenes.make_room`):

1. load it (:func:`dyn3d.scenes.load_scene`) and its Gaussians;
2. make the five counterfactual trajectories (:func:`dyn3d.geometry.counterfactual_trajectories`):
   fast / smooth / slow on one path, rotation, translation;
3. per video choose the frame sets, one per :class:`~dyn3d.geometry.FrameSampler` of
   ``BuildConfig.frame_sets`` — by default SE(3)-FPS keyframes (k = 8, the benchmark's frames),
   uniform frames and the optical-flow proxy; an image-based sampler reads frames rendered in a
   low-resolution pass, only at its ``candidates(n)`` — and render **only** the union of the
   selected frames at full resolution, with the expected depth of the SE(3)-FPS keyframes for the
   occlusion questions (B16);
4. write frames and poses in the authors' layout, the metadata (:func:`dyn3d.bench.metadata.build_metadata`),
   then the questions (:mod:`dyn3d.bench.questions`) and check every answer with the independent
   recomputation of :mod:`dyn3d.bench.qc` — a disagreement fails the scene with the question ids;
5. mark the scene done. :func:`merge` collects all finished scenes into ``questions.jsonl`` and the
   statistics.

Output layout under ``out``::

    frames/<scene_id>/video_<traj>/frame_%04d.jpg      union of all frame sets (original frame index)
    frames_<set>/<scene_id>/video_<traj>/frame_%04d.jpg   one frame set per folder (hard links), for
                                                          tools that feed a whole folder (authors')
    videos/<scene_id>_hq/video_<traj>.json              poses of every frame (geometry.md §5.6)
    metadata/<scene_id>/video_<traj>.meta.json          per-video metadata (benchmark.md §3.2)
    contact_sheets/<scene_id>/video_<traj>.png          keyframes of each video
    scenes/<scene_id>/questions.jsonl                   this scene's benchmark questions (B1–B19)
    scenes/<scene_id>/extra_questions.jsonl             training-only types (appearance order, 4/3/2-way
                                                        relative direction, route turn)
    scenes/<scene_id>/questions_<set>.jsonl             the questions asked with another frame set's
                                                        frames (and extra_questions_<set>.jsonl)
    scenes/<scene_id>/DONE.json                         written last (counts, frame sets, stage timings);
                                                        a build skips scenes that have it
    scenes/<scene_id>/FAILED.json                       error of a failed scene (retried next time)
    questions.jsonl, extra_questions.jsonl, stats.md, stats.json, build_report.json   (merge)
    questions_<set>.jsonl, extra_questions_<set>.jsonl  one pair per built frame set (merge; the
                                                        se3fps pair repeats questions.jsonl)
    captures/<scene_id>/capture.json                    ``dyn3d bench build --captures``: the capture's
                                                        path and scale (a scene folder of the build;
                                                        docs/scenes.md §5)

Per-frame-set files (:mod:`dyn3d.bench.questions.per_frame_set`): the keyframe-dependent types
(B7, B8, B9, B10, B13, B15, B16, appearance order) are generated from the frames that set shows
and QC-checked against them; every other type keeps its SE(3)-FPS id and answer.

Scenes are independent: ``shard=(i, n)`` builds the scenes whose position in the sorted scene list is
``≡ i (mod n)``; shards can write into the same ``out`` (different scenes touch different files) and
:func:`merge` (``dyn3d bench merge``) combines them. An interrupted build resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import time
import traceback
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dyn3d.bench.build_config import (
    BUILD_VERSION,
    EMBEDDED_FLOW_MAX_CANDIDATES,
    EMBEDDED_FLOW_MAX_SIDE,
    EMBEDDED_RESOLUTION,
    FLOW_MAX_CANDIDATES,
    FLOW_MAX_SIDE,
    PAPER_RESOLUTION,
    BuildConfig,
    BuildReport,
)
from dyn3d.bench.frame_sets import parse_frame_sets
from dyn3d.bench.merge import merge
from dyn3d.bench.questions import EXTRA_TYPES
from dyn3d.bench.scene_build import build_scene, default_trajectories
from dyn3d.bench.scene_inputs import SCENE_INPUT_FILES, discover_scenes, scene_inputs_digest
from dyn3d.io.atomic import atomic_write_text
from dyn3d.io.lock import LOCK_NAME, exclusive_lock

if TYPE_CHECKING:  # geometry imports torch: the build imports it when it runs, not at import
    from dyn3d.geometry import FrameSampler

__all__ = [
    "BUILD_VERSION",
    "EMBEDDED_FLOW_MAX_CANDIDATES",
    "EMBEDDED_FLOW_MAX_SIDE",
    "FLOW_MAX_CANDIDATES",
    "EMBEDDED_RESOLUTION",
    "FLOW_MAX_SIDE",
    "PAPER_RESOLUTION",
    "SCENE_INPUT_FILES",
    "BuildConfig",
    "BuildReport",
    "build",
    "build_lock_name",
    "build_scene",
    "discover_scenes",
    "merge",
    "parse_frame_sets",
    "parse_shard",
    "scene_inputs_digest",
]

logger = logging.getLogger(__name__)

#: Kept under its old name for :mod:`dyn3d.bench.plan`.
_default_trajectories = default_trajectories


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` → ``(i, n)`` with ``0 <= i < n``.

    Example:
        >>> parse_shard("1/4")
        (1, 4)
    """
    try:
        i, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like i/n (e.g. 0/4), got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"--shard {text!r}: need 0 <= i < n")
    return i, n


def _done(out: Path, sid: str, digest: str, scene_dir: Path | None = None) -> bool | str:
    """True when the scene is done and current; False when not done; a reason string when it was
    done but its inputs changed since (it is then rebuilt)."""
    p = out / "scenes" / sid / "DONE.json"
    if not p.is_file():
        return False
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        return False
    if d.get("config_sha256") != digest:
        raise ValueError(
            f"{p}: scene {sid!r} was built with other options (config {d.get('config_sha256')} vs {digest}); "
            "use a new --out or delete that scene's folder to rebuild it"
        )
    if scene_dir is not None:
        now = scene_inputs_digest(scene_dir)
        if d.get("inputs_sha256") != now:
            return (f"inputs changed (inputs_sha256 {d.get('inputs_sha256')} -> {now}: mesh, annotations, "
                    "splat run or transforms)")
    return True


def _output_summary(out: Path, report: BuildReport) -> None:
    """Fill the whole-output fields of ``report`` from every ``scenes/*/DONE.json`` under ``out``."""
    report.num_questions = 0
    report.num_scenes = 0
    report.built_before = []
    for p in sorted((out / "scenes").glob("*/DONE.json")):
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            continue
        sid = p.parent.name
        report.num_scenes += 1
        report.num_questions += int(d.get("num_questions", 0))
        if sid not in report.built:
            report.built_before.append(sid)
        if d.get("skipped_trajectories"):
            report.skipped_trajectories[sid] = dict(d["skipped_trajectories"])
        if d.get("skipped_types"):
            report.skipped_types[sid] = dict(d["skipped_types"])


def build_lock_name(shard: tuple[int, int] = (0, 1)) -> str:
    """The lock file of one build process in OUT: one per shard, so the shards of one build run
    side by side while two runs of the same shard cannot.

    Example:
        >>> build_lock_name(), build_lock_name((1, 4))
        ('.dyn3d.lock', '.dyn3d-shard-1of4.lock')
    """
    i, n = shard
    return LOCK_NAME if n == 1 else f".dyn3d-shard-{i}of{n}.lock"


def _exclusive_build(func: Callable[..., BuildReport]) -> Callable[..., BuildReport]:
    """Hold OUT's lock for this shard (:func:`build_lock_name`) while ``func`` runs."""

    @functools.wraps(func)
    def run(scenes: Any, out: Any, config: Any = None, **kw: Any) -> BuildReport:
        with exclusive_lock(out, build_lock_name(tuple(kw.get("shard", (0, 1))))):
            return func(scenes, out, config, **kw)

    return run


@_exclusive_build
def build(
    scenes: Iterable[str | Path],
    out: str | Path,
    config: BuildConfig | None = None,
    *,
    shard: tuple[int, int] = (0, 1),
    frame_sets: Mapping[str, FrameSampler] | None = None,
    trajectory_fn: Callable[[Any, BuildConfig], Mapping[str, Any]] | None = None,
    progress: bool = True,
    merge_outputs: bool | None = None,
) -> BuildReport:
    """Build the benchmark for many scenes (resumable, shardable, one failure never stops the rest).

    Args:
        scenes: scene directories or folders of scene directories.
        out: output root (layout in the module docstring).
        config: :class:`BuildConfig`.
        shard: ``(i, n)``: build only the scenes at positions ≡ i (mod n) of the sorted list.
        frame_sets: ``{name: sampler}``, replacing ``config.frame_sets`` (see :class:`BuildConfig`).
        trajectory_fn: see :func:`build_scene`.
        progress: tqdm bars.
        merge_outputs: run :func:`merge` at the end; default only when ``n == 1``.

    Returns:
        A :class:`BuildReport` (also written to ``out/build_report.json``).
    """
    from tqdm.auto import tqdm

    cfg = config or BuildConfig()
    if frame_sets is not None:
        cfg = dataclasses.replace(cfg, frame_sets=frame_sets)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dirs = discover_scenes(scenes)
    i, n = shard
    mine = [d for j, d in enumerate(dirs) if j % n == i]
    report = BuildReport()
    digest = cfg.digest()
    for d in tqdm(mine, desc="bench build", disable=not progress):
        sid = d.name
        state = _done(out, sid, digest, d)
        if state is True:
            report.skipped.append(sid)
            continue
        if isinstance(state, str):
            logger.info("scene %s: %s; rebuilding", sid, state)
            report.rebuilt[sid] = state
            # not done any more: a failing rebuild must not leave the old outputs marked current
            (out / "scenes" / sid / "DONE.json").unlink()
        try:
            rows = build_scene(d, out, cfg, trajectory_fn=trajectory_fn, progress=progress)
        except Exception as exc:  # noqa: BLE001 - one failing scene must not stop the others
            msg = f"{type(exc).__name__}: {exc}"
            logger.error("scene %s failed: %s", sid, msg)
            report.failed[sid] = msg
            atomic_write_text(out / "scenes" / sid / "FAILED.json",
                          json.dumps({"scene_id": sid, "error": msg, "traceback": traceback.format_exc()}, indent=1))
            continue
        report.built.append(sid)
        report.num_questions_built += sum(1 for r in rows if r["type_id"] not in EXTRA_TYPES)
    report.seconds = round(time.perf_counter() - t0, 3)
    _output_summary(out, report)
    if merge_outputs if merge_outputs is not None else n == 1:
        merge(out)
    name = "build_report.json" if n == 1 else f"build_report_{i}of{n}.json"
    atomic_write_text(out / name, json.dumps(report.as_dict(), indent=1) + "\n")
    return report


