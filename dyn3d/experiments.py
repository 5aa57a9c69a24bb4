"""The paper's experiments, one function per table, shared by ``examples/table_*.py`` and ``dyn3d demo``.

Every experiment runs in one of two **settings**, and every report says which at the top:

* **embedded** (the default, no download): a few procedural rooms of :mod:`dyn3d.bench.synthetic` are
  built into a small Dyn-3D benchmark (:func:`prepare_embedded_benchmark`) and evaluated with the
  baselines and a tiny random-init VLM (:func:`prepare_tiny_vlm`, loaded through the real
  ``from_pretrained`` path). The numbers show that the pipeline runs end to end; they say nothing
  about the paper's models.
* **user**: ``models`` name real checkpoints (model SPEC strings, :func:`dyn3d.models.load_model`) and
  ``data`` a built Dyn-3D benchmark (the released one, or ``dyn3d bench build`` on ScanNet++) or a
  VSI-Bench folder — the paper's setting when those are the paper's checkpoints and data.

Each ``run_*`` function evaluates (resumably: finished questions and trained models are reused),
then writes ``<name>.md`` + ``<name>.csv`` (+ PNG plots) into ``out`` and returns the Markdown path.
The paper's own numbers (evaluation.md §8) are never mixed into the measured tables: with
``paper=True`` they are appended in a separate section labelled as quoted from the paper.

Aggregation is :mod:`dyn3d.bench.report` (``summarize``); evaluation is
:func:`dyn3d.bench.evaluate.evaluate` and :func:`dyn3d.bench.vsi.evaluate_vsi`; training is
:class:`dyn3d.rl.KinematicGSPO` and :class:`dyn3d.rl.AnswerOnlySFT`. This module only composes them.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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
    "plot_reward_curve",
    "plot_bars",
    "plot_trajectories",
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

#: Baselines of the embedded setting, in report order.
BASELINES: tuple[str, ...] = ("random", "prior", "geometry", "oracle")
#: Trajectories counted as non-linear in the sampling ablation (paper Table 6 "under non-linear
#: trajectories"; the paper does not define the subset — dyn3d takes the three smooth-path videos and
#: leaves out the in-place rotation and the straight translation).
NONLINEAR_TRAJECTORIES: tuple[str, ...] = ("fast", "smooth", "slow")
DELTA_D_BUCKETS: tuple[float, ...] = (0.1, 0.5, 1.0, 2.0, 5.0)
_DIMS = ("kinematic", "spatial", "trajectory")

# The paper's reference numbers (evaluation.md §8, benchmark.md §7), only ever printed labelled as
# the paper's.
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
_PAPER_SOURCE = "quoted from the Dyn-3D paper (evaluation.md §8), not measured here"


# --------------------------------------------------------------------------------------------
# settings and tables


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
                "**Setting: tiny offline model on embedded synthetic rooms.** A random-init tiny "
                "Qwen2.5-VL (`dyn3d.models.build_tiny_vlm`) and the baselines on a small benchmark "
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
        md += ["## The paper's numbers", "", f"*{_PAPER_SOURCE}; shown side by side for reference.*", ""]
        md += [t.to_markdown() for t in paper]
    path = out / f"{name}.md"
    path.write_text("\n".join(md).rstrip() + "\n", encoding="utf-8")
    width = max([len(t.columns) for t in tables] or [0])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for t in tables:
        w.writerow(["table", *t.columns] + [""] * (width - len(t.columns)))
        for r in t.csv_rows():
            w.writerow(r + [""] * (width + 1 - len(r)))
    (out / f"{name}.csv").write_text(buf.getvalue(), encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# the embedded setting: rooms, benchmark, tiny model


def embedded_build_config(quick: bool = False, device: str | None = None) -> Any:
    """The :class:`~dyn3d.bench.build.BuildConfig` of the embedded setting.

    Full: the builder's defaults for embedded rooms — the paper's frame counts (150 / 450 / 900 /
    120 / 120 at 30 fps), k = 8, all three frame sets, 324×216 renders. Quick: 96×64 renders and a fifth of the frames at a fifth of the frame rate (6 fps), so
    every video keeps the paper's duration and speeds (a 30-frame "fast" video at 30 fps would
    move at ~6 m/s and its speed questions would be filtered as out of range).
    """
    import torch

    from dyn3d.bench.build import BuildConfig

    # the render device does not enter the build digest: a CPU and a GPU build resume each other
    dev = device or ("cuda" if torch.cuda.is_available() else "cpu")
    if not quick:
        return BuildConfig(device=dev)
    frames = {"fast": 30, "smooth": 90, "slow": 180, "rotation": 24, "translation": 24}
    return BuildConfig(width=96, height=64, fps=6.0, flow_max_side=96, trajectory_kwargs={"frames": frames},
                       device=dev)


def prepare_embedded_benchmark(
    root: str | Path,
    *,
    quick: bool = False,
    num_rooms: int | None = None,
    num_gaussians: int | None = None,
    progress: bool = True,
) -> Path:
    """Make the embedded rooms and build the benchmark from them (resumable); returns the build dir.

    Layout: ``root/rooms/synth_%05d`` (scenes), ``root/bench`` (the build, merged, with
    ``split.json``, ``questions_train.jsonl`` / ``questions_eval.jsonl`` and ``instruct/``). Rooms
    already written and scenes already built are skipped.

    Args:
        root: workspace folder.
        quick: the small build of :func:`embedded_build_config`.
        num_rooms: rooms (seeds 0..n-1); default 3 (quick: 2). At least 2, so that a training and a
            held-out evaluation room exist.
        num_gaussians: Gaussians per room (default 20,000; quick 4,000).
    """
    from dyn3d.bench.build import build
    from dyn3d.bench.export import export_instruct
    from dyn3d.bench.synthetic import make_room, room_scene_id

    n = num_rooms if num_rooms is not None else (2 if quick else 3)
    if n < 2:
        raise ValueError(f"num_rooms must be >= 2 (one training and one evaluation room), got {n}")
    ng = num_gaussians if num_gaussians is not None else (4000 if quick else 20_000)
    root = Path(root)
    rooms = root / "rooms"
    dirs = []
    for seed in range(n):
        d = rooms / room_scene_id(seed)
        if not (d / "synthetic_room.json").is_file():
            make_room(seed, rooms, num_gaussians=ng)
        dirs.append(d)
    bench = root / "bench"
    report = build(dirs, bench, embedded_build_config(quick), progress=progress)
    if report.failed:
        raise RuntimeError(f"{bench}: scenes failed to build: {report.failed}")
    if not (bench / "instruct" / "rl_train.jsonl").is_file() or report.built:
        export_instruct(bench)
    return bench


def prepare_tiny_vlm(root: str | Path, arch: str = "qwen2_5_vl", seed: int = 0) -> Path:
    """Write the tiny offline VLM once to ``root/models/tiny_<arch>`` (written to a temporary sibling
    and renamed, so an interrupted run never leaves half a checkpoint); returns its directory."""
    from dyn3d.models.tiny import build_tiny_vlm

    final = Path(root) / "models" / f"tiny_{arch}"
    if (final / "config.json").is_file():
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tiny_{arch}.", dir=final.parent))
    try:
        build_tiny_vlm(tmp, arch, seed)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return final


def tiny_model_options() -> dict[str, Any]:
    """Evaluation options of the tiny VLM: float32 (on the default device: ``cuda:$LOCAL_RANK`` when
    present, else CPU), a 56×56 pixel budget per frame (the tiny vision tower sees a handful of
    patches) and 16 new tokens (a random model never stops early)."""
    return {"dtype": "float32", "max_pixels": 56 * 56, "max_new_tokens": 16}


def parse_model_arg(text: str) -> tuple[str, str]:
    """``"LABEL=SPEC"`` or ``"SPEC"`` → ``(label, spec)``; the label defaults to the spec.

    Example:
        >>> parse_model_arg("qwen=hf:/ckpt/Qwen3-VL-8B-Instruct")
        ('qwen', 'hf:/ckpt/Qwen3-VL-8B-Instruct')
        >>> parse_model_arg("openai:http://h:8000/v1@m")
        ('openai:http://h:8000/v1@m', 'openai:http://h:8000/v1@m')
    """
    label, sep, spec = text.partition("=")
    if sep and label and ":" not in label and "/" not in label:
        return label.strip(), spec.strip()
    return text.strip(), text.strip()


def resolve_models(
    specs: Iterable[str],
    *,
    bench: str | Path | None = None,
    tiny_dir: str | Path | None = None,
    options: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Map ``[LABEL=]SPEC[,KEY=VALUE...]`` strings to built models.

    Shorthands: ``tiny`` (the tiny VLM in ``tiny_dir``; ``tiny:ADAPTER`` with a PEFT adapter),
    ``prior`` without a file (``<bench>/questions_train.jsonl``). ``KEY=VALUE`` pairs after the spec
    are that model's options (``hf:/ckpt/merged,adapter=/runs/gspo/adapter,dtype=bfloat16``);
    ``options`` go to every ``hf``/``internvl`` model.
    """
    from dyn3d.models import load_model
    from dyn3d.models.registry import coerce_value

    out: dict[str, Any] = {}
    for text in specs:
        label, spec = parse_model_arg(text)
        spec, *pairs = spec.split(",")
        per_model: dict[str, Any] = {}
        for pair in pairs:
            key, sep, value = pair.partition("=")
            if not sep or not key.strip():
                raise ValueError(f"model {text!r}: option {pair!r} is not KEY=VALUE")
            per_model[key.strip()] = coerce_value(value)
        if spec == "tiny" or spec.startswith("tiny:"):
            if tiny_dir is None:
                raise ValueError("model 'tiny' needs the tiny VLM directory (tiny_dir)")
            extra = {}
            if spec.startswith("tiny:"):
                extra["adapter"] = spec.split(":", 1)[1]
            out[label] = load_model(f"hf:{tiny_dir}", **{**tiny_model_options(), **extra, **per_model})
        elif spec == "prior":
            if bench is None:
                raise ValueError("model 'prior' without a file needs the benchmark (questions_train.jsonl)")
            train = Path(bench) / "questions_train.jsonl"
            if not train.is_file():
                raise ValueError(f"{train}: not found; give prior:TRAIN.jsonl")
            out[label] = load_model(f"prior:{train}")
        else:
            kind = spec.partition(":")[0].lower()
            base = dict(options or {}) if kind in ("hf", "internvl") else {}
            out[label] = load_model(spec, **{**base, **per_model})
    return out


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", label).strip("_") or "model"


