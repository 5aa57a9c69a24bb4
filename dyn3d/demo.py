"""``dyn3d demo``: the whole Dyn-3D pipeline on embedded rooms, offline, on a CPU.

:func:`run_demo` makes a few procedural rooms, builds the counterfactual benchmark (five trajectories
per room, SE(3)-FPS keyframes, questions B1–B19 with QC), evaluates the baselines (``random``,
``text-prior``, ``type-prior``, ``visual-change``, ``geometry``, ``oracle``) and the tiny VLM on the
held-out room with real, swapped and blank frames, warm-starts the tiny VLM by SFT on the full
response layout (truth line, reasoning, answer), trains it further with Kinematic-GSPO from that warm
start, evaluates both trained models the same way, and writes ``report.md``. Every stage skips
finished work (built scenes, answered questions, trained models), so a rerun — or a run after an
interruption — resumes. Output layout under ``out_dir``::

    rooms/synth_*/             the embedded scenes (ScanNet++ + splatfacto layout)
    bench/                     the built benchmark (questions.jsonl, frames/, stats.md, instruct/ ...)
    models/tiny_qwen2_5_vl/    the tiny offline VLM
    results/<model>/           real frames (results.jsonl, summary.json, tables.md per model)
    results_swapped/<model>/, results_blank/<model>/   the vision ablations
    train/rows/                the SFT and RL rows of the training room(s)
    train/sft/, train/kinematic_gspo/   checkpoints, logs/metrics.jsonl, adapter/ (full models)
    img/                       trajectories and reward-curve PNGs
    report.md                  the report; demo_log.json: stage timings
"""

from __future__ import annotations

import json
import os
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.io.atomic import atomic_write_json
from dyn3d.spec import KINEMATIC_REWARD_WEIGHT, TRAJECTORY_NAMES

__all__ = ["run_demo", "DEMO_MODELS", "DEMO_BASELINES", "TRAINED_LABELS"]

#: Baselines of the demo's tables, in order, as ``label: spec`` (``TRAIN`` = the training rooms'
#: questions). Each one's knowledge is explained in the report (:data:`BASELINE_NOTES`).
DEMO_BASELINES: dict[str, str] = {
    "random": "random",
    "text-prior": "text-prior:TRAIN",
    "type-prior": "type-prior:TRAIN",
    "visual-change": "visual-change:TRAIN",
    "geometry": "geometry",
    "oracle": "oracle",
}
#: The tiny VLM's rows: as built, after the SFT warm start, after Kinematic-GSPO from the warm start.
TRAINED_LABELS: tuple[str, ...] = ("tiny (untrained)", "tiny + SFT", "tiny + SFT + Kinematic-GSPO")
DEMO_MODELS: tuple[str, ...] = (*DEMO_BASELINES, *TRAINED_LABELS)
TRAINED_LABEL = TRAINED_LABELS[-1]
FRAME_MODES: tuple[str, ...] = ("real", "swapped", "blank")
BASELINE_NOTES: dict[str, str] = {
    "random": "picks a letter at random: chance, 25 % on four options; knows nothing.",
    "text-prior": "sees only the question text (normalised stem and option texts) and answers the answer text most "
    "frequent for that text in the training room(s); never the frames, never metadata. B1, B4 and B5 share one "
    "stem, so it cannot tell them apart.",
    "type-prior": "**uses metadata**: the most frequent answer per question type (`type_id`), which no model is "
    "shown; it knows which questions are traps. An upper bound on what a blind answer can reach, not a blind model.",
    "visual-change": "sees only how much the images change between consecutive keyframes (photometric difference "
    "or flow), mapped to each kinematic / trajectory type's bins with thresholds fitted on the training rooms, "
    "the text prior elsewhere: the shortcut of Kinematic Collapse (visual change taken for motion).",
    "geometry": "OpenCV monocular visual odometry on the frames (essential matrices): real geometry, scale-free.",
    "oracle": "answers from the metadata: 100 % by construction, a consistency check of the whole chain.",
}


