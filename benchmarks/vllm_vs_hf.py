"""GSPO steps/s and eval questions/s of vLLM against ``hf`` on the same prompts (docs/benchmarks.md).

Runs in an environment with vllm (docs/benchmarks.md, "vLLM"); writes ``OUT/vllm_vs_hf.json``:

    VLLM_CPU_KVCACHE_SPACE=1 OMP_NUM_THREADS=1 python benchmarks/vllm_vs_hf.py --out /tmp/vbench

The model is the tiny Qwen2-VL with two attention heads (head_dim 32: vLLM's CPU attention has no
kernel for the recipe's head_dim 16). Timings exclude model loading and engine start-up; the first
vLLM rollout includes the first full weight copy.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image


def _rows(out: Path, n: int, frames: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    motion = {"total_distance": 2.0, "displacement_distance": 1.0,
              "displacement_vector": [0.0, 0.0, 1.0], "rotation_angle": 30.0, "average_speed": 0.2}
    rows = []
    for i in range(n):
        paths = []
        for j in range(frames):
            p = out / "frames" / f"q{i}_{j}.png"
            p.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(rng.integers(0, 255, (56, 56, 3), dtype=np.uint8)).save(p)
            paths.append(str(p))
        rows.append({
            "prompt": "<image>" * frames + f"Question {i}: how far did the camera move? "
                      "A. 1 m B. 2 m C. 3 m D. 4 m",
            "images": paths,
            "answer": json.dumps({"ground_truth_answer": "ABCD"[i % 4], "motion_truth": motion}),
            "sample_id": f"s{i}",
        })
    return rows


def _gspo(path: Path, rows: list[dict], out: Path, steps: int, sampler=None) -> dict:
    from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset

    cfg = GSPOConfig(model_name_or_path=str(path), output_dir=str(out), dtype="float32",
                     max_steps=steps, max_new_tokens=32, num_prompts_per_rollout=4,
                     num_generations=4, warmup_steps=0, micro_batch_size=8, save_steps=10_000,
                     progress_bar=False, max_pixels=None, seed=0)
    trainer = KinematicGSPO(cfg, train_dataset=RLDataset(rows), sampler=sampler)
    if sampler is not None:
        sampler._engine(trainer.processor)  # start-up is not a step
    texts: list[list[str]] = []

    class Record:
        def on_rollout(self, trainer, rollout):
            texts.append(list(rollout.texts))

    trainer.callbacks.append(Record())
    t0 = time.perf_counter()
    trainer.train()
    wall = time.perf_counter() - t0
    gen = sum(h.get("time/generate_s", 0.0) for h in trainer.history)
    return {"steps": steps, "wall_s": wall, "steps_per_s": steps / wall, "generate_s": gen,
            "reward": [h.get("reward") for h in trainer.history], "first_texts": texts[0][:4]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--questions", type=int, default=16)
    ap.add_argument("--frames", type=int, default=2)
    args = ap.parse_args()
    os.environ.setdefault("VLLM_ENABLE_V1_MULTIPROCESSING", "0")
    torch.set_num_threads(1)
    import vllm

    from dyn3d.eval.registry import load_model
    from dyn3d.models.tiny import build_tiny_vlm
    from dyn3d.models.vllm import TINY_TEXT_CONFIG
    from dyn3d.rl.vllm_sampler import VLLMSampler

    args.out.mkdir(parents=True, exist_ok=True)
    path = build_tiny_vlm(args.out / "tiny_qwen2_vl", arch="qwen2_vl", text_config=TINY_TEXT_CONFIG)
    rows = _rows(args.out, args.questions, args.frames, seed=0)
    res: dict = {"vllm": vllm.__version__, "torch": torch.__version__, "model": "tiny qwen2_vl, head_dim 32",
                 "questions": args.questions, "frames_per_question": args.frames}

    # evaluation: the same prompts, greedy, 32 new tokens, all questions in one generate call
    batch = [(r["images"], r["prompt"].replace("<image>", "")) for r in rows]
    hf = load_model(f"hf:{path}", dtype="float32", device="cpu", max_new_tokens=32)
    hf.generate(batch[:1])  # warm-up
    t0 = time.perf_counter()
    want = hf.generate(batch)
    t_hf = time.perf_counter() - t0
    vl = load_model(f"vllm:{path}", dtype="float32", max_new_tokens=32, max_model_len=1024,
                    engine_args={"enforce_eager": True})
    vl.generate(batch[:1])
    t0 = time.perf_counter()
    got = vl.generate(batch)
    t_vl = time.perf_counter() - t0
    res["eval"] = {
        "hf_questions_per_s": len(batch) / t_hf, "vllm_questions_per_s": len(batch) / t_vl,
        "greedy_identical": sum(a == b for a, b in zip(want, got)), "of": len(batch),
        "examples": [{"hf": a, "vllm": b} for a, b in list(zip(want, got))[:3]],
        # where they differ: characters the two share before they part
        "differing": [{"question": i, "common_prefix_chars": len(os.path.commonprefix([a, b])),
                       "hf": a, "vllm": b} for i, (a, b) in enumerate(zip(want, got)) if a != b],
    }
    del vl
    print(json.dumps(res["eval"], indent=1), flush=True)

    res["gspo_hf"] = _gspo(path, rows, args.out / "run_hf", args.steps)
    print(json.dumps(res["gspo_hf"], indent=1), flush=True)
    sampler = VLLMSampler(path, dtype="float32", max_model_len=1024, enforce_eager=True)
    res["gspo_vllm"] = _gspo(path, rows, args.out / "run_vllm", args.steps, sampler=sampler)
    print(json.dumps(res["gspo_vllm"], indent=1), flush=True)
    tmp = args.out / "vllm_vs_hf.json.tmp"
    tmp.write_text(json.dumps(res, indent=2) + "\n")
    tmp.replace(args.out / "vllm_vs_hf.json")


if __name__ == "__main__":
    main()
