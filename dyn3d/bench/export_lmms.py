"""The benchmark as an lmms-eval task folder (``dyn3d bench export --format lmms-eval``).

Layout of ``DEST`` (default ``OUT/export/lmms-eval``)::

    dyn3d.yaml                the task ``dyn3d`` (SE(3)-FPS frames, the paper's protocol)
    dyn3d_<set>.yaml          the same questions with another frame set (``dyn3d_uniform``, …)
    utils.py                  doc_to_visual, doc_to_text, process_results, the aggregations
    dyn3d_questions.jsonl     the questions, one flat record per line (the full row as JSON in ``row``)

Run it with ``lmms-eval --model ... --include_path DEST --tasks dyn3d``.

* ``doc_to_text`` is dyn3d's prompt (:func:`dyn3d.eval.prompt.build_prompt`), ``doc_to_visual``
  opens the question's frames (:func:`dyn3d.eval.prompt.frame_paths`) as RGB PIL images, and
  ``process_results`` reads the letter with dyn3d's parser (:func:`dyn3d.eval.answer_parser.parse_answer`).
  So ``utils.py`` **imports dyn3d**: the environment that runs lmms-eval needs ``pip install dyn3d``
  (the core install; no transformers needed for these three). This is deliberate: a copy of the
  prompt and the parser would drift from the ones ``dyn3d bench eval`` uses, and equal scores are
  the point of the task.
* Metrics: ``dyn3d_accuracy`` (all questions), ``dyn3d_<dimension>`` (kinematic, spatial,
  trajectory) and ``dyn3d_<type id>`` (``dyn3d_B1`` …) for the types and dimensions present in
  the build; each is the fraction of correct answers in [0, 1], as ``accuracy`` in dyn3d's
  ``summary.json`` (an unparsed answer is wrong).
* Paths: ``dataset_path`` in the YAML is the task folder's absolute path, and ``utils.py`` finds
  the frames through the bench root relative to itself (absolute as a fallback). Moving the bench
  and the task folder together keeps the frames; moving the task folder alone needs a re-export.

Example:
    >>> from dyn3d.bench.export_lmms import LMMS_TASK
    >>> LMMS_TASK
    'dyn3d'
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dyn3d.bench.export import relative_root
from dyn3d.bench.export_hf import (
    build_questions,
    check_frame_set_name,
    question_record,
    shared_frame_sets,
)
from dyn3d.io.atomic import atomic_write_text
from dyn3d.io.jsonl import write_jsonl
from dyn3d.spec import DEFAULT_FRAME_SET

__all__ = ["LMMS_QUESTIONS", "LMMS_TASK", "export_lmms_eval", "task_yaml", "visual_function"]

#: The task name of the default (SE(3)-FPS) task; other frame sets are ``dyn3d_<set>``.
LMMS_TASK = "dyn3d"

#: The questions file inside the task folder.
LMMS_QUESTIONS = "dyn3d_questions.jsonl"

_UTILS = '''"""lmms-eval task utilities for Dyn-3D, written by `dyn3d bench export --format lmms-eval`.

Requires dyn3d (`pip install dyn3d`): the prompt, the frame lookup and the answer parser are
dyn3d's own, so scores equal `dyn3d bench eval`'s.
"""

import json
from pathlib import Path

from dyn3d.eval.answer_parser import parse_answer
from dyn3d.eval.prompt import build_prompt, frame_paths

#: the bench root, relative to this file (as exported), and its absolute path as a fallback
BENCH_ROOT_RELATIVE = {rel!r}
BENCH_ROOT_ABSOLUTE = {abs!r}
TYPES = {types!r}
DIMENSIONS = {dims!r}


def bench_root():
    rel = (Path(__file__).resolve().parent / BENCH_ROOT_RELATIVE).resolve()
    return rel if (rel / "frames").is_dir() else Path(BENCH_ROOT_ABSOLUTE)


def _row(doc):
    return json.loads(doc["row"])


def _visual(doc, frame_set):
    from PIL import Image

    paths = frame_paths(bench_root() / "frames", _row(doc), frame_set)
    out = []
    for p in paths:
        with Image.open(p) as im:
            out.append(im.convert("RGB"))
    return out

{visual_fns}

def doc_to_text(doc, lmms_eval_specific_kwargs=None):
    """dyn3d's prompt: the question with its options, a blank line, the instruction."""
    return build_prompt(doc["question"])


def process_results(doc, results):
    """Parse the first response with dyn3d's parser; every metric gets the same record."""
    response = results[0] if results else ""
    letter = parse_answer(response).letter
    record = {{
        "id": doc["id"],
        "type_id": doc["type_id"],
        "dimension": doc["dimension"],
        "predicted_answer": letter,
        "correct": letter is not None and letter == str(doc["correct_answer"]).strip().upper(),
    }}
    names = ["dyn3d_accuracy"] + ["dyn3d_" + d for d in DIMENSIONS] + ["dyn3d_" + t for t in TYPES]
    return {{name: record for name in names}}


def _accuracy(results, key=None, value=None):
    rows = [r for r in results if key is None or r[key] == value]
    return sum(bool(r["correct"]) for r in rows) / len(rows) if rows else 0.0


def aggregate_accuracy(results):
    return _accuracy(results)

