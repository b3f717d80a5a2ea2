"""Per-frame work in worker processes or on a Ray cluster, results in input order (the same for
any number of workers, and for either engine).

Local workers are started with ``spawn`` (no state inherited from the parent, so threads of
OpenCV or of an inference runtime there cannot deadlock a child); each receives the shared,
read-only context once (``initializer``), then items in chunks. Inside :func:`using_engine`
with a Ray engine, the same functions run as Ray tasks: the context goes into Ray's object
store once, each task takes a chunk of items, and every worker node must have mvdhpe installed
and see the session's files under the same paths (a shared file system).
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
import socket
import sys
import tempfile
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import InputError

log = logging.getLogger(__name__)

_context: Any = None  # a worker's shared context (set by _init)
PR_SET_PDEATHSIG = 1  # prctl option (linux/prctl.h): signal this process when its parent ends
ENGINES = ("local", "ray")
RAY_CHUNKS_PER_CPU = 4  # tasks per cluster CPU of one ordered_map (balance against per-task overhead)
CHUNKS_AHEAD = 2  # chunks per worker (or cluster CPU) submitted ahead of the results being yielded


@dataclass(frozen=True)
class Engine:
    """Where :func:`ordered_map` runs its items.

    Attributes:
        kind: "local" (worker processes on this machine) or "ray" (tasks on a Ray cluster).
        address: Ray cluster to join ("auto", "ray://head:10001", "10.0.0.5:6379"); None starts a
            Ray instance on this machine for the time of :func:`using_engine`.
    """

    kind: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ENGINES:
            raise InputError(f"unknown engine {self.kind!r}; engines are {', '.join(ENGINES)}")
        if self.address is not None and self.kind != "ray":
            raise InputError("an engine address is for the ray engine (--engine ray --address ADDR)")


_engine = Engine()


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


MEMORY_PER_WORKER = 1 << 30  # bytes of memory an automatic worker count leaves each worker (1 GiB)


def worker_count(workers: int | None) -> int:
    """``workers`` as a count: 0 or None = every available core, at most one per GiB of memory
    (each worker holds its own copy of the session's detections and of the libraries).

    Raises:
        InputError: a negative count.
    """
    if workers is None or workers == 0:
        try:
            memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (AttributeError, ValueError, OSError):  # not on a POSIX system
            memory = 0
        return max(1, min(available_cores(), memory // MEMORY_PER_WORKER)) if memory else available_cores()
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


@contextmanager
def using_engine(engine: Engine) -> Iterator[Engine]:
    """Run every :func:`ordered_map` inside on ``engine`` (a Ray engine joins or starts Ray here,
    and shuts down what it started on leaving).

    Raises:
        InputError: the ray engine without Ray installed, or a cluster that cannot be reached.
    """
    global _engine
    started = False
    if engine.kind == "ray":
        started = _start_ray(engine.address)
    previous, _engine = _engine, engine
    try:
        yield engine
    finally:
        _engine = previous
        if started:
            import ray

            ray.shutdown()


def _start_ray(address: str | None) -> bool:
    """Connect to (or start) Ray; True when this call started it."""
    try:
        import ray
    except ImportError:
        raise InputError("the ray engine needs Ray: pip install 'mvdhpe[ray]'") from None
    if ray.is_initialized():
        return False
    _check_reachable(address)
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise InputError(f"cannot reach the Ray cluster at {address!r}: {exc}") from None
    log.info("Ray: %s CPUs", ray.cluster_resources().get("CPU"))
    return True


def _check_reachable(address: str | None, timeout_s: float = 5.0) -> None:
    """A ``host:port`` (or ``ray://host:port``) address must accept a connection (Ray itself would
    wait for minutes); ``auto`` and None are left to Ray, which answers at once."""
    if address is None or address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"a Ray address is auto, HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise InputError(f"cannot reach the Ray cluster at {address!r} ({exc}); is its head node running?") from None


def ordered_map(
    fn: Callable[[Any, Any], Any], items: Sequence[Any], workers: int, make_context: Callable[..., Any],
    context_args: tuple = (), min_items_per_worker: int = 4,
) -> Iterator[Any]:  # fmt: skip
    """``fn(context, item)`` for every item, yielded in the items' order; the items go out in chunks, at
    most :data:`CHUNKS_AHEAD` per worker ahead of the one being yielded, so that a long recording's
    results do not pile up here while the caller consumes them.

    Args:
        fn, make_context: module-level functions (a worker imports them by name).
        workers: processes to use; 1 (or too few items to share) runs here, in this process.
            On the Ray engine the cluster's CPUs count instead.
        context_args: arguments of ``make_context``, sent to each worker once.
    """
    if _engine.kind == "ray" and items:
        yield from _ray_map(fn, items, make_context, context_args)
        return
    n = min(worker_count(workers), max(1, len(items) // min_items_per_worker))
    if n <= 1:
        context = make_context(*context_args)
        yield from (fn(context, item) for item in items)
        return
    chunk = max(1, len(items) // (8 * n))
    log.debug("%d items in %d worker processes, chunks of %d", len(items), n, chunk)
    with tempfile.TemporaryDirectory(prefix="mvdhpe-workers-", ignore_cleanup_errors=True) as shared, \
            worker_pool(n, make_context, _for_workers(context_args, Path(shared))) as pool:  # fmt: skip
        yield from _windowed(lambda part: pool.submit(_call, fn, part), Future.result, _chunks(items, chunk),
                             CHUNKS_AHEAD * n)  # fmt: skip


def _for_workers(context_args: tuple, folder: Path) -> tuple:
    """``context_args`` with each argument that has a ``for_workers(folder)`` method replaced by what it
    returns: a copy whose bulk arrays are memory-mapped from files under ``folder``, which every
    worker maps instead of receiving (and holding) a pickled copy of its own."""
    return tuple(arg.for_workers(folder) if hasattr(arg, "for_workers") else arg for arg in context_args)


def worker_pool(n: int, make_context: Callable[..., Any], context_args: tuple = ()) -> ProcessPoolExecutor:
    """``n`` spawned worker processes, each with ``make_context(*context_args)`` made once and ended
    with this process."""
    ctx = multiprocessing.get_context("spawn")
    return ProcessPoolExecutor(n, mp_context=ctx, initializer=_init, initargs=(os.getpid(), make_context, context_args))


class Worker:
    """One spawned worker process for low-latency calls: ``send(fn, item)`` hands it ``fn(context,
    item)`` (its context made once by ``make_context(*context_args)``), ``receive()`` waits for the
    answer. A pipe and no helper threads, so an answer is there as soon as it is computed (an
    executor's threads would wait for this process's busy thread). It ends with this process or
    on :meth:`close`.

    Raises (``receive``):
        RuntimeError: the worker process ended; otherwise the call's own exception.
    """

    def __init__(self, make_context: Callable[..., Any], context_args: tuple = ()):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_serve, args=(child, os.getpid(), make_context, context_args), daemon=True)
        self._process.start()
        child.close()

    def send(self, fn: Callable[[Any, Any], Any], item: Any) -> None:
        self._conn.send((fn, item))

    def receive(self) -> Any:
        try:
            ok, value = self._conn.recv()
        except (EOFError, OSError):
            raise RuntimeError(f"the worker process ended (exit code {self._process.exitcode})") from None
        if not ok:
            raise value
        return value

    def close(self) -> None:
        if self._process.is_alive():
            try:
                self._conn.send(None)
            except OSError:
                pass
            self._process.join(timeout=5)
            if self._process.is_alive():
                self._process.kill()
        self._conn.close()


def _serve(conn, parent_pid: int, make_context: Callable[..., Any], args: tuple) -> None:
    """A :class:`Worker`'s loop: answer (True, result) or (False, exception) to each call until None."""
    die_with(parent_pid)
    context = make_context(*args)
    while (call := conn.recv()) is not None:
        fn, item = call
        try:
            conn.send((True, fn(context, item)))
        except Exception as exc:  # handed to the caller, which raises it
            conn.send((False, exc))


def _call(fn: Callable[[Any, Any], Any], part: list) -> list:
    """In a worker: ``fn(context, item)`` for each item of a chunk."""
    return [fn(_context, item) for item in part]


def _chunks(items: Sequence[Any], size: int) -> Iterator[list]:
    return (list(items[i : i + size]) for i in range(0, len(items), size))


def _windowed(submit: Callable[[list], Any], result: Callable[[Any], list], chunks: Iterable[list],
              ahead: int) -> Iterator[Any]:  # fmt: skip
    """The results of every chunk's ``submit``-ted task, item by item in the chunks' order, with at most
    ``ahead`` tasks submitted and not yet yielded (so that results never pile up here)."""
    pending: deque = deque()
    for part in chunks:
        if len(pending) >= ahead:
            yield from result(pending.popleft())
        pending.append(submit(part))
    while pending:
        yield from result(pending.popleft())


_ray_contexts: dict[str, Any] = {}  # in a Ray worker: the context of the map it last served


def _ray_map(fn, items: Sequence[Any], make_context, context_args: tuple) -> Iterator[Any]:
    """:func:`ordered_map` as Ray tasks, one per chunk of items, gathered in order."""
    import ray

    cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
    size = max(1, -(-len(items) // (RAY_CHUNKS_PER_CPU * cpus)))
    spec = ray.put((make_context, context_args))
    task = ray.remote(_ray_task)
    key = uuid.uuid4().hex
    log.debug("%d items in %d Ray tasks over %d CPUs", len(items), -(-len(items) // size), cpus)
    yield from _windowed(lambda part: task.remote(fn, key, spec, part), ray.get, _chunks(items, size),
                         CHUNKS_AHEAD * cpus)  # fmt: skip


def _ray_task(fn, key: str, spec: tuple, chunk: list) -> list:
    """In a Ray worker: ``fn(context, item)`` for a chunk, the context made once per map and worker."""
    if key not in _ray_contexts:
        _ray_contexts.clear()
        make_context, args = spec
        _ray_contexts[key] = make_context(*args)
    return [fn(_ray_contexts[key], item) for item in chunk]
