"""Vision ablations: what a model is shown instead of a question's real keyframes.

``bench eval --frames MODE`` (``EvalConfig.frames_mode``) replaces the frames of every question,
VSI-Bench's "vision disabled" diagnostic extended to motion and time:

* ``real`` -- the question's own keyframes (the paper's protocol);
* ``swapped`` -- the counterfactual control: the same scene's keyframes (same frame set) of a video
  with other motion, by the fixed derangement :data:`SWAP_PARTNER`: fast, smooth and slow get the
  rotation video's keyframes, rotation gets translation's, translation gets fast's. Same room and
  objects, wrong motion;
* ``blank`` -- mid-grey (128) images of the same sizes, as many as the real frames;
* ``shuffled`` -- the real keyframes in a random order, seeded by ``(EvalConfig.seed, question id)``
  (never the identity order when there are at least two distinct frames);
* ``first`` -- the first keyframe repeated.

``real − swapped`` asks whether a model reads the motion, ``real − blank`` whether it uses the images
at all, ``real − shuffled`` whether it uses their order (:func:`dyn3d.eval.report.vision_ablation`).
"""

from __future__ import annotations

import dataclasses
import io
import json
import random
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.eval.prompt import frame_paths
from dyn3d.io.atomic import atomic_write_bytes
from dyn3d.models.base import Query, stable_seed
from dyn3d.spec import DEFAULT_FRAME_SET, TRAJECTORY_NAMES

__all__ = ["FRAMES_MODES", "SWAP_PARTNER", "GREY_LEVEL", "check_frames_mode", "apply_frames_mode"]

FRAMES_MODES: tuple[str, ...] = ("real", "swapped", "blank", "shuffled", "first")

_FAST, _SMOOTH, _SLOW, _ROTATION, _TRANSLATION = TRAJECTORY_NAMES
#: The fixed derangement of ``swapped``: no video keeps its own motion, and the three smooth-path
#: videos (which share one path) get a video of another motion type, not each other's.
SWAP_PARTNER: dict[str, str] = {
    _FAST: _ROTATION,
    _SMOOTH: _ROTATION,
    _SLOW: _ROTATION,
    _ROTATION: _TRANSLATION,
    _TRANSLATION: _FAST,
}

#: The grey value of ``blank`` frames (mid-grey on 0..255).
GREY_LEVEL = 128


