"""``dyn3d demo``: the whole Dyn-3D pipeline on embedded rooms, offline, on a CPU.

:func:`run_demo` makes a few procedural rooms, builds the counterfactual benchmark (five trajectories
per room, SE(3)-FPS keyframes, questions B1–B19 with QC), evaluates the ``random``, ``prior``,
``geometry`` and ``oracle`` baselines and a tiny random-init VLM on the held-out room, trains the tiny
VLM with a few Kinematic-GSPO steps on the training rooms, evaluates it again, and writes
``report.md``. Every stage skips finished work (built scenes, answered questions, trained adapters),
so a rerun — or a run after an interruption — resumes. Output layout under ``out_dir``::

    rooms/synth_%05d/          the embedded scenes (ScanNet++ + splatfacto layout)
    bench/                     the built benchmark (questions.jsonl, frames/, stats.md, instruct/ ...)
    models/tiny_qwen2_5_vl/    the tiny offline VLM
    results/<model>/           results.jsonl, summary.json, tables.md per model
    train/kinematic_gspo/      checkpoints, logs/metrics.jsonl, adapter/
    img/                       trajectories and reward-curve PNGs
    report.md                  the report; demo_log.json: stage timings
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dyn3d.io.atomic import atomic_write_json
from dyn3d.spec import TRAJECTORY_NAMES

__all__ = ["run_demo", "DEMO_MODELS"]

#: Models of the demo's main table, in order (``tiny`` = the tiny offline VLM before training).
DEMO_MODELS: tuple[str, ...] = ("random", "prior", "geometry", "oracle", "tiny")
TRAINED_LABEL = "tiny + Kinematic-GSPO"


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


def run_demo(
    out_dir: str | Path = "runs/demo",
    *,
    quick: bool = False,
    num_rooms: int | None = None,
    train_steps: int | None = None,
    progress: bool = True,
    echo: Callable[[str], Any] = print,
) -> Path:
    """Run the demo pipeline into ``out_dir`` and return the path of ``report.md``.

    Args:
        out_dir: output folder (created; reused by a rerun, which resumes).
        quick: the small variant used by the test suite (2 rooms, 96×64 renders, trajectories with
            a fifth of the frames, 2 training steps); the report has the same tables.
        num_rooms: embedded rooms (default 3; quick 2; at least 2: training and held-out rooms).
        train_steps: Kinematic-GSPO optimiser steps (default 4; quick 2).
        progress: tqdm bars of the stages.
        echo: where stage messages go (``print``).

    Example (the quick variant: about 3 minutes of CPU time, see docs/benchmarks.md)::

        from dyn3d.demo import run_demo
        print(run_demo("runs/demo_quick", quick=True))
    """
    import torch

    from dyn3d import experiments as ex

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    steps = train_steps if train_steps is not None else (2 if quick else 4)
    if steps < 1:
        raise ValueError(f"train_steps must be >= 1, got {steps}")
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

    t = stage(3, "evaluating " + ", ".join(DEMO_MODELS) + " on the held-out room")
    models = ex.resolve_models(DEMO_MODELS, bench=bench, tiny_dir=tiny)
    sums = ex.evaluate_models(bench, models, out / "results", questions_file="questions_eval.jsonl",
                              progress=progress)
    _log_stage(out, "evaluate", time.perf_counter() - t)

    t = stage(4, f"Kinematic-GSPO: {steps} steps of the tiny VLM on the training room(s)")
    run_dir = out / "train" / "kinematic_gspo"
    adapter = ex.train_tiny_gspo(bench, tiny, run_dir, steps=steps, progress=progress)
    _log_stage(out, "train", time.perf_counter() - t)

    t = stage(5, f"evaluating {TRAINED_LABEL}")
    trained = ex.resolve_models([f"{TRAINED_LABEL}=tiny:{adapter}"], bench=bench, tiny_dir=tiny)
    sums.update(ex.evaluate_models(bench, trained, out / "results", questions_file="questions_eval.jsonl",
                                   progress=progress))
    _log_stage(out, "evaluate_trained", time.perf_counter() - t)

    t = stage(6, "writing report.md")
    report = _write_demo_report(out, bench, sums, run_dir, quick=quick, steps=steps)
    _log_stage(out, "report", time.perf_counter() - t)
    echo(f"[dyn3d demo] done in {time.perf_counter() - t_all:.0f} s. Report: {report.resolve()}")
    return report


def _write_demo_report(out: Path, bench: Path, sums: dict[str, Any], run_dir: Path, *, quick: bool,
                       steps: int) -> Path:
    from dyn3d import experiments as ex
    from dyn3d.plots import plot_reward_curve, plot_room_map

    split = json.loads((bench / "split.json").read_text(encoding="utf-8"))
    stats = json.loads((bench / "stats.json").read_text(encoding="utf-8"))
    room = split["eval"][0]
    img = out / "img"
    top = plot_room_map(out / "rooms" / room, bench, img / f"trajectories_{room}.png")
    reward = plot_reward_curve(run_dir / "logs" / "metrics.jsonl", img / "reward_curve.png",
                               title=f"Kinematic-GSPO on the tiny VLM ({steps} steps)")
    sheets = sorted((bench / "contact_sheets" / room).glob("video_*.png"))
    order = list(TRAJECTORY_NAMES)
    sheets.sort(key=lambda p: order.index(p.stem[6:]) if p.stem[6:] in order else 9)
    setting = ex.Setting(
        True, tuple(sums), str(bench),
        f"Rooms: {', '.join(split['train'])} (training) and {', '.join(split['eval'])} (held-out evaluation)"
        f"{'; quick variant: 96×64 renders, trajectories with a fifth of the frames' if quick else ''}.",
    )
    tables = [
        *ex.stats_tables(stats),
        ex.main_results_table(sums, "Main results on the held-out room (accuracy %, 8 SE(3)-FPS frames)"),
        *ex.pilot_tables(sums),
    ]
    images = [(f"top-down map of {room} with its five trajectories", top)]
    images += [(f"keyframes of {room} / {p.stem[6:]}", p) for p in sheets]
    images.append(("Kinematic-GSPO reward per optimiser step", reward))
    extra = (
        "The oracle answers from the metadata and must score 100 % (a consistency check of the whole chain); "
        "random is chance (25 % on four options); prior answers the most frequent answer per type of the "
        "training room; geometry is OpenCV monocular visual odometry on the frames. "
        f"Full tables per model: `results/<model>/tables.md`; training logs: `{run_dir.relative_to(out)}/logs/`."
    )
    return ex.write_report(out, "report", "dyn3d demo report", setting, tables, images=images,
                           extra_markdown=extra)
