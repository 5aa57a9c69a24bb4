"""The Kinematic Collapse report: its tables and the sentences computed from them.

:func:`collapse_report` turns the runner's result rows (:mod:`dyn3d.experiments.collapse`) into
the pooled / per-set / mean ± sd accuracy tables, the paired differences (``visual-change`` against
the priors and against its own swapped and blank frames), the answer texts on the stem B1, B4 and
B5 share, ``visual-change``'s fitted rules, the added models' tables, a bar chart, and a few
sentences, each computed from those numbers (nothing is assumed). The numbers come from
:mod:`dyn3d.experiments.collapse_cells`.

Example:
    >>> model_label("type-prior"), model_label("random"), SHARED_STEM
    ('type-prior [uses metadata (type_id)]', 'random', ('B1', 'B4', 'B5'))
"""

from __future__ import annotations

import statistics
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.experiments.collapse_cells import (
    accuracy_cell,
    accuracy_ci,
    diff_cell,
    mean_sd,
    of_type,
    paired_diff,
    pooled_rows,
    replicate_accuracy,
    replicate_t_cell,
    verdict,
)

__all__ = ["SHARED_STEM", "collapse_report", "model_label"]

#: The types asked on one stem with the same displacement options (B4 = rotation, B5 = translation).
SHARED_STEM: tuple[str, ...] = ("B1", "B4", "B5")
_LABEL = {"type-prior": "type-prior [uses metadata (type_id)]"}


def model_label(model: str) -> str:
    """A model's name in the tables: ``type-prior`` is flagged as reading metadata."""
    return _LABEL.get(model, model)


def _frame_modes(runs: Mapping[str, Any]) -> list[str]:
    """The frame modes of ``runs`` (every model of every set has the same ones)."""
    first = next(iter(runs.values()), {})
    return list(next(iter(first.values()), {}))


