"""Dyn-3D evaluation: the resumable, sharded loop that asks a model every question.

The pipeline of :func:`evaluate`:

1. read ``<data>/questions.jsonl`` (benchmark.md §9.1) and validate every row
   (:mod:`dyn3d.eval.questions`);
2. keep the requested ``types``, select rows (``sample_size``/``seed`` or ``sample_file``), expand B17 rows into option-shuffled
   variants when ``option_shuffle`` > 0 (evaluation.md §5), take this rank's shard
   (:func:`rank_rows`: accelerate's ``split_between_processes`` under torchrun / accelerate launch);
3. skip ids already present in any result file under ``out`` (resume, :mod:`dyn3d.eval.results`);
4. for each batch: pose the :class:`~dyn3d.models.base.Query` objects (:mod:`dyn3d.eval.prompt`),
   with their frames replaced by the vision ablation ``frames_mode`` (:mod:`dyn3d.eval.frames_mode`),
   ask the model (``generate``) or score each option's text (``likelihood``), parse the responses (:func:`dyn3d.eval.answer_parser.parse_answer`), append one JSON line per question
   to ``results.jsonl`` and flush — a killed run loses at most the batch in flight;
5. with several ranks: barrier (accelerate's ``wait_for_everyone``), then rank 0 merges ``shard_<i>/results.jsonl`` (de-duplicated by id,
   later shard wins, sorted by ``str(id)``) into ``out/results.jsonl``;
6. write ``summary.json``, ``tables.md`` and the plots (:mod:`dyn3d.eval.report`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from dyn3d.bench.questions.per_frame_set import questions_file_for
from dyn3d.eval.config import EvalConfig, model_protocol, protocol_info, renamed_frames
from dyn3d.eval.frames_mode import apply_frames_mode
from dyn3d.eval.prompt import make_queries, shuffle_options
from dyn3d.eval.questions import load_questions, question_digest, select_rows, shard_rows
from dyn3d.eval.registry import canonical_spec, load_model
from dyn3d.eval.report import summarize, write_reports
from dyn3d.eval.results import (
    RESULTS_NAME,
    default_row,
    done_ids,
    latest_rows,
    merge_results,
    read_results,
    repair_tail,
    result_files,
)
from dyn3d.eval.settings import check_settings, run_settings
from dyn3d.io.jsonl import append_jsonl
from dyn3d.io.lock import exclusive_lock
from dyn3d.models.base import (
    ContextLengthError,
    FailedResponse,
    ModelUnavailableError,
    Query,
    respond,
)

__all__ = ["run_queries", "dist_env", "barrier", "rank_rows", "evaluate", "LikelihoodScorer", "filter_types"]


class LikelihoodScorer:
    """The ``likelihood`` protocol as a :class:`~dyn3d.models.base.QueryModel`: each option's text is
    scored by its summed token log-likelihood as the model's response to the prompt (lmms-eval's
    ``multiple_choice`` output type) and the answer is the letter of the best option.

    The scores of the last batch are kept in :attr:`scores` (``{query id: [(sum, mean), ...]}``) so the
    result rows can record them.

    Raises:
        ValueError: the model has no ``option_loglikelihood_stats`` (only ``hf:`` models do).
    """

    def __init__(self, model: Any, model_name: str = "model") -> None:
        if not callable(getattr(model, "option_loglikelihood_stats", None)):
            raise ValueError(
                f"protocol 'likelihood' needs an hf: model (HFPolicy); {model_name!r} is a "
                f"{type(model).__name__}, which cannot score option texts"
            )
        self.model = model
        self.scores: dict[str, list[tuple[float, float]]] = {}

    def __getattr__(self, name: str) -> Any:  # max_new_tokens, dtype, device … of the wrapped model
        if name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)

    def answer(self, queries: Sequence[Query]) -> list[str]:
        from dyn3d.spec import OPTION_LETTERS

        out = []
        for q in queries:
            if not q.options:
                raise ValueError(f"protocol 'likelihood': question {q.id!r} has no options to score")
            try:
                stats = self.model.option_loglikelihood_stats(q.frames, q.prompt, q.options)
            except ContextLengthError as err:  # a failed row with its reason; the run goes on
                out.append(FailedResponse(str(err)))
                continue
            pairs = [(float(s), float(s) / max(int(n), 1)) for s, n in stats]
            self.scores[q.id] = pairs
            sums = [s for s, _ in pairs]
            out.append(f"<answer>{OPTION_LETTERS[sums.index(max(sums))]}</answer>")
        return out

    def make_row(self, q: Query, response: str, model_name: str, time_s: float) -> dict[str, Any]:
        row = default_row(q, response, model_name, time_s)
        pairs = self.scores.pop(q.id, [])
        row["option_loglik_sum"] = [round(s, 6) for s, _ in pairs]
        row["option_loglik_mean"] = [round(m, 6) for _, m in pairs]
        return row


def filter_types(rows: Sequence[dict[str, Any]], types: Sequence[str] | None, where: str = "questions") -> list[dict[str, Any]]:
    """The rows whose ``type_id`` (else ``type_name``) is in ``types``; ``None`` keeps every row.

    Raises:
        ValueError: no row has one of the types (the message lists the types present).

    Example:
        >>> filter_types([{"type_name": "B1"}, {"type_name": "B7"}], ["B7"])
        [{'type_name': 'B7'}]
    """
    if not types:
        return list(rows)
    wanted = {str(t).upper() for t in types}
    kept = [r for r in rows if str(r.get("type_id") or r.get("type_name") or "").upper() in wanted]
    if not kept:
        present = sorted({str(r.get("type_id") or r.get("type_name")) for r in rows})
        raise ValueError(f"--types {','.join(types)}: no question of these types in {where} (present: {', '.join(present)})")
    return kept


def run_queries(
    model: Any,
    queries: Sequence[Query],
    results_path: str | Path,
    *,
    model_name: str = "model",
    batch_size: int = 8,
    skip_ids: Iterable[str] = (),
    make_row: Callable[[Query, str, str, float], dict[str, Any]] = default_row,
    extra_fields: dict[str, Any] | None = None,
    progress: bool = True,
    desc: str = "eval",
    max_consecutive_failures: int | None = 10,
) -> list[dict[str, Any]]:
    """Ask ``model`` every query not in ``skip_ids`` and append one result row per query.

    Rows are written and flushed after each batch, so an interrupted run loses at most the batch in
    flight; a partial last line from a killed writer is removed before appending (a complete last
    row whose newline alone is missing is kept).

    A :class:`~dyn3d.models.base.FailedResponse` (an endpoint that kept failing) becomes a failed
    row: its ``error`` field says why, it has no answer and is not scored, and a resume asks it
    again.

    Raises:
        ModelUnavailableError: ``max_consecutive_failures`` questions in a row failed (``None`` or
            0: never give up); every row written so far is kept.

    Returns:
        the rows written by this call.
    """
    path = Path(results_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    repair_tail(path)
    skip = {str(i) for i in skip_ids}
    todo = [q for q in queries if q.id not in skip]
    written: list[dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(todo), desc=desc, unit="q", dynamic_ncols=True)
    correct = parsed = 0
    failures, last_error = 0, ""
    with path.open("a", encoding="utf-8") as f:
        for start in range(0, len(todo), batch_size):
            batch = todo[start : start + batch_size]
            t0 = time.perf_counter()
            responses = respond(model, batch)
            dt = (time.perf_counter() - t0) / len(batch)
            batch_rows = []
            for q, resp in zip(batch, responses):
                r = make_row(q, resp, model_name, dt)
                if extra_fields:
                    r.update(extra_fields)
                if isinstance(resp, FailedResponse):
                    r.update(predicted_answer=None, is_correct=False, predicted_text=None, error=resp.error)
                    failures, last_error = failures + 1, resp.error
                else:
                    failures = 0
                correct += bool(r.get("is_correct"))
                parsed += r.get("predicted_answer") is not None
                batch_rows.append(r)
            # one durable append per batch; a model's score may be -inf (likelihood), so NaN/inf pass
            append_jsonl(f, batch_rows, allow_nan=True)
            written.extend(batch_rows)
            if bar is not None:
                bar.update(len(batch))
                n = len(written)
                bar.set_postfix(acc=f"{100 * correct / n:.1f}%", parsed=f"{100 * parsed / n:.0f}%")
            if max_consecutive_failures and failures >= max_consecutive_failures:
                if bar is not None:
                    bar.close()
                raise ModelUnavailableError(
                    f"{model_name}: {failures} questions in a row failed, giving up (last error: "
                    f"{last_error}); the rows written so far are kept in {path}; rerun the same "
                    "command to resume (failed rows are asked again)"
                )
    if bar is not None:
        bar.close()
    return written


def dist_env() -> tuple[int, int]:
    """``(rank, world_size)`` from ``RANK``/``WORLD_SIZE`` (torchrun, accelerate); ``(0, 1)``."""
    try:
        return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
    except ValueError as err:
        raise ValueError(f"RANK/WORLD_SIZE must be integers: {err}") from err


def _launched(world_size: int) -> bool:
    """Several processes with a rendezvous (torchrun, accelerate launch): a process group can form."""
    return world_size > 1 and "MASTER_ADDR" in os.environ


def _process_state(rank: int, world_size: int) -> Any:
    """accelerate's ``PartialState`` of this launch, checked against ``(rank, world_size)``."""
    try:
        from accelerate import PartialState
    except ImportError as err:
        raise ValueError(f"evaluation with {world_size} processes needs accelerate: pip install "
                         "'dyn3d[vlm]'") from err
    import torch

    # without an accelerator, accelerate forms a (gloo) group only when told it runs on CPU
    state = PartialState(cpu=not torch.accelerator.is_available())
    if (state.process_index, state.num_processes) != (rank, world_size):
        raise ValueError(f"rank {rank} of {world_size} (RANK/WORLD_SIZE) disagrees with accelerate's process "
                         f"{state.process_index} of {state.num_processes}")
    return state