def check_frames_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`FRAMES_MODES`.

    Raises:
        ValueError: an unknown mode (one line listing the modes).

    Example:
        >>> check_frames_mode("swapped")
        'swapped'
    """
    if mode not in FRAMES_MODES:
        raise ValueError(f"unknown frames mode {mode!r}; expected one of {', '.join(FRAMES_MODES)}")
    return mode


def _image_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as im:  # reads the header only
        return im.size


def _grey_image(blank_dir: Path, size: tuple[int, int]) -> Path:
    """``blank_dir/grey_<W>x<H>.png`` (written once, atomically; PNG so every pixel is exactly 128)."""
    from PIL import Image

    path = blank_dir / f"grey_{size[0]}x{size[1]}.png"
    if not path.is_file():
        buf = io.BytesIO()
        Image.new("RGB", size, (GREY_LEVEL,) * 3).save(buf, format="PNG")
        atomic_write_bytes(path, buf.getvalue())
    return path


def _shuffled(frames: Sequence[Path], seed: int, qid: str) -> tuple[Path, ...]:
    frames = list(frames)
    if len(set(frames)) < 2:
        return tuple(frames)
    rng = random.Random(stable_seed("shuffled", seed, qid))
    order = list(range(len(frames)))
    while order == sorted(order):  # never the real order: that would be a silent ``real`` row
        rng.shuffle(order)
    return tuple(frames[i] for i in order)


def _meta_indices(metadata_root: Path | None, scene: str, traj: str, frame_set: str) -> list[int] | None:
    if metadata_root is None:
        return None
    for name in (f"video_{traj}.meta.json", f"video_{traj}.json", f"{traj}.json"):
        p = metadata_root / scene / name
        if p.is_file():
            try:
                meta = json.loads(p.read_text(encoding="utf-8"))
            except json.JSONDecodeError as err:
                raise ValueError(f"metadata {p} is not valid JSON ({err.msg})") from err
            sets = ((meta.get("generator") or {}).get("parameters") or {}).get("frame_sets") or {}
            if isinstance(sets.get(frame_set), list):
                return [int(i) for i in sets[frame_set]]
            kf = meta.get("keyframes") or {}
            if frame_set == DEFAULT_FRAME_SET and isinstance(kf.get("indices"), list):
                return [int(i) for i in kf["indices"]]
    return None


class _Donors:
    """The keyframes of each (scene, video), from any question row of that video, else its metadata,
    else its frame folder (the authors' layout)."""

    def __init__(
        self,
        rows: Iterable[Mapping[str, Any]],
        frames_root: Path,
        frame_set: str,
        metadata_root: Path | None,
    ) -> None:
        self.rows: dict[tuple[str, str], Mapping[str, Any]] = {}
        for r in rows:
            self.rows.setdefault((str(r["scene_id"]), str(r["trajectory_name"])), r)
        self.frames_root, self.frame_set, self.metadata_root = frames_root, frame_set, metadata_root
        self.cache: dict[tuple[str, str], tuple[Path, ...]] = {}

    def frames(self, q: Query) -> tuple[Path, ...]:
        scene, traj = str(q.row["scene_id"]), str(q.row["trajectory_name"])
        partner = SWAP_PARTNER.get(traj)
        if partner is None:
            raise ValueError(
                f"frames mode 'swapped': question {q.id!r} is on video {traj!r}, which has no swap partner "
                f"(the derangement covers {', '.join(SWAP_PARTNER)})"
            )
        key = (scene, partner)
        if key not in self.cache:
            row = self.rows.get(key)
            if row is None:
                row = {"scene_id": scene, "trajectory_name": partner}
                idx = _meta_indices(self.metadata_root, scene, partner, self.frame_set)
                if idx is not None:
                    row["frame_sets"] = {self.frame_set: idx}
            row = {**row, "id": f"{q.id} (swapped in from video {partner!r})"}
            found = tuple(frame_paths(self.frames_root, row, self.frame_set))
            if not found:
                folder = self.frames_root / scene / f"video_{partner}"
                raise ValueError(
                    f"frames mode 'swapped': question {q.id!r} (video {traj!r}) needs the frames of video "
                    f"{partner!r} of scene {scene!r}, but {folder} has none"
                )
            self.cache[key] = found
        return self.cache[key]


def apply_frames_mode(
    queries: Sequence[Query],
    mode: str,
    *,
    all_rows: Iterable[Mapping[str, Any]] = (),
    frames_root: str | Path = ".",
    frame_set: str = DEFAULT_FRAME_SET,
    metadata_root: str | Path | None = None,
    seed: int = 0,
    blank_dir: str | Path | None = None,
) -> list[Query]:
    """The queries with their frames replaced as ``mode`` says (module docstring).

    Args:
        queries: the real queries (:func:`dyn3d.eval.prompt.make_queries`).
        mode: one of :data:`FRAMES_MODES`.
        all_rows: every question row of the benchmark (``swapped`` finds the partner video's
            keyframes in them; not only the selected rows).
        frames_root, frame_set, metadata_root: where frames and metadata live, which frame set.
        seed: ``EvalConfig.seed`` (``shuffled``).
        blank_dir: where the grey images of ``blank`` are written (required for ``blank``).

    Raises:
        ValueError: an unknown mode, a video with no swap partner, or a partner video without frames.

    Example:
        >>> q = Query("q1", (Path("a.jpg"), Path("b.jpg"), Path("c.jpg")), "Q?")
        >>> [p.name for p in apply_frames_mode([q], "first")[0].frames]
        ['a.jpg', 'a.jpg', 'a.jpg']
        >>> sorted(p.name for p in apply_frames_mode([q], "shuffled", seed=1)[0].frames)
        ['a.jpg', 'b.jpg', 'c.jpg']
    """
    check_frames_mode(mode)
    if mode == "real":
        return list(queries)
    out: list[Query] = []
    donors = None
    if mode == "swapped":
        donors = _Donors(all_rows, Path(frames_root), frame_set,
                         Path(metadata_root) if metadata_root is not None else None)
    if mode == "blank" and blank_dir is None:
        raise ValueError("frames mode 'blank' needs blank_dir (where the grey images are written)")
    sizes: dict[Path, tuple[int, int]] = {}
    for q in queries:
        if mode == "swapped":
            assert donors is not None
            frames = donors.frames(q)
        elif mode == "blank":
            grey = []
            for p in q.frames:
                if p not in sizes:
                    sizes[p] = _image_size(p)
                grey.append(_grey_image(Path(blank_dir), sizes[p]))  # type: ignore[arg-type]
            frames = tuple(grey)
        elif mode == "shuffled":
            frames = _shuffled(q.frames, seed, q.id)
        else:  # first
            frames = tuple(q.frames[:1]) * len(q.frames)
        out.append(dataclasses.replace(q, frames=frames))
    return out
