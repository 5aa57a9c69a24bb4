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

from dyn3d.bench.questions.base import BENCHMARK_TYPES, DIMENSIONS
from dyn3d.bench.stem_prior import prior_report
from dyn3d.io.atomic import atomic_write_text
from dyn3d.spec import ANSWER_LETTERS, DELTA_D_BUCKETS, TRAJECTORY_NAMES

__all__ = [
    "PAPER_STATS",
    "compute_stats",
    "contact_sheet",
    "paper_targets",
    "review_sheets",
    "stats_markdown",
    "write_stats",
]

_DIMS = ("kinematic", "spatial", "trajectory")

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
    "per_trajectory_range": [2911, 3477],
}
#: Tolerances of issue 12's check of the ``paper`` profile: shares ± 2 points, counts ± 15 %.
SHARE_TOLERANCE_POINTS = 2.0
COUNT_TOLERANCE = 0.15


def paper_targets(s: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Each of the paper's named proportions beside the build's, with the tolerance and a verdict.

    Shares (the three dimensions) are compared as they are, within ±2 points; counts (questions,
    per dimension, traps, B17, B18, the least and the most questions of a trajectory type) are scaled to the
    build's number of videos (``count × videos / 835``) and compared within ±15 %. At the paper's
    scale (835 videos) the scaled counts are the paper's.

    Example:
        >>> s = {"num_questions": 100, "num_videos": 835, "by_dimension": {"kinematic": 19, "spatial": 72,
        ...      "trajectory": 9}, "traps": {"B4": 147, "B5": 30}, "by_type": {"B17": 835, "B18": 579},
        ...      "by_trajectory": {"fast": 2911, "slow": 3477}}
        >>> [(t["item"], t["met"]) for t in paper_targets(s)][7:9]
        [('traps B4', True), ('traps B5', False)]
    """
    p = PAPER_STATS
    n = s["num_questions"] or 1
    scale = (s.get("num_videos") or 0) / p["num_videos"]
    out: list[dict[str, Any]] = []

    def count(item: str, got: float, paper: float) -> None:
        want = paper * scale
        out.append({"item": item, "value": got, "paper": paper, "scaled": round(want, 1),
                    "tolerance": f"±{100 * COUNT_TOLERANCE:.0f} %",
                    "met": bool(want > 0 and abs(got - want) <= COUNT_TOLERANCE * want + 1e-9)})

    count("questions", s["num_questions"], p["num_questions"])
    for d in _DIMS:
        count(d, s["by_dimension"][d], p["by_dimension"][d])
    for d in _DIMS:
        got, want = 100.0 * s["by_dimension"][d] / n, 100.0 * p["by_dimension"][d] / p["num_questions"]
        out.append({"item": f"{d} %", "value": round(got, 1), "paper": round(want, 1), "scaled": round(want, 1),
                    "tolerance": f"±{SHARE_TOLERANCE_POINTS:g} points",
                    "met": abs(got - want) <= SHARE_TOLERANCE_POINTS + 1e-9})
    for t in ("B4", "B5"):
        count(f"traps {t}", s["traps"][t], p["traps"][t])
    for t in ("B17", "B18"):
        count(t, s["by_type"].get(t, 0), p["by_type"][t])
    per = list(s.get("by_trajectory", {}).values())
    lo, hi = p["per_trajectory_range"]
    count("per trajectory type, least", min(per) if per else 0, lo)
    count("per trajectory type, most", max(per) if per else 0, hi)
    return out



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
    dd: dict[str, dict[str, int]] = {k: {f"{b:.1f}": 0 for b in DELTA_D_BUCKETS} for k in ("all", *_DIMS)}
    for r in rows:
        key = f"{float(r['delta_d_bucket']):.1f}"
        dd["all"][key] = dd["all"].get(key, 0) + 1
        dd[str(r["dimension"])][key] = dd[str(r["dimension"])].get(key, 0) + 1
    traps = Counter(str(r["type_id"]) for r in rows if r.get("is_trap"))
    videos = {(r["scene_id"], r["trajectory_name"]) for r in rows}
    per_traj = [by_traj[t] for t in by_traj]
    out: dict[str, Any] = {
        "num_questions": n,
        "num_scenes": len({r["scene_id"] for r in rows}),
        "num_videos": len(videos),
        "by_dimension": {d: by_dim.get(d, 0) for d in _DIMS},
        "by_dimension_pct": {d: round(100.0 * by_dim.get(d, 0) / n, 1) if n else 0.0 for d in _DIMS},
        "by_type": {t: by_type[t] for t in sorted(by_type, key=_type_key)},
        "by_trajectory": {t: by_traj[t] for t in sorted(by_traj, key=lambda x: (TRAJECTORY_NAMES.index(x) if x in TRAJECTORY_NAMES else 9, x))},
        "trajectory_max_min_ratio": round(max(per_traj) / min(per_traj), 3) if per_traj and min(per_traj) else None,
        "by_delta_d": dd,
        "traps": {"total": sum(traps.values()), "B4": traps.get("B4", 0), "B5": traps.get("B5", 0)},
        "answer_letters": {x: letters.get(x, 0) for x in ANSWER_LETTERS},
        "answer_letters_pct": {x: round(100.0 * letters.get(x, 0) / n, 2) if n else 0.0 for x in ANSWER_LETTERS},
        "extra": dict(sorted(Counter(str(r["type_id"]) for r in extra_rows).items())),
        "text_prior": prior_report(rows),
        "paper": PAPER_STATS,
    }
    if n:
        out["paper_targets"] = paper_targets(out)
    return out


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
        vals = [row.get(f"{b:.1f}", 0) for b in DELTA_D_BUCKETS]
        pv = [p["by_delta_d"][key][f"{b:.1f}"] for b in DELTA_D_BUCKETS]
        lines.append(f"| {key} | " + " | ".join(str(v) for v in vals) + f" | {sum(vals)} |")
        lines.append(f"| {key} (paper) | " + " | ".join(str(v) for v in pv) + f" | {sum(pv)} |")
    # every one of the 19 types gets a row, zero included: a type the build never generates (B10 and
    # B15 once) shows up here instead of silently missing; the paper gives per-type counts only for
    # B17 / B18 (benchmark.md §7)
    lines += ["", "## Per type", "", "| type | dimension | questions | % | paper |", "|---|---|---|---|---|"]
    for k in sorted(set(BENCHMARK_TYPES) | set(s["by_type"]), key=_type_key):
        v = s["by_type"].get(k, 0)
        lines.append(f"| {k} | {DIMENSIONS.get(k, '')} | {v} | {100.0 * v / n:.1f} | {p['by_type'].get(k, '—')} |")
    lines += ["", "## Per trajectory", "", "| trajectory | questions |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in s["by_trajectory"].items()]
    lines.append("| (paper) | 2911 to 3477 per type |")
    # the proportions issue 12 names, scaled to this build's videos: the ``paper`` profile should meet
    # them at the paper's scale (167 scenes); a small build is expected to miss the small counts (B5)
    if s.get("num_videos"):
        lines += ["", f"## Against the paper's proportions (counts scaled to {s['num_videos']} of 835 videos)", "",
                  "| item | this build | paper | paper, scaled | tolerance | met |", "|---|---|---|---|---|---|"]
        for t in paper_targets(s):
            lines.append(f"| {t['item']} | {t['value']} | {t['paper']} | {t['scaled']} | {t['tolerance']} | "
                         f"{'yes' if t['met'] else 'no'} |")
    lines += ["", "## Answer letters", "", "| letter | questions | % |", "|---|---|---|"]
    lines += [f"| {x} | {s['answer_letters'][x]} | {s['answer_letters_pct'][x]} |" for x in ANSWER_LETTERS]
    if s.get("profile"):
        lines += ["", f"Build profile: `{s['profile']}` (dyn3d.bench.profiles)."]
    bal = s.get("balance")
    if bal:
        per = ", ".join(f"{k} {v}" for k, v in bal["dropped"].items()) or "none"
        lines += [f"Balancing (no answer text above {100 * bal['max_answer_share']:.0f} % of the questions that "
                  f"share a stem, in all scenes and in each half) dropped {bal['dropped_total']} of {bal['before']} questions: {per}."]
    tp = s.get("text_prior")
    if tp and tp["overall"]["n"]:
        lines += ["", "## Blind text prior (answers a model can read from the text)", "",
                  f"Most frequent answer text per question stem (back-off: numbers masked, overall), fitted on "
                  f"{tp['fit_scenes']} scenes and scored on the other {tp['test_scenes']} "
                  "(dyn3d.bench.stem_prior; the paper does not measure this).", "",
                  "| type / dimension | questions | text prior % | chance % |", "|---|---|---|---|"]
        for group in ("by_type", "by_dimension"):
            for k, c in tp[group].items():
                lines.append(f"| {k} | {c['n']} | {c['accuracy']} | {c['chance']} |")
        o = tp["overall"]
        lines.append(f"| all | {o['n']} | {o['accuracy']} | {o['chance']} |")
    skipped = s.get("skipped_types")
    if skipped:  # {type: {reason: [scene, ...]}}: types a scene could not answer (captures: no annotations)
        lines += ["", "## Question types not built", "", "| type | scenes | reason |", "|---|---|---|"]
        for k in sorted(skipped, key=_type_key):
            lines += [f"| {k} | {len(sc)} | {why} |" for why, sc in sorted(skipped[k].items())]
    if s.get("extra"):
        lines += ["", "## Extra training types (not in the benchmark)", "", "| type | questions |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in s["extra"].items()]
    return "\n".join(lines) + "\n"


def write_stats(stats: Mapping[str, Any], out: str | Path) -> tuple[Path, Path]:
    """Write ``stats.json`` and ``stats.md`` into ``out`` (each atomically)."""
    out = Path(out)
    pj, pm = out / "stats.json", out / "stats.md"
    # ASCII escapes and NaN allowed (json.dumps' defaults), unlike io.json_text: same bytes as before
    atomic_write_text(pj, json.dumps(stats, indent=1) + "\n")
    atomic_write_text(pm, stats_markdown(stats))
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


_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
#: the 12 edges: corner pairs whose sign patterns differ in exactly one axis
_EDGES = [(i, j) for i in range(8) for j in range(i + 1, 8) if int(np.abs(_SIGNS[i] - _SIGNS[j]).sum()) == 2]


def _obb_corners(obj: Mapping[str, Any]) -> np.ndarray:
    """``[8, 3]`` corners of a metadata object's box in the sign order of ``_SIGNS``."""
    R = np.asarray(obj["obb"]["rotation"], dtype=np.float64)
    half = np.asarray(obj["obb"]["axes_lengths"], dtype=np.float64) / 2.0
    return np.asarray(obj["centroid"], dtype=np.float64) + (_SIGNS * half) @ R.T


def review_sheets(
    out: str | Path, *, per_type: int = 20, seed: int = 0, cols: int = 4, dest: str | Path | None = None
) -> list[Path]:
    """Manual-review sheets (benchmark.md §11.2 step 3): a fixed, seeded sample of ``per_type``
    questions of each type, each drawn as its keyframe with the referenced objects' projected boxes,
    the question, the options and the gold letter. Writes ``<dest>/<type>.png`` (default
    ``out/review``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import textwrap

    import matplotlib.pyplot as plt
    from PIL import Image

    from dyn3d.bench.questions import seeded_rng
    from dyn3d.io.jsonl import iter_jsonl
    from dyn3d.io.paths import resolve_inside, safe_component

    out = Path(out)
    extra = out / "extra_questions.jsonl"
    by_type: dict[str, list] = {}
    for src in [out / "questions.jsonl"] + ([extra] if extra.is_file() else []):
        for n, r in iter_jsonl(src, what="questions file"):
            # type_id names the sheet, scene_id / trajectory_name the frame read: all three are
            # path components, so a crafted row must not reach outside OUT.
            for key in ("scene_id", "trajectory_name"):
                safe_component(r.get(key), source=str(src), field=key, line=n)
            t = safe_component(r.get("type_id"), source=str(src), field="type_id", line=n)
            by_type.setdefault(t, []).append(r)
    review_root = Path(dest) if dest is not None else out / "review"
    written = []
    for t in sorted(by_type, key=_type_key):
        group = by_type[t]
        pick = [group[int(i)] for i in sorted(seeded_rng(seed, "review", t).permutation(len(group))[:per_type])]
        n_cols = max(1, min(cols, len(pick)))
        n_rows = (len(pick) + n_cols - 1) // n_cols
        fig, axes = plt.subplots(n_rows, n_cols, figsize=(4.2 * n_cols, 4.6 * n_rows), squeeze=False)
        for ax in axes.ravel():
            ax.axis("off")
        for ax, r in zip(axes.ravel(), pick):
            f = r["facts"].get("keyframe_index")
            frame = int(f) if f is not None else int(r["keyframe_indices"][0])
            sid, traj = r["scene_id"], r["trajectory_name"]
            # the review reads the build's own files: none may resolve outside it (a planted link)
            where = f"review of question {r.get('id')!r}"
            img_path = resolve_inside(out, "frames", sid, f"video_{traj}", f"frame_{frame:04d}.jpg", source=where)
            if img_path.is_file():
                with Image.open(img_path) as im:
                    ax.imshow(np.asarray(im.convert("RGB")))
            meta_path = resolve_inside(out, "metadata", sid, f"video_{traj}.meta.json", source=where)
            pose_path = resolve_inside(out, "videos", f"{sid}_hq", f"video_{traj}.json", source=where)
            ids = list(r["facts"].get("object_ids") or []) + list(r["facts"].get("reference_object_ids") or [])
            if ids and meta_path.is_file() and pose_path.is_file():
                meta = json.loads(meta_path.read_text(encoding="utf-8"))
                pose = json.loads(pose_path.read_text(encoding="utf-8"))
                c2w = np.asarray(pose["frames"][frame]["camera_to_world"], dtype=np.float64)
                K = meta["intrinsics"]
                for o in meta["objects"]:
                    if o["object_id"] not in ids:
                        continue
                    pc = (_obb_corners(o) - c2w[:3, 3]) @ c2w[:3, :3]
                    if (pc[:, 2] <= 0.05).any():
                        continue
                    u = K["fx"] * pc[:, 0] / pc[:, 2] + K["cx"]
                    v = K["fy"] * pc[:, 1] / pc[:, 2] + K["cy"]
                    for a, b in _EDGES:
                        ax.plot([u[a], u[b]], [v[a], v[b]], lw=0.8, color="yellow")
                    ax.text(float(u.mean()), float(v.mean()), o["label"], color="yellow", fontsize=6, clip_on=True)
                ax.set_xlim(0, meta["width"])
                ax.set_ylim(meta["height"], 0)
            text = "\n".join(textwrap.fill(line, 60) for line in r["question"].split("\n"))
            ax.set_title(f"{r['id']}  gold {r['correct_answer']}\n{text}", fontsize=5.5, loc="left")
        fig.subplots_adjust(wspace=0.05, hspace=0.45)
        path = resolve_inside(review_root, f"{t}.png", source=str(out / "questions.jsonl"), field="type_id")
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=90, metadata={"Software": None})
        plt.close(fig)
        written.append(path)
    return written