def rank_rows(rows: Sequence[Any], rank: int, world_size: int) -> list[Any]:
    """This rank's share of ``rows``: every row goes to exactly one rank.

    Launched processes (torchrun, accelerate launch: ``MASTER_ADDR`` set) split with accelerate's
    ``PartialState.split_between_processes`` (contiguous blocks, the first ``len % world`` ranks one
    row more). A shard run by hand (``rank`` / ``world_size`` given, no rendezvous) takes
    ``rows[rank::world_size]`` (:func:`dyn3d.eval.questions.shard_rows`). Either way a resume reads
    every shard's results, so rows are never asked twice.

    Example:
        >>> rank_rows(list(range(7)), 0, 1), rank_rows(list(range(7)), 1, 3)
        ([0, 1, 2, 3, 4, 5, 6], [1, 4])
    """
    if not _launched(world_size):
        return shard_rows(rows, rank, world_size)
    with _process_state(rank, world_size).split_between_processes(list(rows)) as mine:
        return list(mine)


def barrier(world_size: int) -> bool:
    """Wait for every rank (accelerate's ``wait_for_everyone``) when the processes were launched
    together; ``False`` for a shard run by hand (no rendezvous: its rows are merged later)."""
    if world_size <= 1:
        return True
    if not _launched(world_size):
        return False
    _process_state(*dist_env()).wait_for_everyone()
    return True


