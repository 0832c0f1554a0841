/* auto.c - FM_METHOD_AUTO: one answer with the model chosen from the data.
 *
 *  1. Least median of squares over tiles, then Tukey IRLS (robust.c), for
 *     each model with motion: general ([BH] section 5), translation ([BH]
 *     3.3, Omega = 0) and rotation ([BH] section 4). The general fit gives
 *     the robust residual scale sigma (1.4826 MAD of the flow residual
 *     across A T, per flow component).
 *  2. Model choice among none / rotation / translation / general by a
 *     penalised robust cost in the manner of Torr's GRIC:
 *       PRC = [sum_i rho(e_i^2 / sigma^2) + lambda_d d n] / kappa + lambda_k k,
 *       rho(x) = min(x, 2 (r - d)), r = 2 (flow dimensions),
 *     with e the model's residual (across A T after the best depth for the
 *     models with a depth per pixel, d = 1; the 2-D flow residual u - B Omega
 *     for none and rotation, d = 0), k = 0 / 3 / 2 / 5 motion parameters,
 *     lambda_k = log(r n / kappa), and lambda_d = 2: a depth must explain
 *     twice the noise variance on average (Torr's log r = 0.69 is below the
 *     sigma^2 that a free depth removes from pure noise, so GRIC's own value
 *     would put a depth into every model of flow); n / kappa is the
 *     effective number of independent pixels (kappa >= 1 for correlated
 *     residuals). Ties go to the simpler model. A flow below 1e-6 px rms is
 *     "none" without any fit.
 *  3. Refinement of the chosen model by the ML_2 objective ([BH] eq. 17: the
 *     flow residual after the best depth, Omega by [EB] eq. 14; Omega = 0
 *     for translation) on the Tukey weights; rotation by the weighted eq. 70.
 *  4. Alternatives (fm_motion.alternatives, best first):
 *     - the second minimum of the general ML_2 objective more than 20 degrees
 *       from T (a lattice over the sphere on the ML_ab norm of the weighted
 *       moments, Newton, then ML_2 refinement), e.g. a planar scene's twin:
 *       delta = (E_2 - E_best) / (kappa sigma^2), a likelihood-ratio
 *       statistic; below chi2_2(0.99) = 9.21 it sets FM_FLAG_AMBIGUOUS. If
 *       the twin fits better (also after the parameter penalty when the best
 *       is a translation), it becomes the answer and the other the
 *       alternative: auto prefers neither silently.
 *     - the other models that answer differently (no T where the best has
 *       one, or T more than 20 degrees away): delta = sum_i (c_alt,i -
 *       c_best,i) / kappa with the per-pixel cost c = rho(e^2 / sigma^2) + d
 *       (one noise variance per depth parameter, what a free depth removes
 *       on average, so that two models which both fit the flow to its noise
 *       are level). The models are not nested, so the noise of this sum
 *       grows with sqrt(n): Vuong's test z = sum (c_alt - c_best) /
 *       sqrt(kappa sum (c - mean)^2) decides, z below 2.326 (one-sided 1%)
 *       sets FM_FLAG_AMBIGUOUS (the lateral translation / rotation confusion
 *       of a narrow field of view); alternatives with z below 7 are listed.
 *  5. The final result: T oriented for positive depth, then a last ML_2
 *     IRLS on the final inlier set - the pixels of positive depth only, with
 *     Tukey's constant (3 or 4.685) of the smaller estimated asymptotic
 *     variance (adaptive_c) - the model, weights.
 *  6. The covariance (covariance.c): the sandwich of the chosen model's
 *     objective with the final weights and kappa, which also gives sigma_px;
 *     each alternative's with its own weights.
 *  7. The refinement by the predicted mean squared error of T: the ML_ab
 *     fit ([BH] section 5, eq. 72-74; Omega = 0 for translation) on the
 *     same final weights, with its first-order noise bias b (mlab_choice),
 *     replaces the ML_2 result when its predicted MSE, tr C_ab + |b|^2 (less
 *     b's own noise), is below tr C_ml2 and b is not significant (chi2_2,
 *     0.1%); its T block is then C_ab + b b^T. (ML_ab wins on the optical
 *     axis at high noise, where its bias vanishes and ML_2, with a depth
 *     per pixel as nuisance, has the larger variance.)
 * The model choice and the alternatives' tests use kappa = 1 (independent
 * pixels); kappa is measured at the end, for the covariance.
 *
 * Every pass runs on the field bound to the plan; the weights live in the
 * plan's robust buffer p->wts, which auto passes to the given-T and
 * evidence passes explicitly. */
#include <float.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "passes.h"

#define FM_PI 3.14159265358979323846
#define AUTO_ZERO_PX 1e-6    /* rms flow (pixels) below which the field is "none" */
#define AUTO_LAMBDA_D 2.0    /* depth penalty in units of sigma^2 per pixel */
#define AUTO_TWIN_LIST 100.0 /* twins refined up to 50 sqrt(2 n) + this delta */
#define AUTO_Z_FLAG 2.326    /* Vuong: one-sided 1% */
#define AUTO_Z_LIST 7.0      /* other models listed below this z */
#define AUTO_CONE_DEG 20.0   /* "another direction": more than this from T */
#define AUTO_FIRST_ORDER_DEG 10.0 /* mlab_choice, final_set_choice: the first order's range */

static const int model_k[4] = {0, 3, 2, 5}; /* motion parameters */
static const int model_d[4] = {0, 0, 1, 1}; /* depth per pixel */

static int has_t(fm_model m) { return m == FM_MODEL_TRANSLATION || m == FM_MODEL_GENERAL; }

/* the objective whose minimiser a model's fit is (covariance.c) */
static fm_objective model_objective(fm_model m)
{
    return m == FM_MODEL_GENERAL ? FM_OBJ_ML2
           : m == FM_MODEL_TRANSLATION ? FM_OBJ_ML2_TRANSLATION : FM_OBJ_ROTATION;
}

static double angle_deg(const double a[3], const double b[3])
{
    const double c0 = a[1] * b[2] - a[2] * b[1], c1 = a[2] * b[0] - a[0] * b[2],
                 c2 = a[0] * b[1] - a[1] * b[0];
    /* up to sign: T and -T are one direction before the depth sign */
    return atan2(sqrt(c0 * c0 + c1 * c1 + c2 * c2), fabs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2])) *
           180 / FM_PI;
}

/* tangent basis of T (flowmotion.h, fm_motion.tangent): a = the axis of T's
 * smallest |component|, e1 = unit(T x a), e2 = T x e1 */
static void tangent_basis(const double T[3], double e[6])
{
    int ax = 0;
    for (int i = 1; i < 3; ++i)
        if (fabs(T[i]) < fabs(T[ax]))
            ax = i;
    double a[3] = {0, 0, 0};
    a[ax] = 1;
    double e1[3] = {T[1] * a[2] - T[2] * a[1], T[2] * a[0] - T[0] * a[2],
                    T[0] * a[1] - T[1] * a[0]};
    const double n = sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]);
    for (int i = 0; i < 3; ++i)
        e1[i] /= n;
    e[0] = e1[0]; e[1] = e1[1]; e[2] = e1[2];
    e[3] = T[1] * e1[2] - T[2] * e1[1];
    e[4] = T[2] * e1[0] - T[0] * e1[2];
    e[5] = T[0] * e1[1] - T[1] * e1[0];
}

/* the residual of `model` at (T, Omega) into p->res_host */
static fm_status model_residuals(fm_plan *p, fm_model model, const double T[3],
                                 const double w[3])
{
    const double zero[3] = {0, 0, 0};
    return fm__residuals(p, T, model == FM_MODEL_TRANSLATION || model == FM_MODEL_NONE ? zero : w,
                         fm__residual_mode(model));
}

/* sum over pixels with a residual of rho(e^2 / sigma^2) = min(., 2 (2 - d)) */
static double capped_sum(const fm_plan *p, fm_model model, double sigma, size_t *n)
{
    const size_t npix = (size_t)p->width * p->height;
    const double cap = 2.0 * (2 - model_d[model]), is2 = 1.0 / (sigma * sigma);
    double sum = 0;
    size_t cnt = 0;
    for (size_t i = 0; i < npix; ++i) {
        const float r = p->res_host[i];
        if (r == r) {
            sum += fmin((double)r * r * is2, cap);
            ++cnt;
        }
    }
    if (n)
        *n = cnt;
    return sum;
}

/* the experiment switches of the final inlier set (see README, "auto") */
typedef struct {
    int final_sel;    /* 0: Tukey weights; 1: hard w >= 0.5 (|r| < 0.541 c sigma) */
    double c_final;   /* Tukey constant of the final set */
    int c_adaptive;   /* c_final chosen from the residuals (adaptive_c) */
    int depth_pos;    /* final set: positive depth only */
    int noise_corr;   /* noise-corrected weighted ML_2 */
    int mse_choice;   /* ML_2 or ML_ab by the predicted MSE (mlab_choice) */
    int mse_raw;      /* mlab_choice: |b|^2 without the noise correction */
    int set_choice;   /* Tukey's or a hard final set by the predicted MSE */
    int focus;        /* leave out the disc about the focus of expansion */
    double focus_amin2; /* its bound on |A T|^2 (fm__focus_bound), 0: none */
} auto_cfg;

/* The defaults: the final inlier set keeps the pixels of positive depth
 * only (a negative depth is impossible: such pixels move against the
 * motion, e.g. Yosemite's clouds) and Tukey's constant is chosen from the
 * residuals (adaptive_c). The variants measured in bench/results/README.md
 * are reachable only in a build configured with -DFM_AUTO_EXPERIMENTS=ON (a
 * developer's build; the library as shipped reads no environment variable
 * that changes a result), through FM_AUTO_EXPERIMENT: "fixed" (c = 4.685,
 * every pixel), "c3", "c4685", "hard", "nc", "ml2only" (no ML_ab candidate),
 * "mseraw" (|b|^2 uncorrected), "tukeyonly" (no final_set_choice), "hardc"
 * (a hard final set at c sigma), "nofocus" (every pixel near the focus of
 * expansion kept). */
