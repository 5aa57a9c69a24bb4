"""Offline tiny vision-language models for tests, examples and benchmarks.

:func:`build_tiny_vlm` writes a randomly initialised Qwen2-VL, Qwen2.5-VL or Qwen3-VL checkpoint
(≈ 0.2 M parameters, fp32) with a BPE tokenizer trained on the spot, a Qwen-style chat template and the
PIL image processor, so that the real loading path (:func:`dyn3d.models.loading.load_vlm`) can be
exercised without network access or torchvision. The recipe follows ``rl.md`` §9.

Nothing is downloaded; the output is a function of ``(arch, seed)`` only.

:func:`ensure_tiny_vlm` builds one into a folder once (atomically, so concurrent ranks and an
interrupted build never leave half a checkpoint); :func:`tiny_vlm_dir` is that folder in dyn3d's
cache (``$DYN3D_CACHE``, else ``$XDG_CACHE_HOME/dyn3d``, else ``~/.cache/dyn3d``), where the
``tiny`` model spec of ``dyn3d bench eval`` finds it; ``dyn3d model tiny --out DIR`` writes one
where a user wants it (the start of the tiny SFT → merge → GSPO path of the README).
:func:`tiny_eval_options` are the options it is evaluated with.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dyn3d.spec import ANSWER_LETTERS, MOTION_FIELDS

__all__ = [
    "TINY_ARCHS", "TINY_SPECIAL_TOKENS", "TINY_CHAT_TEMPLATE", "build_tiny_vlm", "cache_root", "ensure_tiny_vlm",
    "tiny_eval_options", "tiny_vlm_dir",
]

TINY_ARCHS: tuple[str, ...] = ("qwen2_5_vl", "qwen2_vl", "qwen3_vl")

#: Special tokens, in id order 0..6 (pad, im_start, im_end = eos, vision markers).
TINY_SPECIAL_TOKENS: tuple[str, ...] = (
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
)

#: Minimal Qwen-style chat template; an image part renders as vision_start, image_pad, vision_end.
TINY_CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}"
    "{% else %}{% for part in message['content'] %}"
    "{% if part['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif part['type'] == 'text' %}{{ part['text'] }}{% endif %}"
    "{% endfor %}{% endif %}"
    "<|im_end|>\n"
    "{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

_FIELDS = MOTION_FIELDS


def _training_corpus(seed: int) -> list[str]:
    """A few hundred short strings covering the reward vocabulary (deterministic for ``seed``)."""
    import random

    rng = random.Random(seed)
    lines: list[str] = []
    for i in range(300):
        a, b, c = (round(rng.uniform(-5, 5), rng.randint(0, 3)) for _ in range(3))
        letter = ANSWER_LETTERS[i % 4]
        truth = (
            f"truth: total_distance: {abs(a)} m; displacement_distance: {abs(b)} m; "
            f"displacement_vector: [{a}, {b}, {c}] m; rotation_angle: {abs(c) * 30} deg; "
            f"average_speed: {abs(a) / 10} m/s"
        )
        lines += [
            f"<reasoning>\n{truth}\ncot: the camera moves forward and turns left\n"
            f"answer: {letter}\n</reasoning>\n<answer>{letter}</answer>",
            f"Question {i}: How far did the camera move? A. {abs(a)} m B. {abs(b)} m "
            f"C. {abs(c)} m D. 0 m. The video lasts {i % 20 + 1} seconds.",
            "0123456789 . - [ ] , ; : m deg m/s " + " ".join(_FIELDS),
        ]
    return lines


def _build_tokenizer(seed: int) -> Any:
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=512,
        special_tokens=list(TINY_SPECIAL_TOKENS),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(_training_corpus(seed), trainer=trainer)
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        padding_side="left",
        chat_template=TINY_CHAT_TEMPLATE,
    )
    fast.add_special_tokens({"additional_special_tokens": list(TINY_SPECIAL_TOKENS[1:])})
    return fast


def _build_image_processor(arch: str) -> Any:
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
        Qwen2VLImageProcessorPil,
    )

    patch = 16 if arch == "qwen3_vl" else 14
    side = 2 * patch * 2  # 2 x 2 merged patches -> 4 LLM tokens per image
    return Qwen2VLImageProcessorPil(
        patch_size=patch,
        merge_size=2,
        temporal_patch_size=2,
        min_pixels=(patch * 2) ** 2,
        max_pixels=side * side,
    )


def _build_config(arch: str, tok: Any, text_overrides: Mapping[str, Any] | None = None,
                  vision_overrides: Mapping[str, Any] | None = None) -> Any:
    ids = {t: tok.convert_tokens_to_ids(t) for t in TINY_SPECIAL_TOKENS}
    text: dict[str, Any] = {
        "vocab_size": len(tok),
        "hidden_size": 64,
        "intermediate_size": 128,
        "num_hidden_layers": 2,
        "num_attention_heads": 4,
        "num_key_value_heads": 2,
        "max_position_embeddings": 2048,
        "rope_parameters": {"rope_type": "default", "mrope_section": [2, 3, 3], "rope_theta": 1e4},
        "bos_token_id": ids["<|im_start|>"],
        "eos_token_id": ids["<|im_end|>"],
        "pad_token_id": ids["<|endoftext|>"],
        "tie_word_embeddings": False,
    }
    text.update(text_overrides or {})
    vo = dict(vision_overrides or {})
    common = {
        "image_token_id": ids["<|image_pad|>"],
        "video_token_id": ids["<|video_pad|>"],
        "vision_start_token_id": ids["<|vision_start|>"],
        "vision_end_token_id": ids["<|vision_end|>"],
        "tie_word_embeddings": False,
    }
    if arch == "qwen2_5_vl":
        from transformers import Qwen2_5_VLConfig

        vision = {
            "depth": 2,
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_heads": 2,
            "out_hidden_size": 64,
            "patch_size": 14,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            "window_size": 56,
            "fullatt_block_indexes": [1],
        }
        return Qwen2_5_VLConfig(text_config=text, vision_config={**vision, **vo}, **common)
    if arch == "qwen2_vl":
        from transformers import Qwen2VLConfig

        vision = {
            "depth": 2,
            "embed_dim": 32,
            "hidden_size": 64,
            "mlp_ratio": 2,
            "num_heads": 2,
            "patch_size": 14,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
        }
        return Qwen2VLConfig(text_config=text, vision_config={**vision, **vo}, **common)
    if arch == "qwen3_vl":
        from transformers import Qwen3VLConfig

        text = dict(text, head_dim=16)
        text["rope_parameters"] = dict(text["rope_parameters"], mrope_interleaved=True)
        vision = {
            "depth": 2,
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_heads": 2,
            "out_hidden_size": 64,
            "patch_size": 16,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            "num_position_embeddings": 64,
            "deepstack_visual_indexes": [0],
        }
        return Qwen3VLConfig(text_config=text, vision_config={**vision, **vo}, **common)
    raise ValueError(f"build_tiny_vlm: arch must be one of {TINY_ARCHS}, got {arch!r}")


#: The transformers processor class of each tiny architecture (what ``AutoProcessor`` builds).
_STANDARD_PROCESSOR: dict[str, tuple[str, str]] = {
    "qwen2_5_vl": ("Qwen2_5_VLProcessor", "Qwen2VLVideoProcessor"),
    "qwen2_vl": ("Qwen2VLProcessor", "Qwen2VLVideoProcessor"),
    "qwen3_vl": ("Qwen3VLProcessor", "Qwen3VLVideoProcessor"),
}


def _write_standard_processor_files(out: Path, arch: str, image_processor: Any) -> None:
    """Name the family's own processor class and ship its video-processor config.

    ``save_pretrained`` records the video-free subclass's name, which ``AutoProcessor`` cannot
    resolve: it then silently returns the bare tokenizer (TRL's ``KeyError: 'pixel_values'``).
    With the standard class name and a ``video_preprocessor_config.json`` beside it,
    ``AutoProcessor.from_pretrained(out)`` builds the full processor wherever torchvision is
    installed, and raises transformers' "requires the Torchvision library" error where it is not
    (never a tokenizer); :func:`dyn3d.models.loading.load_vlm` then rebuilds the video-free one.
    """
    proc_cls, video_cls = _STANDARD_PROCESSOR[arch]
    cfg_path = out / "processor_config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["processor_class"] = proc_cls
    cfg_path.write_text(json.dumps(cfg, indent=2, sort_keys=True) + "\n")
    ip = image_processor.to_dict()
    video = {
        "video_processor_type": video_cls,
        "processor_class": proc_cls,
        # one video frame pair per temporal patch, the same pixels per frame as an image
        **{k: ip[k] for k in ("do_convert_rgb", "do_normalize", "do_rescale", "do_resize", "image_mean",
                              "image_std", "merge_size", "patch_size", "resample", "rescale_factor",
                              "size", "temporal_patch_size") if k in ip},
        "do_sample_frames": False,
    }
    (out / "video_preprocessor_config.json").write_text(json.dumps(video, indent=2, sort_keys=True) + "\n")


def build_tiny_vlm(
    out_dir: str | Path,
    arch: str = "qwen2_5_vl",
    seed: int = 0,
    *,
    text_config: Mapping[str, Any] | None = None,
    vision_config: Mapping[str, Any] | None = None,
) -> Path:
    """Write a random-init tiny Qwen-VL checkpoint (model, tokenizer, image processor) to ``out_dir``.

    The directory loads with :func:`dyn3d.models.loading.load_vlm` (or
    ``AutoModelForImageTextToText.from_pretrained`` plus the processor rebuild described there).
    A 56×56 image (64×64 for ``qwen3_vl``) becomes 4 LLM tokens. Same ``(arch, seed)`` → same files.

    Args:
        out_dir: directory to create (may exist; files are overwritten).
        arch: ``"qwen2_5_vl"`` (default), ``"qwen2_vl"`` or ``"qwen3_vl"``.
        seed: seeds the tokenizer corpus and the weight initialisation.
        text_config, vision_config: fields that replace the tiny defaults of the language model
            (``hidden_size`` 64, ``intermediate_size`` 128, ``num_hidden_layers`` 2, …) and of the
            vision tower, for a larger model built the same way (the training ablation's
            ≈ 1 M-parameter setting, :mod:`dyn3d.experiments.training_ablation`).

    Returns:
        ``out_dir`` as a :class:`~pathlib.Path`.

    Example:
        >>> import tempfile
        >>> from dyn3d.models.tiny import build_tiny_vlm
        >>> path = build_tiny_vlm(tempfile.mkdtemp(), arch="qwen2_5_vl")
        >>> (path / "config.json").is_file()
        True
    """
    if arch not in TINY_ARCHS:
        raise ValueError(f"build_tiny_vlm: arch must be one of {TINY_ARCHS}, got {arch!r}")
    import torch
    from transformers import AutoModelForImageTextToText

    from dyn3d.models.loading import video_free_processor_class

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tok = _build_tokenizer(seed)
    image_processor = _build_image_processor(arch)
    config = _build_config(arch, tok, text_config, vision_config)

    # Seed a private generator so building a model never disturbs the caller's RNG stream.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = AutoModelForImageTextToText.from_config(config)
    model.eval()

    processor = video_free_processor_class(arch)(
        image_processor=image_processor, tokenizer=tok, chat_template=TINY_CHAT_TEMPLATE
    )
    model.save_pretrained(out)
    processor.save_pretrained(out)
    tok.save_pretrained(out)
    _write_standard_processor_files(out, arch, image_processor)
    # Keep the template next to the tokenizer too (TRL calls apply_chat_template on either).
    info: dict[str, Any] = {"arch": arch, "seed": seed}
    if text_config or vision_config:
        info.update(text_config=dict(text_config or {}), vision_config=dict(vision_config or {}))
    (out / "dyn3d_tiny.json").write_text(json.dumps(info) + "\n")
    return out


def _tiny_info(path: Path) -> dict[str, Any] | None:
    """The ``dyn3d_tiny.json`` of a complete tiny checkpoint in ``path`` (None if there is none)."""
    info = path / "dyn3d_tiny.json"
    if not ((path / "config.json").is_file() and info.is_file()):
        return None
    try:
        return json.loads(info.read_text())
    except (OSError, ValueError):
        return None


def ensure_tiny_vlm(out_dir: str | Path, arch: str = "qwen2_5_vl", seed: int = 0) -> Path:
    """``out_dir`` holding the tiny VLM of ``(arch, seed)``, built there unless it is already.

    The build goes to a temporary sibling that is renamed into place, so an interrupted build leaves
    nothing and two processes building at once (two ranks) end with one complete checkpoint.

    Raises:
        ValueError: ``out_dir`` exists and holds anything else (another tiny model, other files):
            nothing already written is replaced.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "notes.txt").write_text("mine")
        >>> ensure_tiny_vlm(d)
        Traceback (most recent call last):
        ...
        ValueError: ...: exists and is not a tiny VLM folder; choose another folder
    """
    if arch not in TINY_ARCHS:
        raise ValueError(f"tiny VLM: arch must be one of {TINY_ARCHS}, got {arch!r}")
    out = Path(out_dir)

    def check() -> bool:
        info = _tiny_info(out)
        if info is not None:
            if (info.get("arch"), info.get("seed")) != (arch, seed) or "text_config" in info:
                resized = "resized " if "text_config" in info else ""
                raise ValueError(f"{out}: holds the {resized}tiny {info.get('arch')} of seed {info.get('seed')}, "
                                 f"not the {arch} of seed {seed}; choose another folder")
            return True
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise ValueError(f"{out}: exists and is not a tiny VLM folder; choose another folder")
        return False

    if check():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        build_tiny_vlm(tmp, arch, seed)
        if out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        try:
            os.replace(tmp, out)
        except OSError:  # another process finished first: keep its checkpoint if it is this one
            if not check():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def cache_root() -> Path:
    """dyn3d's cache folder: ``$DYN3D_CACHE``, else ``$XDG_CACHE_HOME/dyn3d``, else ``~/.cache/dyn3d``.

    Example:
        >>> import os
        >>> os.environ["DYN3D_CACHE"] = "/tmp/dyn3d-cache"; str(cache_root())
        '/tmp/dyn3d-cache'
        >>> del os.environ["DYN3D_CACHE"]
    """
    if os.environ.get("DYN3D_CACHE"):
        return Path(os.environ["DYN3D_CACHE"]).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "dyn3d"


def tiny_vlm_dir(arch: str = "qwen2_5_vl", seed: int = 0) -> Path:
    """The tiny VLM of ``(arch, seed)`` in :func:`cache_root` ``/models``, built on first use
    (the ``tiny`` model spec: ``dyn3d bench eval --model tiny``)."""
    return ensure_tiny_vlm(cache_root() / "models" / f"tiny_{arch}_seed{seed}", arch, seed)


def tiny_eval_options() -> dict[str, Any]:
    """Evaluation options of the tiny VLM: float32 (on the default device: ``cuda:$LOCAL_RANK`` when
    present, else CPU), a 56×56 pixel budget per frame (the tiny vision tower sees a handful of
    patches) and 16 new tokens (a random model never stops early).

    Example:
        >>> tiny_eval_options()["max_pixels"]
        3136
    """
    return {"dtype": "float32", "max_pixels": 56 * 56, "max_new_tokens": 16}
