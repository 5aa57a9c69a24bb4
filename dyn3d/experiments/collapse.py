"""Kinematic Collapse, measured: does the ``visual-change`` shortcut fall for the rotation trap? (issue 11 §1)

``visual-change`` (:class:`~dyn3d.eval.baselines.VisualChangeBaseline`) answers the kinematic and
trajectory questions from how much the keyframes change. That is the shortcut the paper calls
Kinematic Collapse: reading *visual change* as *camera motion*. B1 ("how far is the final position
from the start?") is asked on the fast / smooth / slow videos; **B4** asks the same question, with
the same options, on the in-place **rotation** video (much image change, no displacement: the
answer is the smallest bin); B5 asks it on the pure translation video. Whether ``visual-change``
falls for B4 is measured here, not assumed, on enough held-out questions to read a CI: a demo's
held-out room holds about two B4 questions, a held-out set of eight rooms about eight.

The experiment:

* **Rooms.** ``dyn3d bench build`` through the command line with the training ablation's room setting
  (:func:`dyn3d.experiments.training_ablation.get_setting` ``("cpu-kinematic-v1").build_args()``):
  training rooms at seeds ``train_seed .. train_seed+train_rooms-1`` (``train_seed`` 0), and ``len(heldout_sets)`` held-out sets of
  ``rooms_per_set`` rooms each, at seeds ``s .. s+rooms_per_set-1`` for each ``s`` in ``heldout_sets``
  (disjoint from training and from each other).
* **Models.** ``random``; ``text-prior`` (answer frequencies per question stem: what a model sees);
  ``type-prior`` (per ``type_id``: **uses metadata**); ``visual-change`` -- the last three fitted on
  the training rooms only (nothing here is tuned on held-out rooms). Each with ``real``, ``swapped``
  (the same room's keyframes of a video with other motion) and ``blank`` (grey) frames.
* **Your models** (``models={name: [spec, ...]}``, ``--model NAME=SPEC``): any ``dyn3d bench eval
  --model`` spec (``hf:PATH`` for a VLM checkpoint, ``py:module:factory`` …), scored under
  ``protocol`` (``generate`` or ``likelihood``) beside the baselines, with the same frame modes. Several
  specs under one name are replicates (e.g. one checkpoint per training seed): each is evaluated on its
  own, a question's score is the mean over them, and the report gives the mean ± sd over replicates.
  A model must never have been trained on the held-out rooms (seeds ``heldout_sets``); the training
  ablation's models are trained on seeds 0–15, as the default training rooms here.
* **Types.** :data:`COLLAPSE_TYPES`: B1, B3, B4, B5, B6, B17, B18, B19.
* **Report.** Per type: accuracy with a 95 % bootstrap CI over questions (:mod:`dyn3d.eval.intervals`),
  pooled and per held-out set, the mean ± sd over the sets, the paired difference ``visual-change −
  text-prior``, what ``visual-change`` answers on the shared B1 / B4 / B5 question, the fitted
  thresholds, a bar chart, and a few sentences computed from those numbers.

Output layout under ``out``::

    data/train/, data/heldout_<seed>/       the builds (resumable: a finished build is reused)
    results/heldout_<seed>/<model>/<frames>/  evaluation runs (resumable)
    results/heldout_<seed>/<name>/<protocol>/spec_<i>/<frames>/  your models' runs (spec_<i>/model.json
                                                                  holds the spec; another spec there is refused)
    collapse.md, collapse.csv, collapse.png    the report; setting.json; collapse_log.json (wall times)

Example:
    >>> COLLAPSE_TYPES[:3], MODELS[-1], FRAME_MODES
    (('B1', 'B3', 'B4'), 'visual-change', ('real', 'swapped', 'blank'))
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.io.atomic import atomic_write_json
from dyn3d.io.paths import safe_component

__all__ = ["COLLAPSE_TYPES", "MODELS", "FRAME_MODES", "QUICK", "DEFAULT", "run_collapse", "parser", "main"]

#: The kinematic and trajectory types the frames' motion decides (B2 asks for a duration the prompt
#: does not state) -- the training ablation's types.
COLLAPSE_TYPES: tuple[str, ...] = ("B1", "B3", "B4", "B5", "B6", "B17", "B18", "B19")
#: Table order: chance, the blind prior, the metadata prior, the shortcut.
MODELS: tuple[str, ...] = ("random", "text-prior", "type-prior", "visual-change")
FRAME_MODES: tuple[str, ...] = ("real", "swapped", "blank")
#: The default run (a few minutes on 2 cores) and ``--quick`` (the test's: the pipeline, not a result).
DEFAULT: dict[str, Any] = {"train_rooms": 16, "heldout_sets": (2000, 3000, 4000), "rooms_per_set": 8, "train_seed": 0}
QUICK: dict[str, Any] = {"train_rooms": 2, "heldout_sets": (2000, 3000), "rooms_per_set": 1, "train_seed": 0}
#: The room setting shared with the training ablation (same renders, trajectories, Gaussians).
ROOM_SETTING = "cpu-kinematic-v1"
_LABEL = {"type-prior": "type-prior [uses metadata (type_id)]"}
_SHARED_STEM = ("B1", "B4", "B5")


def _label(model: str) -> str:
    return _LABEL.get(model, model)


def _loaders(train: Path) -> dict[str, Callable[[], Any]]:
    """One zero-argument loader per model, each building its model once (fitted on ``train`` only)."""
    train_q = train / "questions.jsonl"
    specs = {"random": ("random", {}), "text-prior": (f"text-prior:{train_q}", {}),
             "type-prior": (f"type-prior:{train_q}", {}),
             "visual-change": (f"visual-change:{train_q}", {"data_root": train})}
    cache: dict[str, Any] = {}

    def make(name: str) -> Callable[[], Any]:
        def load() -> Any:
            if name not in cache:
                from dyn3d.eval import load_model

                spec, extra = specs[name]
                cache[name] = load_model(spec, **extra)
            return cache[name]

        return load

    return {m: make(m) for m in MODELS}


def _check_training(train: Path) -> None:
    """A clear error before anything is fitted on a missing or empty training file."""
    q = train / "questions.jsonl"
    if not q.is_file():
        raise ValueError(f"collapse: training questions {q} do not exist (did the training build fail?)")
    if not q.read_text(encoding="utf-8").strip():
        raise ValueError(f"collapse: training questions {q} are empty; nothing to fit text-prior, type-prior and "
                         "visual-change on")


def _check_resume(path: Path, record: Mapping[str, Any]) -> None:
    """Refuse to resume into ``path``'s folder when its rooms were another setting's: the builds and
    results there would be reused as if they were this one's."""
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: unreadable ({e}); use a new --out") from None
    # the baselines' runs were evaluated on the recorded types; a folder from before types were recorded has none
    keys = ("room_setting", "train_seeds", "heldout_sets", *(("types",) if isinstance(old, dict) and "types" in old else ()))
    for key in keys:
        if isinstance(old, dict) and old.get(key) != json.loads(json.dumps(record[key])):
            raise ValueError(f"{path}: field {key!r} is {old.get(key)!r}, this run's is {record[key]!r}; "
                             "use a new --out (the rooms there belong to the other run)")


