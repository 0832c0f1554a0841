/* internal.h - private structures and helpers shared by the library's
 * translation units. Nothing here is part of the API. */
#ifndef FM_INTERNAL_H
#define FM_INTERNAL_H

#define CL_TARGET_OPENCL_VERSION 120
#include <CL/cl.h>
#include <stdatomic.h>

#include "flowmotion.h"

/* ---- errors (status.c) ------------------------------------------------ */
/* Record a failure for fm_last_error() and return `status`. printf-style. */
fm_status fm__fail(fm_status status, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));
/* Same, for a failing OpenCL call: maps `err` to a status (out of memory,
 * build failure, other) and keeps the CL code for fm_last_cl_error(). */
fm_status fm__fail_cl(cl_int err, const char *what);
const char *fm__cl_error_name(cl_int err);
/* Attach an OpenCL code to the message just recorded by fm__fail. */
void fm__set_cl_code(cl_int err);

/* ---- context (context.c) ---------------------------------------------- */
struct fm_context {
    atomic_int refs;    /* the caller's reference + one per plan and flow plan */
    cl_platform_id platform;
    cl_device_id device;
    cl_context cl;
    cl_program program; /* all kernels, compiled once */
    char device_name[256];
    char platform_name[256];
    cl_ulong max_alloc; /* CL_DEVICE_MAX_MEM_ALLOC_SIZE */
    cl_ulong global_mem; /* CL_DEVICE_GLOBAL_MEM_SIZE */
};

/* A plan takes a reference to its context when created and drops it when
 * destroyed; the last reference frees the OpenCL program and context. */
void fm__context_retain(fm_context *ctx);
void fm__context_release(fm_context *ctx);
/* 1 in a process forked after the library's first OpenCL call (context.c):
 * OpenCL must not be called there (PoCL would hang) */
int fm__forked(void);
/* FM_OK, or FM_ERR_FORKED with a message naming fn, in such a process */
fm_status fm__check_fork(const char *fn);
/* the kernel cache directory PoCL uses (settled before the first OpenCL
 * call), for messages */
const char *fm__cache_dir(void);

/* ---- plan (plan.c) ----------------------------------------------------- */
/* Number of doubles of one row of the moments pass (see kernels/moments.cl). */
#define FM_NMOM 41

typedef struct {
    cl_double inv_fx, inv_fy, cx, cy;
} fm_cam_args; /* mirrors `fm_cam` in kernels/common.cl */

/* Doubles per row of the other passes (kernels/constraints.cl, given_t.cl). */
#define FM_NCON 12
#define FM_NGT 12
#define FM_NEV 3
#define FM_NLG 4
#define FM_NCOV 43     /* kernels/covariance.cl, fm_jacobian */
#define FM_NLAGS 12    /* lags of fm_lagcorr */
#define FM_NLAGROW 96  /* doubles per row of fm_lagcorr (FM_NLAGS x 2 directions x 4) */
#define FM_WEIGHTS_BLOCK 1024 /* values per work-item of fm_weights (kernels/robust.cl) */
/* the covariance's sums come from every n-th row of larger fields, keeping
 * at least this many pixels (plan.c) */
#define FM_COV_PIXELS 65536

/* A field as the passes read it (passes.h): the flow (2 floats per pixel,
 * row-major) and its mask (a byte per pixel, 0 = invalid) or NULL. The
 * buffers wrap the caller's arrays during one call (fm__plan_bind). */
typedef struct {
    cl_mem flow, mask;
} fm_field;

