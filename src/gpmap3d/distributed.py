"""Running local GPs on a Dask cluster (``dask.distributed``): the connection and
in-order task submission.

``GPMap(executor=...)`` takes a ``dask.distributed.Client`` or a scheduler address;
:func:`connect` turns either into a client (Dask is needed only for an address).
:func:`run_in_order` is how :mod:`gpmap3d.engine` sends its batches: a few tasks per
worker thread, results consumed in submission order, so that the fusion sums in the
same order as a local run.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

import numpy as np

from ._validation import check_executor
from .config import settings
from .exceptions import InputError, MissingDependencyError

__all__ = ["connect", "run_in_order"]


def connect(executor):
    """A Dask client from a client or a scheduler address; None stays None.

    Parameters
    ----------
    executor : dask.distributed.Client, str or None
        A client (a ``dask.distributed.Client``), or an address such as
        ``"tcp://host:8786"``, connected with a wait of at most
        ``config.settings.dask_timeout`` seconds.

    Raises
    ------
    InputError
        If ``executor`` is neither, or the scheduler cannot be reached in time.
    MissingDependencyError
        For an address without Dask installed.
    """
    if executor is None or not isinstance(executor, str):
        return check_executor(executor)
    try:
        from distributed import Client
    except ImportError as exc:
        raise MissingDependencyError(
            "a scheduler address needs Dask: pip install 'gpmap3d[dask]'"
        ) from exc
    timeout = settings.dask_timeout
    try:
        return Client(executor, timeout=f"{timeout}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(
            f"cannot reach the Dask scheduler at {executor!r} within {timeout:g} s: {exc}"
        ) from None


def run_in_order(executor, fn: Callable, items: Sequence, args: tuple = ()) -> Iterator:
    """Yield ``fn(item, *args)`` for every item, computed on the cluster, in order.

    The items go to a few tasks per worker thread, each a run of consecutive items: one
    task per item (~10 ms of work) would spend more time in scheduling than in
    computing. ``fn``, the items and ``args`` must pickle.
    """
    threads = max(1, sum(executor.nthreads().values()))
    n_tasks = max(1, min(len(items), 4 * threads))
    groups = np.array_split(np.arange(len(items)), n_tasks)
    futures = [
        executor.submit(_run_group, fn, [items[i] for i in g], args, pure=False) for g in groups
    ]
    for fut in futures:
        yield from fut.result()


def _run_group(fn: Callable, items: list, args: tuple) -> list:
    """One task: ``fn`` on several items, in order."""
    return [fn(item, *args) for item in items]
