"""Per-frame-set question files: the questions a model is asked when it is shown another frame set.

The sampling ablation (the paper's Table 6) shows a model the uniform or flow-proxy frames instead
of the SE(3)-FPS keyframes. Questions whose ground truth depends on which frames are shown must then
be asked about *those* frames, or the ablation is biased toward SE(3)-FPS:

* **Keyframe-dependent types** (:data:`KEYFRAME_DEPENDENT_TYPES`: B7, B8 first / last shown frame,
  B9 distance trend over the shown frames, B10 nearest at the first / last shown frame, B13 count of
  objects seen, B15 not in the first but in the last shown frame, B16 unoccluded in a shown frame,
  and appearance order) are generated again from that set's metadata (its frames, visibility and
  rendered depth); their ids are per file (``…:B7:00`` is a different question in each file).
* **Frame-set-independent types** (motion, metric layout, trajectory shape) are copied from the
  SE(3)-FPS rows: same id, stem, options, letter and answer in every file. Only the fields that say
  what is shown (``keyframe_indices`` / ``frames``, ``sampler``, Δd) follow the set.

When a set's first frame differs from the SE(3)-FPS one (a user sampler that skips frame 0), B2's
answer (the displacement in the first shown frame's camera axes, D8) depends on the set too, so B2 is
regenerated as well (:func:`dependent_types`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.io.paths import safe_component
from dyn3d.spec import DEFAULT_FRAME_SET

__all__ = [
    "KEYFRAME_DEPENDENT_TYPES",
    "QUESTIONS_FILE",
    "built_frame_sets",
    "dependent_types",
    "frame_set_rows",
    "questions_file_for",
]

logger = logging.getLogger(__name__)

#: The SE(3)-FPS question file of a build (the benchmark).
QUESTIONS_FILE = "questions.jsonl"

#: Types whose answer, options or facts depend on which frames are shown.
KEYFRAME_DEPENDENT_TYPES: frozenset[str] = frozenset({"B7", "B8", "B9", "B10", "B13", "B15", "B16", "AO"})


def dependent_types(first_frame: int, reference_first_frame: int) -> frozenset[str]:
    """The types regenerated for a frame set whose first frame is ``first_frame``.

    Example:
        >>> sorted(dependent_types(0, 0)) == sorted(KEYFRAME_DEPENDENT_TYPES)
        True
        >>> "B2" in dependent_types(5, 0)
        True
    """
    if int(first_frame) != int(reference_first_frame):
        return KEYFRAME_DEPENDENT_TYPES | {"B2"}
    return KEYFRAME_DEPENDENT_TYPES


def frame_set_rows(
    reference_rows: Sequence[Mapping[str, Any]],
    set_rows: Sequence[Mapping[str, Any]],
    set_metas: Mapping[str, Mapping[str, Any]],
    reference_first_frames: Mapping[str, int],
) -> list[dict[str, Any]]:
    """One frame set's question rows of one scene.

    Args:
        reference_rows: the SE(3)-FPS rows of the scene (benchmark and extra types).
        set_rows: rows generated from this set's metadata (same generator and config).
        set_metas: this set's metadata per trajectory name (its ``keyframes`` block is copied into the
            independent rows, so every row says which frames the model sees).
        reference_first_frames: first SE(3)-FPS keyframe per trajectory name.

    Returns:
        Rows sorted by ``id``: the set's rows of the dependent types, and the reference rows of the
        other types with ``keyframe_indices`` / ``frames`` / ``sampler`` / ``delta_d_*`` of the set.

    Example:
        >>> ref = [{"id": "s:fast:B1:00", "type_id": "B1", "trajectory_name": "fast", "frames": [0, 9]}]
        >>> mine = [{"id": "s:fast:B7:00", "type_id": "B7", "trajectory_name": "fast", "frames": [0, 5]}]
        >>> metas = {"fast": {"keyframes": {"indices": [0, 5], "sampler": "uniform", "delta_d_m": 0.2,
        ...                                  "delta_d_bucket": 0.1}}}
        >>> [(r["id"], r["frames"]) for r in frame_set_rows(ref, mine, metas, {"fast": 0})]
        [('s:fast:B1:00', [0, 5]), ('s:fast:B7:00', [0, 5])]
    """
    out: list[dict[str, Any]] = []
    for r in set_rows:
        name = str(r["trajectory_name"])
        kf = set_metas[name]["keyframes"]
        if str(r["type_id"]) in dependent_types(int(kf["indices"][0]), reference_first_frames[name]):
            out.append(dict(r))
    for r in reference_rows:
        name = str(r["trajectory_name"])
        if name not in set_metas:
            continue
        kf = set_metas[name]["keyframes"]
        if str(r["type_id"]) in dependent_types(int(kf["indices"][0]), reference_first_frames[name]):
            continue
        row = dict(r)
        idx = [int(i) for i in kf["indices"]]
        row["keyframe_indices"] = idx
        row["frames"] = list(idx)
        row["sampler"] = str(kf.get("sampler", row.get("sampler")))
        if "delta_d_m" in kf:
            row["delta_d_m"] = kf["delta_d_m"]
        if "delta_d_bucket" in kf:
            row["delta_d_bucket"] = kf["delta_d_bucket"]
        out.append(row)
    out.sort(key=lambda r: str(r["id"]))
    return out


def built_frame_sets(data: str | Path) -> list[str]:
    """Frame sets of a build directory that have their own question file: ``questions_<set>.jsonl``
    beside the set's frame folder ``frames_<set>/`` (so split files such as ``questions_eval.jsonl``
    are not taken for sets).

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "questions_uniform.jsonl").write_text(""); (d / "frames_uniform").mkdir()
        >>> _ = (d / "questions_eval.jsonl").write_text("")
        >>> built_frame_sets(d)
        ['uniform']
    """
    data = Path(data)
    names = (p.name[len("questions_"):-len(".jsonl")] for p in data.glob("questions_*.jsonl"))
    return sorted(n for n in names if (data / f"frames_{n}").is_dir())


def questions_file_for(data: str | Path, frame_set: str, questions_file: str = QUESTIONS_FILE) -> Path:
    """The question file to evaluate with ``frame_set``'s frames.

    ``questions.jsonl`` → ``questions_<set>.jsonl``; a split file such as ``questions_eval.jsonl``
    (written by ``dyn3d bench export``) → ``questions_eval_<set>.jsonl``. A build with per-set files
    but none for ``frame_set`` raises a one-line error naming the sets it has. A directory without
    per-set files (a build from before them, or hand-written rows) falls back to ``questions_file``,
    whose keyframe-dependent answers then come from the SE(3)-FPS keyframes (a warning says so).

    Raises:
        ValueError: ``frame_set`` was not built in ``data``, or the export predates the build's sets.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "questions_uniform.jsonl").write_text(""); (d / "frames_uniform").mkdir()
        >>> questions_file_for(d, "uniform").name, questions_file_for(d, "se3fps").name
        ('questions_uniform.jsonl', 'questions.jsonl')
        >>> questions_file_for(d, "flow")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: ... frame set 'flow' was not built (built: ['se3fps', 'uniform'])
    """
    data = Path(data)
    if frame_set == DEFAULT_FRAME_SET:
        return data / questions_file
    # the set's name becomes part of a file name: one safe component, never a way out of data
    safe_component(frame_set, source="frame set", field="frame_set")
    stem = questions_file[: -len(".jsonl")] if questions_file.endswith(".jsonl") else questions_file
    own = data / f"{stem}_{frame_set}.jsonl"
    sets = built_frame_sets(data)
    if own.is_file() and (questions_file != QUESTIONS_FILE or frame_set in sets):
        return own
    if sets:
        if frame_set not in sets:
            have = sorted(set(sets) | {DEFAULT_FRAME_SET})
            raise ValueError(f"{data}: frame set {frame_set!r} was not built (built: {have})")
        raise ValueError(f"{own}: not found; run `dyn3d bench export` again to split the {frame_set!r} questions")
    logger.warning("%s has no questions_%s.jsonl (built before per-frame-set files): keyframe-dependent "
                   "answers come from the SE(3)-FPS keyframes; rebuild for an unbiased ablation", data, frame_set)
    return data / questions_file
