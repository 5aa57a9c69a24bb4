"""A JSON-lines tracker for ``accelerate`` (always on in dyn3d's trainers).

Every ``accelerator.log(values, step)`` appends one line ``{"step": step, **values}`` and flushes, so
a crashed run keeps everything logged so far. When a run resumes from step ``s``, lines with a step
after ``s`` (written after the checkpoint by the interrupted run) are dropped first, so the file
reads as one uninterrupted run; a fresh run (``resume_step=0``) starts the file anew.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from accelerate.tracking import GeneralTracker

__all__ = ["JsonlTracker", "read_metrics", "plot_metrics", "truncate_jsonl", "DEFAULT_PLOT_KEYS"]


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

    def __init__(self, path: str | Path, *, resume_step: int = 0) -> None:
        super().__init__()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        truncate_jsonl(self.path, lambda row: int(row.get("step", -1)) <= resume_step)
        self._fh = self.path.open("a", encoding="utf-8")

    @property
    def tracker(self) -> Any:
        return self._fh

    def store_init_configuration(self, values: dict[str, Any]) -> None:
        (self.path.parent / "config.json").write_text(
            json.dumps(values, indent=2, sort_keys=True, default=str) + "\n"
        )

    def log(self, values: dict[str, Any], step: int | None = None, **kwargs: Any) -> None:
        from dyn3d.io.jsonl import append_jsonl

        row = {"step": step, **{k: _clean(v) for k, v in values.items()}}
        # a metric that is NaN is logged, not allowed to stop the run
        append_jsonl(self._fh, [row], allow_nan=True, sync=False)
        self._fh.flush()

    def finish(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def truncate_jsonl(path: str | Path, keep: Any) -> None:
    """Rewrite a JSONL file keeping the rows for which ``keep(row)`` is true (unreadable rows go)."""
    p = Path(path)
    if not p.is_file():
        return
    kept = []
    for line in p.read_text().splitlines():
        try:
            if keep(json.loads(line)):
                kept.append(line)
        except (ValueError, AttributeError, TypeError):
            continue
    p.write_text("".join(k + "\n" for k in kept))


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """Read a metrics JSONL file written by :class:`JsonlTracker`."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


#: Curves drawn by :func:`plot_metrics` when present (RL and SFT).
DEFAULT_PLOT_KEYS: tuple[str, ...] = (
    "reward",
    "rewards/answer/mean",
    "rewards/format/mean",
    "rewards/kinematic/mean",
    "loss",
    "kl",
    "clip_ratio/region_mean",
    "completions/mean_length",
    "eval_loss",
    "eval_accuracy",
    "lr",
)


def plot_metrics(
    path: str | Path, out_png: str | Path, keys: tuple[str, ...] | list[str] | None = None
) -> Path | None:
    """Plot training curves from a metrics JSONL file to a PNG (one panel per metric).

    Returns the PNG path, or ``None`` when none of ``keys`` was logged.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(path)
    wanted = [k for k in (keys or DEFAULT_PLOT_KEYS) if any(r.get(k) is not None for r in rows)]
    if not wanted:
        return None
    cols = min(3, len(wanted))
    nrows = math.ceil(len(wanted) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 2.8 * nrows), squeeze=False)
    for ax, key in zip(axes.flat, wanted):
        pts = [
            (r["step"], r[key])
            for r in rows
            if r.get(key) is not None and r.get("step") is not None
        ]
        ax.plot(
            [p[0] for p in pts], [p[1] for p in pts], marker="." if len(pts) < 50 else None, lw=1
        )
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(wanted) :]:
        ax.axis("off")
    fig.tight_layout()
    out = Path(out_png)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
