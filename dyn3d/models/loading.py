"""Load a transformers VLM and its processor, real checkpoints and the offline tiny ones alike.

:func:`load_vlm` is the one path every dyn3d component (evaluation, SFT, RL) uses to obtain a
``(model, processor)`` pair. It calls ``AutoModelForImageTextToText.from_pretrained`` and
``AutoProcessor.from_pretrained``; when the latter cannot produce a multimodal processor (no
torchvision, so the Qwen-VL video processors are placeholders, or a directory written by
:func:`dyn3d.models.tiny.build_tiny_vlm`), the processor is rebuilt from ``AutoTokenizer`` +
``AutoImageProcessor`` + a video-free subclass of the model family's processor (``rl.md`` §9.4).
"""

from __future__ import annotations

import contextlib
import json
import pickle
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "load_vlm",
    "refused_pickle",
    "video_free_processor_class",
    "rebuild_processor",
    "set_max_pixels",
    "check_checkpoint",
    "RemoteCodeError",
]

#: The files of a checkpoint folder whose ``auto_map`` makes transformers import the folder's code.
_AUTO_MAP_FILES = (
    "config.json",
    "tokenizer_config.json",
    "preprocessor_config.json",
    "processor_config.json",
    "video_preprocessor_config.json",
)
_ANNOUNCED: set[str] = set()


class RemoteCodeError(ValueError):
    """A checkpoint ships its own code (``auto_map``) and ``trust_remote_code`` is off."""


@contextlib.contextmanager
def refused_pickle(path: str | Path) -> Iterator[None]:
    """Turn ``torch.load(weights_only=True)``'s refusal of a pickle into one line naming ``path``.

    The pickle is never run (that is what ``weights_only`` is for); only the traceback the user got
    instead of a message goes.

    Example:
        >>> import pickle
        >>> with refused_pickle("ckpt/optimizer.pt"):
        ...     raise pickle.UnpicklingError("Weights only load failed.\\nmore lines")
        Traceback (most recent call last):
        ...
        ValueError: ckpt/optimizer.pt: refused: it holds pickled Python objects other than tensors (torch.load weights_only=True), and nothing in it was run: Weights only load failed.
    """
    try:
        yield
    except pickle.UnpicklingError as err:
        first = next((ln.strip() for ln in str(err).splitlines() if ln.strip()), type(err).__name__)
        raise ValueError(
            f"{path}: refused: it holds pickled Python objects other than tensors (torch.load "
            f"weights_only=True), and nothing in it was run: {first}"
        ) from None


def _looks_local(path: str) -> bool:
    """True when ``path`` can only mean a folder on disk (a hub id is ``name`` or ``org/name``)."""
    return (
        path.startswith((".", "/", "~")) or "\\" in path or path.count("/") > 1 or Path(path).exists()
    )


def check_checkpoint(name_or_path: str | Path, *, trust_remote_code: bool = False, who: str = "load_vlm") -> None:
    """Refuse a checkpoint before transformers touches it; announce remote code once.

    * an empty name, or a local-looking path that is not a folder: a ``ValueError`` saying so
      (instead of the hub client's repository-id error);
    * a local folder whose config files declare an ``auto_map`` (its own Python code) while
      ``trust_remote_code`` is off: :class:`RemoteCodeError` saying how to opt in; nothing of the
      folder is imported;
    * ``trust_remote_code`` on: one line on stderr per checkpoint, so a run's log shows it.

    Example:
        >>> import json, tempfile
        >>> from pathlib import Path
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "config.json").write_text(json.dumps({"auto_map": {"AutoModel": "m.M"}}))
        >>> check_checkpoint(d)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        dyn3d.models.loading.RemoteCodeError: load_vlm: ... --trust-remote-code ...
    """
    import sys

    path = str(name_or_path)
    if not path.strip():
        raise ValueError(f"{who}: no model given (an empty name or path; set model_name_or_path / hf:PATH)")
    root = Path(path).expanduser()
    if _looks_local(path):
        if root.exists() and not root.is_dir():
            raise ValueError(f"{who}: {path} is a file; give the checkpoint folder that holds config.json")
        if not root.is_dir():
            raise FileNotFoundError(f"{who}: model checkpoint folder {path} does not exist")
        if not (root / "config.json").is_file():
            raise ValueError(f"{who}: {path} is not a transformers checkpoint (no config.json)")
    if trust_remote_code:
        if path not in _ANNOUNCED:
            _ANNOUNCED.add(path)
            print(f"dyn3d: trust_remote_code is on: {path} may run its own Python code", file=sys.stderr)
        return
    if not root.is_dir():
        return  # a hub id: transformers itself refuses remote code when trust_remote_code is off
    for name in _AUTO_MAP_FILES:
        f = root / name
        if not f.is_file():
            continue
        try:
            cfg = json.loads(f.read_text())
        except (OSError, ValueError) as err:
            raise ValueError(f"{who}: cannot read {f}: {err}") from err
        if isinstance(cfg, dict) and cfg.get("auto_map"):
            raise RemoteCodeError(
                f"{who}: {f} declares auto_map (the checkpoint ships its own Python code), and "
                "trust_remote_code is off; if you trust this checkpoint, pass --trust-remote-code "
                "(eval/train CLIs), trust_remote_code: true (training config) or "
                "trust_remote_code=True (Python)"
            )

