"""RL and SFT rows (benchmark.md §9.3, §9.4) as datasets, and chat messages with image slots.

An RL row: ``prompt`` (user text with one ``<image>`` per frame), ``images`` (paths or PIL images),
``answer`` (the JSON string with ``ground_truth_answer`` and ``motion_truth``, or a bare letter),
optional ``sample_id``. An SFT row: ``messages`` ([user, assistant]) and ``images``.

Paths may contain the authors' ``__PROJECT_ROOT__`` placeholder; it is replaced by ``project_root``,
and relative paths are resolved against it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.jsonl import iter_jsonl
from dyn3d.rl.rewards import load_truth

__all__ = [
    "IMAGE_MARKER",
    "PROJECT_ROOT_PLACEHOLDER",
    "RLDataset",
    "SFTDataset",
    "read_jsonl",
    "build_messages",
    "load_images",
]

IMAGE_MARKER = "<image>"
PROJECT_ROOT_PLACEHOLDER = "__PROJECT_ROOT__"


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """Training rows of a JSONL file, each tagged with ``_source`` (``file:line``) for errors.

    Raises:
        ValueError: as :func:`dyn3d.jsonl.iter_jsonl` (missing file, bad JSON, non-object line).
    """
    rows: list[dict[str, Any]] = []
    for lineno, row in iter_jsonl(path, what="training file"):
        row.setdefault("_source", f"{Path(path)}:{lineno}")
        rows.append(row)
    return rows


def _load_rows(
    rows: str | Path | Iterable[Mapping[str, Any]], project_root: str | Path | None
) -> tuple[list[dict[str, Any]], Path | None, Path | None]:
    """``(rows, source file or None, project root)``; a file's root defaults to its folder."""
    if isinstance(rows, str | Path):
        source = Path(rows)
        root = Path(project_root) if project_root is not None else source.resolve().parent
        return read_jsonl(source), source, root
    return [dict(r) for r in rows], None, Path(project_root) if project_root is not None else None


def build_messages(
    user_text: str, num_images: int, *, system_prompt: str | None = None, where: str = "row"
) -> list[dict[str, Any]]:
    """Chat messages with the images placed where the ``<image>`` markers are.

    Args:
        user_text: text containing exactly ``num_images`` ``<image>`` markers.
        num_images: number of images of the row.

    Example:
        >>> from dyn3d.rl.data import build_messages
        >>> build_messages("<image><image>Which way?", 2)[0]["content"]
        [{'type': 'image'}, {'type': 'image'}, {'type': 'text', 'text': 'Which way?'}]
    """
    pieces = user_text.split(IMAGE_MARKER)
    if len(pieces) - 1 != num_images:
        raise ValueError(
            f"{where}: prompt has {len(pieces) - 1} '{IMAGE_MARKER}' markers but {num_images} images"
        )
    content: list[dict[str, Any]] = []
    for i, piece in enumerate(pieces):
        if i > 0:
            content.append({"type": "image"})
        if piece:
            content.append({"type": "text", "text": piece})
    messages: list[dict[str, Any]] = []
    if system_prompt:
        messages.append({"role": "system", "content": system_prompt})
    messages.append({"role": "user", "content": content})
    return messages


def _resolve(path: str, root: Path | None) -> Path:
    if root is not None:
        path = path.replace(PROJECT_ROOT_PLACEHOLDER, str(root))
    p = Path(path)
    if not p.is_absolute() and root is not None:
        p = root / p
    return p


def load_images(
    images: Sequence[Any], root: Path | None = None, *, where: str = "row"
) -> list[Any]:
    """Open image paths as RGB PIL images (PIL images pass through); ValueError on a missing file."""
    from PIL import Image

    out = []
    for item in images:
        if isinstance(item, Image.Image):
            out.append(item.convert("RGB"))
            continue
        p = _resolve(str(item), root)
        if not p.is_file():
            raise ValueError(f"{where}: image {p} does not exist")
        with Image.open(p) as im:
            out.append(im.convert("RGB"))
    return out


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
        return {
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
