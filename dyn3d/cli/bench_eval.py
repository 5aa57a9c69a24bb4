"""``dyn3d bench eval | merge-results | eval-vsi``: evaluate VLMs and baselines.

Model SPEC strings (see :mod:`dyn3d.eval.registry`): ``hf:PATH_OR_HUB_ID``, ``tiny[:ADAPTER]``,
``internvl:PATH``, ``openai:BASE_URL@MODEL``, ``random[:SEED]``, ``text-prior:TRAIN.jsonl``,
``type-prior:TRAIN.jsonl`` (alias ``prior:``), ``visual-change:TRAIN.jsonl``, ``oracle``, ``geometry``,
``py:module:factory``. ``bench eval`` also takes ``--frames MODE`` (vision ablations), ``--frame-set``,
``--protocol generate|likelihood`` and ``--types B1,B3,…``. Model options: ``--model-arg KEY=VALUE`` (repeatable), plus the
shortcuts ``--dtype``, ``--device``, ``--adapter``, ``--max-pixels``, ``--max-new-tokens``.

Multi-process: ``torchrun --nproc_per_node N -m dyn3d bench eval …`` (or ``accelerate launch
--multi_gpu``); each rank writes ``OUT/shard_<rank>/results.jsonl`` and rank 0 merges at the end.
"""

from __future__ import annotations

import argparse
from typing import Any

from dyn3d.eval.frames_mode import FRAMES_MODES
from dyn3d.spec import DEFAULT_FRAME_SET, FRAME_SETS

GROUP = "bench"

_SHORTCUTS = ("dtype", "device", "adapter", "max_pixels", "max_new_tokens")


def _model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, metavar="SPEC",
                   help="hf:PATH | tiny[:ADAPTER] (the offline tiny VLM) | internvl:PATH | openai:URL@MODEL "
                        "| random[:SEED] | text-prior:TRAIN.jsonl "
                        "| type-prior:TRAIN.jsonl (uses metadata: type_id) | visual-change:TRAIN.jsonl "
                        "| oracle | geometry | py:module:factory")
    p.add_argument("--model-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="extra model option (repeatable), e.g. --model-arg concurrency=8")
    p.add_argument("--dtype", help="hf/internvl: torch dtype name, e.g. bfloat16")
    p.add_argument("--device", help="hf/internvl: device (default: cuda:$LOCAL_RANK if present, else cpu)")
    p.add_argument("--adapter", help="hf: PEFT adapter directory")
    p.add_argument("--max-pixels", type=int, help="hf: processor max_pixels (default 200704)")
    p.add_argument("--max-new-tokens", type=int, help="generation budget (default 256, D3)")
    p.add_argument("--trust-remote-code", action="store_true",
                   help="hf/internvl: run the checkpoint's own Python code (auto_map); off by default")
    p.add_argument("--batch-size", type=int, default=8, help="questions per model call (default 8)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("eval", help="evaluate a model on a built Dyn-3D benchmark",
                              description="Evaluate a model on <data>/questions.jsonl; results are "
                                          "appended to OUT/results.jsonl and a rerun resumes.")
    p.add_argument("--data", required=True, help="benchmark directory (questions.jsonl, frames/, metadata/)")
    p.add_argument("--out", required=True, help="results directory")
    _model_args(p)
    p.add_argument("--frame-set", default=DEFAULT_FRAME_SET, metavar="SET",
                   help=f"frame set: {', '.join(FRAME_SETS)} or a user sampler's set the build made (default "
                        "se3fps, D3; the ablation of Table 6 uses all three; other sets read questions_<SET>.jsonl)")
    # --frames is the vision ablation (issue 11); the frame set moved to --frame-set
    p.add_argument("--frames", default="real", metavar="MODE",
                   help="vision ablation: " + " | ".join(FRAMES_MODES) + " (default real; swapped = the "
                        "same scene's keyframes of a video with other motion, blank = mid-grey images, "
                        "shuffled = seeded random order, first = the first keyframe repeated)")
    p.add_argument("--protocol", default="generate", metavar="P",
                   help="generate (paper: the letter of a greedy response) | likelihood (hf: the option "
                        "text with the highest summed log-likelihood, lmms-eval's multiple_choice)")
    p.add_argument("--types", metavar="B1,B3,...", help="only questions of these types (comma-separated)")
    p.add_argument("--option-shuffle", type=int, default=0, metavar="N",
                   help="B17 protocol: ask each motion-type question N times with rotated options (paper: 4)")
    p.add_argument("--sample-size", type=int, help="random subset of N questions (authors: 1000)")
    p.add_argument("--seed", type=int, default=42, help="seed of --sample-size (default 42)")
    p.add_argument("--sample-file", help="file listing the ids to evaluate")
    p.add_argument("--questions-file", default="questions.jsonl", help="name inside --data")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--force-new", action="store_true",
                   help="start over in a fresh sibling folder (OUT-2, OUT-3, ...) when OUT exists; OUT is kept")
    p.add_argument("--max-consecutive-failures", type=int, default=10, metavar="N",
                   help="give up after N failed questions in a row, keeping every finished row (default 10; 0 = never)")
    p.set_defaults(func=run_eval)

    m = subparsers.add_parser("merge-results", help="merge and de-duplicate sharded results, rewrite the summary")
    m.add_argument("--out", required=True, help="results directory holding shard_<i>/")
    m.add_argument("--vsi", action="store_true", help="merge VSI-Bench results (results_vsi_mcq.jsonl)")
    m.add_argument("--no-plots", action="store_true")
    m.set_defaults(func=run_merge)

    v = subparsers.add_parser("eval-vsi", help="evaluate a model on VSI-Bench MCQ (paper Table 4 layout)")
    v.add_argument("--data", required=True, help="directory with test.jsonl, frame_cache/, pruned_ids.txt")
    v.add_argument("--out", required=True, help="results directory")
    _model_args(v)
    v.add_argument("--subset", choices=("full", "debiased", "pruned"), default="full")
    v.add_argument("--pruned-ids", help="pruned-ids file (default <data>/pruned_ids.txt)")
    v.add_argument("--num-frames", type=int, default=32, help="cached frames per video (default 32)")
    v.add_argument("--sample-size", type=int)
    v.add_argument("--seed", type=int, default=42)
    v.set_defaults(func=run_vsi)


