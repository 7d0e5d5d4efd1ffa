/* Fused Matérn-3/2 × sparse covariance for the CPU hot path (float64).
 *
 * Why this exists: torch evaluates k(r) = σ² (1 + a r) e^{-a r} · sparse(r) as about
 * eighteen element-wise passes over a (B, n, Q) tensor, with MKL's high-accuracy
 * transcendental functions; on the bunny that was half of the cell-update time. Here
 * each value is computed once, in registers, with glibc's vectorised exp and sin
 * (libmvec, at most 4 ulp), so the covariance costs about a fifth of the torch pass.
 * gpmap3d.ckernel checks it against the torch formula; torch remains the path for
 * gradients, GPUs, float32 and every other kernel.
 *
 * The file is compiled with -O3 -ffast-math -mavx2 -mfma -fopenmp (see setup.py); the
 * inputs are finite (validated upstream), which -ffast-math assumes.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <omp.h>
#include <stdint.h>
#include <stdlib.h>

/* One row of covariances from squared distances `dx2 + d[k]`, k < n. */
__attribute__((noinline)) static void
row(double dx2, const double *restrict d, long n, double a, double inv_ls, double s2,
    double *restrict out)
{
    for (long k = 0; k < n; ++k) {
        const double r = sqrt(dx2 + d[k]);
        const double ar = a * r;
        const double matern = (1.0 + ar) * exp(-ar);
        /* sparse kernel in w = 1 - r/ℓ_s, clamped at 0 (Kernel Sparse.correlation_):
         * c = ((2 + cos 2πw) w - 3 sin(2πw) / 2π) / 3, exactly 0 outside the support.
         * cos t = 1 - 2 sin²(t/2): GCC would merge sin t and cos t into one sincos call,
         * which has no vector version, so the cosine comes from a second sine. */
        const double w = fmax(1.0 - r * inv_ls, 0.0);
        const double t = 6.283185307179586 * w;
        const double h = sin(0.5 * t);
        const double sparse =
            ((3.0 - 2.0 * h * h) * w - 0.4774648292756860 * sin(t)) * (1.0 / 3.0);
        out[k] = s2 * matern * sparse;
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

static PyObject *
py_grid_cov(PyObject *self, PyObject *args)
{
    unsigned long long X, ax, ay, az, out;
    long N, mx, my, mz;
    double a, inv_ls, s2;
    int threads;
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
    return PyModule_Create(&module);
}
