"""The training ablation's report: ``table.md`` / ``table.csv``, the reward targets and the reward
curves (``reward_curves.png``), from the finished runs under an ablation's OUT."""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.experiments.training_setting import ARM_LABELS, ARMS, FRAME_MODES, TrainingSetting

__all__ = ["kinematic_components"]


def kinematic_components(rows: Sequence[Mapping[str, Any]], questions: Mapping[str, Mapping[str, Any]]) -> dict:
    """Mean R_kin and its per-field scores (``dyn3d.rl.rewards``) of generated responses, and the
    parse rate of the answer letter and of the reasoning block."""
    from dyn3d.rl.parse import parse_response
    from dyn3d.rl.rewards import kinematic_reward
    from dyn3d.rl.rewards.truth import MotionTruth

    texts = [str(r.get("raw_response") or "") for r in rows]
    truths = [dict(questions[str(r["id"])]["motion_truth"]) for r in rows]
    parsed = parse_response(texts)
    reward, scores = kinematic_reward(parsed, MotionTruth.from_dicts(truths))
    out = {"r_kin": float(reward.mean()), "n": len(rows),
           "parse_rate": sum(r.get("predicted_answer") is not None for r in rows) / max(len(rows), 1),
           "reasoning_rate": float(parsed.has_reasoning.double().mean())}
    for f, s in scores.items():
        ok = s[~s.isnan()]
        out[f] = float(ok.mean()) if len(ok) else None
    return out


def _acc(rows: Sequence[Mapping[str, Any]]) -> list[float]:
    return [1.0 if r.get("is_correct") else 0.0 for r in rows]


def _param_count(model_dir: Path) -> int:
    from safetensors import safe_open

    n = 0
    with safe_open(str(model_dir / "model.safetensors"), framework="pt") as f:
        for k in f.keys():
            n += math.prod(f.get_slice(k).get_shape())
    return n


def _fmt(xs: Sequence[float]) -> str:
    """``mean ± sd`` in percent over seeds (sd omitted for one seed)."""
    m = 100 * statistics.fmean(xs)
    return f"{m:.1f} ± {100 * statistics.stdev(xs):.1f}" if len(xs) > 1 else f"{m:.1f}"


def _per_question(runs: Mapping[int, Sequence[Mapping[str, Any]]], keep: Callable[[Mapping[str, Any]], bool]) -> list[float]:
    """Correctness per question averaged over seeds (the unit of the bootstrap over questions)."""
    seeds = list(runs)
    ids = [str(r["id"]) for r in runs[seeds[0]] if keep(r)]
    by = {s: {str(r["id"]): (1.0 if r.get("is_correct") else 0.0) for r in runs[s]} for s in seeds}
    return [statistics.fmean(by[s][i] for s in seeds) for i in ids]


