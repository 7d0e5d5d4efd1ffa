"""Thread policy of the map's CPU work: whole batches on a few threads, one BLAS thread each.

torch parallelises each operator over an OpenMP team whose idle threads spin-wait. A
map update runs about a thousand small operators per scan (one batch of local GPs is
a few 100×100 factorisations), so with two intra-op threads every operator is a fork
and a join; when another multithreaded process shares the cores, the thread that the
join waits for is often descheduled while its partner spins, and the map stalls. On
the 2-core machine of issue 13 the bunny's four-scan cell map took 212 s instead of
5 s next to a torch process doing 200×200 products; a single ``index_add_`` of four
rows took 45 ms instead of 30 µs. Two intra-op threads were only 1.25× faster than one.

So the map computes with **one intra-op thread** and parallelises at the grain of
whole batches instead: :func:`ordered` runs them on a small pool of threads (torch and
the compiled kernel release the GIL while they compute), each with single-threaded
BLAS, and hands the results back **in plan order**, so the sums over batches happen in
the same order as a serial loop and the map is bit-identical for any thread count.
No thread ever waits on another inside an operator, so a competitor only takes its
fair share of the cores. Measured on the same machine (``benchmarks/bench_load.py``):
two threads 1.84–1.93× faster than one when the cores are free, and the four-scan map
1.76–1.94× its unloaded median, never a stall, next to the torch loop or a second map.

How many threads: ``gpmap3d.config.settings.threads``; None (default) takes torch's
intra-op thread count of the calling thread when the update starts
(``torch.get_num_threads()``, i.e. ``OMP_NUM_THREADS`` or the cores), so a process that
asked torch for one thread gets one here too, capped by the cores this process may
actually run on (:func:`available_cores`: its CPU affinity and a container's CPU quota,
which torch does not read; more threads than the quota only queue behind each other).

Scope of the change to torch: :func:`intra_op` sets the *calling thread's* intra-op
thread count (``torch.set_num_threads``) for the duration of the map's work and
restores it on exit, exceptions included. With torch's OpenMP backend that count is
per thread (the OpenMP and MKL settings of other threads that already ran a torch
operator are not touched); the one process-wide effect is torch's default for a
thread whose *first* parallel torch operator runs while an update is in progress: it
starts with one thread.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import math
import os
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch

from .config import settings
from .exceptions import InputError

__all__ = ["available_cores", "beside", "intra_op", "map_work", "ordered", "worker_count"]

#: Worker count of the map work in progress in each thread (see :func:`map_work`).
_active = threading.local()

#: Results computed ahead of the consumer, per worker (bounds the memory in flight).
AHEAD_PER_WORKER = 2


def check_threads(value: Any, name: str = "threads") -> int | None:
    """``value`` if it is None or a positive int, else :class:`InputError`."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(
            f"`{name}` must be None (torch's thread count) or a positive int, got {value!r}"
        )
    return value


def cpu_quota(root: str = "/sys/fs/cgroup") -> float | None:
    """The CPU quota of this process's cgroup, in cores, or None where there is none.

    Reads cgroup v2 (``cpu.max``: ``"quota period"`` or ``"max period"``) or, failing
    that, cgroup v1 (``cpu/cpu.cfs_quota_us`` and ``cpu/cpu.cfs_period_us``; a quota of
    -1 is none). A container started with ``--cpus 1.5`` has a quota of 1.5 cores.
    """
    try:
        with open(os.path.join(root, "cpu.max"), encoding="ascii") as fh:
            quota, period = fh.read().split()[:2]
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, ValueError):
        pass
    try:
        with open(os.path.join(root, "cpu", "cpu.cfs_quota_us"), encoding="ascii") as fh:
            quota_us = int(fh.read())
        with open(os.path.join(root, "cpu", "cpu.cfs_period_us"), encoding="ascii") as fh:
            period_us = int(fh.read())
    except (OSError, ValueError):
        return None
    return None if quota_us <= 0 or period_us <= 0 else quota_us / period_us


