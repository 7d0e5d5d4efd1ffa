/* The compute functions of _ckernel.c, for one floating type: included twice by it, with
 * T (the type), GC (the G coefficients in that type), NG (how many of them), SUF(name) (the function names'
 * suffix) and EXP, SQRT, FMAX (the type's functions) defined. Not a header of its own; no include guard on purpose. */

/* One row of covariances from squared distances `dx2 + d[k]`, k < n. */
__attribute__((noinline)) static void
SUF(row)(T dx2, const T *restrict d, long n, T a, T inv_ls, T s2, T *restrict out)
{
    for (long k = 0; k < n; ++k) {
        const T r = SQRT(dx2 + d[k]);
        const T ar = a * r;
        const T matern = ((T)1 + ar) * EXP(-ar);
        /* clamped at 0: exactly 0 outside the support */
        const T w = FMAX((T)1 - r * inv_ls, (T)0);
        const T u = w * w, t = u - (T)0.5;
        T g = GC[NG - 1];
        for (int m = NG - 2; m >= 0; --m)
            g = g * t + GC[m];
        out[k] = s2 * matern * (w * u * u * g);
    }
}

/* out[p, i*my*mz + j*mz + k] = k(X[p], (ax[i], ay[j], az[k])) for p < N.
 * `scratch` holds my*mz doubles per thread. */
static void
SUF(grid_cov)(const T *X, long N, const T *ax, long mx, const T *ay, long my, const T *az,
              long mz, T a, T inv_ls, T s2, T *out, T *scratch, int threads)
{
    const long myz = my * mz, Q = mx * myz;
#pragma omp parallel num_threads(threads)
    {
        T *dyz = scratch + (size_t)omp_get_thread_num() * (size_t)myz;
#pragma omp for schedule(static)
        for (long p = 0; p < N; ++p) {
            const T x = X[3 * p], y = X[3 * p + 1], z = X[3 * p + 2];
            for (long j = 0; j < my; ++j) {
                const T dy = y - ay[j];
                for (long k = 0; k < mz; ++k) {
                    const T dz = z - az[k];
                    dyz[j * mz + k] = dy * dy + dz * dz;
                }
            }
            for (long i = 0; i < mx; ++i) {
                const T dx = x - ax[i];
                SUF(row)(dx * dx, dyz, myz, a, inv_ls, s2, out + p * Q + i * myz);
            }
        }
    }
}

/* out[b, i, j] = k(A[b, i], B[b, j]) with B given per coordinate: Bt (nb, 3, Nb).
 * `scratch` holds Nb doubles per thread. */
static void
SUF(pair_cov)(const T *A, long nb, long Na, const T *Bt, long Nb, T a, T inv_ls, T s2, T *out,
              T *scratch, int threads)
{
#pragma omp parallel num_threads(threads)
    {
        T *d = scratch + (size_t)omp_get_thread_num() * (size_t)Nb;
#pragma omp for schedule(static)
        for (long bi = 0; bi < nb * Na; ++bi) {
            const long b = bi / Na;
            const T *p = A + 3 * bi;
            const T *bx = Bt + 3 * Nb * b, *by = bx + Nb, *bz = by + Nb;
            for (long j = 0; j < Nb; ++j) {
                const T dx = p[0] - bx[j], dy = p[1] - by[j], dz = p[2] - bz[j];
                d[j] = dx * dx + dy * dy + dz * dz;
            }
            SUF(row)((T)0, d, Nb, a, inv_ls, s2, out + bi * Nb);
        }
    }
}