{agg_fns}
'''


def _metric_names(types: Sequence[str], dims: Sequence[str]) -> list[tuple[str, str]]:
    return ([("dyn3d_accuracy", "aggregate_accuracy")]
            + [(f"dyn3d_{d}", f"aggregate_dimension_{d}") for d in dims]
            + [(f"dyn3d_{t}", f"aggregate_type_{t}") for t in types])


def visual_function(frame_set: str) -> str:
    """The name of ``utils.py``'s ``doc_to_visual`` function of a frame set (a Python identifier).

    Example:
        >>> visual_function("se3fps"), visual_function("my-set")
        ('doc_to_visual', 'doc_to_visual_my_set')
    """
    return "doc_to_visual" if frame_set == DEFAULT_FRAME_SET else "doc_to_visual_" + frame_set.replace("-", "_")


def task_yaml(task: str, frame_set: str, task_dir: Path, types: Sequence[str], dims: Sequence[str]) -> str:
    """The YAML of one lmms-eval task over the questions of ``task_dir``."""
    visual = visual_function(frame_set)
    metrics = "".join(
        f"  - metric: {m}\n    aggregation: !function utils.{fn}\n    higher_is_better: true\n"
        for m, fn in _metric_names(types, dims)
    )
    return (
        f"# Dyn-3D, frame set {frame_set!r}; written by `dyn3d bench export --format lmms-eval`.\n"
        "# utils.py imports dyn3d (pip install dyn3d): its prompt, frame lookup and answer parser.\n"
        f"task: {task}\n"
        f"dataset_path: {json.dumps(str(task_dir.resolve()))}\n"
        "dataset_kwargs:\n"
        "  data_files:\n"
        f"    test: {LMMS_QUESTIONS}\n"
        "test_split: test\n"
        "output_type: generate_until\n"
        f"doc_to_visual: !function utils.{visual}\n"
        "doc_to_text: !function utils.doc_to_text\n"
        "doc_to_target: correct_answer\n"
        "generation_kwargs:\n"
        "  max_new_tokens: 256\n"
        "  temperature: 0\n"
        "  do_sample: false\n"
        "  num_beams: 1\n"
        "process_results: !function utils.process_results\n"
        f"metric_list:\n{metrics}"
        "metadata:\n"
        "  version: 1.0\n"
    )


def export_lmms_eval(out: str | Path, dest: str | Path | None = None, *,
                     frame_sets: Sequence[str] | None = None) -> dict[str, Any]:
    """Write the build in ``out`` as an lmms-eval task folder ``dest`` (default ``out/export/lmms-eval``).

    Args:
        out: a merged build (``questions.jsonl``, ``frames/``).
        dest: the task folder (pass it to ``lmms-eval --include_path``).
        frame_sets: one task per frame set (default: those every question carries, a user's
            samplers included, as for the ``hf`` export; SE(3)-FPS is the task ``dyn3d``, another
            set ``s`` the task ``dyn3d_s``).

    Returns:
        ``{task, tasks, rows, dest}``.

    Raises:
        ValueError: no ``questions.jsonl``, or a question without SE(3)-FPS frames.
    """
    out = Path(out)
    dest = Path(dest) if dest is not None else out / "export" / "lmms-eval"
    qpath, rows = build_questions(out)
    frame_sets = shared_frame_sets(rows) if frame_sets is None else [
        check_frame_set_name(s, "export_lmms_eval: frame_sets") for s in frame_sets]
    if DEFAULT_FRAME_SET not in frame_sets:
        raise ValueError(f"{qpath}: every question needs its {DEFAULT_FRAME_SET!r} frames (field 'frame_sets')")
    fns = {s: visual_function(s) for s in frame_sets}
    if len(set(fns.values())) < len(fns):
        raise ValueError(f"{qpath}: frame sets {sorted(fns)} give one lmms-eval function name twice "
                         "('-' becomes '_'); rename one")
    dest.mkdir(parents=True, exist_ok=True)
    types = sorted({str(r.get("type_id", "")) for r in rows if r.get("type_id")},
                   key=lambda t: (t[:1], int(t[1:]) if t[1:].isdigit() else 0, t))
    dims = [d for d in ("kinematic", "spatial", "trajectory") if any(r.get("dimension") == d for r in rows)]
    dims += sorted({str(r["dimension"]) for r in rows if r.get("dimension")} - set(dims))
    records = []
    for r in rows:
        rec = question_record(r, DEFAULT_FRAME_SET, [])
        del rec["file_names"]
        records.append(rec)
    write_jsonl(dest / LMMS_QUESTIONS, records)
    visual_fns = "\n".join(f"def {fns[s]}(doc):\n    return _visual(doc, {s!r})\n\n" for s in frame_sets)
    agg_fns = "\n".join(
        [f"def aggregate_dimension_{d}(results):\n    return _accuracy(results, 'dimension', {d!r})\n\n"
         for d in dims]
        + [f"def aggregate_type_{t}(results):\n    return _accuracy(results, 'type_id', {t!r})\n\n" for t in types]
    )
    utils = _UTILS.format(rel=relative_root(out, dest), abs=str(out.resolve()), types=types, dims=dims,
                          visual_fns=visual_fns.rstrip() + "\n", agg_fns=agg_fns.rstrip())
    atomic_write_text(dest / "utils.py", utils + "\n")
    tasks = []
    for s in frame_sets:
        name = LMMS_TASK if s == DEFAULT_FRAME_SET else f"{LMMS_TASK}_{s}"
        atomic_write_text(dest / f"{name}.yaml", task_yaml(name, s, dest, types, dims))
        tasks.append(name)
    return {"task": LMMS_TASK, "tasks": tasks, "rows": len(rows), "dest": str(dest)}