struct fm_plan {
    fm_context *ctx;
    cl_command_queue queue;
    cl_kernel k_moments, k_moments_t, k_depth, k_constraints, k_constraints_dense, k_given_t,
        k_evidence, k_lagrange;
    /* the field bound for one call (zero copy, CL_MEM_USE_HOST_PTR); the
     * buffers below live as long as the plan */
    fm_field field;
    cl_mem dummy_mask, partial, coef, xt, xs, yt, ys;
    double *partial_host; /* scratch for the per-row partial sums of any pass */
    size_t partial_doubles;
    size_t max_batch;     /* fields per batched moments launch */
    fm_moments *batch_moments; /* max_batch finished sums of one launch */
    int32_t rows_per_item, moment_items; /* moments pass: rows per work-item, items */
    /* robust estimation (robust.c, auto.c), made on first use (fm__robust_prepare) */
    cl_mem res, wts;
    cl_mem sel, sel_counts; /* the IRLS pass's median bracket: |r| in it, 3 counts */
    cl_kernel k_residuals, k_weights, k_moments_w, k_irls;
    float *res_host, *sample;
    uint8_t *inliers;
    /* the tile moments of the least-median starts (fm__tiles_create, robust.c):
     * FM_TILES^2 tiles at most, made with the robust buffers */
    fm_moments *tile_tm;
    char *tile_prep;  /* FM_REGION_BYTES (= fm__general_region_size()) a tile */
    double *tile_err;
    int *tile_usable;
    /* the coarse direction search of fm__general_fit (sphere.c): a lattice of
     * up to FM_LATTICE_MAX_GRID directions, made by fm_plan_create */
    struct fm_lattice_point *lattice;
    double scale_floor; /* fm__robust_scale's floor for the bound field (fm__set_scale_floor) */
    /* covariance (covariance.c, kernels/covariance.cl): the residual image
     * of the Jacobian pass (float per pixel, NaN = unused) for the
     * correlation pass, and the per-constraint tau_j of the constraint pass
     * (float4 per grid centre: tau, 1 = valid / 0) with their host copy and
     * per-constraint scratch (residual, weight, selection) */
    cl_kernel k_jacobian, k_gn_sums, k_lagcorr; /* k_gn_sums: fm_jacobian's Gauss-Newton form */
    cl_mem cov_res, taus;
    float *tau_host, *con_r, *con_w, *con_sel;
    uint8_t *con_keep; /* robust subspace: the constraints the Tukey pass kept */
    /* each constraint's noise matrix at its centre (subspace.c con_noise:
     * entries 00 02 11 12 22 of eq. 7 for one pixel), filled on first use */
    double *con_noise;
    int con_noise_ready;
    int32_t cov_row_step; /* fm_jacobian: the sums from every n-th row */
    int32_t lag_row_step; /* fm_lagcorr: every n-th row */
    /* subspace constraint grid ([EB] section 2.2) */
    int32_t k, spacing, ncx, ncy, x0, y0;
    double coef_mu[2];  /* sum c^2 dx, sum c^2 dy (pixels) */
    double coef_mu2[2]; /* sum c^2 dx^2, sum c^2 dy^2 */
    int32_t width, height;
    fm_camera camera;
    fm_cam_args cam_args;
    fm_options options;
};

/* Bind the caller's flow (and mask) as plan->field for the passes of one
 * call, without a copy; fm__plan_unbind waits for the device and releases
 * them. */
fm_status fm__plan_bind(fm_plan *plan, const float *flow, const uint8_t *mask);
/* the same for a block of several fields: nfloats of flow, nbytes of mask */
fm_status fm__plan_bind_range(fm_plan *plan, const float *flow, size_t nfloats,
                              const uint8_t *mask, size_t nbytes_mask);
void fm__plan_unbind(fm_plan *plan);
/* The plan's robust buffers and kernels (res, wts, sel, sel_counts,
 * res_host, sample, inliers, the tile scratch, k_residuals, k_weights,
 * k_moments_w, k_irls): made on
 * the first robust call, kept until fm_plan_destroy (fm__robust_release).
 * Returns at once when they exist. */
fm_status fm__robust_prepare(fm_plan *plan);
void fm__robust_release(fm_plan *plan);
/* masks.c: the subspace constraint masks and grid ([EB] eq. 2) into the
 * plan (p->coef, coef_mu, x0, y0), once, by fm_plan_create */
fm_status fm__plan_init_subspace(fm_plan *plan);
/* The kernel launches themselves (moments, given T, constraints, robust,
 * covariance, depth) are in passes.c, declared in passes.h. */

