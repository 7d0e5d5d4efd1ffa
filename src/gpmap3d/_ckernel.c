/* Fused Matérn-3/2 × sparse covariance for the CPU hot path (float64).
 *
 * Why this exists: torch evaluates k(r) = σ² (1 + a r) e^{-a r} · sparse(r) as about
 * eighteen element-wise passes over a (B, n, Q) tensor, with MKL's high-accuracy
 * transcendental functions; on the bunny that was half of the cell-update time. Here
 * each value is computed once, in registers, with glibc's vectorised exp (libmvec, at
 * most 4 ulp) and a polynomial for the sparse factor, so the covariance costs about a
 * fifth of the torch pass.
 * gpmap3d.ckernel checks it against the torch formula; torch remains the path for
 * gradients, GPUs, float32 and every other kernel.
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

/* The sparse factor in w = 1 - r/ℓ_s (Kernel Sparse.correlation_),
 *     c(w) = ((2 + cos 2πw) w - 3 sin(2πw) / 2π) / 3,
 * is an odd entire function whose series starts at w⁵: c(w) = w⁵ g(w²) with
 *     g(u) = Σ_{j≥2} (-1)^j (2π)^{2j} (2j - 2) / (3 (2j + 1)!) u^{j-2}.
 * G holds the Taylor coefficients of g about u = 1/2, G[m] = g⁽ᵐ⁾(1/2) / m!, computed
 * with mpmath at 60 digits from that series; on u ∈ [0, 1] the terms left out are below
 * 1e-18. A Horner pass over them is 30% faster than two vectorised sines and as exact
 * (≤ 6.3e-16 absolute against a 40-digit reference, the sines 3.8e-16). */
static const double G[18] = {
    3.1794767214546848259,
    -6.8106945388345106498,
    6.3128285317127333462,
    -3.3232305460437396951,
    1.1336175909237920063,
    -0.27167456867927746415,
    0.04832874579542619385,
    -0.006641920182405199739,
    0.00072695484288539036817,
    -0.000064896796312869863065,
    4.8174857280512836877e-6,
    -3.0214158902288118864e-7,
    1.6225352654440605325e-8,
    -7.5458932869709037357e-10,
    3.0691475000755418022e-11,
    -1.1010939351198380914e-12,
    3.5106773388529386607e-14,
    -1.0013974964669030191e-15
};

/* Whether this CPU has AVX2 and FMA; set once at import. */
static int cpu_ok = 0;

#pragma GCC push_options
#pragma GCC target("avx2,fma")

/* One row of covariances from squared distances `dx2 + d[k]`, k < n. */
__attribute__((noinline)) static void
row(double dx2, const double *restrict d, long n, double a, double inv_ls, double s2,
    double *restrict out)
{
    for (long k = 0; k < n; ++k) {
        const double r = sqrt(dx2 + d[k]);
        const double ar = a * r;
        const double matern = (1.0 + ar) * exp(-ar);
        /* clamped at 0: exactly 0 outside the support */
        const double w = fmax(1.0 - r * inv_ls, 0.0);
        const double u = w * w, t = u - 0.5;
        double g = G[17];
        for (int m = 16; m >= 0; --m)
            g = g * t + G[m];
        out[k] = s2 * matern * (w * u * u * g);
    }
}

/* out[p, i*my*mz + j*mz + k] = k(X[p], (ax[i], ay[j], az[k])) for p < N.
 * `scratch` holds my*mz doubles per thread. */
static void
grid_cov(const double *X, long N, const double *ax, long mx, const double *ay, long my,
         const double *az, long mz, double a, double inv_ls, double s2, double *out,
         double *scratch, int threads)
{
    const long myz = my * mz, Q = mx * myz;
#pragma omp parallel num_threads(threads)
    {
        double *dyz = scratch + (size_t)omp_get_thread_num() * (size_t)myz;
#pragma omp for schedule(static)
        for (long p = 0; p < N; ++p) {
            const double x = X[3 * p], y = X[3 * p + 1], z = X[3 * p + 2];
            for (long j = 0; j < my; ++j) {
                const double dy = y - ay[j];
                for (long k = 0; k < mz; ++k) {
                    const double dz = z - az[k];
                    dyz[j * mz + k] = dy * dy + dz * dz;
                }
            }
            for (long i = 0; i < mx; ++i) {
                const double dx = x - ax[i];
                row(dx * dx, dyz, myz, a, inv_ls, s2, out + p * Q + i * myz);
            }
        }
    }
}

