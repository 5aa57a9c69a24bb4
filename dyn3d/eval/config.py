"""The options of one Dyn-3D evaluation run and the protocol block a summary records.

* :class:`EvalConfig` -- frame set, batching, row sample, option shuffle, sharding (defaults = D3);
* :func:`protocol_info` -- the ``protocol`` block of ``summary.json``;
* :func:`model_protocol` -- the decoding settings a model exposes.
"""

from __future__ import annotations

import functools
import hashlib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dyn3d.bench.frame_sets import FRAME_SET_NAME
from dyn3d.eval.frames_mode import check_frames_mode
from dyn3d.eval.prompt import INSTRUCTION, build_prompt
from dyn3d.spec import DEFAULT_FRAME_SET, FRAME_SETS

__all__ = ["PROTOCOL_VERSION", "PROTOCOLS", "EvalConfig", "protocol_info", "model_protocol", "parse_types",
           "renamed_frames"]

#: Stored in every result row and summary; bump it when a change alters what a row means.
PROTOCOL_VERSION = "dyn3d-eval-1"

#: Scoring protocols: ``generate`` (the paper's: greedy response, parsed letter) and ``likelihood``
#: (lmms-eval's ``multiple_choice``: the option whose text the model finds most likely, hf only).
PROTOCOLS: tuple[str, ...] = ("generate", "likelihood")


def parse_types(text: str | None) -> tuple[str, ...] | None:
    """``"B1, b3,B4"`` → ``("B1", "B3", "B4")``; empty or ``None`` → ``None`` (every type).

    Example:
        >>> parse_types("B1, b3,B4")
        ('B1', 'B3', 'B4')
    """
    if text is None:
        return None
    items = tuple(dict.fromkeys(t.strip().upper() for t in str(text).split(",") if t.strip()))
    return items or None


@dataclass
class EvalConfig:
    """Options of one Dyn-3D evaluation run (defaults = the paper's protocol, D3).

    Attributes:
        frame_set: frame set fed to the model: ``"se3fps"`` (paper, D3), ``"uniform"`` or ``"flow"``
            (the authors' README default; sampling ablation, Table 6), or a user sampler's set built
            with ``--frame-sets name=module:Class``. A set other than se3fps reads the build's
            ``questions_<set>.jsonl`` (its keyframe-dependent questions are about its own frames). CLI ``--frame-set``.
        frames_mode: vision ablation (CLI ``--frames``): ``"real"`` (paper), ``"swapped"``,
            ``"blank"``, ``"shuffled"`` or ``"first"`` (:mod:`dyn3d.eval.frames_mode`).
        protocol: ``"generate"`` (paper: parse the letter of a greedy response) or
            ``"likelihood"`` (argmax option-text log-likelihood; ``hf`` models only).
        types: only questions of these types (``type_id``, else ``type_name``); ``None`` = all.
        batch_size: questions per model call; also the most a killed run can lose.
        sample_size: evaluate ``random.Random(seed).sample(range(n), sample_size)`` rows (the
            authors' 1,000-question sample uses 1000 and seed 42); ``None`` = the full set (D3).
        seed: seed of the row sample.
        sample_file: explicit list of ids to evaluate (one per line, or a JSON list).
        option_shuffle: 0 = off; N > 0 = the B17 protocol: only ``shuffle_types`` rows, each asked
            N times with the options cyclically rotated (evaluation.md §5; the paper uses 4).
        shuffle_types: question types expanded by ``option_shuffle``.
        rank, world_size: this process's shard; ``None`` = from ``RANK``/``WORLD_SIZE``.
        questions_file: file name of the questions inside the data directory.
        frames_root: frame directory; ``None`` = ``<data>/frames``.
        metadata_root: per-video metadata; ``None`` = ``<data>/metadata``.
        progress: show a tqdm bar with running accuracy.
        merge: merge shards and write the summary at the end (rank 0).
        plots: write PNG plots next to the summary.
        max_consecutive_failures: give up (``ModelUnavailableError``, every finished row kept)
            after this many failed questions in a row, e.g. a remote endpoint that is down;
            0 = never.

    ``frames`` is the deprecated name of ``frame_set`` (it read like the CLI's ``--frames``, which is
    ``frames_mode``): ``EvalConfig(frames=...)`` and ``cfg.frames`` still work, with a
    ``DeprecationWarning``.

    Example:
        >>> EvalConfig(frame_set="flow", batch_size=4).frame_set
        'flow'
    """

    frame_set: str = DEFAULT_FRAME_SET
    frames_mode: str = "real"
    protocol: str = "generate"
    types: tuple[str, ...] | None = None
    batch_size: int = 8
    sample_size: int | None = None
    seed: int = 42
    sample_file: str | Path | None = None
    option_shuffle: int = 0
    shuffle_types: tuple[str, ...] = ("B17",)
    rank: int | None = None
    world_size: int | None = None
    questions_file: str = "questions.jsonl"
    frames_root: str | Path | None = None
    metadata_root: str | Path | None = None
    progress: bool = True
    merge: bool = True
    plots: bool = True
    max_consecutive_failures: int = 10

    def __post_init__(self) -> None:
        # any set the build made (a user sampler's too); evaluate() checks it against the data
        if not isinstance(self.frame_set, str) or not FRAME_SET_NAME.fullmatch(self.frame_set):
            raise ValueError(f"EvalConfig.frame_set must be a frame-set name such as {FRAME_SETS}, got {self.frame_set!r}")
        check_frames_mode(self.frames_mode)
        if self.protocol not in PROTOCOLS:
            raise ValueError(
                f"unknown protocol {self.protocol!r}; expected one of {', '.join(PROTOCOLS)}"
            )
        if isinstance(self.types, str):
            self.types = parse_types(self.types)
        elif self.types is not None:
            self.types = parse_types(",".join(self.types))
        if self.batch_size < 1:
            raise ValueError(f"EvalConfig.batch_size must be >= 1, got {self.batch_size}")
        if self.option_shuffle < 0:
            raise ValueError(f"EvalConfig.option_shuffle must be >= 0, got {self.option_shuffle}")
        if self.max_consecutive_failures < 0:
            raise ValueError(
                f"EvalConfig.max_consecutive_failures must be >= 0 (0 = never give up), got {self.max_consecutive_failures}"
            )

    @property
    def frames(self) -> str:
        """Deprecated: :attr:`frame_set`."""
        _warn_frames(3)
        return self.frame_set

    @frames.setter
    def frames(self, value: str) -> None:
        _warn_frames(3)
        self.frame_set = value


