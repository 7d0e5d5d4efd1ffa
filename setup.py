"""Build the optional compiled covariance (gpmap3d._ckernel); all metadata is in pyproject.toml.

The extension is built on x86-64 Linux only (it needs glibc's vectorised ``exp``,
libmvec, and gcc's AVX2/FMA code generation); elsewhere there is nothing to build and
gpmap3d uses its torch kernels, which give the same numbers (tests/test_ckernel.py).
On x86-64 Linux the build is still optional: without a C compiler the installation goes
on without it. Whether the CPU has AVX2 and FMA is checked when the module is imported,
not here, so one build serves every x86-64 CPU.
"""

import platform

from setuptools import Extension, setup


def builds_ckernel(system: str, machine: str) -> bool:
    """Whether the compiled kernel can work on this platform (``platform.system/machine``)."""
    return system == "Linux" and machine.lower() in ("x86_64", "amd64")


CKERNEL = Extension(
    "gpmap3d._ckernel",
    ["src/gpmap3d/_ckernel.c"],
    depends=["src/gpmap3d/_ckernel_body.h"],
    # -ffast-math at compile time only: linking with it would pull in crtfastmath.o,
    # which switches the whole process to flush-to-zero arithmetic. AVX2 and FMA are
    # enabled inside the C file for its compute functions only.
    extra_compile_args=["-O3", "-ffast-math", "-fopenmp"],
    extra_link_args=["-fopenmp"],
    libraries=["mvec", "m"],
    optional=True,
)

if __name__ == "__main__":
    setup(ext_modules=[CKERNEL] if builds_ckernel(platform.system(), platform.machine()) else [])
