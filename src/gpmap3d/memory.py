"""The memory guard: estimate what an operation will allocate, refuse it before it starts.

A map's memory grows with m³ (cells per block) for cell updates and m⁶ for block updates,
and with the number of blocks a scan touches, so a typo in ``resolution`` or a scan
spread over a kilometre asks for terabytes. Without a guard the process is killed by
the kernel's OOM killer, or torch fails deep inside an allocation, after the map was
half changed. :func:`check` compares an estimate (a slight over-estimate: the largest
arrays an operation holds at once, not every temporary) with :func:`limit` and raises
:class:`~gpmap3d.exceptions.InputError` naming both.

The estimates live beside the code they describe: :func:`map_fixed_bytes` (a map's
per-map tables, at construction), :func:`block_bytes` (one block of state),
:func:`update_bytes` and :func:`mesh_bytes`.
"""

from __future__ import annotations

import ctypes
import functools
import os

import torch

from . import threads
from .config import settings
from .exceptions import InputError

__all__ = [
    "available_bytes",
    "block_bytes",
    "check",
    "check_map",
    "limit",
    "map_fixed_bytes",
    "mesh_bytes",
    "release_freed",
    "update_bytes",
]

#: Fraction of the available memory one operation may take when ``settings.max_memory``
#: is None.
DEFAULT_FRACTION = 0.8


def available_bytes(device: torch.device | str = "cpu") -> int:
    """Memory available for new allocations, bytes: ``MemAvailable`` of /proc/meminfo
    (Linux; else free physical pages) on the CPU, the free memory of the card on CUDA."""
    device = torch.device(device)
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 2**62  # unknown: no guard rather than a wrong refusal


def limit(device: torch.device | str = "cpu") -> int:
    """Largest allocation one operation may make, bytes: ``settings.max_memory``, or
    :data:`DEFAULT_FRACTION` of :func:`available_bytes` when that is None."""
    if settings.max_memory is not None:
        return int(settings.max_memory)
    return int(DEFAULT_FRACTION * available_bytes(device))


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


def check(need: float, what: str, hint: str, device: torch.device | str = "cpu") -> None:
    """Raise :class:`InputError` if ``need`` bytes exceed :func:`limit`.

    Parameters
    ----------
    need : float
        Estimated bytes.
    what : str
        The operation, e.g. ``"GPMap(resolution=0.001, block_size=1.0)"``.
    hint : str
        What the user can change.
    device : torch.device or str
        Where the memory is allocated.
    """
    cap = limit(device)
    if need > cap:
        source = (
            "config.settings.max_memory"
            if settings.max_memory is not None
            else f"{DEFAULT_FRACTION:.0%} of the memory available now; "
            "config.settings.max_memory sets it"
        )
        raise InputError(
            f"{what} would need about {_gib(need)} of memory, more than the limit of "
            f"{_gib(cap)} ({source}); {hint}"
        )


def block_bytes(update: str, n_cells: int, itemsize: int) -> int:
    """State of one block, bytes: ξ and λ per cell (cell updates), or the lower block
    triangle of Λ̃ (5/8 of m³ × m³) with ξ̃, mean and variance (block updates)."""
    if update == "cell":
        return 2 * n_cells * itemsize
    return (n_cells * n_cells * 5 // 8 + 3 * n_cells) * itemsize


def map_fixed_bytes(
    update: str, n_cells: int, itemsize: int, max_points: int | None, workers: int
) -> int:
    """What a map allocates before its first block, or at any update whatever its size,
    bytes: the cell offsets (and the meshgrid that makes them), one page of state
    (256 blocks for cell updates, 8 for block updates), the smallest batch of local GPs
    (one GP of ``max_points`` points predicting its m³ cells, with its cross-covariance
    and solves), and for block updates the prior factor L0 plus each worker's posterior
    buffers (three m³ × m³ matrices)."""
    n = 100 if max_points is None else max_points  # an unsplit block: at least this
    offsets = 6 * n_cells * 8
    page = (256 if update == "cell" else 8) * block_bytes(update, n_cells, itemsize)
    gp = 4 * n * n_cells * itemsize
    fixed = offsets + page + gp
    if update == "block":
        fixed += (1 + 3 * max(1, workers)) * n_cells * n_cells * itemsize
    return fixed


def update_bytes(update: str, n_cells: int, itemsize: int, n_blocks: int, batch: int) -> int:
    """One update touching ``n_blocks`` blocks, bytes: the new blocks' state and the undo
    log of the old ones (:meth:`~gpmap3d.blockmap.BlockMap.apply`), one block each,
    and the increments: all (K, m³) sums at once for cell updates, a few ``batch``-byte
    batches in flight for block updates."""
    # Every block once: a new row, or the undo copy of an old one.
    state = n_blocks * block_bytes(update, n_cells, itemsize)
    if update == "cell":
        return state + 3 * n_blocks * n_cells * itemsize
    return state + 4 * batch


def mesh_bytes(n_blocks: int, n_cells: int, tile_volume: int) -> int:
    """Marching cubes over ``n_blocks`` blocks, bytes: the fields on the host, each cell's
    lattice index and tile, and one dense tile of ``tile_volume`` cells."""
    return n_blocks * n_cells * (2 * 8 + 3 * 8 * 3 + 8) + 6 * 8 * int(tile_volume)


def check_map(m, n_blocks: int = 0, n_new: int = 0) -> None:
    """Refuse (InputError) the construction of map ``m`` (``n_blocks`` 0) or an update or
    merge touching ``n_blocks`` of its blocks, ``n_new`` of them new, whose estimate
    exceeds :func:`limit`."""
    q, size = m.grid.cells_per_block, m.dtype.itemsize
    mode, n_max = m.update_mode, m.max_points_per_gp
    need = map_fixed_bytes(mode, q, size, n_max, threads.worker_count())
    if n_blocks:
        need += update_bytes(mode, q, size, n_blocks, settings.batch_bytes)
        what = f"an update touching {n_blocks} blocks ({n_new} new) of {q} cells"
        hint = "split the scan, crop() the map, or use coarser cells or smaller blocks"
    else:
        what = f"GPMap(resolution={m.resolution:g}, block_size={m.block_size:g})"
        hint = f"{q} cells per block is too many: use a larger resolution or smaller blocks"
    check(need, what, hint, m.device)


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


def release_freed() -> bool:
    """Give the C heap's free pages back to the OS (glibc's ``malloc_trim``); returns
    False where the C library has none.

    Freed blocks below glibc's mmap threshold stay in the process: after a block update
    of the bunny, whose undo copies and batches were freed, 1.1 GB of them (RSS 4.5 GB
    for 3.4 GB of state; 3.8 GB after this call, which took 20 ms).
    """
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True
