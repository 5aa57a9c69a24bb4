"""The benchmark as a Hugging Face ``datasets`` folder (``dyn3d bench export --format hf``).

Layout of ``DEST`` (default ``OUT/export/hf``)::

    README.md                 dataset card: YAML ``configs`` (one per frame set) and ``dataset_info``
                              features, the build's statistics table, license fields for the owner
    <set>/metadata.jsonl      one question per line; its frames as ``file_names`` (relative paths)
    <set>/frames/<scene>/video_<traj>/frame_%04d.jpg   the set's frames (hard links into the build)

``datasets.load_dataset(DEST, "<set>", split="test")`` reads it with the image-folder builder: the
``file_names`` become the ``images`` column, ``Sequence(Image())`` (a list of PIL images on access).
``pip install "dyn3d[trl]"`` brings ``datasets``.

The cache key. ``datasets`` caches a local folder under its folder name, config name and a hash of
the card's ``dataset_info``; a folder name and config names that every export shares would let a
second build's export load the first one's cached rows. Each config's ``dataset_info`` therefore
carries a ``description`` naming :func:`export_digest` (the SHA-256 of the build's
``questions.jsonl`` and the config's name), so two builds, or a re-export of a changed build into
the same folder, never share a cache entry, whatever the folder is called.
Each config holds a copy of its frames (hard links where the file system allows) because the
image-folder builder only opens files below the metadata file's folder.

Columns: ``images``, the authors' ``id``, ``scene_id``, ``trajectory_name``, ``type_name``,
``question``, ``correct_answer``, and dyn3d's ``type_id``, ``dimension``, ``trajectory_type``,
``options``, ``answer_text``, ``is_trap``, ``delta_d_bucket``, ``delta_d_m``, ``duration_s``,
``frame_set``, ``frame_indices``, plus ``motion_truth`` and ``row`` (the whole question row) as JSON
strings, since their fields differ between question types and Arrow wants one schema per column.

Example:
    >>> from dyn3d.bench.export_hf import card_yaml
    >>> "config_name: se3fps" in card_yaml(["se3fps"], digest="0123abcd")
    True
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.io.atomic import atomic_write_text
from dyn3d.io.jsonl import write_jsonl
from dyn3d.io.paths import resolve_inside
from dyn3d.spec import DEFAULT_FRAME_SET, FRAME_SETS

__all__ = [
    "HF_FEATURES", "HF_SPLIT", "build_questions", "card_yaml", "check_frame_set_name", "export_digest", "export_hf",
    "frame_set_indices", "link_or_copy", "question_record", "shared_frame_sets",
]

#: The split every config holds (the benchmark is an evaluation set).
HF_SPLIT = "test"

#: ``(column, YAML type)`` in order; a type is ``dtype: X`` or ``list: X`` (datasets' card format).
HF_FEATURES: tuple[tuple[str, str], ...] = (
    ("images", "list: image"),
    ("id", "dtype: string"),
    ("scene_id", "dtype: string"),
    ("trajectory_name", "dtype: string"),
    ("type_name", "dtype: string"),
    ("question", "dtype: string"),
    ("correct_answer", "dtype: string"),
    ("type_id", "dtype: string"),
    ("dimension", "dtype: string"),
    ("trajectory_type", "dtype: string"),
    ("options", "list: string"),
    ("answer_text", "dtype: string"),
    ("is_trap", "dtype: bool"),
    ("delta_d_bucket", "dtype: float64"),
    ("delta_d_m", "dtype: float64"),
    ("duration_s", "dtype: float64"),
    ("frame_set", "dtype: string"),
    ("frame_indices", "list: int64"),
    ("motion_truth", "dtype: string"),
    ("row", "dtype: string"),
)


def link_or_copy(src: Path, dst: Path) -> None:
    """Hard-link ``src`` at ``dst`` (a copy across file systems); an existing ``dst`` is kept.

    The link is made under a temporary name and renamed, so a killed export never leaves a
    truncated frame.
    """
    if dst.exists() and not dst.is_symlink():  # a link planted in the export is replaced, not kept
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.partial")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copy2(src, tmp)
    os.replace(tmp, dst)


def build_questions(out: Path) -> tuple[Path, list[dict[str, Any]]]:
    """``(path, rows)`` of a merged build's ``questions.jsonl``, which the exporters start from.

    The file is untrusted: the fields that become paths or code names are checked here, in the one
    reader both exporters use — ``scene_id`` and ``trajectory_name`` are single safe path components
    (:func:`dyn3d.io.paths.safe_component`), every ``frame_sets`` name is a frame-set name
    (:data:`dyn3d.bench.frame_sets.FRAME_SET_NAME`) and its indices are integers >= 0.

    Raises:
        ValueError: the file is missing or holds no question, or a field above is bad (naming the
            file, line, field and value).
    """
    from dyn3d.io.jsonl import read_jsonl
    from dyn3d.io.paths import safe_component

    qpath = out / "questions.jsonl"
    if not qpath.is_file():
        raise ValueError(f"{qpath}: not found (run `dyn3d bench build` / `dyn3d bench merge` first)")
    rows = read_jsonl(qpath)
    if not rows:
        raise ValueError(f"{qpath}: no questions")
    for line, r in enumerate(rows, 1):
        for key in ("scene_id", "trajectory_name"):
            safe_component(r.get(key), source=str(qpath), field=key, line=line)
        sets = r.get("frame_sets")
        if sets is None:
            continue
        if not isinstance(sets, Mapping):
            raise ValueError(f"{qpath}:{line}: field 'frame_sets' = {sets!r}: expected an object")
        for name, idx in sets.items():
            check_frame_set_name(name, f"{qpath}:{line}: field 'frame_sets'")
            if not isinstance(idx, list) or not all(
                    isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in idx):
                raise ValueError(f"{qpath}:{line}: field 'frame_sets.{name}' = {idx!r}: expected integers >= 0")
    return qpath, rows


def check_frame_set_name(name: object, where: str) -> str:
    """``name`` when it is a frame-set name (letters, digits, ``_``, ``-``), else a one-line
    ``ValueError`` that starts with ``where``: the exporters make folder and function names of it.

    Example:
        >>> check_frame_set_name("uniform", "x")
        'uniform'
    """
    from dyn3d.bench.frame_sets import FRAME_SET_NAME

    if not isinstance(name, str) or not FRAME_SET_NAME.fullmatch(name):
        raise ValueError(f"{where}: frame-set name {name!r} must be letters, digits, '_' or '-'")
    return name


def shared_frame_sets(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The frame sets every question carries: the built-in ones in the order of
    :data:`dyn3d.spec.FRAME_SETS`, then the others (a user's samplers) by name. The default of both
    exporters.

    Example:
        >>> shared_frame_sets([{"keyframe_indices": [0], "frame_sets": {"mine": [1], "uniform": [2]}},
        ...                    {"frame_sets": {"se3fps": [0], "uniform": [3], "mine": [4]}}])
        ['se3fps', 'uniform', 'mine']
    """
    if not rows:
        return []
    common = set.intersection(*({s for s in FRAME_SETS if frame_set_indices(r, s) is not None}
                                | set((r.get("frame_sets") or {}).keys()) for r in rows))
    return [s for s in FRAME_SETS if s in common] + sorted(common - set(FRAME_SETS))