def _log(out: Path, key: str, seconds: float) -> None:
    p = out / "collapse_log.json"
    d = json.loads(p.read_text(encoding="utf-8")) if p.is_file() else {}
    d[key] = round(d.get(key, 0.0) + seconds, 1)
    atomic_write_json(p, d)


# ---------------------------------------------------------------------------------- cells


def _xs(rows: Sequence[Mapping[str, Any]]) -> list[float]:
    # a merged row of replicates carries the mean of their scores
    return [float(r["is_correct"]) if isinstance(r.get("is_correct"), float) else 1.0 if r.get("is_correct") else 0.0
            for r in rows]


def _of(rows: Sequence[Mapping[str, Any]], ty: str | None) -> list[Mapping[str, Any]]:
    return [r for r in rows if ty is None or str(r.get("type_id")) == ty]


def _ci(rows: Sequence[Mapping[str, Any]]) -> tuple[float, float, float, int] | None:
    """``(acc %, lo %, hi %, n)`` with a 95 % bootstrap CI over questions; None without questions."""
    from dyn3d.eval.intervals import bootstrap_ci

    xs = _xs(rows)
    if not xs:
        return None
    lo, hi = bootstrap_ci(xs)
    return 100 * statistics.fmean(xs), 100 * lo, 100 * hi, len(xs)


