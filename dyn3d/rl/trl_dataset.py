"""Dyn-3D-Instruct RL rows in TRL's conversational multimodal layout (``GRPOTrainer``'s dataset).

TRL refuses dyn3d's RL rows as they are ("Multimodal training requires conversational prompts"):
its multimodal trainers want ``prompt`` as chat messages whose content parts hold
``{"type": "image"}`` placeholders, and ``images`` as an image column. :func:`trl_rows` makes those
rows with the one message builder (:func:`dyn3d.models.policy.chat_messages`: each ``<image>``
marker becomes an image part where it stands, so "Frame 1: <image>" keeps its frame next to its
label); :func:`to_trl_dataset` returns them as a ``datasets.Dataset`` with
``images: Sequence(Image())``; :func:`export_trl` writes the same as a folder that
``datasets.load_dataset(DIR)`` reads (an image folder: ``metadata.jsonl`` with ``file_names``, and
the frames hard-linked under ``frames/``, so the folder is self-contained and relocatable).

Columns (:data:`TRL_COLUMNS`): ``images``, ``prompt`` (the messages), ``answer`` (the RL row's
JSON string with ``ground_truth_answer`` and ``motion_truth``: what :func:`dyn3d.rl.as_trl_reward` reads),
``ground_truth_answer``, ``sample_id``, ``task_type``.

Example:
    >>> from dyn3d.rl.trl_dataset import trl_prompt
    >>> trl_prompt("Frame 1: <image>\\nQ?", 1)[0]["content"][1]
    {'type': 'image', 'text': None}
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dyn3d.bench.export_hf import link_or_copy
from dyn3d.io.jsonl import write_jsonl
from dyn3d.models.images import resolve_image_path
from dyn3d.models.policy import chat_messages

__all__ = ["TRL_COLUMNS", "export_trl", "to_trl_dataset", "trl_prompt", "trl_rows"]

#: The columns of a TRL row, in order.
TRL_COLUMNS: tuple[str, ...] = ("images", "prompt", "answer", "ground_truth_answer", "sample_id", "task_type")


def trl_prompt(prompt: str, num_images: int, *, where: str = "row") -> list[dict[str, Any]]:
    """TRL's conversational prompt of one RL row: one user message, images where the markers are.

    Every content part carries both ``type`` and ``text`` (``None`` for images), so the parts have
    one Arrow schema and ``datasets`` stores them without filling keys in.
    """
    messages = chat_messages(prompt, num_images, where=where)
    return [
        {"role": m["role"], "content": [{"type": p["type"], "text": p.get("text")} for p in m["content"]]}
        for m in messages
    ]


def trl_rows(rl_jsonl: str | Path, *, project_root: str | Path | None = None) -> list[dict[str, Any]]:
    """The RL rows of ``rl_jsonl`` as TRL rows, with absolute image paths.

    Args:
        rl_jsonl: a Dyn-3D-Instruct ``rl_train.jsonl`` (or any file :class:`dyn3d.rl.RLDataset` reads).
        project_root: the bench root; default as :class:`~dyn3d.rl.RLDataset` (the root recorded in
            ``export.json`` beside the file, else its folder).

    Raises:
        ValueError: a row's image does not exist (naming the row and the path), or as ``RLDataset``.
    """
    return _rows_and_root(rl_jsonl, project_root)[0]


def _rows_and_root(rl_jsonl: str | Path, project_root: str | Path | None) -> tuple[list[dict[str, Any]], Path]:
    from dyn3d.rl.data import RLDataset

    ds = RLDataset(rl_jsonl, project_root=project_root)
    out: list[dict[str, Any]] = []
    for row in ds.rows:
        images = [resolve_image_path(p, ds.project_root) for p in row["images"]]
        for p in images:
            if not p.is_file():
                raise ValueError(f"{row['where']}: image {p} does not exist")
        answer = row["answer"]
        out.append(
            {
                "images": [str(p.resolve()) for p in images],
                "prompt": trl_prompt(row["prompt"], len(images), where=row["where"]),
                "answer": answer if isinstance(answer, str) else json.dumps(answer, ensure_ascii=False),
                "ground_truth_answer": row["ground_truth_answer"],
                "sample_id": str(row["sample_id"]),
                "task_type": str(row.get("task_type") or ""),
            }
        )
    return out, Path(ds.project_root or ".").resolve()


def _features() -> Any:
    from datasets import Features, Image, Sequence, Value

    part = {"type": Value("string"), "text": Value("string")}
    return Features(
        {
            # images first, as datasets' image-folder builder orders the exported folder's columns
            "images": Sequence(Image()),
            "prompt": [{"role": Value("string"), "content": [part]}],
            "answer": Value("string"),
            "ground_truth_answer": Value("string"),
            "sample_id": Value("string"),
            "task_type": Value("string"),
        }
    )


def to_trl_dataset(rl_jsonl: str | Path, *, project_root: str | Path | None = None) -> Any:
    """The RL rows of ``rl_jsonl`` as a ``datasets.Dataset`` for TRL's ``GRPOTrainer``.

    ``images`` is a ``Sequence(Image())`` column of the frames' absolute paths (decoded lazily to
    PIL images); the other columns are those of :func:`trl_rows`.

    Example:
        >>> from dyn3d.rl import to_trl_dataset  # doctest: +SKIP
        >>> ds = to_trl_dataset("bench/instruct/rl_train.jsonl")  # doctest: +SKIP
        >>> ds[0]["images"][0].size, ds[0]["prompt"][0]["role"]  # doctest: +SKIP
        ((48, 32), 'user')
    """
    from datasets import Dataset

    rows = trl_rows(rl_jsonl, project_root=project_root)
    return Dataset.from_list(rows, features=_features())


def export_trl(
    rl_jsonl: str | Path, dest: str | Path, *, project_root: str | Path | None = None
) -> dict[str, Any]:
    """Write the TRL rows of ``rl_jsonl`` to ``dest`` as a folder ``datasets.load_dataset`` reads.

    Layout: ``dest/metadata.jsonl`` (one TRL row per line, ``images`` as ``file_names`` relative to
    ``dest``) and ``dest/frames/…`` (the frames, hard links where possible, named by their path
    under the bench root). ``load_dataset(dest, split="train")`` then equals
    :func:`to_trl_dataset` ``(rl_jsonl)`` with the image files of ``dest``.

    Returns:
        ``{rows, images, dest}``.
    """
    dest = Path(dest)
    rows, root = _rows_and_root(rl_jsonl, project_root)
    linked: dict[str, str] = {}
    lines: list[Mapping[str, Any]] = []
    for row in rows:
        names = []
        for p in row["images"]:
            if p not in linked:
                src = Path(p)
                try:
                    rel = src.relative_to(root).as_posix()
                except ValueError:  # outside the bench root: keep the absolute path's parts
                    rel = "external/" + src.as_posix().lstrip("/")
                linked[p] = f"frames/{rel}" if not rel.startswith("frames/") else rel
                link_or_copy(src, dest / linked[p])
            names.append(linked[p])
        meta: Mapping[str, Any] = {"file_names": names, **{k: v for k, v in row.items() if k != "images"}}
        lines.append(meta)
    write_jsonl(dest / "metadata.jsonl", lines)
    return {"rows": len(rows), "images": len(linked), "dest": str(dest)}
