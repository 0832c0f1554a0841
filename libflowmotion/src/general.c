/* general.c - Bruss & Horn's general motion ([BH] section 5): the ML_ab
 * norm (eq. 72-75) whose error for a direction T after the best Omega is
 * a fixed function of the one-pass moments, minimised over the sphere
 * (bh-general; the second minimum of a planar scene, the per-tile error of
 * the robust search), and the ML_2 refinement ([BH] 3.2, eq. 17: the flow
 * residual after the best depth and rotation, bh-ml2 and auto's
 * fm__ml2_refine), minimised by Gauss-Newton (one Jacobian pass,
 * covariance.c, and one given-T pass, [EB] eq. 14, given_t.c, per step).
 *
 * The minimisers of the ML_ab search (Newton on the sphere, the lattice
 * search; for ML_2 only where Gauss-Newton cannot start, and for the
 * noise-corrected objective of auto) are sphere.c's;
 * the orientation of T by the depth sign is bh.c's. Allocates nothing: the
 * lattice's scratch is the plan's (p->lattice, FM_LATTICE_MAX_GRID). */
#include <float.h>
#include <math.h>
#include <string.h>

#include "passes.h"

#define MO(i, j) fm__mono(i, j)
#define FM_PI 3.14159265358979323846

/* ---- [BH] section 5 from the one-pass moments ---------------------------
 * For the ML_ab norm (eq. 72, 74) the error for direction T after the best
 * Omega is E(T) = T^T G T - b^T H^-1 b with H = sum k k^T, b = sum t k,
 * t = T . q, k = K T, K = |s|^2 I - s s^T. The entries of K are quadratics
 * in (x, y), so H and b are fixed combinations of the geometric sums
 * (degree <= 4) and the flow-linear sums (degree <= 3) of one pass: E and
 * its derivatives for any T cost a few hundred flops on the host. */
typedef struct {
    double c;
    int i, j;
} term;
typedef struct {
    int n;
    term t[2];
} poly;

/* K_ab as polynomials in x, y */
static const poly Kp[3][3] = {
    {{2, {{1, 0, 2}, {1, 0, 0}}}, {1, {{-1, 1, 1}}}, {1, {{-1, 1, 0}}}},
    {{1, {{-1, 1, 1}}}, {2, {{1, 2, 0}, {1, 0, 0}}}, {1, {{-1, 0, 1}}}},
    {{1, {{-1, 1, 0}}}, {1, {{-1, 0, 1}}}, {2, {{1, 2, 0}, {1, 0, 2}}}},
};
/* q_c = sum over terms of u * (u-poly) + v * (v-poly) */
static const poly Qu[3] = {{0, {{0, 0, 0}}}, {1, {{-1, 0, 0}}}, {1, {{1, 0, 1}}}};
static const poly Qv[3] = {{1, {{1, 0, 0}}}, {0, {{0, 0, 0}}}, {1, {{-1, 1, 0}}}};

typedef struct {
    double G[9];
    double QK[3][3][3];       /* sum q_c K_ad */
    double KK[3][3][3][3];    /* sum K_ac K_bd */
} general_sums;
_Static_assert(sizeof(general_sums) == FM_REGION_BYTES, "FM_REGION_BYTES (internal.h)");

static void general_prepare(const fm_moments *m, general_sums *gs)
{
    fm__sym3_unpack(m->G, gs->G);
    for (int c = 0; c < 3; ++c)
        for (int a = 0; a < 3; ++a)
            for (int d = 0; d < 3; ++d) {
                double s = 0;
                for (int x = 0; x < Kp[a][d].n; ++x) {
                    const term kt = Kp[a][d].t[x];
                    for (int y = 0; y < Qu[c].n; ++y)
                        s += kt.c * Qu[c].t[y].c *
                             m->flow_u[MO(kt.i + Qu[c].t[y].i, kt.j + Qu[c].t[y].j)];
                    for (int y = 0; y < Qv[c].n; ++y)
                        s += kt.c * Qv[c].t[y].c *
                             m->flow_v[MO(kt.i + Qv[c].t[y].i, kt.j + Qv[c].t[y].j)];
                }
                gs->QK[c][a][d] = s;
            }
    for (int a = 0; a < 3; ++a)
        for (int c = 0; c < 3; ++c)
            for (int b = 0; b < 3; ++b)
                for (int d = 0; d < 3; ++d) {
                    double s = 0;
                    for (int x = 0; x < Kp[a][c].n; ++x)
                        for (int y = 0; y < Kp[b][d].n; ++y) {
                            const term p1 = Kp[a][c].t[x], p2 = Kp[b][d].t[y];
                            s += p1.c * p2.c * m->geom[MO(p1.i + p2.i, p1.j + p2.j)];
                        }
                    gs->KK[a][c][b][d] = s;
                }
}

