/* Fused Matérn-3/2 × sparse covariance for the CPU hot path (float64 and float32).
 *
 * Why this exists: torch evaluates k(r) = σ² (1 + a r) e^{-a r} · sparse(r) as about
 * eighteen element-wise passes over a (B, n, Q) tensor, with MKL's high-accuracy
 * transcendental functions; on the bunny that was half of the cell-update time. Here
 * each value is computed once, in registers, with glibc's vectorised exp (libmvec, at
 * most 4 ulp) and a polynomial for the sparse factor, so the covariance costs about a
 * fifth of the torch pass.
 * gpmap3d.ckernel checks it against the torch formula; torch remains the path for
 * gradients, GPUs and every other kernel.
 *
 * The local GPs' Cholesky factors and variance solve are here too, for the same reason:
 * LAPACK (MKL in torch 2.13 CPU) is slow at their size. Its potrf reaches 5 GFLOP/s on a
 * batch of 100 × 100 matrices and its triangular solve with 1,000 right-hand sides runs
 * at a third of the speed of a matrix product of that shape; the loops below are 2x and
 * 2.5x faster there (float32, one thread; tests/test_clinalg.py checks their numbers).
 *
 * The file is compiled with -O3 -ffast-math -fopenmp (see setup.py, which builds it on
 * x86-64 Linux only); the inputs are finite (validated upstream), which -ffast-math
 * assumes. Only the three compute functions below are compiled for AVX2 + FMA (the
 * `#pragma GCC target` region); the module itself loads on any x86-64 CPU, checks the
 * CPU at import (`cpu_supported()`) and refuses to compute where it lacks AVX2 or FMA,
 * so gpmap3d.ckernel falls back to torch there instead of dying of an illegal
 * instruction.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <omp.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* The sparse factor in w = 1 - r/ℓ_s (Kernel Sparse.correlation_),
 *     c(w) = ((2 + cos 2πw) w - 3 sin(2πw) / 2π) / 3,
 * is an odd entire function whose series starts at w⁵: c(w) = w⁵ g(w²) with
 *     g(u) = Σ_{j≥2} (-1)^j (2π)^{2j} (2j - 2) / (3 (2j + 1)!) u^{j-2}.
 * G holds the Taylor coefficients of g about u = 1/2, G[m] = g⁽ᵐ⁾(1/2) / m!, computed
 * with mpmath at 60 digits from that series; on u ∈ [0, 1] the terms left out are below
 * 1e-18. A Horner pass over them is 30% faster than two vectorised sines and as exact
 * (≤ 6.3e-16 absolute against a 40-digit reference, the sines 3.8e-16). */
#define G_TAYLOR \
    3.1794767214546848259, \
    -6.8106945388345106498, \
    6.3128285317127333462, \
    -3.3232305460437396951, \
    1.1336175909237920063, \
    -0.27167456867927746415, \
    0.04832874579542619385, \
    -0.006641920182405199739, \
    0.00072695484288539036817, \
    -0.000064896796312869863065, \
    4.8174857280512836877e-6, \
    -3.0214158902288118864e-7, \
    1.6225352654440605325e-8, \
    -7.5458932869709037357e-10, \
    3.0691475000755418022e-11, \
    -1.1010939351198380914e-12, \
    3.5106773388529386607e-14, \
    -1.0013974964669030191e-15
static const double G[18] = {G_TAYLOR};
/* The same in float, so the float32 loop vectorises (no double in it). */
static const float G32[18] = {G_TAYLOR};

/* Whether this CPU has AVX2 and FMA; set once at import. */
static int cpu_ok = 0;

#pragma GCC push_options
#pragma GCC target("avx2,fma")

/* float64 and float32 versions of the same code (_ckernel_body.h). The float32 one
 * evaluates the G polynomial in float and to its first 10 terms only: on u in [0, 1]
 * they are within 4.6e-9 relative of g (mpmath, 40 digits), far below float's 6e-8,
 * and the 8 Horner steps saved make the float32 kernel 1.7x faster (CPU time). NG is the
 * number of terms. */
/* 32-byte vectors (GCC's vector extensions) for lower_sumsq: NV of them make a tile of
 * TW values per row. */
typedef double v4d __attribute__((vector_size(32)));
typedef float v8f __attribute__((vector_size(32)));
#define NV 8
#define T double
#define GC G
#define NG 18
#define VEC v4d
#define TW 32
#define SUF(name) name##_f64
#define EXP exp
#define SQRT sqrt
#define FMAX fmax
#include "_ckernel_body.h"
#undef T
#undef GC
#undef NG
#undef SUF
#undef EXP
#undef SQRT
#undef FMAX
#undef VEC
#undef TW
#define T float
#define GC G32
#define NG 10
#define SUF(name) name##_f32
#define EXP expf
#define SQRT sqrtf
#define FMAX fmaxf
#define VEC v8f
#define TW 64
#include "_ckernel_body.h"
#undef VEC
#undef TW
#undef NV
#undef T
#undef GC
#undef NG
#undef SUF
#undef EXP
#undef SQRT
#undef FMAX

