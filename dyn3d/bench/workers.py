"""How a build spreads its work over the CPU without oversubscribing it.

The videos of a scene are independent until its questions are made, so the build renders several
at once: each in its own thread, with **one** intra-op torch thread (and one OpenCV thread) per
worker, so that ``workers`` threads run in all. The default number of workers is torch's intra-op
thread budget (``torch.get_num_threads()``: the usable cores, or ``OMP_NUM_THREADS`` when set), so a
default build uses each core once and ``OMP_NUM_THREADS=1`` gives the sequential build. Threads, not
processes: torch and OpenCV release the GIL inside their kernels, the Gaussians are shared rather
than copied, and user callables (trajectory functions, samplers) need not be picklable.

Every worker runs the same single-threaded kernels as a one-worker build, so the outputs do not
depend on the number of workers (tests/test_build_workers.py compares the bytes).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

__all__ = ["ordered_map", "resolve_workers", "worker_threads"]

T = TypeVar("T")
R = TypeVar("R")


def resolve_workers(requested: int, tasks: int) -> int:
    """Workers for ``tasks`` jobs: ``requested``, or torch's intra-op budget when 0; at most
    ``tasks``, at least 1.

    Example:
        >>> resolve_workers(4, 2), resolve_workers(3, 10), resolve_workers(1, 0)
        (2, 3, 1)
    """
    if requested < 0:
        raise ValueError(f"workers must be >= 0 (0 = auto), got {requested}")
    if requested == 0:
        import torch

        requested = torch.get_num_threads()
    return max(1, min(int(requested), int(tasks)))


@contextlib.contextmanager
def worker_threads(workers: int) -> Iterator[None]:
    """While ``workers > 1``: one intra-op thread for torch and for OpenCV (restored afterwards), so
    ``workers`` threads share the cores instead of ``workers × cores``. One worker changes nothing.

    Example:
        >>> import torch
        >>> before = torch.get_num_threads()
        >>> with worker_threads(2):
        ...     torch.get_num_threads()
        1
        >>> torch.get_num_threads() == before
        True
    """
    if workers <= 1:
        yield
        return
    import cv2
    import torch

    torch_before, cv2_before = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        torch.set_num_threads(torch_before)
        cv2.setNumThreads(cv2_before)


def ordered_map(fn: Callable[[T], R], items: Iterable[T], workers: int) -> Iterator[R]:
    """``fn`` over ``items`` on ``workers`` threads, results yielded in the order of ``items`` (as
    each becomes ready, so the caller works on the first while the others run). The first
    exception is raised in the caller and the jobs not yet started are cancelled. With one worker,
    ``fn`` runs in the caller's thread, one item at a time.

    Example:
        >>> list(ordered_map(lambda x: x * x, [3, 1, 2], workers=2))
        [9, 1, 4]
    """
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        for x in items:
            yield fn(x)
        return
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="dyn3d-build")
    try:
        futures = [pool.submit(fn, x) for x in items]
        for f in futures:
            yield f.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
