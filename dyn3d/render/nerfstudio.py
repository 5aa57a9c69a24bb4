"""nerfstudio splatfacto run files: ``dataparser_transforms.json`` and ``config.yml`` (spec §12.2-§12.3).

``config.yml`` is a YAML dump of Python dataclasses full of ``!!python/...`` tags. It is read with a
**safe** loader subclass that turns every unknown tag into a plain mapping, sequence or scalar, so
no object is ever constructed from the file.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dyn3d.io.poses import number_array

__all__ = [
    "SPLATFACTO_EVAL_GREY",
    "SplatfactoSettings",
    "dataparser_matrix",
    "load_config_yaml",
    "read_dataparser_transforms",
    "read_splatfacto_settings",
    "write_dataparser_transforms",
    "write_splatfacto_config",
]

# splatfacto's eval background when background_color is "random" (random only while training).
SPLATFACTO_EVAL_GREY = (0.1490, 0.1647, 0.2157)
_NAMED_BACKGROUNDS = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0), "random": SPLATFACTO_EVAL_GREY}


class _TagTolerantSafeLoader(yaml.SafeLoader):
    """SafeLoader that maps unknown tags (``!!python/object:...`` etc.) to plain data."""


def _plain(loader: yaml.SafeLoader, suffix: str, node: yaml.Node) -> Any:
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node, deep=True)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node, deep=True)
    return loader.construct_scalar(node)


_TagTolerantSafeLoader.add_multi_constructor("tag:yaml.org,2002:python/", _plain)
_TagTolerantSafeLoader.add_multi_constructor("!", _plain)


def load_config_yaml(path: str | os.PathLike) -> dict:
    """Parse a nerfstudio ``config.yml`` safely into nested dicts/lists.

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "config.yml")
        >>> _ = open(p, "w").write("!!python/object:x.Cfg\\npipeline: !!python/object:y.P\\n  model: {sh_degree: 2}\\n")
        >>> load_config_yaml(p)["pipeline"]["model"]["sh_degree"]
        2
    """
    path = Path(path)
    try:
        with open(path) as fh:
            cfg = yaml.load(fh, Loader=_TagTolerantSafeLoader)  # noqa: S506 - safe loader subclass
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML: {err}") from err
    if not isinstance(cfg, dict):
        raise ValueError(f"{path}: expected a mapping at the top level, got {type(cfg).__name__}")
    return cfg


@dataclass(frozen=True)
class SplatfactoSettings:
    """The splatfacto model settings dyn3d needs (``pipeline.model.*``)."""

    rasterize_mode: str = "classic"
    sh_degree: int = 3
    background_color: str | tuple[float, float, float] = "random"

    @property
    def background_rgb(self) -> tuple[float, float, float]:
        """Eval background: white/black, splatfacto's grey for "random", or an explicit triple."""
        if isinstance(self.background_color, str):
            return _NAMED_BACKGROUNDS[self.background_color]
        return self.background_color


def read_splatfacto_settings(path: str | os.PathLike) -> SplatfactoSettings:
    """Read ``pipeline.model.{rasterize_mode, sh_degree, background_color}`` from config.yml."""
    path = Path(path)
    cfg = load_config_yaml(path)
    pipeline = cfg.get("pipeline") if isinstance(cfg, dict) else None
    model = (pipeline.get("model") if isinstance(pipeline, dict) else None) or {}
    if not isinstance(model, dict):
        raise ValueError(f"{path}: 'pipeline.model' is not a mapping")
    mode = model.get("rasterize_mode", "classic")
    if mode not in ("classic", "antialiased"):
        raise ValueError(f"{path}: 'pipeline.model.rasterize_mode' = {mode!r} (classic|antialiased)")
    deg = model.get("sh_degree", 3)
    if isinstance(deg, bool) or not isinstance(deg, int) or not 0 <= deg <= 3:
        raise ValueError(f"{path}: 'pipeline.model.sh_degree' = {deg!r} (expected 0..3)")
    bg = model.get("background_color", "random")
    if isinstance(bg, list | tuple) and len(bg) == 3 and all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in bg
    ):
        bg = tuple(float(x) for x in bg)
    elif not isinstance(bg, str) or bg not in _NAMED_BACKGROUNDS:
        raise ValueError(f"{path}: 'pipeline.model.background_color' = {bg!r} "
                         "(random|black|white or three floats)")
    return SplatfactoSettings(mode, deg, bg)


def write_splatfacto_config(path: str | os.PathLike, settings: SplatfactoSettings) -> Path:
    """Write a minimal config.yml in nerfstudio's tagged layout that the readers above accept."""
    path = Path(path)
    bg = settings.background_color
    bg_yaml = bg if isinstance(bg, str) else "[" + ", ".join(repr(float(x)) for x in bg) + "]"
    text = (
        "# minimal splatfacto config written by dyn3d (only the keys dyn3d reads)\n"
        "!!python/object:nerfstudio.engine.trainer.TrainerConfig\n"
        "method_name: splatfacto\n"
        "pipeline: !!python/object:nerfstudio.pipelines.base_pipeline.VanillaPipelineConfig\n"
        "  model: !!python/object:nerfstudio.models.splatfacto.SplatfactoModelConfig\n"
        f"    background_color: {bg_yaml}\n"
        f"    rasterize_mode: {settings.rasterize_mode}\n"
        f"    sh_degree: {int(settings.sh_degree)}\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def dataparser_matrix(transform: np.ndarray, scale: float) -> np.ndarray:
    """4×4 world→normalised matrix: p_ns = scale·(T·[p; 1]), i.e. diag(s, s, s, 1)·[T; 0 0 0 1].

    Example:
        >>> import numpy as np
        >>> dataparser_matrix(np.eye(4)[:3], 0.5) @ np.array([2.0, 0, 0, 1])
        array([1., 0., 0., 1.])
    """
    m = np.eye(4)
    m[:3, :] = np.asarray(transform, np.float64)
    m[:3, :] *= float(scale)
    return m


def read_dataparser_transforms(path: str | os.PathLike) -> np.ndarray:
    """Read ``{"transform": 3×4, "scale": s}`` and return the 4×4 world→normalised matrix."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON: {err}") from err
    if not isinstance(obj, dict) or "transform" not in obj or "scale" not in obj:
        raise ValueError(f"{path}: expected keys 'transform' and 'scale'")
    t = number_array(obj["transform"], f"{path}: 'transform'")  # strings are not numbers
    if t.shape != (3, 4) or not np.isfinite(t).all():
        raise ValueError(f"{path}: 'transform' must be a finite 3×4 list, got shape {t.shape}")
    s = obj["scale"]
    if isinstance(s, bool) or not isinstance(s, int | float) or not math.isfinite(s) or s <= 0:
        raise ValueError(f"{path}: 'scale' must be a positive number, got {s!r}")
    return dataparser_matrix(t, float(s))


def write_dataparser_transforms(path: str | os.PathLike, world_to_normalized: np.ndarray) -> Path:
    """Write the inverse of :func:`read_dataparser_transforms` (scale = cube root of det)."""
    path = Path(path)
    m = np.asarray(world_to_normalized, np.float64)
    s = float(np.cbrt(np.linalg.det(m[:3, :3])))
    t = m[:3, :] / s
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"transform": t.tolist(), "scale": s}, indent=4) + "\n")
    return path
