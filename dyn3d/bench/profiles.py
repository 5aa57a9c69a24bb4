"""Named build profiles: per-type caps, keep rates (traps included), trajectory speeds, answer balance.

``dyn3d bench build --profile NAME`` (``BuildConfig.profile``):

* ``paper`` (the default): the paper's proportions. Its caps and keep rates are **fitted to the
  paper's published counts** (§4.3 / benchmark.md §7) on the question plan of 167 embedded scenes of
  the default mix (``dyn3d bench build --synthetic 167 --plan-only``, docs/benchmarks.md): they exist
  to reproduce the paper's shares, not to say anything of their own. The paper gives six counts —
  kinematic 3,023 (traps B4 147 and B5 21 included), spatial 11,626, trajectory 1,414 as B17 835
  and B18 579 — so there are six rates (:func:`paper_keep_rates`): B4 on 147 of the 167 rotation
  videos, B5 on 21 of the 167 translation videos, B17 on every video it is generated for, B18 on
  579 of the videos it is generated for, one rate for the five other kinematic types (B1, B2, B3,
  B6, B19) and one for the spatial types B7–B16, each the paper's count over the count the plan
  generates at the caps (:data:`PAPER_FIT_GENERATED`). The caps are 2 questions per video of every
  spatial type (:data:`PAPER_MAX_PER_VIDEO`; one each of B12–B15 in the defaults gave 69 % spatial
  instead of 72.4 %), one of every other type.
* ``balanced``: questions a blind model cannot answer from the text. Every type is kept when
  generated; fast / smooth / slow videos get per-scene frame counts drawn from overlapping ranges
  (:data:`BALANCED_FRAMES`), so a stated duration no longer names the trajectory type or its speed
  bin; the translation video looks, per scene, along one of the 8 sector centres relative to its
  motion (:data:`BALANCED_TRANSLATION_VIEWS_DEG`), so its B2 answer is not always "Front" (with the
  paper's forward-looking translation a blind prior ruled out the sectors no camera ever took:
  60 % on B2 in 12 scenes); and the merge drops questions (seeded) until no answer text holds more than 40 % of the
  questions that share a stem — one type's, except the displacement stem of B1 and the traps B4 / B5
  (:func:`balance_rows`; the prior's two keys, the exact stem and the stem with numbers masked, are
  both capped). ``stats.md`` says how many that cost.
* ``all``: every question that passes the filters, up to the default caps (dyn3d's builds before
  profiles).

A keep rate draws ``seeded_rng(seed, scene, trajectory, type, ordinal, "keep").random() < rate``, so a
question's presence is a pure function of the seed and its id (shards agree). The counts are
therefore binomial around the paper's: B5, 21 of 167, varies by about ±4 from seed to seed.
"""

from __future__ import annotations

import hashlib
import math
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from dyn3d.bench.questions.base import DEFAULT_MAX_PER_VIDEO
from dyn3d.bench.stem_prior import (
    mask_numbers,
    normalize_text,
    row_stem,
    split_scenes,
)

__all__ = [
    "BALANCED_FRAMES",
    "BALANCED_TRANSLATION_VIEWS_DEG",
    "DEFAULT_PROFILE",
    "PROFILES",
    "PAPER_COUNTS",
    "PAPER_FIT_GENERATED",
    "PAPER_MAX_PER_VIDEO",
    "BuildProfile",
    "balance_rows",
    "get_profile",
    "paper_keep_rates",
    "scene_frames",
    "scene_translation_view",
]

#: The paper's counts that the ``paper`` profile is fitted to (§4.3, benchmark.md §7): "kinematic"
#: is B1, B2, B3, B6 and B19 (3,023 less the 168 traps), "spatial" B7–B16.
PAPER_COUNTS: dict[str, int] = {"kinematic": 3023 - 147 - 21, "spatial": 11626, "B4": 147, "B5": 21,
                                "B17": 835, "B18": 579}
_KINEMATIC_TYPES = ("B1", "B2", "B3", "B6", "B19")
_SPATIAL_TYPES = tuple(f"B{i}" for i in range(7, 17))

#: Per-video caps of the ``paper`` profile: the defaults with every spatial type at 2.
PAPER_MAX_PER_VIDEO: dict[str, int] = {**DEFAULT_MAX_PER_VIDEO, **{t: 2 for t in _SPATIAL_TYPES}}

#: What the plan generates at :data:`PAPER_MAX_PER_VIDEO` without keep rates, on the 167 embedded
#: scenes (seeds 0–166) of the default mix, seed 0, 835 videos (measured 2026-12-16, B16 from mesh
#: depths; docs/benchmarks.md "Paper profile at the paper's scale"). Per type: B1 501, B2 596, B3 835,
#: B6 835, B19 835; B7 1,429, B8 1,145, B9 1,657, B10 567, B11 1,592, B12 1,364, B13 1,670,
#: B14 1,368, B15 390, B16 872; B4 167, B5 167, B17 835, B18 739.
PAPER_FIT_GENERATED: dict[str, int] = {"kinematic": 3602, "spatial": 12054, "B4": 167, "B5": 167,
                                       "B17": 835, "B18": 739}


