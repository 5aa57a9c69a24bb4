"""The table reports: :class:`Setting` (which setting produced a report), :class:`Table` and
:func:`write_report` (``<name>.md`` + ``<name>.csv``)."""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dyn3d.io.atomic import atomic_write_text

__all__ = ["Setting", "Table", "write_report", "PAPER_SOURCE"]

#: How every section of the paper's numbers is labelled: they are quoted, never measured.
PAPER_SOURCE = "quoted from the Dyn-3D paper (evaluation.md §8), not measured here"


@dataclass(frozen=True)
class Setting:
    """Which setting produced a report (printed at the top of every table file).

    Attributes:
        embedded: True for the tiny offline model / baselines on embedded synthetic rooms.
        models: labels of the evaluated models.
        data: the benchmark (or VSI-Bench) directory.
        detail: extra words (number of rooms, frames, training steps).
    """

    embedded: bool
    models: tuple[str, ...] = ()
    data: str = ""
    detail: str = ""

    def banner(self) -> str:
        """One Markdown paragraph naming the setting.

        Example:
            >>> Setting(False, ("qwen3vl",), "/data/dyn3d").banner().startswith("**Setting: user")
            True
        """
        models = ", ".join(f"`{m}`" for m in self.models) or "none"
        if self.embedded:
            text = (
                "**Setting: tiny offline model on embedded synthetic rooms.** A tiny Qwen2.5-VL built from a "
                "config (`dyn3d.models.build_tiny_vlm`, random init; trained here only where a row says so) "
                "and the baselines on a small benchmark "
                f"built from procedural rooms ({self.data}). Models: {models}. These numbers show that "
                "the pipeline runs end to end; they are not the paper's setting and not comparable to it."
            )
        else:
            text = (
                f"**Setting: user model(s) and data.** Models: {models}; data: `{self.data}`. With the "
                "paper's checkpoints and the released Dyn-3D / VSI-Bench data this is the paper's setting."
            )
        return text + (f" {self.detail}" if self.detail else "")


@dataclass
class Table:
    """A titled table of cells; renders to Markdown and CSV.

    ``rows``: one list per row, each ``len(columns)`` cells long (None prints as "–").

    Example:
        >>> t = Table("Demo", ["model", "acc %"], [["random", 25.0]])
        >>> print(t.to_markdown())
        ### Demo
        <BLANKLINE>
        | model | acc % |
        |---|---|
        | random | 25.00 |
        <BLANKLINE>
    """

    title: str
    columns: list[str]
    rows: list[list[Any]]
    notes: list[str] = field(default_factory=list)
    #: decimals of float cells; None prints them as given (the paper's numbers keep their precision)
    decimals: int | None = 2

    def __post_init__(self) -> None:
        for r in self.rows:
            if len(r) != len(self.columns):
                raise ValueError(f"Table {self.title!r}: row {r} has {len(r)} cells, expected {len(self.columns)}")

    def _cell(self, v: Any) -> str:
        if v is None:
            return "–"
        if isinstance(v, float) and self.decimals is not None:
            return f"{v:.{self.decimals}f}"
        return str(v)

    def to_markdown(self) -> str:
        lines = [f"### {self.title}", "", "| " + " | ".join(self.columns) + " |",
                 "|" + "---|" * len(self.columns)]
        lines += ["| " + " | ".join(self._cell(v) for v in r) + " |" for r in self.rows]
        lines += [""] + [f"{n}\n" for n in self.notes]
        return "\n".join(lines)

    def csv_rows(self) -> list[list[str]]:
        return [[self.title, *("" if v is None else str(v) for v in r)] for r in self.rows]


def _pct(x: float | None) -> float | None:
    """A fraction as a percentage rounded to 2 decimals; None stays None.

    Example:
        >>> _pct(0.12345), _pct(None)
        (12.35, None)
    """
    return None if x is None else round(100.0 * float(x), 2)


def write_report(
    out: str | Path,
    name: str,
    title: str,
    setting: Setting,
    tables: Sequence[Table],
    *,
    paper: Sequence[Table] = (),
    images: Sequence[tuple[str, Path]] = (),
    extra_markdown: str = "",
) -> Path:
    """Write ``out/<name>.md`` (setting first, measured tables, images, then the paper's numbers in
    their own labelled section) and ``out/<name>.csv`` (measured cells only; first column = table).

    Both files are written atomically.

    Returns:
        the Markdown path.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md = [f"# {title}", "", setting.banner(), ""]
    md += [t.to_markdown() for t in tables]
    for caption, path in images:
        rel = os.path.relpath(path, out)
        md += [f"![{caption}]({rel})", ""]
    if extra_markdown:
        md += [extra_markdown, ""]
    if paper:
        md += ["## The paper's numbers", "", f"*{PAPER_SOURCE}; shown side by side for reference.*", ""]
        md += [t.to_markdown() for t in paper]
    path = atomic_write_text(out / f"{name}.md", "\n".join(md).rstrip() + "\n")
    width = max([len(t.columns) for t in tables] or [0])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for t in tables:
        w.writerow(["table", *t.columns] + [""] * (width - len(t.columns)))
        for r in t.csv_rows():
            w.writerow(r + [""] * (width + 1 - len(r)))
    atomic_write_text(out / f"{name}.csv", buf.getvalue())
    return path
