"""Describe the machine a run happened on (for reports and BENCHMARKS.md)."""

from __future__ import annotations

import os
import platform


def describe() -> dict:
    """CPU model, core count, Python and torch versions, threads, load and GPU (if any).

    ``torch_threads`` is torch's intra-op thread count of the calling thread,
    ``map_threads`` the threads a map update computes its batches with
    (:func:`gpmap3d.threads.worker_count`), ``cores`` the cores the process may run on
    (:func:`gpmap3d.threads.available_cores`: affinity and cgroup quota),
    ``cpu_quota`` the cgroup's quota in cores (None: none), ``simd`` the vector
    instructions torch's CPU kernels use, ``loadavg`` the 1-minute load average
    (runnable processes: above ``nproc``, timings are shared with other work).
    """
    import torch

    from .threads import available_cores, cpu_quota, worker_count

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
        "cores": available_cores(),
        "cpu_quota": cpu_quota(),
        "cpu": cpu,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "simd": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "map_threads": worker_count(),
        "loadavg": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
