"""Named build profiles: per-type caps, keep rates (traps included), trajectory speeds, answer balance.

``dyn3d bench build --profile NAME`` (``BuildConfig.profile``):

* ``paper`` (the default): the paper's proportions. Per-video caps of
  :data:`~dyn3d.bench.questions.base.DEFAULT_MAX_PER_VIDEO` and seeded keep rates fitted to the
  paper's counts (§4.3, Table 2): B17 on every video (835 of 835), B18 on 579 / 835, the rotation trap
  B4 on 147 / 167 rotation videos, the translation trap B5 on 21 / 167 translation videos, and each
  other kinematic type (B1, B2, B3, B6, B19) on (3,023 − 168) / (5 · 835) of the videos. Spatial types
  are kept whenever a question passes the filters (their count is set by the scenes' objects).
* ``balanced``: questions a blind model cannot answer from the text. Every type is kept when
  generated; fast / smooth / slow videos get per-scene frame counts drawn from overlapping ranges
  (:data:`BALANCED_FRAMES`), so a stated duration no longer names the trajectory type or its speed
  bin; and the merge drops questions (seeded) until no answer text holds more than 40 % of the
  questions that share a stem — one type's, except the displacement stem of B1 and the traps B4 / B5
  (:func:`balance_rows`; the prior's two keys, the exact stem and the stem with numbers masked, are
  both capped). ``stats.md`` says how many that cost.
* ``all``: every question that passes the filters, up to the caps (dyn3d's builds before profiles).

A keep rate draws ``seeded_rng(seed, scene, trajectory, type, ordinal, "keep").random() < rate``, so a
question's presence is a pure function of the seed and its id (shards agree).
"""

from __future__ import annotations

import hashlib
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from dyn3d.bench.questions.base import DEFAULT_MAX_PER_VIDEO
from dyn3d.bench.text_prior import mask_numbers, normalize_text, row_stem, split_scenes

__all__ = [
    "BALANCED_FRAMES",
    "DEFAULT_PROFILE",
    "PROFILES",
    "BuildProfile",
    "balance_rows",
    "get_profile",
    "scene_frames",
]

#: The paper's counts that the ``paper`` profile's keep rates come from (§4.3).
_PAPER_VIDEOS = 835
_PAPER_SCENES = 167
_PAPER_KINEMATIC = 3023
_PAPER_TRAPS = {"B4": 147, "B5": 21}
_PAPER_B18 = 579

#: Frame ranges (30 fps) of the balanced profile's smooth-path videos, drawn per scene: they overlap,
#: so 8–15 s may be any of the three, where the paper's 5 / 15 / 30 s name the type.
BALANCED_FRAMES: dict[str, tuple[int, int]] = {"fast": (120, 450), "smooth": (240, 660), "slow": (360, 900)}


@dataclass(frozen=True)
class BuildProfile:
    """Question proportions of a build.

    Attributes:
        name: the ``--profile`` name.
        description: one line for ``--help`` and ``stats.md``.
        max_per_video: most questions of each type per video.
        keep_rate: probability that a generated question of a type is kept (missing = 1).
        frames: per-scene frame-count ranges of trajectory types (None = the paper's fixed counts).
        max_answer_share: at merge, the largest share one answer text may hold among a type's
            questions with one stem (None = no balancing).
        min_group: stem groups smaller than this are left alone (a share of 2 questions says little).
    """

    name: str
    description: str
    max_per_video: Mapping[str, int] = field(default_factory=lambda: dict(DEFAULT_MAX_PER_VIDEO))
    keep_rate: Mapping[str, float] = field(default_factory=dict)
    frames: Mapping[str, tuple[int, int]] | None = None
    max_answer_share: float | None = None
    min_group: int = 5

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "max_per_video": dict(sorted(self.max_per_video.items())),
                "keep_rate": dict(sorted(self.keep_rate.items())),
                "frames": None if self.frames is None else {k: list(v) for k, v in sorted(self.frames.items())},
                "max_answer_share": self.max_answer_share, "min_group": self.min_group}


_KIN_RATE = round((_PAPER_KINEMATIC - sum(_PAPER_TRAPS.values())) / (5 * _PAPER_VIDEOS), 4)

PROFILES: dict[str, BuildProfile] = {
    "paper": BuildProfile(
        "paper", "the paper's proportions (Table 2, §4.3): its trap and trajectory-question rates",
        keep_rate={"B4": round(_PAPER_TRAPS["B4"] / _PAPER_SCENES, 4), "B5": round(_PAPER_TRAPS["B5"] / _PAPER_SCENES, 4),
                   "B18": round(_PAPER_B18 / _PAPER_VIDEOS, 4),
                   **{t: _KIN_RATE for t in ("B1", "B2", "B3", "B6", "B19")}},
    ),
    "balanced": BuildProfile(
        "balanced", "no answer text above 40 % of a stem's questions of one type; varied video durations",
        frames=BALANCED_FRAMES, max_answer_share=0.4,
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
    :func:`dyn3d.bench.text_prior.split_scenes` (the split of ``stats.md``'s held-out prior): the
    three smooth-path videos of a scene share one path, so their answers come in threes, and a cap on
    the whole set alone leaves a held-out half above it.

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
