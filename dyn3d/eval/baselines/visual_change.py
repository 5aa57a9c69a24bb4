"""The visual-change baseline: kinematic and trajectory answers from image change alone.

This is the shortcut the paper says VLMs take ("Kinematic Collapse"): reading *how much the picture
changes* as *how much the camera moved*. For each question it measures, on the keyframes the model
is shown, two features of change between consecutive frames (grey images downscaled to
:data:`FEATURE_SIDE` px on the long side):

* ``flow`` -- mean Farneback dense optical-flow magnitude (px at the downscaled size);
* ``photo`` -- mean absolute grey-level difference (0–255).

Fitting (on the training questions' own frames and gold answer texts; :meth:`VisualChangeBaseline.fit`):
for each masked question stem (:func:`~dyn3d.eval.baselines.text_prior.mask_numbers`) of the
kinematic and trajectory types B1–B6, B17–B19, and for each answer text seen for it, the median of
``log(feature + eps)``. Per stem the feature (flow or photo) whose nearest-median rule is right
more often on the training questions is kept. At test time the option whose median is nearest to
the question's log-feature wins -- that is, thresholds at the midpoints between medians, fitted on
the training rooms. A stem it has no medians for (other types, unseen answers) falls back to the
text prior fitted on the same file.

What it reads: in training, the question text, the gold answer, the frames and -- only to decide
which stems to model -- the training rows' type labels; at test time only the prompt, the options
and the frames (never ``type_id``, ``trajectory_name``, ``is_trap`` or other metadata). Features are
cached per sequence of frame files, i.e. per (scene, video, frame set) under the real frames.

Whether it falls for the rotation trap B4 is measured, not assumed (docs/evaluation.md).
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.bench.questions.base import DIMENSIONS as _DIMENSION_OF_TYPE
from dyn3d.eval.answer_parser import split_question
from dyn3d.eval.baselines.reference import normalize_option_text
from dyn3d.eval.baselines.text_prior import (
    TextPriorBaseline,
    gold_text,
    mask_numbers,
    normalize_stem,
    prompt_stem,
)
from dyn3d.eval.prompt import frame_paths
from dyn3d.io.jsonl import iter_jsonl
from dyn3d.models.base import Query
from dyn3d.spec import DEFAULT_FRAME_SET, OPTION_LETTERS

__all__ = ["VisualChangeBaseline", "VISUAL_TYPES", "FEATURES", "change_features", "FEATURE_SIDE"]

#: The types it answers from image change: every kinematic and trajectory type of benchmark.md §5.
VISUAL_TYPES: tuple[str, ...] = tuple(
    t for t, d in _DIMENSION_OF_TYPE.items() if d in ("kinematic", "trajectory")
)
FEATURES: tuple[str, ...] = ("flow", "photo")
#: Long side (px) the keyframes are downscaled to before measuring change (fast, and the same scale
#: for every render resolution).
FEATURE_SIDE = 64
_EPS = 1e-3


def _grey(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"visual-change: cannot read image {path}")
    h, w = img.shape
    s = FEATURE_SIDE / max(h, w)
    if s < 1:
        img = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return img


def change_features(frames: Sequence[str | Path]) -> dict[str, float]:
    """``{"flow": mean Farneback magnitude, "photo": mean |Δ grey|}`` over consecutive frame pairs.

    One frame gives zeros (no change is visible).

    Example:
        >>> import tempfile, cv2, numpy as np
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = cv2.imwrite(str(d / "a.png"), np.full((32, 48), 100, np.uint8))
        >>> _ = cv2.imwrite(str(d / "b.png"), np.full((32, 48), 110, np.uint8))
        >>> change_features([d / "a.png", d / "b.png"])["photo"]
        10.0
    """
    import cv2

    imgs = [_grey(Path(p)) for p in frames]
    flows, photos = [], []
    for a, b in zip(imgs, imgs[1:]):
        if a.shape != b.shape:
            b = cv2.resize(b, (a.shape[1], a.shape[0]), interpolation=cv2.INTER_AREA)
        flow = cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 9, 3, 5, 1.1, 0)
        flows.append(float(np.linalg.norm(flow, axis=-1).mean()))
        photos.append(float(np.abs(a.astype(np.float64) - b.astype(np.float64)).mean()))
    return {"flow": float(np.mean(flows)) if flows else 0.0, "photo": float(np.mean(photos)) if photos else 0.0}


def _log(x: float) -> float:
    return math.log(x + _EPS)


class VisualChangeBaseline:
    """Nearest-median answers from image change for B1–B6 and B17–B19; the text prior elsewhere.

    Args:
        training: ``(question stem, answer text, {"flow": f, "photo": p})`` triples of the
            kinematic and trajectory training questions.
        fallback: the text prior for every other question.

    Example:
        >>> fb = TextPriorBaseline([("Q?", "a")])
        >>> vc = VisualChangeBaseline([("How far?", "far", {"flow": 4.0, "photo": 20.0}),
        ...                            ("How far?", "near", {"flow": 0.1, "photo": 1.0})], fb)
        >>> vc.choose("How far?", ["near", "far"], {"flow": 3.0, "photo": 15.0})
        1
    """

    name = "visual-change"

    def __init__(
        self,
        training: Iterable[tuple[str, str, Mapping[str, float]]],
        fallback: TextPriorBaseline,
    ) -> None:
        self.fallback = fallback
        samples: dict[str, list[tuple[str, dict[str, float]]]] = defaultdict(list)
        for stem, text, feats in training:
            logs = {k: _log(float(feats[k])) for k in FEATURES}
            samples[mask_numbers(normalize_stem(stem))].append((normalize_option_text(text), logs))
        #: per masked stem: ``{"feature": name, "medians": {answer text: median log-feature}}``
        self.models: dict[str, dict[str, Any]] = {}
        for key, rows in samples.items():
            best: dict[str, Any] | None = None
            for feat in FEATURES:
                by_text: dict[str, list[float]] = defaultdict(list)
                for text, logs in rows:
                    by_text[text].append(logs[feat])
                medians = {t: statistics.median(v) for t, v in by_text.items()}
                right = sum(self._nearest(medians, list(medians), logs[feat]) == text for text, logs in rows)
                if best is None or right > best["train_correct"]:
                    best = {"feature": feat, "medians": medians, "train_correct": right, "n": len(rows)}
            assert best is not None
            self.models[key] = best
        self.cache: dict[tuple[str, ...], dict[str, float]] = {}

    @staticmethod
    def _nearest(medians: Mapping[str, float], texts: Sequence[str], x: float) -> str | None:
        known = [t for t in texts if t in medians]
        if not known:
            return None
        # ties go to the first offered option, so the choice never depends on dict order
        return min(known, key=lambda t: abs(medians[t] - x))

    @classmethod
    def from_jsonl(
        cls,
        path: str | Path,
        *,
        data_root: str | Path | None = None,
        frames_root: str | Path | None = None,
        frame_set: str = DEFAULT_FRAME_SET,
        progress: bool = False,
        allow_overlap: bool = False,
    ) -> VisualChangeBaseline:
        """Fit on a training questions file and the frames of its videos.

        ``allow_overlap`` (``--model-arg allow_overlap=true``) turns :meth:`check_held_out`'s refusal
        to score a fitted question into a warning (a deliberate measurement on the fit set).

        Args:
            path: training questions (e.g. ``<bench>/questions_train.jsonl``).
            data_root: benchmark directory whose ``frames/`` holds the training frames (default: the
                file's folder; ``bench eval`` passes its ``--data``).
            frames_root: the frame directory itself (default ``<data_root>/frames``).
            frame_set: the frame set whose keyframes are measured (the eval's ``--frame-set``).

        Raises:
            ValueError: the file is missing or empty, has no kinematic/trajectory question, or one of
                them has no frames (the message names the file and line).
        """
        path = Path(path)
        root = Path(frames_root) if frames_root else Path(data_root or path.parent) / "frames"
        rows = list(iter_jsonl(path, what="visual-change: training split"))
        if not rows:
            raise ValueError(f"visual-change: {path} has no training question (empty file?)")
        fallback = TextPriorBaseline.from_jsonl(path, allow_overlap=allow_overlap)
        wanted = set(VISUAL_TYPES)
        feats_of: dict[tuple[str, ...], dict[str, float]] = {}
        triples = []
        todo = [(n, r) for n, r in rows if str(r.get("type_id") or r.get("type_name") or "") in wanted]
        if not todo:
            raise ValueError(
                f"visual-change: {path} has no question of the types it fits ({', '.join(VISUAL_TYPES)})"
            )
        it: Iterable[tuple[int, dict]] = todo
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(todo, desc="visual-change fit", unit="q")
        for n, row in it:
            text = gold_text(row)
            if text is None:
                continue
            try:
                frames = tuple(str(p) for p in frame_paths(root, row, frame_set))
            except ValueError as err:
                raise ValueError(f"visual-change: {path}:{n}: {err}") from err
            if not frames:
                raise ValueError(f"visual-change: {path}:{n}: question {row.get('id')!r} has no frames under {root}")
            if frames not in feats_of:
                feats_of[frames] = change_features(frames)
            triples.append((split_question(str(row.get("question", "")))[0], text, feats_of[frames]))
        vc = cls(triples, fallback)
        vc.cache.update(feats_of)
        return vc

    def check_held_out(self, rows: Sequence[Mapping[str, Any]], source: str) -> None:
        """Refuse to score questions it was fitted on (the fit file is its text-prior fallback's, so
        one :class:`~dyn3d.eval.baselines.text_prior.FitSet` check covers both); ``evaluate`` calls it."""
        fit = getattr(self.fallback, "fit", None)
        if fit is not None:
            fit.who = "visual-change"
            fit.check(rows, source)

    def features(self, q: Query) -> dict[str, float]:
        """The change features of the frames ``q`` shows (cached per frame sequence).

        Raises:
            ValueError: the question has no frames.
        """
        if not q.frames:
            raise ValueError(
                f"visual-change: question {q.id!r} has no frames; it measures change between the "
                "keyframes the model is shown (check the frames folder and the questions file)"
            )
        key = tuple(str(p) for p in q.frames)
        if key not in self.cache:
            self.cache[key] = change_features(q.frames)
        return self.cache[key]

    def choose(self, prompt: str, options: Sequence[str], feats: Mapping[str, float] | None) -> int | None:
        """The option index the nearest-median rule picks, or ``None`` when the stem is not modelled."""
        model = self.models.get(mask_numbers(normalize_stem(prompt_stem(prompt))))
        if model is None or feats is None:
            return None
        texts = [normalize_option_text(o) for o in options]
        pick = self._nearest(model["medians"], texts, _log(float(feats[model["feature"]])))
        return None if pick is None else texts.index(pick)

    def answer(self, queries: Sequence[Query]) -> list[str]:
        out = []
        for q in queries:
            key = mask_numbers(normalize_stem(prompt_stem(q.prompt)))
            idx = self.choose(q.prompt, q.options, self.features(q)) if key in self.models else None
            if idx is None:
                out.append(self.fallback.answer([q])[0])
            else:
                out.append(OPTION_LETTERS[idx])
        return out

    def describe(self) -> dict[str, Any]:
        """Per modelled stem: the feature kept, its medians and the training accuracy (for reports)."""
        return {
            k: {"feature": m["feature"], "medians": dict(m["medians"]), "train_accuracy": m["train_correct"] / m["n"],
                "n": m["n"]}
            for k, m in sorted(self.models.items())
        }

