"""Dyn-3D evaluation: prompts, frame sets, option shuffles, the resumable result log, sharding.

The pipeline of :func:`evaluate`:

1. read ``<data>/questions.jsonl`` (benchmark.md §9.1) and validate every row;
2. select rows (``sample_size``/``seed`` or ``sample_file``), expand B17 rows into option-shuffled
   variants when ``option_shuffle`` > 0 (evaluation.md §5), take this rank's shard
   ``rows[rank::world_size]``;
3. skip ids already present in any result file under ``out`` (resume);
4. for each batch: pose the :class:`~dyn3d.models.base.Query` objects, parse the responses
   (:func:`dyn3d.bench.parse.parse_answer`), append one JSON line per question to
   ``results.jsonl`` and flush — a killed run loses at most the batch in flight;
5. with several ranks: barrier, then rank 0 merges ``shard_<i>/results.jsonl`` (de-duplicated by id,
   later shard wins, sorted by ``str(id)``) into ``out/results.jsonl``;
6. write ``summary.json``, ``tables.md`` and the plots (:mod:`dyn3d.bench.report`).
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dyn3d.bench.parse import parse_answer, question_options, split_question
from dyn3d.jsonl import iter_jsonl
from dyn3d.models.base import Query, respond

__all__ = [
    "PROTOCOL_VERSION",
    "INSTRUCTION",
    "FRAME_SETS",
    "EvalConfig",
    "build_prompt",
    "build_mcq_text",
    "load_questions",
    "select_rows",
    "shard_rows",
    "frame_paths",
    "shuffle_options",
    "make_queries",
    "read_results",
    "result_files",
    "done_ids",
    "barrier",
    "default_row",
    "protocol_info",
    "run_queries",
    "merge_results",
    "dist_env",
    "evaluate",
]

PROTOCOL_VERSION = "dyn3d-eval-1"
INSTRUCTION = "Please answer with the option letter."
FRAME_SETS = ("se3fps", "uniform", "flow")
RESULTS_NAME = "results.jsonl"
_REQUIRED = ("id", "scene_id", "trajectory_name", "type_name", "question", "correct_answer")
_LETTERS = "ABCDEFGH"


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
    lines = [stem.rstrip()] + [f"{_LETTERS[i]}. {o}" for i, o in enumerate(options)]
    return "\n".join(lines)


@dataclass
class EvalConfig:
    """Options of one Dyn-3D evaluation run (defaults = the paper's protocol, D3).

    Attributes:
        frames: frame set fed to the model: ``"se3fps"`` (paper, D3), ``"uniform"`` or ``"flow"``
            (the authors' README default; sampling ablation, Table 6).
        batch_size: questions per model call; also the most a killed run can lose.
        sample_size: evaluate ``random.Random(seed).sample(range(n), sample_size)`` rows (the
            authors' 1,000-question sample uses 1000 and seed 42); ``None`` = the full set (D3).
        seed: seed of the row sample.
        sample_file: explicit list of ids to evaluate (one per line, or a JSON list).
        option_shuffle: 0 = off; N > 0 = the B17 protocol: only ``shuffle_types`` rows, each asked
            N times with the options cyclically rotated (evaluation.md §5; the paper uses 4).
        shuffle_types: question types expanded by ``option_shuffle``.
        rank, world_size: this process's shard; ``None`` = from ``RANK``/``WORLD_SIZE``.
        questions_file: file name of the questions inside the data directory.
        frames_root: frame directory; ``None`` = ``<data>/frames``.
        metadata_root: per-video metadata; ``None`` = ``<data>/metadata``.
        progress: show a tqdm bar with running accuracy.
        merge: merge shards and write the summary at the end (rank 0).
        plots: write PNG plots next to the summary.
    """

    frames: str = "se3fps"
    batch_size: int = 8
    sample_size: int | None = None
    seed: int = 42
    sample_file: str | Path | None = None
    option_shuffle: int = 0
    shuffle_types: tuple[str, ...] = ("B17",)
    rank: int | None = None
    world_size: int | None = None
    questions_file: str = "questions.jsonl"
    frames_root: str | Path | None = None
    metadata_root: str | Path | None = None
    progress: bool = True
    merge: bool = True
    plots: bool = True

    def __post_init__(self) -> None:
        if self.frames not in FRAME_SETS:
            raise ValueError(f"EvalConfig.frames must be one of {FRAME_SETS}, got {self.frames!r}")
        if self.batch_size < 1:
            raise ValueError(f"EvalConfig.batch_size must be >= 1, got {self.batch_size}")
        if self.option_shuffle < 0:
            raise ValueError(f"EvalConfig.option_shuffle must be >= 0, got {self.option_shuffle}")


# --------------------------------------------------------------------------------------------
# questions


def load_questions(path: str | Path) -> list[dict[str, Any]]:
    """Read and validate a questions file (JSON Lines, benchmark.md §9.1).

    Raises:
        ValueError: missing file, a line that is not a JSON object, a missing required field
            (``id``, ``scene_id``, ``trajectory_name``, ``type_name``, ``question``,
            ``correct_answer``), a gold letter outside A–D, or a duplicate id — naming the file, line,
            field and value.
    """
    path = Path(path)
    rows: list[dict[str, Any]] = []
    seen: dict[str, int] = {}
    for n, row in iter_jsonl(path, what="questions file"):
        for key in _REQUIRED:
            if key not in row or row[key] is None:
                raise ValueError(f"{path}:{n}: missing field {key!r}")
        gold = str(row["correct_answer"]).strip().upper()
        if gold not in ("A", "B", "C", "D"):
            raise ValueError(
                f"{path}:{n}: field 'correct_answer' must be a letter A-D, got "
                f"{row['correct_answer']!r}"
            )
        key = str(row["id"])
        if key in seen:
            raise ValueError(f"{path}:{n}: duplicate id {row['id']!r} (first on line {seen[key]})")
        seen[key] = n
        rows.append(row)
    return rows


def select_rows(
    rows: Sequence[dict[str, Any]],
    sample_size: int | None = None,
    seed: int = 42,
    sample_file: str | Path | None = None,
) -> list[dict[str, Any]]:
    """Row selection kept from the authors (evaluation.md §4.1).

    ``sample_size`` N < len(rows) gives ``random.Random(seed).sample(range(len(rows)), N)`` in that
    (random) order; ``sample_file`` lists ids (one per line or a JSON list).

    Example:
        >>> rows = [{"id": i} for i in range(10)]
        >>> [r["id"] for r in select_rows(rows, 3, seed=42)]
        [1, 0, 4]
    """
    rows = list(rows)
    if sample_file is not None:
        p = Path(sample_file)
        if not p.is_file():
            raise ValueError(f"sample file {p} does not exist")
        text = p.read_text(encoding="utf-8").strip()
        ids = [str(x) for x in json.loads(text)] if text.startswith("[") else text.split()
        by_id = {str(r["id"]): r for r in rows}
        missing = [i for i in ids if i not in by_id]
        if missing:
            raise ValueError(f"sample file {p}: ids not in the questions: {missing[:5]}")
        return [by_id[i] for i in ids]
    if sample_size is not None and sample_size < len(rows):
        if sample_size < 0:
            raise ValueError(f"sample_size must be >= 0, got {sample_size}")
        return [rows[i] for i in random.Random(seed).sample(range(len(rows)), sample_size)]
    return rows


def shard_rows(rows: Sequence[Any], rank: int, world_size: int) -> list[Any]:
    """``rows[rank::world_size]`` with argument checks.

    Example:
        >>> shard_rows(list(range(7)), 1, 3)
        [1, 4]
    """
    if world_size < 1 or not 0 <= rank < world_size:
        raise ValueError(f"shard_rows: need 0 <= rank < world_size, got rank={rank}, world={world_size}")
    return list(rows[rank::world_size])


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
            options=[f"{_LETTERS[i]}. {o}" for i, o in enumerate(rotated)],
            correct_answer=_LETTERS[(gold - r) % len(opts)],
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
    if frames == "se3fps":
        for key in ("keyframe_indices", "frames"):
            val = row.get(key)
            if isinstance(val, list) and all(isinstance(i, int) for i in val):
                return [int(i) for i in val]
    return None


def frame_paths(frames_root: str | Path, row: dict[str, Any], frames: str = "se3fps") -> list[Path]:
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
    folder = Path(frames_root) / str(row["scene_id"]) / f"video_{row['trajectory_name']}"
    idx = _indices(row, frames)
    if idx is not None:
        paths = [folder / f"frame_{i:04d}.jpg" for i in sorted(idx)]
        for p in paths:
            if not p.is_file():
                raise ValueError(
                    f"question {row['id']!r}: frame set {frames!r} lists {p}, which does not exist"
                )
        return paths
    present = sorted(folder.glob("*.jpg")) if folder.is_dir() else []
    if frames == "se3fps":
        return present
    if frames == "uniform":
        k = len(_indices(row, "se3fps") or []) or 8
        if len(present) > k:
            n = len(present)
            return [present[int(i * (n - 1) / (k - 1) + 0.5)] for i in range(k)]
    raise ValueError(
        f"question {row['id']!r}: no {frames!r} frame set (field 'frame_sets.{frames}' missing "
        f"and {folder} does not hold the whole video)"
    )


class _MetaCache:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.cache: dict[tuple[str, str], dict | None] = {}

    def get(self, scene: str, traj: str) -> dict | None:
        key = (scene, traj)
        if key not in self.cache:
            found = None
            for name in (f"video_{traj}.meta.json", f"video_{traj}.json", f"{traj}.json"):
                p = self.root / scene / name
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
    frames: str = "se3fps",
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


# --------------------------------------------------------------------------------------------
# result log


def _repair_tail(path: Path) -> None:
    """Drop a partial last line left by a killed writer, so appends stay valid JSON Lines."""
    if not path.is_file() or path.stat().st_size == 0:
        return
    with path.open("rb+") as f:
        f.seek(-1, os.SEEK_END)
        if f.read(1) == b"\n":
            return
        f.seek(0)
        data = f.read()
        f.truncate(data.rfind(b"\n") + 1)


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a ``results.jsonl``; a partial last line (killed writer) is ignored."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    with path.open(encoding="utf-8") as f:
        lines = f.read().split("\n")
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as err:
            if n == len(lines):  # unterminated last line: the batch in flight
                break
            raise ValueError(f"{path}:{n}: not valid JSON ({err.msg})") from err
    return rows


def result_files(out: str | Path, name: str = RESULTS_NAME) -> list[Path]:
    """``out/<name>`` and every ``out/shard_<i>/<name>`` that exists."""
    out = Path(out)
    return [p for p in [out / name, *sorted(out.glob(f"shard_*/{name}"))] if p.is_file()]


def done_ids(
    out: str | Path, name: str = RESULTS_NAME, expect: dict[str, Any] | None = None
) -> set[str]:
    """Ids already answered in any result file under ``out`` (for resuming).

    Args:
        expect: fields every existing row must match (e.g. ``{"model": …, "frame_set": …}``), so that
            a resumed run never mixes two models or two frame sets in one results folder.

    Raises:
        ValueError: an existing row disagrees with ``expect``.
    """
    ids = set()
    for p in result_files(out, name):
        for r in read_results(p):
            for key, val in (expect or {}).items():
                if key in r and r[key] != val:
                    raise ValueError(
                        f"{p} holds results with {key}={r[key]!r}, but this run has {key}={val!r}; "
                        "use another output folder"
                    )
            ids.add(str(r["id"]))
    return ids


def _gold(q: Query) -> str:
    return str(q.row.get("correct_answer", "")).strip().upper()


def _text_of(q: Query, letter: str | None) -> str | None:
    if letter is None:
        return None
    i = ord(letter) - ord("A")
    return q.options[i] if 0 <= i < len(q.options) else None


def default_row(q: Query, response: str, model_name: str, time_s: float) -> dict[str, Any]:
    """The result row of one Dyn-3D question (evaluation.md §4.1; dyn3d's fields added, D9)."""
    parsed = parse_answer(response)
    gold = _gold(q)
    row = q.row
    out = {
        "id": row.get("id", q.id),
        "type_name": row.get("type_name"),
        "question": row.get("question"),
        "correct_answer": gold,
        "predicted_answer": parsed.letter,
        "is_correct": parsed.letter is not None and parsed.letter == gold,
        "raw_response": response,
        "frame_paths": [str(p) for p in q.frames],
        "scene_id": row.get("scene_id"),
        "trajectory_name": row.get("trajectory_name"),
        "type_id": row.get("type_id", row.get("type_name")),
        "dimension": row.get("dimension"),
        "delta_d_bucket": row.get("delta_d_bucket"),
        "is_trap": row.get("is_trap", row.get("trap")),
        "parse_rule": parsed.rule,
        "answer_text": _text_of(q, gold if len(gold) == 1 else None),
        "predicted_text": _text_of(q, parsed.letter),
        "model": model_name,
        "protocol_version": PROTOCOL_VERSION,
        "time_s": round(time_s, 6),
    }
    for key in ("base_id", "shuffle_rotation"):
        if key in row:
            out[key] = row[key]
    return out


def run_queries(
    model: Any,
    queries: Sequence[Query],
    results_path: str | Path,
    *,
    model_name: str = "model",
    batch_size: int = 8,
    skip_ids: Iterable[str] = (),
    make_row: Callable[[Query, str, str, float], dict[str, Any]] = default_row,
    extra_fields: dict[str, Any] | None = None,
    progress: bool = True,
    desc: str = "eval",
) -> list[dict[str, Any]]:
    """Ask ``model`` every query not in ``skip_ids`` and append one result row per query.

    Rows are written and flushed after each batch, so an interrupted run loses at most the batch in
    flight; a partial last line from a killed writer is removed before appending.

    Returns:
        the rows written by this call.
    """
    path = Path(results_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _repair_tail(path)
    skip = {str(i) for i in skip_ids}
    todo = [q for q in queries if q.id not in skip]
    written: list[dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(todo), desc=desc, unit="q", dynamic_ncols=True)
    correct = parsed = 0
    with path.open("a", encoding="utf-8") as f:
        for start in range(0, len(todo), batch_size):
            batch = todo[start : start + batch_size]
            t0 = time.perf_counter()
            responses = respond(model, batch)
            dt = (time.perf_counter() - t0) / len(batch)
            for q, resp in zip(batch, responses):
                r = make_row(q, resp, model_name, dt)
                if extra_fields:
                    r.update(extra_fields)
                correct += bool(r.get("is_correct"))
                parsed += r.get("predicted_answer") is not None
                f.write(json.dumps(r, ensure_ascii=False) + "\n")
                written.append(r)
            f.flush()
            os.fsync(f.fileno())
            if bar is not None:
                bar.update(len(batch))
                n = len(written)
                bar.set_postfix(acc=f"{100 * correct / n:.1f}%", parsed=f"{100 * parsed / n:.0f}%")
    if bar is not None:
        bar.close()
    return written


def merge_results(out: str | Path, name: str = RESULTS_NAME) -> list[dict[str, Any]]:
    """Merge ``out/<name>`` and ``out/shard_<i>/<name>`` into ``out/<name>``.

    De-duplicates by ``str(id)`` (a later shard wins, evaluation.md §4.1) and sorts by ``str(id)``.
    The merged file is written atomically (temporary file + rename).

    Returns:
        the merged rows.
    """
    out = Path(out)
    files = [out / name] + sorted(
        out.glob(f"shard_*/{name}"), key=lambda p: int(p.parent.name.split("_")[1] or 0)
    )
    merged: dict[str, dict[str, Any]] = {}
    for p in files:
        for r in read_results(p):
            merged[str(r["id"])] = r
    rows = [merged[k] for k in sorted(merged)]
    tmp = out / f".{name}.tmp"
    with tmp.open("w", encoding="utf-8") as f:
        for r in rows:
            f.write(json.dumps(r, ensure_ascii=False) + "\n")
    os.replace(tmp, out / name)
    return rows


def dist_env() -> tuple[int, int]:
    """``(rank, world_size)`` from ``RANK``/``WORLD_SIZE`` (torchrun, accelerate); ``(0, 1)``."""
    try:
        return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
    except ValueError as err:
        raise ValueError(f"RANK/WORLD_SIZE must be integers: {err}") from err


def barrier(world_size: int) -> bool:
    """Synchronise the ranks through torch.distributed (gloo) if a rendezvous is configured."""
    if world_size <= 1:
        return True
    if "MASTER_ADDR" not in os.environ:
        return False
    import torch.distributed as dist

    if not dist.is_available():
        return False
    if dist.is_initialized():  # e.g. accelerate already set one up
        dist.barrier()
        return True
    # One sync point is all the merge needs: create a gloo group, meet, and tear it down again.
    dist.init_process_group("gloo")
    try:
        dist.barrier()
    finally:
        dist.destroy_process_group()
    return True


def protocol_info(cfg: EvalConfig, model_name: str, **extra: Any) -> dict[str, Any]:
    """The protocol block stored in ``summary.json``."""
    return {
        "protocol_version": PROTOCOL_VERSION,
        "model": model_name,
        "frames": cfg.frames,
        "sample_size": cfg.sample_size,
        "seed": cfg.seed,
        "option_shuffle": cfg.option_shuffle,
        "instruction": INSTRUCTION,
        "prompt_hash": hashlib.sha256(build_prompt("{question}").encode()).hexdigest()[:16],
        **extra,
    }


def model_protocol(model: Any) -> dict[str, Any]:
    """Decoding settings a model exposes (``max_new_tokens``, ``max_pixels``, ``dtype``, ``device``)."""
    out = {}
    for key in ("max_new_tokens", "max_pixels", "dtype", "device"):
        val = getattr(model, key, None)
        if val is not None:
            out[key] = val if isinstance(val, int | float | str) else str(val)
    return out


def evaluate(
    data: str | Path,
    model: Any,
    out: str | Path,
    config: EvalConfig | None = None,
    *,
    model_name: str | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Evaluate ``model`` on a built Dyn-3D benchmark.

    Args:
        data: benchmark directory (``questions.jsonl``, ``frames/``, ``metadata/``).
        model: a :class:`~dyn3d.models.base.VLM` or :class:`~dyn3d.models.base.QueryModel`, or a
            model spec string for :func:`dyn3d.models.load_model` (``"random"``, ``"hf:PATH"``, …).
        out: results directory (created). Holds ``results.jsonl``, ``summary.json``, ``tables.md``
            and plots; shards write ``shard_<rank>/results.jsonl``.
        config: :class:`EvalConfig`; keyword ``overrides`` replace its fields.
        model_name: stored in every row; defaults to the spec string or the class name.

    Returns:
        the summary (merged over shards on rank 0; this shard's elsewhere).

    Example:
        >>> import json, tempfile
        >>> from pathlib import Path
        >>> d = Path(tempfile.mkdtemp())
        >>> q = {"id": 1, "scene_id": "s", "trajectory_name": "fast", "type_name": "B1",
        ...      "question": "How far?\\nA. 1 m\\nB. 2 m\\nC. 3 m\\nD. 4 m", "correct_answer": "B"}
        >>> _ = (d / "questions.jsonl").write_text(json.dumps(q) + "\\n")
        >>> evaluate(d, "oracle", d / "res", progress=False, plots=False)["accuracy"]
        1.0
    """
    import dataclasses

    cfg = dataclasses.replace(config or EvalConfig(), **overrides)
    data, out = Path(data), Path(out)
    if isinstance(model, str):
        from dyn3d.models.registry import load_model

        model_name = model_name or model
        model = load_model(model)
    model_name = model_name or getattr(model, "name", type(model).__name__)
    rank, world = dist_env()
    rank = cfg.rank if cfg.rank is not None else rank
    world = cfg.world_size if cfg.world_size is not None else world

    rows = select_rows(load_questions(data / cfg.questions_file), cfg.sample_size, cfg.seed, cfg.sample_file)
    if cfg.option_shuffle:
        wanted = set(cfg.shuffle_types)
        rows = [
            v
            for r in rows
            if str(r.get("type_id") or r["type_name"]) in wanted
            for v in shuffle_options(r, cfg.option_shuffle)
        ]
        if not rows:
            raise ValueError(f"option_shuffle: no question of type {sorted(wanted)} in {data}")
    mine = shard_rows(rows, rank, world)
    out.mkdir(parents=True, exist_ok=True)
    done = done_ids(out, expect={"model": model_name, "frame_set": cfg.frames})
    results_path = out / (RESULTS_NAME if world == 1 else f"shard_{rank}/{RESULTS_NAME}")
    frames_root = Path(cfg.frames_root) if cfg.frames_root else data / "frames"
    meta_root = Path(cfg.metadata_root) if cfg.metadata_root else data / "metadata"
    queries = make_queries([r for r in mine if str(r["id"]) not in done], frames_root, cfg.frames, meta_root)
    run_queries(
        model,
        queries,
        results_path,
        model_name=model_name,
        batch_size=cfg.batch_size,
        extra_fields={"frame_set": cfg.frames},
        progress=cfg.progress,
        desc=f"eval[{rank}/{world}]" if world > 1 else "eval",
    )

    from dyn3d.bench.report import summarize, write_reports

    protocol = protocol_info(cfg, model_name, world_size=world, **model_protocol(model))
    if world > 1:
        if not (barrier(world) and cfg.merge):
            return summarize(read_results(results_path), protocol=protocol)
        if rank != 0:
            return summarize(read_results(results_path), protocol=protocol)
    all_rows = merge_results(out) if (world > 1 or len(result_files(out)) > 1) else read_results(results_path)
    wanted_ids = {str(r["id"]) for r in rows}
    all_rows = [r for r in all_rows if str(r["id"]) in wanted_ids]
    protocol["frames_per_question"] = {
        str(k): v for k, v in sorted(Counter(len(r.get("frame_paths") or []) for r in all_rows).items())
    }
    summary = summarize(all_rows, protocol=protocol, expected=len(rows))
    if cfg.merge:
        write_reports(summary, out, plots=cfg.plots)
    return summary