def collapse_report(out: Path, types: list[str], runs: Mapping[str, Any], questions: Mapping[str, Mapping[str, Any]],
                    visual_change: Callable[[], Any], replicates: Mapping[str, Any] | None = None,
                    ) -> tuple[list[Any], list[str], Path]:
    """The report's tables, its sentences and its bar chart (written to ``out/collapse.png``).

    Args:
        out: the run folder (the chart is written there).
        types: the evaluated types, in table order.
        runs: ``runs[set][model][frames]`` -> result rows; the models in table order (the baselines,
            then the added models, whose rows are merged over replicates), each with the same frame
            modes (``real``, ``swapped``, ``blank``).
        questions: ``questions[set][id]`` -> the question row (for the gold answer texts).
        visual_change: loads the ``visual-change`` baseline as fitted (for its fitted rules).
        replicates: ``replicates[set][model][frames][i]`` -> replicate ``i``'s rows of each added model.

    Returns:
        ``(tables, sentences, chart path)``, for :func:`dyn3d.experiments.table_report.write_report`.
    """
    from dyn3d.bench.questions.bins import BINS
    from dyn3d.eval.answer_parser import split_question
    from dyn3d.eval.baselines.text_prior import gold_text, mask_numbers, normalize_stem
    from dyn3d.experiments.table_report import Table
    from dyn3d.plots import plot_bars

    groups: list[str | None] = [*types, None]  # None = every question of the types
    gname = [*types, "all"]
    sets = list(runs)
    replicates = replicates or {}
    every = list(next(iter(runs.values()), {}))  # the runner's order: baselines, then added models
    extra = list(replicates[sets[0]]) if sets and replicates else []
    frame_modes = _frame_modes(runs)
    pooled = [[model_label(m), f, *(accuracy_cell(of_type(pooled_rows(runs, m, f), ty)) for ty in groups)]
              for m in every for f in frame_modes]
    t_pooled = Table(f"Pooled over the {len(sets)} held-out sets: accuracy % [95 % CI] (n questions) per type",
                     ["model", "frames", *gname], pooled)

    sd_rows = []
    for m in every:
        for f in frame_modes:
            cells = []
            for ty in groups:
                accs = [c[0] for c in (accuracy_ci(of_type(runs[s][m][f], ty)) for s in sets) if c is not None]
                cells.append(mean_sd(accs))
            sd_rows.append([model_label(m), f, *cells])
    t_sd = Table("Mean ± sd over the held-out sets of the per-set accuracy % (a set without a question of a type "
                 "is left out of that cell)", ["model", "frames", *gname], sd_rows)

    per_set = [[s, model_label(m), *(accuracy_cell(of_type(runs[s][m]["real"], ty)) for ty in groups)] for s in sets for m in every]
    t_set = Table("Per held-out set, real frames: accuracy % [95 % CI] (n)", ["set", "model", *gname], per_set)

    vc = {f: pooled_rows(runs, "visual-change", f) for f in frame_modes}
    tp, typ = pooled_rows(runs, "text-prior", "real"), pooled_rows(runs, "type-prior", "real")
    diffs = {}
    drows = []
    for ty in groups:
        key = ty or "all"
        diffs[key] = {"vc-tp": paired_diff(of_type(vc["real"], ty), of_type(tp, ty)),
                      "vc-type": paired_diff(of_type(vc["real"], ty), of_type(typ, ty)),
                      "real-swapped": paired_diff(of_type(vc["real"], ty), of_type(vc["swapped"], ty)),
                      "real-blank": paired_diff(of_type(vc["real"], ty), of_type(vc["blank"], ty))}
        drows.append([key, *(diff_cell(diffs[key][k]) for k in ("vc-tp", "vc-type", "real-swapped", "real-blank"))])
    t_diff = Table("Paired differences in points, pooled (paired bootstrap over questions, 95 % CI)",
                   ["type", "visual-change − text-prior (real)", "visual-change − type-prior [metadata] (real)",
                    "visual-change real − swapped", "visual-change real − blank"], drows)

    # what is answered on the one stem B1, B4 and B5 share (the displacement bins, smallest first)
    def texts_of(rows: Sequence[Mapping[str, Any]], gold: bool) -> Counter:
        if gold:
            return Counter(str(gold_text(dict(questions[_set_of(r, questions)][str(r["id"])]))) for r in rows)
        return Counter(str(r.get("predicted_text")) for r in rows)

    shared = [ty for ty in SHARED_STEM if ty in types]
    options = list(BINS["displacement_distance"].labels)
    arows = []
    answers: dict[tuple[str, str], Counter] = {}
    for ty in shared:
        answerers = [("gold answer", vc["real"], True), ("visual-change, real", vc["real"], False),
                     ("visual-change, swapped", vc["swapped"], False), ("text-prior", tp, False)]
        for m in extra:  # every replicate's answers
            for f in ("real", "swapped"):
                answerers.append((f"{m}, {f}", [r for s in sets for rows in replicates[s][m][f] for r in rows], False))
        for who, rows, gold in answerers:
            sel = of_type(rows, ty)
            c = texts_of(sel, gold)
            answers[(ty, who)] = c
            n = sum(c.values())
            arows.append([ty, who, n, *(f"{100 * c[o] / n:.0f}" if n else "–" for o in options)])
    t_ans = Table("Answers on the stem B1, B4 and B5 share, pooled: % of the type's questions per answer text "
                  "(B4 = in-place rotation, whose gold answer is the smallest bin)", ["type", "answerer", "n", *options],
                  arows)

    model = visual_change()
    fits = [[k if len(k) <= 70 else k[:67] + "...", v["feature"], f"{100 * v['train_accuracy']:.0f}", v["n"],
             "; ".join(f"{t}: {m:+.2f}" for t, m in sorted(v["medians"].items(), key=lambda kv: kv[1]))]
            for k, v in model.describe().items()]
    t_fit = Table("visual-change as fitted on the training rooms: per masked stem, the change feature kept, its "
                  "training accuracy and the median log-feature per answer text (thresholds at the midpoints)",
                  ["stem", "feature", "train acc %", "n", "median log(feature) per answer"], fits)

    series: dict[str, list[float | None]] = {}
    errs: dict[str, list[tuple[float, float] | None]] = {}
    for name, m, f in [(model_label(m), m, "real") for m in every] + [("visual-change (swapped frames)",
                                                                   "visual-change", "swapped")]:
        cs = [accuracy_ci(of_type(pooled_rows(runs, m, f), ty)) for ty in groups]
        series[name] = [None if c is None else c[0] for c in cs]
        errs[name] = [None if c is None else (c[1], c[2]) for c in cs]
    plot = plot_bars(gname, series, out / "collapse.png", errors=errs,
                     title="Held-out accuracy per type (pooled), 95 % bootstrap CI; real frames unless named",
                     chance=None)

    # the fitted rule of the shared stem (its key as visual-change computes it from a held-out question)
    shared_fit = None
    for qs in questions.values():
        q = next((q for q in qs.values() if str(q.get("type_id")) in shared), None)
        if q is not None:
            shared_fit = model.describe().get(mask_numbers(normalize_stem(split_question(str(q["question"]))[0])))
            break
    findings = _findings(runs, types, diffs, answers, options, sets, shared_fit)
    tables = [t_pooled, t_diff, t_ans, t_sd, t_set, t_fit]
    if extra:
        t_models, lines = _model_findings(runs, types, extra, replicates, answers, options, sets)
        tables[2:2] = t_models
        findings = findings[:-1] + lines + findings[-1:]
    return tables, findings, plot


