"""The paper's reference numbers (evaluation.md §8, benchmark.md §7) and the tables that quote them.

They are only ever printed labelled as the paper's (:data:`dyn3d.experiments.table_report.PAPER_SOURCE`),
in a section of their own after the measured tables, never mixed into them.
"""

from __future__ import annotations

from typing import Any

from dyn3d.experiments.table_report import Table
from dyn3d.spec import DELTA_D_BUCKETS

__all__ = [
    "PAPER",
    "COMPARISON_COLUMNS",
    "paper_stats_tables",
    "paper_main_table",
    "paper_pilot_tables",
    "paper_b17_table",
    "paper_vsi_table",
    "paper_training_table",
    "paper_sampling_table",
]

#: The paper's numbers per table: ``pilot`` (Table 1), ``b17`` (the §3 pilot), ``main`` (Table 3),
#: ``vsi`` (Table 4), ``training`` (Table 5), ``sampling`` (Table 6) and ``comparison_row`` (the
#: Dyn-3D row of the benchmark comparison table).
PAPER: dict[str, Any] = {
    "pilot": {
        "model": "Qwen3.5-9B",
        "accuracy": {
            "All": (63.97, 51.59, 48.58, 42.56, 38.67),
            "Spatial": (67.53, 62.90, 57.08, 51.84, 52.76),
            "Kinematic": (69.71, 30.71, 31.29, 23.04, 9.66),
            "Trajectory": (0.00, 3.33, 17.24, 13.47, 4.91),
        },
        "counts": {
            "All": (2969, 1463, 3845, 5037, 2749),
            "Spatial": (2349, 1051, 2768, 3576, 1882),
            "Kinematic": (449, 292, 729, 971, 582),
            "Trajectory": (171, 120, 348, 490, 285),
        },
    },
    "b17": [
        # model, pure rotation %, pure translation %, decoupled %, rotation read as "translation plus rotation" %
        ("Qwen3.5-9B", 28.74, 5.69, 17.22, 71.26),
        ("Qwen3-VL-8B-Instruct", None, None, 13.70, 99.70),
        ("Qwen-VL-Max", None, None, 19.84, 100.00),
    ],
    "main": [
        ("GPT-4o", 45.3, 36.1, 40.2, 38.2),
        ("Qwen-VL-Max", 53.2, 46.2, 71.9, 49.8),
        ("LLaVA-Video", 40.7, 28.4, 61.8, 33.7),
        ("LLaVA-NeXT-Video", 19.1, 30.5, 34.3, 28.7),
        ("LLaVA-OneVision", 40.3, 28.1, 56.6, 32.9),
        ("Qwen2.5-VL-7B-Instruct", 30.7, 37.4, 44.3, 36.7),
        ("InternVL-3.5-8B", 52.0, 47.8, 70.4, 50.6),
        ("InternVL-3.5-8B + TempoVista", 64.5, 52.7, 77.7, 57.1),
        ("Qwen3-VL-8B-Instruct", 51.0, 47.6, 71.4, 50.3),
        ("Qwen3-VL-8B-Instruct + TempoVista", 62.6, 58.3, 81.8, 61.2),
    ],
    "vsi": [
        ("GPT-4o", 36.1, 37.0, 41.3, 28.5, 31.5),
        ("Gemini-1.5-Flash", 38.5, 37.7, 41.0, 37.8, 31.5),
        ("Gemini-1.5-Pro", 44.0, 51.3, 46.3, 34.6, 36.0),
        ("Qwen2.5-VL-7B-Instruct", 34.5, 38.0, 37.4, 28.0, 28.4),
        ("LLaVA-OneVision-7B", 34.1, 42.5, 35.2, 24.4, 29.4),
        ("LLaVA-NeXT-Video-7B", 39.1, 43.5, 42.4, 30.6, 34.0),
        ("InternVL-3.5-8B", 50.1, 52.4, 48.6, 55.1, 32.9),
        ("InternVL-3.5-8B + TempoVista", 50.7, 54.4, 48.1, 55.7, 34.5),
        ("Qwen3-VL-8B-Instruct", 51.3, 53.5, 47.9, 60.2, 32.0),
        ("Qwen3-VL-8B-Instruct + TempoVista", 55.6, 56.2, 51.7, 67.8, 34.0),
    ],
    "training": [
        ("(a) base model", 50.6, 50.3),
        ("(b) SFT only", 51.6, 52.6),
        ("(c) Base GSPO (λ = 0)", 55.5, 60.1),
        ("(d) Kinematic-GSPO", 57.1, 61.2),
    ],
    "sampling": [
        ("(a) uniform", 55.6, 59.7),
        ("(b) flow proxy", 55.1, 59.0),
        ("(c) oracle SE(3)-FPS", 57.1, 61.2),
    ],
    "comparison_row": ("Dyn-3D", "Video", "835", "16K", "✓", "✓", "✓", "✓"),
}