/* ---- small dense linear algebra on the host (solve.c) ----------------- */
/* Symmetric 3x3 from the packed order (11, 22, 33, 12, 23, 13). */
void fm__sym3_unpack(const double packed[6], double a[9]);
/* Eigen-decomposition of a symmetric 3x3 (row-major) matrix, ascending
 * eigenvalues, eigenvectors as columns of vecs (row-major). */
fm_status fm__sym3_eigen(const double a[9], double vals[3], double vecs[9]);
/* LAPACKE_dsyev(LAPACK_ROW_MAJOR, 'V', 'U', n, a, n, w) (the same info and
 * results, bit for bit) without allocating, for n <= 8 */
int fm__dsyev_rows(int n, double *a, double *w);
/* Solve the 3x3 system a x = b. */
fm_status fm__solve3(const double a[9], const double b[3], double x[3]);
double fm__condition(const double vals[3]);

/* ---- order statistics (select.c) --------------------------------------- */
/* the k-th smallest of a[0..n-1], n > 0, no NaN (reorders a; the value of
 * a[k] after a full sort: radix steps, then Hoare's selection) */
float fm__select_kth(float *a, size_t n, size_t k);
/* the median ((nvalid / 2)-th smallest) of |r| over the nvalid entries of
 * r[0..n-1] that are not NaN, 0 when none; scratch holds n floats */
float fm__median_abs(const float *r, size_t n, float *scratch, size_t *nvalid);

/* ---- minimisers of the direction searches (sphere.c) ------------------ */
/* pure host arithmetic, no plan, no allocation; reentrant */
void fm__unit3(double v[3]);
/* an objective of a unit direction T (E = HUGE_VAL where undefined) */
typedef fm_status (*fm_sphere_fn)(void *ctx, const double T[3], double *E);
/* Newton's method on the unit sphere from T (tangent-plane coordinates,
 * central differences, backtracking; Levenberg where the Hessian is not
 * positive definite): at most max_iter steps; adds its evaluations to
 * *evals; *converged = 1 when the step fell below 1e-10 rad. An error of f
 * is returned as is. */
fm_status fm__sphere_newton(fm_sphere_fn f, void *ctx, double T[3], int max_iter, double *E_out,
                            int *evals, int *converged);
/* The coarse search: direction i of a Fibonacci lattice of `grid`
 * directions over the hemisphere z > 0 (E(T) = E(-T)), then (i >= grid)
 * the equator in fm__lattice_neq(grid) steps. */
typedef struct fm_lattice_point {
    double E;
    int i;
} fm_lattice_point;
#define FM_LATTICE_MAX_GRID 2000 /* the largest grid used (bh-general); p->lattice's size */
#define FM_LATTICE_MAX_STARTS 12
int fm__lattice_neq(int grid);
void fm__lattice_dir(int i, int grid, int neq, double P[3]);
/* f at every lattice direction (pts: scratch of grid + fm__lattice_neq(grid)
 * points, the plan's p->lattice), then the lowest ones at least 10 degrees
 * apart (up to sign), up to grid / 160 of them (1..FM_LATTICE_MAX_STARTS),
 * lowest first; *nstarts = 0 when E is finite nowhere; *evals = the
 * lattice's size. */
fm_status fm__lattice_starts(fm_sphere_fn f, void *ctx, int grid, fm_lattice_point *pts,
                             double starts[FM_LATTICE_MAX_STARTS][3], int *nstarts, int *evals);
/* Brent's minimiser of f on [a, b] from x (f(x) = fx), golden sections with
 * parabolic steps, to |dx| < 1e-9 + 1e-10 |x| (*converged = 1) or max_iter
 * steps; adds its evaluations to *evals. */
typedef fm_status (*fm_line_fn)(void *ctx, double x, double *f);
fm_status fm__brent(fm_line_fn f, void *ctx, double a, double b, double x, double fx,
                    int max_iter, double *x_out, int *evals, int *converged);

