"""Shared pytest fixtures for dyn3d.

Tiny offline VLMs (``rl.md`` §9) are built once per test session in a temporary directory; nothing is
downloaded (``HF_HUB_OFFLINE=1``). Other areas add their own fixtures in their test files or in
``tests/_<area>_fixtures.py``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(scope="session")
def tiny_vlm_factory(tmp_path_factory: pytest.TempPathFactory):
    """``factory(arch="qwen2_5_vl", seed=0) -> Path``: builds (once per arch/seed) a tiny VLM dir."""
    from dyn3d.models.tiny import build_tiny_vlm

    built: dict[tuple[str, int], Path] = {}

    def factory(arch: str = "qwen2_5_vl", seed: int = 0) -> Path:
        key = (arch, seed)
        if key not in built:
            built[key] = build_tiny_vlm(tmp_path_factory.mktemp(f"tiny_{arch}_{seed}"), arch, seed)
        return built[key]

    return factory


@pytest.fixture(scope="session")
def tiny_vlm_dir(tiny_vlm_factory) -> Path:
    """Directory of a random-init tiny Qwen2.5-VL (model, tokenizer, PIL image processor)."""
    return tiny_vlm_factory("qwen2_5_vl")


@pytest.fixture(scope="session", params=["qwen2_5_vl", "qwen2_vl", "qwen3_vl"])
def tiny_vlm_any_dir(request, tiny_vlm_factory) -> Path:
    """Parametrised over the three tiny Qwen-VL families."""
    return tiny_vlm_factory(request.param)


@pytest.fixture
def one_thread():
    """Torch on one intra-op thread for the test: tiny matmuls on a shared 2-core machine run several
    times slower oversubscribed. A module takes it with ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
