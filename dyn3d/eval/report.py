"""Aggregation of result rows into the paper's tables and plots (evaluation.md §4–§5).

(A little over 500 lines: the aggregation, its markdown tables and its two PNGs share one row
schema; the vision-ablation tables joined them.)

All aggregates are **micro-averages over questions**; unparsed rows count as wrong. Macro averages
(over types, over dimensions) are added as clearly labelled extra fields. Layouts:

* main results (paper Table 3): Kinematic | Spatial | Trajectory | Overall;
* pilot (paper Table 1): rows All / Spatial / Kinematic / Trajectory × the Δd buckets 0.1–5.0 m;
* breakdowns per type (sorted by (−total, type_name)), dimension, trajectory, Δd bucket;
* the option-shuffled B17 analysis: accuracy per true motion class, decoupled average, confusion
  matrix, per-trajectory accuracy;
* vision ablations (:func:`vision_ablation`): ``real − swapped`` / ``− blank`` / ``− shuffled`` per
  dimension with paired bootstrap CIs over questions (:mod:`dyn3d.eval.intervals`).
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.bench.questions.base import BENCHMARK_TYPES
from dyn3d.bench.questions.base import DIMENSIONS as _DIMENSION_OF_TYPE
from dyn3d.bench.questions.trajectory import MOTION_TYPES
from dyn3d.eval.results import write_summary
from dyn3d.spec import DELTA_D_BUCKETS, TRAJECTORY_NAMES

__all__ = [
    "TYPE_DIMENSIONS",
    "DIMENSIONS",
    "group_stats",
    "summarize",
    "shuffle_analysis",
    "motion_class",
    "markdown_tables",
    "write_reports",
    "plot_accuracy_vs_delta_d",
    "plot_confusion",
    "ABLATION_CONTRASTS",
    "vision_ablation",
    "vision_ablation_markdown",
    "write_vision_ablation",
]

# benchmark.md §5: Kinematic = B1–B6 and B19; Spatial = B7–B16; Trajectory = B17–B18. Only the 19
# benchmark types: a training-only type (AO) has no dimension in a benchmark report.
TYPE_DIMENSIONS: dict[str, str] = {t: _DIMENSION_OF_TYPE[t] for t in BENCHMARK_TYPES}
#: The dimensions in table order (first appearance over B1..B19).
DIMENSIONS: tuple[str, ...] = tuple(dict.fromkeys(TYPE_DIMENSIONS.values()))
DIMENSION_LABELS = {d: d.capitalize() for d in DIMENSIONS}
# The B17 classes of the shuffle analysis: the three moving motion types, and "other" for the rest.
MOTION_CLASSES: tuple[str, ...] = (*MOTION_TYPES[:3], "other")


def _dimension(row: Mapping[str, Any]) -> str | None:
    d = row.get("dimension")
    if d:
        return str(d).lower()
    return TYPE_DIMENSIONS.get(str(row.get("type_id") or row.get("type_name") or ""))


def group_stats(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """``total``, ``parsed``, ``correct``, ``accuracy``, ``parse_rate`` of a set of result rows.

    Example:
        >>> group_stats([{"predicted_answer": "A", "is_correct": True},
        ...              {"predicted_answer": None, "is_correct": False}])
        {'total': 2, 'parsed': 1, 'correct': 1, 'accuracy': 0.5, 'parse_rate': 0.5}
    """
    total = parsed = correct = 0
    for r in rows:
        total += 1
        parsed += r.get("predicted_answer") is not None
        correct += bool(r.get("is_correct"))
    return {
        "total": total,
        "parsed": parsed,
        "correct": correct,
        "accuracy": correct / total if total else 0.0,
        "parse_rate": parsed / total if total else 0.0,
    }


def _by(rows: Sequence[Mapping[str, Any]], key: Any) -> dict[Any, list[Mapping[str, Any]]]:
    groups: dict[Any, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[key(r)].append(r)
    return groups


def _bucket(r: Mapping[str, Any]) -> float | None:
    b = r.get("delta_d_bucket")
    return None if b is None else float(b)


def motion_class(text: str | None) -> str:
    """Motion-type class of a B17 option text (evaluation.md §5).

    Example:
        >>> motion_class("Translation plus rotation"), motion_class("pure rotation")
        ('translation plus rotation', 'pure rotation')
        >>> motion_class(None)
        'unparsed'
    """
    if text is None:
        return "unparsed"
    t = " ".join(str(text).lower().split())
    for c in MOTION_CLASSES[:3]:
        if t == c:
            return c
    if "rotat" in t and "translat" in t:
        return "translation plus rotation"
    if "rotat" in t:
        return "pure rotation"
    if "translat" in t:
        return "pure translation"
    return "other"


def shuffle_analysis(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The Visual-Kinematic Misalignment analysis of option-shuffled B17 rows (evaluation.md §5).

    Returns:
        ``by_class`` (accuracy per true motion class), ``decoupled_average`` (mean of the
        pure-rotation and pure-translation accuracies), ``confusion`` {true: {predicted: count}}
        with ``unparsed`` as a predicted class, ``confusion_rate`` (row-normalised),
        ``by_trajectory``, ``gold_positions`` (count of gold letters) and ``questions``.
    """
    by_true = _by(rows, lambda r: motion_class(r.get("answer_text")))
    by_class = {c: group_stats(by_true[c]) for c in (*MOTION_CLASSES, "unparsed") if c in by_true}
    confusion: dict[str, dict[str, int]] = {}
    for c, rs in by_true.items():
        counts = Counter(motion_class(r.get("predicted_text")) if r.get("predicted_answer") else "unparsed" for r in rs)
        confusion[c] = dict(sorted(counts.items()))
    rates = {
        c: {p: n / sum(row.values()) for p, n in row.items()} for c, row in confusion.items()
    }
    rot = by_class.get("pure rotation", {}).get("accuracy")
    tra = by_class.get("pure translation", {}).get("accuracy")
    traj = _by(rows, lambda r: r.get("trajectory_name"))
    return {
        "instances": len(rows),
        "questions": len({str(r.get("base_id", r.get("id"))) for r in rows}),
        "by_class": by_class,
        "decoupled_average": None if rot is None or tra is None else (rot + tra) / 2,
        "confusion": confusion,
        "confusion_rate": rates,
        "by_trajectory": [
            {"trajectory_name": k, **group_stats(traj[k])} for k in _traj_order(traj)
        ],
        "gold_positions": dict(sorted(Counter(str(r.get("correct_answer")) for r in rows).items())),
    }