/* ---- estimators ---------------------------------------------------------- */
/* methods.c (the method table, methods.h): the model a fixed method assumes */
fm_model fm__method_model(fm_method m);
/* bh.c: solved from the moments alone */
fm_status fm__bh_translation(const fm_moments *m, fm_motion *out);
fm_status fm__bh_rotation(const fm_moments *m, fm_motion *out);
/* M and n of [BH] eq. 66-68 from the moments (M Omega = n, eq. 69) */
void fm__rotation_normal(const fm_moments *m, double M[9], double n[3]);
fm_status fm__bh_translation_wz(const fm_moments *m, fm_motion *out);
fm_status fm__bh_translation_uv(const fm_moments *m, fm_motion *out);
/* sum over valid pixels of (A T) . (u - B Omega): positive for the sign of T
 * that gives positive depth ([BH] eq. 34 / 73 summed over the image) */
double fm__depth_sign_sum(const fm_moments *m, const double T[3], const double omega[3]);
/* set out->T = +-T (unit) by the depth sign; flags SIGN_UNCERTAIN on a tie */
void fm__orient(const fm_moments *m, const double T[3], fm_motion *out);
/* [BH] section 3.4: the average of the per-point Lagrange solutions (one
 * pass over the bound field, fm__pass_lagrange) */
fm_status fm__bh_lagrange(fm_plan *plan, const fm_moments *m, fm_motion *out);

/* robust.c: the pieces of robust estimation, shared with auto.c. They use
 * the plan's robust buffers (fm__robust_prepare, plan.c, makes them on first
 * use): p->res / p->res_host the residuals, p->wts the weights, p->sample
 * scratch. */
double fm__loss_constant(fm_robust loss);
/* residual modes of kernels/robust.cl (fm_residuals) */
#define FM_RES_FLOW 1           /* |u - B Omega| (rotation, no motion) */
#define FM_RES_DEPTH_POSITIVE 2 /* across A T, NaN where the depth is not positive */
#define FM_RES_INVERSE_DEPTH 4  /* 1/Z of [EB] eq. 15 */
#define FM_LOSS_HARD 4          /* fm_weights: 1 where |r| < cs, else 0 */
int fm__residual_mode(fm_model model);
/* the median of 1/Z ([EB] eq. 15) at (T, Omega) over the pixels of positive
 * depth, or (magnitude) of |1/Z| over every pixel; 0 when there is none.
 * Uses p->res / p->res_host and p->sample. */
fm_status fm__median_inverse_depth(fm_plan *plan, const double T[3], const double omega[3],
                                   int magnitude, double *med);
/* the disc about the focus of expansion left out of the ML_2 fits (bh-ml2,
 * auto): its bound on |A T|^2 for noise sigma (normalised) at (T, Omega);
 * the disc at T marked in img (npix floats, or NULL to count only), the
 * number of its pixels returned */
#define FM_FOCUS_K 4.0
fm_status fm__focus_bound(fm_plan *plan, const double T[3], const double omega[3], double sigma,
                          double *amin2);
/* the same bound with sigma the MAD scale of the ML_2 residual at (T,
 * Omega) (bh-ml2, subspace-optimized; the robust buffers made at once) */
fm_status fm__focus_bound_ml2(fm_plan *plan, const fm_moments *m, const double T[3],
                              const double omega[3], double *amin2);
#define FM_FOCUS_WEIGHTS 0 /* img: 0 in the disc, 1 elsewhere */
#define FM_FOCUS_NAN 1     /* img: NaN in the disc (no residual), the rest as it was */
size_t fm__focus_mark(const fm_plan *plan, const double T[3], double amin2, float *img, int how);
/* residuals of (T, Omega) into p->res and p->res_host (NaN: no residual) */
fm_status fm__residuals(fm_plan *plan, const double T[3], const double omega[3], int mode);
/* sigma from p->res_host (1.4826 MAD; the Rayleigh median for FM_RES_FLOW),
 * at least plan->scale_floor */
double fm__robust_scale(fm_plan *plan, int mode, size_t *nvalid);
/* the scale floor for the field whose plain moments are m: 32 FLT_EPSILON
 * times its rms flow (normalised units), the float32 rounding of the flow
 * and of the residual kernel's arithmetic with a wide margin */