# model_type -> (transformers processor class name)
_PROCESSORS: dict[str, str] = {
    "qwen2_vl": "Qwen2VLProcessor",
    "qwen2_5_vl": "Qwen2_5_VLProcessor",
    "qwen3_vl": "Qwen3VLProcessor",
    "qwen3_vl_moe": "Qwen3VLProcessor",
    "internvl": "InternVLProcessor",
}
_CACHE: dict[str, type] = {}


def video_free_processor_class(model_type: str) -> type:
    """The family's processor class without its ``video_processor`` attribute.

    ``ProcessorMixin`` derives its attribute list from the ``__init__`` signature, so a subclass
    whose ``__init__`` does not take ``video_processor`` (and passes ``None`` up) works for images
    without torchvision. Supported ``model_type``: ``qwen2_vl``, ``qwen2_5_vl``, ``qwen3_vl``,
    ``qwen3_vl_moe`` and ``internvl`` (the transformers-native ``*-HF`` InternVL checkpoints).

    Example:
        >>> from dyn3d.models.loading import video_free_processor_class
        >>> video_free_processor_class("qwen2_5_vl").__name__
        'VideoFreeQwen2_5_VLProcessor'
    """
    if model_type not in _PROCESSORS:
        raise ValueError(
            f"video_free_processor_class: model_type must be one of {sorted(_PROCESSORS)}, "
            f"got {model_type!r}"
        )
    name = _PROCESSORS[model_type]
    if name in _CACHE:
        return _CACHE[name]
    import transformers

    parent = getattr(transformers, name)

    def __init__(self, image_processor=None, tokenizer=None, chat_template=None, **kwargs):
        kwargs.pop("video_processor", None)
        parent.__init__(
            self,
            image_processor=image_processor,
            tokenizer=tokenizer,
            video_processor=None,
            chat_template=chat_template,
            **kwargs,
        )

    cls = type(f"VideoFree{name}", (parent,), {"__init__": __init__, "__module__": __name__})
    _CACHE[name] = cls
    return cls


def _model_type(path: str | Path, trust_remote_code: bool) -> str:
    cfg = Path(path) / "config.json"
    if cfg.is_file():
        try:
            return str(json.loads(cfg.read_text()).get("model_type", ""))
        except (OSError, ValueError) as err:
            raise ValueError(f"load_vlm: cannot read {cfg}: {err}") from err
    from transformers import AutoConfig

    return str(AutoConfig.from_pretrained(path, trust_remote_code=trust_remote_code).model_type)


def rebuild_processor(name_or_path: str | Path, *, trust_remote_code: bool = False) -> Any:
    """Build the processor from ``AutoTokenizer`` + ``AutoImageProcessor`` + the video-free class.

    Used when ``AutoProcessor`` fails or returns a bare tokenizer. The chat template is taken from
    ``chat_template.jinja``/``chat_template.json`` in the directory if present, else the tokenizer's.
    """
    from transformers import AutoImageProcessor, AutoTokenizer

    model_type = _model_type(name_or_path, trust_remote_code)
    tok = AutoTokenizer.from_pretrained(name_or_path, trust_remote_code=trust_remote_code)
    image_processor = AutoImageProcessor.from_pretrained(
        name_or_path, trust_remote_code=trust_remote_code
    )
    template = getattr(tok, "chat_template", None)
    root = Path(name_or_path)
    if (root / "chat_template.jinja").is_file():
        template = (root / "chat_template.jinja").read_text()
    elif (root / "chat_template.json").is_file():
        template = json.loads((root / "chat_template.json").read_text()).get("chat_template")
    cls = video_free_processor_class(model_type)
    return cls(image_processor=image_processor, tokenizer=tok, chat_template=template)