def _traj_order(groups: Mapping[Any, Any]) -> list[Any]:
    known = [t for t in TRAJECTORY_NAMES if t in groups]
    return known + sorted((t for t in groups if t not in TRAJECTORY_NAMES), key=str)


def summarize(
    rows: Sequence[Mapping[str, Any]],
    protocol: Mapping[str, Any] | None = None,
    expected: int | None = None,
) -> dict[str, Any]:
    """The ``summary.json`` content (evaluation.md §4.1) of a list of result rows.

    Args:
        rows: result rows (``predicted_answer``, ``is_correct``, ``type_name``, …).
        protocol: the protocol block (frames sampler, model, …) stored as ``protocol``.
        expected: number of questions the run was meant to cover; ``missing`` = expected − total.

    Example:
        >>> rows = [{"type_name": "B1", "dimension": "kinematic", "predicted_answer": "A",
        ...          "is_correct": True, "delta_d_bucket": 0.1, "trajectory_name": "fast"}]
        >>> s = summarize(rows)
        >>> s["accuracy"], s["by_dimension"][0]["dimension"], s["pilot"]["kinematic"]["0.1"]
        (1.0, 'kinematic', 1.0)
    """
    rows = list(rows)
    out: dict[str, Any] = dict(group_stats(rows))
    types = _by(rows, lambda r: str(r.get("type_name")))
    by_type = [{"type_name": t, **group_stats(rs)} for t, rs in types.items()]
    by_type.sort(key=lambda d: (-d["total"], d["type_name"]))
    out["by_type"] = by_type
    dims = _by(rows, _dimension)
    dim_order = [d for d in DIMENSIONS if d in dims] + sorted(
        (d for d in dims if d not in DIMENSIONS), key=str
    )
    out["by_dimension"] = [{"dimension": d, **group_stats(dims[d])} for d in dim_order]
    traj = _by(rows, lambda r: r.get("trajectory_name"))
    out["by_trajectory"] = [{"trajectory_name": t, **group_stats(traj[t])} for t in _traj_order(traj)]
    buckets = _by(rows, _bucket)
    out["by_delta_d"] = [
        {"delta_d_bucket": b, **group_stats(buckets[b])}
        for b in sorted(b for b in buckets if b is not None)
    ] + ([{"delta_d_bucket": None, **group_stats(buckets[None])}] if None in buckets else [])
    # Table 1 layout: accuracy per (subset, bucket); counts beside it.
    pilot: dict[str, dict[str, float | None]] = {}
    pilot_counts: dict[str, dict[str, int]] = {}
    for name, subset in [("all", rows)] + [(d, dims.get(d, [])) for d in DIMENSIONS]:
        sb = _by(subset, _bucket)
        pilot[name] = {
            f"{b:g}": (group_stats(sb[b])["accuracy"] if sb.get(b) else None) for b in DELTA_D_BUCKETS
        }
        pilot_counts[name] = {f"{b:g}": len(sb.get(b, [])) for b in DELTA_D_BUCKETS}
    out["pilot"] = pilot
    out["pilot_counts"] = pilot_counts
    main = {d: (group_stats(dims[d])["accuracy"] if d in dims else None) for d in DIMENSIONS}
    main["overall"] = out["accuracy"]
    out["main"] = main
    out["macro"] = {
        "accuracy_over_types": (
            sum(t["accuracy"] for t in by_type) / len(by_type) if by_type else 0.0
        ),
        "accuracy_over_dimensions": (
            sum(d["accuracy"] for d in out["by_dimension"]) / len(out["by_dimension"])
            if out["by_dimension"]
            else 0.0
        ),
    }
    out["parse_rules"] = {str(k): v for k, v in sorted(Counter(r.get("parse_rule") for r in rows).items(), key=lambda kv: str(kv[0]))}
    if expected is not None:
        out["expected"] = int(expected)
        out["missing"] = int(expected) - len(rows)
    if any("shuffle_rotation" in r for r in rows):
        out["option_shuffle"] = shuffle_analysis([r for r in rows if "shuffle_rotation" in r])
    if protocol is not None:
        out["protocol"] = dict(protocol)
        # the vision ablation and the question filter change what every number means: top level
        out["frames_mode"] = protocol.get("frames_mode", "real")
        out["types"] = protocol.get("types")
    return out


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.2f}"


