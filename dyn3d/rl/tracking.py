"""A JSON-lines tracker for ``accelerate`` (always on in dyn3d's trainers).

Every ``accelerator.log(values, step)`` appends one line ``{"step": step, **values}`` and flushes, so
a crashed run keeps everything logged so far. When a run resumes from step ``s``, lines with a step
after ``s`` (written after the checkpoint by the interrupted run) are dropped first, so the file
reads as one uninterrupted run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from accelerate.tracking import GeneralTracker

__all__ = ["JsonlTracker", "read_metrics"]


def _clean(v: Any) -> Any:
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class JsonlTracker(GeneralTracker):
    """Append metrics to ``path`` (one JSON object per step) and the run config to ``config.json``."""

    name = "jsonl"
    requires_logging_directory = False
    main_process_only = True

    def __init__(self, path: str | Path, *, resume_step: int | None = None) -> None:
        super().__init__()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume_step is not None and self.path.is_file():
            kept = []
            for line in self.path.read_text().splitlines():
                try:
                    if int(json.loads(line).get("step", -1)) <= resume_step:
                        kept.append(line)
                except (ValueError, AttributeError, TypeError):
                    continue
            self.path.write_text("".join(k + "\n" for k in kept))
        self._fh = self.path.open("a", encoding="utf-8")

    @property
    def tracker(self) -> Any:
        return self._fh

    def store_init_configuration(self, values: dict[str, Any]) -> None:
        (self.path.parent / "config.json").write_text(
            json.dumps(values, indent=2, sort_keys=True, default=str) + "\n"
        )

    def log(self, values: dict[str, Any], step: int | None = None, **kwargs: Any) -> None:
        row = {"step": step, **{k: _clean(v) for k, v in values.items()}}
        self._fh.write(json.dumps(row, sort_keys=False) + "\n")
        self._fh.flush()

    def finish(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """Read a metrics JSONL file written by :class:`JsonlTracker`."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
