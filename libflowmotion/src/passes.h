/* passes.h - the device passes of the estimators (passes.c): every kernel
 * launch of the motion library (the Horn-Schunck plans of flow_hs.c keep
 * their own, see docs/redesign.md). Each pass takes what it reads
 * explicitly (the field, a weight buffer, a row step, T, Omega, ...) and
 * returns its finished sums; nothing of a pass's input is read from state
 * toggled on the plan. The plan supplies only what it owns for its whole
 * life: the queue, the kernel objects, the geometry (shape, camera,
 * coordinate tables, constraint grid) and the scratch of the per-row
 * partials (p->partial, p->partial_host), which every pass overwrites.
 *
 * Threading: a plan is used by one thread at a time (flowmotion.h); the
 * passes are synchronous (each returns after its read-back). Ownership:
 * no pass allocates or frees anything; the cl_mem arguments stay the
 * caller's. Nothing here is part of the API. */
#ifndef FM_PASSES_H
#define FM_PASSES_H

#include "internal.h"

/* ---- kernel arguments ----------------------------------------------------- */
/* One kernel argument: its size and where its value is. */
typedef struct {
    size_t size;
    const void *value;
} fm_karg;
/* the argument whose value is the lvalue x (its type fixes the size: use
 * the cl_ type the kernel declares) */
#define FM_KARG(x) ((fm_karg){sizeof(x), &(x)})
/* Set arguments first, first + 1, ... of k from args[0..n-1]; the first
 * failing OpenCL code, or CL_SUCCESS. */
cl_int fm__set_args(cl_kernel k, cl_uint first, const fm_karg *args, size_t n);
#define FM_SET_ARGS(k, first, ...)                                                            \
    fm__set_args((k), (first), (const fm_karg[]){__VA_ARGS__},                               \
                 sizeof((const fm_karg[]){__VA_ARGS__}) / sizeof(fm_karg))

/* ---- the moments pass (kernels/moments.cl) -------------------------------- */
/* The moments of field f into *out; full = 0 computes only n, G and the sums
 * of the depth sign (the translation-only methods). */
fm_status fm__pass_moments(fm_plan *p, const fm_field *f, int full, fm_moments *out);
/* Batched form: one launch over nfields fields of the block f (strides in
 * floats and bytes; the mask stride is ignored without a mask), then
 * fm__pass_moments_of(p, i, out) finishes the sums of field i from the
 * partials (valid until the next pass). */
fm_status fm__pass_moments_batch(fm_plan *p, const fm_field *f, int full, size_t nfields,
                                 size_t field_stride, size_t mask_stride);
void fm__pass_moments_of(const fm_plan *p, size_t field, fm_moments *out);
/* the 41 raw sums of a moments kernel -> normalised fm_moments */
void fm__scale_sums(const fm_plan *p, const double *sum, fm_moments *out);
/* Every sum of f weighted by wts (float per pixel, height * width). */
fm_status fm__pass_weighted_moments(fm_plan *p, const fm_field *f, cl_mem wts, fm_moments *out);
/* Unweighted moments of f over ntx column tiles of tile_w pixels: returns
 * the per-(row, tile) raw sums (row-major, FM_NMOM doubles each) in the
 * plan's scratch, valid until the next pass. */
fm_status fm__pass_tile_moments(fm_plan *p, const fm_field *f, int ntx, int tile_w,
                                const double **partials);

/* ---- given T (kernels/given_t.cl) ----------------------------------------- */
/* The FM_NGT sums of [EB] eq. 14 for direction T over every row_step-th row
 * of f: ml2 = 1 weights by 1 / (|A T|^2 + c2) ([BH] ML_2), wts NULL or per-
 * pixel weights (layout in kernels/given_t.cl). */
fm_status fm__pass_given_t(fm_plan *p, const fm_field *f, const double T[3], int ml2,
                           int row_step, cl_mem wts, double c2, double sum[FM_NGT]);
