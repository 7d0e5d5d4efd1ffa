"""Describe the machine a run happened on (for reports and BENCHMARKS.md)."""

from __future__ import annotations

import os
import platform


def describe() -> dict:
    """CPU model, core count, Python and torch versions, threads, load and GPU (if any).

    ``torch_threads`` is torch's intra-op thread count of the calling thread,
    ``map_threads`` the threads a map update computes its batches with
    (:func:`gpmap3d.threads.worker_count`), ``loadavg`` the 1-minute load average
    (runnable processes: above ``nproc``, timings are shared with other work).
    """
    import torch

    from .threads import worker_count

    cpu = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "map_threads": worker_count(),
        "loadavg": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
