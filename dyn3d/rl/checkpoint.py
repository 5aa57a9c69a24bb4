"""Checkpoint files of the trainer engine: layout, atomic commit, rotation, discovery, RNG states.

A checkpoint directory ``checkpoint-<step>/`` holds ``adapter/`` (PEFT, safetensors),
``optimizer.pt`` (``optimizer_<rank>.pt`` per process when the optimiser state is sharded),
``scheduler.pt``, ``rng_state_<rank>.pt`` and ``trainer_state.json``. Everything ``.pt`` holds only
tensors and plain Python values, so it is read with ``torch.load(weights_only=True)``: no arbitrary
pickle is ever executed.

A checkpoint is written into a hidden staging folder ``.checkpoint-<step>.partial/`` and renamed to
``checkpoint-<step>/`` once every file is there (:func:`commit_checkpoint`), so a crash mid-save never
leaves a ``checkpoint-*`` folder that resume would pick up half-written.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from dyn3d.io.atomic import atomic_write_text

__all__ = [
    "CHECKPOINT_PREFIX",
    "TRAINER_STATE",
    "checkpoint_dir",
    "staging_dir",
    "commit_checkpoint",
    "rotate_checkpoints",
    "write_trainer_state",
    "read_trainer_state",
    "find_latest_checkpoint",
    "rng_state",
    "set_rng_state",
]

CHECKPOINT_PREFIX = "checkpoint-"
TRAINER_STATE = "trainer_state.json"


def checkpoint_dir(output_dir: str | Path, step: int) -> Path:
    """``output_dir/checkpoint-<step>``."""
    return Path(output_dir) / f"{CHECKPOINT_PREFIX}{step}"


def staging_dir(output_dir: str | Path, step: int) -> Path:
    """The hidden folder a checkpoint is written into before :func:`commit_checkpoint`."""
    return Path(output_dir) / f".{CHECKPOINT_PREFIX}{step}.partial"


def commit_checkpoint(staging: Path, final: Path) -> Path:
    """Rename the complete ``staging`` folder to ``final``; an older ``final`` is replaced.

    Example:
        >>> import tempfile, pathlib
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> s = staging_dir(root, 3); s.mkdir(); _ = (s / TRAINER_STATE).write_text("{}")
        >>> commit_checkpoint(s, checkpoint_dir(root, 3)).name, s.exists()
        ('checkpoint-3', False)
    """
    old = final.with_name(f".{final.name}.old")
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
    os.replace(staging, final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def _step_of(p: Path) -> int:
    tail = p.name[len(CHECKPOINT_PREFIX) :]
    return int(tail) if tail.isdigit() else -1


def rotate_checkpoints(output_dir: str | Path, limit: int | None, keep: Path) -> list[Path]:
    """Delete the oldest ``checkpoint-*`` folders so that ``limit`` remain, ``keep`` among them.

    Returns the deleted folders (none when ``limit`` is None).
    """
    if not limit:
        return []
    others = sorted(
        (p for p in Path(output_dir).glob(f"{CHECKPOINT_PREFIX}*") if p.is_dir() and p != keep),
        key=_step_of,
    )
    doomed = others[: max(0, len(others) - limit + 1)]
    for old in doomed:
        shutil.rmtree(old, ignore_errors=True)
    return doomed


def write_trainer_state(ckpt: Path, state: Mapping[str, Any]) -> Path:
    """Write ``trainer_state.json`` (indent 2, values JSON cannot hold as strings) atomically."""
    text = json.dumps(dict(state), indent=2, default=str) + "\n"
    return atomic_write_text(Path(ckpt) / TRAINER_STATE, text)


def read_trainer_state(ckpt: str | Path) -> dict[str, Any]:
    """The ``trainer_state.json`` of checkpoint ``ckpt``."""
    return json.loads((Path(ckpt) / TRAINER_STATE).read_text())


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