static void auto_config(auto_cfg *c)
{
    c->final_sel = 0;
    c->c_final = 4.6851;
    c->c_adaptive = 1;
    c->depth_pos = 1;
    c->noise_corr = 0;
    c->mse_choice = 1;
    c->mse_raw = 0;
    c->set_choice = 1;
    c->focus = 1;
    c->focus_amin2 = 0;
#ifdef FM_AUTO_EXPERIMENTS
    const char *e = getenv("FM_AUTO_EXPERIMENT");
    if (!e)
        return;
    if (strstr(e, "fixed")) {
        c->c_adaptive = 0;
        c->depth_pos = 0;
    }
    if (strstr(e, "hardc"))
        c->final_sel = 2;
    else if (strstr(e, "hard"))
        c->final_sel = 1;
    if (strstr(e, "c3")) {
        c->c_final = 3.0;
        c->c_adaptive = 0;
    }
    if (strstr(e, "c4685"))
        c->c_adaptive = 0;
    if (strstr(e, "dpos"))
        c->depth_pos = 1;
    if (strstr(e, "nc"))
        c->noise_corr = 1;
    if (strstr(e, "ml2only"))
        c->mse_choice = 0;
    if (strstr(e, "mseraw"))
        c->mse_raw = 1;
    if (strstr(e, "tukeyonly"))
        c->set_choice = 0;
    if (strstr(e, "nofocus"))
        c->focus = 0;
#endif
}

/* Tukey's constant of the final fit: of c = 3 and c = 4.685 the one with the
 * smaller estimated asymptotic variance of an M-estimator, E[psi^2] /
 * E[psi']^2 in units of the scale (Huber 1981, 3.2; the sandwich's factor),
 * over the residuals r / scale now in p->res_host. On Gaussian residuals
 * 4.685 wins (efficiency 0.95 against 0.77); on heavy-tailed ones, such as
 * those of real (Horn-Schunck) flow, whose errors are not a few gross
 * outliers but a wide shoulder, 3 wins. */
static double adaptive_c(const fm_plan *p, double scale)
{
    static const double cs[2] = {3.0, 4.6851};
    const size_t npix = (size_t)p->width * p->height;
    double best_c = cs[1], best_v = HUGE_VAL;
    for (int k = 0; k < 2; ++k) {
        double s2 = 0, s1 = 0;
        size_t n = 0;
        for (size_t i = 0; i < npix; ++i) {
            const float r = p->res_host[i];
            if (!(r == r))
                continue;
            ++n;
            const double x = r / scale, u = x / cs[k], u2 = u * u;
            if (u2 >= 1)
                continue;
            const double psi = x * (1 - u2) * (1 - u2); /* [x (1 - u^2)^2]' = */
            s2 += psi * psi;
            s1 += (1 - u2) * (1 - 5 * u2);
        }
        if (n == 0 || !(s1 > 0))
            continue;
        const double v = (s2 / n) / ((s1 / n) * (s1 / n));
        if (v < best_v) {
            best_v = v;
            best_c = cs[k];
        }
    }
    return best_c;
}

/* The sandwich of covariance.c, H^-1 S H^-1 with H = sum w J J^T and S =
 * sum w^2 e^2 J J^T, is that of weighted least squares with the weights held
 * fixed. An M-estimator's weights follow its residuals, and its asymptotic
 * covariance has H = sum psi'(e) J J^T (Huber 1981, 6.2): for Tukey's
 * biweight, w = (1 - u^2)^2 and psi' = (1 - u^2)(1 - 5 u^2) = 5 w - 4 sqrt(w)
 * with u = e / (c scale), so psi' follows from the weights alone (a hard
 * 0/1 inlier set gives psi' = w). Taking psi' / w as constant over the
 * image, the covariance grows by (sum w / sum psi')^2 (measured: the 95%
 * cone of auto held the truth in 65-87% of the calibration trials without
 * it). Reads the final weights p->wts into p->sample. */
static fm_status m_estimator_factor(fm_plan *p, double *f, int *bounded)
{
    const size_t npix = (size_t)p->width * p->height;
    fm_status s = fm__read_weights(p, p->sample);
    if (s != FM_OK)
        return s;
    double sw = 0, sd = 0;
    for (size_t i = 0; i < npix; ++i) {
        const double wi = p->sample[i];
        if (wi > 0 && wi <= 1) {
            sw += wi;
            sd += 5 * wi - 4 * sqrt(wi);
        }
    }
    /* psi' < 0 beyond u^2 = 1/5: a fit whose weights are mostly there has
     * no usable first-order covariance; keep the factor bounded */
    *bounded = !(sd > 0.05 * sw);
    *f = *bounded ? 400.0 : (sw / sd) * (sw / sd);
    return FM_OK;
}

static fm_status m_estimator_correction(fm_plan *p, fm_motion *out)
{
    double f;
    int bounded;
    fm_status s = m_estimator_factor(p, &f, &bounded);
    if (s != FM_OK)
        return s;
    if (f > 1) {
        const int has_t = (out->flags & FM_FLAG_WEAK_TRANSLATION) == 0 &&
                          out->T_sigma_deg < 180;
        for (int i = 0; i < 25; ++i) {
            const int r = i / 5, c = i % 5;
            if (!has_t && (r < 2 || c < 2))
                continue; /* an undetermined T block stays as reported */
            out->cov[i] *= f;
        }
        if (has_t)
            out->T_sigma_deg = fmin(out->T_sigma_deg * sqrt(f), 180.0);
    }
    return FM_OK;
}

/* the residual mode of depth_model_weights */
static int depth_model_mode(const auto_cfg *cfg, int final)
{
    return final && cfg->depth_pos ? FM_RES_DEPTH_POSITIVE : 0;
}

/* weights of a depth model at (T, Omega) with scale sigma into p->wts:
 * Tukey's, or the hard inlier set; positive depth only if asked. have_res:
 * p->res and p->res_host already hold the residuals of (T, Omega) in the
 * mode depth_model_mode gives (refine_depth_model's, just made). */
static fm_status depth_model_weights_ex(fm_plan *p, fm_model model, const double T[3],
                                        const double w[3], double sigma, const auto_cfg *cfg,
                                        int final, int have_res)
{
    const double zero[3] = {0, 0, 0};
    const double *om = model == FM_MODEL_TRANSLATION ? zero : w;
    fm_status s = have_res ? FM_OK : fm__residuals(p, T, om, depth_model_mode(cfg, final));
    if (s != FM_OK)
        return s;
    /* the disc about the focus of expansion of T left out, as bh-ml2 does
     * (general.c): its residuals NaN, so weight 0 (FOV 60, Gaussian noise
     * 5%, T on the axis / 30 deg off, 500 trials: 92.8 / 92.4 -> 95.2 /
     * 95.2% in the 95% cone, bench/results/README.md); none past a quarter
     * of the image (the translational flow is then weak against the noise
     * everywhere) */
    const size_t npix = (size_t)p->width * p->height;
    if (cfg->focus_amin2 > 0) {
        const size_t left = fm__focus_mark(p, T, cfg->focus_amin2, NULL, FM_FOCUS_NAN);
        if (left > 0 && left <= npix / 4) {
            fm__focus_mark(p, T, cfg->focus_amin2, p->res_host, FM_FOCUS_NAN);
            if ((s = fm__write_weights(p, p->res, p->res_host)) != FM_OK)
                return s;
        }
    }
    const double c = final ? cfg->c_final : fm__loss_constant(FM_ROBUST_TUKEY);
    if (final && cfg->final_sel == 1)
        /* Tukey weight >= 0.5 <=> |r| < sqrt(1 - sqrt(1/2)) c sigma */
        return fm__weights(p, FM_LOSS_HARD, 0.5411961001461970 * c * sigma);
    if (final && cfg->final_sel == 2)
        return fm__weights(p, FM_LOSS_HARD, c * sigma);
    return fm__weights(p, FM_ROBUST_TUKEY, c * sigma);
}

static fm_status depth_model_weights(fm_plan *p, fm_model model, const double T[3],
                                     const double w[3], double sigma, const auto_cfg *cfg,
                                     int final)
{
    return depth_model_weights_ex(p, model, T, w, sigma, cfg, final, 0);
}

/* 1.4826 MAD of a depth model's residual across A T at (T, Omega) */
static fm_status model_scale(fm_plan *p, fm_model model, const double T[3], const double w[3],
                             double *scale)
{
    const double zero[3] = {0, 0, 0};
    fm_status s = fm__residuals(p, T, model == FM_MODEL_TRANSLATION ? zero : w, 0);
    *scale = s == FM_OK ? fm__robust_scale(p, 0, NULL) : 0;
    return s;
}

typedef struct {
    int ok;
    fm_rfit fit;       /* robust fit; T, omega refined by ML_2 for the depth models */
    double prc, rho_sum;
    size_t n;
    double E, wsum;    /* depth models: the ML_2 objective and weight sum of the refinement */
    int conv;
} model_eval;

/* the "none" result: no motion (flags 0, T = Omega = 0) */
static void none_result(fm_plan *p, const fm_moments *m, fm_motion *out)
{
    out->model = FM_MODEL_NONE;
    out->flags = 0;
    memset(out->T, 0, sizeof out->T);
    memset(out->omega, 0, sizeof out->omega);
    out->residual = (m->G[0] + m->G[1]) / (double)(m->n_valid > 0 ? m->n_valid : 1);
    (void)p;
}

typedef struct {
    fm_alternative a;
    int flagged;
    double key; /* sort key: delta */
} alt_entry;

static void add_alt(alt_entry *alts, int *n, const alt_entry *e)
{
    if (*n < FM_MAX_ALTERNATIVES) {
        alts[(*n)++] = *e;
    } else {
        /* keep the FM_MAX_ALTERNATIVES best */
        int worst = 0;
        for (int i = 1; i < *n; ++i)
            if (alts[i].key > alts[worst].key)
                worst = i;
        if (e->key < alts[worst].key)
            alts[worst] = *e;
    }
}

static int by_key(const void *a, const void *b)
{
    const double ka = ((const alt_entry *)a)->key, kb = ((const alt_entry *)b)->key;
    return ka < kb ? -1 : ka > kb;
}