def _stats_table(title: str, key: str, groups: Sequence[Mapping[str, Any]]) -> list[str]:
    lines = [f"### {title}", "", f"| {key} | total | parsed | correct | accuracy % | parse rate % |"]
    lines.append("|---|---|---|---|---|---|")
    for g in groups:
        lines.append(
            f"| {g[key]} | {g['total']} | {g['parsed']} | {g['correct']} | {_pct(g['accuracy'])} "
            f"| {_pct(g['parse_rate'])} |"
        )
    return lines + [""]


def markdown_tables(summary: Mapping[str, Any], model: str | None = None) -> str:
    """Markdown tables of a summary in the paper's layouts (main results, Table 1, breakdowns)."""
    from dyn3d.eval.registry import model_label

    model = model_label(model or str(summary.get("protocol", {}).get("model", "model")))
    m = summary["main"]
    lines = [
        f"# Dyn-3D results: {model}",
        "",
        f"{summary['total']} questions, accuracy {_pct(summary['accuracy'])} %, "
        f"parse rate {_pct(summary['parse_rate'])} %.",
        "",
        f"Frames: {summary.get('protocol', {}).get('frames', '–')} keyframes, mode "
        f"`{summary.get('frames_mode', 'real')}`; protocol `{summary.get('protocol', {}).get('protocol', 'generate')}`"
        + (f"; types {', '.join(summary['types'])}" if summary.get("types") else "") + ".",
        "",
        "### Main results (paper Table 3 layout, accuracy %)",
        "",
        "| model | Kinematic | Spatial | Trajectory | Overall |",
        "|---|---|---|---|---|",
        f"| {model} | {_pct(m['kinematic'])} | {_pct(m['spatial'])} | {_pct(m['trajectory'])} "
        f"| {_pct(m['overall'])} |",
        "",
        "### Accuracy by inter-frame displacement Δd (paper Table 1 layout, accuracy %)",
        "",
        "| subset | " + " | ".join(f"{b:g} m" for b in DELTA_D_BUCKETS) + " |",
        "|---|" + "---|" * len(DELTA_D_BUCKETS),
    ]
    for name in ("all", "spatial", "kinematic", "trajectory"):
        cells = summary["pilot"][name]
        label = "All" if name == "all" else DIMENSION_LABELS[name]
        lines.append(f"| {label} | " + " | ".join(_pct(cells[f"{b:g}"]) for b in DELTA_D_BUCKETS) + " |")
    lines += ["", "Question counts:", "", "| subset | " + " | ".join(f"{b:g} m" for b in DELTA_D_BUCKETS) + " |"]
    lines.append("|---|" + "---|" * len(DELTA_D_BUCKETS))
    for name in ("all", "spatial", "kinematic", "trajectory"):
        cells = summary["pilot_counts"][name]
        label = "All" if name == "all" else DIMENSION_LABELS[name]
        lines.append(f"| {label} | " + " | ".join(str(cells[f"{b:g}"]) for b in DELTA_D_BUCKETS) + " |")
    lines.append("")
    lines += _stats_table("Per dimension", "dimension", summary["by_dimension"])
    lines += _stats_table("Per question type", "type_name", summary["by_type"])
    lines += _stats_table("Per trajectory", "trajectory_name", summary["by_trajectory"])
    lines += _stats_table("Per Δd bucket (m)", "delta_d_bucket", summary["by_delta_d"])
    lines += [
        "### Parse rate",
        "",
        f"{summary['parsed']} / {summary['total']} responses parsed ({_pct(summary['parse_rate'])} %); "
        "rules used: "
        + ", ".join(f"rule {k}: {v}" for k, v in summary.get("parse_rules", {}).items()),
        "",
    ]
    sh = summary.get("option_shuffle")
    if sh:
        lines += [
            f"### Option-shuffled B17 ({sh['questions']} questions, {sh['instances']} instances)",
            "",
            "| true class | instances | accuracy % |",
            "|---|---|---|",
        ]
        for c, st in sh["by_class"].items():
            lines.append(f"| {c} | {st['total']} | {_pct(st['accuracy'])} |")
        lines += ["", f"Decoupled average (pure rotation, pure translation): {_pct(sh['decoupled_average'])} %", ""]
        preds = sorted({p for row in sh["confusion"].values() for p in row})
        lines += ["Confusion matrix (rows: true, columns: predicted; % of the row):", ""]
        lines += ["| true \\ predicted | " + " | ".join(preds) + " |", "|---|" + "---|" * len(preds)]
        for c, row in sh["confusion_rate"].items():
            lines.append(f"| {c} | " + " | ".join(_pct(row.get(p, 0.0)) for p in preds) + " |")
        lines.append("")
        lines += _stats_table("Option-shuffled B17 per trajectory", "trajectory_name", sh["by_trajectory"])
    return "\n".join(lines)


