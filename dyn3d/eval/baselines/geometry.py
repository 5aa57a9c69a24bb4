"""The geometry baseline: answers from monocular visual odometry on the keyframes.

What pixels alone can tell is answered — rotation amount (B3; with a failed pair the sum is a lower
bound, used only for an open-ended top bin), motion direction (B2), motion type (B17), trajectory
shape (B18), each only when at least half the pairs matched — and everything else (metric
distances, speeds, objects) is a seeded random guess, marked ``abstain`` in the response. The
baseline is the physical reference VLMs are measured against. The odometry itself is
:mod:`dyn3d.eval.baselines.visual_odometry`.
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from dyn3d.eval.baselines.visual_odometry import (
    SECTORS_8,
    VOResult,
    default_intrinsics,
    monocular_vo,
    sector_8,
)
from dyn3d.models.base import Query, stable_seed
from dyn3d.spec import LOOP_RATIO, OPTION_LETTERS, STRAIGHT_RATIO

__all__ = ["GeometryBaseline"]


def _direction_index(text: str) -> int | None:
    t = " ".join(re.sub(r"[^a-z]+", " ", text.lower().replace("back", "rear")).split())
    t = t.replace("forward", "front").replace("behind", "rear").replace("backward", "rear")
    t = t.replace(" ", "-")
    for i, name in sorted(enumerate(SECTORS_8), key=lambda kv: -len(kv[1])):
        if name in t:
            return i
    return None


_NUM = r"(\d+(?:\.\d+)?)"


def _bin_of(text: str) -> tuple[float, float] | None:
    """Numeric interval of a binned option text.

    Example:
        >>> _bin_of("15 degrees to under 360 degrees"), _bin_of("less than 15 degrees")
        ((15.0, 360.0), (-inf, 15.0))
        >>> _bin_of("600 degrees or more")
        (600.0, inf)
    """
    t = text.lower().replace("−", "-")
    nums = [float(x) for x in re.findall(_NUM, t)]
    if not nums:
        return None
    if len(nums) >= 2:  # "15 degrees to under 360 degrees", "15-360°"
        return (nums[0], nums[1])
    if re.search(r"less|under|below|fewer|<", t):
        return (-math.inf, nums[0])
    if re.search(r"more|over|above|greater|at least|>", t):
        return (nums[0], math.inf)
    return None


def _motion_label(text: str) -> str | None:
    t = text.lower()
    if "static" in t or "stationary" in t:
        return "static"
    if "rotat" in t and "translat" in t:
        return "mixed"
    if "rotat" in t:
        return "rotation"
    if "translat" in t:
        return "translation"
    return None


def _shape_label(text: str) -> str | None:
    t = text.lower()
    for key, label in (("place", "in place"), ("straight", "straight"), ("loop", "closed loop"),
                       ("circ", "closed loop"), ("curv", "curved")):
        if key in t:
            return label
    return None


class GeometryBaseline:
    """Answers B2, B3, B17 and B18 from monocular VO; a seeded guess elsewhere.

    Args:
        seed: seed of the abstention guesses (per question id).
        hfov_deg: assumed horizontal field of view when the metadata gives no intrinsics.
        types: which type ids map to which answerer (defaults follow benchmark.md §5).
    """

    name = "geometry"

    def __init__(
        self,
        seed: int = 0,
        hfov_deg: float = 60.0,
        types: Mapping[str, str] | None = None,
    ) -> None:
        self.seed = int(seed)
        self.hfov_deg = float(hfov_deg)
        self.types = dict(types or {"B2": "direction", "B3": "rotation", "B17": "motion", "B18": "shape"})
        self._cache: dict[tuple[str, ...], VOResult] = {}

    def _K(self, q: Query, frame: Path) -> np.ndarray:
        intr = (q.meta or {}).get("intrinsics") or q.row.get("intrinsics")
        meta = q.meta or {}
        if isinstance(intr, Mapping) and {"fx", "fy", "cx", "cy"} <= set(intr):
            K = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1]], float)
            # Frames may have been resized after rendering: rescale to the JPEG's size.
            import cv2

            img = cv2.imread(str(frame), cv2.IMREAD_GRAYSCALE)
            W = meta.get("width")
            if img is not None and W:
                s = img.shape[1] / float(W)
                K[:2] *= s
            return K
        import cv2

        img = cv2.imread(str(frame), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError(f"geometry baseline: cannot read frame {frame}")
        return default_intrinsics(img.shape[1], img.shape[0], self.hfov_deg)

    def estimate(self, q: Query) -> VOResult:
        """VO of the query's frames (cached per frame list)."""
        key = tuple(str(p) for p in q.frames)
        if key not in self._cache:
            K = self._K(q, q.frames[0]) if q.frames else None
            self._cache[key] = monocular_vo(list(q.frames), K)
        return self._cache[key]

    def _choose(self, q: Query, vo: VOResult, kind: str) -> tuple[int | None, str]:
        opts = list(q.options)
        if kind == "rotation":
            ang = vo.rotation_deg
            failed = len(vo.pairs) - vo.valid_pairs
            for i, o in enumerate(opts):
                b = _bin_of(o)
                # with failed pairs the sum is only a lower bound: usable in an open-ended top bin
                if b and b[0] <= ang < b[1] and (failed == 0 or b[1] == math.inf):
                    return i, f"rotation {ang:.1f} deg"
            if failed:
                return None, f"rotation at least {ang:.1f} deg ({failed} pairs failed)"
            return None, f"rotation {ang:.1f} deg (no bin)"
        if kind == "motion":
            want = ("mixed" if vo.rotates else "translation") if vo.translates else (
                "rotation" if vo.rotates else "static"
            )
            labels = [_motion_label(o) for o in opts]
            return (labels.index(want) if want in labels else None), f"motion {want}"
        if kind == "shape":
            if not vo.translates:
                want = "in place"
            else:
                ratio = float(np.linalg.norm(vo.displacement)) / max(vo.path_length, 1e-9)
                # no metric scale, so the loop rule has no minimum length (B18 needs L >= 2 m)
                want = "straight" if ratio >= STRAIGHT_RATIO else ("closed loop" if ratio < LOOP_RATIO else "curved")
            labels = [_shape_label(o) for o in opts]
            return (labels.index(want) if want in labels else None), f"shape {want}"
        if kind == "direction":
            if not vo.translates or np.linalg.norm(vo.displacement) < 1e-9:
                return None, "direction unknown (no translation)"
            est = sector_8(vo.displacement)
            idx = [_direction_index(o) for o in opts]
            cands = [(min((i - est) % 8, (est - i) % 8), j) for j, i in enumerate(idx) if i is not None]
            if not cands:
                return None, "direction unparsed options"
            return min(cands)[1], f"direction {SECTORS_8[est]}"
        return None, "abstain"

    def answer(self, queries: Sequence[Query]) -> list[str]:
        out = []
        for q in queries:
            kind = self.types.get(q.type_id)
            choice, note = None, "abstain"
            if kind is not None and len(q.frames) >= 2:
                vo = self.estimate(q)
                if 2 * vo.valid_pairs >= len(vo.pairs):
                    choice, note = self._choose(q, vo, kind)
                else:  # too few matched pairs to say anything
                    note = f"vo failed on {len(vo.pairs) - vo.valid_pairs} of {len(vo.pairs)} pairs"
            if choice is None:
                rng = random.Random(stable_seed("geometry", self.seed, q.id))
                choice = rng.randrange(len(q.options) or 4)
                note += "; abstain"
            out.append(f"{note.lower()}. Answer: {OPTION_LETTERS[choice]}")
        return out