/* E(T) for unit T, and the minimising Omega; returns 0 if H is singular */
static int general_eval(const general_sums *gs, const double T[3], double *E, double omega[3])
{
    double H[9] = {0}, b[3] = {0}, tGt = 0, tt[3][3];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            tGt += T[i] * gs->G[i * 3 + j] * T[j];
    for (int c = 0; c < 3; ++c)
        for (int d = 0; d < 3; ++d)
            tt[c][d] = T[c] * T[d];
    for (int a = 0; a < 3; ++a)
        for (int c = 0; c < 3; ++c)
            for (int d = 0; d < 3; ++d)
                b[a] += tt[c][d] * gs->QK[c][a][d];
    /* the lower triangle of H only: the factorisation below reads no other
     * entry (the host's lattice searches evaluate E thousands of times) */
    for (int a = 0; a < 3; ++a)
        for (int bb = 0; bb <= a; ++bb) {
            double s = 0;
            for (int c = 0; c < 3; ++c)
                for (int d = 0; d < 3; ++d)
                    s += tt[c][d] * gs->KK[a][c][bb][d];
            H[a * 3 + bb] = s;
        }
    /* E = T^T G T - b^T H^-1 b by the Cholesky factor H = L L^T:
     * E = T^T G T - |L^-1 b|^2. Backward stable, so E is smooth in T to
     * about DBL_EPSILON * T^T G T; Cramer's rule left cond(H) * DBL_EPSILON *
     * |b . Omega| of noise in E, which the finite differences of the Newton
     * steps divide by h^2 (and cond(H) exceeds 1e6 when the image sees a
     * narrow cone of directions, e.g. a principal point far outside it). H
     * counts as singular when det H <= 1e-14 H11 H22 H33 (det H is the
     * product of the squared pivots). */
    const double scale = H[0] * H[4] * H[8];
    if (!(H[0] > 0) || !isfinite(scale))
        return 0;
    const double l00 = sqrt(H[0]), l10 = H[3] / l00, l20 = H[6] / l00;
    const double d1 = H[4] - l10 * l10;
    if (!(d1 > 0))
        return 0;
    const double l11 = sqrt(d1), l21 = (H[7] - l20 * l10) / l11;
    const double d2 = H[8] - l20 * l20 - l21 * l21;
    if (!(d2 > 0) || !(H[0] * d1 * d2 > 1e-14 * scale))
        return 0;
    const double l22 = sqrt(d2);
    const double z0 = b[0] / l00, z1 = (b[1] - l10 * z0) / l11,
                 z2 = (b[2] - l20 * z0 - l21 * z1) / l22;
    *E = tGt - (z0 * z0 + z1 * z1 + z2 * z2);
    if (omega) {
        omega[2] = z2 / l22;
        omega[1] = (z1 - l21 * omega[2]) / l11;
        omega[0] = (z0 - l10 * omega[1] - l20 * omega[2]) / l00;
    }
    return isfinite(*E);
}

static fm_status general_fn(void *ctx, const double T[3], double *E)
{
    if (!general_eval((const general_sums *)ctx, T, E, NULL))
        *E = HUGE_VAL;
    return FM_OK;
}