#: Columns of the paper's benchmark comparison table.
COMPARISON_COLUMNS = ["Benchmark", "Modality", "Videos", "QAs", "3D Spatial", "Ego-Motion",
                       "Counterfactual Render.", "Diagnostic Traps"]


def paper_stats_tables() -> list[Table]:
    """Benchmark statistics, questions per Δd bucket and the comparison row, as the paper gives them.

    Example:
        >>> [t.title for t in paper_stats_tables()][0]
        'Benchmark statistics (paper)'
    """
    from dyn3d.bench.stats import PAPER_STATS as P
    from dyn3d.eval.report import DIMENSIONS

    rows = [["questions", P["num_questions"]], ["scenes", P["num_scenes"]], ["videos", P["num_videos"]]]
    rows += [[f"{d} questions", P["by_dimension"][d]] for d in DIMENSIONS]
    rows.append(["diagnostic traps (B4 + B5)", "168 = 147 + 21"])
    dd = P["by_delta_d"]
    keys = [f"{b:.1f}" for b in DELTA_D_BUCKETS]
    return [
        Table("Benchmark statistics (paper)", ["item", "value"], rows),
        Table("Questions per Δd bucket (paper)", ["subset", *(f"{b:g} m" for b in DELTA_D_BUCKETS), "total"],
              [[s.capitalize(), *(dd[s][k] for k in keys), sum(dd[s][k] for k in keys)]
               for s in ("all", *DIMENSIONS)]),
        Table("Comparison table: the Dyn-3D row (paper)", COMPARISON_COLUMNS, [list(PAPER["comparison_row"])]),
    ]


def paper_main_table() -> Table:
    """Paper Table 3: Kinematic | Spatial | Trajectory | Overall per model."""
    return Table("Main results (paper Table 3)", ["model", "Kinematic", "Spatial", "Trajectory", "Overall"],
                 [list(r) for r in PAPER["main"]], decimals=None)


def paper_pilot_tables() -> list[Table]:
    """Paper Table 1: the pilot's accuracy and question count per Δd bucket and dimension."""
    p = PAPER["pilot"]
    cols = ["model", "subset", *(f"{b:g} m" for b in DELTA_D_BUCKETS)]
    return [Table("Pilot, accuracy by Δd (paper Table 1)", cols,
                  [[p["model"], k, *v] for k, v in p["accuracy"].items()], decimals=None),
            Table("Pilot, questions per cell (paper Table 1 #)", cols,
                  [[p["model"], k, *v] for k, v in p["counts"].items()])]


def paper_b17_table() -> Table:
    """The paper's B17 misalignment pilot (§3)."""
    return Table("B17 misalignment (paper §3 pilot)",
                 ["model", "pure rotation", "pure translation", "decoupled average",
                  "rotation read as translation plus rotation %"], [list(r) for r in PAPER["b17"]], decimals=None)


def paper_vsi_table() -> Table:
    """Paper Table 4: VSI-Bench MCQ accuracy, 32 frames."""
    from dyn3d.eval.vsi import VSI_TASK_ORDER

    return Table("VSI-Bench MCQ (paper Table 4, 32 frames)", ["model", "Overall", *VSI_TASK_ORDER],
                 [list(r) for r in PAPER["vsi"]], decimals=None)


def paper_training_table() -> Table:
    """Paper Table 5: the training-strategy ablation, overall accuracy."""
    return Table("Training-strategy ablation (paper Table 5, overall %)",
                 ["variant", "InternVL-3.5-8B", "Qwen3-VL-8B-Instruct"], [list(r) for r in PAPER["training"]],
                 decimals=None)


def paper_sampling_table() -> Table:
    """Paper Table 6: the frame-sampling ablation on the non-linear trajectories, overall accuracy."""
    return Table("Sampling ablation (paper Table 6, non-linear trajectories, overall %)",
                 ["frames", "InternVL-3.5-8B + TempoVista", "Qwen3-VL-8B-Instruct + TempoVista"],
                 [list(r) for r in PAPER["sampling"]], decimals=None)