def _log_stage(out: Path, name: str, seconds: float) -> None:
    p = out / "demo_log.json"
    log = json.loads(p.read_text(encoding="utf-8")) if p.is_file() else {"runs": []}
    if not log["runs"] or log["runs"][-1].get("finished"):
        log["runs"].append({"stages": {}})
    log["runs"][-1]["stages"][name] = round(seconds, 2)
    if name == "report":
        log["runs"][-1]["finished"] = True
        log["runs"][-1]["total_s"] = round(sum(log["runs"][-1]["stages"].values()), 2)
    atomic_write_json(p, log)


def _demo_setting(quick: bool, sft_steps: int | None, steps: int) -> Any:
    """The demo's training budget (a :class:`~dyn3d.experiments.training_ablation.TrainingSetting`):
    the default tiny VLM, the kinematic types, full fine-tuning."""
    from dyn3d.experiments.training_ablation import TrainingSetting

    return TrainingSetting(
        "demo-quick" if quick else "demo", train_rooms=0, eval_rooms=0,
        sft_steps=sft_steps if sft_steps is not None else (40 if quick else 150), sft_batch=4, sft_lr=3e-3,
        gspo_steps=steps, gspo_prompts=2, gspo_generations=4, gspo_lr=1e-4, gspo_max_new_tokens=160,
        eval_max_new_tokens=160, option_orders=1 if quick else 2, seeds=(1,),
    )


def run_demo(
    out_dir: str | Path = "runs/demo",
    *,
    quick: bool = False,
    num_rooms: int | None = None,
    train_steps: int | None = None,
    sft_steps: int | None = None,
    progress: bool = True,
    echo: Callable[[str], Any] = print,
) -> Path:
    """Run the demo pipeline into ``out_dir`` and return the path of ``report.md``.

    Args:
        out_dir: output folder (created; reused by a rerun, which resumes).
        quick: the small variant used by the test suite (2 rooms, 96×64 renders, trajectories with
            a fifth of the frames, 40 SFT and 4 GSPO steps); the report has the same tables.
        num_rooms: embedded rooms (default 3; quick 2; at least 2: training and held-out rooms).
        train_steps: Kinematic-GSPO optimiser steps (default 12; quick 4).
        sft_steps: SFT warm-start steps (default 150; quick 40).
        progress: tqdm bars of the stages.
        echo: where stage messages go (``print``).

    Example (the quick variant: minutes of CPU time, see docs/benchmarks.md)::

        from dyn3d.demo import run_demo
        print(run_demo("runs/demo_quick", quick=True))
    """
    import torch

    from dyn3d import experiments as ex
    from dyn3d.experiments import training_ablation as ta

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    steps = train_steps if train_steps is not None else (4 if quick else 12)
    if steps < 1:
        raise ValueError(f"train_steps must be >= 1, got {steps}")
    if sft_steps is not None and sft_steps < 1:
        raise ValueError(f"sft_steps must be >= 1, got {sft_steps}")
    st = _demo_setting(quick, sft_steps, steps)
    torch.manual_seed(0)
    total = 6
    t_all = time.perf_counter()

    def stage(i: int, text: str) -> float:
        echo(f"[dyn3d demo {i}/{total}] {text}")
        return time.perf_counter()

    t = stage(1, "embedded rooms → counterfactual benchmark (5 trajectories per room, SE(3)-FPS keyframes)")
    bench = ex.prepare_embedded_benchmark(out, quick=quick, num_rooms=num_rooms, progress=progress)
    _log_stage(out, "benchmark", time.perf_counter() - t)

    t = stage(2, "tiny offline VLM (random init, saved and loaded through from_pretrained)")
    tiny = ex.prepare_tiny_vlm(out)
    _log_stage(out, "tiny_vlm", time.perf_counter() - t)

    train_q = bench / "questions_train.jsonl"
    specs: dict[str, Any] = {k: v.replace("TRAIN", str(train_q)) for k, v in DEMO_BASELINES.items()}
    t = stage(3, "evaluating " + ", ".join(specs) + " on the held-out room (real, swapped, blank frames)")
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {}
    sums: dict[str, dict[str, Any]] = {}
    for label, spec in specs.items():
        model = _baseline_loader(spec, bench)
        runs[label] = {m: _eval(bench, model, out, label, m, "generate", progress, sums) for m in FRAME_MODES}
    _log_stage(out, "evaluate", time.perf_counter() - t)

    t = stage(4, f"SFT warm start ({st.sft_steps} steps, full response layout), then Kinematic-GSPO ({steps} steps) "
                 "from it, on the training room(s)")
    sft_rows, rl_rows = ta.training_rows(bench, st, questions_file="questions_train.jsonl")
    rows = out / "train" / "rows"
    sft_file = ta.write_rows(rows / "sft.jsonl", sft_rows)
    rl_file = ta.write_rows(rows / "rl.jsonl", rl_rows)
    sft_model = ta.train_sft(tiny, sft_file, bench, out / "train" / "sft", st, 1, progress)
    run_dir = out / "train" / "kinematic_gspo"
    gspo_model = ta.train_gspo(sft_model, rl_file, bench, run_dir, st, 1, KINEMATIC_REWARD_WEIGHT, progress)
    _log_stage(out, "train", time.perf_counter() - t)

    t = stage(5, "evaluating " + ", ".join(TRAINED_LABELS) + " (likelihood protocol; real, swapped, blank frames)")
    for label, path in zip(TRAINED_LABELS, (tiny, sft_model, gspo_model)):
        load = ta.hf_loader(path, st.eval_max_new_tokens)
        runs[label] = {m: _eval(bench, load, out, label, m, "likelihood", progress, sums) for m in FRAME_MODES}
    _log_stage(out, "evaluate_trained", time.perf_counter() - t)

    t = stage(6, "writing report.md")
    report = _write_demo_report(out, bench, runs, sums, run_dir, quick=quick, st=st)
    _log_stage(out, "report", time.perf_counter() - t)
    echo(f"[dyn3d demo] done in {time.perf_counter() - t_all:.0f} s. Report: {report.resolve()}")
    return report