fm_status fm__general_fit(const fm_moments *m, int grid, const double *T_start, int max_iter,
                          fm_lattice_point *lattice, double T[3], double omega[3], double *E,
                          int *evals, int *converged)
{
    general_sums gs;
    general_prepare(m, &gs);
    if (!(m->G[0] + m->G[1] > 0))
        return fm__fail(FM_ERR_DEGENERATE, "the flow is zero at every valid pixel: the motion "
                        "is a zero rotation and the translation is undefined");
    *evals = 0;
    if (T_start) {
        double best;
        memcpy(T, T_start, 3 * sizeof(double));
        fm__unit3(T);
        if (!general_eval(&gs, T, &best, NULL))
            return fm__fail(FM_ERR_DEGENERATE, "the rotation is undetermined for the start "
                            "direction (too few valid pixels)");
        ++*evals;
        fm_status s = fm__sphere_newton(general_fn, &gs, T, max_iter, E, evals, converged);
        if (s != FM_OK)
            return s;
        general_eval(&gs, T, E, omega);
        return FM_OK;
    }
    /* Coarse search, then Newton from several starts: the lowest lattice
     * points at least 10 degrees apart (up to sign), up to one start per
     * 160 lattice directions (12 for the default 2,000; fm__lattice_starts,
     * sphere.c). One start is not enough: E has a valley along the directions that explain the
     * parallax, which narrows as the cone of viewing directions does (a
     * principal point far outside the image, a narrow field of view) to
     * well below the lattice spacing, and local minima along it. The
     * lattice point of smallest E is then merely the one nearest the valley
     * floor, anywhere along it; Newton from there can stop in a local
     * minimum with T far off and Omega many times too large. Every start is
     * polished and the smallest polished E wins. */
    if (grid < 1 || grid > FM_LATTICE_MAX_GRID || !lattice)
        return fm__fail(FM_ERR_INVALID_ARGUMENT, "fm__general_fit: a lattice of %d directions "
                        "(1..%d, with the plan's scratch)", grid, FM_LATTICE_MAX_GRID);
    double starts[FM_LATTICE_MAX_STARTS][3];
    int ns = 0;
    fm_status s = fm__lattice_starts(general_fn, &gs, grid, lattice, starts, &ns, evals);
    if (s != FM_OK)
        return s;
    if (ns == 0)
        return fm__fail(FM_ERR_DEGENERATE, "the rotation is undetermined for every direction "
                        "(too few valid pixels)");
    double best = HUGE_VAL;
    *converged = 0;
    memcpy(T, starts[0], 3 * sizeof(double)); /* ns >= 1: pts[0] is always a start */
    for (int j = 0; j < ns; ++j) {
        double Tj[3], Ej;
        int cj = 0;
        memcpy(Tj, starts[j], sizeof Tj);
        s = fm__sphere_newton(general_fn, &gs, Tj, max_iter, &Ej, evals, &cj);
        if (s != FM_OK)
            return s;
        if (Ej < best) {
            best = Ej;
            memcpy(T, Tj, sizeof Tj);
            *converged = cj;
        }
    }
    if (!general_eval(&gs, T, E, omega))
        return fm__fail(FM_ERR_DEGENERATE, "the rotation is undetermined for every direction "
                        "(too few valid pixels)");
    return FM_OK;
}

/* E of one region (its moments) for a given T and Omega:
 * T^T G T - 2 b . Omega + Omega^T H Omega ([BH] eq. 74 without the
 * constraint term), for the robust scoring of tiles. */
void fm__general_region_prepare(const fm_moments *m, void *buf)
{
    general_prepare(m, (general_sums *)buf);
}

size_t fm__general_region_size(void) { return sizeof(general_sums); }

