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


/* Cholesky factors of nb symmetric positive definite n × n matrices, row-major: L (lower,
 * zeros above the diagonal) from A's lower triangle. Computed as the upper factor U = Lᵀ,
 * right-looking, so that every update is an axpy along a contiguous row of U (the
 * dot-product form by rows is 4x slower at n = 100), then transposed in place. info[b] is
 * 0, or LAPACK's 1-based order of the first leading minor that is not positive definite;
 * then that L is all 0. */
#pragma GCC push_options
/* A NaN pivot must fail as it does in LAPACK: keep the comparison that -ffast-math's
 * finite-math assumption would fold away. */
#pragma GCC optimize("no-finite-math-only")
static void
SUF(cholesky)(const T *A, long nb, long n, T *L, int64_t *info, int threads)
{
#pragma omp parallel for schedule(static) num_threads(threads)
    for (long b = 0; b < nb; ++b) {
        const T *Ab = A + (size_t)b * (size_t)(n * n);
        T *U = L + (size_t)b * (size_t)(n * n);
        for (long i = 0; i < n; ++i) /* U = lower(A)ᵀ */
            for (long j = i; j < n; ++j)
                U[i * n + j] = Ab[j * n + i];
        long bad = 0;
        for (long k = 0; k < n; ++k) {
            T *Uk = U + k * n;
            if (!(Uk[k] > (T)0)) { /* also NaN */
                bad = k + 1;
                break;
            }
            const T d = SQRT(Uk[k]), r = (T)1 / d;
            Uk[k] = d;
            for (long j = k + 1; j < n; ++j)
                Uk[j] *= r;
            for (long i = k + 1; i < n; ++i) {
                const T u = Uk[i];
                T *restrict Ui = U + i * n;
                for (long j = i; j < n; ++j)
                    Ui[j] -= u * Uk[j];
            }
        }
        if (bad) {
            memset(U, 0, sizeof(T) * (size_t)(n * n));
        } else {
            for (long i = 0; i < n; ++i) /* L = Uᵀ, in place */
                for (long j = i + 1; j < n; ++j) {
                    U[j * n + i] = U[i * n + j];
                    U[i * n + j] = (T)0;
                }
        }
        info[b] = bad;
    }
}
#pragma GCC pop_options

/* The variance's sum of squares of the forward substitution V = L⁻¹ K:
 * vv[b, q] = Σ_i V[b, i, q]², for L (nb, n, n) lower-triangular and K (nb, n, Q), both
 * row-major; K is only read. Columns are done in tiles of TW (NV vectors of VL): a tile
 * of V (n × TW, in `scratch`, n·TW values per thread) stays in the L1 cache while each
 * row is computed from the rows above it with NV independent FMA chains. */
static void
SUF(lower_sumsq)(const T *L, long nb, long n, const T *K, long Q, T *vv, T *scratch,
                 int threads)
{
    const long tiles = (Q + TW - 1) / TW;
#pragma omp parallel num_threads(threads)
    {
        VEC *buf = (VEC *)(scratch + (size_t)omp_get_thread_num() * (size_t)(n * TW));
#pragma omp for schedule(static)
        for (long bt = 0; bt < nb * tiles; ++bt) {
            const long b = bt / tiles, q0 = (bt % tiles) * TW;
            const long w = Q - q0 < TW ? Q - q0 : TW;
            const T *Lb = L + (size_t)b * (size_t)(n * n);
            const T *Kb = K + (size_t)b * (size_t)(n * Q) + q0;
            VEC s[NV];
            for (int m = 0; m < NV; ++m)
                s[m] = (VEC){0};
            for (long i = 0; i < n; ++i) {
                VEC acc[NV];
                if (w == TW) {
                    memcpy(acc, Kb + i * Q, sizeof acc);
                } else { /* the last, partial tile: zero columns beyond Q */
                    T *a = (T *)acc;
                    for (long c = 0; c < TW; ++c)
                        a[c] = c < w ? Kb[i * Q + c] : (T)0;
                }
                const T *Li = Lb + i * n;
                for (long j = 0; j < i; ++j) {
                    const T l = Li[j];
                    const VEC *vj = buf + j * NV;
                    for (int m = 0; m < NV; ++m)
                        acc[m] -= l * vj[m];
                }
                const T r = (T)1 / Li[i];
                for (int m = 0; m < NV; ++m) {
                    acc[m] *= r;
                    buf[i * NV + m] = acc[m];
                    s[m] += acc[m] * acc[m];
                }
            }
            const T *sv = (const T *)s;
            for (long c = 0; c < w; ++c)
                vv[(size_t)b * (size_t)Q + q0 + c] = sv[c];
        }
    }
}
