/* methods.h - the method table and the core of an estimate (methods.c).
 * The table is static and read-only (any thread); the core runs on one
 * plan, used by one thread at a time, and allocates nothing. Nothing here is
 * part of the API. */
#ifndef FM_METHODS_H
#define FM_METHODS_H

#include "internal.h"

/* what a method needs (fm_method_info.needs) */
#define FM_NEEDS_FULL_MOMENTS 1u /* every sum of the moments pass, not just n, G, depth sign */
#define FM_NEEDS_CONSTRAINTS 2u  /* the [EB] constraint pass (subspace.c) */
#define FM_BATCHABLE 4u          /* solved from the moments: a chunk of fields shares one
                                    moments launch (fm_plan_estimate_batch) */
#define FM_ROBUST_IRLS_DIRECT 8u /* robust: the IRLS solution itself (final weights), not
                                    a re-run on the inliers (fm_plan_estimate_robust,
                                    estimate.c: finished per model) */
#define FM_COV_NONE (-1)         /* cov_objective: the solve fills its own covariance */

/* One method's solve: from the moments m of the field bound to the plan
 * (further passes run on plan->field); fills out (cleared by the caller). */
typedef fm_status (*fm_solve_fn)(fm_plan *plan, fm_method id, const fm_moments *m,
                                 fm_motion *out);

typedef struct {
    fm_method id;
    const char *name;  /* fm_method_name */
    fm_model model;    /* the model the method assumes (auto: NONE until it chooses) */
    unsigned needs;    /* FM_NEEDS_* | FM_BATCHABLE | FM_ROBUST_IRLS_DIRECT */
    fm_solve_fn solve;
    int cov_objective; /* fm_objective of the covariance after the solve, or FM_COV_NONE */
} fm_method_info;

/* the entry of a method id, NULL for an unknown one */
const fm_method_info *fm__method_info(fm_method method);

/* The core of fm_plan_estimate for a field already bound, whose moments
 * (full when the method needs them) are m: the solve, then the covariance
 * of the method's objective; on failure out holds only method, model and
 * n_valid. */
fm_status fm__estimate_core(fm_plan *plan, const fm_method_info *mi, const fm_moments *m,
                            fm_motion *out);
/* Bind (flow, mask), run the moments pass and fm__estimate_core, unbind.
 * The caller has checked the arguments and the fork. */
fm_status fm__estimate_field(fm_plan *plan, const fm_method_info *mi, const float *flow,
                             const uint8_t *mask, fm_motion *out);

#endif