def plot_accuracy_vs_delta_d(summary: Mapping[str, Any], path: str | Path) -> Path:
    """Accuracy (%) vs Δd bucket, one line per dimension and one for all questions (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for name in ("all", *DIMENSIONS):
        cells = summary["pilot"][name]
        xs = [b for b in DELTA_D_BUCKETS if cells[f"{b:g}"] is not None]
        ys = [100 * cells[f"{b:g}"] for b in xs]
        if xs:
            ax.plot(xs, ys, marker="o", label="All" if name == "all" else DIMENSION_LABELS[name],
                    linewidth=2.5 if name == "all" else 1.5)
    ax.axhline(25, color="gray", linestyle="--", linewidth=1, label="chance (25 %)")
    ax.set_xscale("log")
    ax.set_xticks(DELTA_D_BUCKETS, [f"{b:g}" for b in DELTA_D_BUCKETS])
    ax.set_xlabel("inter-frame displacement Δd (m)")
    ax.set_ylabel("accuracy (%)")
    ax.set_ylim(0, 100)
    ax.set_title(str(summary.get("protocol", {}).get("model", "")))
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_confusion(shuffle: Mapping[str, Any], path: str | Path) -> Path:
    """Row-normalised confusion matrix of true vs predicted motion type (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    true = list(shuffle["confusion_rate"])
    preds = sorted({p for row in shuffle["confusion_rate"].values() for p in row})
    mat = np.array([[shuffle["confusion_rate"][t].get(p, 0.0) for p in preds] for t in true])
    fig, ax = plt.subplots(figsize=(1.6 * len(preds) + 2, 1.0 * len(true) + 1.5), dpi=120)
    im = ax.imshow(100 * mat, vmin=0, vmax=100, cmap="Blues")
    ax.set_xticks(range(len(preds)), preds, rotation=30, ha="right")
    ax.set_yticks(range(len(true)), true)
    for i in range(len(true)):
        for j in range(len(preds)):
            ax.text(j, i, f"{100 * mat[i, j]:.1f}", ha="center", va="center",
                    color="white" if mat[i, j] > 0.5 else "black", fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    fig.colorbar(im, ax=ax, label="% of true class")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_reports(summary: Mapping[str, Any], out: str | Path, plots: bool = True) -> list[Path]:
    """Write ``summary.json``, ``tables.md`` and (optionally) the PNG plots into ``out``."""
    out = Path(out)
    written = write_summary(summary, out, markdown_tables(summary))
    if plots and summary.get("total"):
        written.append(plot_accuracy_vs_delta_d(summary, out / "accuracy_vs_delta_d.png"))
        if summary.get("option_shuffle"):
            written.append(plot_confusion(summary["option_shuffle"], out / "b17_confusion.png"))
    return written


# --------------------------------------------------------------------------------------------
# vision ablations: real − swapped / blank / shuffled per dimension, paired over questions

#: The contrasts of the vision-ablation table: (the ablated mode, what a positive gap shows).
ABLATION_CONTRASTS: tuple[tuple[str, str], ...] = (
    ("swapped", "reads the motion"),
    ("blank", "uses the images at all"),
    ("shuffled", "uses their order"),
)


def _rows_of(source: Any) -> list[Mapping[str, Any]]:
    from dyn3d.eval.results import RESULTS_NAME, read_results

    if isinstance(source, str | Path):
        p = Path(source)
        p = p / RESULTS_NAME if p.is_dir() else p
        if not p.is_file():
            raise ValueError(f"vision_ablation: {p} does not exist")
        return read_results(p)
    return list(source)


def vision_ablation(
    results: Mapping[str, Any],
    *,
    model: str | None = None,
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, Any]:
    """``real − swapped``, ``real − blank``, ``real − shuffled`` per dimension with paired bootstrap CIs.

    Args:
        results: ``{frames mode: result rows or a results folder / results.jsonl}`` of one model;
            must hold ``"real"``. Modes missing from it are left out of the table.
        model: the model name printed (default: the rows' ``model``).
        n_boot, seed, level: the bootstrap (:func:`dyn3d.eval.intervals.paired_bootstrap_diff`).

    Returns:
        ``{"model", "level", "accuracy": {mode: {dimension: {"accuracy", "n"}}}, "contrasts": [
        {"contrast", "mode", "dimension", "n", "diff", "lo", "hi"}, …]}``; dimensions are the
        benchmark's (in table order) plus ``overall``. Questions are paired by ``str(id)``: only ids
        answered under both modes enter a contrast.

    Raises:
        ValueError: no ``real`` rows, or a folder that does not exist.

    Example:
        >>> real = [{"id": i, "dimension": "kinematic", "is_correct": i < 8} for i in range(10)]
        >>> swapped = [{"id": i, "dimension": "kinematic", "is_correct": i < 3} for i in range(10)]
        >>> t = vision_ablation({"real": real, "swapped": swapped}, n_boot=200)
        >>> c = t["contrasts"][0]
        >>> c["contrast"], c["dimension"], c["n"], round(c["diff"], 2)
        ('real − swapped', 'kinematic', 10, 0.5)
    """
    from dyn3d.eval.intervals import paired_bootstrap_diff

    rows = {mode: _rows_of(src) for mode, src in results.items()}
    if not rows.get("real"):
        raise ValueError("vision_ablation: needs the rows of frames mode 'real'")
    name = model or str(rows["real"][0].get("model", "model"))
    by_id = {mode: {str(r["id"]): r for r in rs} for mode, rs in rows.items()}
    dims_present = {(_dimension(r) or "other") for r in rows["real"]}
    dims = [d for d in DIMENSIONS if d in dims_present] + sorted(dims_present - set(DIMENSIONS)) + ["overall"]

    def in_dim(r: Mapping[str, Any], d: str) -> bool:
        return d == "overall" or (_dimension(r) or "other") == d

    accuracy: dict[str, dict[str, dict[str, Any]]] = {}
    for mode, rs in rows.items():
        accuracy[mode] = {}
        for d in dims:
            sel = [r for r in rs if in_dim(r, d)]
            accuracy[mode][d] = {"accuracy": group_stats(sel)["accuracy"] if sel else None, "n": len(sel)}
    contrasts = []
    for mode, _meaning in ABLATION_CONTRASTS:
        if mode not in by_id:
            continue
        for d in dims:
            ids = [i for i, r in by_id["real"].items() if i in by_id[mode] and in_dim(r, d)]
            ids.sort()
            entry: dict[str, Any] = {"contrast": f"real − {mode}", "mode": mode, "dimension": d, "n": len(ids)}
            if ids:
                a = [float(bool(by_id["real"][i].get("is_correct"))) for i in ids]
                b = [float(bool(by_id[mode][i].get("is_correct"))) for i in ids]
                entry["diff"], entry["lo"], entry["hi"] = paired_bootstrap_diff(
                    a, b, n_boot=n_boot, seed=seed, level=level
                )
            else:
                entry["diff"] = entry["lo"] = entry["hi"] = None
            contrasts.append(entry)
    return {"model": name, "level": level, "n_boot": n_boot, "seed": seed, "accuracy": accuracy,
            "contrasts": contrasts}


def vision_ablation_markdown(table: Mapping[str, Any]) -> str:
    """The vision-ablation table of :func:`vision_ablation` as Markdown (points, with the paired CI)."""
    from dyn3d.eval.registry import model_label

    level = int(round(100 * float(table.get("level", 0.95))))
    acc = table["accuracy"]
    dims = list(next(iter(acc.values())).keys())
    lines = [f"### Vision ablations: {model_label(str(table['model']))}", "",
             "Accuracy % per frames mode (n questions):", "",
             "| frames | " + " | ".join(DIMENSION_LABELS.get(d, d.capitalize()) for d in dims) + " |",
             "|---|" + "---|" * len(dims)]
    for mode, cells in acc.items():
        lines.append(f"| {mode} | " + " | ".join(
            f"{_pct(cells[d]['accuracy'])} (n={cells[d]['n']})" for d in dims) + " |")
    meaning = dict(ABLATION_CONTRASTS)
    lines += ["", f"Gaps in points, paired over questions, with the {level} % bootstrap CI "
              f"({table.get('n_boot')} resamples, seed {table.get('seed')}):", "",
              "| contrast | what a gap > 0 shows | " + " | ".join(DIMENSION_LABELS.get(d, d.capitalize()) for d in dims) + " |",
              "|---|---|" + "---|" * len(dims)]
    by = defaultdict(dict)
    for c in table["contrasts"]:
        by[c["contrast"]][c["dimension"]] = c
    for contrast, cells in by.items():
        mode = contrast.split(" − ")[-1]
        out = []
        for d in dims:
            c = cells.get(d)
            if not c or c["diff"] is None:
                out.append("–")
            else:
                out.append(f"{100 * c['diff']:+.1f} [{100 * c['lo']:+.1f}, {100 * c['hi']:+.1f}] (n={c['n']})")
        lines.append(f"| {contrast} | {meaning.get(mode, '')} | " + " | ".join(out) + " |")
    return "\n".join(lines) + "\n"


def write_vision_ablation(table: Mapping[str, Any], out: str | Path) -> list[Path]:
    """Write ``out/vision_ablation.json`` and ``out/vision_ablation.md`` atomically."""
    from dyn3d.io.atomic import atomic_write_text, json_text

    out = Path(out)
    return [
        atomic_write_text(out / "vision_ablation.json", json_text(dict(table), indent=2)),
        atomic_write_text(out / "vision_ablation.md", vision_ablation_markdown(table)),
    ]
