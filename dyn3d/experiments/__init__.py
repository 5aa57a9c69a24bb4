"""The paper's experiments, one function per table, shared by ``examples/table_*.py`` and ``dyn3d demo``.

Every experiment runs in one of two **settings**, and every report says which at the top:

* **embedded** (the default, no download): a few procedural rooms of :mod:`dyn3d.scenes` are
  built into a small Dyn-3D benchmark (:func:`prepare_embedded_benchmark`) and evaluated with the
  baselines and a tiny random-init VLM (:func:`prepare_tiny_vlm`, loaded through the real
  ``from_pretrained`` path). The numbers show that the pipeline runs end to end; they say nothing
  about the paper's models.
* **user**: ``models`` name real checkpoints (model SPEC strings, :func:`dyn3d.eval.load_model`) and
  ``data`` a built Dyn-3D benchmark (the released one, or ``dyn3d bench build`` on ScanNet++) or a
  VSI-Bench folder — the paper's setting when those are the paper's checkpoints and data.

Each ``run_*`` function evaluates (resumably: finished questions and trained models are reused),
then writes ``<name>.md`` + ``<name>.csv`` (+ PNG plots) into ``out`` and returns the Markdown path.
The paper's own numbers (evaluation.md §8) are never mixed into the measured tables: with
``paper=True`` they are appended in a separate section labelled as quoted from the paper.

Aggregation is :mod:`dyn3d.eval.report` (``summarize``); evaluation is :func:`dyn3d.eval.evaluate`
and :func:`dyn3d.eval.evaluate_vsi`; training is :class:`dyn3d.rl.KinematicGSPO` and
:class:`dyn3d.rl.AnswerOnlySFT`; pictures are :mod:`dyn3d.plots`. This package only composes them:

* :mod:`~dyn3d.experiments.paper` -- the paper's reference numbers and the tables quoting them;
* :mod:`~dyn3d.experiments.table_report` -- :class:`Setting`, :class:`Table`, :func:`write_report`;
* :mod:`~dyn3d.experiments.embedded` -- the embedded setting: rooms → benchmark, the tiny VLM;
* :mod:`~dyn3d.experiments.evaluation` -- model SPEC strings → models → evaluated summaries;
* :mod:`~dyn3d.experiments.training` -- short SFT / GSPO runs of the tiny VLM;
* :mod:`~dyn3d.experiments.training_ablation` -- the training ablation on a CPU (named setting
  ``cpu-kinematic-v1``: a 1.2 M-parameter VLM from scratch, four arms, three seeds, held-out rooms);
* :mod:`~dyn3d.experiments.collapse` -- Kinematic Collapse measured: the baselines per kinematic and
  trajectory type (B4 = the rotation trap) with real, swapped and blank frames on 3 × 8 held-out rooms
  (its report: :mod:`~dyn3d.experiments.collapse_findings`, its numbers: :mod:`~dyn3d.experiments.collapse_cells`);
* :mod:`~dyn3d.experiments.tables` -- measured tables from summaries and statistics;
* :mod:`~dyn3d.experiments.vsi` -- a VSI-Bench-format set made from an embedded build;
* :mod:`~dyn3d.experiments.runners` -- the seven ``run_*`` table runners;
* :mod:`~dyn3d.experiments.cli` -- the command line of ``examples/table_*.py``.
"""

from __future__ import annotations

from dyn3d.experiments.cli import example_main, example_parser
from dyn3d.experiments.embedded import (
    BASELINES,
    embedded_build_config,
    prepare_embedded_benchmark,
    prepare_tiny_vlm,
    tiny_model_options,
)
from dyn3d.experiments.evaluation import evaluate_models, parse_model_arg, resolve_models
from dyn3d.experiments.paper import (
    PAPER,
    paper_b17_table,
    paper_main_table,
    paper_pilot_tables,
    paper_sampling_table,
    paper_stats_tables,
    paper_training_table,
    paper_vsi_table,
)
from dyn3d.experiments.runners import (
    run_b17_misalignment,
    run_dataset_stats,
    run_main_results,
    run_pilot_displacement,
    run_sampling_ablation,
    run_training_ablation,
    run_vsi,
)
from dyn3d.experiments.table_report import Setting, Table, write_report
from dyn3d.experiments.tables import (
    b17_tables,
    main_results_table,
    pilot_tables,
    stats_tables,
    vsi_table,
)
from dyn3d.experiments.training import train_tiny_gspo, train_tiny_sft
from dyn3d.experiments.vsi import vsi_from_benchmark
from dyn3d.plots import plot_bars, plot_reward_curve
from dyn3d.spec import NONLINEAR_TRAJECTORIES

__all__ = [
    "PAPER",
    "BASELINES",
    "NONLINEAR_TRAJECTORIES",
    "Setting",
    "Table",
    "embedded_build_config",
    "prepare_embedded_benchmark",
    "prepare_tiny_vlm",
    "tiny_model_options",
    "parse_model_arg",
    "resolve_models",
    "evaluate_models",
    "train_tiny_gspo",
    "train_tiny_sft",
    "write_report",
    "stats_tables",
    "main_results_table",
    "pilot_tables",
    "b17_tables",
    "vsi_table",
    "paper_stats_tables",
    "paper_main_table",
    "paper_pilot_tables",
    "paper_b17_table",
    "paper_vsi_table",
    "paper_training_table",
    "paper_sampling_table",
    "plot_reward_curve",
    "plot_bars",
    "vsi_from_benchmark",
    "run_pilot_displacement",
    "run_b17_misalignment",
    "run_dataset_stats",
    "run_main_results",
    "run_vsi",
    "run_training_ablation",
    "run_sampling_ablation",
    "example_parser",
    "example_main",
]
