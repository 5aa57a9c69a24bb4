"""Merging the finished scenes of a build (shards included) into the benchmark's files.

:func:`merge` (``dyn3d bench merge``) reads every ``scenes/*/questions*.jsonl`` under ``out``, applies
the build profile's answer balance, and writes ``questions.jsonl``, ``extra_questions.jsonl``, one
pair per frame set that every scene has, ``stats.md`` and ``stats.json``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dyn3d.bench.profiles import DEFAULT_PROFILE, balance_rows, get_profile
from dyn3d.io.jsonl import read_jsonl, write_jsonl
from dyn3d.spec import DEFAULT_FRAME_SET

__all__ = ["merge"]

logger = logging.getLogger(__name__)


def _merged_profile(done: list[Path]) -> str:
    """The profile the finished scenes were built with (one for all; "paper" for older builds)."""
    names = set()
    for sdir in done:
        try:
            names.add(str(json.loads((sdir / "DONE.json").read_text(encoding="utf-8")).get("profile", DEFAULT_PROFILE)))
        except (OSError, json.JSONDecodeError):
            names.add(DEFAULT_PROFILE)
    if len(names) > 1:
        raise ValueError(f"scenes built with different --profile values {sorted(names)}: rebuild them with one")
    return names.pop() if names else DEFAULT_PROFILE


def _profile_balance(done: list[Path]) -> Callable[[list[dict[str, Any]]], tuple[list[dict[str, Any]], dict[str, int]]] | None:
    prof = get_profile(_merged_profile(done))
    if prof.max_answer_share is None:
        return None
    share, min_group = prof.max_answer_share, prof.min_group
    return lambda rows: balance_rows(rows, share, min_group=min_group, halves=True)  # type: ignore[return-value]


def _merge_frame_sets(out: Path, done: list[Path], rows: list[dict[str, Any]], extra: list[dict[str, Any]],
                      balance: Callable[[list[dict[str, Any]]], tuple[list[dict[str, Any]], dict[str, int]]] | None = None,
                      ) -> None:
    """``questions_<set>.jsonl`` / ``extra_questions_<set>.jsonl`` for every set that every finished
    scene has (a set missing in one scene would make its file silently smaller)."""
    per_scene = [{p.name[len("questions_"):-len(".jsonl")] for p in sdir.glob("questions_*.jsonl")} for sdir in done]
    common = set.intersection(*per_scene) if per_scene else set()
    partial = set.union(*per_scene) - common if per_scene else set()
    if partial:
        logger.warning("frame sets %s are missing in some scenes (built before per-set files?): not merged",
                       sorted(partial))
    write_jsonl(out / f"questions_{DEFAULT_FRAME_SET}.jsonl", rows)
    write_jsonl(out / f"extra_questions_{DEFAULT_FRAME_SET}.jsonl", extra)
    for name in sorted(common - {DEFAULT_FRAME_SET}):
        for stem in ("questions", "extra_questions"):
            got: list[dict[str, Any]] = []
            for sdir in done:
                f = sdir / f"{stem}_{name}.jsonl"
                if f.is_file():
                    got += read_jsonl(f)
            got.sort(key=lambda r: str(r["id"]))
            if balance is not None and stem == "questions":  # each set's own answers, balanced alike
                got = balance(got)[0]
            write_jsonl(out / f"{stem}_{name}.jsonl", got)


def _check_one_config(done: list[Path]) -> None:
    """Refuse scenes built with different settings (seed, k, sampler, resolution, ...): merged,
    their questions would score as one benchmark although they are not. Each ``DONE.json`` records
    the build's ``config_sha256``."""
    by: dict[str, list[str]] = {}
    for sdir in done:
        p = sdir / "DONE.json"
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{p}: not a readable DONE.json ({err})") from None
        digest = d.get("config_sha256") if isinstance(d, dict) else None
        if not isinstance(digest, str):
            raise ValueError(f"{p}: field 'config_sha256' = {digest!r}: expected the build's config digest")
        by.setdefault(digest, []).append(sdir.name)
    if len(by) > 1:
        parts = "; ".join(f"config_sha256 {k}: {', '.join(v[:3])}{' ...' if len(v) > 3 else ''}"
                          for k, v in sorted(by.items()))
        raise ValueError(
            f"{done[0].parent}: scenes built with different settings ({parts}); merge only the shards "
            "of one build (same seed, k, sampler, resolution, ...): rebuild the others with its options"
        )


def _skipped_types(done: list[Path]) -> dict[str, dict[str, list[str]]]:
    """``{type: {reason: [scene, ...]}}`` of the types finished scenes could not answer (captures)."""
    out: dict[str, dict[str, list[str]]] = {}
    for sdir in done:
        d = json.loads((sdir / "DONE.json").read_text(encoding="utf-8"))
        for t, why in (d.get("skipped_types") or {}).items():
            out.setdefault(str(t), {}).setdefault(str(why), []).append(sdir.name)
    return out


def merge(out: str | Path) -> dict[str, Any]:
    """Collect every finished scene under ``out/scenes`` into ``questions.jsonl`` (sorted by
    ``str(id)``), ``extra_questions.jsonl``, ``stats.md`` and ``stats.json``.

    Returns:
        The statistics dict. Raises ValueError when no scene is finished or ids collide.
    """
    from dyn3d.bench.stats import compute_stats, write_stats

    out = Path(out)
    done = sorted(p.parent for p in (out / "scenes").glob("*/DONE.json"))
    if not done:
        raise ValueError(f"{out}: no finished scene (no scenes/*/DONE.json)")
    _check_one_config(done)  # before anything is written
    rows: list[dict[str, Any]] = []
    extra: list[dict[str, Any]] = []
    for sdir in done:
        rows += read_jsonl(sdir / "questions.jsonl")
        if (sdir / "extra_questions.jsonl").is_file():
            extra += read_jsonl(sdir / "extra_questions.jsonl")
    for group in (rows, extra):
        group.sort(key=lambda r: str(r["id"]))
        ids = [str(r["id"]) for r in group]
        dup = {x for x in ids if ids.count(x) > 1} if len(set(ids)) != len(ids) else set()
        if dup:
            raise ValueError(f"{out}: duplicate question ids across scenes: {sorted(dup)[:5]}")
    balance = _profile_balance(done)
    info = None
    if balance is not None:
        before = len(rows)
        rows, dropped = balance(rows)
        info = {"max_answer_share": get_profile(_merged_profile(done)).max_answer_share, "before": before,
                "dropped": dropped, "dropped_total": before - len(rows)}
    write_jsonl(out / "questions.jsonl", rows)
    write_jsonl(out / "extra_questions.jsonl", extra)
    _merge_frame_sets(out, done, rows, extra, balance)
    stats = compute_stats(rows, extra_rows=extra)
    stats["profile"] = _merged_profile(done)
    if info is not None:
        stats["balance"] = info
    skipped = _skipped_types(done)
    if skipped:
        stats["skipped_types"] = skipped
    write_stats(stats, out)
    return stats