/* orient T for positive depth by the sums of moments m (weighted) */
static void orient(const fm_moments *m, double T[3], const double w[3])
{
    if (fm__depth_sign_sum(m, T, w) < 0)
        for (int i = 0; i < 3; ++i)
            T[i] = -T[i];
}

/* Vuong's comparison of an alternative fit with the best one, whose
 * per-pixel costs are in p->sample (NaN where none). */
/* Vuong's statistic from the sums of the per-pixel differences d (sum d,
 * sum d^2, n): z = sum d / sqrt(kappa n var(d)), delta = sum d / kappa
 * (the correlated pixels count kappa times less) */
static void vuong_z(double sd, double sdd, size_t n, double kappa, double *delta, double *z)
{
    *delta = sd / kappa;
    if (n < 2) {
        *z = HUGE_VAL;
        return;
    }
    const double mean = sd / n, var = fmax(sdd / n - mean * mean, 0.0);
    *z = var > 0 ? sd / sqrt(kappa * n * var) : (sd > 0 ? HUGE_VAL : 0.0);
}

static fm_status vuong(fm_plan *p, fm_model model, const double T[3], const double w[3],
                       double sigma, double kappa, double *delta, double *z)
{
    fm_status s = model_residuals(p, model, T, w);
    if (s != FM_OK)
        return s;
    const size_t npix = (size_t)p->width * p->height;
    const double cap = 2.0 * (2 - model_d[model]), is2 = 1.0 / (sigma * sigma);
    double sd = 0, sdd = 0;
    size_t n = 0;
    for (size_t i = 0; i < npix; ++i) {
        const float r = p->res_host[i], cb = p->sample[i];
        if (r == r && cb == cb) {
            const double d = fmin((double)r * r * is2, cap) + model_d[model] - cb;
            sd += d;
            sdd += d * d;
            ++n;
        }
    }
    vuong_z(sd, sdd, n, kappa, delta, z);
    return FM_OK;
}

/* The twin (T2, w2, general) against the best (T1, w1): both fits'
 * residuals are the flow noise projected across different directions A T
 * at every pixel, so the difference of their objectives has a spread of
 * O(sigma^2 sqrt(n)) even when both are exact solutions (a plane's two), and
 * the weights of either fit favour that fit. So: the same weights for both,
 * the smaller of their two Tukey weights, and Vuong's statistic z = sum d /
 * sqrt(kappa sum (d - mean)^2), d = w (e_2^2 - e_1^2) / sigma^2; delta =
 * sum d / kappa. On return p->wts holds the best fit's weights. Uses
 * p->sample (both halves). */
static fm_status twin_compare(fm_plan *p, fm_model best, const double T1[3],
                              const double w1[3], const double T2[3], const double w2[3],
                              double sigma, double kappa, const auto_cfg *cfg, double *delta,
                              double *z)
{
    const size_t npix = (size_t)p->width * p->height;
    float *a = p->sample, *b = p->sample + npix;
    fm_status s = depth_model_weights(p, FM_MODEL_GENERAL, T2, w2, sigma, cfg, 0);
    if (s == FM_OK)
        s = fm__read_weights(p, a);
    if (s == FM_OK && (s = depth_model_weights(p, best, T1, w1, sigma, cfg, 0)) == FM_OK)
        s = fm__read_weights(p, b);
    if (s != FM_OK || (s = model_residuals(p, best, T1, w1)) != FM_OK)
        return s;
    const double is2 = 1.0 / (sigma * sigma);
    for (size_t i = 0; i < npix; ++i) {
        const float r = p->res_host[i];
        b[i] = fminf(a[i], b[i]);
        a[i] = (float)((double)b[i] * r * r * is2);
    }
    if ((s = fm__residuals(p, T2, w2, 0)) != FM_OK)
        return s;
    double sd = 0, sdd = 0;
    size_t n = 0;
    for (size_t i = 0; i < npix; ++i) {
        const float r = p->res_host[i];
        if (r == r && a[i] == a[i] && b[i] > 0) {
            const double d = (double)b[i] * r * r * is2 - a[i];
            sd += d;
            sdd += d * d;
            ++n;
        }
    }
    vuong_z(sd, sdd, n, kappa, delta, z);
    return FM_OK;
}

static fm_status refine_depth_model(fm_plan *p, fm_model model, double T[3], double w[3],
                                    double sigma, const auto_cfg *cfg, int final, int quick,
                                    double c2, double s2, double *E, double *wsum, int *evals,
                                    int *conv);

typedef struct {
    int found;
    double T[3], w[3], E, wsum, delta, z;
} twin_t;

/* The second minimum of the general ML_2 objective more than 20 degrees from
 * T: refined (ML_2 on the candidate's own Tukey weights) from each seed - the
 * best ML_ab lattice direction outside the cone for the best fit's weighted
 * moments mw (fm__general_second), and the other depth model's fit if it is
 * outside the cone (the IRLS of the general model may have found the other
 * solution of a plane itself) - and compared with the best by twin_compare;
 * the candidate of smallest delta wins. */
static fm_status find_twin(fm_plan *p, fm_model best, const double T[3], const double w[3],
                           double E, const fm_moments *mw, const model_eval *ev, double sigma,
                           double kappa, const auto_cfg *cfg, double c2, double s2, double neff,
                           twin_t *tw, int *evals)
{
    memset(tw, 0, sizeof *tw);
    double seeds[3][3];
    int ns = 0;
    double E2ab;
    if (fm__general_second(mw, T, p->options.max_iterations, seeds[ns], &E2ab))
        ++ns;
    const fm_model other = best == FM_MODEL_GENERAL ? FM_MODEL_TRANSLATION : FM_MODEL_GENERAL;
    if (ev[other].ok && angle_deg(ev[other].fit.T, T) > AUTO_CONE_DEG) {
        int dup = 0;
        for (int i = 0; i < ns; ++i)
            dup |= angle_deg(seeds[i], ev[other].fit.T) < 5;
        if (!dup)
            memcpy(seeds[ns++], ev[other].fit.T, sizeof seeds[0]);
    }
    const double noise = kappa * sigma * sigma;
    fm_status s = FM_OK;
    for (int i = 0; i < ns; ++i) {
        double T2[3], w2[3], E2, ws2;
        memcpy(T2, seeds[i], sizeof T2);
        /* with the best fit's weights (p->wts): is it worth refining? The
         * difference of two fits with other residual directions is noisy,
         * O(sqrt(n)) (twin_compare) */
        if ((s = fm__given_t_ex(p, T2, 1, 1, c2, s2, 1, p->wts, &E2, w2, &ws2, NULL)) ==
            FM_ERR_DEGENERATE)
            continue;
        if (s != FM_OK)
            return s;
        if (!((E2 - E) / noise < 50 * sqrt(2 * neff) + AUTO_TWIN_LIST))
            continue;
        int cv = 0;
        if ((s = refine_depth_model(p, FM_MODEL_GENERAL, T2, w2, sigma, cfg, 0, 1, c2, s2, &E2,
                                    &ws2, evals, &cv)) != FM_OK)
            return s;
        double delta = HUGE_VAL, z = HUGE_VAL;
        if (angle_deg(T2, T) > AUTO_CONE_DEG &&
            (s = twin_compare(p, best, T, w, T2, w2, sigma, kappa, cfg, &delta, &z)) != FM_OK)
            return s;
        if (angle_deg(T2, T) > AUTO_CONE_DEG && (!tw->found || delta < tw->delta)) {
            tw->found = 1;
            memcpy(tw->T, T2, sizeof T2);
            memcpy(tw->w, w2, sizeof w2);
            tw->E = E2;
            tw->wsum = ws2;
            tw->delta = delta;
            tw->z = z;
        }
    }
    if (tw->found && tw->z < AUTO_Z_LIST) {
        /* a twin to report: refined on the full field */
        int cv = 0;
        if ((s = refine_depth_model(p, FM_MODEL_GENERAL, tw->T, tw->w, sigma, cfg, 0, 2, c2, s2,
                                    &tw->E, &tw->wsum, evals, &cv)) != FM_OK ||
            (s = twin_compare(p, best, T, w, tw->T, tw->w, sigma, kappa, cfg, &tw->delta,
                              &tw->z)) != FM_OK)
            return s;
        if (!(angle_deg(tw->T, T) > AUTO_CONE_DEG))
            tw->found = 0;
    }
    /* the best fit's weights for what follows */
    return depth_model_weights(p, best, T, w, sigma, cfg, 0);
}

/* per-pixel costs of the best model into p->sample */
static fm_status best_costs(fm_plan *p, fm_model model, const double T[3], const double w[3],
                            double sigma)
{
    fm_status s = model_residuals(p, model, T, w);
    if (s != FM_OK)
        return s;
    const size_t npix = (size_t)p->width * p->height;
    const double cap = 2.0 * (2 - model_d[model]), is2 = 1.0 / (sigma * sigma);
    for (size_t i = 0; i < npix; ++i) {
        const float r = p->res_host[i];
        p->sample[i] = r == r ? (float)(fmin((double)r * r * is2, cap) + model_d[model]) : r;
    }
    return FM_OK;
}

/* ML_2 refinement of a depth model from fit (T, Omega) with its own Tukey
 * weights (left in p->wts); E, wsum of the refined fit */