def _cell(rows: Sequence[Mapping[str, Any]]) -> str:
    """``acc [lo, hi] (n)``, or "–" without questions.

    Example:
        >>> _cell([{"is_correct": True}, {"is_correct": False}])
        '50.0 [0, 100] (n = 2)'
    """
    c = _ci(rows)
    return "–" if c is None else f"{c[0]:.1f} [{c[1]:.0f}, {c[2]:.0f}] (n = {c[3]})"


def _paired(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]]) -> tuple[float, float, float, int] | None:
    """``(mean a − b, lo, hi, n)`` in points over the questions both answered (paired bootstrap)."""
    from dyn3d.eval.intervals import paired_bootstrap_diff

    bi = {str(r["id"]): r for r in b}
    pairs = [(r, bi[str(r["id"])]) for r in a if str(r["id"]) in bi]
    if not pairs:
        return None
    d, lo, hi = paired_bootstrap_diff(_xs([p for p, _ in pairs]), _xs([q for _, q in pairs]))
    return 100 * d, 100 * lo, 100 * hi, len(pairs)


def _dcell(d: tuple[float, float, float, int] | None) -> str:
    return "–" if d is None else f"{d[0]:+.1f} [{d[1]:+.0f}, {d[2]:+.0f}] (n = {d[3]})"


def _verdict(d: tuple[float, float, float, int] | None) -> str:
    """What a paired CI says, in words (only its sign is read)."""
    if d is None:
        return "not measurable (no question)"
    if d[1] > 0:
        return "the 95 % CI is above 0"
    if d[2] < 0:
        return "the 95 % CI is below 0"
    return "the 95 % CI contains 0, so this is no evidence of a difference"


def _tcell(values: Sequence[float]) -> str:
    """``mean [lo, hi] (k replicates)`` with a Student-t 95 % CI, or "–" under two replicates.

    Example:
        >>> _tcell([1.0, 2.0, 3.0])
        '+2.0 [-0.5, +4.5] (3 replicates)'
    """
    from dyn3d.eval.intervals import replicate_t_interval

    if len(values) < 2:
        return "–"
    m, lo, hi = replicate_t_interval(values)
    return f"{m:+.1f} [{lo:+.1f}, {hi:+.1f}] ({len(values)} replicates)"


def _mean_sd(values: Sequence[float]) -> str:
    if not values:
        return "–"
    m = statistics.fmean(values)
    return f"{m:.1f} ± {statistics.stdev(values):.1f} ({len(values)} sets)" if len(values) > 1 else f"{m:.1f} (1 set)"


# ---------------------------------------------------------------------------------- the runner