#pragma GCC pop_options

/* Scratch space for `threads` threads of `per_thread` doubles, or NULL with MemoryError
 * (doubles: enough for either type). */
static double *
scratch_for(int threads, long per_thread)
{
    const size_t n = (size_t)threads * (size_t)(per_thread > 0 ? per_thread : 1);
    /* 64-byte aligned (lower_sumsq keeps 32-byte vectors in it), a whole number of lines */
    double *s = aligned_alloc(64, (sizeof(double) * n + 63) / 64 * 64);
    if (s == NULL)
        PyErr_NoMemory();
    return s;
}

/* 1 if the CPU can run the compute functions, else 0 with RuntimeError set. */
static int
check_cpu(void)
{
    if (!cpu_ok)
        PyErr_SetString(PyExc_RuntimeError,
                        "gpmap3d._ckernel needs a CPU with AVX2 and FMA; use the torch kernels");
    return cpu_ok;
}

static PyObject *
py_cpu_supported(PyObject *self, PyObject *noargs)
{
    return PyBool_FromLong(cpu_ok);
}

static PyObject *
py_grid_cov(PyObject *self, PyObject *args)
{
    unsigned long long X, ax, ay, az, out;
    long N, mx, my, mz;
    double a, inv_ls, s2;
    int threads, single;
    if (!check_cpu())
        return NULL;
    if (!PyArg_ParseTuple(args, "KlKlKlKldddKip", &X, &N, &ax, &mx, &ay, &my, &az, &mz, &a,
                          &inv_ls, &s2, &out, &threads, &single))
        return NULL;
    threads = threads > 0 ? threads : 1;
    double *scratch = scratch_for(threads, my * mz);
    if (scratch == NULL)
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    if (single)
        grid_cov_f32((const float *)(uintptr_t)X, N, (const float *)(uintptr_t)ax, mx,
                     (const float *)(uintptr_t)ay, my, (const float *)(uintptr_t)az, mz,
                     (float)a, (float)inv_ls, (float)s2, (float *)(uintptr_t)out,
                     (float *)scratch, threads);
    else
        grid_cov_f64((const double *)(uintptr_t)X, N, (const double *)(uintptr_t)ax, mx,
                     (const double *)(uintptr_t)ay, my, (const double *)(uintptr_t)az, mz, a,
                     inv_ls, s2, (double *)(uintptr_t)out, scratch, threads);
    Py_END_ALLOW_THREADS
    free(scratch);
    Py_RETURN_NONE;
}

static PyObject *
py_pair_cov(PyObject *self, PyObject *args)
{
    unsigned long long A, Bt, out;
    long nb, Na, Nb;
    double a, inv_ls, s2;
    int threads, single;
    if (!check_cpu())
        return NULL;
    if (!PyArg_ParseTuple(args, "KllKldddKip", &A, &nb, &Na, &Bt, &Nb, &a, &inv_ls, &s2, &out,
                          &threads, &single))
        return NULL;
    threads = threads > 0 ? threads : 1;
    double *scratch = scratch_for(threads, Nb);
    if (scratch == NULL)
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    if (single)
        pair_cov_f32((const float *)(uintptr_t)A, nb, Na, (const float *)(uintptr_t)Bt, Nb,
                     (float)a, (float)inv_ls, (float)s2, (float *)(uintptr_t)out,
                     (float *)scratch, threads);
    else
        pair_cov_f64((const double *)(uintptr_t)A, nb, Na, (const double *)(uintptr_t)Bt, Nb,
                     a, inv_ls, s2, (double *)(uintptr_t)out, scratch, threads);
    Py_END_ALLOW_THREADS
    free(scratch);
    Py_RETURN_NONE;
}

