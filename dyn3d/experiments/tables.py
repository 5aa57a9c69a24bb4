"""The measured tables, built from evaluation summaries and benchmark statistics.

Inputs are the dicts the library writes: ``stats.json`` (:func:`dyn3d.bench.stats.compute_stats`),
Dyn-3D summaries (:func:`dyn3d.eval.report.summarize`) and VSI summaries
(:func:`dyn3d.eval.vsi.evaluate_vsi`). Accuracies are printed as percentages.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from dyn3d.eval.registry import model_label
from dyn3d.eval.report import DIMENSIONS
from dyn3d.experiments.paper import COMPARISON_COLUMNS
from dyn3d.experiments.table_report import Table, _pct
from dyn3d.spec import ANSWER_LETTERS, DELTA_D_BUCKETS

__all__ = ["stats_tables", "main_results_table", "pilot_tables", "b17_tables", "vsi_table"]


def stats_tables(stats: Mapping[str, Any]) -> list[Table]:
    """Benchmark statistics (paper §3 layout) and the comparison table's Dyn-3D row, from
    ``stats.json`` (:func:`dyn3d.bench.stats.compute_stats`)."""
    n = stats["num_questions"]
    dim = stats["by_dimension"]
    rows = [["questions", n], ["scenes", stats["num_scenes"]], ["videos", stats["num_videos"]]]
    rows += [[f"{d} questions", f"{dim[d]} ({stats['by_dimension_pct'][d]:.1f} %)"] for d in DIMENSIONS]
    t = stats["traps"]
    rows.append(["diagnostic traps (B4 + B5)", f"{t['total']} = {t['B4']} + {t['B5']}"])
    rows.append(["trajectory max/min question ratio", stats.get("trajectory_max_min_ratio")])
    rows.append([f"answer letters {'/'.join(ANSWER_LETTERS)} %",
                 " / ".join(f"{stats['answer_letters_pct'][x]:.1f}" for x in ANSWER_LETTERS)])
    overview = Table("Benchmark statistics", ["item", "value"], rows)
    dd = stats["by_delta_d"]
    keys = [f"{b:.1f}" for b in DELTA_D_BUCKETS]
    delta = Table(
        "Questions per Δd bucket (decision D6)",
        ["subset", *(f"{b:g} m" for b in DELTA_D_BUCKETS), "total"],
        [[s.capitalize(), *(dd[s].get(k, 0) for k in keys), sum(dd[s].get(k, 0) for k in keys)]
         for s in ("all", *DIMENSIONS)],
    )
    types = Table("Questions per type", ["type", "questions"], [[k, v] for k, v in stats["by_type"].items()])
    trajs = Table("Questions per trajectory", ["trajectory", "questions"],
                  [[k, v] for k, v in stats["by_trajectory"].items()])
    comparison = Table(
        "Comparison table: the Dyn-3D row (this build)",
        COMPARISON_COLUMNS,
        [["Dyn-3D (this build)", "Video", stats["num_videos"], n, "✓", "✓", "✓",
          "✓" if t["total"] else "×"]],
    )
    return [overview, delta, types, trajs, comparison]


def main_results_table(summaries: Mapping[str, Mapping[str, Any]], title: str | None = None) -> Table:
    """Kinematic | Spatial | Trajectory | Overall (accuracy %) per model, plus parse rate and count."""
    rows = []
    for label, s in summaries.items():
        m = s["main"]
        # a metadata baseline (type-prior) carries its label in every table
        rows.append([model_label(label), _pct(m["kinematic"]), _pct(m["spatial"]), _pct(m["trajectory"]),
                     _pct(m["overall"]), _pct(s["parse_rate"]), s["total"]])
    return Table(title or "Main results (accuracy %, 8 SE(3)-FPS frames per video)",
                 ["model", "Kinematic", "Spatial", "Trajectory", "Overall", "parse rate %", "questions"], rows)


def pilot_tables(summaries: Mapping[str, Mapping[str, Any]], *, drop_empty: bool = False) -> list[Table]:
    """Accuracy by inter-frame displacement Δd bucket and dimension (paper Table 1 layout) per model,
    and the question counts per cell. ``drop_empty`` leaves out the buckets no model has a question in
    (a small benchmark's table would otherwise carry all-empty columns)."""
    buckets = list(DELTA_D_BUCKETS)
    if drop_empty:
        buckets = [b for b in buckets if any(s["pilot_counts"]["all"][f"{b:g}"] for s in summaries.values())]
    cols = ["model", "subset", *(f"{b:g} m" for b in buckets)]
    acc, cnt, seen = [], [], set()
    for label, s in summaries.items():
        counts = json.dumps(s["pilot_counts"], sort_keys=True)
        for name in ("all", *DIMENSIONS):
            cells = s["pilot"][name]
            sub = "All" if name == "all" else name.capitalize()
            acc.append([model_label(label), sub, *(_pct(cells[f"{b:g}"]) for b in buckets)])
            if counts not in seen:  # models evaluated on the same questions share one count table
                cnt.append([model_label(label), sub, *(s["pilot_counts"][name][f"{b:g}"] for b in buckets)])
        seen.add(counts)
    return [Table("Accuracy by Δd bucket (accuracy %; – = no question in the cell)", cols, acc),
            Table("Questions per Δd cell (#; one block per distinct question set)", cols, cnt)]


def b17_tables(summaries: Mapping[str, Mapping[str, Any]]) -> list[Table]:
    """Option-shuffled B17: accuracy per true motion class, decoupled average, the rate at which pure
    rotation is read as "translation plus rotation", confusion matrices and per-trajectory accuracy."""
    main, conf, traj = [], [], []
    for label, s in summaries.items():
        sh = s.get("option_shuffle")
        if not sh:
            raise ValueError(f"{label}: summary has no option_shuffle block (evaluate with option_shuffle=4)")
        bc = sh["by_class"]

        def acc(c: str, _bc: Mapping[str, Any] = bc) -> float | None:
            return _pct(_bc[c]["accuracy"]) if c in _bc else None

        rot_as_mixed = sh["confusion_rate"].get("pure rotation", {}).get("translation plus rotation")
        main.append([model_label(label), sh["questions"], sh["instances"], acc("pure rotation"), acc("pure translation"),
                     acc("translation plus rotation"), _pct(sh["decoupled_average"]), _pct(rot_as_mixed)])
        for true, row in sh["confusion"].items():
            for pred, count in row.items():
                conf.append([label, true, pred, count, _pct(sh["confusion_rate"][true][pred])])
        for t in sh["by_trajectory"]:
            traj.append([label, t["trajectory_name"], t["total"], _pct(t["accuracy"])])
    return [
        Table("Option-shuffled B17 (4 cyclic rotations; accuracy %)",
              ["model", "questions", "instances", "pure rotation", "pure translation", "translation plus rotation",
               "decoupled average", "rotation read as translation plus rotation %"], main),
        Table("Confusion of true vs predicted motion type", ["model", "true", "predicted", "instances", "% of true"], conf),
        Table("Option-shuffled B17 per trajectory", ["model", "trajectory", "instances", "accuracy %"], traj),
    ]


def vsi_table(summaries: Mapping[str, Mapping[str, Any]]) -> Table:
    """VSI-Bench MCQ table (paper Table 4 layout) from :func:`dyn3d.eval.vsi.evaluate_vsi` summaries."""
    from dyn3d.eval.vsi import VSI_TASK_ORDER

    rows = []
    for label, s in summaries.items():
        by = {t["task"]: t for t in s["by_task"]}
        rows.append([model_label(label), _pct(s["overall"]["accuracy"]),
                     *(_pct(by[t]["accuracy"]) if t in by else None for t in VSI_TASK_ORDER),
                     s["overall"]["total"]])
    return Table("VSI-Bench MCQ (accuracy %)", ["model", "Overall", *VSI_TASK_ORDER, "questions"], rows)
