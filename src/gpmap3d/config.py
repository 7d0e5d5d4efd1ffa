"""Numerical settings in one place.

All tolerances the library uses live in :data:`settings`. Change them for a block of
code with :func:`override`, which restores the previous values on exit::

    from gpmap3d import config
    with config.override(jitter_max=1e-2):
        ...
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator

__all__ = ["Settings", "override", "settings"]


@dataclasses.dataclass
class Settings:
    """Numerical settings.

    Attributes
    ----------
    jitter_start : float
        First jitter of the Cholesky ladder, relative to the mean diagonal of the matrix.
        The ladder first tries no jitter at all.
    jitter_factor : float
        Ratio between consecutive rungs of the ladder.
    jitter_max : float
        Largest relative jitter tried before :class:`~gpmap3d.exceptions.NumericalError`.
    variance_floor : float
        Smallest predictive variance, relative to the prior variance k(x, x). Negative or
        tiny variances from round-off are clamped up to it, or up to the machine epsilon
        of the arithmetic's type where that is larger (float32: 1.2e-7;
        :func:`gpmap3d.localgp.variance_floor`).
    unknown_variance_ratio : float
        A cell whose variance exceeds this fraction of the prior variance is "unknown"
        (used by default for masking meshes and pictures).
    surface_variance_ratio : float
        Default variance threshold of meshes, as a fraction of the prior variance: the
        surface is kept only where the GP is confident.
    surface_std_cells : float
        A map's mesh also ends where the standard deviation of the field exceeds this
        many cells (the surface's position is unknown there): its default variance
        threshold is ``min(surface_variance_ratio × prior, (surface_std_cells ×
        resolution)²)``.
    max_grid_bytes : int
        Largest memory a GPIS grid or exact GP may take; larger requests are refused
        with an estimate.
    batch_bytes : int
        Memory budget, in bytes, for one batch of local GPs on the hot path. Small
        batches are faster on a CPU: temporaries above glibc's 32 MB mmap threshold are
        mapped and zeroed anew on every allocation (measured on the demo: 256 MB batches
        spend as much time in the kernel as in user code; 16 MB batches 3.7x faster).
    max_memory : int or None
        Largest memory, bytes, that one operation of a map (construction, an update,
        a mesh) may allocate; larger ones are refused before they start with an
        estimate (:mod:`gpmap3d.memory`). None (default): 80% of the memory available
        when the operation starts (``MemAvailable``; on CUDA the card's free memory).
    dask_timeout : float
        Seconds to wait for a Dask scheduler given by address before giving up.
    compiled_kernel : bool
        Evaluate the ``matern32*sparse`` covariance on the CPU with the compiled kernel
        (:mod:`gpmap3d.ckernel`) where it is built and the CPU has AVX2 and FMA; False
        forces the torch formula. Read by :mod:`gpmap3d.kernels` at every kernel call
        (:func:`gpmap3d.kernels.covariance_backend` says which one runs).
    threads : int or None
        Threads that compute a map update's batches of local GPs on the CPU, each with
        one torch intra-op thread (:mod:`gpmap3d.threads`); None (default): torch's
        intra-op thread count of the calling thread, ``torch.get_num_threads()``,
        capped by the cores the process may run on (CPU affinity, cgroup quota).
    """

    jitter_start: float = 1e-12
    jitter_factor: float = 10.0
    jitter_max: float = 1e-4
    variance_floor: float = 1e-12
    unknown_variance_ratio: float = 0.5
    surface_variance_ratio: float = 0.1
    surface_std_cells: float = 2.0
    batch_bytes: int = 16 * 2**20
    max_grid_bytes: int = 4 * 2**30
    max_memory: int | None = None
    dask_timeout: float = 10.0
    compiled_kernel: bool = True
    threads: int | None = None


settings = Settings()


@contextlib.contextmanager
def override(**changes: float | bool) -> Iterator[Settings]:
    """Temporarily change fields of :data:`settings`.

    Parameters
    ----------
    **changes
        Field names of :class:`Settings` and their temporary values.

    Raises
    ------
    TypeError
        If a name is not a field of :class:`Settings`.
    """
    names = {f.name for f in dataclasses.fields(Settings)}
    unknown = set(changes) - names
    if unknown:
        raise TypeError(f"unknown settings {sorted(unknown)}; valid names are {sorted(names)}")
    old = {k: getattr(settings, k) for k in changes}
    try:
        for k, v in changes.items():
            setattr(settings, k, v)
        yield settings
    finally:
        for k, v in old.items():
            setattr(settings, k, v)