def paper_keep_rates(generated: Mapping[str, int], counts: Mapping[str, int] = PAPER_COUNTS) -> dict[str, float]:
    """Per-type keep rates that turn the ``generated`` counts of a plan into the paper's ``counts``.

    ``generated`` has the keys of :data:`PAPER_COUNTS`: "kinematic" (B1, B2, B3, B6, B19 together),
    "spatial" (B7–B16 together), "B4", "B5", "B17", "B18" — e.g. the ``by_type`` counts of a plan with
    the profile's caps and no rates. A rate is ``min(1, count / generated)`` (4 decimals); a group the
    plan never generates keeps rate 1. Refit with this on your own scenes' plan when they are not
    the embedded mix.

    Example:
        >>> r = paper_keep_rates(PAPER_FIT_GENERATED)
        >>> r["B4"], r["B5"], r["B18"], r["B1"] == r["B19"], r["B7"]
        (0.8802, 0.1257, 0.7835, True, 0.9645)
    """
    rate = {k: round(min(1.0, counts[k] / generated[k]), 4) if generated.get(k) else 1.0 for k in counts}
    out = {t: rate["kinematic"] for t in _KINEMATIC_TYPES}
    out.update({t: rate["spatial"] for t in _SPATIAL_TYPES})
    out.update({t: rate[t] for t in ("B4", "B5", "B17", "B18")})
    return {t: v for t, v in out.items() if v < 1.0}


#: Frame ranges (30 fps) of the balanced profile's smooth-path videos, drawn per scene: they overlap,
#: so 8–15 s may be any of the three, where the paper's 5 / 15 / 30 s name the type.
BALANCED_FRAMES: dict[str, tuple[int, int]] = {"fast": (120, 450), "smooth": (240, 660), "slow": (360, 900)}

#: View headings of the balanced profile's translation video relative to its motion (degrees,
#: counter-clockwise from above), one drawn per scene: the 8 sector centres, so B2's answer is any
#: sector with equal chance and lies 22.5° from every sector edge.
BALANCED_TRANSLATION_VIEWS_DEG: tuple[float, ...] = tuple(45.0 * i for i in range(8))


@dataclass(frozen=True)
class BuildProfile:
    """Question proportions of a build.

    Attributes:
        name: the ``--profile`` name.
        description: one line for ``--help`` and ``stats.md``.
        max_per_video: most questions of each type per video.
        keep_rate: probability that a generated question of a type is kept (missing = 1).
        frames: per-scene frame-count ranges of trajectory types (None = the paper's fixed counts).
        translation_views_deg: view headings of the translation video relative to its motion, one
            drawn per scene (None = looking where it goes, the paper's).
        max_answer_share: at merge, the largest share one answer text may hold among a type's
            questions with one stem (None = no balancing).
        min_group: stem groups smaller than this are left alone (a share of 2 questions says little).
    """

    name: str
    description: str
    max_per_video: Mapping[str, int] = field(default_factory=lambda: dict(DEFAULT_MAX_PER_VIDEO))
    keep_rate: Mapping[str, float] = field(default_factory=dict)
    frames: Mapping[str, tuple[int, int]] | None = None
    translation_views_deg: tuple[float, ...] | None = None
    max_answer_share: float | None = None
    min_group: int = 5

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "max_per_video": dict(sorted(self.max_per_video.items())),
                "keep_rate": dict(sorted(self.keep_rate.items())),
                "frames": None if self.frames is None else {k: list(v) for k, v in sorted(self.frames.items())},
                "translation_views_deg": None if self.translation_views_deg is None
                else list(self.translation_views_deg),
                "max_answer_share": self.max_answer_share, "min_group": self.min_group}


PROFILES: dict[str, BuildProfile] = {
    "paper": BuildProfile(
        "paper", "the paper's proportions (Table 2, §4.3): caps and keep rates fitted to its counts",
        max_per_video=PAPER_MAX_PER_VIDEO, keep_rate=paper_keep_rates(PAPER_FIT_GENERATED),
    ),
    "balanced": BuildProfile(
        "balanced", "no answer text above 40 % of a stem's questions of one type; varied video durations and translation views",
        frames=BALANCED_FRAMES, translation_views_deg=BALANCED_TRANSLATION_VIEWS_DEG, max_answer_share=0.4,
    ),
    "all": BuildProfile("all", "every question that passes the filters, up to the caps (dyn3d before profiles)"),
}
DEFAULT_PROFILE = "paper"


def get_profile(name: str | BuildProfile) -> BuildProfile:
    """The profile called ``name``.

    Raises:
        ValueError: unknown name (one line naming the known ones).

    Example:
        >>> get_profile("paper").keep_rate["B4"]
        0.8802
        >>> get_profile("fair")
        Traceback (most recent call last):
        ...
        ValueError: --profile: unknown profile 'fair' (known: paper, balanced, all)
    """
    if isinstance(name, BuildProfile):
        return name
    if name not in PROFILES:
        raise ValueError(f"--profile: unknown profile {name!r} (known: {', '.join(PROFILES)})")
    return PROFILES[name]