def _baseline_loader(spec: str, bench: Path) -> Callable[[], Any]:
    """Load a baseline once, on first use (``visual-change`` reads the training frames of ``bench``)."""
    cache: list[Any] = []

    def load() -> Any:
        if not cache:
            from dyn3d.eval import load_model

            extra = {"data_root": bench} if spec.startswith("visual-change:") else {}
            cache.append(load_model(spec, **extra))
        return cache[0]

    return load


def _eval(bench: Path, model: Any, out: Path, label: str, mode: str, protocol: str, progress: bool,
          sums: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One resumable evaluation on the held-out questions; real frames keep the ``results/<model>``
    folder the example scripts reuse."""
    from dyn3d.experiments.evaluation import _slug
    from dyn3d.experiments.training_ablation import evaluate_run

    folder = out / ("results" if mode == "real" else f"results_{mode}") / _slug(label)
    rows = evaluate_run(bench, model, folder, None, mode, protocol, progress, label,
                        questions_file="questions_eval.jsonl")
    if mode == "real":
        sums[label] = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    return rows


#: Fewer questions than this in a cell and the demo states no CI (a bootstrap over one or two 0/1
#: answers gives "[100, 100]", which says nothing) and says so in the cell.
MIN_N_FOR_CI = 10


def _cell(rows: Sequence[Mapping[str, Any]]) -> str:
    """``acc % (n = N) [lo, hi]``: accuracy, its question count and a 95 % bootstrap CI ("–" if n = 0;
    no CI, and the words "too few", under :data:`MIN_N_FOR_CI` questions)."""
    from dyn3d.eval.intervals import bootstrap_ci

    if not rows:
        return "–"
    xs = [1.0 if r.get("is_correct") else 0.0 for r in rows]
    if len(xs) < MIN_N_FOR_CI:
        return f"{100 * statistics.fmean(xs):.1f} (n = {len(xs)}: too few to say anything)"
    lo, hi = bootstrap_ci(xs)
    return f"{100 * statistics.fmean(xs):.1f} (n = {len(xs)}) [{100 * lo:.0f}, {100 * hi:.0f}]"


def _paired(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]]) -> tuple[float, float, float, int] | None:
    """``(a − b, lo, hi, n)`` in points: paired bootstrap over the questions both answered."""
    from dyn3d.eval.intervals import paired_bootstrap_diff

    bi = {str(r["id"]): r for r in b}
    ids = [str(r["id"]) for r in a if str(r["id"]) in bi]
    if not ids:
        return None
    ai = {str(r["id"]): r for r in a}
    d, lo, hi = paired_bootstrap_diff([1.0 if ai[i].get("is_correct") else 0.0 for i in ids],
                                      [1.0 if bi[i].get("is_correct") else 0.0 for i in ids])
    return 100 * d, 100 * lo, 100 * hi, len(ids)


def _diff(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]]) -> str:
    """Paired difference ``a − b`` in points with its 95 % bootstrap CI (rows aligned by id)."""
    p = _paired(a, b)
    if p is None:
        return "–"
    d, lo, hi, n = p
    if n < MIN_N_FOR_CI:
        return f"{d:+.1f} (n = {n}: too few to say anything)"
    return f"{d:+.1f} [{lo:+.0f}, {hi:+.0f}]"


def _frames_tables(runs: Mapping[str, Mapping[str, list[dict[str, Any]]]]) -> list[Any]:
    from dyn3d.eval.registry import model_label
    from dyn3d.experiments.table_report import Table

    dims = [d for d in ("kinematic", "spatial", "trajectory")
            if any(r.get("dimension") == d for rs in runs.values() for r in rs["real"])]
    overall = []
    for label, modes in runs.items():
        protocol = "likelihood" if label in TRAINED_LABELS else "generate"
        overall.append([model_label(DEMO_BASELINES.get(label, label).replace(":TRAIN", "")), protocol,
                        *(_cell(modes[m]) for m in FRAME_MODES), _diff(modes["real"], modes["swapped"]),
                        _diff(modes["real"], modes["blank"])])
    t1 = Table("Held-out accuracy by frames (accuracy %, questions n, 95 % bootstrap CI over questions)",
               ["model", "protocol", *FRAME_MODES, "real − swapped", "real − blank"], overall)
    per_dim = []
    for label, modes in runs.items():
        for m in FRAME_MODES:
            per_dim.append([model_label(DEMO_BASELINES.get(label, label).replace(":TRAIN", "")), m,
                            *(_cell([r for r in modes[m] if r.get("dimension") == d]) for d in dims)])
    t2 = Table("Held-out accuracy per dimension and frames (accuracy %, n, 95 % CI)", ["model", "frames", *dims],
               per_dim)
    # B1, B4 and B5 share one question stem; a type without a question in the held-out room is left out
    probe = [ty for ty in ("B1", "B4", "B5") if any(r.get("type_id") == ty for rs in runs.values() for r in rs["real"])]
    collapse = []
    for label, modes in runs.items():
        collapse.append([model_label(DEMO_BASELINES.get(label, label).replace(":TRAIN", "")),
                         *(_cell([r for r in modes["real"] if r.get("type_id") == ty]) for ty in probe)])
    names = {"B1": "B1 (displacement)", "B4": "B4 (the rotation trap: in-place rotation, no displacement)",
             "B5": "B5"}
    n_probe = {ty: max(sum(r.get("type_id") == ty for r in rs["real"]) for rs in runs.values()) for ty in probe}
    few = [ty for ty in probe if n_probe[ty] < MIN_N_FOR_CI]
    caveat = (f"; {', '.join(few)}: fewer than {MIN_N_FOR_CI} questions in this held-out room, too few to say "
              "anything (`examples/table_collapse.py` asks 18–24 per type)" if few else "")
    t3 = Table("Kinematic Collapse probe, real frames: " + (", ".join(names[ty] for ty in probe) or "no B1/B4/B5 question")
               + f" (accuracy %, n, 95 % CI{caveat})", ["model", *probe], collapse)
    return [t1, t2, t3]


def _acc(rows: Sequence[Mapping[str, Any]]) -> tuple[float | None, int]:
    xs = [1.0 if r.get("is_correct") else 0.0 for r in rows]
    return (100 * statistics.fmean(xs) if xs else None, len(xs))


def _findings(runs: Mapping[str, Mapping[str, list[dict[str, Any]]]], metrics: Path) -> str:
    """What the numbers show, sentence by sentence, computed from them (nothing here is assumed)."""
    from dyn3d.experiments.training_table import _fifths

    def acc(label: str, mode: str = "real", ty: str | None = None) -> str:
        a, n = _acc([r for r in runs[label][mode] if ty is None or r.get("type_id") == ty])
        return "no question" if a is None else f"{a:.1f} % (n = {n})"

    out = [
        f"**Collapse.** With real frames `visual-change` scores {acc('visual-change', ty='B1')} on B1 and "
        f"{acc('visual-change', ty='B4')} on the rotation trap B4 (in-place rotation: much visual change, no "
        f"displacement); `text-prior` scores {acc('text-prior', ty='B1')} and {acc('text-prior', ty='B4')}. "
        f"Overall, `text-prior` reaches {acc('text-prior')} and `type-prior` (metadata) {acc('type-prior')}. "
        "One held-out room holds only a few B4 questions; `python examples/table_collapse.py` measures the same "
        "baselines per type on 3 held-out sets × 8 rooms, with CIs (docs/benchmarks.md, \"Kinematic Collapse\").",
    ]
    g = TRAINED_LABELS[-1]
    a_real, a_sw, a_bl = acc(g), acc(g, "swapped"), acc(g, "blank")
    text = (f"**Learning.** `{g}` scores {a_real} with real frames, {a_sw} with swapped and {a_bl} with blank frames "
            f"(`tiny + SFT`: {acc(TRAINED_LABELS[1])}; untrained: {acc(TRAINED_LABELS[0])}; "
            f"`text-prior`: {acc('text-prior')}).")
    from dyn3d.rl.tracking import read_metrics

    logged = [r for r in read_metrics(metrics) if "reward" in r] if metrics.is_file() else []
    rw = [float(r["reward"]) for r in logged]
    if rw:
        first, last = _fifths(rw)
        text += (f" Its GSPO reward went from {first:+.3f} (mean of the first fifth of {len(rw)} steps) to "
                 f"{last:+.3f} (last fifth).")
    flat = [r for r in logged if float(r.get("frac_reward_zero_std", 0.0)) >= 1.0]
    if logged and len(flat) == len(logged):
        text += (" **Every GSPO group had equal rewards in every step** (no response had the layout, or all "
                 "scored alike): the GSPO stage had no learning signal and did not change the model.")
    elif flat:
        text += f" In {len(flat)} of {len(logged)} GSPO steps every group had equal rewards (no learning signal)."
    gain = _paired(runs[g]["real"], runs[TRAINED_LABELS[1]]["real"])
    if gain is not None:
        d, lo, hi, n = gain
        if n < MIN_N_FOR_CI:
            verdict = f"with {n} questions this run cannot say whether training helped"
        elif lo > 0:
            verdict = "training helped on this held-out room: the CI excludes 0"
        elif hi < 0:
            verdict = "training made it worse on this held-out room: the CI excludes 0"
        else:
            verdict = "this run does not show that Kinematic-GSPO improved on its SFT start: the CI contains 0"
        text += (f" Kinematic-GSPO − its SFT start, real frames: {d:+.1f} points [{lo:+.1f}, {hi:+.1f}] "
                 f"(paired 95 % bootstrap CI, n = {n}); {verdict}.")
    out.append(text)
    out.append("These are a few dozen questions on one held-out room of a toy model: the CIs are wide, and a "
               "difference whose CI contains 0 is not evidence. `examples/table_training_ablation.py` runs the "
               "larger, multi-seed version (docs/benchmarks.md).")
    return "\n\n".join(out)


def _write_demo_report(out: Path, bench: Path, runs: Mapping[str, Mapping[str, list[dict[str, Any]]]],
                       sums: dict[str, Any], run_dir: Path, *, quick: bool, st: Any) -> Path:
    from dyn3d import experiments as ex
    from dyn3d.plots import plot_reward_curve, plot_room_map

    split = json.loads((bench / "split.json").read_text(encoding="utf-8"))
    stats = json.loads((bench / "stats.json").read_text(encoding="utf-8"))
    room = split["eval"][0]
    img = out / "img"
    top = plot_room_map(out / "rooms" / room, bench, img / f"trajectories_{room}.png")
    reward = plot_reward_curve(run_dir / "logs" / "metrics.jsonl", img / "reward_curve.png",
                               title=f"Kinematic-GSPO from the SFT warm start ({st.gspo_steps} steps)")
    sheets = sorted((bench / "contact_sheets" / room).glob("video_*.png"))
    order = list(TRAJECTORY_NAMES)
    sheets.sort(key=lambda p: order.index(p.stem[6:]) if p.stem[6:] in order else 9)
    setting = ex.Setting(
        True, tuple(runs), str(bench),
        f"Rooms: {', '.join(split['train'])} (training) and {', '.join(split['eval'])} (held-out evaluation)"
        f"{'; quick variant: 96×64 renders, trajectories with a fifth of the frames' if quick else ''}. "
        f"Training (full fine-tuning of the tiny VLM, kinematic and trajectory types): SFT {st.sft_steps} steps × "
        f"{st.sft_batch} rows on the full response layout, then Kinematic-GSPO (λ = 0.1) {st.gspo_steps} steps × "
        f"{st.gspo_prompts}×{st.gspo_generations} responses from it.",
    )
    tables = [
        *ex.stats_tables(stats),
        *_frames_tables(runs),
        ex.main_results_table(sums, "Main results on the held-out room, real frames (accuracy %, 8 SE(3)-FPS frames)"),
        *ex.pilot_tables(sums, drop_empty=True),
    ]
    images = [(f"top-down map of {room} with its five trajectories", top)]
    images += [(f"keyframes of {room} / {p.stem[6:]}", p) for p in sheets]
    images.append(("Kinematic-GSPO reward per optimiser step (from the SFT warm start)", reward))
    notes = "\n".join(f"* `{k}` {v}" for k, v in BASELINE_NOTES.items())
    extra = (
        "### What each baseline can and cannot know\n\n" + notes + "\n* the tiny VLM sees the frames and the "
        "question text, as a real model does; its rows use the `likelihood` protocol (each option's text scored "
        "as its response), the baselines answer with a letter (`generate`).\n\n"
        "Frames: `real` = the video's own keyframes; `swapped` = the same room's keyframes from a video with other "
        "motion (does a model read the motion?); `blank` = mid-grey images (does it use the images at all? a model "
        "trained from scratch may read grey as \"static\", so `swapped` is the conservative control).\n\n"
        "### What the numbers show\n\n" + _findings(runs, run_dir / "logs" / "metrics.jsonl") + "\n\n"
        f"Full tables per model: `results/<model>/tables.md`; training logs: `{run_dir.relative_to(out)}/logs/`."
    )
    return ex.write_report(out, "report", "dyn3d demo report", setting, tables, images=images,
                           extra_markdown=extra)