def evaluate_models(
    bench: str | Path,
    models: Mapping[str, Any],
    out: str | Path,
    *,
    frames: str = "se3fps",
    option_shuffle: int = 0,
    questions_file: str = "questions.jsonl",
    progress: bool = True,
    batch_size: int = 8,
) -> dict[str, dict[str, Any]]:
    """Evaluate each model (``{label: model or SPEC}``) into ``out/<label>/``; resumes finished ids.

    Returns:
        ``{label: summary}`` (:func:`dyn3d.bench.report.summarize` layout).
    """
    from dyn3d.bench.evaluate import evaluate

    res = {}
    for label, model in models.items():
        res[label] = evaluate(
            bench, model, Path(out) / _slug(label), frames=frames, option_shuffle=option_shuffle,
            questions_file=questions_file, progress=progress, model_name=label, batch_size=batch_size,
        )
    return res


def _results_dir(work: Path, kind: str) -> Path:
    """``work/results`` for the default protocol (SE(3)-FPS frames; the demo's folder, so examples
    reuse its evaluations), ``work/results_<kind>`` for the others."""
    return Path(work) / ("results" if kind == "se3fps" else f"results_{kind}")


def _results_rows(out: str | Path, label: str) -> list[dict[str, Any]]:
    from dyn3d.bench.evaluate import read_results

    p = Path(out) / _slug(label) / "results.jsonl"
    return read_results(p) if p.is_file() else []