def _load(args: argparse.Namespace) -> Any:
    from dyn3d.eval.registry import coerce_value, load_model, parse_spec

    kind, _ = parse_spec(args.model)
    opts: dict[str, Any] = {}
    for kv in args.model_arg:
        key, sep, value = kv.partition("=")
        if not sep or not key:
            raise ValueError(f"--model-arg must be KEY=VALUE, got {kv!r}")
        opts[key.strip().replace("-", "_")] = coerce_value(value)
    for key in _SHORTCUTS:
        val = getattr(args, key, None)
        if val is not None:
            if kind not in ("hf", "tiny", "internvl", "openai", "vllm", "py"):
                raise ValueError(f"--{key.replace('_', '-')} does not apply to {kind!r}")
            opts[key] = val
    if getattr(args, "trust_remote_code", False):
        if kind not in ("hf", "internvl"):
            raise ValueError(f"--trust-remote-code does not apply to {kind!r}")
        opts["trust_remote_code"] = True
    if kind == "visual-change":
        # fitted on the training questions' own frames, which live beside the evaluated ones
        opts.setdefault("data_root", getattr(args, "data", None))
        opts.setdefault("frame_set", getattr(args, "frame_set", None) or DEFAULT_FRAME_SET)
    return load_model(args.model, **opts)


