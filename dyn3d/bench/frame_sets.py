"""The build's frame sets: ``{name: FrameSampler}`` mappings, command-line specs, lazy frames.

:class:`~dyn3d.bench.build.BuildConfig` takes ``frame_sets={name: sampler}`` with any
:class:`dyn3d.geometry.FrameSampler`; this module checks such a mapping (:func:`frame_set_mapping`),
reads ``--frame-sets`` specs (:func:`parse_frame_sets`: a built-in name or ``name=module:Class``),
tells user samplers apart for the build digest (:func:`custom_samplers`), and gives image-based
samplers their frames: :class:`LowResFrames`, rendered on first read, the sampler's
``candidates(n)`` in one batch. Geometry (and so torch) is imported when a function runs.
"""

from __future__ import annotations

import dataclasses
import importlib
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from dyn3d.spec import FRAME_SETS

if TYPE_CHECKING:
    from dyn3d.geometry import FrameSampler

__all__ = [
    "FRAME_SET_NAME",
    "LowResFrames",
    "builtin_samplers",
    "checked_indices",
    "custom_samplers",
    "frame_set_mapping",
    "parse_frame_sets",
    "scene_samplers",
]

#: Frame-set names become folder names (``frames_<name>``) and JSON keys.
FRAME_SET_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")


def builtin_samplers(names: Iterable[str]) -> dict[str, FrameSampler]:
    """The built-in samplers of ``names`` (:data:`dyn3d.geometry.BUILTIN_SAMPLERS`)."""
    from dyn3d.geometry import BUILTIN_SAMPLERS

    unknown = [n for n in names if n not in BUILTIN_SAMPLERS]
    if unknown:
        raise ValueError(f"frame_sets: unknown frame set {unknown[0]!r}; the built-in ones are {FRAME_SETS} "
                         "(pass {name: sampler} for your own)")
    return {n: BUILTIN_SAMPLERS[n] for n in names}


def frame_set_mapping(frame_sets: Mapping[str, Any] | Sequence[str]) -> dict[str, FrameSampler]:
    """``frame_sets`` as a checked ``{name: sampler}`` dict: built-in names first in the order of
    :data:`dyn3d.spec.FRAME_SETS` (the order earlier builds wrote), then the others as given."""
    from dyn3d.geometry import FrameSampler

    if isinstance(frame_sets, str):
        raise ValueError(f"BuildConfig.frame_sets: expected {{name: sampler}} or a list of names, got {frame_sets!r}")
    if not isinstance(frame_sets, Mapping):
        frame_sets = builtin_samplers(frame_sets)
    if "se3fps" not in frame_sets:
        raise ValueError(f"BuildConfig.frame_sets must contain 'se3fps' (the benchmark's keyframes), got {list(frame_sets)}")
    for name, sampler in frame_sets.items():
        if not isinstance(name, str) or not FRAME_SET_NAME.fullmatch(name):
            raise ValueError(f"BuildConfig.frame_sets: frame-set name {name!r} must be letters, digits, '_' or '-'")
        if not isinstance(sampler, FrameSampler):
            raise ValueError(f"BuildConfig.frame_sets[{name!r}]: {sampler!r} is not a FrameSampler "
                             "(needs a name, __call__(c2w, k, *, frames=None) and candidates(n))")
    order = [n for n in FRAME_SETS if n in frame_sets] + [n for n in frame_sets if n not in FRAME_SETS]
    return {n: frame_sets[n] for n in order}


def custom_samplers(frame_sets: Mapping[str, FrameSampler]) -> dict[str, str]:
    """``{name: class and parameters}`` of the frame sets that are not the built-in default of their
    name (what the digest must tell apart)."""
    from dyn3d.geometry import BUILTIN_SAMPLERS

    out = {}
    for name, s in frame_sets.items():
        if BUILTIN_SAMPLERS.get(name) == s:
            continue
        cls = type(s)
        # a dataclass repr lists the parameters; an object's default repr holds its address, which
        # changes every run and would defeat resuming
        out[name] = f"{cls.__module__}.{cls.__qualname__}" + (repr(s) if dataclasses.is_dataclass(s) else "")
    return out