/* out[b, i, j] = k(A[b, i], B[b, j]) with B given per coordinate: Bt (nb, 3, Nb).
 * `scratch` holds Nb doubles per thread. */
static void
pair_cov(const double *A, long nb, long Na, const double *Bt, long Nb, double a,
         double inv_ls, double s2, double *out, double *scratch, int threads)
{
#pragma omp parallel num_threads(threads)
    {
        double *d = scratch + (size_t)omp_get_thread_num() * (size_t)Nb;
#pragma omp for schedule(static)
        for (long bi = 0; bi < nb * Na; ++bi) {
            const long b = bi / Na;
            const double *p = A + 3 * bi;
            const double *bx = Bt + 3 * Nb * b, *by = bx + Nb, *bz = by + Nb;
            for (long j = 0; j < Nb; ++j) {
                const double dx = p[0] - bx[j], dy = p[1] - by[j], dz = p[2] - bz[j];
                d[j] = dx * dx + dy * dy + dz * dz;
            }
            row(0.0, d, Nb, a, inv_ls, s2, out + bi * Nb);
        }
    }
}

#pragma GCC pop_options

/* Scratch space for `threads` threads of `per_thread` doubles, or NULL with MemoryError. */
static double *
scratch_for(int threads, long per_thread)
{
    const size_t n = (size_t)threads * (size_t)(per_thread > 0 ? per_thread : 1);
    double *s = malloc(sizeof(double) * n);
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
    int threads;
    if (!check_cpu())
        return NULL;
    if (!PyArg_ParseTuple(args, "KlKlKlKldddKi", &X, &N, &ax, &mx, &ay, &my, &az, &mz, &a,
                          &inv_ls, &s2, &out, &threads))
        return NULL;
    threads = threads > 0 ? threads : 1;
    double *scratch = scratch_for(threads, my * mz);
    if (scratch == NULL)
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    grid_cov((const double *)(uintptr_t)X, N, (const double *)(uintptr_t)ax, mx,
             (const double *)(uintptr_t)ay, my, (const double *)(uintptr_t)az, mz, a, inv_ls,
             s2, (double *)(uintptr_t)out, scratch, threads);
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
    int threads;
    if (!check_cpu())
        return NULL;
    if (!PyArg_ParseTuple(args, "KllKldddKi", &A, &nb, &Na, &Bt, &Nb, &a, &inv_ls, &s2, &out,
                          &threads))
        return NULL;
    threads = threads > 0 ? threads : 1;
    double *scratch = scratch_for(threads, Nb);
    if (scratch == NULL)
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    pair_cov((const double *)(uintptr_t)A, nb, Na, (const double *)(uintptr_t)Bt, Nb, a,
             inv_ls, s2, (double *)(uintptr_t)out, scratch, threads);
    Py_END_ALLOW_THREADS
    free(scratch);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"cpu_supported", py_cpu_supported, METH_NOARGS,
     "cpu_supported() -> bool: whether this CPU has AVX2 and FMA, which the other "
     "functions need."},
    {"grid_cov", py_grid_cov, METH_VARARGS,
     "grid_cov(X, N, ax, mx, ay, my, az, mz, a, inv_ls, s2, out, threads): raw pointers; "
     "use gpmap3d.ckernel instead."},
    {"pair_cov", py_pair_cov, METH_VARARGS,
     "pair_cov(A, nb, Na, Bt, Nb, a, inv_ls, s2, out, threads): raw pointers; use "
     "gpmap3d.ckernel instead."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ckernel",
                                    "Fused Matérn-3/2 × sparse covariance (float64, CPU).",
                                    -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC
PyInit__ckernel(void)
{
    __builtin_cpu_init();
    cpu_ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
    return PyModule_Create(&module);
}
