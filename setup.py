"""Build the optional compiled covariance (gpmap3d._ckernel); all metadata is in pyproject.toml.

The extension is optional: where it cannot be built (no C compiler, no AVX2/FMA flags, no
glibc libmvec), installation goes on and gpmap3d uses its torch kernels, which give the
same numbers (tests/test_ckernel.py).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "gpmap3d._ckernel",
            ["src/gpmap3d/_ckernel.c"],
            # -ffast-math at compile time only: linking with it would pull in crtfastmath.o,
            # which switches the whole process to flush-to-zero arithmetic.
            extra_compile_args=["-O3", "-ffast-math", "-mavx2", "-mfma", "-fopenmp"],
            extra_link_args=["-fopenmp"],
            libraries=["mvec", "m"],
            optional=True,
        )
    ]
)