double fm__general_region_error(const void *buf, const double T[3], const double w[3])
{
    const general_sums *gs = (const general_sums *)buf;
    double tGt = 0, bw = 0, wHw = 0, tt[3][3];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            tGt += T[i] * gs->G[i * 3 + j] * T[j];
    for (int c = 0; c < 3; ++c) /* T_c T_d once (the same products as inline) */
        for (int d = 0; d < 3; ++d)
            tt[c][d] = T[c] * T[d];
    for (int a = 0; a < 3; ++a)
        for (int c = 0; c < 3; ++c)
            for (int d = 0; d < 3; ++d)
                bw += w[a] * T[c] * T[d] * gs->QK[c][a][d];
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
            double h = 0;
            for (int c = 0; c < 3; ++c)
                for (int d = 0; d < 3; ++d)
                    h += tt[c][d] * gs->KK[a][c][b][d];
            wHw += w[a] * h * w[b];
        }
    return tGt - 2 * bw + wHw;
}

fm_status fm__general_finish(const fm_moments *m, const double T[3], const double w[3], double E,
                             int evals, int conv, fm_motion *out)
{
    memcpy(out->omega, w, 3 * sizeof(double));
    out->flags |= FM_FLAG_HAS_OMEGA | (conv ? FM_FLAG_CONVERGED : 0);
    out->iterations = evals;
    out->residual = fmax(E, 0.0) / (m->geom[0] > 0 ? m->geom[0] : 1.0);
    fm__orient(m, T, out);
    /* eigen data: those of G, the matrix of the translation part */
    double G[9];
    fm__sym3_unpack(m->G, G);
    fm_status s = fm__sym3_eigen(G, out->eigenvalues, out->eigenvectors);
    if (s != FM_OK)
        return s;
    out->condition = fm__condition(out->eigenvalues);
    return FM_OK;
}

/* The best direction more than 20 degrees from +-T for the ML_ab norm of
 * the moments m (e.g. the other solution of a planar scene, T and the
 * plane's normal): the best point of a 2,000-direction lattice outside the
 * cone, refined by Newton. 1 and T2, E2 if Newton stays outside the cone. */
int fm__general_second(const fm_moments *m, const double T[3], int max_iter, double T2[3],
                       double *E2)
{
    general_sums gs;
    general_prepare(m, &gs);
    const int N = 2000;
    const double cone = cos(20.0 * FM_PI / 180);
    double best = HUGE_VAL;
    T2[0] = T2[1] = T2[2] = 0;
    for (int i = 0; i < N; ++i) { /* the hemisphere lattice without the equator */
        double P[3];
        fm__lattice_dir(i, N, fm__lattice_neq(N), P);
        if (fabs(P[0] * T[0] + P[1] * T[1] + P[2] * T[2]) > cone)
            continue;
        double e;
        if (general_eval(&gs, P, &e, NULL) && e < best) {
            best = e;
            memcpy(T2, P, 3 * sizeof(double));
        }
    }
    if (!isfinite(best))
        return 0;
    int evals = 0, conv = 0;
    if (fm__sphere_newton(general_fn, &gs, T2, max_iter, E2, &evals, &conv) != FM_OK)
        return 0;
    return fabs(T2[0] * T[0] + T2[1] * T[1] + T2[2] * T[2]) <= cone; /* else back at T */
}

/* A second, distinct direction that fits as well: fm__general_second with
 * an error within 0.1% (plus the moments' rounding) of E. */
static int second_minimum(const fm_moments *m, const double T[3], double E, int max_iter)
{
    double T2[3], E2;
    if (!fm__general_second(m, T, max_iter, T2, &E2))
        return 0;
    /* the moments carry float32 rounding: errors below ~FLT_EPSILON of
     * trace(G) cannot tell two fits apart */
    const double scale = m->G[0] + m->G[1] + m->G[2];
    return E2 <= E * 1.001 + 32 * FLT_EPSILON * scale;
}

fm_status fm__bh_general(fm_plan *p, const fm_moments *m, fm_motion *out)
{
    double T[3], w[3], E;
    int evals = 0, conv = 0;
    if (m->n_valid < 6)
        return fm__fail(FM_ERR_TOO_FEW_CONSTRAINTS,
                        "%lld valid pixel(s): general motion (5 unknowns and a depth per pixel) "
                        "needs at least 6", (long long)m->n_valid);
    fm_status s = fm__general_fit(m, FM_LATTICE_MAX_GRID, NULL, p->options.max_iterations,
                                  p->lattice, T, w, &E, &evals, &conv);
    if (s == FM_OK)
        s = fm__general_finish(m, T, w, E, evals, conv, out);
    if (s == FM_OK)
        s = fm__check_translation(p, NULL, out);
    if (s == FM_OK && second_minimum(m, T, E, p->options.max_iterations))
        out->flags |= FM_FLAG_AMBIGUOUS;
    return s;
}

