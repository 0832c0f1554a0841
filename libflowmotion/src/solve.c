/* solve.c - the 3x3 eigen-decompositions and linear solves of the host
 * layer, through LAPACKE's work interfaces (column-major: they allocate
 * nothing, where LAPACKE's row-major drivers malloc a workspace and
 * transposed copies at every call). Reentrant. */
#include <float.h>
#include <lapacke.h>
#include <math.h>
#include <string.h>

#include "internal.h"

void fm__sym3_unpack(const double g[6], double a[9])
{
    a[0] = g[0]; a[1] = g[3]; a[2] = g[5];
    a[3] = g[3]; a[4] = g[1]; a[5] = g[4];
    a[6] = g[5]; a[7] = g[4]; a[8] = g[2];
}

/* LAPACKE_dsyev(LAPACK_ROW_MAJOR, 'V', 'U', n, a, n, w) step for step
 * without its three allocations (work, and the transposed copy in and out):
 * the NaN check of the upper triangle (info -5, LAPACKE's default), the
 * workspace query, then dsyev on the column-major transpose, transposed
 * back. n <= 8 (the 3x3 and 5x5 of this library); a larger workspace than
 * the stack's falls back to LAPACKE_dsyev itself. */
int fm__dsyev_rows(int n, double *a, double *w)
{
    double t[64], work[512], q = 0;
    if (n < 1 || n > 8)
        return LAPACKE_dsyev(LAPACK_ROW_MAJOR, 'V', 'U', n, a, n, w);
    if (LAPACKE_get_nancheck())
        for (int r = 0; r < n; ++r)
            for (int c = r; c < n; ++c)
                if (isnan(a[r * n + c]))
                    return -5;
    lapack_int info = LAPACKE_dsyev_work(LAPACK_COL_MAJOR, 'V', 'U', n, t, n, w, &q, -1);
    if (info != 0)
        return info;
    const lapack_int lwork = (lapack_int)q;
    if (lwork < 1 || lwork > (lapack_int)(sizeof work / sizeof work[0]))
        return LAPACKE_dsyev(LAPACK_ROW_MAJOR, 'V', 'U', n, a, n, w);
    for (int r = 0; r < n; ++r)
        for (int c = 0; c < n; ++c)
            t[r + n * c] = a[r * n + c];
    info = LAPACKE_dsyev_work(LAPACK_COL_MAJOR, 'V', 'U', n, t, n, w, work, lwork);
    for (int r = 0; r < n; ++r)
        for (int c = 0; c < n; ++c)
            a[r * n + c] = t[r + n * c];
    return info;
}

fm_status fm__sym3_eigen(const double a[9], double vals[3], double vecs[9])
{
    for (int i = 0; i < 9; ++i)
        if (!isfinite(a[i]))
            return fm__fail(FM_ERR_DEGENERATE,
                            "the moment matrix is not finite (flow values overflow the sums)");
    memcpy(vecs, a, 9 * sizeof(double));
    /* dsyev: eigenvalues ascending, eigenvectors overwrite the matrix (as
     * columns in row-major layout). */
    lapack_int info = fm__dsyev_rows(3, vecs, vals);
    if (info != 0)
        return fm__fail(FM_ERR_LAPACK, "LAPACKE_dsyev failed (info=%d)", (int)info);
    return FM_OK;
}

fm_status fm__solve3(const double a[9], const double b[3], double x[3])
{
    double lu[9];
    lapack_int piv[3];
    memcpy(lu, a, sizeof lu);
    memcpy(x, b, 3 * sizeof(double));
    /* LAPACKE_dgesv(LAPACK_ROW_MAJOR, 3, 1, lu, 3, piv, x, 1) without its
     * two allocations: its NaN checks (info -4, -7), then the same column-
     * major dgesv on the transposed matrix (one right-hand side: x as is) */
    lapack_int info = 0;
    const int check = LAPACKE_get_nancheck();
    for (int i = 0; check && i < 9 && !info; ++i)
        if (isnan(lu[i]))
            info = -4;
    for (int i = 0; check && i < 3 && !info; ++i)
        if (isnan(x[i]))
            info = -7;
    if (!info) {
        double t[9];
        for (int r = 0; r < 3; ++r)
            for (int c = 0; c < 3; ++c)
                t[r + 3 * c] = lu[r * 3 + c];
        info = LAPACKE_dgesv_work(LAPACK_COL_MAJOR, 3, 1, t, 3, piv, x, 3);
    }
    if (info > 0)
        return fm__fail(FM_ERR_DEGENERATE, "the 3x3 system is singular (dgesv info=%d)",
                        (int)info);
    if (info < 0)
        return fm__fail(FM_ERR_LAPACK, "LAPACKE_dgesv failed (info=%d)", (int)info);
    return FM_OK;
}

double fm__condition(const double vals[3])
{
    const double cap = 1.0 / DBL_EPSILON;
    if (!(vals[2] > 0))
        return cap;
    if (vals[0] <= vals[2] / cap)
        return cap;
    return vals[2] / vals[0];
}