def _set_of(row: Mapping[str, Any], questions: Mapping[str, Mapping[str, Any]]) -> str:
    for name, qs in questions.items():
        if str(row["id"]) in qs:
            return name
    raise KeyError(f"collapse: result row {row['id']!r} is in no held-out questions file")


def _findings(runs: Mapping[str, Any], types: list[str], diffs: Mapping[str, Mapping[str, Any]],
              answers: Mapping[tuple[str, str], Counter], options: list[str], sets: list[str],
              shared_fit: Mapping[str, Any] | None = None) -> list[str]:
    """A few sentences, each computed from the measured numbers (nothing is assumed)."""
    vc = {f: pooled_rows(runs, "visual-change", f) for f in _frame_modes(runs)}
    tp = pooled_rows(runs, "text-prior", "real")
    lines = []
    if "B1" in types and "B4" in types:
        lines.append(
            f"- **B4 against B1.** With real frames `visual-change` scores {accuracy_cell(of_type(vc['real'], 'B4'))} on the rotation "
            f"trap B4 against {accuracy_cell(of_type(vc['real'], 'B1'))} on B1; `text-prior` scores "
            f"{accuracy_cell(of_type(tp, 'B4'))} and {accuracy_cell(of_type(tp, 'B1'))}. visual-change − text-prior is "
            f"{diff_cell(diffs['B4']['vc-tp'])} points on B4 ({verdict(diffs['B4']['vc-tp'])}) and "
            f"{diff_cell(diffs['B1']['vc-tp'])} on B1 ({verdict(diffs['B1']['vc-tp'])}).")
        c, g = answers.get(("B4", "visual-change, real")), answers.get(("B4", "gold answer"))
        if c and g:
            (top, k), (gtop, gk) = c.most_common(1)[0], g.most_common(1)[0]
            n, gn = sum(c.values()), sum(g.values())
            small = options[0]
            lines.append(
                f"- **What it answers on B4.** The gold answer of B4 is '{gtop}' on {100 * gk / gn:.0f} % of the {gn} "
                f"questions; `visual-change` answers '{top}' on {100 * k / n:.0f} % of them, and a bin above "
                f"'{small}' on {100 * (n - c[small]) / n:.0f} % (each of those reads the rotation's image change as "
                "displacement).")
    if "B4" in types:
        d4 = diffs["B4"]["real-swapped"]
        text = (f"- **Where its B4 answers come from.** With swapped frames it scores {accuracy_cell(of_type(vc['swapped'], 'B4'))} "
                f"on B4 (real − swapped {diff_cell(d4)}: {verdict(d4)}), and with blank frames (no change at all) "
                f"{accuracy_cell(of_type(vc['blank'], 'B4'))} on B4 and {accuracy_cell(of_type(vc['blank'], 'B1'))} on B1.")
        if shared_fit:
            med = shared_fit["medians"]
            low = min(med, key=med.get)
            text += (f" On the stem B1, B4 and B5 share, the rule fitted on the training rooms (feature "
                     f"`{shared_fit['feature']}`) is right on {100 * shared_fit['train_accuracy']:.0f} % of its "
                     f"{shared_fit['n']} training questions; its median log-features span {min(med.values()):+.2f} to "
                     f"{max(med.values()):+.2f} and the lowest is '{low}', which is what the least image change is "
                     "mapped to.")
        lines.append(text)
    d = diffs["all"]["real-swapped"]
    lines.append(
        f"- **Does its answer follow the frames?** Over all {len(types)} types `visual-change` scores "
        f"{accuracy_cell(vc['real'])} with real frames, {accuracy_cell(vc['swapped'])} with swapped frames and {accuracy_cell(vc['blank'])} "
        f"with blank ones; real − swapped is {diff_cell(d)} points ({verdict(d)}).")
    moved = [m for m in ("random", "text-prior", "type-prior")
             if any((d := paired_diff(pooled_rows(runs, m, "real"), pooled_rows(runs, m, f))) is not None and d[0] != 0
                    for f in ("swapped", "blank"))]
    lines.append("- **Controls.** " + (f"{', '.join(moved)} changed with the frames, which a blind model must not."
                                       if moved else "`random`, `text-prior` and `type-prior` ignore the frames: "
                                       "their accuracy is the same with real, swapped and blank frames."))
    if "B4" in types and len(sets) > 1:
        accs = [c[0] for c in (accuracy_ci(of_type(runs[s]["visual-change"]["real"], "B4")) for s in sets) if c is not None]
        lines.append(f"- **Across held-out sets.** `visual-change` on B4 (real frames): {mean_sd(accs)}; per set "
                     + ", ".join(f"{s}: {accuracy_cell(of_type(runs[s]['visual-change']['real'], 'B4'))}" for s in sets) + ".")
    lines.append("- The thresholds were fitted on the training rooms only; nothing was tuned on the held-out sets. A "
                 "difference whose CI contains 0 is not evidence either way.")
    return lines


