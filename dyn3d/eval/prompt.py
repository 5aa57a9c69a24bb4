"""What a model is shown for one Dyn-3D question: the prompt, the option shuffles, the frames.

* :func:`build_prompt` -- question, blank line, :data:`INSTRUCTION` (evaluation.md §1);
* :func:`shuffle_options` -- the cyclically rotated B17 variants (evaluation.md §5);
* :func:`frame_paths` -- the JPEGs of a frame set (``se3fps``, ``uniform``, ``flow``, benchmark.md §9.2);
* :func:`make_queries` -- question rows → :class:`~dyn3d.models.base.Query` objects.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from dyn3d.eval.answer_parser import question_options, split_question
from dyn3d.io.paths import resolve_inside, safe_component
from dyn3d.models.base import Query
from dyn3d.spec import DEFAULT_FRAME_SET, NUM_KEYFRAMES, OPTION_LETTERS

__all__ = [
    "INSTRUCTION",
    "build_prompt",
    "build_mcq_text",
    "shuffle_options",
    "frame_paths",
    "make_queries",
]

INSTRUCTION = "Please answer with the option letter."


def build_prompt(question: str) -> str:
    """The Dyn-3D prompt: ``question.strip()``, a blank line, the instruction (evaluation.md §1).

    Example:
        >>> build_prompt("  How far?\\nA. 1 m\\nB. 2 m \\n")
        'How far?\\nA. 1 m\\nB. 2 m\\n\\nPlease answer with the option letter.'
    """
    return question.strip() + "\n\n" + INSTRUCTION


def build_mcq_text(stem: str, options: Sequence[str]) -> str:
    """``stem`` then one ``"X. text"`` line per option (benchmark.md §6 text format).

    Example:
        >>> build_mcq_text("Which?", ["left", "right"])
        'Which?\\nA. left\\nB. right'
    """
    lines = [stem.rstrip()] + [f"{OPTION_LETTERS[i]}. {o}" for i, o in enumerate(options)]
    return "\n".join(lines)


def shuffle_options(row: dict[str, Any], n: int = 4) -> list[dict[str, Any]]:
    """The option-shuffled variants of a question (evaluation.md §5).

    Variant r (0 ≤ r < n) lists the options cyclically rotated by r, so the correct option sits at
    a different letter in every variant (with n = number of options, at each letter exactly once).
    The stem is unchanged; ids are ``<id>#shuf<r>``; ``question``, ``options`` and
    ``correct_answer`` are re-lettered and the originals kept as ``*_original``.

    Example:
        >>> row = {"id": 7, "question": "Motion?\\nA. rot\\nB. tra\\nC. both\\nD. none",
        ...        "correct_answer": "C"}
        >>> [v["correct_answer"] for v in shuffle_options(row)]
        ['C', 'B', 'A', 'D']
    """
    stem, _ = split_question(str(row["question"]))
    opts = question_options(row)
    if len(opts) < 2:
        raise ValueError(f"shuffle_options: question {row.get('id')!r} has {len(opts)} options")
    if n > len(opts):
        raise ValueError(f"shuffle_options: {n} rotations > {len(opts)} options ({row.get('id')!r})")
    gold = ord(str(row["correct_answer"]).strip().upper()) - ord("A")
    out = []
    for r in range(n):
        rotated = opts[r:] + opts[:r]
        v = dict(row)
        v.update(
            id=f"{row['id']}#shuf{r}",
            base_id=row["id"],
            shuffle_rotation=r,
            question=build_mcq_text(stem, rotated),
            options=[f"{OPTION_LETTERS[i]}. {o}" for i, o in enumerate(rotated)],
            correct_answer=OPTION_LETTERS[(gold - r) % len(opts)],
            question_original=row["question"],
            options_original=opts,
            correct_answer_original=row["correct_answer"],
        )
        out.append(v)
    return out


# --------------------------------------------------------------------------------------------
# frames and metadata


def _indices(row: dict[str, Any], frames: str) -> list[int] | None:
    sets = row.get("frame_sets")
    if isinstance(sets, dict) and isinstance(sets.get(frames), list):
        return [int(i) for i in sets[frames]]
    for key in (f"frames_{frames}", f"{frames}_indices"):
        if isinstance(row.get(key), list):
            return [int(i) for i in row[key]]
    if frames == DEFAULT_FRAME_SET:
        for key in ("keyframe_indices", "frames"):
            val = row.get(key)
            if isinstance(val, list) and all(isinstance(i, int) for i in val):
                return [int(i) for i in val]
    return None


def frame_paths(
    frames_root: str | Path, row: dict[str, Any], frames: str = DEFAULT_FRAME_SET
) -> list[Path]:
    """The JPEGs of a question's video for the requested frame set, in temporal order.

    Frames live at ``<frames_root>/<scene_id>/video_<trajectory_name>/frame_%04d.jpg`` with the
    original video frame index (benchmark.md §9.2). The indices of a frame set come from the row
    (``frame_sets[frames]``, ``frames_<frames>``, for SE(3)-FPS also ``keyframe_indices``); a row
    without indices gets every JPEG of the folder (the authors' evaluator; an empty folder gives no
    frames and a scored row). ``uniform`` falls back to uniform picks from a folder holding the
    whole video.

    Raises:
        ValueError: a listed frame file does not exist, or the frame set is unavailable.
    """
    where = f"question {row.get('id')!r}"
    scene = safe_component(row["scene_id"], source=where, field="scene_id")
    traj = safe_component(row["trajectory_name"], source=where, field="trajectory_name")
    folder = resolve_inside(frames_root, scene, f"video_{traj}", source=where, field="scene_id")
    idx = _indices(row, frames)

    def inside(name: str) -> Path:  # each frame, not only its folder: a link may not leave the root
        return resolve_inside(frames_root, scene, f"video_{traj}", name, source=where, field="frame")

    if idx is not None:
        paths = [inside(f"frame_{i:04d}.jpg") for i in sorted(idx)]
        for p in paths:
            if not p.is_file():
                raise ValueError(
                    f"question {row['id']!r}: frame set {frames!r} lists {p}, which does not exist"
                )
        return paths
    present = sorted(inside(p.name) for p in folder.glob("*.jpg")) if folder.is_dir() else []
    if frames == DEFAULT_FRAME_SET:
        return present
    if frames == "uniform":
        k = len(_indices(row, DEFAULT_FRAME_SET) or []) or NUM_KEYFRAMES
        if len(present) > k:
            n = len(present)
            return [present[int(i * (n - 1) / (k - 1) + 0.5)] for i in range(k)]
    raise ValueError(
        f"question {row['id']!r}: no {frames!r} frame set (field 'frame_sets.{frames}' missing "
        f"and {folder} does not hold the whole video)"
    )


class _MetaCache:
    """Per-video metadata JSON, read once per (scene, trajectory)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.cache: dict[tuple[str, str], dict | None] = {}

    def get(self, scene: str, traj: str) -> dict | None:
        key = (scene, traj)
        if key not in self.cache:
            found = None
            for name in (f"video_{traj}.meta.json", f"video_{traj}.json", f"{traj}.json"):
                # scene and traj are safe components; the file itself may still be a link out
                p = resolve_inside(self.root, scene, name, source=f"metadata of {scene}", field=None)
                if p.is_file():
                    try:
                        found = json.loads(p.read_text(encoding="utf-8"))
                    except json.JSONDecodeError as err:
                        raise ValueError(f"metadata {p} is not valid JSON ({err.msg})") from err
                    break
            self.cache[key] = found
        return self.cache[key]


def make_queries(
    rows: Iterable[dict[str, Any]],
    frames_root: str | Path,
    frames: str = DEFAULT_FRAME_SET,
    metadata_root: str | Path | None = None,
) -> list[Query]:
    """Turn question rows into :class:`~dyn3d.models.base.Query` objects (prompt, frames, options)."""
    meta = _MetaCache(Path(metadata_root)) if metadata_root is not None else None
    out = []
    for row in rows:
        out.append(
            Query(
                id=str(row["id"]),
                frames=tuple(frame_paths(frames_root, row, frames)),
                prompt=build_prompt(str(row["question"])),
                options=tuple(question_options(row)),
                row=row,
                meta=meta.get(str(row["scene_id"]), str(row["trajectory_name"])) if meta else None,
            )
        )
    return out
