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
fair share of the cores.

How many threads: ``gpmap3d.config.settings.threads``; None (default) takes torch's
intra-op thread count of the calling thread when the update starts
(``torch.get_num_threads()``, i.e. ``OMP_NUM_THREADS`` or the cores), so a process that
asked torch for one thread gets one here too.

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
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch

from .config import settings
from .exceptions import InputError

__all__ = ["intra_op", "ordered", "worker_count"]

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


def worker_count() -> int:
    """Threads for the map's batches: ``settings.threads``, or ``torch.get_num_threads()``.

    Raises
    ------
    InputError
        If ``settings.threads`` is neither None nor a positive int.
    """
    n = check_threads(settings.threads, "gpmap3d.config.settings.threads")
    return torch.get_num_threads() if n is None else n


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

    A new thread inherits torch's default, which :func:`intra_op` has made 1 while an
    update runs; the check is there for a pool used outside it.
    """
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    return fn(item)


def ordered(fn: Callable[[Any], Any], items: Iterable, workers: int) -> Iterator[Any]:
    """``fn(item)`` for every item, computed by ``workers`` threads, yielded in order.

    With one worker everything runs in the calling thread. Otherwise a pool of
    ``workers`` threads computes up to ``AHEAD_PER_WORKER × workers`` results ahead of
    the consumer, so the consumer's own work (e.g. summing the results) overlaps the
    next batches. Each pool thread uses one torch intra-op thread.

    An exception from ``fn`` is raised at the item's turn; closing the generator (or
    an exception) cancels the items not started and waits for those running, so no
    thread of the pool outlives the generator.
    """
    workers = check_threads(workers, "workers")
    items = iter(items)
    if workers == 1:
        for item in items:
            yield fn(item)
        return
    pool = ThreadPoolExecutor(workers, thread_name_prefix="gpmap3d-batch")
    pending: collections.deque = collections.deque()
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
