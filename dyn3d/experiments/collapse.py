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
  thresholds, a bar chart, and a few sentences computed from those numbers
  (:mod:`~dyn3d.experiments.collapse_findings`, from the cells of
  :mod:`~dyn3d.experiments.collapse_cells`).

This module holds the experiment's design (types, models, frame modes, sizes), the runner
(:func:`run_collapse`: builds, evaluations, resume checks) and the command line.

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
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.experiments.collapse_cells import merge_replicates
from dyn3d.experiments.collapse_findings import collapse_report, model_label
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
    if "captures" in record or (isinstance(old, dict) and "captures" in old):  # the capture benchmarks evaluated
        keys = (*keys, "captures")
    for key in keys:
        if isinstance(old, dict) and old.get(key) != json.loads(json.dumps(record.get(key))):
            raise ValueError(f"{path}: field {key!r} is {old.get(key)!r}, this run's is {record.get(key)!r}; "
                             "use a new --out (the rooms there belong to the other run)")


def _log(out: Path, key: str, seconds: float) -> None:
    p = out / "collapse_log.json"
    d = json.loads(p.read_text(encoding="utf-8")) if p.is_file() else {}
    d[key] = round(d.get(key, 0.0) + seconds, 1)
    atomic_write_json(p, d)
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
    captures: Sequence[str | Path] = (),
) -> Path:
    """Build the rooms, evaluate every model × frame mode on every held-out set, write the report.

    Resumable: finished builds and evaluation runs are reused. Returns ``out/collapse.md``.
    ``train_seed`` is the first training room's seed: another value draws another training sample
    (the thresholds and priors are fitted on it), so the result can be checked across samples.
    ``models`` adds your models beside the baselines: name → model specs (``dyn3d bench eval
    --model``), several specs being replicates averaged per question; they are scored under
    ``protocol`` (the baselines answer directly). ``captures`` adds held-out sets that are benchmarks built from
    Gaussian-splatting captures (``dyn3d bench build --captures ... --out DIR``; each ``DIR`` is the
    set ``captures_<DIR name>``); the baselines are still fitted on the training rooms only.

    Raises:
        ValueError: bad sizes, held-out seeds that overlap the training seeds or each other, an
            empty training file (the message names it), a bad model name or protocol, or a model
            folder that holds another spec's runs.
    """
    from dyn3d.experiments.training_ablation import _build, evaluate_run, get_setting
    from dyn3d.io.jsonl import read_jsonl

    out = Path(out)
    sets = [int(s) for s in heldout_sets]
    held_caps = _capture_sets(captures)
    if train_rooms < 1 or rooms_per_set < 1 or not (sets or held_caps) or train_seed < 0:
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
    if held_caps:  # only then: a rooms-only run keeps the setting.json of earlier runs
        setting_record["captures"] = {k: str(v) for k, v in held_caps.items()}
    _check_resume(out / "setting.json", setting_record)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "setting.json", setting_record)

    t = time.perf_counter()
    echo(f"[collapse] building {train_rooms} training rooms and {len(sets)} held-out sets × {rooms_per_set} rooms"
         + (f"; held-out capture benchmarks: {', '.join(held_caps)}" if held_caps else ""))
    train = _build(out / "data" / "train", st, train_rooms, train_seed, progress)
    _check_training(train)
    held = {f"heldout_{s}": _build(out / "data" / f"heldout_{s}", st, rooms_per_set, s, progress) for s in sets}
    held.update(held_caps)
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
            runs[name][m] = {f: merge_replicates(replicates[name][m][f]) for f in FRAME_MODES}
    _log(out, "evaluate_s", time.perf_counter() - t)
    questions = {name: {str(r["id"]): r for r in read_jsonl(data / "questions.jsonl")} for name, data in held.items()}

    tables, findings, plot = collapse_report(out, list(types), runs, questions, loaders["visual-change"], replicates)
    from dyn3d.experiments.table_report import Setting, write_report

    timing = json.loads((out / "collapse_log.json").read_text(encoding="utf-8"))
    detail = (f"Rooms of the `{st.name}` setting (`dyn3d bench build {' '.join(st.build_args())}`): {train_rooms} "
              f"training rooms (seeds {train_seed}–{train_seed + train_rooms - 1}; text-prior, type-prior and visual-change are fitted "
              f"there) and {len(sets)} held-out sets of {rooms_per_set} rooms (seeds "
              f"{', '.join(f'{s}–{s + rooms_per_set - 1}' for s in sets)}); types {', '.join(types)}; protocol "
              f"`generate`; 95 % bootstrap CIs over questions. Wall time (s): {json.dumps(timing)}.")
    if held_caps:
        detail += (" Held-out capture benchmarks (`dyn3d bench build --captures`): "
                   + "; ".join(f"`{k}` = `{v}`" for k, v in held_caps.items()) + ".")
    if added:
        detail += (" Added models, scored under the `" + protocol + "` protocol (replicates averaged per question): "
                   + "; ".join(f"`{m}` = {', '.join(f'`{x}`' for x in specs)}" for m, specs in added.items()) + ".")
    setting = Setting(True, tuple(model_label(m) for m in (*MODELS, *added)), str(out / "data"), detail)
    extra = "\n".join(["### What the numbers show (computed from the tables above)", "", *findings])
    return write_report(out, "collapse", "Kinematic Collapse: the visual-change shortcut on held-out rooms", setting,
                        tables, images=[("Pooled held-out accuracy per type with 95 % bootstrap CIs", plot)],
                        extra_markdown=extra)


def _capture_sets(captures: Sequence[str | Path]) -> dict[str, Path]:
    """``{"captures_<name>": folder}`` for benchmark folders built from captures, each checked to hold
    questions (a folder that is not a finished build gives one line naming it)."""
    out: dict[str, Path] = {}
    for c in captures:
        p = Path(c)
        if not (p / "questions.jsonl").is_file() or not (p / "build_report.json").is_file():
            raise ValueError(f"--captures: {p} is not a finished benchmark build (no questions.jsonl / "
                             "build_report.json): run dyn3d bench build --captures CAPTURE_DIR... --out "
                             f"{p} first")
        name = f"captures_{safe_component(p.resolve().name, source='--captures', field='folder name')}"
        if name in out:
            raise ValueError(f"--captures: two benchmarks named {p.name!r}; rename one folder")
        out[name] = p
    return out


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
    p.add_argument("--captures", action="append", default=None, metavar="BENCH_DIR",
                   help="also evaluate on a benchmark built from Gaussian-splatting captures (dyn3d bench build "
                   "--captures CAPTURE_DIR... --out BENCH_DIR; docs/scenes.md section 5); repeatable; without "
                   "--heldout-seeds no held-out rooms are built")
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
    if args.captures:
        size["captures"] = tuple(args.captures)
        if args.heldout_seeds is None:  # the captures are the held-out sets
            size["heldout_sets"] = ()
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
