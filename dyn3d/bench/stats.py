"""Dataset statistics in the layout of the paper (benchmark.md §7) and keyframe contact sheets.

:func:`compute_stats` counts questions per dimension, type, trajectory, Δd bucket (per dimension,
the paper's Table 1) and trap, plus the answer-letter balance; :func:`write_stats` writes
``stats.json`` and ``stats.md`` with the paper's numbers alongside. :func:`contact_sheet` draws the
keyframes of a video into one PNG (matplotlib, Agg).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PAPER_STATS", "compute_stats", "contact_sheet", "stats_markdown", "write_stats"]

_BUCKETS = (0.1, 0.5, 1.0, 2.0, 5.0)
_DIMS = ("kinematic", "spatial", "trajectory")
_TRAJ = ("fast", "smooth", "slow", "rotation", "translation")

#: The paper's statistics (benchmark.md §7) for side-by-side reporting.
PAPER_STATS: dict[str, Any] = {
    "num_questions": 16063,
    "num_scenes": 167,
    "num_videos": 835,
    "by_dimension": {"kinematic": 3023, "spatial": 11626, "trajectory": 1414},
    "traps": {"total": 168, "B4": 147, "B5": 21},
    "by_delta_d": {
        "all": {"0.1": 2969, "0.5": 1463, "1.0": 3845, "2.0": 5037, "5.0": 2749},
        "spatial": {"0.1": 2349, "0.5": 1051, "1.0": 2768, "2.0": 3576, "5.0": 1882},
        "kinematic": {"0.1": 449, "0.5": 292, "1.0": 729, "2.0": 971, "5.0": 582},
        "trajectory": {"0.1": 171, "0.5": 120, "1.0": 348, "2.0": 490, "5.0": 285},
    },
    "by_type": {"B17": 835, "B18": 579},
}


def _type_key(t: str) -> tuple[int, str]:
    return (int(t[1:]), t) if t[:1] == "B" and t[1:].isdigit() else (99, t)


def compute_stats(rows: Sequence[Mapping[str, Any]], extra_rows: Sequence[Mapping[str, Any]] = ()) -> dict[str, Any]:
    """Counts of a question set (benchmark rows; ``extra_rows`` are counted separately).

    Example:
        >>> s = compute_stats([{"type_id": "B1", "dimension": "kinematic", "trajectory_name": "fast",
        ...     "delta_d_bucket": 1.0, "is_trap": False, "correct_answer": "A", "scene_id": "s"}])
        >>> s["num_questions"], s["by_delta_d"]["all"]["1.0"]
        (1, 1)
    """
    n = len(rows)
    by_type = Counter(str(r["type_id"]) for r in rows)
    by_dim = Counter(str(r["dimension"]) for r in rows)
    by_traj = Counter(str(r["trajectory_name"]) for r in rows)
    letters = Counter(str(r["correct_answer"]) for r in rows)
    dd: dict[str, dict[str, int]] = {k: {f"{b:.1f}": 0 for b in _BUCKETS} for k in ("all", *_DIMS)}
    for r in rows:
        key = f"{float(r['delta_d_bucket']):.1f}"
        dd["all"][key] = dd["all"].get(key, 0) + 1
        dd[str(r["dimension"])][key] = dd[str(r["dimension"])].get(key, 0) + 1
    traps = Counter(str(r["type_id"]) for r in rows if r.get("is_trap"))
    videos = {(r["scene_id"], r["trajectory_name"]) for r in rows}
    per_traj = [by_traj[t] for t in by_traj]
    return {
        "num_questions": n,
        "num_scenes": len({r["scene_id"] for r in rows}),
        "num_videos": len(videos),
        "by_dimension": {d: by_dim.get(d, 0) for d in _DIMS},
        "by_dimension_pct": {d: round(100.0 * by_dim.get(d, 0) / n, 1) if n else 0.0 for d in _DIMS},
        "by_type": {t: by_type[t] for t in sorted(by_type, key=_type_key)},
        "by_trajectory": {t: by_traj[t] for t in sorted(by_traj, key=lambda x: (_TRAJ.index(x) if x in _TRAJ else 9, x))},
        "trajectory_max_min_ratio": round(max(per_traj) / min(per_traj), 3) if per_traj and min(per_traj) else None,
        "by_delta_d": dd,
        "traps": {"total": sum(traps.values()), "B4": traps.get("B4", 0), "B5": traps.get("B5", 0)},
        "answer_letters": {x: letters.get(x, 0) for x in "ABCD"},
        "answer_letters_pct": {x: round(100.0 * letters.get(x, 0) / n, 2) if n else 0.0 for x in "ABCD"},
        "extra": dict(sorted(Counter(str(r["type_id"]) for r in extra_rows).items())),
        "paper": PAPER_STATS,
    }


def stats_markdown(s: Mapping[str, Any]) -> str:
    """``stats.md``: the build's counts next to the paper's (benchmark.md §7, Table 1)."""
    p = PAPER_STATS
    n = s["num_questions"] or 1
    lines = [
        "# Dyn-3D build statistics",
        "",
        "| item | this build | paper |",
        "|---|---|---|",
        f"| questions | {s['num_questions']} | {p['num_questions']} |",
        f"| scenes / videos | {s['num_scenes']} / {s['num_videos']} | {p['num_scenes']} / {p['num_videos']} |",
    ]
    for d in _DIMS:
        pd = p["by_dimension"][d]
        lines.append(f"| {d} | {s['by_dimension'][d]} ({100.0 * s['by_dimension'][d] / n:.1f} %) | "
                     f"{pd} ({100.0 * pd / p['num_questions']:.1f} %) |")
    t = s["traps"]
    lines.append(f"| traps (B4 + B5) | {t['total']} = {t['B4']} + {t['B5']} | 168 = 147 + 21 |")
    lines.append(f"| trajectory max/min | {s['trajectory_max_min_ratio']} | 1.19 |")
    lines += ["", "## Δd buckets (question counts; decision D6)", "",
              "| subset | 0.1 m | 0.5 m | 1.0 m | 2.0 m | 5.0 m | total |", "|---|---|---|---|---|---|---|"]
    for key in ("all", *_DIMS):
        row = s["by_delta_d"][key]
        vals = [row.get(f"{b:.1f}", 0) for b in _BUCKETS]
        pv = [p["by_delta_d"][key][f"{b:.1f}"] for b in _BUCKETS]
        lines.append(f"| {key} | " + " | ".join(str(v) for v in vals) + f" | {sum(vals)} |")
        lines.append(f"| {key} (paper) | " + " | ".join(str(v) for v in pv) + f" | {sum(pv)} |")
    lines += ["", "## Per type", "", "| type | questions |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in s["by_type"].items()]
    lines += ["", "## Per trajectory", "", "| trajectory | questions |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in s["by_trajectory"].items()]
    lines += ["", "## Answer letters", "", "| letter | questions | % |", "|---|---|---|"]
    lines += [f"| {x} | {s['answer_letters'][x]} | {s['answer_letters_pct'][x]} |" for x in "ABCD"]
    if s.get("extra"):
        lines += ["", "## Extra training types (not in the benchmark)", "", "| type | questions |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in s["extra"].items()]
    return "\n".join(lines) + "\n"


def write_stats(stats: Mapping[str, Any], out: str | Path) -> tuple[Path, Path]:
    """Write ``stats.json`` and ``stats.md`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pj, pm = out / "stats.json", out / "stats.md"
    pj.write_text(json.dumps(stats, indent=1) + "\n", encoding="utf-8")
    pm.write_text(stats_markdown(stats), encoding="utf-8")
    return pj, pm


def contact_sheet(frames: Sequence[tuple[int, np.ndarray]], path: str | Path, *, title: str = "", cols: int = 4) -> Path:
    """One PNG with the given ``(frame_index, rgb uint8 [H, W, 3])`` frames in a grid.

    Example:
        >>> import tempfile, os
        >>> img = np.zeros((12, 18, 3), np.uint8)
        >>> with tempfile.TemporaryDirectory() as d:
        ...     p = contact_sheet([(0, img), (7, img)], os.path.join(d, "s.png"), title="demo")
        ...     p.stat().st_size > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not frames:
        raise ValueError(f"contact_sheet({path}): no frames")
    cols = max(1, min(cols, len(frames)))
    rows = (len(frames) + cols - 1) // cols
    h, w = frames[0][1].shape[:2]
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.6 * rows * h / w + 0.5), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (i, img) in zip(axes.ravel(), frames):
        ax.imshow(img)
        ax.set_title(f"frame {i}", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    # fixed metadata so the PNG bytes depend only on the pixels
    fig.savefig(path, dpi=80, metadata={"Software": None})
    plt.close(fig)
    return path
