"""The settings an evaluation folder was made with, so that a resume never mixes two of them.

Resuming ``bench eval`` with another ``--max-new-tokens``, temperature, frames mode, frame set or
model spec used to append rows of the new settings to the old ones silently. Now the first run
stores its settings in ``OUT/eval_settings.json`` (:func:`check_settings`); a later run on the same
folder compares its own and refuses, naming every setting that differs. ``--force-new`` starts over
in a fresh sibling folder instead (:func:`fresh_folder`), never deleting the old one.

The settings are the model spec, every field of :class:`~dyn3d.eval.config.EvalConfig` that changes
what a row means (taken generically, so a field added later is covered without a change here), and
the decoding settings the model object exposes. Fields that only change how the work is done
(batch size, progress bar, plots, sharding, data locations, the failure limit) are left out: a
resume may change them.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dyn3d.eval.registry import canonical_spec
from dyn3d.io.atomic import atomic_write_json

__all__ = ["SETTINGS_NAME", "run_settings", "check_settings", "fresh_folder"]

SETTINGS_NAME = "eval_settings.json"

#: EvalConfig fields a resume may change: they do not change what a result row means.
NOT_SETTINGS = frozenset(
    {
        "batch_size",
        "progress",
        "merge",
        "plots",
        "rank",
        "world_size",
        "frames_root",
        "metadata_root",
        "max_consecutive_failures",
    }
)

#: Decoding settings read from the model object when it has them.
MODEL_SETTINGS = (
    "max_new_tokens",
    "max_pixels",
    "dtype",
    "temperature",
    "top_p",
    "top_k",
    "do_sample",
    "num_beams",
)


def _plain(value: Any) -> Any:
    """``value`` as JSON would hold it (tuples → lists, paths and dtypes → strings)."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    return str(value)


def run_settings(config: Any, model_name: str, model: Any = None) -> dict[str, Any]:
    """The settings of one run: model spec, the config's meaningful fields, the model's decoding.

    Example:
        >>> from dyn3d.eval.config import EvalConfig
        >>> s = run_settings(EvalConfig(batch_size=2), "random:3")
        >>> s["model"], s["frame_set"], "batch_size" in s
        ('random:3', 'se3fps', False)
    """
    # the spec is stored: an openai: URL's credentials never are (evaluate passes it scrubbed already)
    out: dict[str, Any] = {"model": canonical_spec(model_name)}
    for f in dataclasses.fields(config):
        if f.name not in NOT_SETTINGS:
            out[f.name] = _plain(getattr(config, f.name))
    for key in MODEL_SETTINGS:
        val = getattr(model, key, None) if model is not None else None
        if val is not None and not callable(val):
            out[key] = _plain(val)
    return out


def check_settings(out: str | Path, settings: Mapping[str, Any]) -> Path:
    """Store ``settings`` in ``out`` on the first run; on a resume, refuse different ones.

    A setting missing on one side (stored by an older dyn3d, or new in this one) is only compared
    when both sides have it.

    Raises:
        ValueError: naming the folder and every setting that differs (the stored value and this run's).

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> _ = check_settings(d, {"model": "random", "max_new_tokens": 256})
        >>> check_settings(d, {"model": "random", "max_new_tokens": 16})
        Traceback (most recent call last):
        ...
        ValueError: ...: results made with other settings: max_new_tokens=256 (this run: 16); ...
    """
    path = Path(out) / SETTINGS_NAME
    settings = _plain(dict(settings))
    if path.is_file():
        try:
            stored = json.loads(path.read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError) as err:
            raise ValueError(
                f"{path}: not valid JSON ({err}); delete it or use --force-new"
            ) from err
        if not isinstance(stored, dict):
            raise ValueError(
                f"{path}: expected a JSON object of settings; delete it or use --force-new"
            )
        if "frames" in stored and "frame_set" not in stored:  # written when EvalConfig.frame_set was "frames"
            stored["frame_set"] = stored.pop("frames")
        differ = [
            f"{k}={stored[k]!r} (this run: {settings[k]!r})"
            for k in settings
            if k in stored and stored[k] != settings[k]
        ]
        if differ:
            raise ValueError(
                f"{Path(out)}: results made with other settings: {', '.join(differ)}; resume with "
                "the same settings, or pass --force-new to start over in a fresh folder"
            )
        if all(k in stored for k in settings):
            return path
        settings = {**stored, **settings}  # record what the older file did not hold
    return atomic_write_json(path, settings, indent=1)


def fresh_folder(out: str | Path) -> Path:
    """``out`` itself when it does not exist yet, else the first free ``out-2``, ``out-3``, ….

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp()) / "res"
        >>> fresh_folder(d) == d, (d.mkdir() or fresh_folder(d)).name
        (True, 'res-2')
    """
    out = Path(out)
    if not out.exists():
        return out
    n = 2
    while (cand := out.with_name(f"{out.name}-{n}")).exists():
        n += 1
    return cand
