"""The model interface the evaluator talks to.

A model is anything with ``generate(batch) -> list[str]`` where ``batch`` is a sequence of
``(frames, prompt)`` pairs: ``frames`` the JPEG paths of one video in temporal order, ``prompt`` the
complete user text. That is the :class:`VLM` protocol users implement for their own model.

Baselines that need more than pixels and text (the oracle reads the answer text, the prior reads the
question type, the geometry baseline the camera intrinsics) implement :class:`QueryModel` instead:
``answer(queries) -> list[str]`` on :class:`Query` objects that carry the question row too. The
evaluator calls :func:`respond`, which dispatches between the two.

A model that could not answer one question (a remote endpoint that kept failing) returns a
:class:`FailedResponse` in its place: an empty string carrying ``error``. The evaluator records it as
a failed row (not answered; a resume asks again) and gives up only after several in a row
(:class:`ModelUnavailableError`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

__all__ = [
    "VLM",
    "TrainablePolicy",
    "POLICY_MEMBERS",
    "check_policy",
    "QueryModel",
    "Query",
    "FailedResponse",
    "ContextLengthError",
    "context_overflow",
    "ModelUnavailableError",
    "respond",
    "stable_seed",
]

Frames = Sequence["str | Path"]


class FailedResponse(str):
    """The response of a question the model could not answer: ``""`` with the reason in ``error``.

    Example:
        >>> r = FailedResponse("HTTP 503 after 3 tries")
        >>> r == "", r.error
        (True, 'HTTP 503 after 3 tries')
    """

    error: str

    def __new__(cls, error: str) -> FailedResponse:
        obj = super().__new__(cls, "")
        obj.error = str(error)
        return obj


class ContextLengthError(ValueError):
    """A question that does not fit the model's context (prompt, frames and answer): the evaluator
    records it as a failed row with this reason, never as an answer."""


def context_overflow(
    prompt_tokens: int, answer_tokens: int, limit: int | None, *, answer: str = "max_new_tokens",
    context: str = "the model's context",
) -> str | None:
    """The reason a prompt leaves no room for its answer in ``limit`` positions, or ``None`` when it
    fits (or the limit is unknown). The one wording of every backend's :class:`ContextLengthError`.

    Example:
        >>> context_overflow(2000, 256, 2048)
        "prompt of 2000 tokens (frames included) + max_new_tokens 256 exceeds the model's context of 2048 tokens"
        >>> context_overflow(1792, 256, 2048) is None, context_overflow(10**6, 256, None) is None
        (True, True)
    """
    if limit is None or prompt_tokens + answer_tokens <= limit:
        return None
    return (f"prompt of {prompt_tokens} tokens (frames included) + {answer} {answer_tokens} exceeds "
            f"{context} of {limit} tokens")


class ModelUnavailableError(ConnectionError):
    """The model failed too many questions in a row; the rows answered so far are kept."""


@runtime_checkable
class VLM(Protocol):
    """A vision-language model: one response string per ``(frames, prompt)`` pair."""

    def generate(self, batch: Sequence[tuple[Frames, str]]) -> list[str]: ...


@runtime_checkable
class TrainablePolicy(Protocol):
    """A VLM that the trainers can train and ``bench eval`` can evaluate (the one policy contract).

    Attributes:
        model: the torch module that is optimised (a transformers image-text-to-text model: it takes
            the processor's keys and ``logits_to_keep``).
        processor: its processor (``apply_chat_template``, a tokenizer, the image processor).
    """

    model: Any
    processor: Any

    def build_messages(
        self, frames: Any, prompt: str, *, system_prompt: str | None = None, where: str = "row"
    ) -> list[dict[str, Any]]: ...

    def generate(self, batch: Sequence[tuple[Frames, str]]) -> list[str]: ...


#: The members of :class:`TrainablePolicy` (attributes, then methods).
POLICY_MEMBERS: tuple[str, ...] = ("model", "processor", "build_messages", "generate")


def check_policy(obj: Any, owner: str) -> None:
    """Raise ``TypeError`` naming every :class:`TrainablePolicy` member ``obj`` lacks.

    Example:
        >>> class EvalOnly:
        ...     def generate(self, batch):
        ...         return ["<answer>A</answer>"] * len(batch)
        >>> check_policy(EvalOnly(), "KinematicGSPO")
        Traceback (most recent call last):
        ...
        TypeError: KinematicGSPO: policy EvalOnly is not a TrainablePolicy: missing model, processor, build_messages (dyn3d.models.TrainablePolicy; HFPolicy is one)
    """
    missing = [m for m in POLICY_MEMBERS[:2] if getattr(obj, m, None) is None]
    missing += [m for m in POLICY_MEMBERS[2:] if not callable(getattr(obj, m, None))]
    if missing:
        raise TypeError(
            f"{owner}: policy {type(obj).__name__} is not a TrainablePolicy: missing "
            f"{', '.join(missing)} (dyn3d.models.TrainablePolicy; HFPolicy is one)"
        )


@runtime_checkable
class QueryModel(Protocol):
    """A model that answers from the whole question (baselines)."""

    def answer(self, queries: Sequence[Query]) -> list[str]: ...


@dataclass(frozen=True)
class Query:
    """One question as the evaluator poses it.

    Attributes:
        id: question id (instance id for option-shuffled variants, ``<id>#shuf<r>``).
        frames: frame paths in temporal order (possibly empty).
        prompt: the complete user text (question with options, blank line, instruction).
        options: option texts in letter order A, B, C, … (without the ``"A. "`` prefix).
        row: the question row as read from ``questions.jsonl`` (after option re-lettering for
            shuffled variants).
        meta: per-video metadata (benchmark.md §3.2) when the evaluator found it, else ``None``.
    """

    id: str
    frames: tuple[Path, ...]
    prompt: str
    options: tuple[str, ...] = ()
    row: Mapping[str, Any] = field(default_factory=dict)
    meta: Mapping[str, Any] | None = None

    @property
    def type_id(self) -> str:
        """``type_id`` of the row, falling back to ``type_name``."""
        return str(self.row.get("type_id") or self.row.get("type_name") or "")


def respond(model: Any, queries: Sequence[Query]) -> list[str]:
    """Ask ``model`` for one response per query (``answer`` if it has one, else ``generate``).

    Raises:
        ValueError: the model returned a different number of responses than queries.
    """
    if hasattr(model, "answer"):
        out = list(model.answer(queries))
    elif hasattr(model, "generate"):
        out = list(model.generate([(q.frames, q.prompt) for q in queries]))
    else:
        raise ValueError(f"respond: {type(model).__name__} has neither answer() nor generate()")
    if len(out) != len(queries):
        raise ValueError(
            f"respond: {type(model).__name__} returned {len(out)} responses for {len(queries)} queries"
        )
    # a FailedResponse stays what it is (str() would turn it into a plain, "answered" empty string)
    return ["" if r is None else r if isinstance(r, FailedResponse) else str(r) for r in out]


def stable_seed(*parts: object) -> int:
    """A 64-bit seed from SHA-256 of ``"|"``-joined parts (never Python's salted ``hash``).

    Example:
        >>> stable_seed(0, "q1") == stable_seed(0, "q1")
        True
    """
    digest = hashlib.sha256("|".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(digest[:8], "little")
