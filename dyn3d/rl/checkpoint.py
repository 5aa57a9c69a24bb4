"""Checkpoint helpers shared by the RL and SFT trainers: RNG states and checkpoint discovery.

A checkpoint directory ``checkpoint-<step>/`` holds ``adapter/`` (PEFT, safetensors),
``optimizer.pt``, ``scheduler.pt``, ``rng_state_<rank>.pt`` and ``trainer_state.json``. Everything
``.pt`` holds only tensors and plain Python values, so it is read with
``torch.load(weights_only=True)``: no arbitrary pickle is ever executed.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "CHECKPOINT_PREFIX",
    "TRAINER_STATE",
    "find_latest_checkpoint",
    "rng_state",
    "set_rng_state",
]

CHECKPOINT_PREFIX = "checkpoint-"
TRAINER_STATE = "trainer_state.json"


def find_latest_checkpoint(output_dir: str | Path) -> Path | None:
    """The checkpoint directory with the highest step under ``output_dir`` (or None)."""
    best: tuple[int, Path] | None = None
    root = Path(output_dir)
    if not root.is_dir():
        return None
    for p in root.iterdir():
        if p.is_dir() and p.name.startswith(CHECKPOINT_PREFIX) and (p / TRAINER_STATE).is_file():
            try:
                step = int(p.name[len(CHECKPOINT_PREFIX) :])
            except ValueError:
                continue
            if best is None or step > best[0]:
                best = (step, p)
    return None if best is None else best[1]


def rng_state() -> dict[str, Any]:
    """Python, NumPy, torch (and CUDA) RNG states as tensors and plain values."""
    import numpy as np

    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": [
            np_state[0],
            torch.from_numpy(np_state[1].copy()),
            int(np_state[2]),
            int(np_state[3]),
            float(np_state[4]),
        ],
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what :func:`rng_state` captured."""
    import numpy as np

    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
