"""Model SPEC strings: one text names any built-in model or baseline.

| SPEC | model |
|---|---|
| ``hf:NAME_OR_PATH`` | transformers image-text-to-text checkpoint (:class:`~dyn3d.models.policy.HFPolicy`) |
| ``tiny`` / ``tiny:ADAPTER`` | the offline tiny Qwen2.5-VL (:mod:`dyn3d.models.tiny`, built once into dyn3d's cache; options ``arch``, ``seed``), evaluated with its small pixel and token budget; ``tiny:ADAPTER`` with a PEFT adapter trained on it |
| ``internvl:NAME_OR_PATH`` | InternVL 3.5 through remote code (:class:`~dyn3d.models.internvl.InternVLChat`) |
| ``openai:BASE_URL@MODEL`` | OpenAI-compatible chat endpoint, e.g. vLLM (:class:`~dyn3d.models.openai_compat.OpenAIChat`) |
| ``vllm:PATH`` | checkpoint folder served by an in-process vLLM engine (:class:`~dyn3d.models.vllm.VLLMChat`; needs vllm) |
| ``random`` / ``random:SEED`` | uniform random letter, seeded per question (:class:`~dyn3d.eval.baselines.RandomBaseline`) |
| ``text-prior:TRAIN.jsonl`` | most frequent answer text per question stem (what a model sees; no metadata) |
| ``type-prior:TRAIN.jsonl`` | most frequent answer text per type in a training split (**uses metadata: type_id**; alias ``prior:``) |
| ``visual-change:TRAIN.jsonl`` | answers kinematic/trajectory types from image change alone (flow, photometric difference) |
| ``oracle`` | answers from the question metadata (must score 100 %) |
| ``geometry`` | OpenCV monocular visual odometry (:class:`~dyn3d.eval.baselines.GeometryBaseline`) |
| ``py:package.module:factory`` | your own object: ``factory(**options)`` must return a ``VLM`` |

Options (``dtype``, ``device``, ``adapter``, ``max_pixels``, ``max_new_tokens``, ``timeout``, …) are
passed as keyword arguments (CLI: ``--model-arg KEY=VALUE``, repeatable); values are converted to
int/float/bool where they look like one.

The registry sits in :mod:`dyn3d.eval`, above both the adapters (:mod:`dyn3d.models`) and the
baselines (:mod:`dyn3d.eval.baselines`) it builds; every model is imported only when a spec names it.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "load_model", "parse_spec", "canonical_spec", "coerce_value", "model_label", "SPEC_KINDS",
    "SPEC_ALIASES", "METADATA_NOTES",
]

SPEC_KINDS = (
    "hf", "tiny", "internvl", "openai", "vllm", "random", "text-prior", "type-prior", "prior", "visual-change", "oracle",
    "geometry", "py",
)
#: Old spec names still accepted: ``prior`` is the metadata-keyed ``type-prior``.
SPEC_ALIASES = {"prior": "type-prior"}


def parse_spec(spec: str) -> tuple[str, str]:
    """Split ``"kind:argument"`` (the argument may contain further colons).

    Example:
        >>> parse_spec("openai:http://127.0.0.1:8000/v1@qwen")
        ('openai', 'http://127.0.0.1:8000/v1@qwen')
        >>> parse_spec("random")
        ('random', '')
    """
    kind, _, arg = str(spec).partition(":")
    kind = kind.strip().lower()
    if kind not in SPEC_KINDS:
        raise ValueError(
            f"model spec {spec!r}: unknown kind {kind!r}; expected one of {', '.join(SPEC_KINDS)}"
        )
    return kind, arg.strip()


#: Baselines that read question metadata no model is shown, and the note every table prints beside them.
METADATA_NOTES: dict[str, str] = {"type-prior": "uses metadata (type_id)"}


def canonical_spec(spec: str) -> str:
    """The spec as results record it: an alias kind replaced by its name (``prior:X`` →
    ``type-prior:X``), credentials in an ``openai:`` URL replaced by ``***``.

    Example:
        >>> canonical_spec("prior:train.jsonl"), canonical_spec("oracle")
        ('type-prior:train.jsonl', 'oracle')
        >>> canonical_spec("openai:http://me:pw@10.0.0.1/v1@qwen")
        'openai:http://***@10.0.0.1/v1@qwen'
    """
    kind, sep, arg = str(spec).partition(":")
    if kind.strip().lower() == "openai":  # the spec is recorded in rows, settings and tables
        from dyn3d.models.openai_compat import scrub_url

        base, at, model = arg.rpartition("@")
        return f"{kind}{sep}{scrub_url(base)}{at}{model}" if at else str(spec)
    name = SPEC_ALIASES.get(kind.strip().lower())
    return f"{name}{sep}{arg}" if name else str(spec)


def model_label(name: str) -> str:
    """A model name as tables print it: a metadata baseline carries its note.

    Example:
        >>> model_label("type-prior:bench/questions_train.jsonl")
        'type-prior:bench/questions_train.jsonl [uses metadata (type_id)]'
        >>> model_label("prior"), model_label("text-prior")
        ('type-prior [uses metadata (type_id)]', 'text-prior')
    """
    name = canonical_spec(str(name))
    kind = name.partition(":")[0].strip().lower()
    note = METADATA_NOTES.get(kind)
    return f"{name} [{note}]" if note and note not in name else name


def coerce_value(text: str) -> Any:
    """``"3"`` → 3, ``"0.5"`` → 0.5, ``"true"`` → True, ``"none"`` → None, else the text.

    Example:
        >>> coerce_value("200704"), coerce_value("false"), coerce_value("bfloat16")
        (200704, False, 'bfloat16')
    """
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def load_model(spec: str, **options: Any) -> Any:
    """Build the model a SPEC string names (see the module docstring).

    Raises:
        ValueError: unknown kind, missing argument, or options the model does not take.

    Example:
        >>> load_model("random:3").seed
        3
    """
    kind, arg = parse_spec(spec)
    kind = SPEC_ALIASES.get(kind, kind)

    def need(what: str) -> str:
        if not arg:
            raise ValueError(f"model spec {spec!r}: {kind} needs {what} after '{kind}:'")
        return arg

    try:
        if kind == "random":
            from dyn3d.eval.baselines.reference import RandomBaseline

            return RandomBaseline(seed=int(arg) if arg else int(options.pop("seed", 0)), **options)
        if kind == "type-prior":
            from dyn3d.eval.baselines.reference import PriorBaseline

            return PriorBaseline.from_jsonl(need("a training questions file"), **options)
        if kind == "text-prior":
            from dyn3d.eval.baselines.text_prior import TextPriorBaseline

            return TextPriorBaseline.from_jsonl(need("a training questions file"), **options)
        if kind == "visual-change":
            from dyn3d.eval.baselines.visual_change import VisualChangeBaseline

            return VisualChangeBaseline.from_jsonl(need("a training questions file"), **options)
        if kind == "oracle":
            from dyn3d.eval.baselines.reference import OracleBaseline

            return OracleBaseline(**options)
        if kind == "geometry":
            from dyn3d.eval.baselines.geometry import GeometryBaseline

            return GeometryBaseline(**options)
        if kind == "hf":
            from dyn3d.models.policy import HFPolicy

            hf_options = {**options, "device": options.get("device") or "auto"}  # a GPU per rank
            return HFPolicy.from_pretrained(need("a checkpoint name or path"), **hf_options)
        if kind == "tiny":
            from dyn3d.models.policy import HFPolicy
            from dyn3d.models.tiny import tiny_eval_options, tiny_vlm_dir

            path = tiny_vlm_dir(str(options.pop("arch", "qwen2_5_vl")), int(options.pop("seed", 0)))
            tiny_options = {**tiny_eval_options(), **({"adapter": arg} if arg else {}), **options}
            return HFPolicy.from_pretrained(str(path), **{**tiny_options, "device": tiny_options.get("device") or "auto"})
        if kind == "internvl":
            from dyn3d.models.internvl import InternVLChat

            return InternVLChat.from_pretrained(need("a checkpoint name or path"), **options)
        if kind == "vllm":
            from dyn3d.models.vllm import VLLMChat

            return VLLMChat.from_pretrained(need("a checkpoint folder"), **options)
        if kind == "openai":
            from dyn3d.models.openai_compat import OpenAIChat

            base, sep, model = need("BASE_URL@MODEL").rpartition("@")
            if not sep or not base or not model:
                raise ValueError(f"model spec {spec!r}: expected openai:BASE_URL@MODEL")
            return OpenAIChat(base, model, **options)
        # py:module:factory
        mod, sep, attr = need("module:factory").rpartition(":")
        if not sep:
            raise ValueError(f"model spec {spec!r}: expected py:package.module:factory")
        return getattr(importlib.import_module(mod), attr)(**options)
    except TypeError as err:
        raise ValueError(f"model spec {spec!r}: bad options {sorted(options)}: {err}") from err
