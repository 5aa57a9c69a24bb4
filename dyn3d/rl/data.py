"""RL and SFT rows (benchmark.md §9.3, §9.4) as datasets.

An RL row: ``prompt`` (user text with one ``<image>`` per frame), ``images`` (paths or PIL images),
``answer`` (the JSON string with ``ground_truth_answer`` and ``motion_truth``, or a bare letter),
optional ``sample_id``. An SFT row: ``messages`` ([user, assistant]) and ``images``.

Image paths are kept as stored; they may contain the authors' ``__PROJECT_ROOT__`` placeholder, which
the one image loader (:func:`dyn3d.models.images.load_images`) replaces by the dataset's
``project_root`` (relative paths are resolved against it). ``project_root`` defaults to the bench root
that ``dyn3d bench export`` recorded in ``export.json`` beside the file, else to the file's folder. Messages come from the one builder,
:meth:`dyn3d.models.policy.HFPolicy.build_messages`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from dyn3d.io.jsonl import iter_jsonl
from dyn3d.models.policy import IMAGE_MARKER
from dyn3d.rl.rewards import load_truth

__all__ = ["RLDataset", "SFTDataset", "read_jsonl"]


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """Training rows of a JSONL file, each tagged with ``_source`` (``file:line``) for errors.

    Raises:
        ValueError: as :func:`dyn3d.io.jsonl.iter_jsonl` (missing file, bad JSON, non-object line).
    """
    rows: list[dict[str, Any]] = []
    for lineno, row in iter_jsonl(path, what="training file"):
        row.setdefault("_source", f"{Path(path)}:{lineno}")
        rows.append(row)
    return rows


def _load_rows(
    rows: str | Path | Iterable[Mapping[str, Any]], project_root: str | Path | None
) -> tuple[list[dict[str, Any]], Path | None, Path | None]:
    """``(rows, source file or None, project root)``.

    A file's root defaults to the bench root its export recorded (``export.json`` beside it, see
    :func:`dyn3d.bench.export.export_project_root`), else to the file's folder.
    """
    if isinstance(rows, str | Path):
        from dyn3d.bench.export import export_project_root

        source = Path(rows)
        if project_root is not None:
            root = Path(project_root)
        else:
            root = export_project_root(source) or source.resolve().parent
        return read_jsonl(source), source, root
    return [dict(r) for r in rows], None, Path(project_root) if project_root is not None else None


class RLDataset:
    """RL rows (benchmark.md §9.3) from a JSONL file or an iterable of dicts.

    Rows lacking a prompt, images or a gold letter are skipped and counted in ``skipped``;
    a row whose ``<image>`` count differs from its number of images raises ``ValueError``.
    Converter fallbacks: ``frame_paths`` for ``images``; ``correct_answer`` or
    ``reward_metadata.ground_truth_answer`` for the gold letter; ``motion_truth`` or
    ``reward_metadata.motion_truth``.

    ``dataset[i]`` is a dict with ``prompt``, ``images`` (as stored), ``answer`` (the original column),
    ``ground_truth_answer``, ``motion_truth`` and ``sample_id``.
    """

    def __init__(
        self,
        rows: str | Path | Iterable[Mapping[str, Any]],
        *,
        project_root: str | Path | None = None,
        max_images_per_prompt: int | None = None,
    ) -> None:
        raw, source, self.project_root = _load_rows(rows, project_root)
        self.skipped = 0
        self.rows: list[dict[str, Any]] = []
        for i, row in enumerate(raw):
            where = str(row.get("_source", f"{source or 'rows'}[{i}]"))
            item = self._normalise(row, where)
            if item is None:
                self.skipped += 1
                continue
            if max_images_per_prompt is not None and len(item["images"]) > max_images_per_prompt:
                raise ValueError(
                    f"{where}: {len(item['images'])} images exceed max_images_per_prompt="
                    f"{max_images_per_prompt}"
                )
            self.rows.append(item)
        if not self.rows:
            raise ValueError(f"{source or 'rows'}: no usable RL rows ({self.skipped} skipped)")

    @staticmethod
    def _normalise(row: Mapping[str, Any], where: str) -> dict[str, Any] | None:
        prompt = row.get("prompt")
        images = row.get("images", row.get("frame_paths"))
        meta = row.get("reward_metadata") if isinstance(row.get("reward_metadata"), Mapping) else {}
        answer = row.get("answer")
        truth = load_truth(answer) if answer is not None else {"ground_truth_answer": None}
        gold = truth.get("ground_truth_answer") or row.get("correct_answer")
        gold = gold or meta.get("ground_truth_answer")
        mt = truth.get("motion_truth") or row.get("motion_truth") or meta.get("motion_truth") or {}
        if not isinstance(prompt, str) or not prompt or not isinstance(images, list) or not gold:
            return None
        n_markers = prompt.count(IMAGE_MARKER)
        if n_markers != len(images):
            raise ValueError(
                f"{where}: prompt has {n_markers} '{IMAGE_MARKER}' markers but {len(images)} images"
            )
        # Every other column of the row rides along, so a reward term sees the dataset's columns
        # the way TRL passes them; the normalised fields below take precedence on a clash.
        extra = {k: v for k, v in row.items() if isinstance(k, str)}
        return {
            **extra,
            "prompt": prompt,
            "images": list(images),
            "answer": answer if answer is not None else gold,
            "ground_truth_answer": str(gold),
            "motion_truth": dict(mt) if isinstance(mt, Mapping) else {},
            "sample_id": row.get("sample_id", row.get("source_row_id", where)),
            "where": where,
        }

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.rows[i]


class SFTDataset:
    """Answer-only SFT rows (benchmark.md §9.4): ``messages`` [user, assistant] and ``images``.

    The first two messages are used; the user content has one ``<image>`` per image (hard error
    otherwise, naming the row).
    """

    def __init__(
        self,
        rows: str | Path | Iterable[Mapping[str, Any]],
        *,
        project_root: str | Path | None = None,
    ) -> None:
        raw, source, self.project_root = _load_rows(rows, project_root)
        self.rows: list[dict[str, Any]] = []
        for i, row in enumerate(raw):
            where = str(row.get("_source", f"{source or 'rows'}[{i}]"))
            msgs = row.get("messages")
            if not isinstance(msgs, list) or len(msgs) < 2:
                raise ValueError(f"{where}: 'messages' must be a list of >= 2 messages")
            user, assistant = msgs[0], msgs[1]
            if not (isinstance(user, Mapping) and isinstance(assistant, Mapping)):
                raise ValueError(f"{where}: messages must be objects with 'role' and 'content'")
            if user.get("role") != "user" or assistant.get("role") != "assistant":
                raise ValueError(
                    f"{where}: expected roles ['user', 'assistant'], got "
                    f"[{user.get('role')!r}, {assistant.get('role')!r}]"
                )
            images = list(row.get("images") or [])
            text = str(user.get("content", ""))
            if text.count(IMAGE_MARKER) != len(images):
                raise ValueError(
                    f"{where}: user content has {text.count(IMAGE_MARKER)} '{IMAGE_MARKER}' markers "
                    f"but {len(images)} images"
                )
            answer = str(assistant.get("content", ""))
            if not answer:
                raise ValueError(f"{where}: empty assistant content")
            self.rows.append(
                {
                    "prompt": text,
                    "answer": answer,
                    "images": images,
                    "id": row.get("id", where),
                    "where": where,
                }
            )
        if not self.rows:
            raise ValueError(f"{source or 'rows'}: no SFT rows")

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.rows[i]
