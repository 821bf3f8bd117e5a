"""The compiled loops' work split over the machine's cores, in threads.

The engine's hit search, the normal check's nearest-point search and the image normals are
numba loops that release the GIL (``nogil=True``): the list of orientations, candidates or
pixels is cut in contiguous slices, each thread takes the next slice when it is free, and the
slices' outputs are joined in order, so the answers are the same element for element as one
run over all (the tests compare them). With two cores the normal check of the `make run` bin
took 56 ms in one thread and 30 ms in two. :func:`run_all` runs a few whole calls at once
(scipy's filters and numpy's ufuncs release the GIL too), and :func:`in_background` one call
while the calling thread goes on (the plan's clustering, from the points stage to the ranking).

Why threads and not numba's ``parallel=True``: of its threading layers, TBB from pip does not
load on this machine, OpenMP is not fork-safe (the benchmarks and the planner service fork),
and the default workqueue layer is not thread-safe (the console plans in a worker thread).

``MULTICUP_THREADS`` sets the number of threads (default: the cores this process may run on,
at most 8); 1 runs everything in the calling thread.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

import numpy as np

THREADS_ENV = "MULTICUP_THREADS"
MAX_THREADS = 8

T = TypeVar("T")

_lock = threading.Lock()
_pool: ThreadPoolExecutor | None = None
_pool_pid = -1
_pool_size = 0


def thread_count() -> int:
    """Threads a split may use: ``MULTICUP_THREADS`` if set (1 to 8), else the cores this
    process may run on (at most 8)."""
    raw = os.environ.get(THREADS_ENV, "").strip()
    if raw:
        try:
            n = int(raw)
        except ValueError:
            n = 0
        if not 1 <= n <= MAX_THREADS:
            from planner.errors import ConfigError

            raise ConfigError(
                f"{THREADS_ENV}: found {raw!r}, expected an integer from 1 to {MAX_THREADS}"
            )
        return n
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(cores, MAX_THREADS))


def _executor(size: int) -> ThreadPoolExecutor:
    """This process's pool of ``size`` threads (one fewer than :func:`thread_count`: the
    calling thread works too); a new one after a fork (the parent's threads do not exist in
    the child, and waiting on them would hang) or when the count changed."""
    global _pool, _pool_pid, _pool_size
    with _lock:
        if _pool is None or _pool_pid != os.getpid() or _pool_size != size:
            if _pool is not None and _pool_pid == os.getpid():
                _pool.shutdown(wait=False)
            _pool = ThreadPoolExecutor(max_workers=size, thread_name_prefix="multicup")
            _pool_pid, _pool_size = os.getpid(), size
        return _pool


SLICES_PER_THREAD = 4
"""Slices a split makes per thread, taken by whichever thread is free: the work is uneven
along a list (the built-in bin's first orientations keep most of their candidates, the later
ones are ruled out by the bound at once), and two halves left one thread idle."""


def split(n: int, min_chunk: int) -> list[tuple[int, int]]:
    """[start, stop) slices that cover range(n) in order: up to :data:`SLICES_PER_THREAD` per
    thread, each at least ``min_chunk`` long (one slice when ``n`` is below two of them or
    one thread is set)."""
    threads = thread_count()
    k = 1 if threads == 1 else min(threads * SLICES_PER_THREAD, n // max(min_chunk, 1))
    if k <= 1:
        return [(0, n)]
    cuts = [n * i // k for i in range(k + 1)]
    return list(itertools.pairwise(cuts))


def map_slices(fn: Callable[[int, int], T], n: int, min_chunk: int) -> list[T]:
    """``fn(start, stop)`` for each slice of :func:`split`, the calling thread and the pool's
    each taking the next slice when free; the results in slice order. ``fn`` must release the
    GIL for the threads to overlap (a numba ``nogil`` loop), and must not call this itself."""
    slices = split(n, min_chunk)
    if len(slices) == 1:
        return [fn(0, n)]
    results: list[T | None] = [None] * len(slices)
    lock = threading.Lock()
    taken = [0]

    def work() -> None:
        while True:
            with lock:
                i = taken[0]
                taken[0] = len(slices) if i >= len(slices) else i + 1
            if i >= len(slices):
                return
            try:
                results[i] = fn(*slices[i])
            except BaseException:
                with lock:
                    taken[0] = len(slices)  # the others stop at their next slice
                raise

    pool = _executor(thread_count() - 1)
    helpers = [pool.submit(work) for _ in range(min(thread_count(), len(slices)) - 1)]
    work()
    for h in helpers:
        h.result()
    return results  # type: ignore[return-value]


def map_concat(fn: Callable[[int, int], np.ndarray], n: int, min_chunk: int) -> np.ndarray:
    """:func:`map_slices` of a ``fn`` that returns the rows of its slice, joined along the
    first axis (one slice's array itself, uncopied)."""
    parts = map_slices(fn, n, min_chunk)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def run_all(*calls: Callable[[], T]) -> list[T]:
    """Each of ``calls`` run at once, the first in the calling thread and the others in the
    pool (one thread: in turn); their results in order. For work that releases the GIL, as
    scipy.ndimage's filters and numpy's ufuncs on large arrays do."""
    if len(calls) == 1 or thread_count() == 1:
        return [c() for c in calls]
    pool = _executor(thread_count() - 1)
    futures: list[Future[T]] = [pool.submit(c) for c in calls[1:]]
    first = calls[0]()
    return [first] + [f.result() for f in futures]


def in_background(call: Callable[[], T]) -> Future[tuple[T, float]] | None:
    """``call`` started in the pool: its future gives its value and the milliseconds it
    took, for the calling thread to collect when it needs them. None with one thread set (the
    caller then makes the call itself, when it needs it)."""
    if thread_count() == 1:
        return None

    def timed() -> tuple[T, float]:
        t = time.perf_counter()
        out = call()
        return out, (time.perf_counter() - t) * 1000.0

    return _executor(thread_count() - 1).submit(timed)