/* The full-field ML_2 minimisation ([BH] 3.2, eq. 17, weighted by wts:
 * NULL for none) by Gauss-Newton with variable projection: at (T, Omega(T))
 * one Jacobian pass (covariance.c, every row and pixel) gives the gradient
 * sum w e J and H = sum w J J^T of the residual across A T over (t1, t2,
 * Omega), the step moves T, and Omega is then solved for the new T by eq.
 * 14 (the given-T pass, which also evaluates E: the step is kept if E does
 * not rise, else halved, at most 8 times). Its fixed point is where the
 * gradient, computed in double from the flow, vanishes: the minimum of E
 * itself, to the precision of the sums. It replaced Newton's method with
 * derivatives by central differences (sphere.c) on the full field, whose
 * gradient stalls at the rounding of E (a 640 x 480 bench field: |g| 2.4e-5
 * after 5 Newton rounds of 7 evaluations, 68 passes) and which needed 30-70
 * passes per refinement; Gauss-Newton needs 2 per step and, from the coarse
 * phase's minimum, 2-4 steps. Stops after a step shorter than 1e-9 rad or
 * when no halving descends (at the minimum to the precision of E).
 * *fallback = 1 (T unchanged) when H is singular at the start: the caller
 * then uses Newton's method. */
static fm_status ml2_gauss_newton(fm_plan *p, cl_mem wts, int solve_omega, int row_step,
                                  int max_iter, double T[3], double *E, int *evals, int *conv,
                                  int *fallback)
{
    /* the coarse phase (every n-th row) only starts the full one: its
     * minimum is that of a sample, 1e-6 rad is far below its error */
    const double tol = row_step > 1 ? 1e-6 : 1e-9;
    double w[3] = {0, 0, 0}, n, Ec, e1[3], e2[3], step[5];
    const double zero[3] = {0, 0, 0};
    const fm_objective obj = solve_omega ? FM_OBJ_ML2 : FM_OBJ_ML2_TRANSLATION;
    /* the secant correction R (r11, r12, r22) of the Gauss-Newton matrix and
     * the last step's gradient and step, as 3-vectors in the tangent plane */
    double R[3] = {0, 0, 0}, gp[3] = {0, 0, 0}, sp[3] = {0, 0, 0};
    int have_prev = 0;
    *conv = *fallback = 0;
    fm_status s =
        fm__given_t_ex(p, T, 1, solve_omega, 0.0, 0.0, row_step, wts, &Ec, w, &n, NULL);
    ++*evals;
    if (s == FM_ERR_DEGENERATE) {
        *fallback = 1;
        return FM_OK;
    }
    if (s != FM_OK)
        return s;
    for (int it = 0; it < max_iter; ++it) {
        int ok = 0;
        double g[2], hi[4];
        if ((s = fm__gauss_newton_step(p, obj, row_step, T, solve_omega ? w : zero, wts, step, g,
                                       hi, &ok)) != FM_OK)
            return s;
        ++*evals;
        const double dh = hi[0] * hi[3] - hi[1] * hi[1];
        if (!ok || !(dh > 0) || !(hi[0] > 0)) {
            *fallback = it == 0;
            *conv = it > 0;
            break;
        }
        fm__tangent_basis(T, e1, e2);
        /* B = S + R, S = (H^-1)_TT^-1 the Gauss-Newton matrix of E after the
         * best Omega; R learns what it lacks (the residuals' own curvature,
         * sum w e d2e, which makes plain Gauss-Newton converge only
         * linearly: a factor 0.2-0.25 a step on the bench fields) from the
         * change of the gradient over the last step, by the symmetric rank-one
         * (secant) update y = B s, y and s carried into this tangent plane */
        const double S[3] = {hi[3] / dh, -hi[1] / dh, hi[0] / dh};
        if (have_prev) {
            double y[2], sv[2];
            for (int a = 0; a < 2; ++a) {
                const double *e = a ? e2 : e1;
                sv[a] = sp[0] * e[0] + sp[1] * e[1] + sp[2] * e[2];
                y[a] = g[a] - (gp[0] * e[0] + gp[1] * e[1] + gp[2] * e[2]);
            }
            const double r0 = y[0] - (S[0] + R[0]) * sv[0] - (S[1] + R[1]) * sv[1];
            const double r1 = y[1] - (S[1] + R[1]) * sv[0] - (S[2] + R[2]) * sv[1];
            const double den = r0 * sv[0] + r1 * sv[1];
            if (fabs(den) > 1e-8 * hypot(r0, r1) * hypot(sv[0], sv[1])) {
                R[0] += r0 * r0 / den;
                R[1] += r0 * r1 / den;
                R[2] += r1 * r1 / den;
            }
        }
        double B[3] = {S[0] + R[0], S[1] + R[1], S[2] + R[2]};
        double db = B[0] * B[2] - B[1] * B[1];
        if (!(B[0] > 0) || !(db > 0)) { /* not positive definite: plain Gauss-Newton */
            R[0] = R[1] = R[2] = 0;
            memcpy(B, S, sizeof B);
            db = B[0] * B[2] - B[1] * B[1];
        }
        step[0] = -(B[2] * g[0] - B[1] * g[1]) / db;
        step[1] = -(-B[1] * g[0] + B[0] * g[1]) / db;
        double len = hypot(step[0], step[1]);
        if (!isfinite(len)) {
            *fallback = it == 0;
            break;
        }
        if (len > 0.2) {
            step[0] *= 0.2 / len;
            step[1] *= 0.2 / len;
            len = 0.2;
        }
        if (len < 1e-10) {
            *conv = 1;
            break;
        }
        int accepted = 0;
        for (int bt = 0; bt < 8 && !accepted; ++bt) {
            double P[3], w1[3], E1;
            for (int k = 0; k < 3; ++k)
                P[k] = T[k] + step[0] * e1[k] + step[1] * e2[k];
            fm__unit3(P);
            s = fm__given_t_ex(p, P, 1, solve_omega, 0.0, 0.0, row_step, wts, &E1, w1, &n, NULL);
            ++*evals;
            if (s == FM_ERR_DEGENERATE) {
                s = FM_OK;
                E1 = HUGE_VAL;
            }
            if (s != FM_OK)
                return s;
            if (E1 <= Ec) {
                for (int k = 0; k < 3; ++k) {
                    gp[k] = g[0] * e1[k] + g[1] * e2[k];
                    sp[k] = step[0] * e1[k] + step[1] * e2[k];
                }
                have_prev = 1;
                memcpy(T, P, sizeof P);
                memcpy(w, w1, sizeof w1);
                Ec = E1;
                accepted = 1;
            } else {
                step[0] *= 0.5;
                step[1] *= 0.5;
                len *= 0.5;
            }
        }
        if (!accepted || len < tol) {
            *conv = 1;
            break;
        }
    }
    *E = Ec;
    return FM_OK;
}