def run_collapse(
    out: str | Path,
    *,
    train_rooms: int = DEFAULT["train_rooms"],
    heldout_sets: Sequence[int] = DEFAULT["heldout_sets"],
    rooms_per_set: int = DEFAULT["rooms_per_set"],
    train_seed: int = DEFAULT["train_seed"],
    types: Sequence[str] = COLLAPSE_TYPES,
    room_setting: str = ROOM_SETTING,
    models: Mapping[str, Sequence[str]] | None = None,
    protocol: str = "generate",
    progress: bool = True,
    echo: Callable[[str], None] = print,
) -> Path:
    """Build the rooms, evaluate every model × frame mode on every held-out set, write the report.

    Resumable: finished builds and evaluation runs are reused. Returns ``out/collapse.md``.
    ``train_seed`` is the first training room's seed: another value draws another training sample
    (the thresholds and priors are fitted on it), so the result can be checked across samples.
    ``models`` adds your models beside the baselines: name → model specs (``dyn3d bench eval
    --model``), several specs being replicates averaged per question; they are scored under
    ``protocol`` (the baselines answer directly).

    Raises:
        ValueError: bad sizes, held-out seeds that overlap the training seeds or each other, an
            empty training file (the message names it), a bad model name or protocol, or a model
            folder that holds another spec's runs.
    """
    from dyn3d.experiments.training_ablation import _build, evaluate_run, get_setting
    from dyn3d.io.jsonl import read_jsonl

    out = Path(out)
    sets = [int(s) for s in heldout_sets]
    if train_rooms < 1 or rooms_per_set < 1 or not sets or train_seed < 0:
        raise ValueError(f"collapse: need train_rooms >= 1, rooms_per_set >= 1 and a held-out set; got "
                         f"{train_rooms}, {rooms_per_set}, {sets}, train_seed {train_seed}")
    spans = [(train_seed, train_seed + train_rooms)] + [(s, s + rooms_per_set) for s in sets]
    for i, (a0, a1) in enumerate(spans):
        for b0, b1 in spans[i + 1:]:
            if a0 < b1 and b0 < a1:
                raise ValueError(f"collapse: room seeds {a0}-{a1 - 1} and {b0}-{b1 - 1} overlap; training and "
                                 "held-out rooms must never share a seed")
    bad = [t for t in types if t not in COLLAPSE_TYPES]
    if bad:
        raise ValueError(f"collapse: types {bad} are not kinematic/trajectory types; known: {', '.join(COLLAPSE_TYPES)}")
    added = _check_models(models, protocol)
    st = get_setting(room_setting)
    setting_record = {
        "room_setting": st.name, "build_args": st.build_args(), "train_seeds": [train_seed, train_seed + train_rooms - 1],
        "heldout_sets": {f"heldout_{s}": [s, s + rooms_per_set - 1] for s in sets}, "types": list(types),
        "models": list(MODELS), "frame_modes": list(FRAME_MODES), "protocol": "generate",
        "extra_models": {k: list(v) for k, v in added.items()}, "extra_protocol": protocol}
    _check_resume(out / "setting.json", setting_record)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "setting.json", setting_record)

    t = time.perf_counter()
    echo(f"[collapse] building {train_rooms} training rooms and {len(sets)} held-out sets × {rooms_per_set} rooms")
    train = _build(out / "data" / "train", st, train_rooms, train_seed, progress)
    _check_training(train)
    held = {f"heldout_{s}": _build(out / "data" / f"heldout_{s}", st, rooms_per_set, s, progress) for s in sets}
    _log(out, "build_s", time.perf_counter() - t)

    t = time.perf_counter()
    loaders = _loaders(train)
    # runs[set][model][frames] = result rows (type_id, is_correct, predicted_text, ...)
    runs: dict[str, dict[str, dict[str, list[dict[str, Any]]]]] = {}
    for name, data in held.items():
        runs[name] = {}
        for m in MODELS:
            runs[name][m] = {f: evaluate_run(data, loaders[m], out / "results" / name / m / f, types, f, "generate",
                                             progress, m) for f in FRAME_MODES}
    replicates = _evaluate_models(out, held, added, protocol, types, progress)
    for name in held:
        for m in added:
            runs[name][m] = {f: _merge(replicates[name][m][f]) for f in FRAME_MODES}
    _log(out, "evaluate_s", time.perf_counter() - t)
    questions = {name: {str(r["id"]): r for r in read_jsonl(data / "questions.jsonl")} for name, data in held.items()}

    tables, findings, plot = _report(out, list(types), runs, questions, loaders["visual-change"], replicates)
    from dyn3d.experiments.table_report import Setting, write_report

    timing = json.loads((out / "collapse_log.json").read_text(encoding="utf-8"))
    detail = (f"Rooms of the `{st.name}` setting (`dyn3d bench build {' '.join(st.build_args())}`): {train_rooms} "
              f"training rooms (seeds {train_seed}–{train_seed + train_rooms - 1}; text-prior, type-prior and visual-change are fitted "
              f"there) and {len(sets)} held-out sets of {rooms_per_set} rooms (seeds "
              f"{', '.join(f'{s}–{s + rooms_per_set - 1}' for s in sets)}); types {', '.join(types)}; protocol "
              f"`generate`; 95 % bootstrap CIs over questions. Wall time (s): {json.dumps(timing)}.")
    if added:
        detail += (" Added models, scored under the `" + protocol + "` protocol (replicates averaged per question): "
                   + "; ".join(f"`{m}` = {', '.join(f'`{x}`' for x in specs)}" for m, specs in added.items()) + ".")
    setting = Setting(True, tuple(_label(m) for m in (*MODELS, *added)), str(out / "data"), detail)
    extra = "\n".join(["### What the numbers show (computed from the tables above)", "", *findings])
    return write_report(out, "collapse", "Kinematic Collapse: the visual-change shortcut on held-out rooms", setting,
                        tables, images=[("Pooled held-out accuracy per type with 95 % bootstrap CIs", plot)],
                        extra_markdown=extra)


