"""Benchmark: Kinematic-GSPO reward throughput, and one trainer step against TRL 1.20, same run.

    python benchmarks/bench_rl.py                   # everything; writes nothing
    python benchmarks/bench_rl.py --json out.json --steps 6 --threads 1

1. Reward throughput: ``score_responses`` on 48 (one rollout of the paper) and 10,000 responses
   (a realistic mix: full layouts with random values, partial layouts, tag-only, garbage), batched,
   and the same responses scored one call per response for reference.
2. Trainer step: on the tiny offline Qwen2.5-VL (``build_tiny_vlm``), 12 prompts × G = 4, 2 frames of
   56×56 per prompt, ``max_new_tokens`` 16, LoRA r 32 / α 64 on the 7 projections, β = 0.01,
   ε 3e-4 / 4e-4, one optimiser step per rollout, micro-batch 8 (6 micro-batches per step), for
   ``dyn3d.rl.KinematicGSPO`` and for ``trl.GRPOTrainer`` configured as GSPO
   (``importance_sampling_level="sequence"``, ``loss_type="grpo"``, ``steps_per_generation`` =
   gradient accumulation = 6) with dyn3d's reward through ``as_trl_reward``. Each runs in its own
   subprocess; steps/s is measured over the steps after the first (warm-up), peak memory is the
   process's peak RSS (``VmHWM``) and its growth over the RSS just before training.

Target (issue 7): ≥ 1.2× TRL's steps/s with peak memory no higher.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LORA_TARGETS = ["q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj"]
VISION = r".*(visual|vision_tower|vision_model|mlp1|multi_modal_projector).*"


def _rss_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return -1


def make_responses(n: int, seed: int = 0) -> tuple[list[str], list[dict]]:
    rng = random.Random(seed)
    texts, truths = [], []
    for i in range(n):
        v = [round(rng.uniform(0, 10), 3) for _ in range(5)]
        vec = [round(rng.uniform(-3, 3), 3) for _ in range(3)]
        letter = "ABCD"[rng.randrange(4)]
        full = (
            f"<reasoning>\ntruth: total_distance: {v[0]} m; displacement_distance: {v[1]} m; "
            f"displacement_vector: [{vec[0]}, {vec[1]}, {vec[2]}] m; rotation_angle: {v[2] * 60} deg; "
            f"average_speed: {v[3] / 10} m/s\ncot: the camera moves forward and turns\nanswer: {letter}\n"
            f"</reasoning>\n<answer>{letter}</answer>"
        )
        kind = i % 4
        if kind == 1:
            full = full.split("\ncot:")[0] + "\n</reasoning>\nanswer: " + letter
        elif kind == 2:
            full = f"<answer>{letter}</answer>"
        elif kind == 3:
            full = "".join(
                rng.choice("abc <>/:;[]0123456789\n") for _ in range(rng.randrange(20, 400))
            )
        texts.append(full)
        truths.append(
            {
                "ground_truth_answer": "ABCD"[i % 4],
                "motion_truth": {
                    "total_distance": round(rng.uniform(0, 10), 6),
                    "displacement_distance": round(rng.uniform(0, 4), 6),
                    "displacement_vector": [round(rng.uniform(-3, 3), 6) for _ in range(3)],
                    "rotation_angle": round(rng.uniform(0, 700), 6),
                    "average_speed": round(rng.uniform(0, 1), 6),
                },
            }
        )
    return texts, truths


def bench_rewards(sizes: list[int], repeats: int = 3) -> list[dict]:
    from dyn3d.rl import score_responses

    out = []
    for n in sizes:
        texts, truths = make_responses(n)
        score_responses(texts[:8], truths[:8])  # warm-up
        batched = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            s = score_responses(texts, truths)
            batched.append(time.perf_counter() - t0)
        m = min(n, 2000)  # per-call reference on at most 2,000 responses, extrapolated
        t0 = time.perf_counter()
        for t, g in zip(texts[:m], truths[:m]):
            score_responses([t], [g])
        per_call = (time.perf_counter() - t0) * n / m
        best = min(batched)
        out.append(
            {
                "n": n,
                "batched_s": best,
                "batched_responses_per_s": n / best,
                "one_call_per_response_s": per_call,
                "speedup_vs_one_call": per_call / best,
                "mean_overall": float(s["overall"].mean()),
            }
        )
    return out


def _rows(n: int = 12):
    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(0)
    rows = []
    for i in range(n):
        imgs = [
            Image.fromarray(rng.integers(0, 255, (56, 56, 3), dtype=np.uint8)) for _ in range(2)
        ]
        text = f"Question {i}: how far did the camera move? A. 1 m B. 2 m C. 4 m D. 8 m"
        answer = json.dumps(
            {"ground_truth_answer": "ABCD"[i % 4], "motion_truth": {"total_distance": 2.0}}
        )
        rows.append({"text": text, "images": imgs, "answer": answer, "sample_id": f"s{i}"})
    return rows


def worker(kind: str, model_dir: str, steps: int, threads: int, out_dir: str) -> dict:
    import torch

    torch.set_num_threads(threads)
    rows = _rows()
    times: list[float] = []
    if kind == "dyn3d":
        from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset

        cfg = GSPOConfig(
            model_name_or_path=model_dir, output_dir=out_dir, dtype="float32", max_pixels=None,
            num_prompts_per_rollout=12, num_generations=4, max_new_tokens=16, micro_batch_size=8,
            max_steps=steps, warmup_steps=0, learning_rate=1e-5, beta=0.01, save_steps=10_000,
            progress_bar=False, lora_target_modules=LORA_TARGETS, log_with=[],
        )  # fmt: skip
        ds = RLDataset([{"prompt": "<image><image>" + r["text"], "images": r["images"], "answer": r["answer"],
                         "sample_id": r["sample_id"]} for r in rows])  # fmt: skip
        trainer = KinematicGSPO(cfg, train_dataset=ds)
        rss0 = _rss_kb("VmRSS")
        times.append(time.perf_counter())
        trainer.train(on_step=lambda step, m: times.append(time.perf_counter()))
    else:
        from datasets import Dataset
        from peft import LoraConfig
        from transformers import TrainerCallback
        from trl import GRPOConfig, GRPOTrainer

        from dyn3d.models.loading import load_vlm
        from dyn3d.rl import as_trl_reward

        model, processor = load_vlm(model_dir)
        ds = Dataset.from_list([{"prompt": [{"role": "user", "content": r["text"]}], "images": r["images"],
                                 "answer": r["answer"]} for r in rows])  # fmt: skip
        args = GRPOConfig(
            output_dir=out_dir, use_cpu=True, bf16=False, report_to="none", per_device_train_batch_size=8,
            gradient_accumulation_steps=6, steps_per_generation=6, num_generations=4,
            max_completion_length=16, max_steps=steps, learning_rate=1e-5, importance_sampling_level="sequence",
            loss_type="grpo", beta=0.01, epsilon=3e-4, epsilon_high=4e-4, temperature=1.0, top_p=0.95,
            gradient_checkpointing=False, save_strategy="no", logging_steps=1, disable_tqdm=True, seed=1,
            lr_scheduler_type="cosine", warmup_steps=0, weight_decay=0.01, max_grad_norm=1.0,
        )  # fmt: skip
        lora = LoraConfig(r=32, lora_alpha=64, target_modules=LORA_TARGETS, exclude_modules=VISION)

        class Clock(TrainerCallback):
            def on_step_end(self, *a, **k):
                times.append(time.perf_counter())

        trainer = GRPOTrainer(model=model, processing_class=processor, reward_funcs=[as_trl_reward()],
                              args=args, train_dataset=ds, peft_config=lora, callbacks=[Clock()])  # fmt: skip
        rss0 = _rss_kb("VmRSS")
        times.append(time.perf_counter())
        trainer.train()
    steps_t = [b - a for a, b in zip(times, times[1:])]
    measured = steps_t[1:] if len(steps_t) > 1 else steps_t
    peak = _rss_kb("VmHWM")
    return {
        "kind": kind,
        "steps": len(steps_t),
        "step_s": steps_t,
        "median_step_s": statistics.median(measured),
        "steps_per_s": 1.0 / statistics.median(measured),
        "peak_rss_mb": peak / 1024,
        "rss_before_train_mb": rss0 / 1024,
        "rss_growth_mb": (peak - rss0) / 1024,
    }


def bench_trainer(steps: int, threads: int) -> dict:
    from dyn3d.models.tiny import build_tiny_vlm

    tmp = Path(tempfile.mkdtemp(prefix="bench_rl_"))
    model_dir = build_tiny_vlm(tmp / "tiny", arch="qwen2_5_vl")
    res: dict[str, dict] = {}
    for kind in ("dyn3d", "trl"):
        if kind == "trl":
            try:
                import trl  # noqa: F401
            except ImportError:
                res[kind] = {"skipped": "trl not installed (pip install 'trl==1.20.*')"}
                continue
        cmd = [sys.executable, __file__, "--worker", kind, "--model", str(model_dir), "--steps", str(steps),
               "--threads", str(threads), "--out", str(tmp / f"out_{kind}")]  # fmt: skip
        env = dict(os.environ, HF_HUB_OFFLINE="1", TOKENIZERS_PARALLELISM="false")
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            res[kind] = {"error": proc.stderr[-3000:]}
            continue
        res[kind] = json.loads(proc.stdout.strip().splitlines()[-1])
    if "steps_per_s" in res.get("dyn3d", {}) and "steps_per_s" in res.get("trl", {}):
        res["speedup_steps_per_s"] = res["dyn3d"]["steps_per_s"] / res["trl"]["steps_per_s"]
        res["peak_rss_ratio"] = res["dyn3d"]["peak_rss_mb"] / res["trl"]["peak_rss_mb"]
        res["rss_growth_ratio"] = res["dyn3d"]["rss_growth_mb"] / max(
            res["trl"]["rss_growth_mb"], 1e-9
        )
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument(
        "--steps", type=int, default=6, help="trainer steps per library (first is warm-up)"
    )
    ap.add_argument("--threads", type=int, default=1, help="torch threads in the trainer workers")
    ap.add_argument("--skip-trainer", action="store_true")
    ap.add_argument("--worker", choices=["dyn3d", "trl"], help=argparse.SUPPRESS)
    ap.add_argument("--model", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        print(json.dumps(worker(args.worker, args.model, args.steps, args.threads, args.out)))
        return 0
    results = {"rewards": bench_rewards([48, 10_000])}
    for r in results["rewards"]:
        print(f"rewards n={r['n']:>6}: batched {r['batched_s'] * 1e3:8.2f} ms "
              f"({r['batched_responses_per_s']:,.0f} responses/s); one call per response "
              f"{r['one_call_per_response_s'] * 1e3:8.1f} ms ({r['speedup_vs_one_call']:.1f}x)")  # fmt: skip
    if not args.skip_trainer:
        t = bench_trainer(args.steps, args.threads)
        results["trainer"] = t
        for kind in ("dyn3d", "trl"):
            r = t.get(kind, {})
            if "steps_per_s" in r:
                print(f"{kind:>6}: {r['steps_per_s']:.3f} steps/s (median {r['median_step_s']:.2f} s/step), "
                      f"peak RSS {r['peak_rss_mb']:.0f} MB, growth during training {r['rss_growth_mb']:.0f} MB")  # fmt: skip
            else:
                print(f"{kind:>6}: {r}")
        if "speedup_steps_per_s" in t:
            print(f"dyn3d / TRL: {t['speedup_steps_per_s']:.2f}x steps/s, peak RSS ratio {t['peak_rss_ratio']:.2f}, "
                  f"RSS growth ratio {t['rss_growth_ratio']:.2f}")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