def _tables(out: Path, st: TrainingSetting, acc: Mapping[str, Any], gen: Mapping[str, Any],
            questions: Mapping[str, Mapping[str, Any]]) -> tuple[list[Any], list[str]]:
    from dyn3d.eval.intervals import bootstrap_ci, paired_bootstrap_diff
    from dyn3d.experiments.table_report import Table

    def dim(r: Mapping[str, Any]) -> str:
        return str(questions[str(r["id"])].get("dimension"))

    groups: list[tuple[str, Callable[[Mapping[str, Any]], bool]]] = [("overall", lambda r: True)]
    dims = sorted({str(q.get("dimension")) for q in questions.values() if str(q.get("type_id")) in st.types})
    groups += [(d, (lambda r, d=d: dim(r) == d)) for d in dims]
    cols = ["model", "frames", "n"] + [f"{g} (mean ± sd)" for g, _ in groups] + ["overall 95 % CI"]
    rows = []
    for name, modes in acc.items():
        label = ARM_LABELS.get(name, name)
        for m in FRAME_MODES:
            runs = modes[m]
            cells = []
            for _, keep in groups:
                per_seed = [statistics.fmean(_acc([r for r in rs if keep(r)]) or [float("nan")]) for rs in runs.values()]
                cells.append(_fmt(per_seed))
            pq = _per_question(runs, lambda r: True)
            lo, hi = bootstrap_ci(pq)
            rows.append([label, m, len(pq), *cells, f"[{100 * lo:.1f}, {100 * hi:.1f}]"])
    main = Table(f"Held-out accuracy (%), {len(st.seeds)} seeds per arm; protocol: trained arms `likelihood`, "
                 "baselines `generate` (they answer with a letter)", cols, rows)

    diffs = []
    prior = {str(r["id"]): (1.0 if r.get("is_correct") else 0.0) for r in acc["text-prior"]["real"][0]}
    targets: list[str] = []
    for arm in ARMS:
        real = _per_question(acc[arm]["real"], lambda r: True)
        ids = [str(r["id"]) for r in acc[arm]["real"][st.seeds[0]]]
        cells = []
        for other in ("swapped", "blank"):
            d, lo, hi = paired_bootstrap_diff(real, _per_question(acc[arm][other], lambda r: True))
            cells.append(f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]")
        d, lo, hi = paired_bootstrap_diff(real, [prior[i] for i in ids])
        cells.append(f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]")
        diffs.append([ARM_LABELS[arm], len(real), *cells])
    diff_t = Table("Differences in points (paired bootstrap over questions, 95 % CI; seeds averaged per question)",
                   ["model", "n", "real − swapped", "real − blank", "real − text-prior (real)"], diffs)

    kin_rows = []
    for arm in ARMS:
        comps = [kinematic_components(rs, questions) for rs in gen[arm].values()]
        accs = [statistics.fmean(_acc(rs)) for rs in gen[arm].values()]
        from dyn3d.spec import MOTION_FIELDS

        row = [ARM_LABELS[arm], comps[0]["n"], _fmt(accs), _fmt([c["parse_rate"] for c in comps]),
               _fmt([c["reasoning_rate"] for c in comps]),
               f"{statistics.fmean(c['r_kin'] for c in comps):+.3f}"]
        for f in MOTION_FIELDS:
            vals = [c[f] for c in comps if c[f] is not None]
            row.append(f"{statistics.fmean(vals):+.3f}" if vals else "–")
        kin_rows.append(row)
    from dyn3d.spec import MOTION_FIELDS

    kin_t = Table(f"Generate protocol with real frames: accuracy, parse rates and the truth line's R_kin (mean over "
                  f"the first {st.generate_seeds} seed(s); each field scored in [−1, 1] by dyn3d.rl.rewards)",
                  ["model", "n", "accuracy %", "letter parsed %", "reasoning parsed %", "R_kin", *MOTION_FIELDS],
                  kin_rows)

    # targets, exactly as measured
    k = ARMS[-1]
    real = _per_question(acc[k]["real"], lambda r: True)
    d, lo, hi = paired_bootstrap_diff(real, _per_question(acc[k]["swapped"], lambda r: True))
    ok = d >= 0.03 and lo > 0
    targets.append(f"- real − swapped for Kinematic-GSPO ≥ 3 points with CI > 0: {100 * d:+.1f} "
                   f"[{100 * lo:+.1f}, {100 * hi:+.1f}] → **{'met' if ok else 'not met'}**")
    ids = [str(r["id"]) for r in acc[k]["real"][st.seeds[0]]]
    d, lo, hi = paired_bootstrap_diff(real, [prior[i] for i in ids])
    targets.append(f"- Kinematic-GSPO (real) − text-prior: {100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] → "
                   f"**{'met' if lo > 0 else 'not met'}**")
    targets.extend(_reward_targets(out, st))
    d, lo, hi = paired_bootstrap_diff(real, _per_question(acc["base_gspo"]["real"], lambda r: True))
    targets.append(f"- (d) Kinematic-GSPO − (c) Base GSPO, real frames: {100 * d:+.1f} [{100 * lo:+.1f}, "
                   f"{100 * hi:+.1f}] points")
    return [main, diff_t, kin_t], targets


def _metric_rows(out: Path, seed: int, arm: str) -> list[dict[str, Any]]:
    from dyn3d.rl.tracking import read_metrics

    p = out / "runs" / f"seed_{seed}" / arm / "logs" / "metrics.jsonl"
    return [r for r in read_metrics(p) if "reward" in r] if p.is_file() else []


def _fifths(rewards: Sequence[float]) -> tuple[float, float]:
    """Mean reward over the first and over the last fifth of the steps (at least one step each)."""
    k = max(1, len(rewards) // 5)
    return statistics.fmean(rewards[:k]), statistics.fmean(rewards[-k:])


def _reward_targets(out: Path, st: TrainingSetting) -> list[str]:
    lines = []
    for arm in ("base_gspo", "kinematic_gspo"):
        rises = []
        for seed in st.seeds:
            rw = [float(r["reward"]) for r in _metric_rows(out, seed, arm)]
            if rw:
                first, last = _fifths(rw)
                rises.append((seed, first, last))
        if not rises:
            continue
        mean_rise = statistics.fmean(last - first for _, first, last in rises)
        per = "; ".join(f"seed {s}: {f:+.3f} → {la:+.3f}" for s, f, la in rises)
        verdict = ("**met**" if mean_rise >= 0.1 else "**not met**") if arm == "kinematic_gspo" else "(reference)"
        lines.append(f"- {ARM_LABELS[arm]} GSPO reward, last fifth − first fifth of the steps ≥ 0.1: "
                     f"{mean_rise:+.3f} (mean over seeds; {per}) → {verdict}")
    return lines


def _reward_curves(out: Path, st: TrainingSetting) -> Path | None:
    from dyn3d.plots import plot_reward_curves

    series = {}
    for arm in ("base_gspo", "kinematic_gspo"):
        for seed in st.seeds:
            rows = _metric_rows(out, seed, arm)
            if rows:
                series[f"{ARM_LABELS[arm]}, seed {seed}"] = ([int(r["step"]) for r in rows],
                                                            [float(r["reward"]) for r in rows])
    if not series:
        return None
    return plot_reward_curves(series, out / "reward_curves.png",
                              title=f"GSPO reward R per step ({st.name})")