void fm__set_scale_floor(fm_plan *plan, const fm_moments *m);
/* weights of p->res into p->wts: loss FM_ROBUST_* or FM_LOSS_HARD, cs = c sigma */
fm_status fm__weights(fm_plan *plan, int loss, double cs);
/* p->wts into dst (width x height floats) */
fm_status fm__read_weights(fm_plan *plan, float *dst);
/* host weights src (a float per pixel) into the device buffer dst */
fm_status fm__write_weights(fm_plan *plan, cl_mem dst, const float *src);
/* every sum of the bound field weighted by p->wts */
fm_status fm__weighted_moments(fm_plan *plan, fm_moments *out);
/* tile moments of the bound field for the least-median starts */
typedef struct fm_tiles {
    int nt, nu;          /* tiles, tiles with >= 16 valid pixels (usable[0..nu-1]) */
    fm_moments *tm;
    char *prep;          /* fm__general_region_prepare of each tile */
    double *err;
    int *usable;
} fm_tiles;
#define FM_TILES 16 /* tiles per side, at most */
/* the tiles' arrays are the plan's (tile_tm, ...: made once with the
 * robust buffers, fm__robust_prepare); one fm_tiles at a time per plan */
fm_status fm__tiles_create(fm_plan *plan, fm_tiles *t);
/* forgets t (the arrays stay the plan's) */
void fm__tiles_free(fm_tiles *t);
/* a robust fit of one model */
typedef struct fm_rfit {
    fm_model model;
    double T[3], omega[3]; /* T = 0 for rotation; omega = 0 for translation */
    double scale;          /* final robust residual scale (normalised, per component) */
    double E;              /* the model's objective at the weights (ML_ab / eq. 63) */
    fm_moments mw;         /* moments weighted by the final weights */
    int evals, conv, iterations, irls_conv;
} fm_rfit;
/* inliers (weight >= 0.5 and mask) and their weights (wbuf) by the loss on
 * the residuals across A T of (T, Omega); binds and unbinds the field */
fm_status fm__robust_reselect(fm_plan *plan, const float *flow, const uint8_t *mask,
                              fm_robust loss, const double T[3], const double omega[3],
                              uint8_t *inliers, float *wbuf);
/* least median of squares over the tiles (or, with start_given, from
 * fit->T, fit->omega), then IRLS with `loss`, at most max_it iterations,
 * until T moves by less than tol rad (Omega by less than tol relative); the
 * final weights are left in p->wts. all: the field's plain moments (a start
 * when the tiles are too few). */
fm_status fm__robust_fit(fm_plan *plan, const fm_tiles *t, const fm_moments *all,
                         fm_model model, fm_robust loss, int start_given, int max_it,
                         double tol, fm_rfit *fit);

/* auto.c: FM_METHOD_AUTO. fm__auto runs on the field bound to the plan (its
 * moments m); weights_out (NULL or width*height floats) receives the final
 * weights (the public path that binds the field: estimate.c). */
fm_status fm__auto(fm_plan *plan, const fm_moments *m, fm_motion *out, float *weights_out);

/* covariance.c: first-order covariance of an estimate (see the README's
 * "Covariance"). The objective whose minimiser the estimate is: */
typedef enum {
    FM_OBJ_ML2 = 0,             /* [BH] ML_2 / [EB] eq. 14: e = n . (u - B Omega), 5 params */
    FM_OBJ_ML2_TRANSLATION = 1, /* the same with Omega fixed at 0, T only */
    FM_OBJ_MLAB = 2,            /* [BH] eq. 72-74: e = (A T) x (u - B Omega) */
    FM_OBJ_MLAB_TRANSLATION = 3, /* e = (A T) x u ([BH] eq. 37), T only */
    FM_OBJ_ROTATION = 4,        /* [BH] eq. 63: r = u - B Omega (2-D), Omega only */
    FM_OBJ_ML2_OMEGA = 5        /* ML_2 with T given (fm_plan_rotation_given): Omega only */
} fm_objective;
/* Fill out->cov, tangent, T_sigma_deg, sigma_px and kappa for out->T /
 * out->omega under objective obj on the field bound to the plan (call it
 * while the field is bound, after the estimate); weights: a device buffer of
 * per-pixel weights (float, height*width; NULL = every valid pixel weight 1).
 * One Jacobian pass and one correlation pass; allocates nothing. */
