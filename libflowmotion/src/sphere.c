/* sphere.c - minimisers of the direction searches, independent of any
 * objective: Newton's method on the unit sphere (the ML_ab search of [BH]
 * section 5, eq. 72-75, in general.c, and the ML_2 refinement of [BH] 3.2,
 * eq. 17, where general.c's Gauss-Newton cannot start or for auto's
 * noise-corrected objective), the Fibonacci lattice of the coarse hemisphere search
 * ([BH] section 5: E(T) = E(-T), so a hemisphere suffices), and Brent's
 * minimiser on a line (the angle phi of [EB] section 2.7, eq. 16,
 * subspace_optimized.c).
 *
 * Pure host arithmetic: no OpenCL, no plan, no allocation (the lattice's
 * scratch is the caller's, the plan's p->lattice). Reentrant: every state
 * is in the arguments. Nothing here calls another file of the library
 * except through the objective passed in. */
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

#define FM_PI 3.14159265358979323846

void fm__unit3(double v[3])
{
    const double n = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    v[0] /= n; v[1] /= n; v[2] /= n;
}

/* Newton's method in tangent-plane coordinates with derivatives by central
 * differences (7 evaluations a step), step control by backtracking; it stops
 * after a full Newton step shorter than 1e-6 rad, or when the step falls
 * below 1e-10 rad or no longer descends.
 * The mixed derivative uses both diagonal corners (+e1 +e2 and -e1 -e2), so
 * every second derivative is second-order accurate: with the one-corner
 * formula the error of h12 is O(h f_112), which in a narrow valley (when
 * the image sees a narrow cone of directions the valley of E is thousands
 * of times steeper across than along) exceeds sqrt(h11 h22) and made the
 * Hessian look indefinite, so the iteration crept along the valley in
 * gradient steps of 1e-4 and stopped far from the minimum. Where the
 * Hessian is not positive definite, the step is Levenberg's: the Hessian
 * shifted by its most negative eigenvalue (plus 1e-6 of the largest), so
 * that it still follows the curvature it has. */
