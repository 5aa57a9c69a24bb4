"""Benchmark: does Kinematic-GSPO learn as TRL's GRPOTrainer does, given the same inputs? (issue 20 §1)

    python benchmarks/bench_rl_learning.py --out OUT                       # the toy, seeds 1-3
    python benchmarks/bench_rl_learning.py --out OUT --setting kinematic \\
        --sft-model SFT_DIR --rows rl.jsonl --root BENCH                    # one kinematic setting

Both trainers run on the same model, rows, reward and hyper-parameters, each seed and trainer in its
own subprocess (one torch thread):

* ``toy``: the share of digit characters in the response, on a random-init tiny Qwen2.5-VL
  (``build_tiny_vlm``); 64 rows with one flat grey 56×56 image; 8 prompts × G = 4 responses of 8
  tokens per step; full fine-tuning; constant lr 1e-3; β = 0; one optimiser step per rollout; 40 steps.
* ``kinematic``: the training ablation's RL rows (``--rows``, images under ``--root``) from an SFT start
  (``--sft-model``), the paper's reward (R_ans + 0.1·R_fmt + 0.1·R_kin; TRL gets the same function through
  ``as_trl_reward``); 4 prompts × G = 4, 160 new tokens, full fine-tuning, constant lr 2e-4, β = 0,
  30 steps (the ``cpu-kinematic-v1`` GSPO arm).

TRL is configured as GSPO (``importance_sampling_level="sequence"``, ``loss_type="grpo"``, ε 3e-4 / 4e-4,
one generation per step). Writes ``OUT/<setting>.json`` (every step's reward of every run) and
``OUT/<setting>.png`` (both reward curves, mean over seeds and each seed), and prints, per trainer,
the rise (last fifth − first fifth of the step rewards) and the difference of the last-fifth means,
dyn3d − TRL, with its 95 % Student-t CI over seeds. A benchmark, not a timed test: nothing asserts.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

TOY = {"prompts": 8, "g": 4, "tokens": 8, "lr": 1e-3, "steps": 40}
KIN = {"prompts": 4, "g": 4, "tokens": 160, "lr": 2e-4, "steps": 30}


def digit_share(texts: list[str]) -> list[float]:
    return [sum(c.isdigit() for c in t) / max(len(t), 1) for t in texts]


def _toy_rows() -> list[dict]:
    import json as _json

    from PIL import Image

    return [{"text": f"Question {i}: how far did the camera move? The video lasts 4 seconds.",
             "images": [Image.new("RGB", (56, 56), (128, 128, 128))],
             "answer": _json.dumps({"ground_truth_answer": "ABCD"[i % 4]}), "sample_id": f"s{i}"} for i in range(64)]


def _kin_rows(rows_file: str, root: str) -> list[dict]:
    from PIL import Image

    from dyn3d.io.jsonl import read_jsonl
    from dyn3d.models.policy import IMAGE_MARKER

    out = []
    for r in read_jsonl(rows_file):
        imgs = [Image.open(Path(root) / p).convert("RGB") for p in r["images"]]
        out.append({"text": str(r["prompt"]).replace(IMAGE_MARKER, ""), "images": imgs, "answer": r["answer"],
                    "sample_id": r["sample_id"]})
    return out


def worker(trainer: str, setting: str, model: str, seed: int, out_dir: str, rows_file: str | None,
           root: str | None) -> list[float]:
    """One run; returns the reward of every optimiser step."""
    import torch

    torch.set_num_threads(1)
    p = TOY if setting == "toy" else KIN
    rows = _toy_rows() if setting == "toy" else _kin_rows(str(rows_file), str(root))
    if trainer == "dyn3d":
        from dyn3d.models.policy import IMAGE_MARKER
        from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset

        cfg = GSPOConfig(
            model_name_or_path=model, output_dir=out_dir, dtype="float32", use_lora=False, lora_exclude_regex=r"(?!)",
            num_prompts_per_rollout=p["prompts"], num_generations=p["g"], max_new_tokens=p["tokens"],
            max_steps=p["steps"], learning_rate=p["lr"], lr_scheduler="constant", warmup_steps=0, beta=0.0,
            micro_batch_size=p["prompts"] * p["g"], seed=seed, progress_bar=False, log_with=[], save_steps=10_000,
            kl_metric=False,
        )  # fmt: skip
        ds = RLDataset([{"prompt": IMAGE_MARKER * len(r["images"]) + r["text"], "images": r["images"],
                         "answer": r["answer"], "sample_id": r["sample_id"]} for r in rows])  # fmt: skip
        reward = (lambda texts, batch: torch.tensor(digit_share(texts), dtype=torch.float64)) if setting == "toy" else None
        tr = KinematicGSPO(cfg, train_dataset=ds, reward=reward)
        tr.train()
        return [float(h["reward"]) for h in tr.history]
    from datasets import Dataset
    from trl import GRPOConfig, GRPOTrainer

    from dyn3d.models.loading import load_vlm
    from dyn3d.rl import as_trl_reward

    def digit_reward(completions, **kwargs):
        texts = [c if isinstance(c, str) else c[-1]["content"] for c in completions]
        return digit_share([t if isinstance(t, str) else " ".join(x.get("text", "") for x in t) for t in texts])

    mdl, processor = load_vlm(model, dtype="float32")
    ds = Dataset.from_list([{"prompt": [{"role": "user", "content": r["text"]}], "images": r["images"],
                             "answer": r["answer"]} for r in rows])  # fmt: skip
    args = GRPOConfig(
        output_dir=out_dir, use_cpu=True, bf16=False, report_to="none", per_device_train_batch_size=p["prompts"] * p["g"],
        gradient_accumulation_steps=1, steps_per_generation=1, num_generations=p["g"],
        max_completion_length=p["tokens"], max_steps=p["steps"], learning_rate=p["lr"], lr_scheduler_type="constant",
        warmup_steps=0, importance_sampling_level="sequence", loss_type="grpo", beta=0.0, epsilon=3e-4,
        epsilon_high=4e-4, temperature=1.0, top_p=0.95, weight_decay=0.01, max_grad_norm=1.0,
        gradient_checkpointing=False, save_strategy="no", logging_steps=1, disable_tqdm=True, seed=seed,
    )  # fmt: skip
    tr = GRPOTrainer(model=mdl, processing_class=processor,
                     reward_funcs=[digit_reward if setting == "toy" else as_trl_reward()], args=args, train_dataset=ds)
    tr.train()
    return [float(h["reward"]) for h in tr.state.log_history if "reward" in h]


def rise(r: list[float]) -> float:
    k = max(1, len(r) // 5)
    return statistics.fmean(r[-k:]) - statistics.fmean(r[:k])


def last_fifth(r: list[float]) -> float:
    return statistics.fmean(r[-max(1, len(r) // 5):])


def plot(results: dict, png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for trainer, colour in (("dyn3d", "tab:blue"), ("trl", "tab:orange")):
        runs = list(results[trainer].values())
        for r in runs:
            ax.plot(range(1, len(r) + 1), r, color=colour, alpha=0.25, lw=0.8)
        n = min(len(r) for r in runs)
        mean = [statistics.fmean(r[i] for r in runs) for i in range(n)]
        label = "dyn3d KinematicGSPO" if trainer == "dyn3d" else "TRL GRPOTrainer (GSPO)"
        ax.plot(range(1, n + 1), mean, color=colour, lw=2, label=f"{label}, mean of {len(runs)} seeds")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("mean reward of the step's responses")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--setting", default="toy", choices=("toy", "kinematic"))
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--steps", type=int, default=None, help="override the setting's steps")
    ap.add_argument("--sft-model", default=None, help="kinematic: the SFT start (an hf: folder)")
    ap.add_argument("--rows", default=None, help="kinematic: RL rows (the ablation's rows/rl.jsonl)")
    ap.add_argument("--root", default=None, help="kinematic: the folder the rows' images are relative to")
    ap.add_argument("--worker", nargs=7, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        trainer, setting, model, seed, out_dir, rows, root = a.worker
        if a.steps:
            (TOY if setting == "toy" else KIN)["steps"] = a.steps
        print("REWARDS " + json.dumps(worker(trainer, setting, model, int(seed), out_dir,
                                             None if rows == "-" else rows, None if root == "-" else root)))
        return 0
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.setting == "kinematic" and not (a.sft_model and a.rows and a.root):
        ap.error("--setting kinematic needs --sft-model, --rows and --root")
    tmp = Path(tempfile.mkdtemp(prefix="bench_rl_learning_"))
    if a.setting == "toy":
        from dyn3d.models.tiny import build_tiny_vlm

        model = str(build_tiny_vlm(tmp / "tiny", seed=0))
    else:
        model = str(a.sft_model)
    seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
    json_path = out / f"{a.setting}.json"
    results: dict = json.loads(json_path.read_text()) if json_path.is_file() else {"dyn3d": {}, "trl": {}}
    for seed in seeds:
        for trainer in ("dyn3d", "trl"):
            if str(seed) in results[trainer]:
                continue  # finished in an earlier run of this command: resume
            cmd = [sys.executable, __file__, "--out", str(out), "--worker", trainer, a.setting, model, str(seed),
                   str(tmp / f"{trainer}_{seed}"), a.rows or "-", a.root or "-"]
            if a.steps:
                cmd += ["--steps", str(a.steps)]
            proc = subprocess.run(cmd, capture_output=True, text=True, env={**__import__("os").environ,
                                  "OMP_NUM_THREADS": "1", "TOKENIZERS_PARALLELISM": "false"})
            line = next((x for x in proc.stdout.splitlines() if x.startswith("REWARDS ")), None)
            if proc.returncode or line is None:
                print(proc.stderr[-3000:], file=sys.stderr)
                raise SystemExit(f"{trainer} seed {seed} failed (exit {proc.returncode})")
            results[trainer][str(seed)] = json.loads(line[len("REWARDS "):])
            json_path.write_text(json.dumps(results, indent=1))
            r = results[trainer][str(seed)]
            print(f"{a.setting} {trainer:5s} seed {seed}: {len(r)} steps, rise {rise(r):+.3f}, last fifth {last_fifth(r):.3f}")
    from dyn3d.eval.intervals import replicate_t_interval

    common = sorted(set(results["dyn3d"]) & set(results["trl"]), key=int)
    for trainer in ("dyn3d", "trl"):
        rises = [rise(results[trainer][s]) for s in common]
        print(f"{trainer}: rise per seed " + ", ".join(f"{x:+.3f}" for x in rises) + f" (mean {statistics.fmean(rises):+.3f})")
    diffs = [last_fifth(results["dyn3d"][s]) - last_fifth(results["trl"][s]) for s in common]
    if len(diffs) >= 2:
        m, lo, hi = replicate_t_interval(diffs)
        print(f"last-fifth mean reward, dyn3d - TRL: {m:+.3f} [{lo:+.3f}, {hi:+.3f}] (95 % t-interval over "
              f"{len(diffs)} seeds)")
    png = out / f"{a.setting}.png"
    plot({k: {s: results[k][s] for s in common} for k in results}, png,
         f"{a.setting}: Kinematic-GSPO vs TRL GRPOTrainer, same model, rows, reward and settings")
    print(f"wrote {json_path} and {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