def _is_multimodal_processor(obj: Any) -> bool:
    from transformers import ProcessorMixin

    return isinstance(obj, ProcessorMixin) and hasattr(obj, "image_processor")


def set_max_pixels(processor: Any, max_pixels: int) -> None:
    """Set the image processor's pixel budget (Qwen ``max_pixels``, or ``size.longest_edge``)."""
    ip = processor.image_processor
    if hasattr(ip, "max_pixels"):
        ip.max_pixels = int(max_pixels)
    size = getattr(ip, "size", None)
    if isinstance(size, dict) and "longest_edge" in size:
        size["longest_edge"] = int(max_pixels)
    elif size is not None and hasattr(size, "longest_edge"):
        size.longest_edge = int(max_pixels)


def load_vlm(
    name_or_path: str | Path,
    *,
    dtype: Any = None,
    device: Any = None,
    adapter_path: str | Path | None = None,
    max_pixels: int | None = None,
    trust_remote_code: bool = False,
    image_processor_kwargs: dict[str, Any] | None = None,
) -> tuple[Any, Any]:
    """Load ``(model, processor)`` for an image-text-to-text checkpoint.

    Args:
        name_or_path: local directory or hub id (offline use requires it to be cached).
        dtype: torch dtype or its name (``"bfloat16"``); ``None`` keeps the checkpoint's default.
        device: where to move the model (``"cpu"``, ``"cuda:0"``, a :class:`torch.device`); ``None``
            leaves it on CPU.
        adapter_path: optional PEFT adapter directory; the returned model is then a ``PeftModel``.
        max_pixels: overrides the image processor's pixel budget (Qwen ``max_pixels``).
        trust_remote_code: forwarded to transformers (InternVL needs it).
        image_processor_kwargs: attributes to set on the image processor (for example
            ``{"crop_to_patches": False}`` for single-tile InternVL frames); unknown names raise.

    Returns:
        ``(model, processor)``; the model is in eval mode.

    Example:
        >>> import tempfile
        >>> from dyn3d.models.tiny import build_tiny_vlm
        >>> from dyn3d.models.loading import load_vlm
        >>> model, processor = load_vlm(build_tiny_vlm(tempfile.mkdtemp()))
        >>> processor.image_processor.merge_size
        2
    """
    path = str(name_or_path)
    check_checkpoint(path, trust_remote_code=trust_remote_code)  # before transformers is imported
    import torch
    from transformers import AutoModelForImageTextToText, AutoProcessor

    if isinstance(dtype, str):
        if not isinstance(getattr(torch, dtype, None), torch.dtype):
            raise ValueError(f"load_vlm: dtype {dtype!r} is not a torch dtype name")
        dtype = getattr(torch, dtype)
    kwargs: dict[str, Any] = {"trust_remote_code": trust_remote_code}
    if dtype is not None:
        kwargs["dtype"] = dtype
    try:
        with refused_pickle(path):
            model = AutoModelForImageTextToText.from_pretrained(path, **kwargs)
    except OSError as err:
        if Path(path).is_dir():
            raise
        # The hub client's message is many lines about repository ids; say what happened.
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(
            f"load_vlm: {path!r} is not a local checkpoint folder, and loading it as a hub id "
            f"failed: {first}"
        ) from err

    processor: Any = None
    try:
        processor = AutoProcessor.from_pretrained(path, trust_remote_code=trust_remote_code)
    except (AttributeError, ImportError, OSError, TypeError, ValueError, KeyError):
        # Without torchvision the Qwen-VL video processors are placeholders and AutoProcessor
        # raises; the rebuild below covers that case.
        processor = None
    if not _is_multimodal_processor(processor):
        processor = rebuild_processor(path, trust_remote_code=trust_remote_code)
    if max_pixels is not None:
        set_max_pixels(processor, max_pixels)
    for key, value in (image_processor_kwargs or {}).items():
        if not hasattr(processor.image_processor, key):
            raise ValueError(
                f"load_vlm: image processor {type(processor.image_processor).__name__} has no "
                f"attribute {key!r} (image_processor_kwargs)"
            )
        setattr(processor.image_processor, key, value)

    if adapter_path is not None:
        from peft import PeftModel

        if not (Path(adapter_path) / "adapter_config.json").is_file():
            raise ValueError(f"load_vlm: adapter_path {adapter_path} has no adapter_config.json")
        with refused_pickle(adapter_path):
            model = PeftModel.from_pretrained(model, str(adapter_path))
    if device is not None:
        model = model.to(device)
    model.eval()
    return model, processor