static PyObject *
py_cholesky(PyObject *self, PyObject *args)
{
    unsigned long long A, L, info;
    long nb, n;
    int threads, single;
    if (!check_cpu())
        return NULL;
    if (!PyArg_ParseTuple(args, "KllKKip", &A, &nb, &n, &L, &info, &threads, &single))
        return NULL;
    threads = threads > 0 ? threads : 1;
    Py_BEGIN_ALLOW_THREADS
    if (single)
        cholesky_f32((const float *)(uintptr_t)A, nb, n, (float *)(uintptr_t)L,
                     (int64_t *)(uintptr_t)info, threads);
    else
        cholesky_f64((const double *)(uintptr_t)A, nb, n, (double *)(uintptr_t)L,
                     (int64_t *)(uintptr_t)info, threads);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static PyObject *
py_lower_sumsq(PyObject *self, PyObject *args)
{
    unsigned long long L, K, vv;
    long nb, n, Q;
    int threads, single;
    if (!check_cpu())
        return NULL;
    if (!PyArg_ParseTuple(args, "KllKlKip", &L, &nb, &n, &K, &Q, &vv, &threads, &single))
        return NULL;
    threads = threads > 0 ? threads : 1;
    /* n tile rows of 256 bytes per thread, counted in doubles */
    double *scratch = scratch_for(threads, n * 32);
    if (scratch == NULL)
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    if (single)
        lower_sumsq_f32((const float *)(uintptr_t)L, nb, n, (const float *)(uintptr_t)K, Q,
                        (float *)(uintptr_t)vv, (float *)scratch, threads);
    else
        lower_sumsq_f64((const double *)(uintptr_t)L, nb, n, (const double *)(uintptr_t)K, Q,
                        (double *)(uintptr_t)vv, scratch, threads);
    Py_END_ALLOW_THREADS
    free(scratch);
    Py_RETURN_NONE;
}

/* Ray sample counts for gpmap3d.rayevidence (plain C: no AVX2 needed, any x86-64).
 *
 * Why this exists: numpy materialises every sample of every ray (the bunny's four scans
 * are 4.5 M samples, a 3DMatch frame over 20 M) as several arrays of floats and indices
 * before np.bincount; here each sample is a few registers and one increment. Ray i
 * starts at start[i] (lattice units, relative to the box corner) and steps along
 * step[i] (unit length); sample k lies at start + (k + phase[i]) step, computed in
 * float32 as numpy's path does, and adds 1 to box[(x·sy + y)·sz + z]. Indices are
 * clamped into the box, so a wrong call cannot write outside it. */
static void
ray_count(const float *start, const float *step, const float *phase, const int64_t *n,
          long N, long sx, long sy, long sz, int64_t *box)
{
    for (long i = 0; i < N; i++) {
        const float ox = start[3 * i], oy = start[3 * i + 1], oz = start[3 * i + 2];
        const float ux = step[3 * i], uy = step[3 * i + 1], uz = step[3 * i + 2];
        for (int64_t k = 0; k < n[i]; k++) {
            const float t = (float)k + phase[i];
            long x = (long)(ox + t * ux), y = (long)(oy + t * uy), z = (long)(oz + t * uz);
            x = x < 0 ? 0 : (x >= sx ? sx - 1 : x);
            y = y < 0 ? 0 : (y >= sy ? sy - 1 : y);
            z = z < 0 ? 0 : (z >= sz ? sz - 1 : z);
            box[(x * sy + y) * sz + z] += 1;
        }
    }
}

static PyObject *
py_ray_count(PyObject *self, PyObject *args)
{
    unsigned long long start, step, phase, n, box;
    long N, sx, sy, sz;
    if (!PyArg_ParseTuple(args, "KKKKllllK", &start, &step, &phase, &n, &N, &sx, &sy, &sz,
                          &box))
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    ray_count((const float *)(uintptr_t)start, (const float *)(uintptr_t)step,
              (const float *)(uintptr_t)phase, (const int64_t *)(uintptr_t)n, N, sx, sy, sz,
              (int64_t *)(uintptr_t)box);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"ray_count", py_ray_count, METH_VARARGS,
     "ray_count(start, step, phase, n, N, sx, sy, sz, box): raw pointers; use "
     "gpmap3d.ckernel.ray_counts instead."},
    {"cpu_supported", py_cpu_supported, METH_NOARGS,
     "cpu_supported() -> bool: whether this CPU has AVX2 and FMA, which the other "
     "functions need."},
    {"grid_cov", py_grid_cov, METH_VARARGS,
     "grid_cov(X, N, ax, mx, ay, my, az, mz, a, inv_ls, s2, out, threads, single): raw "
     "pointers, float32 if single else float64; "
     "use gpmap3d.ckernel instead."},
    {"pair_cov", py_pair_cov, METH_VARARGS,
     "pair_cov(A, nb, Na, Bt, Nb, a, inv_ls, s2, out, threads, single): raw pointers, "
     "float32 if single else float64; use "
     "gpmap3d.ckernel instead."},
    {"cholesky", py_cholesky, METH_VARARGS,
     "cholesky(A, nb, n, L, info, threads, single): raw pointers; use gpmap3d.ckernel "
     "instead."},
    {"lower_sumsq", py_lower_sumsq, METH_VARARGS,
     "lower_sumsq(L, nb, n, K, Q, vv, threads, single): raw pointers; use gpmap3d.ckernel "
     "instead."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ckernel",
                                    "Fused Matérn-3/2 × sparse covariance and small-GP linear algebra (float64 and float32, CPU).",
                                    -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC
PyInit__ckernel(void)
{
    __builtin_cpu_init();
    cpu_ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
    return PyModule_Create(&module);
}
