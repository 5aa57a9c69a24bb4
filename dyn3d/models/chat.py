"""Chat messages and processor inputs of the Qwen-VL family: the one message builder
(:func:`chat_messages`), the chat template (:func:`chat_text`), the assistant turn's token ids
(:func:`assistant_turn_ids`) and the one processor call (:func:`processor_inputs`).

:class:`~dyn3d.models.policy.HFPolicy` uses them, and so can a user's own
:class:`~dyn3d.models.base.TrainablePolicy` (docs/architecture.md shows one).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from dyn3d.spec import MAX_PIXELS

__all__ = [
    "IMAGE_MARKER",
    "EVAL_MAX_PIXELS",
    "MESSAGE_BUILDERS",
    "chat_messages",
    "chat_text",
    "assistant_turn_ids",
    "processor_inputs",
]

IMAGE_MARKER = "<image>"
EVAL_MAX_PIXELS = MAX_PIXELS  # 256 * 28 * 28 (evaluation and SFT; RL rollouts use 100,352)

Frames = Sequence[Any]  # paths or PIL images of one video, in temporal order


def chat_messages(
    prompt: str, num_images: int, *, system_prompt: str | None = None, where: str = "row"
) -> list[dict[str, Any]]:
    """The Qwen-VL chat messages of one prompt with ``num_images`` image slots.

    With ``<image>`` markers in ``prompt`` the images go where the markers are (empty text pieces are
    dropped); without, the ``num_images`` image entries come first, then the whole prompt as one
    text entry (evaluation.md §2.1).

    Args:
        prompt: the user text.
        num_images: number of images of the prompt.
        system_prompt: optional system message (none in the paper's data).
        where: prefix of the error message (for example the training row ``file:line``).

    Raises:
        ValueError: the prompt has markers, but not ``num_images`` of them.

    Example:
        >>> chat_messages("Q?", 2)
        [{'role': 'user', 'content': [{'type': 'image'}, {'type': 'image'}, {'type': 'text', 'text': 'Q?'}]}]
        >>> chat_messages("<image><image>Q?", 2) == chat_messages("Q?", 2)
        True
        >>> chat_messages("A<image>B", 1, system_prompt="S")[0]
        {'role': 'system', 'content': 'S'}
    """
    content: list[dict[str, Any]] = []
    if IMAGE_MARKER in prompt:
        pieces = prompt.split(IMAGE_MARKER)
        if len(pieces) - 1 != num_images:
            raise ValueError(
                f"{where}: prompt has {len(pieces) - 1} '{IMAGE_MARKER}' markers but {num_images} images"
            )
        for i, piece in enumerate(pieces):
            if i > 0:
                content.append({"type": "image"})
            if piece:
                content.append({"type": "text", "text": piece})
    else:
        content = [{"type": "image"} for _ in range(num_images)]
        content.append({"type": "text", "text": prompt})
    messages: list[dict[str, Any]] = []
    if system_prompt:
        messages.append({"role": "system", "content": system_prompt})
    messages.append({"role": "user", "content": content})
    return messages


#: Message layout per ``HFPolicy(family=...)``: ``builder(prompt, num_images, *, system_prompt, where)``.
MESSAGE_BUILDERS: dict[str, Callable[..., list[dict[str, Any]]]] = {"qwen": chat_messages}


def chat_text(processor: Any, messages: list[dict[str, Any]], *, add_generation_prompt: bool = True) -> str:
    """The chat-templated text of ``messages`` (what the tokenizer sees)."""
    return processor.apply_chat_template(
        messages, tokenize=False, add_generation_prompt=add_generation_prompt
    )


def assistant_turn_ids(
    processor: Any, messages: list[dict[str, Any]], response: str, *, end_of_turn: bool = True
) -> list[int]:
    """Token ids of ``response`` as the assistant turn that the chat template renders after the
    generation prompt of ``messages``.

    With ``end_of_turn`` (what answer-only SFT trains on) the ids run to the end of the rendered
    turn, end-of-turn tokens included; without it they stop at the end of ``response`` (what
    option log-likelihood scores). Anything the template puts before the response (an empty think
    block, say) is kept: it is the same for every response.

    Raises:
        ValueError: the response renders to no tokens.

    Example:
        >>> import tempfile
        >>> from dyn3d.models.tiny import build_tiny_vlm
        >>> from dyn3d.models.policy import HFPolicy
        >>> proc = HFPolicy.from_pretrained(build_tiny_vlm(tempfile.mkdtemp())).processor
        >>> msgs = [{"role": "user", "content": [{"type": "text", "text": "Q?"}]}]
        >>> tok = proc.tokenizer
        >>> tok.decode(assistant_turn_ids(proc, msgs, "C")), tok.decode(assistant_turn_ids(proc, msgs, "C", end_of_turn=False))
        ('C<|im_end|>\\n', 'C')
    """
    tok = getattr(processor, "tokenizer", processor)
    prompt = chat_text(processor, messages, add_generation_prompt=True)
    full = chat_text(
        processor,
        [*messages, {"role": "assistant", "content": [{"type": "text", "text": response}]}],
        add_generation_prompt=False,
    )
    at = full.find(response, len(prompt)) if full.startswith(prompt) else -1
    if at < 0:  # a template that renders the assistant turn differently from its generation prompt
        ids = tok(response, add_special_tokens=False)["input_ids"]
        ids = ids + [tok.eos_token_id] if end_of_turn else ids
    else:
        end = len(full) if end_of_turn else at + len(response)
        ids = tok(full[len(prompt) : end], add_special_tokens=False)["input_ids"]
    if not ids:
        raise ValueError(f"the response {response!r} renders to no tokens")
    return [int(i) for i in ids]


@contextmanager
def _left_padding(processor: Any) -> Iterator[None]:
    # Batched generation appends on the right, so rows are padded on the left. Set only for the
    # call: the processor's own setting is what a checkpoint saves.
    tok = getattr(processor, "tokenizer", processor)
    old = getattr(tok, "padding_side", None)
    # A fast tokenizer's padding call also switches its Rust backend's padding on, and a saved
    # tokenizer.json records that; switch it back so a checkpoint saves what was loaded.
    backend = getattr(tok, "_tokenizer", None)
    backend_padding = getattr(backend, "padding", None) if backend is not None else None
    tok.padding_side = "left"
    try:
        yield
    finally:
        if old is not None:
            tok.padding_side = old
        if backend is not None and backend_padding is None and hasattr(backend, "no_padding"):
            backend.no_padding()


def processor_inputs(processor: Any, texts: Sequence[str], images: Sequence[Any]) -> Any:
    """Processor inputs of chat-templated ``texts``: a ``BatchFeature`` of tensors.

    Args:
        texts: N chat-templated texts (:func:`chat_text`).
        images: all RGB PIL images of the N texts, flat, in text order (one per image slot).

    Returns:
        ``input_ids``/``attention_mask`` [N, L] left-padded to the longest text, plus the vision
        tensors (``pixel_values`` [patches, D], ``image_grid_thw`` [num_images, 3], …).
    """
    kwargs: dict[str, Any] = {"text": list(texts), "return_tensors": "pt", "padding": True}
    if len(images):
        kwargs["images"] = list(images)
    with _left_padding(processor):
        return processor(**kwargs)
