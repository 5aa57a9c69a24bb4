"""The training ablation on a CPU: a small VLM learns ego-motion (issue 11 §2).

(About 650 lines: the room builds, the arms' training, their evaluation and the table are one
experiment, read top to bottom. The settings live in :mod:`~dyn3d.experiments.training_setting`, the
rows in :mod:`~dyn3d.experiments.training_rows`, the command line in
:mod:`~dyn3d.experiments.training_ablation_cli`.)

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

import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dyn3d.experiments.training_rows import response_text, training_rows, write_rows
from dyn3d.experiments.training_setting import (
    _TRAIN_EVERYTHING,
    ARM_LABELS,
    ARMS,
    FRAME_MODES,
    KINEMATIC_TYPES,
    QUICK_SETTING,
    SETTING_V1,
    SETTINGS,
    TRAINING_SETTING,
    TrainingSetting,
    get_setting,
)
from dyn3d.experiments.training_table import (
    _param_count,
    _reward_curves,
    _tables,
    kinematic_components,
)
from dyn3d.io.atomic import atomic_write_json
from dyn3d.spec import KINEMATIC_REWARD_WEIGHT

__all__ = [
    "TRAINING_SETTING",
    "SETTING_V1",
    "QUICK_SETTING",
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
]

# ---------------------------------------------------------------------------------- data and models


def _build(out: Path, setting: TrainingSetting, n: int, first_seed: int, progress: bool) -> Path:
    """Build ``n`` embedded rooms of seeds ``first_seed..`` into ``out`` with the setting's
    :meth:`TrainingSetting.build_config` (through :func:`dyn3d.bench.build.build`, as ``dyn3d bench
    build <build_args>`` does: both give the same ``BuildConfig.digest()``, which the tests check)."""
    from dyn3d.bench.build import build, build_lock_name, parse_shard
    from dyn3d.io.lock import exclusive_lock
    from dyn3d.scenes.synthetic import make_synthetic_scenes

    if (out / "questions.jsonl").is_file() and (out / "build_report.json").is_file():
        done = json.loads((out / "build_report.json").read_text(encoding="utf-8"))
        if len(done.get("built", [])) + len(done.get("skipped", [])) >= n:
            return out
    with exclusive_lock(out, build_lock_name(parse_shard("0/1"))):
        scenes = make_synthetic_scenes(n, out / "rooms", first_seed=first_seed, num_gaussians=setting.room_gaussians)
        report = build(scenes, out, setting.build_config(), progress=progress)
    if report.failed:
        raise RuntimeError(f"{out}: {len(report.failed)} room(s) failed to build: {dict(report.failed)}")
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
                kinematic_weight: float, progress: bool, probe: tuple[Path, Path] | None = None) -> Path:
    """Full fine-tuning GSPO (``kinematic_weight`` = λ; 0 = Base GSPO) of ``model`` on the RL ``rows``
    into ``out``; resumes; returns the final model directory ``out/adapter``. ``probe``: ``(RL rows,
    their image root)`` of the validation probe, run every ``setting.probe_steps`` steps."""
    from dyn3d.models.policy import EVAL_MAX_PIXELS
    from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset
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
        probe_steps=setting.probe_steps if probe else 0, probe_size=setting.probe_size,
    )
    probe_rows = RLDataset(str(probe[0]), project_root=str(probe[1])) if probe and setting.probe_steps else None
    KinematicGSPO(cfg, probe_dataset=probe_rows).train()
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
        probe = (rows / "probe.jsonl", out / "data" / "val") if st.probe_steps else None
        final = train_gspo(start, rows / "rl.jsonl", train, run / arm, st, seed, float(_ARM_LAMBDA[arm]), progress,
                           probe)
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
    if st.probe_steps and not (out / "rows" / "probe.jsonl").is_file():
        # the GSPO validation probe: rooms of the validation seeds, never trained on, never reported
        val = _build(out / "data" / "val", st, st.eval_rooms, st.validation_seed, progress)
        write_rows(out / "rows" / "probe.jsonl", training_rows(val, st)[1])
    sft_rows, rl_rows = training_rows(train, st)
    write_rows(out / "rows" / "sft.jsonl", sft_rows)
    write_rows(out / "rows" / "rl.jsonl", rl_rows)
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