static fm_status refine_depth_model(fm_plan *p, fm_model model, double T[3], double w[3],
                                    double sigma, const auto_cfg *cfg, int final, int quick,
                                    double c2, double s2, double *E, double *wsum, int *evals,
                                    int *conv)
{
    /* IRLS on the ML_2 objective: Tukey weights at the current fit (scale:
     * 1.4826 MAD of its own residuals), ML_2 refinement, again (at most 5
     * times) until T moves by less than 0.02 degrees: the rounds converge
     * linearly (each moves T by about a fifth of the last), so the fixed
     * point is then within ~0.005 degrees, far below the noise of T except on
     * noise-free flow, where the weights are all 1 after the first round and
     * the refinement itself converges fully. The weights of the ML_ab fit that
     * starts it would otherwise hold the refinement near that (biased) fit:
     * they down-weight the pixels where it is wrong. */
    const int solve = model == FM_MODEL_GENERAL;
    const double zero[3] = {0, 0, 0};
    fm_status s = FM_OK;
    for (int round = 0; round < 5; ++round) {
        if ((s = fm__residuals(p, T, solve ? w : zero, 0)) != FM_OK)
            return s;
        double sc = fm__robust_scale(p, 0, NULL);
        if (!(sc > 0))
            sc = sigma > 0 ? sigma : 1e-12;
        /* the residuals just made serve the weights when their mode is the
         * weights' (one pass fewer a round) */
        if ((s = depth_model_weights_ex(p, model, T, w, sc, cfg, final,
                                        depth_model_mode(cfg, final) == 0 &&
                                            (solve || model == FM_MODEL_TRANSLATION))) != FM_OK)
            return s;
        const double T0[3] = {T[0], T[1], T[2]};
        /* quick 1: every n-th row only (the model choice and the twin search
         * compare fits by their residuals over every pixel; what wins is
         * refined on the full field); 2: from such a fit, the full field
         * only; 0: every n-th row then the full field */
        const int phases = quick == 1 ? 2 : quick == 2 ? 0 : round == 0;
        if ((s = fm__ml2_refine(p, p->wts, solve, c2, s2, phases, T, E, evals, conv)) !=
                FM_OK ||
            (s = fm__given_t_ex(p, T, 1, solve, c2, s2, 1, p->wts, E, w, wsum, NULL)) != FM_OK)
            return s;
        if (angle_deg(T, T0) < 2e-2)
            break;
    }
    return s;
}

/* The final inlier set: Tukey's weights or a hard one, by the predicted
 * mean squared error of T.
 *
 * Tukey's weights are the efficient choice on heavy-tailed residuals (real,
 * Horn-Schunck flow: its errors are a wide shoulder), but they bias the
 * ML_2 estimate when the flow noise is not isotropic. With a depth per pixel
 * the ML_2 residual is the flow across A T, e = n . p, and its T derivative
 * is the flow along it (signal s plus noise b = n . d) times the turn of the
 * direction d: the estimating equation sum w(e) e (s + b) dphi/dt has the
 * noise term E[w(e) e b], zero for plain least squares (e and b are
 * uncorrelated) and for Gaussian noise (independent), but not for
 * independent Laplace errors in u and v, whose across and along parts are
 * uncorrelated yet dependent: E[w(e) e b] / E[w(e) e^2] ~ 0.09 sin(4 theta)
 * for Tukey at c = 4.685 and 0.15 at c = 3 (theta the angle of A T to the
 * pixel axes; numerically, 4e6 draws), 0.02 for a hard 0/1 set at 4.685
 * sigma, whose weight is constant over the bulk. Measured (500 trials, 64
 * px, FOV 30, T 30 deg off the axis, 5% Laplace noise): Tukey weights 0.29
 * deg mean offset, rms error 1.46 x the reported T_sigma, 84.4% in the 95%
 * cone; the hard set 93.0% at ratio 1.08. On Yosemite the hard set doubles
 * T_sigma (its shoulder pixels at full weight). Neither wins everywhere, so
 * both are fitted and compared as auto compares ML_2 with ML_ab: with d the
 * Tukey fit's offset from the hard one and V the covariance of d (both
 * linear in the same noise: fm__covariance_difference), E|d|^2 = |bias|^2 +
 * tr V, so
 *   MSE_tukey = tr C_tukey + max(|d|^2 - tr V, 0),  MSE_hard = tr C_hard
 * (the hard set's own bias, 0.02 of the above, neglected); the smaller wins.
 * Either way d d^T is added to the chosen fit's T block (d3: d as a
 * 3-vector; its projection b onto the reported tangent plane adds b b^T). That is
 * E[d d^T] = bias bias^T + V, conservative by V, and needed: the choice keeps
 * Tukey's fit where d is small, where the unbiased estimate |d|^2 - tr V of
 * the bias is zero and the bias is not (measured, the scene above, 300
 * trials: the choice with no bias term 90.5%, with d d^T 92.7% at ratio
 * 1.09; on Yosemite Tukey's fit is kept on all 14 pairs, |d| 0.1-0.75 deg
 * against sqrt(tr V) 0.5-1.2 and T_sigma_hard 0.63-1.28). For the hard set
 * it is the choice's own uncertainty (see below).
 * On entry p->wts holds the Tukey fit's weights and T, w, E, wsum, conv its
 * result; on return they hold the chosen fit's.
 * Uses both halves of p->sample. */
static fm_status final_set_choice(fm_plan *p, fm_model best, const auto_cfg *cfg, double sigma,
                                  double c2, double s2, double T[3], double w[3], double *E,
                                  double *wsum, int *evals, int *conv, double d3[3])
{
    memset(d3, 0, 3 * sizeof(double));
    const size_t npix = (size_t)p->width * p->height;
    const fm_objective obj = model_objective(best);
    const int trans = best == FM_MODEL_TRANSLATION, solve = best == FM_MODEL_GENERAL;
    const double zero[3] = {0, 0, 0};
    float *wt = p->sample + npix;
    /* the Tukey fit: its covariance and M-estimator factor */
    fm_motion tm;
    memset(&tm, 0, sizeof tm);
    memcpy(tm.T, T, 3 * sizeof(double));
    memcpy(tm.omega, solve ? w : zero, sizeof zero);
    double ft;
    int bounded;
    fm_status s = fm__covariance(p, obj, p->wts, &tm);
    if (s == FM_OK)
        s = m_estimator_factor(p, &ft, &bounded);
    if (s != FM_OK || bounded || !(tm.T_sigma_deg < 90))
        return s;
    memcpy(wt, p->sample, npix * sizeof(float));
    /* the hard set at 4.685 sigma, refined from the Tukey fit */
    auto_cfg ch = *cfg;
    ch.final_sel = 2;
    ch.c_final = fm__loss_constant(FM_ROBUST_TUKEY);
    double Th[3] = {T[0], T[1], T[2]}, wh[3] = {w[0], w[1], w[2]}, Eh = 0, wsh = 0;
    int cvh = 0;
    s = refine_depth_model(p, best, Th, wh, sigma, &ch, 1, 2, c2, s2, &Eh, &wsh, evals, &cvh);
    fm_motion hm;
    memset(&hm, 0, sizeof hm);
    memcpy(hm.T, Th, sizeof Th);
    memcpy(hm.omega, solve ? wh : zero, sizeof zero);
    if (s == FM_OK)
        s = fm__covariance(p, obj, p->wts, &hm);
    /* the covariance of the difference, at the hard fit */
    fm_jac_sums ja, jb, jx;
    double kappa = 1, V[4] = {0, 0, 0, 0};
    int ok = 0;
    if (s == FM_OK && hm.T_sigma_deg < 90 &&
        (s = fm__jacobian_sums(p, obj, Th, hm.omega, p->wts, &jb, &kappa)) == FM_OK &&
        (s = fm__read_weights(p, p->sample)) == FM_OK &&
        (s = fm__write_weights(p, p->res, wt)) == FM_OK &&
        (s = fm__jacobian_sums(p, obj, Th, hm.omega, p->res, &ja, NULL)) == FM_OK) {
        for (size_t i = 0; i < npix; ++i) {
            const float a = wt[i], b = p->sample[i];
            p->sample[i] = a > 0 && b > 0 ? sqrtf(a * b) : 0.f;
        }
        if ((s = fm__write_weights(p, p->res, p->sample)) == FM_OK &&
            (s = fm__jacobian_sums(p, obj, Th, hm.omega, p->res, &jx, NULL)) == FM_OK)
            ok = fm__covariance_difference(&ja, 1 / sqrt(ft), &jb, 1.0, &jx, kappa, trans, V);
    }
    if (s != FM_OK && s != FM_ERR_DEGENERATE)
        return s;
    double mse_t = HUGE_VAL, mse_h = HUGE_VAL, d[2] = {0, 0}, excess = 0;
    if (s == FM_OK && ok) {
        /* d: the Tukey fit's T in the hard fit's tangent plane (gnomonic) */
        double e1[3], e2[3];
        fm__tangent_basis(Th, e1, e2);
        double c = Th[0] * T[0] + Th[1] * T[1] + Th[2] * T[2];
        const double sg = c < 0 ? -1 : 1;
        c = fabs(c);
        const double lin = AUTO_FIRST_ORDER_DEG * FM_PI / 180;
        if (c > 0.5) {
            d[0] = sg * (e1[0] * T[0] + e1[1] * T[1] + e1[2] * T[2]) / c;
            d[1] = sg * (e2[0] * T[0] + e2[1] * T[1] + e2[2] * T[2]) / c;
            /* only within the first order's range (as in mlab_choice): a
             * hard fit more than AUTO_FIRST_ORDER_DEG from the Tukey fit, or
             * a difference whose noise is that large, is another minimum,
             * not the Tukey fit's offset (measured: 64 px, FOV 15, T on the
             * axis, 30% noise, the hard refinement from a Tukey fit 1.5
             * degrees off went to 33-34 degrees in 2 of 60 trials, |d| 35
             * against sqrt(tr V) 6-12, and won on its smaller first-order
             * MSE) */
            if (d[0] * d[0] + d[1] * d[1] <= lin * lin && V[0] + V[3] <= lin * lin) {
                excess = fmax(d[0] * d[0] + d[1] * d[1] - (V[0] + V[3]), 0.0);
                mse_t = ft * (tm.cov[0] + tm.cov[6]) + excess;
                mse_h = hm.cov[0] + hm.cov[6];
            }
        }
    }
    /* d as a 3-vector (the reported tangent plane is the final T's), whose
     * d d^T the chosen fit's T block gains; none without a comparison */
    if (mse_t < HUGE_VAL) {
        double e1[3], e2[3];
        fm__tangent_basis(Th, e1, e2);
        for (int i = 0; i < 3; ++i)
            d3[i] = d[0] * e1[i] + d[1] * e2[i];
    }
    if (mse_h < mse_t) {
        /* the hard set: p->wts already holds it. Its cone gains d d^T too:
         * the hard set is chosen where d is large, and where Tukey's fit is
         * unbiased (T on the axis) that is where the hard fit's own noise
         * is (measured, 64 px, FOV 30, T on the axis, 5% Laplace noise, 500
         * trials: chosen in 65, 80.0% of them in the 95% cone, rms error
         * 1.34 x its T_sigma; the scene's coverage 92.2% -> 93.8% with d
         * d^T, bench/results/README.md) */
        memcpy(T, Th, sizeof Th);
        memcpy(w, wh, sizeof wh);
        *E = Eh;
        *wsum = wsh;
        *conv = cvh;
        return FM_OK;
    }
    /* Tukey's: its weights back, and d d^T in its cone (adding V as well,
     * E[d d^T] = bias bias^T + V read the other way, over-covered: 97.2 and
     * 98.2% in the Laplace 1% scenes of FOV 60) */
    return fm__write_weights(p, p->wts, wt);
}