def _model_findings(runs: Mapping[str, Any], types: list[str], extra: Sequence[str], replicates: Mapping[str, Any],
                    answers: Mapping[tuple[str, str], Counter], options: list[str], sets: list[str],
                    ) -> tuple[list[Any], list[str]]:
    """The added models' tables (paired differences, each against the first added model) and one sentence
    each."""
    from dyn3d.experiments.table_report import Table

    tp = pooled_rows(runs, "text-prior", "real")
    rows, lines = [], []
    for m in extra:
        real, swapped = pooled_rows(runs, m, "real"), pooled_rows(runs, m, "swapped")
        k = len(replicates[sets[0]][m]["real"]) if sets else 0
        reps = [a for a in (replicate_accuracy(replicates, sets, m, i, "B4") for i in range(k)) if a is not None]
        for ty in [*(t for t in ("B1", "B4", "B5") if t in types), None]:
            rows.append([m, ty or "all", accuracy_cell(of_type(real, ty)), diff_cell(paired_diff(of_type(real, ty), of_type(swapped, ty))),
                         diff_cell(paired_diff(of_type(real, ty), of_type(tp, ty)))])
        if "B4" not in types:
            continue
        c = answers.get(("B4", f"{m}, real"))
        above = (f"; a bin above '{options[0]}' on {100 * (sum(c.values()) - c[options[0]]) / sum(c.values()):.0f} % of "
                 f"its {sum(c.values())} B4 answers (over its replicates)") if c else ""
        d4 = paired_diff(of_type(real, "B4"), of_type(swapped, "B4"))
        lines.append(
            f"- **`{m}` on the rotation trap.** B4 {accuracy_cell(of_type(real, 'B4'))} against B1 {accuracy_cell(of_type(real, 'B1'))}"
            f"{above}. Real − swapped on B4: {diff_cell(d4)} ({verdict(d4)}). Per replicate, B4: "
            + (", ".join(f"{x:.1f}" for x in reps) + (f" (mean ± sd {statistics.fmean(reps):.1f} ± "
               f"{statistics.stdev(reps):.1f})" if len(reps) > 1 else "") if reps else "–") + ".")
    table = Table("Added models, real frames, pooled (a question's score is the mean over the model's replicates): "
                  "accuracy % [95 % CI] (n), and paired differences in points",
                  ["model", "type", "accuracy", "real − swapped", "− text-prior"], rows)
    tables = [table]
    if len(extra) > 1:  # each later model against the first, pooled and replicate by replicate
        first = extra[0]
        drows = []
        for m in extra[1:]:
            k = min(len(replicates[sets[0]][first]["real"]), len(replicates[sets[0]][m]["real"])) if sets else 0
            for ty in [*types, None]:
                per = [(replicate_accuracy(replicates, sets, m, i, ty), replicate_accuracy(replicates, sets, first, i, ty))
                       for i in range(k)]
                ds = [a - b for a, b in per if a is not None and b is not None]
                drows.append([f"{m} − {first}", ty or "all",
                              diff_cell(paired_diff(of_type(pooled_rows(runs, m, "real"), ty), of_type(pooled_rows(runs, first, "real"), ty))),
                              ", ".join("–" if a is None or b is None else f"{a - b:+.1f}" for a, b in per) or "–",
                              replicate_t_cell(ds)])
        tables.append(Table(f"Added models against `{first}`, real frames: paired difference in points, pooled (95 % CI "
                            "over questions), replicate i − replicate i (the replicates in the order given), and the "
                            "mean over replicates with a Student-t 95 % CI (would another seed agree?)",
                            ["difference", "type", "pooled", "per replicate", "over replicates"], drows))
    return tables, lines
