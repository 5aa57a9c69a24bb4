"""Shared helpers of the RL tests: in-memory RL rows with random frames and toy rewards."""

from __future__ import annotations

import json

import numpy as np
import torch
from PIL import Image

MOTION = {
    "total_distance": 2.0,
    "displacement_distance": 1.0,
    "displacement_vector": [0.0, 0.0, 1.0],
    "rotation_angle": 30.0,
    "average_speed": 0.2,
}


def make_rows(n: int = 8, images_per_prompt: int = 2, size: int = 56, seed: int = 0) -> list[dict]:
    """RL rows (benchmark.md §9.3) with in-memory PIL frames."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        k = images_per_prompt if images_per_prompt > 0 else 1 + i % 2
        imgs = [
            Image.fromarray(rng.integers(0, 255, (size, size, 3), dtype=np.uint8)) for _ in range(k)
        ]
        answer = json.dumps({"ground_truth_answer": "ABCD"[i % 4], "motion_truth": MOTION})
        rows.append(
            {
                "prompt": "<image>" * k
                + f"Question {i}: how far did the camera move? The video lasts 4 seconds.",
                "images": imgs,
                "answer": answer,
                "sample_id": f"s{i}",
            }
        )
    return rows


def digit_reward(texts, batch):
    """Toy reward with variance on a random model: the fraction of digit characters."""
    return torch.tensor(
        [sum(c.isdigit() for c in t) / max(len(t), 1) for t in texts], dtype=torch.float64
    )