/* The ML_ab candidate of the final refinement, chosen by the predicted mean
 * squared error of T.
 *
 * The ML_2 refinement is unbiased to first order but, with a depth per pixel
 * as a nuisance parameter, has up to ~2.5 x the CRLB in sd at high noise on
 * the optical axis. The ML_ab norm of [BH] section 5 (eq. 72-74: e = (A T) x
 * (u - B Omega), what bh-general minimises) has the smaller variance but is
 * biased: with flow noise n of variance s^2 per component (normalised units),
 * e = e_clean + (A T) x n and E[((A T) x n)^2] = s^2 |A T|^2, so
 *   E[sum_i w_i e_i^2] = E_clean(T, Omega) + s^2 T^T Q T,
 *   Q = sum_i w_i A_i^T A_i = [[Sw, 0, -Swx], [0, Sw, -Swy],
 *                              [-Swx, -Swy, Sw(x^2 + y^2)]],
 * whose minimum over the sphere is near the optical axis for a centred
 * image: the estimate is pulled towards it (shrunk by 1 / (1 + g), g ~ s^2
 * (Sw - Sw(x^2 + y^2)) / Hs, small angles).
 * First-order perturbation: with theta = (t1, t2, Omega) (t in T's tangent
 * basis E = [e1 e2], 3 x 2), the objective's Hessian is 2 H, H = sum w J J^T
 * (the Gauss-Newton matrix of covariance.c's FM_OBJ_MLAB sums, less the
 * noise's share of its T block: the clean signal's), and the noise term
 * adds the gradient 2 s^2 (E^T Q T, 0) at theta, so the minimum moves by
 *   delta theta = -(2 H)^-1 (2 s^2 E^T Q T, 0),
 * whose T part, Omega profiled out, is
 *   b = -Hs^-1 s^2 E^T Q T,   Hs = H_TT - H_TO H_OO^-1 H_OT (2 x 2).
 * Evaluated at the estimate T_ab rather than at the (unknown) truth, b is
 * the exact offset of the quadratic model, t_ab = t0 / (1 + g) <=> t_ab -
 * t0 = -g t_ab: measured (bench/results/README.md, 64 px, FOV 30, 200 trials
 * of bh-general) the mean of T_ab - b lay within 0.1 degrees of the truth
 * at 10 degrees off the axis and 10-20% noise, where T_ab itself was 4.5-7.7
 * degrees off; at 26.6 degrees / 10%, 0.8 of 18.8.
 * Predicted MSE of T: ML_2, tr C_ml2 (the T block, its bias ~ 0); ML_ab,
 * tr C_ab + max(|b|^2 - tr(G C_ab G^T), 0), C_ab its sandwich on the same
 * final weights with the Hessian of the noisy objective (below) and the
 * same M-estimator correction, and tr(G C_ab G^T) the share of b's own
 * noise in E|b|^2. The smaller wins; when ML_ab does, its T block is
 * reported as C_ab + b b^T, so that the 95% cone covers the bias.
 * Translation model: the same with Omega = 0 (FM_OBJ_MLAB_TRANSLATION, [BH]
 * eq. 37, the smallest eigenvector of the weighted G). The two fits are one
 * solution (within AUTO_CONE_DEG), not alternatives of each other, so the
 * one not chosen is not listed in fm_motion.alternatives.
 * On entry p->wts holds the final weights, mw their moments and out the
 * ML_2 result with its covariance; sigma the robust noise scale
 * (normalised). *chosen = 1 when out was replaced. */