fm_status fm__sphere_newton(fm_sphere_fn f, void *ctx, double T[3], int max_iter, double *E_out,
                            int *evals, int *converged)
{
    const double h = 1e-4;
    double E0;
    fm_status s = f(ctx, T, &E0);
    if (s != FM_OK)
        return s;
    ++*evals;
    *converged = 0;
    for (int it = 0; it < max_iter; ++it) {
        /* tangent basis */
        double e1[3], e2[3];
        const int ax = fabs(T[0]) < 0.6 ? 0 : (fabs(T[1]) < 0.6 ? 1 : 2);
        double a[3] = {0, 0, 0};
        a[ax] = 1;
        e1[0] = a[1] * T[2] - a[2] * T[1];
        e1[1] = a[2] * T[0] - a[0] * T[2];
        e1[2] = a[0] * T[1] - a[1] * T[0];
        fm__unit3(e1);
        e2[0] = T[1] * e1[2] - T[2] * e1[1];
        e2[1] = T[2] * e1[0] - T[0] * e1[2];
        e2[2] = T[0] * e1[1] - T[1] * e1[0];
        /* seven-point stencil: centre, +-e1, +-e2, +(e1 + e2), -(e1 + e2) */
        static const int stencil[6][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}, {1, 1}, {-1, -1}};
        double F[6];
        for (int q = 0; q < 6; ++q) {
            double P[3];
            for (int k = 0; k < 3; ++k)
                P[k] = T[k] + stencil[q][0] * h * e1[k] + stencil[q][1] * h * e2[k];
            fm__unit3(P);
            if ((s = f(ctx, P, &F[q])) != FM_OK)
                return s;
            ++*evals;
        }
        const double g1 = (F[0] - F[1]) / (2 * h), g2 = (F[2] - F[3]) / (2 * h);
        const double h11 = (F[0] - 2 * E0 + F[1]) / (h * h);
        const double h22 = (F[2] - 2 * E0 + F[3]) / (h * h);
        const double h12 = (F[4] + F[5] - F[0] - F[1] - F[2] - F[3] + 2 * E0) / (2 * h * h);
        /* eigenvalues of the 2x2 Hessian */
        const double tr = 0.5 * (h11 + h22), rad = hypot(0.5 * (h11 - h22), h12);
        const double lmin = tr - rad, lmax = tr + rad;
        double mu = 0;
        if (!(lmin > 1e-12 * fabs(lmax)))
            mu = -lmin + 1e-6 * fabs(lmax) + DBL_MIN;
        const double a11 = h11 + mu, a22 = h22 + mu, det = a11 * a22 - h12 * h12;
        double d1 = -(a22 * g1 - h12 * g2) / det, d2 = -(-h12 * g1 + a11 * g2) / det;
        double len = sqrt(d1 * d1 + d2 * d2);
        if (!isfinite(len)) {
            /* no usable curvature (E flat or not finite here) */
            const double gn = sqrt(g1 * g1 + g2 * g2);
            if (!(gn > 0) || !isfinite(gn)) {
                *converged = isfinite(E0) && gn == 0;
                break;
            }
            d1 = -0.05 * g1 / gn;
            d2 = -0.05 * g2 / gn;
            len = 0.05;
        }
        if (len > 0.2) {
            d1 *= 0.2 / len;
            d2 *= 0.2 / len;
            len = 0.2;
        }
        if (len < 1e-10) {
            *converged = 1;
            break;
        }
        /* A full Newton step (Hessian positive definite) this short is the
         * last one needed: Newton's error after it is of the order of len^2
         * times the relative change of the Hessian over the step (1e-12 rad
         * and less), below what another round of seven evaluations could
         * resolve (each objective evaluation of ML_2 is a pass over the
         * field, and this round was a fifth of a typical search). */
        const int last = mu == 0 && len < 1e-6;
        int accepted = 0;
        for (int bt = 0; bt < 40; ++bt) {
            double P[3], E1;
            for (int k = 0; k < 3; ++k)
                P[k] = T[k] + d1 * e1[k] + d2 * e2[k];
            fm__unit3(P);
            if ((s = f(ctx, P, &E1)) != FM_OK)
                return s;
            ++*evals;
            if (E1 <= E0) {
                memcpy(T, P, 3 * sizeof(double));
                E0 = E1;
                accepted = 1;
                break;
            }
            d1 *= 0.5;
            d2 *= 0.5;
            len *= 0.5;
            if (len < 1e-10)
                break;
        }
        if (!accepted || last) { /* at the minimum to precision */
            *converged = 1;
            break;
        }
    }
    *E_out = E0;
    return FM_OK;
}

/* ---- the coarse search: a lattice over the hemisphere ------------------ */
static int by_error(const void *a, const void *b)
{
    const double ea = ((const fm_lattice_point *)a)->E, eb = ((const fm_lattice_point *)b)->E;
    return ea < eb ? -1 : ea > eb ? 1
                   : ((const fm_lattice_point *)a)->i - ((const fm_lattice_point *)b)->i;
}

int fm__lattice_neq(int grid) { return grid / 6 > 12 ? grid / 6 : 12; }

void fm__lattice_dir(int i, int grid, int neq, double P[3])
{
    const double ga = FM_PI * (3.0 - sqrt(5.0));
    if (i < grid) {
        const double z = 1.0 - (i + 0.5) / grid; /* z in (0, 1] */
        const double r = sqrt(fmax(0.0, 1 - z * z)), ph = ga * i;
        P[0] = r * cos(ph); P[1] = r * sin(ph); P[2] = z;
    } else {
        const double ph = (i - grid) * FM_PI / neq;
        P[0] = cos(ph); P[1] = sin(ph); P[2] = 0;
    }
}