/* ---- the pixels near the focus of expansion --------------------------------
 * The ML_2 residual of a pixel is its flow across the direction of A T; where
 * the translational flow |A T| / Z is not large against the noise sigma, that
 * direction turns with the noise, and the pixel's terms of the gradient and
 * of the Gauss-Newton matrix are products of noise components divided by
 * |A T|^2 (the estimated inverse depth is 1/Z + n_along / |A T|): their
 * second-order share of the variance of T does not fall with the number of
 * pixels against the first-order one (a depth per pixel is a nuisance
 * parameter per pixel), so the first-order sandwich is overconfident and the
 * estimate itself noisier. Measured with an independent float64 ML_2 (64 px,
 * FOV 30 deg, T on the axis, Laplace noise 5% of the mean flow, 300 trials):
 * actual variance 1.23 x the sandwich's and rms error 0.144 deg with every
 * pixel; leaving out the pixels whose translational flow at the median
 * inverse depth is below k sigma, k = 2 / 4 / 8 / 12: 0.99 / 0.98 / 1.01 /
 * 1.04 x, rms 0.127 / 0.123 / 0.126 / 0.136 deg (0.8 / 2.7 / 11 / 25% of the
 * pixels left out); FOV 60 at 5%: 1.15 -> 1.08 (on the axis), 1.18 -> 0.99
 * (30 deg off), rms down by 5-10%; at 1% noise nothing changes (0.1% of the
 * pixels). So bh-ml2 leaves out |A T|^2 < (4 sigma / median(1/Z))^2, a disc
 * about the focus of expansion of its starting T (fixed during a
 * minimisation, so that the objective stays smooth in T), then once more
 * about the refined T. robust.c holds the disc (fm__focus_bound_ml2,
 * fm__focus_mark), auto.c applies it to its weights, subspace_optimized.c
 * to its search over phi. */
