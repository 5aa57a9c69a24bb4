"""The core install stays light: the lower layers import without the VLM stack (issue 15, extras).

Each check runs in a fresh interpreter whose ``sys.meta_path`` starts with a finder that refuses the
blocked top-level packages, as if they were not installed. Also checks that ``setup.cfg`` keeps
the VLM stack out of the core requirements and inside ``[vlm]`` and ``[dev]``.
"""

from __future__ import annotations

import configparser
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VLM_STACK = ("transformers", "peft", "accelerate")

_CHILD = textwrap.dedent(
    """
    import importlib, json, sys, traceback

    BLOCKED = set(sys.argv[1].split(","))
    MODULES = sys.argv[2].split(",")


    class Blocker:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {name!r} (blocked by the test)", name=name)
            return None


    sys.meta_path.insert(0, Blocker())
    failures = {}
    for mod in MODULES:
        try:
            importlib.import_module(mod)
        except BaseException:
            failures[mod] = traceback.format_exc(limit=-4)
    # the blocker works: the blocked packages really are unavailable
    for name in BLOCKED:
        try:
            importlib.import_module(name)
            failures[name] = "imported although blocked"
        except ImportError:
            pass
    print(json.dumps({"failures": failures,
                      "loaded": sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)}))
    """
)


def _import_blocked(modules: list[str], blocked: tuple[str, ...]) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, ",".join(blocked), ",".join(modules)],
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_lower_layers_import_without_the_vlm_stack():
    modules = ["dyn3d.spec", "dyn3d.io", "dyn3d.geometry", "dyn3d.render", "dyn3d.rl.rewards"]
    res = _import_blocked(modules, VLM_STACK)
    assert not res["failures"], "\n".join(f"--- {m}\n{tb}" for m, tb in res["failures"].items())
    assert res["loaded"] == []


def test_spec_imports_without_torch_or_numpy():
    res = _import_blocked(["dyn3d.spec"], ("torch", "numpy", *VLM_STACK))
    assert not res["failures"], "\n".join(f"--- {m}\n{tb}" for m, tb in res["failures"].items())


def test_io_package_imports_without_torch():
    # dyn3d.io's contract (its docstring): no torch at import; format modules import what they use
    res = _import_blocked(["dyn3d.io"], ("torch", *VLM_STACK))
    assert not res["failures"], "\n".join(f"--- {m}\n{tb}" for m, tb in res["failures"].items())


def _requirement_names(lines: str) -> set[str]:
    names = set()
    for line in lines.split("\n"):
        line = line.split("#")[0].strip()
        if line:
            name = line.split(";")[0]
            for sep in "<>=!~[ ":
                name = name.split(sep)[0]
            names.add(name.lower().replace("_", "-"))
    return names


@pytest.fixture(scope="module")
def setup_cfg() -> configparser.ConfigParser:
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    return cfg


def test_core_requirements_leave_out_the_vlm_stack(setup_cfg):
    core = _requirement_names(setup_cfg["options"]["install_requires"])
    assert {"torch", "kornia", "pytorch-kinematics", "numpy", "opencv-python-headless",
            "trimesh"} <= core
    assert not core & {*VLM_STACK, "safetensors", "tokenizers", "trl"}


def test_dev_extra_holds_the_vlm_extra(setup_cfg):
    # the README installs ".[dev]" only: it must bring the whole VLM stack
    extras = setup_cfg["options.extras_require"]
    vlm, dev = _requirement_names(extras["vlm"]), _requirement_names(extras["dev"])
    assert set(VLM_STACK) <= vlm
    assert vlm <= dev, f"[dev] lacks {sorted(vlm - dev)} of [vlm]"
    assert "pytest" in dev
    assert "trl" in _requirement_names(extras["test"])
    # the export hints name [trl]: TRL's trainer and the datasets library that loads the exports
    assert {"trl", "datasets"} <= _requirement_names(extras["trl"]) <= _requirement_names(extras["test"])