fm_status fm__covariance(fm_plan *p, fm_objective obj, cl_mem weights, fm_motion *out);
/* The covariance an estimate reports: fm__covariance, or, when the plan's
 * option covariance is 0, cov, T_sigma_deg, sigma_px and kappa set to NaN
 * (not computed) and no pass run. */
fm_status fm__report_covariance(fm_plan *p, fm_objective obj, cl_mem weights, fm_motion *out);
void fm__covariance_skipped(fm_motion *out);
/* The raw sums of one Jacobian pass (unpacked 5 x 5 H = sum w J J^T with
 * the flow noise's own share of its T block removed, S = sum w^2 e^2 J J^T)
 * and the residual-correlation inflation kappa. */
typedef struct {
    double n, sw, se2, sepx, H[25], S[25];
    double along; /* sum w (flow along A T)^2 / |A T|^2, normalised */
    double g[5];  /* sum w e J: the objective's gradient / 2 */
    double N[3];  /* the noise's share of H_TT (11, 12, 22), removed from H */
    int weak;     /* along <= 4 x across (sepx / (fx fy)): T undetermined */
} fm_jac_sums;
fm_status fm__jacobian_sums(fm_plan *p, fm_objective obj, const double T[3],
                            const double omega[3], cl_mem weights, fm_jac_sums *js,
                            double *kappa);
/* The T block V (2 x 2) of the covariance of the difference of two
 * M-estimates of one objective from the sums of three Jacobian passes at
 * one (T, Omega): weights w_a (bread factor ha), w_b (hb) and sqrt(w_a w_b)
 * (covariance.c). Returns 0 where a bread is singular. */
int fm__covariance_difference(const fm_jac_sums *ja, double ha, const fm_jac_sums *jb,
                              double hb, const fm_jac_sums *jx, double kappa, int translation,
                              double V[4]);
/* The first-order noise bias b of an ML_ab estimate (covariance.c), with
 * the terms auto's choice of refinement reuses: Q T, Q e_k, T^T Q T, the
 * Schur complement Hs (2 x 2) and its determinant. */
typedef struct {
    double QT[3], QE[2][3], TQT, Hs[4], det, b[2];
} fm_mlab_bias;
int fm__mlab_bias(const fm_jac_sums *js, int general, const double geom[4], const double T[3],
                  const double e1[3], const double e2[3], double s2, fm_mlab_bias *mb);
/* bh-general's covariance (FM_OBJ_MLAB, weights or NULL, m the moments of
 * the same weights) with b b^T added to its T block (the option
 * covariance as fm__report_covariance) */
fm_status fm__covariance_mlab(fm_plan *p, const fm_moments *m, cl_mem weights, fm_motion *out);
/* One Gauss-Newton step of the (weighted) objective obj (FM_OBJ_ML2, or
 * FM_OBJ_ML2_TRANSLATION: T only, step[2..4] = 0) from (T, Omega) on the
 * bound field: step = -(sum w J J^T)^-1 sum w e J over (t1, t2, Omega) in
 * T's tangent basis (fm__tangent_basis). row_step 0: the covariance's
 * sampled rows and pixels (a start); n >= 1: every n-th row (as the given-T
 * pass with that row step) and every pixel (a minimisation to precision). g_t (or NULL): the gradient's T part, sum w e J_t; hi_tt (or
 * NULL): the T block of H^-1, the inverse of the Gauss-Newton matrix of E
 * after the best Omega. *ok = 0 (nothing written) when H is singular. One
 * Jacobian pass. */
fm_status fm__gauss_newton_step(fm_plan *p, fm_objective obj, int row_step, const double T[3],
                                const double omega[3], cl_mem weights, double step[5],
                                double g_t[2], double hi_tt[4], int *ok);
/* As fm__covariance with FM_OBJ_ML2 (the Omega of [EB] eq. 14 for out->T),
 * but with the T block given (Ctt, 2 x 2 in out->tangent's basis, already
 * inflated; NULL or not finite: T undetermined): Omega's covariance is its
 * own given T plus G Ctt G^T, G = dOmega/dT = -H_OO^-1 H_OT. kappa_t is
 * reported in out->kappa. For the subspace methods. */
