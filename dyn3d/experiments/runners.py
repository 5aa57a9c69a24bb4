"""The table runners: one ``run_*`` function per paper table, called by ``examples/table_*.py``.

Every runner works in one of two **settings** and its report says which at the top:

* **embedded** (``data=None``, no download): the rooms and tiny VLM of
  :mod:`dyn3d.experiments.embedded`, evaluated on the held-out room with the baselines;
* **user**: ``models`` name real checkpoints (model SPEC strings, :func:`dyn3d.eval.load_model`)
  and ``data`` a built Dyn-3D benchmark (or a VSI-Bench folder for :func:`run_vsi`).

Each runner evaluates (resumably: finished questions and trained models are reused), then writes
``<name>.md`` + ``<name>.csv`` (+ PNG plots) into ``out`` and returns the Markdown path. With
``paper=True`` the paper's numbers follow in their own labelled section.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dyn3d.experiments.embedded import (
    BASELINES,
    prepare_embedded_benchmark,
    prepare_tiny_vlm,
)
from dyn3d.experiments.evaluation import (
    _results_dir,
    _results_rows,
    _slug,
    evaluate_models,
    parse_model_arg,
    resolve_models,
)
from dyn3d.experiments.paper import (
    paper_b17_table,
    paper_main_table,
    paper_pilot_tables,
    paper_sampling_table,
    paper_stats_tables,
    paper_training_table,
    paper_vsi_table,
)
from dyn3d.experiments.table_report import Setting, Table, _pct, write_report
from dyn3d.experiments.tables import (
    b17_tables,
    main_results_table,
    pilot_tables,
    stats_tables,
    vsi_table,
)
from dyn3d.experiments.vsi import vsi_from_benchmark
from dyn3d.plots import plot_bars, plot_pilot
from dyn3d.spec import DEFAULT_FRAME_SET, NONLINEAR_TRAJECTORIES

__all__ = [
    "run_pilot_displacement",
    "run_b17_misalignment",
    "run_dataset_stats",
    "run_main_results",
    "run_vsi",
    "run_training_ablation",
    "run_sampling_ablation",
]


@dataclass
class _Context:
    setting: Setting
    bench: Path
    models: dict[str, Any]
    questions_file: str
    work: Path


def _context(
    out: Path, models: Sequence[str] | None, data: str | Path | None, quick: bool, progress: bool,
    workdir: str | Path | None, default_models: Sequence[str] = (*BASELINES, "tiny"),
) -> _Context:
    work = Path(workdir) if workdir is not None else out / "_work"
    if data is None:
        bench = prepare_embedded_benchmark(work, quick=quick, progress=progress)
        tiny = prepare_tiny_vlm(work) if any(parse_model_arg(m)[1].startswith("tiny") for m in (models or default_models)) else None
        specs = list(models or default_models)
        resolved = resolve_models(specs, bench=bench, tiny_dir=tiny)
        rooms = len(json.loads((bench / "split.json").read_text(encoding="utf-8"))["eval"])
        detail = (f"Evaluated on the {rooms} held-out room(s) of `{bench / 'split.json'}`"
                  f"{' (quick build: 96×64 renders, a fifth of the frames at 6 fps)' if quick else ''}.")
        setting = Setting(True, tuple(resolved), str(bench), detail)
        return _Context(setting, bench, resolved, "questions_eval.jsonl", work)
    bench = Path(data)
    if not (bench / "questions.jsonl").is_file():
        raise ValueError(f"--data {bench}: no questions.jsonl (a built Dyn-3D benchmark is expected)")
    if not models:
        raise ValueError("with --data, give the model(s) to evaluate with --model SPEC")
    resolved = resolve_models(models, bench=bench)
    return _Context(Setting(False, tuple(resolved), str(bench)), bench, resolved, "questions.jsonl", work)


def run_main_results(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                     quick: bool = False, paper: bool = False, progress: bool = True,
                     workdir: str | Path | None = None) -> Path:
    """Main results table (Kinematic / Spatial / Trajectory / Overall per model) → ``main_results.md``."""
    out = Path(out)
    ctx = _context(out, models, data, quick, progress, workdir)
    sums = evaluate_models(ctx.bench, ctx.models, _results_dir(ctx.work, DEFAULT_FRAME_SET), questions_file=ctx.questions_file,
                           progress=progress)
    table = main_results_table(sums)
    png = plot_bars(["Kinematic", "Spatial", "Trajectory", "Overall"], {r[0]: r[1:5] for r in table.rows},
                    out / "main_results.png", title="Dyn-3D accuracy per dimension")
    return write_report(out, "main_results", "Dyn-3D main results", ctx.setting, [table],
                        paper=[paper_main_table()] if paper else (), images=[("accuracy per dimension", png)])


def run_pilot_displacement(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                           quick: bool = False, paper: bool = False, progress: bool = True,
                           workdir: str | Path | None = None) -> Path:
    """Accuracy by Δd bucket and dimension (paper Table 1) → ``pilot_displacement.md`` + PNG."""
    out = Path(out)
    ctx = _context(out, models, data, quick, progress, workdir)
    sums = evaluate_models(ctx.bench, ctx.models, _results_dir(ctx.work, DEFAULT_FRAME_SET), questions_file=ctx.questions_file,
                           progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    png = plot_pilot(sums, out / "pilot_displacement.png")
    return write_report(out, "pilot_displacement", "Accuracy by inter-frame displacement Δd", ctx.setting,
                        pilot_tables(sums), paper=paper_pilot_tables() if paper else (),
                        images=[("accuracy vs Δd per dimension", png)])


def run_b17_misalignment(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                         quick: bool = False, paper: bool = False, progress: bool = True,
                         workdir: str | Path | None = None) -> Path:
    """Option-shuffled B17 evaluation and the motion-type confusion → ``b17_misalignment.md`` + PNGs."""
    from dyn3d.eval.report import plot_confusion

    out = Path(out)
    ctx = _context(out, models, data, quick, progress, workdir)
    sums = evaluate_models(ctx.bench, ctx.models, _results_dir(ctx.work, "b17_shuffle4"), option_shuffle=4,
                           questions_file=ctx.questions_file, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    images = [(f"{label}: confusion", plot_confusion(s["option_shuffle"], out / f"b17_confusion_{_slug(label)}.png"))
              for label, s in sums.items()]
    return write_report(out, "b17_misalignment", "Visual-Kinematic Misalignment: option-shuffled B17", ctx.setting,
                        b17_tables(sums), paper=[paper_b17_table()] if paper else (), images=images)


def run_dataset_stats(out: str | Path, *, data: str | Path | None = None, quick: bool = False, paper: bool = False,
                      progress: bool = True, workdir: str | Path | None = None) -> Path:
    """Benchmark statistics and the comparison table's Dyn-3D row → ``dataset_stats.md``.

    ``data``: a built benchmark (its ``stats.json``, or recomputed from ``questions.jsonl``)."""
    from dyn3d.bench.stats import compute_stats
    from dyn3d.io.jsonl import read_jsonl

    out = Path(out)
    if data is None:
        bench = prepare_embedded_benchmark(Path(workdir) if workdir else out / "_work", quick=quick, progress=progress)
        setting = Setting(True, (), str(bench), "Statistics of the whole embedded build (all rooms).")
    else:
        bench = Path(data)
        setting = Setting(False, (), str(bench))
    sp = bench / "stats.json"
    if sp.is_file():
        stats = json.loads(sp.read_text(encoding="utf-8"))
    elif (bench / "questions.jsonl").is_file():
        stats = compute_stats(read_jsonl(bench / "questions.jsonl"))
    else:
        raise ValueError(f"--data {bench}: neither stats.json nor questions.jsonl found")
    return write_report(out, "dataset_stats", "Dyn-3D benchmark statistics", setting, stats_tables(stats),
                        paper=paper_stats_tables() if paper else ())


def run_vsi(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
            quick: bool = False, paper: bool = False, progress: bool = True,
            workdir: str | Path | None = None, subset: str = "full") -> Path:
    """VSI-Bench MCQ table (paper Table 4) → ``vsi.md``.

    ``data``: a VSI-Bench folder (``test.jsonl``, ``frame_cache/``, ``pruned_ids.txt``; 32 frames).
    Default: a VSI-format set made from the embedded build's held-out room (:func:`vsi_from_benchmark`).
    """
    from dyn3d.eval.vsi import evaluate_vsi

    out = Path(out)
    work = Path(workdir) if workdir is not None else out / "_work"
    if data is None:
        bench = prepare_embedded_benchmark(work, quick=quick, progress=progress)
        vsi_dir = vsi_from_benchmark(bench, work / "vsi")
        # the oracle checks the VSI conversion itself: it must score 100 %
        specs = list(models or ("random", "oracle", "tiny"))
        tiny = prepare_tiny_vlm(work) if any(parse_model_arg(m)[1].startswith("tiny") for m in specs) else None
        resolved = resolve_models(specs, bench=bench, tiny_dir=tiny)
        num_frames = 8
        setting = Setting(True, tuple(resolved), str(vsi_dir),
                          "VSI-Bench-format questions made from the held-out embedded room (B12 → Rel. Distance, "
                          "B7/B8 → Rel. Direction, appearance order → App. Order; no Route Plan), 8 uniform frames.")
    else:
        vsi_dir = Path(data)
        if not models:
            raise ValueError("with --data, give the model(s) to evaluate with --model SPEC")
        resolved = resolve_models(models)
        num_frames = 32
        setting = Setting(False, tuple(resolved), str(vsi_dir), f"Subset: {subset}; 32 frames per video.")
    sums = {label: evaluate_vsi(vsi_dir, m, _results_dir(work, f"vsi_{subset}") / _slug(label), subset=subset,
                                num_frames=num_frames, model_name=label, progress=progress)
            for label, m in resolved.items()}
    return write_report(out, "vsi", "VSI-Bench MCQ", setting, [vsi_table(sums)], paper=[paper_vsi_table()] if paper else ())


def run_training_ablation(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                          quick: bool = False, paper: bool = False, progress: bool = True,
                          workdir: str | Path | None = None, steps: int | None = None) -> Path:
    """Training-strategy ablation: (a) base, (b) SFT only, (c) Base GSPO (λ = 0), (d) Kinematic-GSPO, all
    evaluated on the same questions.

    Embedded (no ``data``): :func:`dyn3d.experiments.training_ablation.run_training_ablation_embedded`
    with the ``cpu-kinematic-v2`` setting (``quick``: ``cpu-kinematic-v1-quick``) → ``table.md``.
    User setting → ``training_ablation.md``: ``models`` are the four trained checkpoints as
    ``LABEL=SPEC`` in the order (a)–(d) (train them with ``dyn3d train sft`` / ``dyn3d train gspo`` or
    ``accelerate launch``, see docs/cluster.md). ``steps`` is ignored (the setting fixes the budget).
    """
    out = Path(out)
    work = Path(workdir) if workdir is not None else out / "_work"
    if data is None:
        from dyn3d.experiments.training_ablation import (
            QUICK_SETTING,
            TRAINING_SETTING,
            run_training_ablation_embedded,
        )

        return run_training_ablation_embedded(out, setting=QUICK_SETTING if quick else TRAINING_SETTING,
                                              progress=progress, paper=paper)
    bench = Path(data)
    if not models or len(models) != 4:
        raise ValueError("with --data, give exactly four --model LABEL=SPEC: base, SFT only, Base GSPO, Kinematic-GSPO")
    resolved = resolve_models(models, bench=bench)
    setting = Setting(False, tuple(resolved), str(bench))
    qfile = "questions.jsonl"
    sums = evaluate_models(bench, resolved, _results_dir(work, "training_ablation"), questions_file=qfile,
                           progress=progress)
    rows = [[label, _pct(s["main"]["overall"]), _pct(s["main"]["kinematic"]), _pct(s["main"]["spatial"]),
             _pct(s["main"]["trajectory"]), s["total"]] for label, s in sums.items()]
    t = Table("Training-strategy ablation (Dyn-3D accuracy %)",
              ["variant", "Overall", "Kinematic", "Spatial", "Trajectory", "questions"], rows)
    return write_report(out, "training_ablation", "Training-strategy ablation", setting, [t],
                        paper=[paper_training_table()] if paper else ())


def run_sampling_ablation(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                          quick: bool = False, paper: bool = False, progress: bool = True,
                          workdir: str | Path | None = None) -> Path:
    """Frame-sampling ablation → ``sampling_ablation.md``: uniform, flow proxy and SE(3)-FPS (oracle
    poses) frames, overall accuracy on all videos and on the non-linear ones
    (:data:`dyn3d.spec.NONLINEAR_TRAJECTORIES`).

    The paper's Table 6 reports "under non-linear trajectories" without defining the subset; dyn3d
    takes the three smooth-path videos and leaves out the in-place rotation and the straight
    translation.
    """
    from dyn3d.eval.report import group_stats

    out = Path(out)
    ctx = _context(out, models, data, quick, progress, workdir, default_models=("geometry", "tiny"))
    names = {"uniform": "(a) uniform", "flow": "(b) flow proxy", "se3fps": "(c) oracle SE(3)-FPS"}
    rows = []
    for frames, name in names.items():
        res = _results_dir(ctx.work, frames)
        sums = evaluate_models(ctx.bench, ctx.models, res, frames=frames, questions_file=ctx.questions_file,
                               progress=progress)
        for label, s in sums.items():
            nl = [r for r in _results_rows(res, label) if r.get("trajectory_name") in NONLINEAR_TRAJECTORIES]
            g = group_stats(nl)
            rows.append([name, label, _pct(s["accuracy"]), s["total"], _pct(g["accuracy"]) if nl else None, g["total"]])
    t = Table("Sampling ablation (Dyn-3D accuracy %)",
              ["frames", "model", "Overall (all videos)", "questions (all)", "Overall (non-linear videos)", "questions (non-linear)"], rows)
    series: dict[str, list[float | None]] = {}
    for r in rows:
        series.setdefault(r[1], []).append(r[2])
    png = plot_bars([names[f] for f in names], series, out / "sampling_ablation.png",
                    title="Overall accuracy by keyframe sampler (all videos)")
    return write_report(out, "sampling_ablation", "Frame-sampling ablation", ctx.setting, [t],
                        paper=[paper_sampling_table()] if paper else (), images=[("overall accuracy by sampler", png)])
