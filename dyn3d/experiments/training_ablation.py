"""The training ablation on a CPU: a small VLM learns ego-motion (issue 11 §2).

(About 750 lines: the named settings, the room builds, the arms' training and the table are one
experiment, read top to bottom.)

A ≈ 1 M-parameter Qwen2.5-VL is built from a config (:func:`dyn3d.models.build_tiny_vlm`), saved,
and trained from scratch through the real trainer path (``from_pretrained``, full fine-tuning,
:class:`~dyn3d.rl.AnswerOnlySFT` then :class:`~dyn3d.rl.KinematicGSPO`) on embedded rooms; it is
evaluated on *other* rooms (disjoint seeds) with real, swapped and blank frames, beside the
``text-prior`` fitted on the training rooms. Four arms, each with the same seeds and budget:

* ``untrained`` -- the model as built (random init);
* ``sft`` -- SFT on the full response layout (warm start);
* ``base_gspo`` -- the SFT model, then GSPO with λ = 0 (no kinematic reward);
* ``kinematic_gspo`` -- the SFT model, then Kinematic-GSPO with λ = 0.1.

**The setting** (:data:`TRAINING_SETTING`, :data:`SETTINGS`) is named and fixed, so others can make
more rooms of it (``setting.json``'s ``build_args``) and evaluate the checkpoints the same way
(``eval_args``)::

    dyn3d bench build $(build_args) --synthetic 8 --synthetic-seed 5000 --out fresh
    dyn3d bench eval --data fresh --model hf:OUT/checkpoints/kinematic_gspo $(eval_args) --out res

**The training response** states the answer text first, then the paper's layout (``rl.md`` §1.1)::

    <answer text>
    <reasoning>
    truth: total_distance: 1.23 m; ...; average_speed: 0.25 m/s
    cot: <answer text>
    answer: B
    </reasoning>
    <answer>B</answer>

A trial run (issue 11) found that a model this small learns which answer *text* fits the frames long
before it learns to match a text to its letter; so the text comes first (the ``likelihood``
protocol scores exactly that continuation), every training question is repeated with its options
in several seeded orders (the letter then carries no prior), and the truth line gives Kinematic-GSPO
its R_kin. The ``generate`` protocol (the paper's) is reported too, with its parse rate and the truth
line's R_kin components.

Output layout under ``out``::

    data/train/, data/heldout/    the two builds (rooms of disjoint seeds)
    rows/                          sft.jsonl and rl.jsonl (training rows, with option orders)
    runs/seed_<s>/<arm>/           trainer output directories (checkpoints, logs, final model)
    checkpoints/<arm>/             the first seed's final model (hf: loadable) + logs/metrics.jsonl
    checkpoints/<arm>/seed_<s>/    every seed's final model
    results/<model>/<protocol>_<frames>/   evaluation runs (resumable)
    table.md, table.csv            the table; setting.json; reward_curves.png; ablation_log.json
    environment.json               torch, CPU capability and CPU of every machine that worked here
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from dyn3d.io.atomic import atomic_write_json, atomic_write_text
from dyn3d.spec import KINEMATIC_REWARD_WEIGHT

__all__ = [
    "TRAINING_SETTING",
    "KINEMATIC_TYPES",
    "ARMS",
    "ARM_LABELS",
    "FRAME_MODES",
    "TrainingSetting",
    "SETTINGS",
    "get_setting",
    "response_text",
    "training_rows",
    "train_sft",
    "train_gspo",
    "evaluate_run",
    "hf_loader",
    "kinematic_components",
    "run_training_ablation_embedded",
    "default_jobs",
    "main",
]

#: The name of the embedded setting of the training ablation (the default of the example).
TRAINING_SETTING = "cpu-kinematic-v1"
#: Kinematic (B1–B6) and trajectory (B17–B19) types: what the frames' motion decides. B2 asks for the
#: duration, which the prompt does not state, so it is left out.
KINEMATIC_TYPES: tuple[str, ...] = ("B1", "B3", "B4", "B5", "B6", "B17", "B18", "B19")
#: The four arms, in table order.
ARMS: tuple[str, ...] = ("untrained", "sft", "base_gspo", "kinematic_gspo")
ARM_LABELS: dict[str, str] = {
    "untrained": "(a) untrained",
    "sft": "(b) SFT only",
    "base_gspo": "(c) Base GSPO (λ = 0)",
    "kinematic_gspo": "(d) Kinematic-GSPO (λ = 0.1)",
}
#: Frame modes every model is evaluated with (real = the video's own keyframes).
FRAME_MODES: tuple[str, ...] = ("real", "swapped", "blank")
#: Trajectory frame counts of the setting: the paper's durations at 6 fps (five times fewer poses).
_FRAMES = {"fast": 30, "smooth": 90, "slow": 180, "rotation": 24, "translation": 24}
#: ≈ 1.2 M parameters: a 4-layer, 128-wide language model and a 2-block, 64-wide vision tower.
_TEXT = {"hidden_size": 128, "intermediate_size": 384, "num_hidden_layers": 4, "num_attention_heads": 8,
         "num_key_value_heads": 4}
_VISION = {"hidden_size": 64, "intermediate_size": 128, "out_hidden_size": 128, "num_heads": 2}
#: Matches no parameter name: full fine-tuning trains the vision tower too (the model is from scratch).
_TRAIN_EVERYTHING = r"(?!)"


@dataclass(frozen=True)
class TrainingSetting:
    """One embedded setting of the training ablation (every field is recorded in ``setting.json``).

    Rooms: training seeds ``0 .. train_rooms-1``, held-out seeds ``heldout_seed ..
    heldout_seed+eval_rooms-1`` (disjoint, so no held-out room is ever trained on). Renders
    ``width``×``height``, videos of ``trajectory_frames`` at ``fps``, SE(3)-FPS keyframes only
    (k = 8), build profile ``profile`` (``all``: every question that passes the filters, so the rooms
    do not move when the ``paper`` profile's fitted keep rates do). Model: :func:`~dyn3d.models.build_tiny_vlm` with ``text_config`` / ``vision_config``.
    Training: SFT ``sft_steps`` × ``sft_batch`` rows at ``sft_lr`` (cosine), then GSPO
    ``gspo_steps`` × (``gspo_prompts`` × ``gspo_generations``) at ``gspo_lr`` (constant), β = ``gspo_beta``.
    Every training question appears ``option_orders`` times, with seeded option orders. The
    ``generate`` protocol (parse rate, R_kin of the truth line; ~150 generated tokens per question) is
    run for the first ``generate_seeds`` seeds; the headline ``likelihood`` protocol for every seed.

    Example:
        >>> s = get_setting("cpu-kinematic-v1")
        >>> s.build_args()[:4], s.eval_args()[:2]
        (['--width', '96', '--height', '64'], ['--protocol', 'likelihood'])
    """

    name: str
    train_rooms: int
    eval_rooms: int
    heldout_seed: int = 1000
    width: int = 96
    height: int = 64
    fps: float = 6.0
    trajectory_frames: Mapping[str, int] = field(default_factory=lambda: dict(_FRAMES))
    room_gaussians: int = 4000
    profile: str = "all"
    types: tuple[str, ...] = KINEMATIC_TYPES
    option_orders: int = 4
    arch: str = "qwen2_5_vl"
    text_config: Mapping[str, Any] = field(default_factory=lambda: dict(_TEXT))
    vision_config: Mapping[str, Any] = field(default_factory=lambda: dict(_VISION))
    sft_steps: int = 600
    sft_batch: int = 4
    sft_lr: float = 2e-3
    gspo_steps: int = 30
    gspo_prompts: int = 4
    gspo_generations: int = 4
    gspo_lr: float = 2e-4
    gspo_beta: float = 0.0
    gspo_max_new_tokens: int = 160
    eval_max_new_tokens: int = 160
    seeds: tuple[int, ...] = (1, 2, 3)
    generate_seeds: int = 3

    def build_args(self) -> list[str]:
        """``dyn3d bench build`` arguments (besides ``--synthetic``, ``--synthetic-seed``, ``--out``)
        that make rooms of this setting."""
        frames = ",".join(f"{k}={v}" for k, v in self.trajectory_frames.items())
        return ["--width", str(self.width), "--height", str(self.height), "--fps", f"{self.fps:g}",
                "--trajectory-frames", frames, "--frame-sets", "se3fps", "--room-gaussians",
                str(self.room_gaussians), "--profile", self.profile, "--no-contact-sheets"]

    def eval_args(self) -> list[str]:
        """``dyn3d bench eval`` arguments of the headline protocol."""
        return ["--protocol", "likelihood", "--types", ",".join(self.types)]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["trajectory_frames"] = dict(self.trajectory_frames)
        return d


#: The named settings. ``cpu-kinematic-v1`` is the default (about 30 min on 2 free cores with two
#: worker processes): 600 SFT steps × 4 rows, then 30 GSPO steps per arm; only its first seed runs
#: the slow ``generate`` protocol (≈ 120 generated tokens per question). ``cpu-kinematic-v1-long`` is
#: the same with 150 GSPO steps (about an hour more). ``cpu-kinematic-v1-quick`` is
#: ``--quick`` (under 5 min: the pipeline, not a result); ``micro`` is the test suite's (seconds of
#: training; numbers meaningless). docs/benchmarks.md records every run of them, in order.
SETTINGS: dict[str, TrainingSetting] = {
    TRAINING_SETTING: TrainingSetting(TRAINING_SETTING, train_rooms=16, eval_rooms=6, generate_seeds=1),
    # registered before it ran (2026-12-16, session 4): v1 with 5x the GSPO steps (2,400 responses per
    # arm and seed; the paper's 3,000 steps are 6,000 or 144,000), the most two cores run in an hour;
    # v1's SFT is the same, so its SFT checkpoints can seed this one's OUT (docs/benchmarks.md)
    f"{TRAINING_SETTING}-long": TrainingSetting(f"{TRAINING_SETTING}-long", train_rooms=16, eval_rooms=6,
                                                generate_seeds=1, gspo_steps=150),
    f"{TRAINING_SETTING}-quick": TrainingSetting(
        f"{TRAINING_SETTING}-quick", train_rooms=2, eval_rooms=1, sft_steps=40, sft_batch=2, gspo_steps=3,
        gspo_prompts=2, option_orders=2, generate_seeds=1,
    ),
    "micro": TrainingSetting(
        "micro", train_rooms=1, eval_rooms=1, room_gaussians=1500, sft_steps=2, sft_batch=2, gspo_steps=1,
        gspo_prompts=1, gspo_generations=2, gspo_max_new_tokens=8, eval_max_new_tokens=8, option_orders=1, seeds=(1,),
        text_config={"hidden_size": 32, "intermediate_size": 64, "num_attention_heads": 2,
                     "num_key_value_heads": 1},
        vision_config={"hidden_size": 16, "intermediate_size": 32, "out_hidden_size": 32, "num_heads": 1},
    ),
}


def get_setting(name: str, **overrides: Any) -> TrainingSetting:
    """The named setting, with ``overrides`` (e.g. ``seeds=(1, 2)``); ValueError lists the names."""
    if name not in SETTINGS:
        raise ValueError(f"unknown training setting {name!r}; known: {', '.join(SETTINGS)}")
    return replace(SETTINGS[name], **overrides) if overrides else SETTINGS[name]


# ---------------------------------------------------------------------------------- training rows


def _truth_line(mt: Mapping[str, Any]) -> str:
    v = [float(x) for x in mt["displacement_vector"]]
    return (f"truth: total_distance: {float(mt['total_distance']):.2f} m; displacement_distance: "
            f"{float(mt['displacement_distance']):.2f} m; displacement_vector: [{v[0]:.2f}, {v[1]:.2f}, {v[2]:.2f}] m; "
            f"rotation_angle: {float(mt['rotation_angle']):.1f} deg; average_speed: {float(mt['average_speed']):.2f} m/s")


def response_text(answer_text: str, letter: str, motion_truth: Mapping[str, Any]) -> str:
    """The training response: the answer text, then ``<reasoning>`` (truth line, cot, answer) and
    ``<answer>`` (``rl.md`` §1.1), which both parsers read.

    Example:
        >>> mt = {"total_distance": 2, "displacement_distance": 1, "displacement_vector": [0, 0, 1],
        ...       "rotation_angle": 5, "average_speed": 0.4}
        >>> r = response_text("1.5 m to under 3 m", "C", mt)
        >>> r.splitlines()[0], r.splitlines()[-1]
        ('1.5 m to under 3 m', '<answer>C</answer>')
        >>> from dyn3d.eval.answer_parser import parse_answer
        >>> from dyn3d.rl.parse import parse_one
        >>> parse_answer(r).letter, parse_one(r).answer, parse_one(r).scalars["average_speed"]
        ('C', 'C', 0.4)
    """
    return (f"{answer_text}\n<reasoning>\n{_truth_line(motion_truth)}\ncot: {answer_text}\n"
            f"answer: {letter}\n</reasoning>\n<answer>{letter}</answer>")


def _option_orders(row: Mapping[str, Any], n: int, seed: int) -> list[tuple[list[str], str]]:
    """``n`` option orders of a question (the original first, then seeded distinct shuffles) as
    ``(options, correct letter)``."""
    from dyn3d.eval.answer_parser import question_options
    from dyn3d.spec import OPTION_LETTERS

    opts = question_options(dict(row))
    gold = opts[OPTION_LETTERS.index(str(row["correct_answer"]).strip().upper())]
    rng = random.Random(f"{seed}|{row['id']}")
    orders = [list(opts)]
    seen = {tuple(opts)}
    for _ in range(20 * n):
        if len(orders) >= min(n, math.factorial(len(opts))):
            break
        o = list(opts)
        rng.shuffle(o)
        if tuple(o) not in seen:
            seen.add(tuple(o))
            orders.append(o)
    return [(o, OPTION_LETTERS[o.index(gold)]) for o in orders]


def training_rows(bench: str | Path, setting: TrainingSetting, seed: int = 0,
                  questions_file: str = "questions.jsonl") -> tuple[list[dict], list[dict]]:
    """SFT and RL rows from ``bench/questions_file`` (the setting's types, every option order).

    The prompt is the evaluation's (:func:`dyn3d.eval.prompt.build_prompt`, frames first), so a
    trained model is evaluated on what it was trained on; image paths are relative to ``bench``.
    """
    from dyn3d.eval.answer_parser import split_question
    from dyn3d.eval.prompt import build_mcq_text, build_prompt, frame_paths
    from dyn3d.io.jsonl import read_jsonl
    from dyn3d.models.policy import IMAGE_MARKER
    from dyn3d.spec import OPTION_LETTERS

    bench = Path(bench)
    rows = [r for r in read_jsonl(bench / questions_file) if str(r.get("type_id")) in setting.types]
    if not rows:
        raise ValueError(f"{bench / questions_file}: no question of types {list(setting.types)}")
    sft, rl = [], []
    for r in rows:
        imgs = [str(p.relative_to(bench)) for p in frame_paths(bench / "frames", r)]
        stem, _ = split_question(str(r["question"]))
        for j, (opts, letter) in enumerate(_option_orders(r, setting.option_orders, seed)):
            prompt = IMAGE_MARKER * len(imgs) + build_prompt(build_mcq_text(stem, opts))
            text = opts[OPTION_LETTERS.index(letter)]
            sid = f"{r['id']}#o{j}"
            sft.append({"messages": [{"role": "user", "content": prompt},
                                     {"role": "assistant", "content": response_text(text, letter, r["motion_truth"])}],
                        "images": imgs, "id": sid})
            rl.append({"prompt": prompt, "images": imgs, "sample_id": sid, "task_type": r["type_id"],
                       "answer": json.dumps({"ground_truth_answer": letter, "motion_truth": r["motion_truth"],
                                             "question_type": r["type_id"], "answer_text": text})})
    return sft, rl


def _write_jsonl(path: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    atomic_write_text(path, "".join(json.dumps(x, ensure_ascii=False) + "\n" for x in rows))
    return path


# ---------------------------------------------------------------------------------- data and models


def _build(out: Path, setting: TrainingSetting, n: int, first_seed: int, progress: bool) -> Path:
    """``dyn3d bench build <build_args> --synthetic n --synthetic-seed first_seed --out out``, through
    the command line itself, so ``build_args`` reproduces exactly what was trained on."""
    from dyn3d.cli import main as cli_main

    if (out / "questions.jsonl").is_file() and (out / "build_report.json").is_file():
        done = json.loads((out / "build_report.json").read_text(encoding="utf-8"))
        if len(done.get("built", [])) + len(done.get("skipped", [])) >= n:
            return out
    argv = ["bench", "build", *setting.build_args(), "--synthetic", str(n), "--synthetic-seed", str(first_seed),
            "--out", str(out)] + ([] if progress else ["--no-progress"])
    rc = cli_main(argv)
    if rc:
        raise RuntimeError(f"dyn3d {' '.join(argv)} failed (exit {rc})")
    return out


def _build_model(path: Path, setting: TrainingSetting, seed: int) -> Path:
    """The untrained model of ``seed`` (written once to a temporary sibling, then renamed)."""
    import tempfile

    from dyn3d.models.tiny import build_tiny_vlm

    if (path / "config.json").is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    build_tiny_vlm(tmp, setting.arch, seed, text_config=setting.text_config, vision_config=setting.vision_config)
    if path.exists():
        shutil.rmtree(path)
    os.replace(tmp, path)
    return path


def train_sft(model: Path, rows: Path, root: Path, out: Path, setting: TrainingSetting, seed: int,
               progress: bool) -> Path:
    """Full fine-tuning SFT of ``model`` on the SFT ``rows`` (images relative to ``root``) into ``out``;
    resumes from the newest checkpoint; returns the final model directory ``out/adapter``."""
    from dyn3d.models.policy import EVAL_MAX_PIXELS
    from dyn3d.rl import AnswerOnlySFT, SFTConfig
    from dyn3d.rl.checkpoint import find_latest_checkpoint

    final = out / "adapter"
    if (final / "config.json").is_file():
        return final
    cfg = SFTConfig(
        model_name_or_path=str(model), train_file=str(rows), project_root=str(root), output_dir=str(out),
        dtype="float32", max_pixels=EVAL_MAX_PIXELS, use_lora=False, lora_exclude_regex=_TRAIN_EVERYTHING,
        max_steps=setting.sft_steps, per_device_batch_size=setting.sft_batch, gradient_accumulation_steps=1,
        learning_rate=setting.sft_lr, warmup_ratio=0.05, weight_decay=0.0, eval_fraction=0.0,
        save_steps=max(1, setting.sft_steps // 3), save_total_limit=1, logging_steps=1, seed=seed,
        log_with=[], progress_bar=progress,
        resume_from="latest" if find_latest_checkpoint(out) is not None else None,
    )
    AnswerOnlySFT(cfg).train()
    return final


def train_gspo(model: Path, rows: Path, root: Path, out: Path, setting: TrainingSetting, seed: int,
                kinematic_weight: float, progress: bool) -> Path:
    """Full fine-tuning GSPO (``kinematic_weight`` = λ; 0 = Base GSPO) of ``model`` on the RL ``rows``
    into ``out``; resumes; returns the final model directory ``out/adapter``."""
    from dyn3d.models.policy import EVAL_MAX_PIXELS
    from dyn3d.rl import GSPOConfig, KinematicGSPO
    from dyn3d.rl.checkpoint import find_latest_checkpoint

    final = out / "adapter"
    if (final / "config.json").is_file():
        return final
    cfg = GSPOConfig(
        model_name_or_path=str(model), train_file=str(rows), project_root=str(root), output_dir=str(out),
        dtype="float32", max_pixels=EVAL_MAX_PIXELS, use_lora=False, lora_exclude_regex=_TRAIN_EVERYTHING,
        num_prompts_per_rollout=setting.gspo_prompts, num_generations=setting.gspo_generations,
        max_new_tokens=setting.gspo_max_new_tokens, max_steps=setting.gspo_steps, warmup_steps=0,
        learning_rate=setting.gspo_lr, lr_scheduler="constant", beta=setting.gspo_beta,
        micro_batch_size=setting.gspo_prompts * setting.gspo_generations,
        save_steps=max(1, setting.gspo_steps // 2), save_total_limit=1, kinematic_weight=kinematic_weight,
        seed=seed, log_with=[], progress_bar=progress,
        resume_from="latest" if find_latest_checkpoint(out) is not None else None,
    )
    KinematicGSPO(cfg).train()
    return final


def _publish(src: Path, dest: Path, logs: Path | None) -> Path:
    """Copy a final model (and its trainer logs) to ``dest`` atomically (temporary sibling, rename)."""
    if (dest / "config.json").is_file():
        return dest
    tmp = dest.with_name(f".{dest.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("seed_*", "logs"))
    if logs is not None and logs.is_dir():
        shutil.copytree(logs, tmp / "logs")
    dest.mkdir(parents=True, exist_ok=True)
    for p in dest.iterdir():
        # the per-seed copies (and another worker's copy in flight, .seed_<s>.tmp) stay
        if not p.name.startswith(("seed_", ".seed_")):
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    for p in tmp.iterdir():
        os.replace(p, dest / p.name)
    shutil.rmtree(tmp)
    return dest


# ---------------------------------------------------------------------------------- evaluation


def evaluate_run(data: Path, model: Any, out: Path, types: Sequence[str] | None, frames_mode: str, protocol: str,
              progress: bool, name: str, questions_file: str = "questions.jsonl") -> list[dict[str, Any]]:
    """One resumable evaluation run of ``model`` (a spec string, or a zero-argument loader called only
    when there is something to evaluate); returns its result rows (sorted by question id)."""
    from dyn3d.eval import EvalConfig, evaluate
    from dyn3d.eval.results import read_results

    cfg = EvalConfig(questions_file=questions_file, frames_mode=frames_mode, protocol=protocol,
                     types=tuple(types) if types else None, progress=progress, plots=False, batch_size=8)
    if not (out / "summary.json").is_file():
        evaluate(data, model if isinstance(model, str) else model(), out, cfg, model_name=name)
    return sorted(read_results(out / "results.jsonl"), key=lambda r: str(r["id"]))


def hf_loader(path: Path, max_new_tokens: int) -> Callable[[], Any]:
    """Load an arm's checkpoint once, on first use, as ``hf:`` does (every frame mode reuses it)."""
    cache: list[Any] = []

    def load() -> Any:
        if not cache:
            from dyn3d.eval import load_model

            cache.append(load_model(f"hf:{path}", max_new_tokens=max_new_tokens))
        return cache[0]

    return load


def kinematic_components(rows: Sequence[Mapping[str, Any]], questions: Mapping[str, Mapping[str, Any]]) -> dict:
    """Mean R_kin and its per-field scores (``dyn3d.rl.rewards``) of generated responses, and the
    parse rate of the answer letter and of the reasoning block."""
    from dyn3d.rl.parse import parse_response
    from dyn3d.rl.rewards import kinematic_reward
    from dyn3d.rl.rewards.truth import MotionTruth

    texts = [str(r.get("raw_response") or "") for r in rows]
    truths = [dict(questions[str(r["id"])]["motion_truth"]) for r in rows]
    parsed = parse_response(texts)
    reward, scores = kinematic_reward(parsed, MotionTruth.from_dicts(truths))
    out = {"r_kin": float(reward.mean()), "n": len(rows),
           "parse_rate": sum(r.get("predicted_answer") is not None for r in rows) / max(len(rows), 1),
           "reasoning_rate": float(parsed.has_reasoning.double().mean())}
    for f, s in scores.items():
        ok = s[~s.isnan()]
        out[f] = float(ok.mean()) if len(ok) else None
    return out


def _acc(rows: Sequence[Mapping[str, Any]]) -> list[float]:
    return [1.0 if r.get("is_correct") else 0.0 for r in rows]


# ---------------------------------------------------------------------------------- the runner


def _log(out: Path, key: str, seconds: float) -> None:
    """Add ``seconds`` to ``key`` in ``ablation_log.json`` (worker processes log side by side, so the
    read-modify-write holds an advisory lock)."""
    import fcntl

    with open(out / ".ablation_log.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        p = out / "ablation_log.json"
        d = json.loads(p.read_text(encoding="utf-8")) if p.is_file() else {}
        d[key] = round(d.get(key, 0.0) + seconds, 1)
        atomic_write_json(p, d)


#: What each arm starts from (``None``: built from the config) and its GSPO λ (``None``: no GSPO).
_ARM_PARENT: dict[str, str | None] = {"untrained": None, "sft": "untrained", "base_gspo": "sft",
                                      "kinematic_gspo": "sft"}
_ARM_LAMBDA: dict[str, float | None] = {"untrained": None, "sft": None, "base_gspo": 0.0,
                                         "kinematic_gspo": KINEMATIC_REWARD_WEIGHT}


def _train_arm(out: Path, st: TrainingSetting, seed: int, arm: str, progress: bool) -> Path:
    """Train one arm of one seed from its parent arm's published model (resumes, or skips when done)
    and publish it under ``out/checkpoints/<arm>/seed_<seed>/`` (and ``<arm>/`` for the first seed)."""
    t = time.perf_counter()
    train, run, rows, ckpt = out / "data" / "train", out / "runs" / f"seed_{seed}", out / "rows", out / "checkpoints"
    parent = _ARM_PARENT[arm]
    start = ckpt / parent / f"seed_{seed}" if parent else None
    if arm == "untrained":
        final, logs = _build_model(run / "untrained", st, seed), None
    elif arm == "sft":
        final, logs = train_sft(start, rows / "sft.jsonl", train, run / arm, st, seed, progress), run / arm / "logs"
    else:
        final = train_gspo(start, rows / "rl.jsonl", train, run / arm, st, seed, float(_ARM_LAMBDA[arm]), progress)
        logs = run / arm / "logs"
    path = _publish(final, ckpt / arm / f"seed_{seed}", logs)
    if seed == st.seeds[0]:
        _publish(final, ckpt / arm, logs)
    _log(out, f"train_{arm}_seed_{seed}_s", time.perf_counter() - t)
    return path


def _eval_arm(out: Path, st: TrainingSetting, seed: int, arm: str, protocol: str, progress: bool) -> None:
    """Evaluate one arm of one seed on the held-out rooms: each frame mode under ``likelihood``, or
    real frames under ``generate`` (parse rate, truth-line R_kin). Results land under ``out/results``."""
    t = time.perf_counter()
    label = f"{arm}/seed_{seed}"
    load = hf_loader(out / "checkpoints" / arm / f"seed_{seed}", st.eval_max_new_tokens)
    for m in FRAME_MODES if protocol == "likelihood" else ("real",):
        evaluate_run(out / "data" / "heldout", load, out / "results" / label / f"{protocol}_{m}", st.types, m,
                     protocol, progress, label)
    _log(out, f"eval_{protocol}_seed_{seed}_s", time.perf_counter() - t)


def _worker_init(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    os.environ["TOKENIZERS_PARALLELISM"] = "false"


def _tasks(st: TrainingSetting) -> dict[tuple[Any, ...], tuple[set[tuple[Any, ...]], int]]:
    """Every task of a run, ``{task: (the tasks it needs, priority)}``: ``("train", seed, arm)`` and
    ``("eval", seed, arm, protocol)``. Priority (higher first) puts training, deepest chain first,
    before evaluation, so that no worker waits on a seed that another worker could have unlocked."""
    gen = set(st.seeds[: st.generate_seeds])
    out: dict[tuple[Any, ...], tuple[set[tuple[Any, ...]], int]] = {}
    for s in st.seeds:
        for arm in ARMS:
            parent = _ARM_PARENT[arm]
            out[("train", s, arm)] = ({("train", s, parent)} if parent else set(), 3 if arm in ("untrained", "sft") else 2)
            for protocol in ("likelihood", "generate") if s in gen else ("likelihood",):
                out[("eval", s, arm, protocol)] = ({("train", s, arm)}, 1 if protocol == "generate" else 0)
    return out


def _run_task(out: Path, st: TrainingSetting, task: tuple[Any, ...], progress: bool) -> None:
    if task[0] == "train":
        _train_arm(out, st, task[1], task[2], progress)
    else:
        _eval_arm(out, st, task[1], task[2], task[3], progress)


def _run_tasks(out: Path, st: TrainingSetting, jobs: int, progress: bool, echo: Callable[[str], Any]) -> None:
    """Every arm's training and evaluation, for every seed, on ``jobs`` worker processes.

    A task starts as soon as what it needs is done (an arm needs its parent arm; an evaluation its
    arm), highest priority first (:func:`_tasks`). Each task writes only its own files, so the
    outputs do not depend on ``jobs`` (given the same torch thread count per process). ``jobs == 1``
    runs everything in this process, in the same order of priorities.
    """
    tasks = _tasks(st)
    order = {t: i for i, t in enumerate(tasks)}
    done: set[tuple[Any, ...]] = set()

    def ready(exclude: set[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
        r = [t for t, (need, _) in tasks.items() if t not in done and t not in exclude and need <= done]
        return sorted(r, key=lambda t: (-tasks[t][1], order[t]))

    def describe(t: tuple[Any, ...]) -> str:
        return f"seed {t[1]}: {t[2]} " + ("trained" if t[0] == "train" else f"evaluated ({t[3]})")

    if jobs <= 1:
        while len(done) < len(tasks):
            t = ready(set())[0]
            _run_task(out, st, t, progress)
            done.add(t)
            echo(f"[training ablation] {describe(t)}")
        return
    import concurrent.futures as cf
    import multiprocessing as mp

    import torch
    from tqdm.auto import tqdm

    threads = max(1, torch.get_num_threads() // jobs)
    echo(f"[training ablation] {len(tasks)} tasks ({len(st.seeds)} seeds) on {jobs} worker processes "
         f"({threads} torch thread(s) each)")
    with cf.ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                initargs=(threads,)) as pool, \
            tqdm(total=len(tasks), desc="training ablation tasks", disable=not progress) as bar:
        running: dict[Any, tuple[Any, ...]] = {}
        while len(done) < len(tasks):
            for t in ready(set(running.values()))[: jobs - len(running)]:
                running[pool.submit(_run_task, out, st, t, False)] = t
            finished, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
            for f in finished:
                t = running.pop(f)
                f.result()  # a failed task stops the run (finished work stays on disk and resumes)
                done.add(t)
                bar.update(1)
                echo(f"[training ablation] {describe(t)}")


def _check_resume(path: Path, st: TrainingSetting) -> None:
    """Refuse an OUT whose ``setting.json`` names another setting: its finished models and answers
    would be reused as this setting's (a run resumes by skipping what exists)."""
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text(encoding="utf-8")).get("setting")
    except (OSError, ValueError, AttributeError) as e:
        raise ValueError(f"{path}: unreadable ({e}); use a new OUT") from None
    new = json.loads(json.dumps(st.to_dict()))
    if old != new:
        diff = sorted(k for k in set(old or {}) | set(new) if (old or {}).get(k) != new.get(k))
        raise ValueError(f"{path}: field 'setting' differs from {st.name!r} in {', '.join(diff)}; "
                         "use a new OUT (the models there belong to the other setting)")


def _record_environment(path: Path) -> list[dict[str, Any]]:
    """Add this process's software and CPU to ``path`` (a list, one entry per distinct environment
    that worked in this OUT) and return the list. Training is deterministic on one machine and stack,
    not across them (BLAS kernels differ by CPU), so a run that cannot be reproduced needs this to be
    explained (docs/benchmarks.md, run 3)."""
    import platform

    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    env = {"torch": torch.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(), "cpu": cpu,
           "python": platform.python_version(), "platform": platform.platform()}
    try:
        envs = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else []
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: unreadable ({e}); use a new OUT") from None
    if not isinstance(envs, list):
        raise ValueError(f"{path}: expected a list of environments, got {type(envs).__name__}; use a new OUT")
    if env not in envs:
        envs.append(env)
        atomic_write_json(path, envs)
    return envs


def default_jobs(st: TrainingSetting) -> int:
    """Worker processes by default: one per seed, at most one per available CPU core."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, len(st.seeds)))


def run_training_ablation_embedded(
    out: str | Path,
    *,
    setting: TrainingSetting | str = TRAINING_SETTING,
    progress: bool = True,
    echo: Callable[[str], Any] = print,
    paper: bool = False,
    jobs: int | None = None,
) -> Path:
    """Run the training ablation of ``setting`` into ``out`` (resumable) and return ``table.md``.

    Every stage skips finished work: built rooms, trained arms and seeds (their final model exists),
    answered questions. ``jobs`` worker processes (default :func:`default_jobs`) train and evaluate
    the seeds in parallel. See the module docstring for the layout.
    """
    from dyn3d.io.lock import exclusive_lock

    st = get_setting(setting) if isinstance(setting, str) else setting
    jobs = default_jobs(st) if jobs is None else jobs
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with exclusive_lock(out, name=".ablation.lock"):
        return _run_embedded(out, st, jobs, progress, echo, paper)


def _run_embedded(out: Path, st: TrainingSetting, jobs: int, progress: bool, echo: Callable[[str], Any],
                  paper: bool) -> Path:
    import torch

    from dyn3d.experiments.table_report import Setting
    from dyn3d.io.jsonl import read_jsonl

    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    torch.manual_seed(0)
    _check_resume(out / "setting.json", st)
    atomic_write_json(out / "setting.json", {"name": st.name, "build_args": st.build_args(),
                                             "eval_args": st.eval_args(), "setting": st.to_dict(),
                                             "arms": list(ARMS), "frame_modes": list(FRAME_MODES)})
    envs = _record_environment(out / "environment.json")

    t = time.perf_counter()
    echo(f"[training ablation] {st.name}: building {st.train_rooms} training and {st.eval_rooms} held-out rooms")
    train = _build(out / "data" / "train", st, st.train_rooms, 0, progress)
    heldout = _build(out / "data" / "heldout", st, st.eval_rooms, st.heldout_seed, progress)
    sft_rows, rl_rows = training_rows(train, st)
    _write_jsonl(out / "rows" / "sft.jsonl", sft_rows)
    _write_jsonl(out / "rows" / "rl.jsonl", rl_rows)
    _log(out, "build_s", time.perf_counter() - t)

    t = time.perf_counter()
    _run_tasks(out, st, jobs, progress, echo)
    _log(out, "train_and_evaluate_wall_s", time.perf_counter() - t)

    # every arm and seed with each frame mode (headline protocol), the generate protocol with real
    # frames (parse rate, truth-line R_kin), and the text prior fitted on the training rooms; the
    # finished runs are read back (evaluate_run skips a run whose summary exists)
    t = time.perf_counter()
    questions = {str(r["id"]): r for r in read_jsonl(heldout / "questions.jsonl")}
    res = out / "results"
    train_q = train / "questions.jsonl"
    baselines = {"random": "random", "text-prior": f"text-prior:{train_q}"}
    acc: dict[str, dict[str, dict[int, list[dict[str, Any]]]]] = {}
    for name, spec in baselines.items():
        acc[name] = {m: {0: evaluate_run(heldout, spec, res / name / f"generate_{m}", st.types, m, "generate",
                                      progress, name)} for m in FRAME_MODES}
    gen: dict[str, dict[int, list[dict[str, Any]]]] = {}
    models = {arm: {s: out / "checkpoints" / arm / f"seed_{s}" for s in st.seeds} for arm in ARMS}
    for arm in ARMS:
        acc[arm] = {m: {} for m in FRAME_MODES}
        gen[arm] = {}
        for seed, path in models[arm].items():
            label = f"{arm}/seed_{seed}"
            load = hf_loader(path, st.eval_max_new_tokens)
            for m in FRAME_MODES:
                acc[arm][m][seed] = evaluate_run(heldout, load, res / label / f"likelihood_{m}", st.types,
                                              m, "likelihood", progress, label)
            if seed in st.seeds[: st.generate_seeds]:
                gen[arm][seed] = evaluate_run(heldout, load, res / label / "generate_real", st.types, "real",
                                              "generate", progress, label)
    _log(out, "baselines_and_tables_s", time.perf_counter() - t)

    from dyn3d.experiments.table_report import write_report

    tables, targets = _tables(out, st, acc, gen, questions)
    images = []
    curves = _reward_curves(out, st)
    if curves is not None:
        images.append(("GSPO reward per optimiser step (mean over the rollout), every seed", curves))
    timing = json.loads((out / "ablation_log.json").read_text(encoding="utf-8"))
    detail = (f"Training setting `{st.name}` (setting.json): {st.train_rooms} training rooms (seeds 0–"
              f"{st.train_rooms - 1}) and {st.eval_rooms} held-out rooms (seeds {st.heldout_seed}–"
              f"{st.heldout_seed + st.eval_rooms - 1}), {st.width}×{st.height} renders, 8 SE(3)-FPS keyframes, types "
              f"{', '.join(st.types)}; a {_param_count(models['untrained'][st.seeds[0]]) / 1e6:.2f} M-parameter "
              f"{st.arch} from scratch, full fine-tuning; SFT {st.sft_steps} steps × {st.sft_batch} rows, then GSPO "
              f"{st.gspo_steps} steps × {st.gspo_prompts}×{st.gspo_generations} responses; seeds "
              f"{', '.join(map(str, st.seeds))}. Wall time (s): {json.dumps(timing)}. Ran on (environment.json): "
              + "; ".join(f"torch {e['torch']}, CPU capability {e['cpu_capability']}, CPU {e['cpu']!r}" for e in envs)
              + ("" if len(envs) == 1 else " (more than one machine or software stack: floating-point results, and "
                 "so the trained models, may differ between them)") + ".")
    s = Setting(True, tuple([*baselines, *(ARM_LABELS[a] for a in ARMS)]), str(heldout), detail)
    extra = "\n".join(["### Targets (issue 11), as measured", "", *targets, "",
                       "Headline protocol: `" + " ".join(st.eval_args()) + "`; reproduce the rooms with "
                       "`dyn3d bench build " + " ".join(st.build_args()) + " --synthetic N --synthetic-seed S --out DIR`."])
    from dyn3d.experiments.paper import paper_training_table

    return write_report(out, "table", "Training ablation: a small VLM learns ego-motion on a CPU", s, tables,
                        paper=[paper_training_table()] if paper else (), images=images, extra_markdown=extra)


def _param_count(model_dir: Path) -> int:
    from safetensors import safe_open

    n = 0
    with safe_open(str(model_dir / "model.safetensors"), framework="pt") as f:
        for k in f.keys():
            n += math.prod(f.get_slice(k).get_shape())
    return n


def _fmt(xs: Sequence[float]) -> str:
    """``mean ± sd`` in percent over seeds (sd omitted for one seed)."""
    m = 100 * statistics.fmean(xs)
    return f"{m:.1f} ± {100 * statistics.stdev(xs):.1f}" if len(xs) > 1 else f"{m:.1f}"


def _per_question(runs: Mapping[int, Sequence[Mapping[str, Any]]], keep: Callable[[Mapping[str, Any]], bool]) -> list[float]:
    """Correctness per question averaged over seeds (the unit of the bootstrap over questions)."""
    seeds = list(runs)
    ids = [str(r["id"]) for r in runs[seeds[0]] if keep(r)]
    by = {s: {str(r["id"]): (1.0 if r.get("is_correct") else 0.0) for r in runs[s]} for s in seeds}
    return [statistics.fmean(by[s][i] for s in seeds) for i in ids]


def _tables(out: Path, st: TrainingSetting, acc: Mapping[str, Any], gen: Mapping[str, Any],
            questions: Mapping[str, Mapping[str, Any]]) -> tuple[list[Any], list[str]]:
    from dyn3d.eval.intervals import bootstrap_ci, paired_bootstrap_diff
    from dyn3d.experiments.table_report import Table

    def dim(r: Mapping[str, Any]) -> str:
        return str(questions[str(r["id"])].get("dimension"))

    groups: list[tuple[str, Callable[[Mapping[str, Any]], bool]]] = [("overall", lambda r: True)]
    dims = sorted({str(q.get("dimension")) for q in questions.values() if str(q.get("type_id")) in st.types})
    groups += [(d, (lambda r, d=d: dim(r) == d)) for d in dims]
    cols = ["model", "frames", "n"] + [f"{g} (mean ± sd)" for g, _ in groups] + ["overall 95 % CI"]
    rows = []
    for name, modes in acc.items():
        label = ARM_LABELS.get(name, name)
        for m in FRAME_MODES:
            runs = modes[m]
            cells = []
            for _, keep in groups:
                per_seed = [statistics.fmean(_acc([r for r in rs if keep(r)]) or [float("nan")]) for rs in runs.values()]
                cells.append(_fmt(per_seed))
            pq = _per_question(runs, lambda r: True)
            lo, hi = bootstrap_ci(pq)
            rows.append([label, m, len(pq), *cells, f"[{100 * lo:.1f}, {100 * hi:.1f}]"])
    main = Table(f"Held-out accuracy (%), {len(st.seeds)} seeds per arm; protocol: trained arms `likelihood`, "
                 "baselines `generate` (they answer with a letter)", cols, rows)

    diffs = []
    prior = {str(r["id"]): (1.0 if r.get("is_correct") else 0.0) for r in acc["text-prior"]["real"][0]}
    targets: list[str] = []
    for arm in ARMS:
        real = _per_question(acc[arm]["real"], lambda r: True)
        ids = [str(r["id"]) for r in acc[arm]["real"][st.seeds[0]]]
        cells = []
        for other in ("swapped", "blank"):
            d, lo, hi = paired_bootstrap_diff(real, _per_question(acc[arm][other], lambda r: True))
            cells.append(f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]")
        d, lo, hi = paired_bootstrap_diff(real, [prior[i] for i in ids])
        cells.append(f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]")
        diffs.append([ARM_LABELS[arm], len(real), *cells])
    diff_t = Table("Differences in points (paired bootstrap over questions, 95 % CI; seeds averaged per question)",
                   ["model", "n", "real − swapped", "real − blank", "real − text-prior (real)"], diffs)

    kin_rows = []
    for arm in ARMS:
        comps = [kinematic_components(rs, questions) for rs in gen[arm].values()]
        accs = [statistics.fmean(_acc(rs)) for rs in gen[arm].values()]
        from dyn3d.spec import MOTION_FIELDS

        row = [ARM_LABELS[arm], comps[0]["n"], _fmt(accs), _fmt([c["parse_rate"] for c in comps]),
               _fmt([c["reasoning_rate"] for c in comps]),
               f"{statistics.fmean(c['r_kin'] for c in comps):+.3f}"]
        for f in MOTION_FIELDS:
            vals = [c[f] for c in comps if c[f] is not None]
            row.append(f"{statistics.fmean(vals):+.3f}" if vals else "–")
        kin_rows.append(row)
    from dyn3d.spec import MOTION_FIELDS

    kin_t = Table(f"Generate protocol with real frames: accuracy, parse rates and the truth line's R_kin (mean over "
                  f"the first {st.generate_seeds} seed(s); each field scored in [−1, 1] by dyn3d.rl.rewards)",
                  ["model", "n", "accuracy %", "letter parsed %", "reasoning parsed %", "R_kin", *MOTION_FIELDS],
                  kin_rows)

    # targets, exactly as measured
    k = ARMS[-1]
    real = _per_question(acc[k]["real"], lambda r: True)
    d, lo, hi = paired_bootstrap_diff(real, _per_question(acc[k]["swapped"], lambda r: True))
    ok = d >= 0.03 and lo > 0
    targets.append(f"- real − swapped for Kinematic-GSPO ≥ 3 points with CI > 0: {100 * d:+.1f} "
                   f"[{100 * lo:+.1f}, {100 * hi:+.1f}] → **{'met' if ok else 'not met'}**")
    ids = [str(r["id"]) for r in acc[k]["real"][st.seeds[0]]]
    d, lo, hi = paired_bootstrap_diff(real, [prior[i] for i in ids])
    targets.append(f"- Kinematic-GSPO (real) − text-prior: {100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] → "
                   f"**{'met' if lo > 0 else 'not met'}**")
    targets.extend(_reward_targets(out, st))
    d, lo, hi = paired_bootstrap_diff(real, _per_question(acc["base_gspo"]["real"], lambda r: True))
    targets.append(f"- (d) Kinematic-GSPO − (c) Base GSPO, real frames: {100 * d:+.1f} [{100 * lo:+.1f}, "
                   f"{100 * hi:+.1f}] points")
    return [main, diff_t, kin_t], targets


def _metric_rows(out: Path, seed: int, arm: str) -> list[dict[str, Any]]:
    from dyn3d.rl.tracking import read_metrics

    p = out / "runs" / f"seed_{seed}" / arm / "logs" / "metrics.jsonl"
    return [r for r in read_metrics(p) if "reward" in r] if p.is_file() else []


def _fifths(rewards: Sequence[float]) -> tuple[float, float]:
    """Mean reward over the first and over the last fifth of the steps (at least one step each)."""
    k = max(1, len(rewards) // 5)
    return statistics.fmean(rewards[:k]), statistics.fmean(rewards[-k:])


def _reward_targets(out: Path, st: TrainingSetting) -> list[str]:
    lines = []
    for arm in ("base_gspo", "kinematic_gspo"):
        rises = []
        for seed in st.seeds:
            rw = [float(r["reward"]) for r in _metric_rows(out, seed, arm)]
            if rw:
                first, last = _fifths(rw)
                rises.append((seed, first, last))
        if not rises:
            continue
        mean_rise = statistics.fmean(last - first for _, first, last in rises)
        per = "; ".join(f"seed {s}: {f:+.3f} → {la:+.3f}" for s, f, la in rises)
        verdict = ("**met**" if mean_rise >= 0.1 else "**not met**") if arm == "kinematic_gspo" else "(reference)"
        lines.append(f"- {ARM_LABELS[arm]} GSPO reward, last fifth − first fifth of the steps ≥ 0.1: "
                     f"{mean_rise:+.3f} (mean over seeds; {per}) → {verdict}")
    return lines


def _reward_curves(out: Path, st: TrainingSetting) -> Path | None:
    from dyn3d.plots import plot_reward_curves

    series = {}
    for arm in ("base_gspo", "kinematic_gspo"):
        for seed in st.seeds:
            rows = _metric_rows(out, seed, arm)
            if rows:
                series[f"{ARM_LABELS[arm]}, seed {seed}"] = ([int(r["step"]) for r in rows],
                                                            [float(r["reward"]) for r in rows])
    if not series:
        return None
    return plot_reward_curves(series, out / "reward_curves.png",
                              title=f"GSPO reward R per step ({st.name})")


def parser() -> argparse.ArgumentParser:
    """The command line of ``examples/table_training_ablation.py``."""
    p = argparse.ArgumentParser(
        description="Training ablation: a small VLM trained from scratch on embedded rooms (untrained, SFT only, "
        "Base GSPO, Kinematic-GSPO), evaluated on held-out rooms with real, swapped and blank frames.",
        epilog="With --data and four --model LABEL=SPEC: evaluate your own four checkpoints instead (the paper's setting).",
    )
    p.add_argument("--out", default="runs/tables/table_training_ablation", help="output folder")
    p.add_argument("--setting", default=None, choices=sorted(SETTINGS),
                   help=f"named embedded setting (default {TRAINING_SETTING}; --quick: {TRAINING_SETTING}-quick)")
    p.add_argument("--quick", action="store_true", help=f"the {TRAINING_SETTING}-quick setting (a few minutes)")
    p.add_argument("--seeds", default=None, help="comma-separated training seeds (default: the setting's, 1,2,3)")
    p.add_argument("--data", default=None, help="user setting: a built Dyn-3D benchmark")
    p.add_argument("--model", action="append", default=None, metavar="[LABEL=]SPEC",
                   help="user setting: the four trained checkpoints, in the order (a)-(d)")
    p.add_argument("--workdir", default=None, help="user setting: where results go (default OUT/_work)")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes that train and evaluate seeds in parallel (default: one per seed, at most "
                   "one per CPU core; 1 = everything in this process)")
    p.add_argument("--paper", action="store_true", help="also print the paper's numbers, in their own section")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    return p


def main(argv: Sequence[str] | None = None) -> Path:
    """Entry point of ``examples/table_training_ablation.py``; prints the table and returns its path."""
    args = parser().parse_args(argv)
    if args.data is not None:
        from dyn3d.experiments.runners import run_training_ablation

        path = run_training_ablation(args.out, models=args.model, data=args.data, paper=args.paper,
                                     progress=not args.no_progress, workdir=args.workdir)
    else:
        name = args.setting or (f"{TRAINING_SETTING}-quick" if args.quick else TRAINING_SETTING)
        over = {"seeds": tuple(int(x) for x in args.seeds.split(",") if x.strip())} if args.seeds else {}
        try:
            path = run_training_ablation_embedded(args.out, setting=get_setting(name, **over),
                                                  progress=not args.no_progress, paper=args.paper, jobs=args.jobs)
        except ValueError as e:  # bad input: one line, no traceback (work already done stays on disk)
            raise SystemExit(f"table_training_ablation: error: {e}") from None
    print(path.read_text(encoding="utf-8"))
    print(f"wrote {path} and {path.with_suffix('.csv')}")
    return path