def _check_models(models: Mapping[str, Sequence[str]] | None, protocol: str) -> dict[str, tuple[str, ...]]:
    """The added models as name → specs, checked: a name becomes a results folder.

    Example:
        >>> _check_models({"sft": ["hf:a", "hf:b"]}, "likelihood")
        {'sft': ('hf:a', 'hf:b')}
    """
    from dyn3d.eval.config import PROTOCOLS

    if protocol not in PROTOCOLS:
        raise ValueError(f"collapse: protocol {protocol!r} is not one of {', '.join(PROTOCOLS)}")
    out: dict[str, tuple[str, ...]] = {}
    for name, specs in (models or {}).items():
        safe_component(name, source="--model", field="name")
        if name in MODELS:
            raise ValueError(f"collapse: model name {name!r} is a built-in baseline's; pick another")
        specs = tuple(specs)
        if not specs or not all(isinstance(x, str) and x.strip() for x in specs):
            raise ValueError(f"collapse: model {name!r} needs one or more non-empty specs, got {list(specs)!r}")
        out[name] = specs
    return out


def _evaluate_models(out: Path, held: Mapping[str, Path], models: Mapping[str, Sequence[str]], protocol: str,
                     types: Sequence[str], progress: bool) -> dict[str, dict[str, dict[str, list[list[dict[str, Any]]]]]]:
    """Every added model's replicates on every held-out set and frame mode: ``[set][name][frames]`` → one
    row list per replicate. A replicate is loaded once, on first use, for all its sets and modes, then
    released (a real checkpoint is large)."""
    from dyn3d.experiments.training_ablation import evaluate_run

    res: dict[str, dict[str, dict[str, list[list[dict[str, Any]]]]]] = {
        s: {m: {f: [] for f in FRAME_MODES} for m in models} for s in held}
    for m, specs in models.items():
        for i, spec in enumerate(specs):
            cache: list[Any] = []

            def load(spec: str = spec, cache: list[Any] = cache) -> Any:
                if not cache:
                    from dyn3d.eval import load_model

                    cache.append(load_model(spec))
                return cache[0]

            for s, data in held.items():
                run_dir = out / "results" / s / m / protocol / f"spec_{i}"
                _claim(run_dir, spec)
                for f in FRAME_MODES:
                    res[s][m][f].append(evaluate_run(data, load, run_dir / f, types, f, protocol, progress, m))
            cache.clear()
    return res


def _claim(run_dir: Path, spec: str) -> None:
    """Record ``spec`` as the owner of ``run_dir``; refuse a folder that holds another spec's runs."""
    p = run_dir / "model.json"
    if p.is_file():
        try:
            old = json.loads(p.read_text(encoding="utf-8")).get("spec")
        except (OSError, ValueError, AttributeError) as e:
            raise ValueError(f"{p}: unreadable ({e}); use a new --out") from None
        if old != spec:
            raise ValueError(f"{p}: field 'spec' is {old!r}, this run's is {spec!r}; use another model name or --out")
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(p, {"spec": spec})