fm_status fm__covariance_given_t_block(fm_plan *p, cl_mem weights, const double Ctt[4],
                                       double kappa_t, fm_motion *out);
/* subspace-optimized ([EB] 2.7): T minimises ML_2 on the circle of the plane
 * whose normal is v3 (D's largest eigenvector). Its error is the in-plane
 * one of that 1-D ML_2 minimisation (with Omega), plus the plane's tilt o
 * along v3, of variance var_o (from the constraints, subspace.c), which
 * also moves phi and Omega by -H_PP^-1 H_Po o. Fills out->cov and the rest
 * as fm__covariance. */
fm_status fm__covariance_in_plane(fm_plan *p, const double v3[3], double var_o, cl_mem wts,
                                  fm_motion *out);
/* e1, e2 of the tangent plane of unit T: a = the axis of T's smallest
 * |component|, e1 = unit(T x a), e2 = T x e1 (flowmotion.analysis.tangent_basis) */
void fm__tangent_basis(const double T[3], double e1[3], double e2[3]);
/* kappa = (1 + 2 sum_k rho_x(k)) (1 + 2 sum_k rho_y(k)) from the lag sums
 * (FM_NLAGROW doubles, layout of fm_lagcorr); lags: spacing in units of the
 * grid (1 for pixels) is irrelevant, the window is by the first lag whose
 * correlation is below 2 / sqrt(pairs). */
double fm__kappa_from_lags(const double sums[FM_NLAGROW]);
/* the same lag sums on the host, of a w x h grid (row-major, NaN = missing);
 * grids of more than 2 FM_COV_PIXELS from every n-th row (covariance.c) */
void fm__lag_sums_host(const float *grid, int w, int h, double sums[FM_NLAGROW]);

/* subspace.c: [EB] constraint methods */
fm_status fm__subspace(fm_plan *plan, fm_method method, const fm_moments *m, fm_motion *out);
/* Robust subspace estimate (item 4 of issue 11): from the better of T0 (the
 * robust general fit's T) and a least-median search over pairs of
 * constraints, the constraint vectors of the field (with the caller's mask)
 * are reweighted by the M-estimator weight of their normalised residual
 * tau_j . T / sqrt(T^T M_j T) (a Tukey pass first, whose rejections stand,
 * for Cauchy and Huber), iterating the method's estimator. The pixel-level
 * parts (Omega, the optimized search, the covariance) use the pixels of the
 * kept constraints: inliers (height*width bytes: in, the robust general
 * fit's pixel verdict; out, the pixels used) and weights (NULL or
 * height*width floats: 1 / 0 for them). Binds the field itself. */
fm_status fm__subspace_robust(fm_plan *plan, fm_method method, const float *flow,
                              const uint8_t *mask, uint8_t *inliers, float *weights,
                              fm_robust loss, const double T0[3], fm_motion *out);

/* A translation T given by the caller (fm_plan_rotation_given,
 * fm_plan_depth) is normalised in double: |T|^2 must be a normal number. */
#define FM_T_NORM_MIN 1e-150
#define FM_T_NORM_MAX 1e150

/* given_t.c: the given-T solve ([EB] eq. 14) and what is built on it */
/* the residual after the best Omega for direction T: one given-T pass over
 * the bound field (ml2 = 1: w = 1/|AT|^2, [EB] eq. 14), every pixel */
fm_status fm__given_t(fm_plan *plan, const double T[3], int ml2, double *E, double omega[3],
                      double *n_used, double H[9]);
/* the same over every row_step-th row with per-pixel weights wts (NULL:
 * none; auto passes its p->wts), Omega solved (solve_omega) or 0, and the
 * noise correction of auto: w = 1/(|A T|^2 + c2), E minus s2 sum w |A T|^2
 * (kernels/given_t.cl); wsum = the sum of the pixel weights */
fm_status fm__given_t_ex(fm_plan *plan, const double T[3], int ml2, int solve_omega, double c2,
                         double s2, int row_step, cl_mem wts, double *E, double omega[3],
                         double *wsum, double H[9]);