def available_cores() -> int:
    """Cores this process can use: its CPU affinity, capped by its cgroup's CPU quota.

    At least 1. A quota of 1.5 cores counts as 2 (the half core still helps).
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        cores = os.cpu_count() or 1
    quota = cpu_quota()
    if quota is not None:
        cores = min(cores, math.ceil(quota))
    return max(1, cores)


def worker_count() -> int:
    """Threads for the map's batches: ``settings.threads``, or torch's count, capped.

    The default (``settings.threads`` None) is ``torch.get_num_threads()`` capped by
    :func:`available_cores`; a value set in ``settings.threads`` is taken as it is.

    Raises
    ------
    InputError
        If ``settings.threads`` is neither None nor a positive int.
    """
    active = getattr(_active, "workers", None)
    if active is not None:  # inside map_work: the count taken when it started
        return active
    n = check_threads(settings.threads, "gpmap3d.config.settings.threads")
    return min(torch.get_num_threads(), available_cores()) if n is None else n


@contextlib.contextmanager
def map_work() -> Iterator[int]:
    """The scope of one piece of map work (an update, a refresh) in the calling thread.

    Takes :func:`worker_count` once, on entry, and holds the calling thread at one
    intra-op thread inside (:func:`intra_op`): the fusion's many small operators
    (``index_add_`` of a few rows) then never fork and join a spinning OpenMP team;
    under a competing process that costs 20× (the cell fuse of a bunny scan 1.6 s
    instead of 0.07 s). Inside, :func:`worker_count` keeps answering the count taken on
    entry, so :func:`ordered` still spreads batches over every core. Nested uses join
    the outer one. Yields the worker count.
    """
    if getattr(_active, "workers", None) is not None:
        yield _active.workers
        return
    workers = worker_count()
    _active.workers = workers
    try:
        with intra_op(1):
            yield workers
    finally:
        _active.workers = None


@contextlib.contextmanager
def intra_op(n: int = 1) -> Iterator[int]:
    """Set the calling thread's torch intra-op thread count to ``n``; restore it on exit.

    Nested and concurrent uses are safe: each restores the count its own thread had
    when it entered. Yields the previous count.
    """
    n = check_threads(n, "n")
    old = torch.get_num_threads()
    if old != n:
        torch.set_num_threads(n)
    try:
        yield old
    finally:
        if torch.get_num_threads() != old:
            torch.set_num_threads(old)


def _single_threaded(fn: Callable, item: Any) -> Any:
    """``fn(item)`` on a pool thread, with one torch intra-op thread.

    A new thread starts from torch's process default, which :func:`ordered` holds at 1
    (through :func:`intra_op` in the calling thread) while its pool lives; the check
    makes sure of it.
    """
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    return fn(item)


@contextlib.contextmanager
def beside(fn: Callable[..., Any], *args: Any, workers: int) -> Iterator[Callable[[], Any]]:
    """Run ``fn(*args)`` on a thread of its own while the body runs; yields its result getter.

    For serial work that does not depend on the body (an update's ray counts beside its
    local GPs), so that it fills the cores the batches leave idle. With one worker it
    runs at once in the calling thread, as a plain call. The getter returns the result
    or raises ``fn``'s exception; on leaving, the thread is always joined first (also
    when the body raises), so nothing of ``fn`` outlives the block.
    """
    workers = check_threads(workers, "workers")
    if workers == 1:
        value = fn(*args)
        yield lambda: value
        return
    pool = ThreadPoolExecutor(1, thread_name_prefix="gpmap3d-beside")
    try:
        future = pool.submit(_single_threaded, lambda _: fn(*args), None)
        yield future.result
    finally:
        pool.shutdown(wait=True)


def ordered(fn: Callable[[Any], Any], items: Iterable, workers: int) -> Iterator[Any]:
    """``fn(item)`` for every item, computed by ``workers`` threads, yielded in order.

    With one worker everything runs in the calling thread, as a plain loop. Otherwise
    a pool of ``workers`` threads, each with one torch intra-op thread, computes up to
    ``AHEAD_PER_WORKER × workers`` results ahead of the consumer, so the consumer's own
    work (e.g. summing the results) overlaps the next items; the calling thread is held
    at one intra-op thread meanwhile (:func:`intra_op`).

    An exception from ``fn`` is raised at its item's turn. Closing the generator, or an
    exception, cancels the items not started and waits for those running: no thread of
    the pool outlives the generator, and the thread count is restored after it.
    """
    workers = check_threads(workers, "workers")
    items = iter(items)
    if workers == 1:
        for item in items:
            yield fn(item)
        return
    pending: collections.deque = collections.deque()
    with intra_op(1):
        pool = ThreadPoolExecutor(workers, thread_name_prefix="gpmap3d-batch")
        try:
            for item in itertools.islice(items, AHEAD_PER_WORKER * workers):
                pending.append(pool.submit(_single_threaded, fn, item))
            while pending:
                result = pending.popleft().result()
                for item in itertools.islice(items, 1):
                    pending.append(pool.submit(_single_threaded, fn, item))
                yield result
        finally:
            for future in pending:
                future.cancel()
            pool.shutdown(wait=True)