fm_status fm__bh_ml2(fm_plan *p, const fm_moments *m, fm_motion *out)
{
    /* [BH] 3.3: the ML_ab solution as the starting value of the ML_2
     * minimisation */
    fm_status s = fm__bh_general(p, m, out);
    if (s != FM_OK)
        return s;
    double T[3] = {out->T[0], out->T[1], out->T[2]}, E, amin2 = 0;
    /* the pixels near the focus of expansion left out (above): p->wts holds
     * their 0/1 weights, fw = NULL when none is */
    if (!(out->flags & FM_FLAG_WEAK_TRANSLATION) &&
        (s = fm__focus_bound_ml2(p, m, T, out->omega, &amin2)) != FM_OK)
        return s;
    const size_t npix = (size_t)p->width * p->height;
    /* a disc over more than a quarter of the image: the translational flow
     * is weak against the noise nearly everywhere, which is the translation
     * test's to say (a pure rotation: 1/Z is noise), not the disc's */
    const size_t left = amin2 > 0 ? fm__focus_mark(p, T, amin2, p->sample, FM_FOCUS_WEIGHTS) : 0;
    if (left > npix / 4)
        amin2 = 0;
    cl_mem fw = NULL;
    if (amin2 > 0 && left > 0) {
        if ((s = fm__write_weights(p, p->wts, p->sample)) != FM_OK)
            return s;
        fw = p->wts;
    }
    /* the refinement: every n-th row, then the full field from there (a
     * step or two: the objectives share their minimum up to the sampling of
     * the noise) */
    int evals = 0, conv = 0;
    out->flags &= ~FM_FLAG_CONVERGED;
    if ((s = fm__ml2_refine(p, fw, 1, 0.0, 0.0, 1, T, &E, &evals, &conv)) != FM_OK)
        return s;
    if (amin2 > 0) {
        /* the disc about the refined T; the full field again if it moved */
        float *now = p->sample + npix;
        const size_t inside = fm__focus_mark(p, T, amin2, now, FM_FOCUS_WEIGHTS);
        const int use = inside > 0 && inside <= npix / 4; /* as above */
        int changed = use != (fw != NULL);
        for (size_t i = 0; use && fw && !changed && i < npix; ++i)
            changed = now[i] != p->sample[i];
        if (changed) {
            fw = NULL;
            if (use) {
                if ((s = fm__write_weights(p, p->wts, now)) != FM_OK)
                    return s;
                fw = p->wts;
            }
            if ((s = fm__ml2_refine(p, fw, 1, 0.0, 0.0, 0, T, &E, &evals, &conv)) != FM_OK)
                return s;
        }
    }
    out->iterations += evals;
    memcpy(out->T, T, sizeof T);
    if (conv)
        out->flags |= FM_FLAG_CONVERGED;
    /* Omega by eq. 14 on the same pixels, the depth-sign orientation, the
     * translation evidence and the covariance of that objective */
    double w[3] = {0, 0, 0}, n = 0;
    if ((s = fm__given_t_ex(p, out->T, 1, 1, 0.0, 0.0, 1, fw, &E, w, &n, NULL)) != FM_OK)
        return s;
    memcpy(out->omega, w, sizeof w);
    out->flags |= FM_FLAG_HAS_OMEGA;
    out->residual = E / fmax(n, 1.0);
    fm__orient(m, out->T, out);
    if ((s = fm__check_translation(p, fw, out)) != FM_OK)
        return s;
    return fm__report_covariance(p, FM_OBJ_ML2, fw, out);
}

