"""Which models an experiment evaluates and where their results go.

``[LABEL=]SPEC[,KEY=VALUE...]`` strings become built models (:func:`resolve_models`, on top of
:func:`dyn3d.eval.load_model`), and :func:`evaluate_models` evaluates each into its own
``<out>/<slug of the label>/`` folder, resuming finished questions.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from dyn3d.experiments.embedded import tiny_model_options
from dyn3d.spec import DEFAULT_FRAME_SET

__all__ = ["parse_model_arg", "resolve_models", "evaluate_models"]


def parse_model_arg(text: str) -> tuple[str, str]:
    """``"LABEL=SPEC"`` or ``"SPEC"`` → ``(label, spec)``; the label defaults to the spec.

    Example:
        >>> parse_model_arg("qwen=hf:/ckpt/Qwen3-VL-8B-Instruct")
        ('qwen', 'hf:/ckpt/Qwen3-VL-8B-Instruct')
        >>> parse_model_arg("openai:http://h:8000/v1@m")
        ('openai:http://h:8000/v1@m', 'openai:http://h:8000/v1@m')
    """
    label, sep, spec = text.partition("=")
    if sep and label and ":" not in label and "/" not in label:
        return label.strip(), spec.strip()
    return text.strip(), text.strip()


def resolve_models(
    specs: Iterable[str],
    *,
    bench: str | Path | None = None,
    tiny_dir: str | Path | None = None,
    options: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Map ``[LABEL=]SPEC[,KEY=VALUE...]`` strings to built models.

    Shorthands: ``tiny`` (the tiny VLM in ``tiny_dir``; ``tiny:ADAPTER`` with a PEFT adapter),
    ``prior`` / ``type-prior`` / ``text-prior`` / ``visual-change`` without a file
    (``<bench>/questions_train.jsonl``). ``KEY=VALUE`` pairs after the spec
    are that model's options (``hf:/ckpt/merged,adapter=/runs/gspo/adapter,dtype=bfloat16``);
    ``options`` go to every ``hf``/``internvl`` model.
    """
    from dyn3d.eval import load_model
    from dyn3d.eval.registry import coerce_value

    out: dict[str, Any] = {}
    for text in specs:
        label, spec = parse_model_arg(text)
        spec, *pairs = spec.split(",")
        per_model: dict[str, Any] = {}
        for pair in pairs:
            key, sep, value = pair.partition("=")
            if not sep or not key.strip():
                raise ValueError(f"model {text!r}: option {pair!r} is not KEY=VALUE")
            per_model[key.strip()] = coerce_value(value)
        if spec == "tiny" or spec.startswith("tiny:"):
            if tiny_dir is None:
                raise ValueError("model 'tiny' needs the tiny VLM directory (tiny_dir)")
            extra = {}
            if spec.startswith("tiny:"):
                extra["adapter"] = spec.split(":", 1)[1]
            out[label] = load_model(f"hf:{tiny_dir}", **{**tiny_model_options(), **extra, **per_model})
        elif spec in ("prior", "type-prior", "text-prior", "visual-change"):
            if bench is None:
                raise ValueError(f"model {spec!r} without a file needs the benchmark (questions_train.jsonl)")
            train = Path(bench) / "questions_train.jsonl"
            if not train.is_file():
                raise ValueError(f"{train}: not found; give {spec}:TRAIN.jsonl")
            extra = {"data_root": bench} if spec == "visual-change" else {}
            out[label] = load_model(f"{spec}:{train}", **{**extra, **per_model})
        else:
            kind = spec.partition(":")[0].lower()
            base = dict(options or {}) if kind in ("hf", "internvl") else {}
            out[label] = load_model(spec, **{**base, **per_model})
    return out


def _slug(label: str) -> str:
    """The folder name of a model's results: the label with runs of other characters as ``_``.

    Example:
        >>> _slug("tiny + Kinematic-GSPO"), _slug(".."), _slug("../../x")
        ('tiny_+_Kinematic-GSPO', 'model', 'x')
    """
    # no leading '.' or '-': a label of ".." must not name the parent folder
    slug = re.sub(r"[^A-Za-z0-9._+-]+", "_", label)
    return re.sub(r"^[._-]+", "", slug).rstrip("_") or "model"


def evaluate_models(
    bench: str | Path,
    models: Mapping[str, Any],
    out: str | Path,
    *,
    frames: str = DEFAULT_FRAME_SET,
    option_shuffle: int = 0,
    questions_file: str = "questions.jsonl",
    progress: bool = True,
    batch_size: int = 8,
) -> dict[str, dict[str, Any]]:
    """Evaluate each model (``{label: model or SPEC}``) into ``out/<label>/``; resumes finished ids.

    Returns:
        ``{label: summary}`` (:func:`dyn3d.eval.report.summarize` layout).
    """
    from dyn3d.eval import evaluate

    res = {}
    for label, model in models.items():
        res[label] = evaluate(
            bench, model, Path(out) / _slug(label), frame_set=frames, option_shuffle=option_shuffle,
            questions_file=questions_file, progress=progress, model_name=label, batch_size=batch_size,
        )
    return res


def _results_dir(work: Path, kind: str) -> Path:
    """``work/results`` for the default protocol (SE(3)-FPS frames; the demo's folder, so examples
    reuse its evaluations), ``work/results_<kind>`` for the others."""
    return Path(work) / ("results" if kind == DEFAULT_FRAME_SET else f"results_{kind}")


def _results_rows(out: str | Path, label: str) -> list[dict[str, Any]]:
    """The result rows of model ``label`` under ``out`` (empty before its first evaluation)."""
    from dyn3d.eval.results import read_results

    p = Path(out) / _slug(label) / "results.jsonl"
    return read_results(p) if p.is_file() else []