def scene_frames(profile: BuildProfile, scene_id: str, seed: int = 0) -> dict[str, int] | None:
    """Per-scene frame counts of ``profile.frames`` (None when the profile keeps the paper's).

    Example:
        >>> f = scene_frames(get_profile("balanced"), "scene_a")
        >>> 120 <= f["fast"] <= 450 and f == scene_frames(get_profile("balanced"), "scene_a")
        True
    """
    if not profile.frames:
        return None
    out = {}
    for name, (lo, hi) in sorted(profile.frames.items()):
        h = int.from_bytes(hashlib.sha256(f"{seed}|{scene_id}|{name}|frames".encode()).digest()[:8], "little")
        out[name] = lo + h % (hi - lo + 1)
    return out


def scene_translation_view(profile: BuildProfile, scene_id: str, seed: int = 0) -> float:
    """The translation video's view heading relative to its motion in ``scene_id`` (radians; 0.0
    when the profile keeps the paper's forward view).

    Example:
        >>> scene_translation_view(get_profile("paper"), "scene_a")
        0.0
        >>> import math
        >>> v = scene_translation_view(get_profile("balanced"), "scene_a")
        >>> round(math.degrees(v)) % 45 == 0 and v == scene_translation_view(get_profile("balanced"), "scene_a")
        True
    """
    views = profile.translation_views_deg
    if not views:
        return 0.0
    h = int.from_bytes(hashlib.sha256(f"{seed}|{scene_id}|translation|view".encode()).digest()[:8], "little")
    return math.radians(float(views[h % len(views)]))


def _drop_key(row: Mapping[str, Any], seed: int) -> str:
    return hashlib.sha256(f"{seed}|{row['id']}|balance".encode()).hexdigest()


def balance_rows(
    rows: Sequence[Mapping[str, Any]], max_share: float, *, min_group: int = 5, seed: int = 0,
    halves: bool = False,
) -> tuple[list[Mapping[str, Any]], dict[str, int]]:
    """Drop questions until, within every stem group of at least ``min_group`` questions, no answer
    text holds more than ``max_share`` of them; both keys of the text prior are capped in turn (the
    exact normalised stem, then the stem with numbers masked), repeated until stable.

    A group is what the prior sees: one stem. Every type has stems of its own except B1 and the
    traps B4 / B5, which share the displacement stem (so the traps, whose answer is fixed by the
    trajectory, stay: the text cannot tell them from B1).

    With ``halves`` the cap also holds within each half of the scenes of
    :func:`dyn3d.bench.stem_prior.split_scenes` (the split of ``stats.md``'s held-out prior): the
    three smooth-path videos of a scene share one path, so their answers come in threes, and a cap on
    the whole set alone leaves a held-out half above it. A cap on answer shares does not bound the
    prior everywhere: it picks the most frequent answer among the options *shown*, so distractors
    that are never an answer are ruled out from the text (B2 on ``--synthetic 12``: 40 % "Front",
    60 % for the prior; docs/benchmarks.md).

    Which questions go is seeded (SHA-256 of ``"{seed}|{id}|balance"``, largest first). A group with
    one answer text only is dropped whole: every one of its questions is answerable from the text.

    Returns:
        (kept rows in input order, dropped count per type).

    Example:
        >>> rows = [{"id": i, "type_id": "B17", "question": "How?", "options": [], "answer_text": a}
        ...         for i, a in enumerate("aaaaaabbcc")]
        >>> kept, dropped = balance_rows(rows, 0.4)
        >>> Counter(r["answer_text"] for r in kept), dropped
        (Counter({'a': 2, 'b': 2, 'c': 2}), {'B17': 4})
    """
    keep = {id(r): True for r in rows}
    stems = (lambda r: normalize_text(row_stem(r)), lambda r: mask_numbers(normalize_text(row_stem(r))))
    keys: list[Any] = list(stems)
    fit: set[str] = set()
    if halves:
        fit = set(split_scenes(str(r["scene_id"]) for r in rows)[0])
        keys += [lambda r, f=f: (str(r["scene_id"]) in fit, f(r)) for f in stems]
    changed = True
    while changed:
        changed = False
        for keyf in keys:
            groups: dict[Any, list[Mapping[str, Any]]] = defaultdict(list)
            for r in rows:
                if keep[id(r)]:
                    groups[keyf(r)].append(r)
            for group in groups.values():
                if len(group) < min_group:
                    continue
                counts = Counter(normalize_text(str(r["answer_text"])) for r in group)
                top, c = counts.most_common(1)[0]
                rest = len(group) - c
                allowed = int(max_share * rest / (1.0 - max_share) + 1e-9) if rest else 0
                if c <= allowed:
                    continue
                victims = sorted((r for r in group if normalize_text(str(r["answer_text"])) == top),
                                 key=lambda r: _drop_key(r, seed))[: c - allowed]
                for r in victims:
                    keep[id(r)] = False
                changed = True
    kept = [r for r in rows if keep[id(r)]]
    dropped = Counter(str(r["type_id"]) for r in rows if not keep[id(r)])
    return kept, dict(sorted(dropped.items()))