/* The ML_2 refinement (bh-ml2 unweighted; auto, the pixel check and the
 * robust bh-ml2 with weights): the squared flow residual after the best
 * depth ([BH] eq. 17), weighted by wts (or NULL) and, with c2 > 0,
 * noise-corrected (kernels/given_t.cl); Omega by eq. 14 (solve_omega) or 0
 * (translation model). From T on every n-th row, then on the full field,
 * each phase by ml2_phase. */
typedef struct {
    fm_plan *p;
    cl_mem wts;
    int step, solve_omega;
    double c2, s2;
} ml2w_ctx;

static fm_status ml2w_fn(void *ctx, const double T[3], double *E)
{
    double w[3], n;
    ml2w_ctx *c = (ml2w_ctx *)ctx;
    fm_status s = fm__given_t_ex(c->p, T, 1, c->solve_omega, c->c2, c->s2, c->step, c->wts, E, w,
                                 &n, NULL);
    if (s == FM_ERR_DEGENERATE) {
        *E = HUGE_VAL;
        return FM_OK;
    }
    return s;
}

/* One phase, on every c->step-th row: the plain objective by Gauss-Newton;
 * the noise-corrected one (c2 > 0, whose residuals the Jacobian pass does
 * not model), and where Gauss-Newton cannot start, by Newton (sphere.c) */
static fm_status ml2_phase(ml2w_ctx *c, double T[3], double *E, int *evals, int *conv)
{
    const int it = c->p->options.max_iterations;
    int fallback = c->c2 != 0;
    fm_status s;
    if (!fallback && (s = ml2_gauss_newton(c->p, c->wts, c->solve_omega, c->step, it, T, E,
                                           evals, conv, &fallback)) != FM_OK)
        return s;
    return fallback ? fm__sphere_newton(ml2w_fn, c, T, it, E, evals, conv) : FM_OK;
}

fm_status fm__ml2_from(fm_plan *p, double T[3], double omega[3], int *evals)
{
    double E, n;
    int conv = 0;
    const int step = fm__given_t_coarse_step(p);
    fm_status s = fm__ml2_refine_step(p, NULL, 1, 0.0, 0.0, 2, step, T, &E, evals, &conv);
    if (s == FM_OK)
        s = fm__given_t_ex(p, T, 1, 1, 0.0, 0.0, step, NULL, &E, omega, &n, NULL);
    return s == FM_ERR_DEGENERATE ? FM_OK : s;
}

fm_status fm__ml2_refine(fm_plan *p, cl_mem wts, int solve_omega, double c2, double s2,
                         int phases, double T[3], double *E, int *evals, int *conv)
{
    return fm__ml2_refine_step(p, wts, solve_omega, c2, s2, phases, fm__given_t_coarse_step(p),
                               T, E, evals, conv);
}

fm_status fm__ml2_refine_step(fm_plan *p, cl_mem wts, int solve_omega, double c2, double s2,
                              int phases, int coarse_step, double T[3], double *E, int *evals,
                              int *conv)
{
    ml2w_ctx c = {p, wts, phases ? coarse_step : 1, solve_omega, c2, s2};
    fm_status s;
    *conv = 0;
    if (c.step > 1 && (s = ml2_phase(&c, T, E, evals, conv)) != FM_OK)
        return s;
    if (phases == 2 && c.step > 1)
        return FM_OK; /* coarse only: E is that of every n-th row */
    c.step = 1;
    return ml2_phase(&c, T, E, evals, conv);
}