def frame_set_indices(row: Mapping[str, Any], frame_set: str) -> list[int] | None:
    """The sorted frame indices of ``frame_set`` for a question row (``None`` if it has none)."""
    sets = row.get("frame_sets")
    if isinstance(sets, Mapping) and isinstance(sets.get(frame_set), list):
        return sorted(int(i) for i in sets[frame_set])
    if frame_set == DEFAULT_FRAME_SET and isinstance(row.get("keyframe_indices"), list):
        return sorted(int(i) for i in row["keyframe_indices"])
    return None


def _float(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def question_record(row: Mapping[str, Any], frame_set: str, names: list[str]) -> dict[str, Any]:
    """The flat record of one question (the columns of :data:`HF_FEATURES`, ``images`` as
    ``file_names``): one Arrow schema for every question type."""
    return {
        "file_names": names,
        "id": str(row["id"]),
        "scene_id": str(row["scene_id"]),
        "trajectory_name": str(row["trajectory_name"]),
        "type_name": str(row.get("type_name", "")),
        "question": str(row["question"]),
        "correct_answer": str(row["correct_answer"]),
        "type_id": str(row.get("type_id", "")),
        "dimension": str(row.get("dimension", "")),
        "trajectory_type": str(row.get("trajectory_type", "")),
        "options": [str(o) for o in row.get("options") or []],
        "answer_text": str(row.get("answer_text", "")),
        "is_trap": bool(row.get("is_trap", False)),
        "delta_d_bucket": _float(row.get("delta_d_bucket")),
        "delta_d_m": _float(row.get("delta_d_m")),
        "duration_s": _float(row.get("duration_s")),
        "frame_set": frame_set,
        "frame_indices": frame_set_indices(row, frame_set) or [],
        "motion_truth": json.dumps(row.get("motion_truth") or {}, ensure_ascii=False, sort_keys=True),
        "row": json.dumps(dict(row), ensure_ascii=False, sort_keys=True),
    }


def export_digest(questions_path: str | Path) -> str:
    """16 hex digits of the SHA-256 of a build's ``questions.jsonl`` bytes: the export's content key.

    Every question row names its scene, trajectory, answers and the build's options digest, so two
    builds that differ in any question or option differ here.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     q = Path(tmp) / "questions.jsonl"
        ...     _ = q.write_text('{"id": "a"}\\n')
        ...     a = export_digest(q)
        ...     _ = q.write_text('{"id": "b"}\\n')
        ...     len(a), a != export_digest(q)
        (16, True)
    """
    h = hashlib.sha256()
    with open(questions_path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def card_yaml(configs: Sequence[str], *, digest: str) -> str:
    """The YAML front matter of the dataset card: license fields, ``configs``, ``dataset_info``.

    ``digest`` (:func:`export_digest`) goes into each config's ``dataset_info.description``, which
    ``datasets`` hashes into the cache path: the content key of the export.
    """
    lines = [
        "# License fields are the dataset owner's to set (the scenes' own terms apply, e.g. ScanNet++).",
        "license: unknown",
        "license_name: null",
        "license_link: null",
        "pretty_name: Dyn-3D",
        "task_categories:",
        "- visual-question-answering",
        "tags:",
        "- spatial-reasoning",
        "- camera-motion",
        "- multiple-choice",
        "configs:",
    ]
    for i, name in enumerate(configs):
        lines += [f"- config_name: {name}"]
        if i == 0:
            lines += ["  default: true"]
        lines += ["  data_files:", f"  - split: {HF_SPLIT}", f"    path: {name}/**"]
    lines += ["dataset_info:"]
    for name in configs:
        lines += [f"- config_name: {name}", f"  description: Dyn-3D build {digest}, frame set {name}",
                  "  features:"]
        for col, typ in HF_FEATURES:
            lines += [f"  - name: {col}", f"    {typ}"]
    return "\n".join(lines) + "\n"


def _card(out: Path, configs: Sequence[str], counts: Mapping[str, int], digest: str) -> str:
    stats = out / "stats.md"
    table = stats.read_text(encoding="utf-8").strip() if stats.is_file() else "(no stats.md in the build)"
    # the build's own title would be a second H1 on the card
    table = "\n".join(ln for ln in table.splitlines() if not ln.startswith("# "))
    rows = "\n".join(f"| `{c}` | {counts[c]} |" for c in configs)
    return (
        f"---\n{card_yaml(configs, digest=digest)}---\n\n# Dyn-3D\n\n"
        "Multiple-choice questions about the camera's own motion, spatial relations and trajectories\n"
        "in counterfactual videos rendered from 3D scenes, written by `dyn3d bench export --format hf`.\n\n"
        f"Build `{digest}` (the SHA-256 of its `questions.jsonl`; `datasets` caches each build apart).\n\n"
        "## Configs (frame sets)\n\nOne config per frame set; each question lists its frames in "
        "temporal order in `images`.\n\n| config | questions |\n|---|---|\n"
        f"{rows}\n\n```python\nfrom datasets import load_dataset\n"
        f"ds = load_dataset(\"path/to/this/folder\", \"{configs[0]}\", split=\"{HF_SPLIT}\")\n"
        "ds[0][\"images\"][0]  # a PIL image\n```\n\n"
        "`row` holds the whole question row as JSON (facts, generator, QC); `motion_truth` the five\n"
        "motion fields (metres, degrees, m/s; displacement in the first frame's camera axes).\n\n"
        f"## Statistics of this build\n\n{table}\n\n"
        "## License\n\nTo be set by the dataset owner (fields `license`, `license_name`, `license_link` "
        "above).\n"
    )


def export_hf(out: str | Path, dest: str | Path | None = None, *,
              frame_sets: Sequence[str] | None = None) -> dict[str, Any]:
    """Write the build in ``out`` as a ``datasets`` folder in ``dest`` (default ``out/export/hf``).

    Args:
        out: a merged build (``questions.jsonl``, ``frames/``, ``stats.md``).
        dest: the dataset folder.
        frame_sets: configs to write (default: every frame set all questions carry, in the order
            of :data:`dyn3d.spec.FRAME_SETS`, then the others by name).

    Returns:
        ``{rows, configs, images, dest, digest}`` (``digest``: :func:`export_digest`).

    Raises:
        ValueError: no ``questions.jsonl``, a requested frame set a question lacks, or a missing
            frame (naming the question and the file).
    """
    out = Path(out)
    dest = Path(dest) if dest is not None else out / "export" / "hf"
    qpath, rows = build_questions(out)
    frame_sets = shared_frame_sets(rows) if frame_sets is None else [
        check_frame_set_name(s, "export_hf: frame_sets") for s in frame_sets]
    if not frame_sets:
        raise ValueError(f"{qpath}: the questions share no frame set")
    counts: dict[str, int] = {}
    n_images = 0
    for fs in frame_sets:
        records = []
        for r in rows:
            idx = frame_set_indices(r, fs)
            if idx is None:
                raise ValueError(f"{qpath}: question {r['id']!r} has no frame set {fs!r} (field 'frame_sets')")
            names = []
            for i in idx:
                rel = f"frames/{r['scene_id']}/video_{r['trajectory_name']}/frame_{i:04d}.jpg"
                src = resolve_inside(out, rel, source=f"{qpath}: question {r['id']!r}", field="frame")
                if not src.is_file():
                    raise ValueError(f"{qpath}: question {r['id']!r}: frame {src} does not exist")
                if not (dest / fs / rel).exists():
                    n_images += 1
                link_or_copy(src, dest / fs / rel)
                names.append(rel)
            records.append(question_record(r, fs, names))
        write_jsonl(dest / fs / "metadata.jsonl", records)
        counts[fs] = len(records)
    # the card is written last: it names the configs that are complete
    digest = export_digest(qpath)
    atomic_write_text(dest / "README.md", _card(out, frame_sets, counts, digest))
    return {"rows": len(rows), "configs": list(frame_sets), "images": n_images, "dest": str(dest),
            "digest": digest}