def parse_frame_sets(specs: Iterable[str]) -> dict[str, FrameSampler]:
    """Frame sets from command-line specs: ``name`` (a built-in, :data:`dyn3d.spec.FRAME_SETS`) or
    ``name=module:Class`` (a user's sampler class, imported and instantiated with no arguments);
    each spec may hold several, comma-separated.

    Raises:
        ValueError: a one-line message naming the bad spec.

    Example:
        >>> list(parse_frame_sets(["se3fps,uniform"]))
        ['se3fps', 'uniform']
    """
    from dyn3d.geometry import FrameSampler

    out: dict[str, Any] = {}
    for item in (x.strip() for spec in specs for x in str(spec).split(",")):
        if not item:
            continue
        if "=" not in item:
            out.update(builtin_samplers([item]))
            continue
        name, _, target = (x.strip() for x in item.partition("="))
        module, _, qualname = target.partition(":")
        if not name or not module or not qualname:
            raise ValueError(f"--frame-sets {item!r}: expected NAME or NAME=module:Class")
        try:
            obj: Any = importlib.import_module(module)
            for part in qualname.split("."):
                obj = getattr(obj, part)
        except ImportError as exc:
            raise ValueError(f"--frame-sets {item!r}: cannot import module {module!r}: {exc}") from None
        except AttributeError:
            raise ValueError(f"--frame-sets {item!r}: module {module!r} has no {qualname!r}") from None
        try:
            sampler = obj()
        except Exception as exc:  # noqa: BLE001 - any failure of the user's constructor is a bad spec
            raise ValueError(f"--frame-sets {item!r}: {qualname}() failed: {type(exc).__name__}: {exc}") from None
        if not isinstance(sampler, FrameSampler):
            raise ValueError(f"--frame-sets {item!r}: {qualname}() is not a FrameSampler "
                             "(needs a name, __call__(c2w, k, *, frames=None) and candidates(n))")
        out[name] = sampler
    return out


def scene_samplers(
    frame_sets: Mapping[str, FrameSampler], *, alpha: float, flow_max_candidates: int
) -> dict[str, FrameSampler]:
    """The frame sets of one scene: the build's options set on the built-in sampler classes
    (``alpha`` on every SE(3)-FPS sampler, the candidate cap, which depends on the scene kind, on
    every flow proxy); other samplers are used as given."""
    from dyn3d.geometry import FlowSampler, SE3FPSSampler

    out: dict[str, FrameSampler] = {}
    for name, s in frame_sets.items():
        if isinstance(s, SE3FPSSampler):
            s = dataclasses.replace(s, alpha=alpha)
        elif isinstance(s, FlowSampler):
            s = dataclasses.replace(s, config=dataclasses.replace(s.config, max_candidates=flow_max_candidates))
        out[name] = s
    return out


def checked_indices(idx: Any, n: int, name: str) -> list[int]:
    """A sampler's answer as ``list[int]``, refusing what breaks the protocol (unsorted, repeated,
    out-of-range or no indices) with the frame set's name."""
    try:
        out = [int(i) for i in idx]
    except (TypeError, ValueError):
        raise ValueError(f"frame set {name!r}: the sampler returned {idx!r}, not a list of frame indices") from None
    if not out or out[0] < 0 or out[-1] >= n or any(a >= b for a, b in zip(out, out[1:])):
        raise ValueError(f"frame set {name!r}: the sampler must return ascending, distinct frame indices "
                         f"in [0, {n}), got {out}")
    return out


class LowResFrames:
    """Lazy ``[N]`` sequence of BGR uint8 frames, rendered when first read (image-based samplers).

    :meth:`expect` names the frames a sampler may read (its ``candidates(n)``); the first read
    renders all of them in batches, so a pose-only sampler, which reads nothing, costs no render.
    """

    def __init__(self, render: Callable[[list[int]], np.ndarray], n: int) -> None:
        self._render = render
        self._n = n
        self._expected: list[int] = []
        self.rendered: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return self._n

    def expect(self, indices: Sequence[int]) -> None:
        """Render ``indices`` in batches on the next read."""
        self._expected = [int(i) for i in indices]

    def prefetch(self, indices: Sequence[int]) -> None:
        """Render ``indices`` in batches now (much faster than one call per frame)."""
        todo = [int(i) for i in indices if 0 <= int(i) < self._n and int(i) not in self.rendered]
        for s in range(0, len(todo), 8):
            chunk = todo[s:s + 8]
            for i, img in zip(chunk, self._render(chunk)):
                self.rendered[i] = img[..., ::-1].copy()

    def __getitem__(self, i: int) -> np.ndarray:
        i = int(i)
        if not 0 <= i < self._n:
            raise IndexError(i)
        if self._expected:
            todo, self._expected = self._expected, []
            self.prefetch(todo)
        if i not in self.rendered:
            self.rendered[i] = self._render([i])[0][..., ::-1].copy()
        return self.rendered[i]
