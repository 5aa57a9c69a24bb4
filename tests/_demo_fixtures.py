"""One quick demo run shared by tests/test_demo.py and tests/test_examples.py.

The demo's output folder is also a valid experiments workspace (``rooms/``, ``bench/``,
``models/``), so the example scripts reuse its built benchmark and tiny VLM. The folder lives at a
fixed place under the session's base temp dir: a second fixture instance (pytest builds one per
module that imports it) finds the finished run and only resumes it, which is fast.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def quick_demo_dir(base: Path) -> Path:
    from dyn3d.demo import run_demo

    # DYN3D_QUICK_DEMO_DIR: reuse (and resume) a quick demo folder across sessions when iterating
    # locally; the tests only read it or resume it, which is itself checked to change nothing.
    out = Path(os.environ.get("DYN3D_QUICK_DEMO_DIR") or base / "quick_demo")
    run_demo(out, quick=True, progress=False, echo=lambda _msg: None)
    return out


@pytest.fixture(scope="session")
def quick_demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Output folder of ``run_demo(..., quick=True)`` (built once per session)."""
    return quick_demo_dir(tmp_path_factory.getbasetemp())