/* The FM_NEV sums of the translation-evidence test (fm_evidence) for
 * (T, Omega) over every row_step-th row, weighted by wts (or NULL). */
fm_status fm__pass_evidence(fm_plan *p, const fm_field *f, const double T[3],
                            const double omega[3], int row_step, cl_mem wts,
                            double sum[FM_NEV]);
/* The FM_NLG sums of [BH] section 3.4's per-point solutions for the scaled
 * adj(G) (packed 11 22 33 12 23 13). */
fm_status fm__pass_lagrange(fm_plan *p, const fm_field *f, const double adj[6],
                            double sum[FM_NLG]);

/* ---- robust (kernels/robust.cl) ------------------------------------------- */
/* Residuals of (T, Omega) in mode FM_RES_* (0: across A T) into res (float
 * per pixel, NaN: none) and its host copy res_host. */
fm_status fm__pass_residuals(fm_plan *p, const fm_field *f, const double T[3],
                             const double omega[3], int mode, cl_mem res, float *res_host);
/* M-estimator weights of res into wts: loss FM_ROBUST_* or FM_LOSS_HARD,
 * cs = c sigma (enqueued; the next pass's read-back waits for it). */
fm_status fm__pass_weights(fm_plan *p, cl_mem res, int loss, double cs, cl_mem wts);

/* One IRLS step (fm_irls): the residuals of (T, Omega) in mode into res,
 * their weights (loss, cs as fm__pass_weights) into wts and the weighted
 * moments (every sum when full, else the translation-only ones) into
 * *out. bracket non-NULL ({lo, hi}): also the counts of the |r| below lo,
 * in [lo, hi) and not NaN into count[0..2] and the |r| in [lo, hi) into
 * sel[0 .. count[1]) (any order; the caller reads them). */
fm_status fm__pass_irls(fm_plan *p, const fm_field *f, const double T[3], const double omega[3],
                        int mode, int loss, double cs, int full, cl_mem res, cl_mem wts,
                        const float bracket[2], cl_mem sel, cl_mem counts, int64_t count[3],
                        fm_moments *out);

/* ---- constraints (kernels/constraints.cl) --------------------------------- */
/* The FM_NCON sums of the constraint pass over the plan's grid ([EB] eq. 5;
 * the dense kernel when the spacing is 1), dithered with sigma_d
 * (normalised) from seed; write_tau: the per-constraint vectors into
 * p->taus and their host copy p->tau_host. */
fm_status fm__pass_constraints(fm_plan *p, const fm_field *f, double sigma_d, uint64_t seed,
                               int write_tau, double sum[FM_NCON]);

/* ---- covariance (kernels/covariance.cl) ----------------------------------- */
/* The FM_NCOV sums of the Jacobian pass (fm_jacobian) for objective kobj
 * at (T, Omega) in the tangent basis (e1, e2), weighted by wts (or NULL),
 * summed over every row_step-th row (the caller scales); writes the
 * residual image res. gn: a Gauss-Newton step's sums only (S zero, res not
 * written). *srows: the rows summed. */
fm_status fm__pass_jacobian(fm_plan *p, const fm_field *f, const double T[3],
                            const double omega[3], const double e1[3], const double e2[3],
                            int kobj, cl_mem wts, int row_step, double amin2, int gn,
                            cl_mem res, double sum[FM_NCOV], size_t *srows);
/* The FM_NLAGROW lag sums (fm_lagcorr) of the residual image res over every
 * row_step-th row. */
fm_status fm__pass_lagcorr(fm_plan *p, cl_mem res, int row_step, double sums[FM_NLAGROW]);

/* ---- depth (kernels/depth.cl) --------------------------------------------- */
/* The depth map of f for unit T and Omega into out (float per pixel,
 * enqueued; the caller maps or reads it). */
fm_status fm__pass_depth(fm_plan *p, const fm_field *f, const double Tunit[3],
                         const double omega[3], cl_mem out);

#endif