def _merge(replicates: Sequence[Sequence[Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """One row per question answered by every replicate, its ``is_correct`` the replicates' mean.

    Example:
        >>> _merge([[{"id": "q", "type_id": "B4", "is_correct": True}],
        ...         [{"id": "q", "type_id": "B4", "is_correct": False}]])[0]["is_correct"]
        0.5
    """
    if not replicates:
        return []
    by_id = [{str(r["id"]): r for r in rows} for rows in replicates]
    common = sorted(set(by_id[0]).intersection(*by_id[1:]))
    return [{"id": q, "type_id": by_id[0][q].get("type_id"),
             "is_correct": statistics.fmean(1.0 if d[q].get("is_correct") else 0.0 for d in by_id)} for q in common]


def _pooled(runs: Mapping[str, Any], model: str, frames: str) -> list[dict[str, Any]]:
    return [r for s in runs.values() for r in s[model][frames]]


def _report(out: Path, types: list[str], runs: Mapping[str, Any], questions: Mapping[str, Mapping[str, Any]],
            visual_change: Callable[[], Any], replicates: Mapping[str, Any] | None = None,
            ) -> tuple[list[Any], list[str], Path]:
    from dyn3d.bench.questions.bins import BINS
    from dyn3d.eval.baselines.text_prior import gold_text, mask_numbers, normalize_stem
    from dyn3d.eval.parse import split_question
    from dyn3d.experiments.table_report import Table
    from dyn3d.plots import plot_bars

    groups: list[str | None] = [*types, None]  # None = every question of the types
    gname = [*types, "all"]
    sets = list(runs)
    replicates = replicates or {}
    extra = [m for m in next(iter(runs.values())) if m not in MODELS] if runs else []
    every = [*MODELS, *extra]
    pooled = [[_label(m), f, *(_cell(_of(_pooled(runs, m, f), ty)) for ty in groups)]
              for m in every for f in FRAME_MODES]
    t_pooled = Table(f"Pooled over the {len(sets)} held-out sets: accuracy % [95 % CI] (n questions) per type",
                     ["model", "frames", *gname], pooled)

    sd_rows = []
    for m in every:
        for f in FRAME_MODES:
            cells = []
            for ty in groups:
                accs = [c[0] for c in (_ci(_of(runs[s][m][f], ty)) for s in sets) if c is not None]
                cells.append(_mean_sd(accs))
            sd_rows.append([_label(m), f, *cells])
    t_sd = Table("Mean ± sd over the held-out sets of the per-set accuracy % (a set without a question of a type "
                 "is left out of that cell)", ["model", "frames", *gname], sd_rows)

    per_set = [[s, _label(m), *(_cell(_of(runs[s][m]["real"], ty)) for ty in groups)] for s in sets for m in every]
    t_set = Table("Per held-out set, real frames: accuracy % [95 % CI] (n)", ["set", "model", *gname], per_set)

    vc = {f: _pooled(runs, "visual-change", f) for f in FRAME_MODES}
    tp, typ = _pooled(runs, "text-prior", "real"), _pooled(runs, "type-prior", "real")
    diffs = {}
    drows = []
    for ty in groups:
        key = ty or "all"
        diffs[key] = {"vc-tp": _paired(_of(vc["real"], ty), _of(tp, ty)),
                      "vc-type": _paired(_of(vc["real"], ty), _of(typ, ty)),
                      "real-swapped": _paired(_of(vc["real"], ty), _of(vc["swapped"], ty)),
                      "real-blank": _paired(_of(vc["real"], ty), _of(vc["blank"], ty))}
        drows.append([key, *(_dcell(diffs[key][k]) for k in ("vc-tp", "vc-type", "real-swapped", "real-blank"))])
    t_diff = Table("Paired differences in points, pooled (paired bootstrap over questions, 95 % CI)",
                   ["type", "visual-change − text-prior (real)", "visual-change − type-prior [metadata] (real)",
                    "visual-change real − swapped", "visual-change real − blank"], drows)

    # what is answered on the one stem B1, B4 and B5 share (the displacement bins, smallest first)
    def texts_of(rows: Sequence[Mapping[str, Any]], gold: bool) -> Counter:
        if gold:
            return Counter(str(gold_text(dict(questions[_set_of(r, questions)][str(r["id"])]))) for r in rows)
        return Counter(str(r.get("predicted_text")) for r in rows)

    shared = [ty for ty in _SHARED_STEM if ty in types]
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
            sel = _of(rows, ty)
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
    for name, m, f in [(_label(m), m, "real") for m in every] + [("visual-change (swapped frames)",
                                                                   "visual-change", "swapped")]:
        cs = [_ci(_of(_pooled(runs, m, f), ty)) for ty in groups]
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
    vc = {f: _pooled(runs, "visual-change", f) for f in FRAME_MODES}
    tp = _pooled(runs, "text-prior", "real")
    lines = []
    if "B1" in types and "B4" in types:
        lines.append(
            f"- **B4 against B1.** With real frames `visual-change` scores {_cell(_of(vc['real'], 'B4'))} on the rotation "
            f"trap B4 against {_cell(_of(vc['real'], 'B1'))} on B1; `text-prior` scores "
            f"{_cell(_of(tp, 'B4'))} and {_cell(_of(tp, 'B1'))}. visual-change − text-prior is "
            f"{_dcell(diffs['B4']['vc-tp'])} points on B4 ({_verdict(diffs['B4']['vc-tp'])}) and "
            f"{_dcell(diffs['B1']['vc-tp'])} on B1 ({_verdict(diffs['B1']['vc-tp'])}).")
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
        text = (f"- **Where its B4 answers come from.** With swapped frames it scores {_cell(_of(vc['swapped'], 'B4'))} "
                f"on B4 (real − swapped {_dcell(d4)}: {_verdict(d4)}), and with blank frames (no change at all) "
                f"{_cell(_of(vc['blank'], 'B4'))} on B4 and {_cell(_of(vc['blank'], 'B1'))} on B1.")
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
        f"{_cell(vc['real'])} with real frames, {_cell(vc['swapped'])} with swapped frames and {_cell(vc['blank'])} "
        f"with blank ones; real − swapped is {_dcell(d)} points ({_verdict(d)}).")
    moved = [m for m in ("random", "text-prior", "type-prior")
             if any((d := _paired(_pooled(runs, m, "real"), _pooled(runs, m, f))) is not None and d[0] != 0
                    for f in ("swapped", "blank"))]
    lines.append("- **Controls.** " + (f"{', '.join(moved)} changed with the frames, which a blind model must not."
                                       if moved else "`random`, `text-prior` and `type-prior` ignore the frames: "
                                       "their accuracy is the same with real, swapped and blank frames."))
    if "B4" in types and len(sets) > 1:
        accs = [c[0] for c in (_ci(_of(runs[s]["visual-change"]["real"], "B4")) for s in sets) if c is not None]
        lines.append(f"- **Across held-out sets.** `visual-change` on B4 (real frames): {_mean_sd(accs)}; per set "
                     + ", ".join(f"{s}: {_cell(_of(runs[s]['visual-change']['real'], 'B4'))}" for s in sets) + ".")
    lines.append("- The thresholds were fitted on the training rooms only; nothing was tuned on the held-out sets. A "
                 "difference whose CI contains 0 is not evidence either way.")
    return lines


def _replicate_acc(replicates: Mapping[str, Any], sets: Sequence[str], model: str, i: int, ty: str | None,
                   ) -> float | None:
    """Accuracy % of replicate ``i`` of ``model`` on type ``ty`` (None: all), real frames, over all sets."""
    xs = _xs(_of([r for s in sets for r in replicates[s][model]["real"][i]], ty))
    return 100 * statistics.fmean(xs) if xs else None


def _model_findings(runs: Mapping[str, Any], types: list[str], extra: Sequence[str], replicates: Mapping[str, Any],
                    answers: Mapping[tuple[str, str], Counter], options: list[str], sets: list[str],
                    ) -> tuple[list[Any], list[str]]:
    """The added models' tables (paired differences, each against the first added model) and one sentence
    each."""
    from dyn3d.experiments.table_report import Table

    tp = _pooled(runs, "text-prior", "real")
    rows, lines = [], []
    for m in extra:
        real, swapped = _pooled(runs, m, "real"), _pooled(runs, m, "swapped")
        k = len(replicates[sets[0]][m]["real"]) if sets else 0
        reps = [a for a in (_replicate_acc(replicates, sets, m, i, "B4") for i in range(k)) if a is not None]
        for ty in [*(t for t in ("B1", "B4", "B5") if t in types), None]:
            rows.append([m, ty or "all", _cell(_of(real, ty)), _dcell(_paired(_of(real, ty), _of(swapped, ty))),
                         _dcell(_paired(_of(real, ty), _of(tp, ty)))])
        if "B4" not in types:
            continue
        c = answers.get(("B4", f"{m}, real"))
        above = (f"; a bin above '{options[0]}' on {100 * (sum(c.values()) - c[options[0]]) / sum(c.values()):.0f} % of "
                 f"its {sum(c.values())} B4 answers (over its replicates)") if c else ""
        d4 = _paired(_of(real, "B4"), _of(swapped, "B4"))
        lines.append(
            f"- **`{m}` on the rotation trap.** B4 {_cell(_of(real, 'B4'))} against B1 {_cell(_of(real, 'B1'))}"
            f"{above}. Real − swapped on B4: {_dcell(d4)} ({_verdict(d4)}). Per replicate, B4: "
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
                per = [(_replicate_acc(replicates, sets, m, i, ty), _replicate_acc(replicates, sets, first, i, ty))
                       for i in range(k)]
                ds = [a - b for a, b in per if a is not None and b is not None]
                drows.append([f"{m} − {first}", ty or "all",
                              _dcell(_paired(_of(_pooled(runs, m, "real"), ty), _of(_pooled(runs, first, "real"), ty))),
                              ", ".join("–" if a is None or b is None else f"{a - b:+.1f}" for a, b in per) or "–",
                              _tcell(ds)])
        tables.append(Table(f"Added models against `{first}`, real frames: paired difference in points, pooled (95 % CI "
                            "over questions), replicate i − replicate i (the replicates in the order given), and the "
                            "mean over replicates with a Student-t 95 % CI (would another seed agree?)",
                            ["difference", "type", "pooled", "per replicate", "over replicates"], drows))
    return tables, lines


# ---------------------------------------------------------------------------------- command line


def parser() -> argparse.ArgumentParser:
    """The command line of ``examples/table_collapse.py``."""
    from dyn3d.eval.config import PROTOCOLS

    p = argparse.ArgumentParser(
        description="Kinematic Collapse: random, text-prior, type-prior (uses metadata) and visual-change on held-out "
        "embedded rooms with real, swapped and blank frames; accuracy per kinematic/trajectory type with 95 % CIs "
        "(does visual-change fall for the rotation trap B4?).")
    p.add_argument("--out", default="runs/tables/table_collapse", help="output folder (resumable)")
    p.add_argument("--quick", action="store_true",
                   help=f"{QUICK['train_rooms']} training rooms, {len(QUICK['heldout_sets'])} held-out sets × "
                   f"{QUICK['rooms_per_set']} room (the pipeline, not a result)")
    p.add_argument("--train-rooms", type=int, default=None, help=f"training rooms (default {DEFAULT['train_rooms']})")
    p.add_argument("--train-seed", type=int, default=None,
                   help="first seed of the training rooms (default 0): another training sample")
    p.add_argument("--heldout-seeds", default=None,
                   help="comma-separated first seeds of the held-out sets (default "
                   f"{','.join(map(str, DEFAULT['heldout_sets']))})")
    p.add_argument("--rooms-per-set", type=int, default=None,
                   help=f"rooms per held-out set (default {DEFAULT['rooms_per_set']})")
    p.add_argument("--model", action="append", default=None, metavar="NAME=SPEC",
                   help="also evaluate this model (a dyn3d bench eval --model spec, e.g. hf:PATH) beside the baselines; "
                   "repeatable; the same NAME again adds a replicate (e.g. another training seed's checkpoint), "
                   "averaged per question. It must not have been trained on the held-out rooms")
    p.add_argument("--protocol", default="generate", choices=list(PROTOCOLS),
                   help="how the added models are scored (default generate; the baselines answer directly)")
    p.add_argument("--types", default=None,
                   help=f"comma-separated types to evaluate (default {','.join(COLLAPSE_TYPES)})")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    return p


def main(argv: Sequence[str] | None = None) -> Path:
    """Entry point of ``examples/table_collapse.py``; prints the report and returns its path.

    Example:
        >>> parser().parse_args(["--quick", "--heldout-seeds", "2000,3000"]).heldout_seeds
        '2000,3000'
    """
    from dyn3d.eval.config import parse_types

    args = parser().parse_args(argv)
    size = dict(QUICK if args.quick else DEFAULT)
    if args.train_rooms is not None:
        size["train_rooms"] = args.train_rooms
    if args.rooms_per_set is not None:
        size["rooms_per_set"] = args.rooms_per_set
    if args.train_seed is not None:
        size["train_seed"] = args.train_seed
    if args.heldout_seeds is not None:
        try:
            size["heldout_sets"] = tuple(int(x) for x in args.heldout_seeds.split(",") if x.strip())
        except ValueError:
            raise SystemExit(f"--heldout-seeds: expected comma-separated integers, got {args.heldout_seeds!r}") from None
    types = parse_types(args.types)
    if types is not None:
        size["types"] = types
    from dyn3d.experiments.evaluation import parse_model_arg

    models: dict[str, list[str]] = {}
    for text in args.model or []:
        name, spec = parse_model_arg(text)
        if name == text.strip() or not spec:
            raise SystemExit(f"--model: expected NAME=SPEC (the name becomes a results folder), got {text!r}")
        models.setdefault(name, []).append(spec)
    try:
        path = run_collapse(args.out, progress=not args.no_progress, models=models, protocol=args.protocol, **size)
    except ValueError as e:  # bad input: one line, no traceback (finished builds and runs stay on disk)
        raise SystemExit(f"table_collapse: error: {e}") from None
    print(path.read_text(encoding="utf-8"))
    print(f"wrote {path} and {path.with_suffix('.csv')}")
    return path