static fm_status mlab_choice(fm_plan *p, fm_model best, const fm_moments *mw, double sigma,
                             const auto_cfg *cfg, fm_motion *out, int *chosen)
{
    *chosen = 0;
    /* (an undetermined ML_2 T block, T_sigma_deg = 180, is a candidate's
     * MSE too: at 30% noise near the axis ML_2's Gauss-Newton matrix can be
     * singular where ML_ab's is not) */
    if (!has_t(best) || (out->flags & FM_FLAG_WEAK_TRANSLATION) || !(sigma > 0))
        return FM_OK;
    /* the final weights leave no usable first-order covariance (the bound
     * of m_estimator_correction): no prediction of either MSE, keep ML_2
     * (measured: ML_2's T_sigma_deg 14 where it was 0.05-2 degrees off, 64
     * px, FOV 30, 10 degrees off the axis, 30% noise) */
    double fcorr;
    int bounded;
    fm_status s = m_estimator_factor(p, &fcorr, &bounded);
    if (s != FM_OK || bounded)
        return s;
    const int general = best == FM_MODEL_GENERAL;
    double Tab[3], wab[3] = {0, 0, 0}, Eab = 0;
    if (general) {
        int ev = 0, cv = 0;
        s = fm__general_fit(mw, 0, out->T, p->options.max_iterations, NULL, Tab, wab, &Eab,
                            &ev, &cv);
        out->iterations += ev;
    } else {
        fm_motion r;
        memset(&r, 0, sizeof r);
        s = fm__bh_translation(mw, &r);
        memcpy(Tab, r.T, sizeof Tab);
    }
    if (s == FM_ERR_DEGENERATE) /* no ML_ab fit on these weights: keep ML_2 */
        return FM_OK;
    if (s != FM_OK)
        return s;
    if (!(angle_deg(Tab, out->T) < AUTO_CONE_DEG))
        return FM_OK; /* another minimum, not this solution's ML_ab fit */
    orient(mw, Tab, wab);
    const fm_objective obj = general ? FM_OBJ_MLAB : FM_OBJ_MLAB_TRANSLATION;
    fm_jac_sums js;
    double kappa = 1;
    if ((s = fm__jacobian_sums(p, obj, Tab, wab, p->wts, &js, &kappa)) != FM_OK)
        return s;
    const int np = general ? 5 : 2;
    if (js.weak || !(js.n > np + 1))
        return FM_OK;
    double e1[3], e2[3];
    fm__tangent_basis(Tab, e1, e2);
    const double *E[2] = {e1, e2};
    const double geom[4] = {mw->geom[0], mw->geom[fm__mono(1, 0)], mw->geom[fm__mono(0, 1)],
                            mw->geom[fm__mono(2, 0)] + mw->geom[fm__mono(0, 2)]};
    const double s2 = sigma * sigma;
    /* the bias b = -Hs^-1 s^2 E^T Q T at T_ab (covariance.c), Hs the Schur
     * complement of the signal's H (js.H: the noise's share already taken
     * out) */
    fm_mlab_bias mb;
    if (!fm__mlab_bias(&js, general, geom, Tab, e1, e2, s2, &mb))
        return FM_OK; /* Omega undetermined or Hs singular: no prediction, keep ML_2 */
    const double(*QE)[3] = mb.QE;
    const double TQT = mb.TQT, *Hs = mb.Hs, det = mb.det, b1 = mb.b[0], b2 = mb.b[1];
    /* The covariance of T_ab: the sandwich H_eff^-1 S H_eff^-1 with the
     * Hessian of the objective it minimises, not the signal's alone: the
     * noise term s^2 T^T Q T curves it too, by s^2 (E^T Q E - (T^T Q T) I)
     * on the sphere (the second derivative of T^T Q T along a great circle
     * through T), which is what shrinks T_ab's scatter by 1 / (1 + g) with
     * its mean (covariance.c's FM_OBJ_MLAB sandwich, with the signal's H,
     * predicted 0.9 degrees where the measured rms was 0.28: 64 px, FOV 30,
     * 20% noise, T on the axis). */
    double Hm[25], d[5];
    for (int i = 0; i < np; ++i)
        for (int j = 0; j < np; ++j)
            Hm[i * np + j] = js.H[i * 5 + j];
    for (int k = 0; k < 2; ++k)
        for (int l = 0; l < 2; ++l)
            Hm[k * np + l] += s2 * (E[k][0] * QE[l][0] + E[k][1] * QE[l][1] +
                                    E[k][2] * QE[l][2] - (k == l ? TQT : 0));
    for (int i = 0; i < np; ++i) {
        if (!(Hm[i * np + i] > 0) || !isfinite(Hm[i * np + i]))
            return FM_OK;
        d[i] = 1 / sqrt(Hm[i * np + i]);
    }
    for (int i = 0; i < np; ++i)
        for (int j = 0; j < np; ++j)
            Hm[i * np + j] *= d[i] * d[j];
    /* the row-major upper triangle is the column-major lower one: the
     * column-major _work calls allocate nothing (the row-major ones copy) */
    if (LAPACKE_dpotrf_work(LAPACK_COL_MAJOR, 'L', np, Hm, np) != 0 ||
        LAPACKE_dpotri_work(LAPACK_COL_MAJOR, 'L', np, Hm, np) != 0)
        return FM_OK; /* not positive definite: no prediction, keep ML_2 */
    double Hi[25];
    for (int i = 0; i < np; ++i)
        for (int j = 0; j < np; ++j)
            Hi[i * np + j] = (i <= j ? Hm[i * np + j] : Hm[j * np + i]) * d[i] * d[j];
    fm_motion c;
    memset(&c, 0, sizeof c);
    const double scale = kappa * js.n / (js.n - np);
    for (int i = 0; i < np; ++i)
        for (int j = 0; j < np; ++j) {
            double v = 0;
            for (int k = 0; k < np; ++k)
                for (int l = 0; l < np; ++l)
                    v += Hi[i * np + k] * js.S[k * 5 + l] * Hi[l * np + j];
            c.cov[i * 5 + j] = scale * v;
        }
    for (int i = 0; i < np; ++i) /* exactly symmetric */
        for (int j = 0; j < i; ++j)
            c.cov[i * 5 + j] = c.cov[j * 5 + i] = 0.5 * (c.cov[i * 5 + j] + c.cov[j * 5 + i]);
    c.T_sigma_deg = sqrt(fmax(c.cov[0] + c.cov[6], 0.0)) * 180 / FM_PI;
    if (!(c.T_sigma_deg < 180) || !isfinite(c.T_sigma_deg))
        return FM_OK;
    memcpy(c.tangent, e1, sizeof e1);
    memcpy(c.tangent + 3, e2, sizeof e2);
    /* the same M-estimator correction as the ML_2 result's */
    if ((s = m_estimator_correction(p, &c)) != FM_OK)
        return s;
    /* |b|^2 less its own noise: b is linear in t_ab near the truth, b = G
     * t_ab + const with G = -Hs^-1 s^2 K, K = E^T Q E - (T^T Q T) I (the
     * Hessian of T^T Q T / 2 on the sphere), so E|b|^2 = |b_true|^2 + tr(G
     * C_ab G^T); the positive part of the difference estimates |b_true|^2
     * (on the axis, where b_true = 0, |b|^2 alone made ML_2 win in a third
     * of the trials at 20% noise, those in which ML_2 was 1-2 degrees off) */
    double K[4];
    for (int k = 0; k < 2; ++k)
        for (int l = 0; l < 2; ++l)
            K[k * 2 + l] = s2 * (E[k][0] * QE[l][0] + E[k][1] * QE[l][1] + E[k][2] * QE[l][2] -
                                 (k == l ? TQT : 0));
    const double Hsi[4] = {Hs[3] / det, -Hs[1] / det, -Hs[2] / det, Hs[0] / det};
    double G[4], GC[4], trv = 0;
    for (int i = 0; i < 2; ++i)
        for (int j = 0; j < 2; ++j)
            G[i * 2 + j] = -(Hsi[i * 2] * K[j] + Hsi[i * 2 + 1] * K[2 + j]);
    const double Ct[4] = {c.cov[0], c.cov[1], c.cov[5], c.cov[6]};
    for (int i = 0; i < 2; ++i)
        for (int j = 0; j < 2; ++j)
            GC[i * 2 + j] = G[i * 2] * Ct[j] + G[i * 2 + 1] * Ct[2 + j];
    for (int i = 0; i < 2; ++i)
        trv += GC[i * 2] * G[i * 2] + GC[i * 2 + 1] * G[i * 2 + 1];
    const double bias2 = fmax(b1 * b1 + b2 * b2 - (cfg->mse_raw ? 0 : trv), 0.0);
    const double mse_ab = c.cov[0] + c.cov[6] + bias2;
    double mse_ml2 = out->cov[0] + out->cov[6];
    /* Only an ML_ab whose bias is not significant, b^T V^-1 b below
     * chi2_2(0.999) = 13.8 with V = G C_ab G^T its noise (where b_true = 0,
     * on the axis, 99.9% of the trials): beyond it the first order itself
     * is stretched (b of 10-30 degrees), and ML_2's covariance, near a
     * singular Gauss-Newton matrix, can be large (T_sigma_deg 14 where it
     * was 0.05-2 degrees off: 64 px, FOV 30, 10 degrees off the axis, 30%
     * noise, while ML_ab was 9 degrees off). With ML_2's T block
     * undetermined (T_sigma_deg = 180) or beyond the first order's range
     * (rms above AUTO_CONE_DEG) its MSE is unknown, not large, and the
     * test alone decides. */
    const double V[4] = {GC[0] * G[0] + GC[1] * G[1], GC[0] * G[2] + GC[1] * G[3],
                         GC[2] * G[0] + GC[3] * G[1], GC[2] * G[2] + GC[3] * G[3]};
    const double dv = V[0] * V[3] - V[1] * V[2];
    const double q = dv > 0 ? (V[3] * b1 * b1 - (V[1] + V[2]) * b1 * b2 + V[0] * b2 * b2) / dv
                            : HUGE_VAL;
    /* and only within the range where the first order was checked: |b|
     * and its noise sqrt(tr V) at most AUTO_FIRST_ORDER_DEG (at 30 px and
     * 30% noise they reached 15-500 degrees, and ML_ab, picked by them, was
     * 9-17 degrees off where ML_2 was 1-8) */
    const double lin = AUTO_FIRST_ORDER_DEG * FM_PI / 180;
    if (!(q < 13.82) || !(b1 * b1 + b2 * b2 <= lin * lin) || !(trv <= lin * lin))
        mse_ml2 = 0; /* significant or unknown bias: ML_2 */
    else if (!(out->T_sigma_deg <= AUTO_CONE_DEG))
        mse_ml2 = HUGE_VAL;
    if (!(mse_ab < mse_ml2) || !isfinite(mse_ab))
        return FM_OK;
    /* ML_ab wins: its estimate, with the bias in its T block */
    c.cov[0] += b1 * b1;
    c.cov[1] += b1 * b2;
    c.cov[5] += b1 * b2;
    c.cov[6] += b2 * b2;
    memcpy(out->T, Tab, sizeof Tab);
    memcpy(out->omega, wab, sizeof wab);
    memcpy(out->cov, c.cov, sizeof c.cov);
    memcpy(out->tangent, c.tangent, sizeof c.tangent);
    out->T_sigma_deg = fmin(sqrt(fmax(c.cov[0] + c.cov[6], 0.0)) * 180 / FM_PI, 180.0);
    *chosen = 1;
    return FM_OK;
}

