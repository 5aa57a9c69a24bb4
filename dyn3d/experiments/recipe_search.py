"""Choosing the Kinematic-GSPO recipe on validation rooms, before any held-out number (issue 20 §3).

The candidates (:data:`CANDIDATES`) are written down, in this file and in docs/benchmarks.md,
before any of them runs. Each is ``cpu-kinematic-v1`` with a few fields changed. Every candidate
trains seed 1 on the training rooms (seeds ``0 .. train_rooms-1``, the ablation's) and is scored on
**validation rooms** (seeds from :data:`VALIDATION_SEED`, disjoint from both the training rooms and
the held-out rooms of ``heldout_seed``) by the accuracy of its Kinematic-GSPO model under the
paper's ``generate`` protocol (the letter of a greedy response), beside its own SFT start. The best
becomes ``cpu-kinematic-v2``; only then does the training ablation run it on the held-out rooms.

Candidates that share an SFT stage (same SFT fields) share its model, so the search trains each
distinct SFT once. Output layout under ``out``::

    data/train/, data/val/                the two builds (the ablation's build_args)
    rows/                                 sft.jsonl, rl.jsonl (the ablation's training rows)
    sft/<key>/                            one SFT run per distinct SFT stage
    gspo/<candidate>/                     the candidate's Kinematic-GSPO run (λ = 0.1)
    results/<sft key or candidate>/       generate-protocol evaluations on the validation rooms
    search.md, search.json                the scores, best first, and the choice

``python -m dyn3d.experiments.recipe_search --out OUT [--candidates a,b] [--jobs 2]`` runs it
(resumable: finished models and answers are kept). Several processes may each run a disjoint
subset of the candidates into the same OUT; ``--report`` then writes the table.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import statistics
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from dyn3d.experiments.training_ablation import (
    TrainingSetting,
    _build,
    _build_model,
    evaluate_run,
    get_setting,
    hf_loader,
    kinematic_components,
    train_gspo,
    train_sft,
    training_rows,
    write_rows,
)
from dyn3d.experiments.training_setting import SETTING_V1
from dyn3d.io.atomic import atomic_write_json, atomic_write_text
from dyn3d.spec import KINEMATIC_REWARD_WEIGHT

__all__ = ["VALIDATION_SEED", "CANDIDATES", "candidate", "sft_key", "run_candidates", "write_report", "main"]

#: First seed of the validation rooms (training rooms: 0..15; held-out rooms: 1000..1005).
VALIDATION_SEED = 2000

#: Registered before any of them ran (2026-12-23, session 6). Each changes only the named fields of
#: ``cpu-kinematic-v1``: the SFT length (600 or 1,200 steps), the GSPO learning rate (2e-4 or 1e-3),
#: its steps (30 or 60) and β (0 or 0.04). Why these: the toy reward learns at 1e-3 and stalls at
#: lower rates; 30 steps of 16 responses leave the step reward's noise as large as the target rise;
#: a longer SFT may bind answer texts to letters, which the ``generate`` protocol needs; β keeps a
#: longer, faster run near its start (v1-long drifted at β = 0).
CANDIDATES: dict[str, dict[str, Any]] = {
    "c1-v1": {},
    "c2-lr1e-3-60": {"gspo_lr": 1e-3, "gspo_steps": 60},
    "c3-lr1e-3-60-beta": {"gspo_lr": 1e-3, "gspo_steps": 60, "gspo_beta": 0.04},
    "c4-sft1200": {"sft_steps": 1200},
    "c5-sft1200-lr1e-3-60": {"sft_steps": 1200, "gspo_lr": 1e-3, "gspo_steps": 60},
    "c6-sft1200-lr1e-3-60-beta": {"sft_steps": 1200, "gspo_lr": 1e-3, "gspo_steps": 60, "gspo_beta": 0.04},
    # round 2, registered at 16:27 UTC, after round 1's c1 had scored (SFT start 24.3 %, c1 23.7 %) and
    # before c7/c8 ran: c1's SFT start writes the right answer *text* first in 96 of 177 validation
    # answers (54 %) but the letter it writes matches its own text in 38 of 173 (chance), so the scan
    # layout (training_rows.RESPONSE_LAYOUTS) binds text to letter; its responses are longer (95th
    # percentile 241 tokens), hence 288 new tokens
    "c7-scan": {"response_layout": "scan", "gspo_max_new_tokens": 288, "eval_max_new_tokens": 288},
    "c8-scan-lr1e-3-60": {"response_layout": "scan", "gspo_max_new_tokens": 288, "eval_max_new_tokens": 288,
                          "gspo_lr": 1e-3, "gspo_steps": 60},
    # round 3, registered at 19:35 UTC in session 7 (commit cb0a162), before it ran at 19:50: c7 (v2) with 8 prompts x 8
    # responses per step instead of 4 x 4. With 16 responses a step's mean reward is as noisy as the
    # rise looked for, and many 4-response groups have equal rewards (zero advantage); 64 responses
    # in groups of 8 quarter the noise and make a group with some spread likelier. It shares c7's SFT.
    "c9-scan-8x8": {"response_layout": "scan", "gspo_max_new_tokens": 288, "eval_max_new_tokens": 288,
                    "gspo_prompts": 8, "gspo_generations": 8},
}
#: The SFT fields: candidates equal in all of them share one SFT model.
_SFT_FIELDS = ("train_rooms", "arch", "text_config", "vision_config", "option_orders", "sft_steps", "sft_batch",
               "sft_lr", "types", "width", "height", "fps", "trajectory_frames", "room_gaussians", "profile")


def candidate(name: str, base: str = SETTING_V1) -> TrainingSetting:
    """The setting of candidate ``name`` (one seed: the search trains seed 1 only).

    Example:
        >>> candidate("c2-lr1e-3-60").gspo_lr, candidate("c2-lr1e-3-60").seeds
        (0.001, (1,))
    """
    if name not in CANDIDATES:
        raise ValueError(f"unknown candidate {name!r}; registered: {', '.join(CANDIDATES)}")
    return replace(get_setting(base, **CANDIDATES[name]), name=name, seeds=(1,))


def sft_key(st: TrainingSetting) -> str:
    """A short name of the SFT stage of ``st`` (equal for candidates that share it).

    Example:
        >>> sft_key(candidate("c1-v1")) == sft_key(candidate("c2-lr1e-3-60")) != sft_key(candidate("c4-sft1200"))
        True
    """
    d = st.to_dict()
    fields = {k: d[k] for k in _SFT_FIELDS}
    if st.response_layout != "text_first":  # v1's layout keeps the keys of round 1
        fields["response_layout"] = st.response_layout
    blob = json.dumps(fields, sort_keys=True, default=list)
    layout = "" if st.response_layout == "text_first" else f"-{st.response_layout}"
    return f"sft{st.sft_steps}{layout}-{hashlib.sha256(blob.encode()).hexdigest()[:8]}"


def _data(out: Path, st: TrainingSetting, progress: bool) -> tuple[Path, Path, Path]:
    train = _build(out / "data" / "train", st, st.train_rooms, 0, progress)
    val = _build(out / "data" / "val", st, st.eval_rooms, VALIDATION_SEED, progress)
    rows = out / "rows"
    if not (rows / "rl.jsonl").is_file():
        sft, rl = training_rows(train, st)
        write_rows(rows / "sft.jsonl", sft)
        write_rows(rows / "rl.jsonl", rl)
    if st.response_layout != "text_first" and not (rows / st.response_layout / "sft.jsonl").is_file():
        # the RL rows do not depend on the layout (same prompts and truths): only the SFT targets
        write_rows(rows / st.response_layout / "sft.jsonl", training_rows(train, st)[0])
    return train, val, rows


def _evaluate(out: Path, val: Path, model: Path, name: str, st: TrainingSetting, progress: bool) -> dict[str, Any]:
    from dyn3d.io.jsonl import read_jsonl

    res = evaluate_run(val, hf_loader(model, st.eval_max_new_tokens), out / "results" / name / "generate_real",
                       st.types, "real", "generate", progress, name)
    questions = {str(q["id"]): q for q in read_jsonl(val / "questions.jsonl")}
    acc = [1.0 if r.get("is_correct") else 0.0 for r in res]
    return {"n": len(acc), "accuracy": 100 * statistics.fmean(acc) if acc else math.nan,
            "correct": [int(a) for a in acc], "ids": [str(r["id"]) for r in res],
            **{k: v for k, v in kinematic_components(res, questions).items() if k in ("parse_rate", "r_kin")}}


def run_candidates(out: str | Path, names: Sequence[str], *, progress: bool = False) -> dict[str, Any]:
    """Train and score ``names`` into ``out`` (resumable); returns ``{name: score dict}``."""
    out = Path(out)
    scores: dict[str, Any] = {}
    for name in names:
        st = candidate(name)
        train, val, rows = _data(out, st, progress)
        key = sft_key(st)
        untrained = _build_model(out / "untrained" / "seed_1", st, 1)
        sft_rows = rows / "sft.jsonl" if st.response_layout == "text_first" else rows / st.response_layout / "sft.jsonl"
        sft = train_sft(untrained, sft_rows, train, out / "sft" / key, st, 1, progress)
        sft_score = _evaluate(out, val, sft, key, st, progress)
        gspo = train_gspo(sft, rows / "rl.jsonl", train, out / "gspo" / name, st, 1, KINEMATIC_REWARD_WEIGHT,
                          progress)
        score = _evaluate(out, val, gspo, name, st, progress)
        rewards = [json.loads(x).get("reward") for x in
                   (out / "gspo" / name / "logs" / "metrics.jsonl").read_text().splitlines() if x.strip()]
        rewards = [r for r in rewards if r is not None]
        k = max(1, len(rewards) // 5)
        score.update({"sft": sft_key(st), "sft_accuracy": sft_score["accuracy"],
                      "sft_correct": sft_score["correct"], "changes": CANDIDATES[name],
                      "reward_rise": statistics.fmean(rewards[-k:]) - statistics.fmean(rewards[:k]) if rewards else None})
        atomic_write_json(out / "scores" / f"{name}.json", score)
        scores[name] = score
    return scores


def write_report(out: str | Path) -> Path:
    """``search.md`` / ``search.json`` from every finished candidate's score, best first (generate
    accuracy of Kinematic-GSPO on the validation rooms; ties: the larger gain over its SFT start)."""
    from dyn3d.eval.intervals import paired_bootstrap_diff

    out = Path(out)
    scores = {p.stem: json.loads(p.read_text()) for p in sorted((out / "scores").glob("*.json"))}
    if not scores:
        raise ValueError(f"{out / 'scores'}: no finished candidate")
    order = sorted(scores, key=lambda n: (-scores[n]["accuracy"], -(scores[n]["accuracy"] - scores[n]["sft_accuracy"])))
    lines = ["# Recipe search on the validation rooms (issue 20 §3)", "",
             f"Validation rooms: seeds {VALIDATION_SEED}+; `generate` protocol, real frames, seed 1; 95 % paired "
             "bootstrap CI over questions. Registered before they ran: `dyn3d/experiments/recipe_search.py`.", "",
             "| candidate | changes from v1 | n | SFT start | Kinematic-GSPO | gain (CI) | parse % | R_kin | reward rise |",
             "|---|---|---:|---:|---:|---|---:|---:|---:|"]
    for n in order:
        s = scores[n]
        _, lo, hi = (100 * v for v in paired_bootstrap_diff(s["correct"], s["sft_correct"]))
        ch = ", ".join(f"{k}={v}" for k, v in s["changes"].items()) or "(v1)"
        rise = "" if s.get("reward_rise") is None else f"{s['reward_rise']:+.3f}"
        lines.append(f"| {n} | {ch} | {s['n']} | {s['sft_accuracy']:.1f} | {s['accuracy']:.1f} | "
                     f"{s['accuracy'] - s['sft_accuracy']:+.1f} [{lo:+.1f}, {hi:+.1f}] | "
                     f"{100 * s['parse_rate']:.0f} | {s['r_kin']:+.3f} | {rise} |")
    lines += ["", f"Chosen: **{order[0]}** (highest Kinematic-GSPO accuracy).", ""]
    atomic_write_text(out / "search.md", "\n".join(lines))
    atomic_write_json(out / "search.json", {"order": order, "scores": {n: {k: v for k, v in s.items()
                      if k not in ("correct", "sft_correct", "ids")} for n, s in scores.items()}})
    return out / "search.md"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dyn3d.experiments.recipe_search", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="output folder (resumable)")
    p.add_argument("--candidates", default=",".join(CANDIDATES), help="comma-separated candidate names")
    p.add_argument("--report", action="store_true", help="only write search.md from finished candidates")
    p.add_argument("--progress", action="store_true")
    a = p.parse_args(argv)
    if not a.report:
        run_candidates(a.out, [c.strip() for c in a.candidates.split(",") if c.strip()], progress=a.progress)
    print(write_report(a.out))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
