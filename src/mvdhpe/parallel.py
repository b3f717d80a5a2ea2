"""Per-frame work in worker processes, results in input order (the same for any number of workers).

Workers are started with ``spawn`` (no state inherited from the parent, so threads of OpenCV or
of an inference runtime there cannot deadlock a child); each receives the shared, read-only
context once (``initializer``), then items in chunks.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from .errors import InputError

log = logging.getLogger(__name__)

_context: Any = None  # a worker's shared context (set by _init)
PR_SET_PDEATHSIG = 1  # prctl option (linux/prctl.h): signal this process when its parent ends


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def worker_count(workers: int | None) -> int:
    """``workers`` as a count: 0 or None = every available core.

    Raises:
        InputError: a negative count.
    """
    if workers is None or workers == 0:
        return available_cores()
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 0:
        raise InputError(f"workers must be 0 (every core) or a positive whole number, got {workers!r}")
    return workers


def die_with(parent_pid: int) -> None:
    """In a worker process: end when ``parent_pid`` ends (on Linux the kernel kills it,
    PR_SET_PDEATHSIG), so a killed run leaves no worker behind."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    try:
        os.kill(parent_pid, 0)  # it may have ended before prctl took effect
    except ProcessLookupError:
        os._exit(1)


def _init(parent_pid: int, make_context: Callable[..., Any], args: tuple) -> None:
    global _context
    die_with(parent_pid)
    _context = make_context(*args)


def _call(job: tuple[Callable[[Any, Any], Any], Any]) -> Any:
    fn, item = job
    return fn(_context, item)


def ordered_map(
    fn: Callable[[Any, Any], Any], items: Sequence[Any], workers: int, make_context: Callable[..., Any],
    context_args: tuple = (), min_items_per_worker: int = 4,
) -> Iterator[Any]:  # fmt: skip
    """``fn(context, item)`` for every item, yielded in the items' order.

    Args:
        fn, make_context: module-level functions (a worker imports them by name).
        workers: processes to use; 1 (or too few items to share) runs here, in this process.
        context_args: arguments of ``make_context``, sent to each worker once.
    """
    n = min(worker_count(workers), max(1, len(items) // min_items_per_worker))
    if n <= 1:
        context = make_context(*context_args)
        yield from (fn(context, item) for item in items)
        return
    chunk = max(1, len(items) // (8 * n))
    log.debug("%d items in %d worker processes, chunks of %d", len(items), n, chunk)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        n, mp_context=ctx, initializer=_init, initargs=(os.getpid(), make_context, context_args)
    ) as pool:
        yield from pool.map(_call, _jobs(fn, items), chunksize=chunk)


def _jobs(fn, items: Iterable[Any]) -> Iterator[tuple]:
    return ((fn, item) for item in items)