static fm_status run(fm_plan *p, const fm_moments *m, fm_motion *out, float *weights_out)
{
    const size_t npix = (size_t)p->width * p->height;
    auto_cfg cfg;
    auto_config(&cfg);
    out->kappa = 1.0;
    out->model = FM_MODEL_NONE;
    /* 0. no motion at all: below 1e-6 px rms */
    const double fx = p->camera.fx, fy = p->camera.fy;
    const double rms_px = sqrt(fmax(m->G[1] * fx * fx + m->G[0] * fy * fy, 0.0) /
                               (double)m->n_valid);
    fm_status s = fm__robust_prepare(p);
    if (s != FM_OK)
        return s;
    fm__set_scale_floor(p, m);
    if (!(rms_px >= AUTO_ZERO_PX)) {
        none_result(p, m, out);
        if (weights_out) {
            /* every valid pixel agrees with "no motion" */
            s = fm__residuals(p, (const double[3]){0, 0, 0}, (const double[3]){0, 0, 0},
                              FM_RES_FLOW);
            for (size_t i = 0; s == FM_OK && i < npix; ++i)
                weights_out[i] = p->res_host[i] == p->res_host[i] ? 1.f : 0.f;
        }
        return s;
    }
    if (m->n_valid < 6)
        return fm__fail(FM_ERR_TOO_FEW_CONSTRAINTS,
                        "%lld valid pixel(s): auto (general motion: 5 unknowns and a depth per "
                        "pixel) needs at least 6", (long long)m->n_valid);
    /* 1. robust fits of the three models with motion */
    fm_tiles tiles;
    if ((s = fm__tiles_create(p, &tiles)) != FM_OK)
        return s;
    model_eval ev[4];
    memset(ev, 0, sizeof ev);
    ev[FM_MODEL_NONE].ok = 1;
    ev[FM_MODEL_NONE].fit.model = FM_MODEL_NONE;
    const fm_model fitted[3] = {FM_MODEL_GENERAL, FM_MODEL_TRANSLATION, FM_MODEL_ROTATION};
    for (int i = 0; i < 3 && s == FM_OK; ++i) {
        const fm_model md = fitted[i];
        /* a start for the ML_2 refinement: 1e-4 rad (0.006 degrees) is plenty */
        s = fm__robust_fit(p, &tiles, m, md, FM_ROBUST_TUKEY, 0, 15, 1e-4, &ev[md].fit);
        if (s == FM_OK) {
            ev[md].ok = 1;
            out->iterations += ev[md].fit.evals + ev[md].fit.iterations;
        } else if (s == FM_ERR_DEGENERATE || s == FM_ERR_TOO_FEW_CONSTRAINTS ||
                   s == FM_ERR_LAPACK) {
            s = FM_OK; /* this model cannot describe the field: not a candidate */
        }
    }
    fm__tiles_free(&tiles);
    if (s != FM_OK)
        return s;
    /* the noise scale: from the general fit (the largest model) */
    double sigma = ev[FM_MODEL_GENERAL].ok ? ev[FM_MODEL_GENERAL].fit.scale
                   : ev[FM_MODEL_TRANSLATION].ok ? ev[FM_MODEL_TRANSLATION].fit.scale
                   : ev[FM_MODEL_ROTATION].ok ? ev[FM_MODEL_ROTATION].fit.scale : 0;
    if (!(sigma > 0))
        sigma = 1e-12 * sqrt(rms_px * rms_px / (fx * fy)) + DBL_MIN;
    const double kappa = out->kappa;
    /* ML_2 refinement of the models with a depth per pixel on their Tukey
     * weights: the IRLS solves the ML_ab norm ([BH] 5), whose minimum is
     * biased under noise, so its residuals would misjudge the models */
    int evals = 0;
    double c2 = 0, s2 = 0;
    if (cfg.noise_corr && ev[FM_MODEL_GENERAL].ok) {
        double med = 0;
        if ((s = fm__median_inverse_depth(p, ev[FM_MODEL_GENERAL].fit.T,
                                           ev[FM_MODEL_GENERAL].fit.omega, 0, &med)) != FM_OK)
            return s;
        if (med > 0) {
            c2 = (sigma / med) * (sigma / med);
            s2 = sigma * sigma;
        }
    }
    /* the disc about the focus of expansion (fm__focus_bound) at the
     * general fit, for the noise scale of the robust fits */
    if (cfg.focus && ev[FM_MODEL_GENERAL].ok &&
        (s = fm__focus_bound(p, ev[FM_MODEL_GENERAL].fit.T, ev[FM_MODEL_GENERAL].fit.omega,
                             sigma, &cfg.focus_amin2)) != FM_OK)
        return s;
    double dscale[4] = {0, 0, 0, 0}; /* robust scale of each refined depth model */
    for (int md = FM_MODEL_TRANSLATION; md <= FM_MODEL_GENERAL; ++md) {
        if (!ev[md].ok)
            continue;
        fm_rfit *f = &ev[md].fit;
        s = refine_depth_model(p, (fm_model)md, f->T, f->omega, sigma, &cfg, 0, 1, c2, s2,
                               &ev[md].E, &ev[md].wsum, &evals, &ev[md].conv);
        if (s == FM_OK)
            s = model_scale(p, (fm_model)md, f->T, f->omega, &dscale[md]);
        if (s == FM_ERR_DEGENERATE) {
            s = FM_OK;
            ev[md].ok = 0;
            continue;
        }
        if (s != FM_OK)
            return s;
    }
    /* Translation is general motion with Omega = 0: if it fits better, the
     * general fit sits in another (local) minimum - e.g. a forward T with a
     * large rotation for a lateral translation seen through a narrow field
     * of view - so refine the general model from the translation's T too and
     * keep the better of the two */
    if (ev[FM_MODEL_TRANSLATION].ok &&
        (!ev[FM_MODEL_GENERAL].ok || dscale[FM_MODEL_TRANSLATION] < dscale[FM_MODEL_GENERAL])) {
        fm_rfit g = ev[FM_MODEL_TRANSLATION].fit;
        double Eg, wsg, scg;
        int cvg = 0;
        g.model = FM_MODEL_GENERAL;
        s = refine_depth_model(p, FM_MODEL_GENERAL, g.T, g.omega, sigma, &cfg, 0, 1, c2, s2, &Eg,
                               &wsg, &evals, &cvg);
        if (s == FM_OK)
            s = model_scale(p, FM_MODEL_GENERAL, g.T, g.omega, &scg);
        if (s == FM_OK && (!ev[FM_MODEL_GENERAL].ok || scg < dscale[FM_MODEL_GENERAL])) {
            if (!ev[FM_MODEL_GENERAL].ok)
                g.mw = ev[FM_MODEL_TRANSLATION].fit.mw;
            ev[FM_MODEL_GENERAL].fit = g;
            ev[FM_MODEL_GENERAL].ok = 1;
            ev[FM_MODEL_GENERAL].E = Eg;
            ev[FM_MODEL_GENERAL].wsum = wsg;
            ev[FM_MODEL_GENERAL].conv = cvg;
            dscale[FM_MODEL_GENERAL] = scg;
        }
        if (s == FM_ERR_DEGENERATE)
            s = FM_OK;
        if (s != FM_OK)
            return s;
    }
    /* the noise scale: that of the refined general fit (the largest model) */
    if (ev[FM_MODEL_GENERAL].ok && dscale[FM_MODEL_GENERAL] > 0)
        sigma = dscale[FM_MODEL_GENERAL];
    else if (ev[FM_MODEL_TRANSLATION].ok && dscale[FM_MODEL_TRANSLATION] > 0)
        sigma = dscale[FM_MODEL_TRANSLATION];
    /* 2. model choice */
    const double neff = fmax((double)m->n_valid / kappa, 1.0);
    const double lambda_k = log(2.0 * neff);
    fm_model best = FM_MODEL_NONE;
    for (int md = 0; md < 4; ++md) {
        if (!ev[md].ok)
            continue;
        if ((s = model_residuals(p, (fm_model)md, ev[md].fit.T, ev[md].fit.omega)) != FM_OK)
            return s;
        ev[md].rho_sum = capped_sum(p, (fm_model)md, sigma, &ev[md].n);
        ev[md].prc = (ev[md].rho_sum + AUTO_LAMBDA_D * model_d[md] * (double)ev[md].n) / kappa +
                     lambda_k * model_k[md];
        if (ev[md].prc < ev[best].prc)
            best = (fm_model)md; /* strictly lower: ties go to the simpler model */
    }
    /* 3. refinement of the chosen model */
    double T[3] = {0, 0, 0}, w[3] = {0, 0, 0}, E = 0, wsum = 0;
    int conv = 0;
    double d3[3] = {0, 0, 0};
    fm_moments mw;
    memset(&mw, 0, sizeof mw);
    alt_entry alts[FM_MAX_ALTERNATIVES];
    int nalt = 0, ambiguous = 0;
    if (has_t(best)) {
        memcpy(T, ev[best].fit.T, sizeof T);
        memcpy(w, ev[best].fit.omega, sizeof w);
        /* the chosen model on the full field */
        if ((s = refine_depth_model(p, best, T, w, sigma, &cfg, 0, 2, c2, s2, &E, &wsum, &evals,
                                    &conv)) != FM_OK)
            return s;
        memcpy(ev[best].fit.T, T, sizeof T);
        memcpy(ev[best].fit.omega, w, sizeof w);
        ev[best].E = E;
        ev[best].wsum = wsum;
        /* 4a. the second minimum of the general ML_2 objective */
        if ((s = fm__weighted_moments(p, &mw)) != FM_OK)
            return s;
        twin_t tw;
        if ((s = find_twin(p, best, T, w, E, &mw, ev, sigma, kappa, &cfg, c2, s2, neff, &tw,
                           &evals)) != FM_OK)
            return s;
        if (tw.found) {
            double delta = tw.delta, z = tw.z;
            const double pen = best == FM_MODEL_TRANSLATION
                                   ? lambda_k * (model_k[FM_MODEL_GENERAL] -
                                                 model_k[FM_MODEL_TRANSLATION]) : 0;
            alt_entry a;
            memset(&a, 0, sizeof a);
            if (delta + pen < 0) {
                /* the twin fits better: it is the answer, the other the
                 * alternative */
                a.a.model = best;
                memcpy(a.a.T, T, sizeof T);
                memcpy(a.a.omega, w, sizeof w);
                a.a.residual = E / fmax(wsum, 1.0);
                memcpy(T, tw.T, sizeof T);
                memcpy(w, tw.w, sizeof w);
                E = tw.E;
                wsum = tw.wsum;
                best = FM_MODEL_GENERAL;
                delta = -delta;
                z = -z;
            } else {
                a.a.model = FM_MODEL_GENERAL;
                memcpy(a.a.T, tw.T, sizeof T);
                memcpy(a.a.omega, tw.w, sizeof w);
                a.a.residual = tw.E / fmax(tw.wsum, 1.0);
            }
            a.a.delta = delta;
            a.key = delta;
            a.flagged = z < AUTO_Z_FLAG;
            orient(&mw, a.a.T, a.a.omega);
            tangent_basis(a.a.T, a.a.tangent);
            if (z < AUTO_Z_LIST)
                add_alt(alts, &nalt, &a);
        }
    } else if (best == FM_MODEL_ROTATION) {
        memcpy(w, ev[best].fit.omega, sizeof w);
    }
    /* 4b. the other models that answer differently (Vuong) */
    double Tb[3], wb[3];
    memcpy(Tb, T, sizeof T);
    memcpy(wb, w, sizeof w);
    if ((s = best_costs(p, best, Tb, wb, sigma)) != FM_OK)
        return s;
    double zs[4] = {HUGE_VAL, HUGE_VAL, HUGE_VAL, HUGE_VAL}, deltas[4] = {0};
    for (int md = 0; md < 4; ++md) {
        if (md == (int)best || !ev[md].ok)
            continue;
        const int differs = has_t((fm_model)md) != has_t(best) ||
                            (has_t(best) && angle_deg(ev[md].fit.T, Tb) > AUTO_CONE_DEG);
        if (!differs)
            continue;
        if (has_t((fm_model)md) && !has_t(best)) {
            /* a translation the flow does not show (the rms flow along A T not
             * clearly above the residual across it, fm__check_translation) is
             * no alternative to "no translation": a free depth per pixel fits
             * noise as well as no motion does, with any T */
            fm_motion tmp;
            memset(&tmp, 0, sizeof tmp);
            memcpy(tmp.T, ev[md].fit.T, sizeof tmp.T);
            memcpy(tmp.omega, ev[md].fit.omega, sizeof tmp.omega);
            if ((s = depth_model_weights(p, (fm_model)md, tmp.T, tmp.omega, sigma, &cfg, 0)) !=
                FM_OK)
                return s;
            if ((s = fm__check_translation(p, p->wts, &tmp)) != FM_OK)
                return s;
            if (tmp.flags & FM_FLAG_WEAK_TRANSLATION)
                continue;
        }
        if ((s = vuong(p, (fm_model)md, ev[md].fit.T, ev[md].fit.omega, sigma, kappa,
                       &deltas[md], &zs[md])) != FM_OK)
            return s;
    }
    for (int md = 0; md < 4; ++md) {
        if (!(zs[md] < AUTO_Z_LIST))
            continue;
        alt_entry a;
        memset(&a, 0, sizeof a);
        a.a.model = (fm_model)md;
        a.a.delta = deltas[md];
        a.key = deltas[md];
        a.flagged = zs[md] < AUTO_Z_FLAG;
        double Ta[3], wa[3];
        memcpy(Ta, ev[md].fit.T, sizeof Ta);
        memcpy(wa, ev[md].fit.omega, sizeof wa);
        if (has_t((fm_model)md)) {
            fm_moments mwa;
            double Ea, wsa;
            int cva = 0;
            if ((s = refine_depth_model(p, (fm_model)md, Ta, wa, sigma, &cfg, 0, 2, 0, 0, &Ea,
                                        &wsa, &evals, &cva)) != FM_OK ||
                (s = fm__weighted_moments(p, &mwa)) != FM_OK)
                return s;
            orient(&mwa, Ta, wa);
            a.a.residual = Ea / fmax(wsa, 1.0);
            tangent_basis(Ta, a.a.tangent);
        } else {
            a.a.residual = ev[md].fit.E / fmax(ev[md].fit.mw.geom[0], 1.0);
        }
        memcpy(a.a.T, Ta, sizeof Ta);
        memcpy(a.a.omega, wa, sizeof wa);
        add_alt(alts, &nalt, &a);
    }
    /* 5. the final result */
    if (has_t(best)) {
        /* T for positive depth first: the final set keeps the pixels of
         * positive depth */
        if ((s = depth_model_weights(p, best, T, w, sigma, &cfg, 0)) != FM_OK ||
            (s = fm__weighted_moments(p, &mw)) != FM_OK)
            return s;
        orient(&mw, T, w);
        if (cfg.final_sel || cfg.depth_pos || cfg.c_final != fm__loss_constant(FM_ROBUST_TUKEY)) {
            /* the final inlier set at the refined fit's own scale */
            if ((s = fm__residuals(p, T, best == FM_MODEL_TRANSLATION ? (const double[3]){0, 0, 0}
                                                                      : w, 0)) != FM_OK)
                return s;
            double sc = fm__robust_scale(p, 0, NULL);
            if (!(sc > 0))
                sc = sigma;
            if (cfg.c_adaptive)
                cfg.c_final = adaptive_c(p, sc);
            int ev3 = 0, cv3 = 0;
            const double T5[3] = {T[0], T[1], T[2]}, w5[3] = {w[0], w[1], w[2]};
            const double E5 = E, ws5 = wsum;
            s = refine_depth_model(p, best, T, w, sc, &cfg, 1, 2, c2, s2, &E, &wsum, &ev3, &cv3);
            if (s == FM_ERR_DEGENERATE) {
                /* too few pixels in the final set (e.g. no side of the depth
                 * sign dominates): keep the fit before it */
                memcpy(T, T5, sizeof T5);
                memcpy(w, w5, sizeof w5);
                E = E5;
                wsum = ws5;
                cv3 = conv;
                s = depth_model_weights(p, best, T, w, sigma, &cfg, 0);
            }
            if (s != FM_OK)
                return s;
            evals += ev3;
            conv = cv3;
            if (cfg.set_choice && cfg.final_sel == 0 &&
                (s = final_set_choice(p, best, &cfg, sc, c2, s2, T, w, &E, &wsum, &evals,
                                      &conv, d3)) != FM_OK)
                return s;
        } else if ((s = depth_model_weights(p, best, T, w, sigma, &cfg, 0)) != FM_OK) {
            return s;
        }
        if ((s = fm__weighted_moments(p, &mw)) != FM_OK)
            return s;
        orient(&mw, T, w);
        memcpy(out->T, T, sizeof T);
        memcpy(out->omega, w, sizeof w);
        out->flags |= FM_FLAG_HAS_T | (best == FM_MODEL_GENERAL ? FM_FLAG_HAS_OMEGA : 0);
        if (fm__depth_sign_sum(&mw, T, w) == 0)
            out->flags |= FM_FLAG_SIGN_UNCERTAIN;
        if (conv)
            out->flags |= FM_FLAG_CONVERGED;
        out->residual = fmax(E, 0.0) / fmax(wsum, 1.0);
        double G[9];
        fm__sym3_unpack(mw.G, G);
        if ((s = fm__sym3_eigen(G, out->eigenvalues, out->eigenvectors)) != FM_OK)
            return s;
        out->condition = fm__condition(out->eigenvalues);
        if ((s = fm__check_translation(p, p->wts, out)) != FM_OK)
            return s;
        /* the scale of the final residuals */
        if ((s = fm__residuals(p, T, best == FM_MODEL_TRANSLATION ? (const double[3]){0, 0, 0}
                                                                  : w, 0)) != FM_OK)
            return s;
        const double sc = fm__robust_scale(p, 0, NULL);
        if (sc > 0)
            sigma = sc;
    } else if (best == FM_MODEL_ROTATION) {
        fm_rfit *f = &ev[best].fit;
        if ((s = fm__residuals(p, Tb, w, FM_RES_FLOW)) != FM_OK ||
            (s = fm__weights(p, FM_ROBUST_TUKEY, fm__loss_constant(FM_ROBUST_TUKEY) * f->scale)) !=
                FM_OK ||
            (s = fm__weighted_moments(p, &mw)) != FM_OK)
            return s;
        fm_motion r;
        memset(&r, 0, sizeof r);
        if ((s = fm__bh_rotation(&mw, &r)) != FM_OK)
            return s;
        memcpy(out->omega, r.omega, sizeof r.omega);
        memcpy(out->eigenvalues, r.eigenvalues, sizeof r.eigenvalues);
        memcpy(out->eigenvectors, r.eigenvectors, sizeof r.eigenvectors);
        out->condition = r.condition;
        out->residual = r.residual;
        out->flags |= FM_FLAG_HAS_OMEGA;
        if (f->irls_conv)
            out->flags |= FM_FLAG_CONVERGED;
        sigma = f->scale;
    } else {
        none_result(p, m, out);
        /* weights: Tukey's for "no motion" at the 2-D residual scale */
        if ((s = fm__residuals(p, Tb, Tb, FM_RES_FLOW)) != FM_OK)
            return s;
        const double sc = fm__robust_scale(p, FM_RES_FLOW, NULL);
        if ((s = fm__weights(p, FM_ROBUST_TUKEY,
                             fm__loss_constant(FM_ROBUST_TUKEY) * (sc > 0 ? sc : 1e-12))) != FM_OK)
            return s;
        sigma = sc;
    }
    out->model = best;
    out->iterations += evals;
    out->sigma_px = sigma * sqrt(fx * fy);
    out->kappa = kappa;
    if (has_t(best))
        tangent_basis(out->T, out->tangent);
    qsort(alts, (size_t)nalt, sizeof alts[0], by_key);
    for (int i = 0; i < nalt; ++i) {
        out->alternatives[i] = alts[i].a;
        ambiguous |= alts[i].flagged;
    }
    out->n_alternatives = nalt;
    if (ambiguous)
        out->flags |= FM_FLAG_AMBIGUOUS;
    if (weights_out && (s = fm__read_weights(p, weights_out)) != FM_OK)
        return s;
    /* 6. the covariance: the sandwich of the chosen model's ML_2 objective
     * (rotation: the 2-D residual of [BH] eq. 63) with the final Tukey
     * weights and the residual-correlation inflation kappa (covariance.c);
     * it also sets sigma_px and kappa from the weighted residuals */
    if (best != FM_MODEL_NONE &&
        (s = fm__covariance(p, model_objective(best), p->wts, out)) != FM_OK)
        return s;
    if (best != FM_MODEL_NONE && (s = m_estimator_correction(p, out)) != FM_OK)
        return s;
    if ((d3[0] != 0 || d3[1] != 0 || d3[2] != 0) && out->T_sigma_deg < 90) {
        /* the final-set choice's d d^T (final_set_choice) in the cone */
        const double *e = out->tangent;
        const double b0 = e[0] * d3[0] + e[1] * d3[1] + e[2] * d3[2];
        const double b1 = e[3] * d3[0] + e[4] * d3[1] + e[5] * d3[2];
        out->cov[0] += b0 * b0;
        out->cov[1] += b0 * b1;
        out->cov[5] += b0 * b1;
        out->cov[6] += b1 * b1;
        out->T_sigma_deg = fmin(sqrt(fmax(out->cov[0] + out->cov[6], 0.0)) * 180 / FM_PI, 180.0);
    }
    /* 7. ML_2 or ML_ab, by the predicted mean squared error of T */
    int mlab = 0;
    if (cfg.mse_choice && (s = mlab_choice(p, best, &mw, sigma, &cfg, out, &mlab)) != FM_OK)
        return s;
    if (mlab) {
        if ((s = fm__check_translation(p, p->wts, out)) != FM_OK)
            return s;
        /* the ML_2 residual of the reported T (Motion.residual's meaning) */
        double Er, wr[3], wsr;
        if ((s = fm__given_t_ex(p, out->T, 1, best == FM_MODEL_GENERAL, 0, 0, 1, p->wts, &Er,
                                wr, &wsr, NULL)) != FM_OK)
            return s;
        out->residual = fmax(Er, 0.0) / fmax(wsr, 1.0);
        out->flags &= ~(uint32_t)FM_FLAG_SIGN_UNCERTAIN;
        if (fm__depth_sign_sum(&mw, out->T, out->omega) == 0)
            out->flags |= FM_FLAG_SIGN_UNCERTAIN;
    }
    /* each alternative's own, with its own weights */
    for (int i = 0; i < nalt; ++i) {
        fm_alternative *a = &out->alternatives[i];
        if (a->model == FM_MODEL_NONE)
            continue;
        fm_motion tmp;
        memset(&tmp, 0, sizeof tmp);
        memcpy(tmp.T, a->T, sizeof tmp.T);
        memcpy(tmp.omega, a->omega, sizeof tmp.omega);
        if (has_t(a->model))
            s = depth_model_weights(p, a->model, a->T, a->omega, sigma, &cfg,
                                    0);
        else if ((s = fm__residuals(p, a->T, a->omega, FM_RES_FLOW)) == FM_OK)
            s = fm__weights(p, FM_ROBUST_TUKEY,
                            fm__loss_constant(FM_ROBUST_TUKEY) * fm__robust_scale(p, FM_RES_FLOW,
                                                                                  NULL));
        if (s == FM_OK)
            s = fm__covariance(p, model_objective(a->model), p->wts, &tmp);
        if (s != FM_OK)
            return s;
        memcpy(a->cov, tmp.cov, sizeof a->cov);
        memcpy(a->tangent, tmp.tangent, sizeof a->tangent);
    }
    return FM_OK;
}

fm_status fm__auto(fm_plan *p, const fm_moments *m, fm_motion *out, float *weights_out)
{
    fm_status s = run(p, m, out, weights_out);
    /* n_valid: the valid pixels, as for every method (the refinements' own
     * counts are of the inliers; Motion.weights says which those are) */
    if (s == FM_OK)
        out->n_valid = m->n_valid;
    return s;
}