# --------------------------------------------------------------------------------------------
# training the tiny model


def _done_marker(d: Path) -> Path:
    return d / "adapter" / "adapter_model.safetensors"


def train_tiny_gspo(
    bench: str | Path,
    model_dir: str | Path,
    out: str | Path,
    *,
    steps: int = 4,
    kinematic_weight: float = 0.1,
    progress: bool = True,
    seed: int = 1,
) -> Path:
    """A short Kinematic-GSPO run of a (tiny) VLM on the benchmark's training rows
    (``instruct/rl_train.jsonl``); resumes from the newest checkpoint; returns the adapter dir.

    Paper settings except the scale: 2 prompts × G = 4 per rollout, 16 new tokens, constant lr 1e-3
    (no warmup), float32, 56×56 pixels per frame; ``kinematic_weight`` = λ (0 = Base GSPO).
    """
    from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset
    from dyn3d.rl.checkpoint import find_latest_checkpoint

    out = Path(out)
    if _done_marker(out).is_file():
        return out / "adapter"
    bench = Path(bench)
    cfg = GSPOConfig(
        model_name_or_path=str(model_dir), train_file=str(bench / "instruct" / "rl_train.jsonl"),
        project_root=str(bench), output_dir=str(out), dtype="float32", max_pixels=56 * 56,
        num_prompts_per_rollout=2, num_generations=4, max_new_tokens=16, max_steps=steps,
        warmup_steps=0, learning_rate=1e-3, lr_scheduler="constant", micro_batch_size=4,
        save_steps=max(1, steps // 2), kinematic_weight=kinematic_weight, seed=seed,
        log_with=[], progress_bar=progress,
        resume_from="latest" if find_latest_checkpoint(out) is not None else None,
    )
    ds = RLDataset(cfg.train_file, project_root=bench)
    KinematicGSPO(cfg, train_dataset=ds).train()
    return out / "adapter"


def train_tiny_sft(
    bench: str | Path, model_dir: str | Path, out: str | Path, *, steps: int = 4, progress: bool = True
) -> Path:
    """Answer-only SFT of a (tiny) VLM on ``instruct/sft_train.jsonl`` for ``steps`` optimiser steps,
    then :func:`~dyn3d.rl.merge_adapter` into ``out/merged``; returns the merged checkpoint dir
    (the starting point of both GSPO variants, as in the paper's SFT → merge → RL pipeline)."""
    from dyn3d.rl import AnswerOnlySFT, SFTConfig, merge_adapter

    out = Path(out)
    merged = out / "merged"
    if (merged / "config.json").is_file():
        return merged
    bench = Path(bench)
    if not _done_marker(out).is_file():
        cfg = SFTConfig(
            model_name_or_path=str(model_dir), train_file=str(bench / "instruct" / "sft_train.jsonl"),
            project_root=str(bench), output_dir=str(out), dtype="float32", max_pixels=56 * 56,
            max_steps=steps, gradient_accumulation_steps=2, learning_rate=1e-3, eval_fraction=0.0,
            save_steps=max(1, steps), logging_steps=1, progress_bar=progress,
        )
        AnswerOnlySFT(cfg).train()
    tmp = out / ".merged.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    merge_adapter(model_dir, out / "adapter", tmp, dtype="float32")
    os.replace(tmp, merged)
    return merged


# --------------------------------------------------------------------------------------------
# tables from summaries


def stats_tables(stats: Mapping[str, Any]) -> list[Table]:
    """Benchmark statistics (paper §3 layout) and the comparison table's Dyn-3D row, from
    ``stats.json`` (:func:`dyn3d.bench.stats.compute_stats`)."""
    n = stats["num_questions"]
    dim = stats["by_dimension"]
    rows = [["questions", n], ["scenes", stats["num_scenes"]], ["videos", stats["num_videos"]]]
    rows += [[f"{d} questions", f"{dim[d]} ({stats['by_dimension_pct'][d]:.1f} %)"] for d in _DIMS]
    t = stats["traps"]
    rows.append(["diagnostic traps (B4 + B5)", f"{t['total']} = {t['B4']} + {t['B5']}"])
    rows.append(["trajectory max/min question ratio", stats.get("trajectory_max_min_ratio")])
    rows.append(["answer letters A/B/C/D %", " / ".join(f"{stats['answer_letters_pct'][x]:.1f}" for x in "ABCD")])
    overview = Table("Benchmark statistics", ["item", "value"], rows)
    dd = stats["by_delta_d"]
    keys = [f"{b:.1f}" for b in DELTA_D_BUCKETS]
    delta = Table(
        "Questions per Δd bucket (decision D6)",
        ["subset", *(f"{b:g} m" for b in DELTA_D_BUCKETS), "total"],
        [[s.capitalize(), *(dd[s].get(k, 0) for k in keys), sum(dd[s].get(k, 0) for k in keys)]
         for s in ("all", *_DIMS)],
    )
    types = Table("Questions per type", ["type", "questions"], [[k, v] for k, v in stats["by_type"].items()])
    trajs = Table("Questions per trajectory", ["trajectory", "questions"],
                  [[k, v] for k, v in stats["by_trajectory"].items()])
    comparison = Table(
        "Comparison table: the Dyn-3D row (this build)",
        ["Benchmark", "Modality", "Videos", "QAs", "3D Spatial", "Ego-Motion", "Counterfactual Render.",
         "Diagnostic Traps"],
        [["Dyn-3D (this build)", "Video", stats["num_videos"], n, "✓", "✓", "✓",
          "✓" if t["total"] else "×"]],
    )
    return [overview, delta, types, trajs, comparison]


def _paper_stats_tables() -> list[Table]:
    from dyn3d.bench.stats import PAPER_STATS as P

    rows = [["questions", P["num_questions"]], ["scenes", P["num_scenes"]], ["videos", P["num_videos"]]]
    rows += [[f"{d} questions", P["by_dimension"][d]] for d in _DIMS]
    rows.append(["diagnostic traps (B4 + B5)", "168 = 147 + 21"])
    dd = P["by_delta_d"]
    keys = [f"{b:.1f}" for b in DELTA_D_BUCKETS]
    return [
        Table("Benchmark statistics (paper)", ["item", "value"], rows),
        Table("Questions per Δd bucket (paper)", ["subset", *(f"{b:g} m" for b in DELTA_D_BUCKETS), "total"],
              [[s.capitalize(), *(dd[s][k] for k in keys), sum(dd[s][k] for k in keys)] for s in ("all", *_DIMS)]),
        Table("Comparison table: the Dyn-3D row (paper)",
              ["Benchmark", "Modality", "Videos", "QAs", "3D Spatial", "Ego-Motion", "Counterfactual Render.",
               "Diagnostic Traps"], [list(PAPER["comparison_row"])]),
    ]


def main_results_table(summaries: Mapping[str, Mapping[str, Any]], title: str | None = None) -> Table:
    """Kinematic | Spatial | Trajectory | Overall (accuracy %) per model, plus parse rate and count."""
    rows = []
    for label, s in summaries.items():
        m = s["main"]
        rows.append([label, _pct(m["kinematic"]), _pct(m["spatial"]), _pct(m["trajectory"]),
                     _pct(m["overall"]), _pct(s["parse_rate"]), s["total"]])
    return Table(title or "Main results (accuracy %, 8 SE(3)-FPS frames per video)",
                 ["model", "Kinematic", "Spatial", "Trajectory", "Overall", "parse rate %", "questions"], rows)


def _paper_main() -> Table:
    return Table("Main results (paper Table 3)", ["model", "Kinematic", "Spatial", "Trajectory", "Overall"],
                 [list(r) for r in PAPER["main"]], decimals=None)


def pilot_tables(summaries: Mapping[str, Mapping[str, Any]]) -> list[Table]:
    """Accuracy by inter-frame displacement Δd bucket and dimension (paper Table 1 layout) per model,
    and the question counts per cell."""
    cols = ["model", "subset", *(f"{b:g} m" for b in DELTA_D_BUCKETS)]
    acc, cnt, seen = [], [], set()
    for label, s in summaries.items():
        counts = json.dumps(s["pilot_counts"], sort_keys=True)
        for name in ("all", *_DIMS):
            cells = s["pilot"][name]
            sub = "All" if name == "all" else name.capitalize()
            acc.append([label, sub, *(_pct(cells[f"{b:g}"]) for b in DELTA_D_BUCKETS)])
            if counts not in seen:  # models evaluated on the same questions share one count table
                cnt.append([label, sub, *(s["pilot_counts"][name][f"{b:g}"] for b in DELTA_D_BUCKETS)])
        seen.add(counts)
    return [Table("Accuracy by Δd bucket (accuracy %; – = no question in the cell)", cols, acc),
            Table("Questions per Δd cell (#; one block per distinct question set)", cols, cnt)]


def _paper_pilot() -> list[Table]:
    p = PAPER["pilot"]
    cols = ["model", "subset", *(f"{b:g} m" for b in DELTA_D_BUCKETS)]
    return [Table("Pilot, accuracy by Δd (paper Table 1)", cols, [[p["model"], k, *v] for k, v in p["accuracy"].items()], decimals=None),
            Table("Pilot, questions per cell (paper Table 1 #)", cols, [[p["model"], k, *v] for k, v in p["counts"].items()])]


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
        main.append([label, sh["questions"], sh["instances"], acc("pure rotation"), acc("pure translation"),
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


def _paper_b17() -> Table:
    return Table("B17 misalignment (paper §3 pilot)",
                 ["model", "pure rotation", "pure translation", "decoupled average",
                  "rotation read as translation plus rotation %"], [list(r) for r in PAPER["b17"]], decimals=None)


def vsi_table(summaries: Mapping[str, Mapping[str, Any]]) -> Table:
    """VSI-Bench MCQ table (paper Table 4 layout) from :func:`dyn3d.bench.vsi.evaluate_vsi` summaries."""
    from dyn3d.bench.vsi import VSI_TASK_ORDER

    rows = []
    for label, s in summaries.items():
        by = {t["task"]: t for t in s["by_task"]}
        rows.append([label, _pct(s["overall"]["accuracy"]),
                     *(_pct(by[t]["accuracy"]) if t in by else None for t in VSI_TASK_ORDER),
                     s["overall"]["total"]])
    return Table("VSI-Bench MCQ (accuracy %)", ["model", "Overall", *VSI_TASK_ORDER, "questions"], rows)


def _paper_vsi() -> Table:
    from dyn3d.bench.vsi import VSI_TASK_ORDER

    return Table("VSI-Bench MCQ (paper Table 4, 32 frames)", ["model", "Overall", *VSI_TASK_ORDER],
                 [list(r) for r in PAPER["vsi"]], decimals=None)


# --------------------------------------------------------------------------------------------
# plots


def plot_reward_curve(metrics_jsonl: str | Path, path: str | Path, title: str = "Kinematic-GSPO") -> Path:
    """Mean reward (and its answer / format / kinematic terms) per optimiser step (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dyn3d.rl.tracking import read_metrics

    rows = [r for r in read_metrics(metrics_jsonl) if "reward" in r]
    if not rows:
        raise ValueError(f"{metrics_jsonl}: no 'reward' entries")
    steps = [r.get("step", i + 1) for i, r in enumerate(rows)]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    ax.plot(steps, [r["reward"] for r in rows], marker="o", lw=2, label="reward R")
    for key, name in (("rewards/answer/mean", "R_ans"), ("rewards/format/mean", "R_fmt"),
                      ("rewards/kinematic/mean", "R_kin")):
        ys = [r.get(key) for r in rows]
        if any(y is not None for y in ys):
            ax.plot(steps, [float("nan") if y is None else y for y in ys], marker=".", lw=1, label=name)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("mean over the rollout")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_trajectories(scene_dir: str | Path, bench: str | Path, path: str | Path, *, num_views: int = 2,
                      width: int = 320) -> Path:
    """Top-down map of a room with its built trajectories and ``num_views`` renders (PNG).

    The poses are read from ``bench/videos/<scene>_hq/video_<traj>.json``. fast / smooth / slow share
    one path, so they are drawn with decreasing width and different dashes to stay visible; the
    rotation in place is a marker; each trajectory's start is a dot. The renders are the first frames
    of the ``fast`` and ``rotation`` videos (or of the first videos found), made with the scene's
    Gaussians at ``width`` pixels.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    from dyn3d.bench.scannetpp import load_scene
    from dyn3d.geometry import inverse, load_poses_json

    scene = load_scene(scene_dir)
    trajs: dict[str, Any] = {}
    for p in sorted((Path(bench) / "videos" / f"{scene.scene_id}_hq").glob("video_*.json")):
        trajs[p.stem.removeprefix("video_")] = load_poses_json(p)["c2w"].numpy()
    if not trajs:
        raise ValueError(f"{bench}: no poses for scene {scene.scene_id} under videos/")
    order = ["fast", "smooth", "slow", "rotation", "translation"]
    names = sorted(trajs, key=lambda k: (order.index(k) if k in order else 9, k))
    style = {"fast": dict(lw=5.0, alpha=0.35, ls="-"), "smooth": dict(lw=2.5, ls="--"),
             "slow": dict(lw=1.2, ls=":"), "translation": dict(lw=2.0, ls="-")}
    views = [n for n in ("fast", "rotation") if n in trajs] or names
    views = views[:num_views]
    fig = plt.figure(figsize=(4.6 + 3.6 * len(views), 4.4), dpi=100)
    ax = fig.add_subplot(1, 1 + len(views), 1)
    lo, hi = scene.bounds
    ax.add_patch(plt.Rectangle(lo[:2], *(hi - lo)[:2], fill=False, color="k", lw=1.5))
    for obj in scene.objects:
        vertical = int(np.argmax(np.abs(obj.rotation[2])))
        a, b = [i for i in range(3) if i != vertical]
        ha = obj.rotation[:2, a] * obj.axes_lengths[a] / 2
        hb = obj.rotation[:2, b] * obj.axes_lengths[b] / 2
        c = obj.centroid[:2]
        fp = np.stack([c - ha - hb, c + ha - hb, c + ha + hb, c - ha + hb, c - ha - hb])
        ax.fill(fp[:, 0], fp[:, 1], color="tab:gray", alpha=0.25, lw=0)
        ax.text(*c, obj.label, fontsize=6, ha="center", va="center")
    colours = dict(zip(order, ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")))
    for name in names:
        xy = trajs[name][:, :2, 3]
        col = colours.get(name, "k")
        if np.ptp(xy, axis=0).max() < 0.05:  # in place: a marker with the heading sweep
            ax.plot(*xy[0], marker="*", ms=16, color=col, label=f"{name} (in place)", ls="none")
        else:
            ax.plot(xy[:, 0], xy[:, 1], color=col, label=name, **style.get(name, {}))
            ax.plot(*xy[0], "o", color=col, ms=4)
    ax.set_aspect("equal")
    ax.set_title(f"{scene.scene_id}: top-down, {len(names)} trajectories", fontsize=9)
    ax.legend(fontsize=7, loc="best", framealpha=0.8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if views and scene.splat_run is not None:
        height = max(1, round(width * scene.intrinsics.height / scene.intrinsics.width))
        K = torch.as_tensor(scene.intrinsics.scaled(width, height).K, dtype=torch.float32)
        gaussians = scene.load_gaussians()
        for j, name in enumerate(views):
            vm = inverse(torch.as_tensor(trajs[name][0]))[None].float()
            with torch.no_grad():
                img, _, _ = gaussians.render(vm, K, width, height)
            axv = fig.add_subplot(1, 1 + len(views), 2 + j)
            axv.imshow(img[0, ..., :3].clamp(0, 1).numpy())
            axv.set_title(f"{name}: first frame (rendered)", fontsize=9)
            axv.axis("off")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# VSI-Bench-format data from an embedded build

_VSI_TYPES = {"B12": "object_rel_distance", "B7": "object_rel_direction_hard",
              "B8": "object_rel_direction_hard", "AO": "obj_appearance_order"}


def vsi_from_benchmark(bench: str | Path, dest: str | Path, *, split: str = "eval") -> Path:
    """Write a small VSI-Bench-format set (``test.jsonl`` + ``frame_cache/dyn3d/<video>/8f``) from the
    embedded build's held-out questions, for running the VSI table without VSI-Bench.

    Mapping (dyn3d's): B12 → ``object_rel_distance``; B7/B8 → ``object_rel_direction_hard``; the
    appearance-order training type → ``obj_appearance_order``; no Route Plan questions. Frames: the
    8 uniform frames of each video (VSI-Bench itself uses 32).
    """
    from dyn3d.bench.export import load_split
    from dyn3d.jsonl import read_jsonl

    bench, dest = Path(bench), Path(dest)
    if (dest / "test.jsonl").is_file():
        return dest
    keep = set(load_split(bench / "split.json")[split])
    rows = [r for r in read_jsonl(bench / "questions.jsonl") + read_jsonl(bench / "extra_questions.jsonl")
            if str(r["scene_id"]) in keep and str(r["type_id"]) in _VSI_TYPES]
    if not rows:
        raise ValueError(f"{bench}: no question of types {sorted(_VSI_TYPES)} in the {split} scenes")
    out = []
    for r in rows:
        video = f"{r['scene_id']}_{r['trajectory_name']}"
        cache = dest / "frame_cache" / "dyn3d" / video / "8f"
        if not cache.is_dir():
            cache.mkdir(parents=True)
            for j, i in enumerate(sorted(r["frame_sets"]["uniform"])):
                shutil.copy2(bench / "frames" / str(r["scene_id"]) / f"video_{r['trajectory_name']}" / f"frame_{int(i):04d}.jpg",
                             cache / f"frame_{j:04d}.jpg")
        out.append({"id": str(r["id"]), "dataset": "dyn3d", "scene_name": video,
                    "question_type": _VSI_TYPES[str(r["type_id"])],
                    "question": str(r["question"]).split("\n")[0].strip(),
                    "options": [f"{'ABCD'[k]}. {o}" for k, o in enumerate(r["options"])],
                    "ground_truth": r["correct_answer"]})
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "test.jsonl").write_text("".join(json.dumps(o, ensure_ascii=False) + "\n" for o in out), encoding="utf-8")
    return dest


# --------------------------------------------------------------------------------------------
# one runner per table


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


def plot_bars(groups: Sequence[str], series: Mapping[str, Sequence[float | None]], path: str | Path, *,
              ylabel: str = "accuracy (%)", title: str = "", chance: float | None = 25.0) -> Path:
    """Grouped bar chart: one group per entry of ``groups``, one bar per ``series`` item (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(series))
    width = 0.8 / n
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(groups) * max(1, n) * 0.5 + 2), 3.8), dpi=110)
    for j, (name, vals) in enumerate(series.items()):
        xs = [i - 0.4 + width * (j + 0.5) for i in range(len(groups))]
        ax.bar(xs, [float("nan") if v is None else v for v in vals], width, label=name)
    if chance is not None:
        ax.axhline(chance, color="gray", ls="--", lw=1, label=f"chance ({chance:g} %)")
    ax.set_xticks(range(len(groups)), list(groups))
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 125)  # headroom for the legend above the 100 % bars
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncol=min(4, n + 1), loc="upper left")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def run_main_results(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                     quick: bool = False, paper: bool = False, progress: bool = True,
                     workdir: str | Path | None = None) -> Path:
    """Main results table (Kinematic / Spatial / Trajectory / Overall per model) → ``main_results.md``."""
    out = Path(out)
    ctx = _context(out, models, data, quick, progress, workdir)
    sums = evaluate_models(ctx.bench, ctx.models, _results_dir(ctx.work, "se3fps"), questions_file=ctx.questions_file,
                           progress=progress)
    table = main_results_table(sums)
    png = plot_bars(["Kinematic", "Spatial", "Trajectory", "Overall"], {r[0]: r[1:5] for r in table.rows},
                    out / "main_results.png", title="Dyn-3D accuracy per dimension")
    return write_report(out, "main_results", "Dyn-3D main results", ctx.setting, [table],
                        paper=[_paper_main()] if paper else (), images=[("accuracy per dimension", png)])


def _plot_pilot(sums: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), dpi=110, sharey=True)
    for ax, dim in zip(axes, _DIMS):
        for label, s in sums.items():
            cells = s["pilot"][dim]
            xs = [b for b in DELTA_D_BUCKETS if cells[f"{b:g}"] is not None]
            ax.plot(xs, [100 * cells[f"{b:g}"] for b in xs], marker="o", label=label)
        ax.axhline(25, color="gray", ls="--", lw=1)
        ax.set_xscale("log")
        ax.set_xticks(DELTA_D_BUCKETS, [f"{b:g}" for b in DELTA_D_BUCKETS])
        ax.set_title(dim.capitalize())
        ax.set_xlabel("Δd (m)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("accuracy (%)")
    axes[0].set_ylim(0, 105)
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def run_pilot_displacement(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                           quick: bool = False, paper: bool = False, progress: bool = True,
                           workdir: str | Path | None = None) -> Path:
    """Accuracy by Δd bucket and dimension (paper Table 1) → ``pilot_displacement.md`` + PNG."""
    out = Path(out)
    ctx = _context(out, models, data, quick, progress, workdir)
    sums = evaluate_models(ctx.bench, ctx.models, _results_dir(ctx.work, "se3fps"), questions_file=ctx.questions_file,
                           progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    png = _plot_pilot(sums, out / "pilot_displacement.png")
    return write_report(out, "pilot_displacement", "Accuracy by inter-frame displacement Δd", ctx.setting,
                        pilot_tables(sums), paper=_paper_pilot() if paper else (),
                        images=[("accuracy vs Δd per dimension", png)])


def run_b17_misalignment(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                         quick: bool = False, paper: bool = False, progress: bool = True,
                         workdir: str | Path | None = None) -> Path:
    """Option-shuffled B17 evaluation and the motion-type confusion → ``b17_misalignment.md`` + PNGs."""
    from dyn3d.bench.report import plot_confusion

    out = Path(out)
    ctx = _context(out, models, data, quick, progress, workdir)
    sums = evaluate_models(ctx.bench, ctx.models, _results_dir(ctx.work, "b17_shuffle4"), option_shuffle=4,
                           questions_file=ctx.questions_file, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    images = [(f"{label}: confusion", plot_confusion(s["option_shuffle"], out / f"b17_confusion_{_slug(label)}.png"))
              for label, s in sums.items()]
    return write_report(out, "b17_misalignment", "Visual-Kinematic Misalignment: option-shuffled B17", ctx.setting,
                        b17_tables(sums), paper=[_paper_b17()] if paper else (), images=images)


def run_dataset_stats(out: str | Path, *, data: str | Path | None = None, quick: bool = False, paper: bool = False,
                      progress: bool = True, workdir: str | Path | None = None) -> Path:
    """Benchmark statistics and the comparison table's Dyn-3D row → ``dataset_stats.md``.

    ``data``: a built benchmark (its ``stats.json``, or recomputed from ``questions.jsonl``)."""
    from dyn3d.bench.stats import compute_stats
    from dyn3d.jsonl import read_jsonl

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
                        paper=_paper_stats_tables() if paper else ())


def run_vsi(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
            quick: bool = False, paper: bool = False, progress: bool = True,
            workdir: str | Path | None = None, subset: str = "full") -> Path:
    """VSI-Bench MCQ table (paper Table 4) → ``vsi.md``.

    ``data``: a VSI-Bench folder (``test.jsonl``, ``frame_cache/``, ``pruned_ids.txt``; 32 frames).
    Default: a VSI-format set made from the embedded build's held-out room (:func:`vsi_from_benchmark`).
    """
    from dyn3d.bench.vsi import evaluate_vsi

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
    return write_report(out, "vsi", "VSI-Bench MCQ", setting, [vsi_table(sums)], paper=[_paper_vsi()] if paper else ())


def run_training_ablation(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                          quick: bool = False, paper: bool = False, progress: bool = True,
                          workdir: str | Path | None = None, steps: int | None = None) -> Path:
    """Training-strategy ablation → ``training_ablation.md``: (a) base, (b) SFT only, (c) Base GSPO
    (λ = 0), (d) Kinematic-GSPO, all evaluated on the same questions.

    Embedded: the tiny VLM is trained here — SFT for ``steps`` steps and merged, then both GSPO
    variants for ``steps`` steps from the merged SFT model (the paper's pipeline). User setting:
    ``models`` are the four trained checkpoints as ``LABEL=SPEC`` in the order (a)–(d) (train them with
    ``dyn3d train sft`` / ``dyn3d train gspo`` or ``accelerate launch``, see docs/cluster.md).
    """
    out = Path(out)
    labels = ["(a) base model", "(b) SFT only", "(c) Base GSPO (λ = 0)", "(d) Kinematic-GSPO"]
    work = Path(workdir) if workdir is not None else out / "_work"
    if data is None:
        n = steps if steps is not None else (2 if quick else 6)
        bench = prepare_embedded_benchmark(work, quick=quick, progress=progress)
        tiny = prepare_tiny_vlm(work)
        merged = train_tiny_sft(bench, tiny, work / "train" / "sft", steps=n, progress=progress)
        base0 = train_tiny_gspo(bench, merged, work / "train" / "gspo_lambda0", steps=n, kinematic_weight=0.0,
                                progress=progress)
        kin = train_tiny_gspo(bench, merged, work / "train" / "gspo_lambda0.1", steps=n, kinematic_weight=0.1,
                              progress=progress)
        from dyn3d.models import load_model

        opts = tiny_model_options()
        resolved = {
            labels[0]: load_model(f"hf:{tiny}", **opts),
            labels[1]: load_model(f"hf:{merged}", **opts),
            labels[2]: load_model(f"hf:{merged}", adapter=str(base0), **opts),
            labels[3]: load_model(f"hf:{merged}", adapter=str(kin), **opts),
        }
        setting = Setting(True, tuple(resolved), str(bench),
                          f"Each training stage ran {n} optimiser steps on the training room(s); evaluated on the "
                          "held-out room.")
        qfile = "questions_eval.jsonl"
    else:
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
    pt = Table("Training-strategy ablation (paper Table 5, overall %)",
               ["variant", "InternVL-3.5-8B", "Qwen3-VL-8B-Instruct"], [list(r) for r in PAPER["training"]], decimals=None)
    images = []
    metrics = work / "train" / "gspo_lambda0.1" / "logs" / "metrics.jsonl"
    if data is None and metrics.is_file():
        images.append(("Kinematic-GSPO reward per step", plot_reward_curve(metrics, out / "training_reward.png")))
    return write_report(out, "training_ablation", "Training-strategy ablation", setting, [t],
                        paper=[pt] if paper else (), images=images)


def run_sampling_ablation(out: str | Path, *, models: Sequence[str] | None = None, data: str | Path | None = None,
                          quick: bool = False, paper: bool = False, progress: bool = True,
                          workdir: str | Path | None = None) -> Path:
    """Frame-sampling ablation → ``sampling_ablation.md``: uniform, flow proxy and SE(3)-FPS (oracle
    poses) frames, overall accuracy on all videos and on the non-linear ones
    (:data:`NONLINEAR_TRAJECTORIES`)."""
    from dyn3d.bench.report import group_stats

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
    pt = Table("Sampling ablation (paper Table 6, non-linear trajectories, overall %)",
               ["frames", "InternVL-3.5-8B + TempoVista", "Qwen3-VL-8B-Instruct + TempoVista"],
               [list(r) for r in PAPER["sampling"]], decimals=None)
    series: dict[str, list[float | None]] = {}
    for r in rows:
        series.setdefault(r[1], []).append(r[2])
    png = plot_bars([names[f] for f in names], series, out / "sampling_ablation.png",
                    title="Overall accuracy by keyframe sampler (all videos)")
    return write_report(out, "sampling_ablation", "Frame-sampling ablation", ctx.setting, [t],
                        paper=[pt] if paper else (), images=[("overall accuracy by sampler", png)])


# --------------------------------------------------------------------------------------------
# command line of the example scripts


def example_parser(description: str, default_out: str, *, models: bool = True) -> Any:
    """The shared arguments of ``examples/table_*.py``: ``--quick``, ``--model``, ``--data``,
    ``--out``, ``--paper``, ``--workdir``, ``--no-progress``."""
    import argparse

    p = argparse.ArgumentParser(
        description=description,
        epilog="Without --data: the embedded setting (tiny offline model and baselines on procedural rooms; "
        "no download). With --data (and --model): your benchmark and models, the paper's setting when "
        "they are the paper's.",
    )
    p.add_argument("--out", default=default_out, help=f"output folder for the .md/.csv/.png (default {default_out})")
    p.add_argument("--data", default=None, help="a built Dyn-3D benchmark (or VSI-Bench folder for table_vsi.py)")
    if models:
        p.add_argument("--model", action="append", default=None, metavar="[LABEL=]SPEC",
                       help="model SPEC (hf:PATH, internvl:PATH, openai:URL@MODEL, random, prior[:TRAIN.jsonl], "
                       "oracle, geometry, tiny, py:module:factory); repeatable")
    p.add_argument("--quick", action="store_true", help="small embedded build (seconds to minutes; used by the tests)")
    p.add_argument("--paper", action="store_true",
                   help="also print the paper's numbers, in a separate section labelled as the paper's")
    p.add_argument("--workdir", default=None, help="where the embedded build, models and results go (default OUT/_work)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    return p


def example_main(runner: Any, description: str, default_out: str, argv: Sequence[str] | None = None,
                 *, models: bool = True, **extra: Any) -> Path:
    """Parse the example arguments, call ``runner`` and print where the report is (and the report)."""
    args = example_parser(description, default_out, models=models).parse_args(argv)
    kw: dict[str, Any] = dict(data=args.data, quick=args.quick, paper=args.paper, progress=not args.no_progress,
                              workdir=args.workdir, **extra)
    if models:
        kw["models"] = args.model
    path = runner(args.out, **kw)
    print(path.read_text(encoding="utf-8"))
    print(f"wrote {path} and {path.with_suffix('.csv')}")
    return path