fm_status fm__lattice_starts(fm_sphere_fn f, void *ctx, int grid, fm_lattice_point *pts,
                             double starts[FM_LATTICE_MAX_STARTS][3], int *nstarts, int *evals)
{
    const int neq = fm__lattice_neq(grid), n = grid + neq;
    int nfin = 0;
    *nstarts = 0;
    for (int i = 0; i < n; ++i) {
        double P[3], e;
        fm__lattice_dir(i, grid, neq, P);
        fm_status s = f(ctx, P, &e);
        if (s != FM_OK)
            return s;
        if (isfinite(e)) {
            pts[nfin].E = e;
            pts[nfin++].i = i;
        }
    }
    *evals = n;
    if (nfin == 0)
        return FM_OK;
    int nstart_max = grid / 160;
    nstart_max = nstart_max < 1 ? 1
               : nstart_max > FM_LATTICE_MAX_STARTS ? FM_LATTICE_MAX_STARTS : nstart_max;
    if (nstart_max == 1) {
        /* one start: the first of the sorted order (by_error's, a total
         * order) without the sort, which was a tenth of a robust
         * bh-general's time (120 least-median hypotheses of 300 points) */
        int b = 0;
        for (int k = 1; k < nfin; ++k)
            if (by_error(&pts[k], &pts[b]) < 0)
                b = k;
        fm__lattice_dir(pts[b].i, grid, neq, starts[0]);
        *nstarts = 1;
        return FM_OK;
    }
    qsort(pts, (size_t)nfin, sizeof *pts, by_error);
    const double sep = cos(10.0 * FM_PI / 180);
    int ns = 0;
    for (int k = 0; k < nfin && ns < nstart_max; ++k) {
        double P[3];
        fm__lattice_dir(pts[k].i, grid, neq, P);
        int far = 1;
        for (int j = 0; j < ns && far; ++j)
            far = fabs(P[0] * starts[j][0] + P[1] * starts[j][1] + P[2] * starts[j][2]) < sep;
        if (far)
            memcpy(starts[ns++], P, sizeof P);
    }
    *nstarts = ns;
    return FM_OK;
}

/* ---- Brent's minimiser on [a, b] --------------------------------------- */
/* Golden sections with parabolic steps, to |dx| < 1e-9 + 1e-10 |x|, from x
 * (inside [a, b], f(x) = fx already known). */
fm_status fm__brent(fm_line_fn f, void *ctx, double a, double b, double x, double fx,
                    int max_iter, double *x_out, int *evals, int *converged)
{
    const double cg = 0.3819660112501051;
    double w = x, v = x, fw = fx, fv = fx;
    double d = 0, e = 0;
    fm_status s;
    *converged = 0;
    for (int it = 0; it < max_iter; ++it) {
        const double xm = 0.5 * (a + b), tol1 = 1e-9 + 1e-10 * fabs(x), tol2 = 2 * tol1;
        if (fabs(x - xm) <= tol2 - 0.5 * (b - a)) {
            *converged = 1;
            break;
        }
        double uu;
        if (fabs(e) > tol1) {
            double r = (x - w) * (fx - fv), q = (x - v) * (fx - fw), pp = (x - v) * q - (x - w) * r;
            q = 2 * (q - r);
            if (q > 0)
                pp = -pp;
            q = fabs(q);
            const double etemp = e;
            e = d;
            if (fabs(pp) >= fabs(0.5 * q * etemp) || pp <= q * (a - x) || pp >= q * (b - x)) {
                e = (x >= xm) ? a - x : b - x;
                d = cg * e;
            } else {
                d = pp / q;
                uu = x + d;
                if (uu - a < tol2 || b - uu < tol2)
                    d = (xm - x >= 0) ? tol1 : -tol1;
            }
        } else {
            e = (x >= xm) ? a - x : b - x;
            d = cg * e;
        }
        uu = (fabs(d) >= tol1) ? x + d : x + (d >= 0 ? tol1 : -tol1);
        double fu;
        if ((s = f(ctx, uu, &fu)) != FM_OK)
            return s;
        ++*evals;
        if (fu <= fx) {
            if (uu >= x) a = x; else b = x;
            v = w; fv = fw; w = x; fw = fx; x = uu; fx = fu;
        } else {
            if (uu < x) a = uu; else b = uu;
            if (fu <= fw || w == x) {
                v = w; fv = fw; w = uu; fw = fu;
            } else if (fu <= fv || v == x || v == w) {
                v = uu; fv = fu;
            }
        }
    }
    *x_out = x;
    return FM_OK;
}