def run_eval(args: argparse.Namespace) -> int:
    from dyn3d.eval import EvalConfig, evaluate
    from dyn3d.eval.config import PROTOCOLS, parse_types
    from dyn3d.eval.registry import parse_spec

    # checked before the model loads, so a typo costs no checkpoint load
    if args.frames not in FRAMES_MODES:
        raise ValueError(f"unknown --frames {args.frames!r}; expected one of {', '.join(FRAMES_MODES)}")
    if args.protocol not in PROTOCOLS:
        raise ValueError(f"unknown --protocol {args.protocol!r}; expected one of {', '.join(PROTOCOLS)}")
    kind, _ = parse_spec(args.model)
    if args.protocol == "likelihood" and kind not in ("hf", "tiny"):
        raise ValueError(f"--protocol likelihood needs an hf: model, got {args.model!r}")
    cfg = EvalConfig(
        frame_set=args.frame_set,
        frames_mode=args.frames,
        protocol=args.protocol,
        types=parse_types(args.types),
        batch_size=args.batch_size,
        sample_size=args.sample_size,
        seed=args.seed,
        sample_file=args.sample_file,
        option_shuffle=args.option_shuffle,
        questions_file=args.questions_file,
        progress=not args.no_progress,
        plots=not args.no_plots,
        max_consecutive_failures=args.max_consecutive_failures,
    )
    import contextlib

    from dyn3d.eval.run import dist_env
    from dyn3d.eval.settings import fresh_folder
    from dyn3d.io.lock import exclusive_lock

    out = args.out
    if args.force_new:
        if dist_env()[1] > 1:  # each rank would pick its own fresh folder
            raise ValueError("--force-new needs a single process; with several ranks pass a new --out")
        out = fresh_folder(args.out)
        if str(out) != str(args.out):
            print(f"dyn3d bench eval: --force-new: starting over in {out} ({args.out} is kept)")
    # lock before the model loads, so a second run on OUT refuses at once (several ranks: evaluate
    # locks each rank's shard folder itself)
    with exclusive_lock(out) if dist_env()[1] == 1 else contextlib.nullcontext():
        summary = evaluate(args.data, _load(args), out, cfg, model_name=args.model)
    _print(summary)
    return 0


def run_merge(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dyn3d.eval.results import merge_results

    out = Path(args.out)
    if args.vsi:
        from dyn3d.eval.vsi import RESULTS_NAME, summarize_vsi, write_vsi_reports

        rows = merge_results(out, RESULTS_NAME)
        summary = summarize_vsi(rows)
        write_vsi_reports(summary, out)
    else:
        from dyn3d.eval.report import summarize, write_reports
        from dyn3d.eval.results import read_summary

        rows = merge_results(out)
        protocol = (read_summary(out / "summary.json") or {}).get("protocol")
        summary = summarize(rows, protocol=protocol)
        write_reports(summary, out, plots=not args.no_plots)
    print(f"merged {len(rows)} rows into {out}")
    _print(summary)
    return 0


def run_vsi(args: argparse.Namespace) -> int:
    import contextlib

    from dyn3d.eval.run import dist_env
    from dyn3d.eval.vsi import evaluate_vsi
    from dyn3d.io.lock import exclusive_lock

    # one run per results folder, as for bench eval (several ranks share OUT: no lock there)
    with exclusive_lock(args.out) if dist_env()[1] == 1 else contextlib.nullcontext():
        return _run_vsi(args, evaluate_vsi)


def _run_vsi(args: argparse.Namespace, evaluate_vsi: Any) -> int:
    summary = evaluate_vsi(
        args.data, _load(args), args.out, subset=args.subset, pruned_ids=args.pruned_ids,
        num_frames=args.num_frames, batch_size=args.batch_size, sample_size=args.sample_size,
        seed=args.seed, model_name=args.model, progress=not args.no_progress,
    )
    _print(summary)
    return 0


def _print(summary: dict[str, Any]) -> None:
    if "total" not in summary:
        return
    print(f"questions {summary['total']}  accuracy {100 * summary['accuracy']:.2f} %  "
          f"parse rate {100 * summary['parse_rate']:.2f} %")
    for d in summary.get("by_dimension", []) + summary.get("by_task", []):
        name = d.get("dimension") or d.get("task")
        print(f"  {name:<16} {d['total']:>6}  {100 * d['accuracy']:6.2f} %")