def _exclusive_output(func: Callable[..., dict[str, Any]]) -> Callable[..., dict[str, Any]]:
    """Hold the output folder's lock (:func:`dyn3d.io.lock.exclusive_lock`) while ``func`` runs.

    One process: ``out``. Several ranks: each locks its ``out/shard_<rank>``, and rank 0 ``out``
    too (it merges there), so a second run on the same folder refuses at once.
    """

    @functools.wraps(func)
    def run(data: Any, model: Any, out: Any, config: EvalConfig | None = None, **kw: Any) -> dict[str, Any]:
        env_rank, env_world = dist_env()
        rank = kw.get("rank", getattr(config, "rank", None))
        world = kw.get("world_size", getattr(config, "world_size", None))
        rank = env_rank if rank is None else rank
        world = env_world if world is None else world
        with contextlib.ExitStack() as stack:
            if world == 1 or rank == 0:
                stack.enter_context(exclusive_lock(out))
            if world > 1:
                stack.enter_context(exclusive_lock(Path(out) / f"shard_{rank}"))
            return func(data, model, out, config, **kw)

    return run


@_exclusive_output
def evaluate(
    data: str | Path,
    model: Any,
    out: str | Path,
    config: EvalConfig | None = None,
    *,
    model_name: str | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Evaluate ``model`` on a built Dyn-3D benchmark.

    Args:
        data: benchmark directory (``questions.jsonl``, ``frames/``, ``metadata/``).
        model: a :class:`~dyn3d.models.base.VLM` or :class:`~dyn3d.models.base.QueryModel`, or a
            model spec string for :func:`dyn3d.eval.load_model` (``"random"``, ``"hf:PATH"``, …).
        out: results directory (created). Holds ``results.jsonl``, ``summary.json``, ``tables.md``
            and plots; shards write ``shard_<rank>/results.jsonl``.
        config: :class:`~dyn3d.eval.config.EvalConfig`; keyword ``overrides`` replace its fields.
        model_name: stored in every row; defaults to the spec string or the class name.

    Returns:
        the summary (merged over shards on rank 0; this shard's elsewhere).

    Example:
        >>> import json, tempfile
        >>> from pathlib import Path
        >>> d = Path(tempfile.mkdtemp())
        >>> q = {"id": 1, "scene_id": "s", "trajectory_name": "fast", "type_name": "B1",
        ...      "question": "How far?\\nA. 1 m\\nB. 2 m\\nC. 3 m\\nD. 4 m", "correct_answer": "B"}
        >>> _ = (d / "questions.jsonl").write_text(json.dumps(q) + "\\n")
        >>> evaluate(d, "oracle", d / "res", progress=False, plots=False)["accuracy"]
        1.0
    """
    cfg = dataclasses.replace(config or EvalConfig(), **renamed_frames(overrides))  # frames: the old frame_set
    data, out = Path(data), Path(out)
    if isinstance(model, str):
        model_name = model_name or model
        model = load_model(model)
    if model_name:
        model_name = canonical_spec(model_name)  # "prior:X" is recorded as "type-prior:X"
    model_name = model_name or getattr(model, "name", type(model).__name__)
    rank, world = dist_env()
    rank = cfg.rank if cfg.rank is not None else rank
    world = cfg.world_size if cfg.world_size is not None else world

    qfile = questions_file_for(data, cfg.frame_set, cfg.questions_file)  # questions_<set>.jsonl, checked
    all_rows = load_questions(qfile)
    rows = filter_types(all_rows, cfg.types, str(qfile))
    rows = select_rows(rows, cfg.sample_size, cfg.seed, cfg.sample_file)
    if cfg.option_shuffle:
        wanted = set(cfg.shuffle_types)
        rows = [
            v
            for r in rows
            if str(r.get("type_id") or r["type_name"]) in wanted
            for v in shuffle_options(r, cfg.option_shuffle)
        ]
        if not rows:
            raise ValueError(f"option_shuffle: no question of type {sorted(wanted)} in {data}")
    mine = rank_rows(rows, rank, world) if cfg.rank is None else shard_rows(rows, rank, world)
    check_held_out = getattr(model, "check_held_out", None)  # a fitted baseline's own test-set check
    if callable(check_held_out):
        check_held_out(rows, str(qfile))
    out.mkdir(parents=True, exist_ok=True)
    # the rows are checked before the settings file is written, so a refused run records nothing;
    # rows written before frames modes and protocols existed were real-frame, generate rows
    done = done_ids(
        out,
        expect={"model": model_name, "frame_set": cfg.frame_set, "frames_mode": cfg.frames_mode,
                "protocol": cfg.protocol},
        defaults={"frames_mode": "real", "protocol": "generate"},
        digests={str(r["id"]): question_digest(r) for r in mine},  # a changed question is re-asked
    )
    check_settings(out, run_settings(cfg, model_name, model))  # a resume never mixes two settings
    asker: Any = model
    make_row = default_row
    if cfg.protocol == "likelihood":
        asker = LikelihoodScorer(model, model_name)
        make_row = asker.make_row
    results_path = out / (RESULTS_NAME if world == 1 else f"shard_{rank}/{RESULTS_NAME}")
    frames_root = Path(cfg.frames_root) if cfg.frames_root else data / "frames"
    meta_root = Path(cfg.metadata_root) if cfg.metadata_root else data / "metadata"
    queries = make_queries([r for r in mine if str(r["id"]) not in done], frames_root, cfg.frame_set, meta_root)
    queries = apply_frames_mode(
        queries, cfg.frames_mode, all_rows=all_rows, frames_root=frames_root, frame_set=cfg.frame_set,
        metadata_root=meta_root, seed=cfg.seed, blank_dir=out / "blank_frames",
    )
    run_queries(
        asker,
        queries,
        results_path,
        model_name=model_name,
        batch_size=cfg.batch_size,
        make_row=make_row,
        extra_fields={"frame_set": cfg.frame_set, "frames_mode": cfg.frames_mode, "protocol": cfg.protocol},
        progress=cfg.progress,
        desc=f"eval[{rank}/{world}]" if world > 1 else "eval",
        max_consecutive_failures=cfg.max_consecutive_failures,
    )

    protocol = protocol_info(cfg, model_name, world_size=world, **model_protocol(model))
    if world > 1:
        if not (barrier(world) and cfg.merge):
            return summarize(read_results(results_path), protocol=protocol)
        if rank != 0:
            return summarize(read_results(results_path), protocol=protocol)
    all_rows = merge_results(out) if (world > 1 or len(result_files(out)) > 1) else read_results(results_path)
    wanted_ids = {str(r["id"]) for r in rows}
    # a retried failed row is replaced by its retry; rows still failed are not answered
    all_rows = latest_rows(r for r in all_rows if str(r["id"]) in wanted_ids)
    failed = sum(1 for r in all_rows if r.get("error"))
    all_rows = [r for r in all_rows if not r.get("error")]
    protocol["frames_per_question"] = {
        str(k): v for k, v in sorted(Counter(len(r.get("frame_paths") or []) for r in all_rows).items())
    }
    summary = summarize(all_rows, protocol=protocol, expected=len(rows))
    if failed:
        summary["failed"] = failed  # counted in "missing" too
    if cfg.merge:
        write_reports(summary, out, plots=cfg.plots)
    return summary