/* the row step of the coarse phases (ML_2, [EB] 2.7): every n-th row, >= 32 rows, n <= 8 */
int fm__given_t_coarse_step(const fm_plan *plan);
/* the translation-evidence test alone for out->T, out->omega on the bound
 * field weighted by wts (NULL: none) (sets the flag) */
fm_status fm__check_translation(fm_plan *plan, cl_mem wts, fm_motion *out);
/* finish a T-only estimate: Omega by eq. 14 and the ML_2 residual, with
 * the pixel weights wts (NULL: none) */
fm_status fm__finish_with_rotation(fm_plan *plan, const fm_moments *m, cl_mem wts,
                                   fm_motion *out);

/* general.c: [BH] section 5 (ML_ab, eq. 72-75) and the ML_2 refinement */
/* ML_2 refinement from T with the same options and weights wts (Newton on
 * the sphere); phases 0: on the full field; 1: on every n-th row, then the
 * full field; 2: on every n-th row only (a cheap approximation) */
fm_status fm__ml2_refine(fm_plan *plan, cl_mem wts, int solve_omega, double c2, double s2,
                         int phases, double T[3], double *E, int *evals, int *conv);
/* ML_2 from T on the bound field (unweighted, on the coarse phases' every
 * n-th row only), then Omega by eq. 14 for the result on the same rows: the
 * pixel selection rounds of the robust bh-ml2 (estimate.c) */
fm_status fm__ml2_from(fm_plan *plan, double T[3], double omega[3], int *evals);
/* the same with the row step of the coarse phases given (fm__ml2_refine:
 * fm__given_t_coarse_step) */
fm_status fm__ml2_refine_step(fm_plan *plan, cl_mem wts, int solve_omega, double c2, double s2,
                              int phases, int coarse_step, double T[3], double *E, int *evals,
                              int *conv);
/* the best ML_ab direction more than 20 degrees from +-T (1 if found) */
int fm__general_second(const fm_moments *m, const double T[3], int max_iter, double T2[3],
                       double *E2);

fm_status fm__bh_general(fm_plan *plan, const fm_moments *m, fm_motion *out);
/* [BH] section 5 from moments: the best T (hemisphere search of `grid`
 * directions then Newton, or Newton from T_start) and its Omega. lattice:
 * scratch for the search (the plan's p->lattice; grid <= FM_LATTICE_MAX_GRID;
 * unused with T_start). */
fm_status fm__general_fit(const fm_moments *m, int grid, const double *T_start, int max_iter,
                          fm_lattice_point *lattice, double T[3], double omega[3], double *E,
                          int *evals, int *converged);
fm_status fm__general_finish(const fm_moments *m, const double T[3], const double w[3], double E,
                             int evals, int conv, fm_motion *out);
/* the objective of one region (tile) for given T, Omega, from its moments
 * prepared into a buffer of fm__general_region_size() bytes: G, sum q_c
 * K_ad and sum K_ac K_bd (9 + 27 + 81 doubles; general.c asserts it), a
 * constant so that the plan sizes its tile scratch without calling up */
#define FM_REGION_BYTES ((9 + 27 + 81) * sizeof(double))
size_t fm__general_region_size(void);
void fm__general_region_prepare(const fm_moments *m, void *buf);
double fm__general_region_error(const void *buf, const double T[3], const double w[3]);
fm_status fm__bh_ml2(fm_plan *plan, const fm_moments *m, fm_motion *out);

/* subspace_optimized.c: [EB] section 2.7, T on the circle of v1, v2 (eq. 16) */
/* (*fw: p->wts when the ML_2 search left out the disc about the focus of
 * expansion, whose 0/1 weights it then holds for the covariance; else NULL) */
fm_status fm__optimize_phi(fm_plan *plan, const fm_moments *m, const double v1[3],
                           const double v2[3], fm_motion *out, cl_mem *fw);

/* Index of the monomial x^i y^j (i + j <= 4) in fm_moments.geom and, for
 * i + j <= 3, in flow_u / flow_v (graded order). */
static inline int fm__mono(int i, int j)
{
    const int deg = i + j;
    return deg * (deg + 1) / 2 + j;
}

#endif