def _warn_frames(stacklevel: int) -> None:
    warnings.warn("EvalConfig.frames is deprecated: it is the frame set, now EvalConfig.frame_set (--frame-set); "
                  "the CLI's --frames is EvalConfig.frames_mode", DeprecationWarning, stacklevel=stacklevel)


def renamed_frames(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``kwargs`` of :class:`EvalConfig` with the deprecated ``frames`` moved to ``frame_set``, warned
    at the caller of the function that calls this (``EvalConfig(...)``, ``evaluate(...)``).

    Raises:
        ValueError: both are given, with different values.

    Example:
        >>> import warnings
        >>> with warnings.catch_warnings():
        ...     warnings.simplefilter("ignore")
        ...     renamed_frames({"frames": "flow", "batch_size": 2})
        {'batch_size': 2, 'frame_set': 'flow'}
    """
    out = dict(kwargs)
    if "frames" in out:
        _warn_frames(4)
        value = out.pop("frames")
        if "frame_set" in out and out["frame_set"] != value:
            raise ValueError(f"EvalConfig: frames={value!r} (deprecated) and frame_set={out['frame_set']!r} disagree; "
                             "pass frame_set only")
        out["frame_set"] = value
    return out


_dataclass_init = EvalConfig.__init__


@functools.wraps(_dataclass_init)
def _init(self: EvalConfig, *args: Any, **kwargs: Any) -> None:
    _dataclass_init(self, *args, **renamed_frames(kwargs))


EvalConfig.__init__ = _init  # type: ignore[method-assign]  # accepts the deprecated frames=


def protocol_info(cfg: EvalConfig, model_name: str, **extra: Any) -> dict[str, Any]:
    """The protocol block stored in ``summary.json``."""
    return {
        "protocol_version": PROTOCOL_VERSION,
        "model": model_name,
        "frames": cfg.frame_set,  # the summary keeps its key (evaluation.md §4.2)
        "frames_mode": cfg.frames_mode,
        "protocol": cfg.protocol,
        "types": list(cfg.types) if cfg.types else None,
        "sample_size": cfg.sample_size,
        "seed": cfg.seed,
        "option_shuffle": cfg.option_shuffle,
        "instruction": INSTRUCTION,
        "prompt_hash": hashlib.sha256(build_prompt("{question}").encode()).hexdigest()[:16],
        **extra,
    }


def model_protocol(model: Any) -> dict[str, Any]:
    """Decoding settings a model exposes (``max_new_tokens``, ``max_pixels``, ``dtype``, ``device``)."""
    out = {}
    for key in ("max_new_tokens", "max_pixels", "dtype", "device"):
        val = getattr(model, key, None)
        if val is not None:
            out[key] = val if isinstance(val, int | float | str) else str(val)
    return out
