/* estimate.c - the public estimate entry points: one field
 * (fm_plan_estimate), batches, robust (fm_plan_estimate_robust), rotation
 * for a given T (fm_plan_rotation_given); the method table and the core they call
 * are in methods.c. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "methods.h"
#include "passes.h"

static fm_status check_method(fm_method method, const char *fn, const fm_method_info **mi)
{
    if (!(*mi = fm__method_info(method)))
        return fm__fail(FM_ERR_UNKNOWN_METHOD, "%s: unknown method id %d", fn, (int)method);
    return FM_OK;
}

fm_status fm_plan_estimate(fm_plan *plan, fm_method method, const float *flow,
                           const uint8_t *mask, fm_motion *out)
{
    if (!plan || !flow || !out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_plan_estimate: %s is NULL",
                        !plan ? "plan" : !flow ? "flow" : "out");
    const fm_method_info *mi;
    fm_status s = check_method(method, "fm_plan_estimate", &mi);
    if (s == FM_OK)
        s = fm__check_fork("fm_plan_estimate");
    if (s != FM_OK)
        return s;
    return fm__estimate_field(plan, mi, flow, mask, out);
}

/* The bytes of a block of `count` items `stride` elements apart, each of
 * `item` elements of `elem` bytes, starting at `base`: 1 and *bytes if such a
 * block can exist in memory (at most PTRDIFF_MAX bytes, not past the end of
 * the address space), else 0. Every product is checked before it is formed. */
static int block_bytes(const void *base, size_t count, size_t stride, size_t item, size_t elem,
                       size_t *bytes)
{
    size_t n = item; /* elements: (count - 1) * stride + item */
    if (count > 1) {
        if (stride > (SIZE_MAX - item) / (count - 1))
            return 0;
        n += (count - 1) * stride;
    }
    if (n > (size_t)PTRDIFF_MAX / elem)
        return 0;
    *bytes = n * elem;
    return (uintptr_t)base <= UINTPTR_MAX - *bytes;
}

fm_status fm_plan_estimate_batch(fm_plan *plan, fm_method method, const float *flows,
                                 size_t count, size_t stride, const uint8_t *masks,
                                 size_t mask_stride, fm_motion *out, size_t *done)
{
    if (done)
        *done = 0;
    if (!plan || !flows || !out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_plan_estimate_batch: %s is NULL",
                        !plan ? "plan" : !flows ? "flows" : "out");
    const fm_method_info *mi;
    fm_status s = check_method(method, "fm_plan_estimate_batch", &mi);
    if (s == FM_OK)
        s = fm__check_fork("fm_plan_estimate_batch");
    if (s != FM_OK)
        return s;
    const size_t nf = (size_t)plan->width * plan->height * 2, nm = nf / 2;
    if (stride == 0)
        stride = nf;
    if (mask_stride == 0)
        mask_stride = nm;
    if (stride < nf || (masks && mask_stride < nm))
        return fm__fail(FM_ERR_SHAPE_MISMATCH,
                        "fm_plan_estimate_batch: stride %zu floats / mask stride %zu bytes are "
                        "smaller than one %d x %d field (%zu floats, %zu bytes)",
                        stride, mask_stride, (int)plan->width, (int)plan->height, nf, nm);
    /* the caller's blocks must be able to exist before any address in them
     * is formed: 2^62 + k floats apart, field 1 would wrap onto field 0 + k */
    size_t bytes;
    if (count > 0 && !block_bytes(flows, count, stride, nf, sizeof(float), &bytes))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "fm_plan_estimate_batch: %zu fields of %zu floats, %zu floats apart "
                        "(stride), cannot be in memory: the block would be larger than "
                        "PTRDIFF_MAX bytes or end past the top of the address space",
                        count, nf, stride);
    if (count > 0 && masks && !block_bytes(masks, count, mask_stride, nm, 1, &bytes))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "fm_plan_estimate_batch: %zu masks of %zu bytes, %zu bytes apart (mask "
                        "stride), cannot be in memory: the block would be larger than "
                        "PTRDIFF_MAX bytes or end past the top of the address space",
                        count, nm, mask_stride);
    if (count > 0 && !block_bytes(out, count, 1, 1, sizeof(fm_motion), &bytes))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "fm_plan_estimate_batch: %zu results of %zu bytes cannot be in memory",
                        count, sizeof(fm_motion));
    /* fields per chunk: each chunk's span is wrapped as one device buffer,
     * which must fit the device's largest allocation (one field always
     * does: fm_plan_create checked it) */
    size_t chunk = (mi->needs & FM_BATCHABLE) ? plan->max_batch : 1;
    const cl_ulong cap = plan->ctx->max_alloc;
    if (cap && chunk > 1) {
        const cl_ulong fit = 1 + (cap / sizeof(float) - nf) / stride;
        if (fit < chunk)
            chunk = (size_t)fit;
        if (masks) {
            const cl_ulong mfit = 1 + (cap - nm) / mask_stride;
            if (mfit < chunk)
                chunk = (size_t)mfit;
        }
    }
    const int full = (mi->needs & FM_NEEDS_FULL_MOMENTS) != 0;
    size_t i = 0;
    while (i < count) {
        /* moments-only methods: one launch for a chunk of fields; the others
         * need the field bound for their own passes, one at a time */
        const size_t n = count - i < chunk ? count - i : chunk;
        const float *f0 = flows + i * stride;
        const uint8_t *m0 = masks ? masks + i * mask_stride : NULL;
        s = fm__plan_bind_range(plan, f0, (n - 1) * stride + nf, m0,
                                masks ? (n - 1) * mask_stride + nm : 0);
        if (s == FM_OK)
            s = fm__pass_moments_batch(plan, &plan->field, full, n, stride, mask_stride);
        /* finish every field's sums first: solving may run further passes
         * (bh-general's translation check) through the same scratch buffer,
         * on the field itself, so each is bound on its own for its solve */
        for (size_t j = 0; s == FM_OK && j < n; ++j)
            fm__pass_moments_of(plan, j, &plan->batch_moments[j]);
        for (size_t j = 0; s == FM_OK && j < n; ++j) {
            if (n > 1)
                s = fm__plan_bind(plan, f0 + j * stride, m0 ? m0 + j * mask_stride : NULL);
            if (s == FM_OK)
                s = fm__estimate_core(plan, mi, &plan->batch_moments[j], out + i + j);
            if (s == FM_OK && done)
                *done = i + j + 1;
            if (s != FM_OK) {
                /* say which field stopped the batch; the earlier ones stand */
                char msg[512];
                snprintf(msg, sizeof msg, "%s", fm_last_error());
                fm__fail(s, "field %zu of the batch: %s", i + j, msg);
            }
        }
        fm__plan_unbind(plan);
        if (s != FM_OK)
            return s;
        i += n;
    }
    return FM_OK;
}

/* FM_METHOD_AUTO through fm_plan_estimate_robust: binds the field, runs the
 * moments and fm__auto (auto.c), which also returns its weights. */
static fm_status auto_estimate(fm_plan *p, const float *flow, const uint8_t *mask,
                               fm_motion *out, float *weights_out)
{
    fm_status s = fm__check_fork("fm_plan_estimate_robust");
    if (s != FM_OK)
        return s;
    memset(out, 0, sizeof *out);
    out->method = FM_METHOD_AUTO;
    if ((s = fm__plan_bind(p, flow, mask)) != FM_OK)
        return s;
    fm_moments m;
    s = fm__pass_moments(p, &p->field, 1, &m);
    if (s == FM_OK && m.n_valid == 0)
        s = fm__fail(FM_ERR_NO_VALID_PIXELS,
                     "no valid pixel among %d x %d: every pixel is masked out, NaN, infinite "
                     "or beyond 1e9 (the .flo unknown marker)", (int)p->width, (int)p->height);
    if (s == FM_OK) {
        out->n_valid = m.n_valid;
        s = fm__auto(p, &m, out, weights_out);
    }
    fm__plan_unbind(p);
    if (s != FM_OK) {
        memset(out, 0, sizeof *out);
        out->method = FM_METHOD_AUTO;
    }
    return s;
}

/* Robust estimation of every method (the pieces are robust.c's, see its
 * header for the scheme): the plain core for loss NONE, auto's own path,
 * else least median of squares + Tukey IRLS, then per the method's table
 * entry the IRLS solution itself, the constraint reweighting, or the core
 * re-run on the inliers. */
fm_status fm_plan_estimate_robust(fm_plan *p, fm_method method, const float *flow,
                                  const uint8_t *mask, fm_robust loss, fm_motion *out,
                                  float *weights_out)
{
    if (!p || !flow || !out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_plan_estimate_robust: %s is NULL",
                        !p ? "plan" : !flow ? "flow" : "out");
    if (loss != FM_ROBUST_NONE && loss != FM_ROBUST_CAUCHY && loss != FM_ROBUST_HUBER &&
        loss != FM_ROBUST_TUKEY)
        return fm__fail(FM_ERR_INVALID_ARGUMENT, "unknown robust loss %d", (int)loss);
    const fm_method_info *mi = fm__method_info(method);
    if (!mi)
        return fm__fail(FM_ERR_UNKNOWN_METHOD, "fm_plan_estimate_robust: unknown method id %d",
                        (int)method);
    if (method == FM_METHOD_AUTO) {
        if (loss != FM_ROBUST_NONE && loss != FM_ROBUST_TUKEY)
            return fm__fail(FM_ERR_INVALID_ARGUMENT,
                            "method auto is robust by construction (least median of squares, "
                            "then Tukey's biweight): pass FM_ROBUST_TUKEY or FM_ROBUST_NONE, "
                            "not loss %d", (int)loss);
        return auto_estimate(p, flow, mask, out, weights_out);
    }
    fm_status s;
    if (loss == FM_ROBUST_NONE) {
        /* the plain estimate: the core of fm_plan_estimate */
        if ((s = fm__check_fork("fm_plan_estimate_robust")) != FM_OK)
            return s;
        return fm__estimate_field(p, mi, flow, mask, out);
    }
    memset(out, 0, sizeof *out);
    out->method = method;
    out->model = mi->model;
    s = fm__check_fork("fm_plan_estimate_robust"); /* before any OpenCL call */
    if (s == FM_OK)
        s = fm__robust_prepare(p);
    if (s != FM_OK)
        return s;
    if ((s = fm__plan_bind(p, flow, mask)) != FM_OK)
        return s;
    const fm_model model = mi->model;
    const size_t npix = (size_t)p->width * p->height;
    fm_moments all;
    fm_tiles tiles;
    memset(&tiles, 0, sizeof tiles);
    fm_rfit fit;
    memset(&fit, 0, sizeof fit);
    s = fm__pass_moments(p, &p->field, 1, &all);
    if (s == FM_OK)
        fm__set_scale_floor(p, &all);
    if (s == FM_OK && all.n_valid == 0)
        s = fm__fail(FM_ERR_NO_VALID_PIXELS, "no valid pixel among %d x %d", (int)p->width,
                     (int)p->height);
    if (s == FM_OK && model == FM_MODEL_GENERAL && all.n_valid < 6)
        s = fm__fail(FM_ERR_TOO_FEW_CONSTRAINTS,
                     "%lld valid pixel(s): general motion needs at least 6",
                     (long long)all.n_valid);
    if (s == FM_OK)
        s = fm__tiles_create(p, &tiles);
    /* Tukey first (redescending: its weights reach zero, so a region moving
     * on its own drops out), from the least-median start */
    if (s == FM_OK)
        s = fm__robust_fit(p, &tiles, &all, model, FM_ROBUST_TUKEY, 0, 30, 1.4e-7, &fit);
    fm__tiles_free(&tiles);
    if (s == FM_OK && loss != FM_ROBUST_TUKEY) {
        /* Cauchy and Huber: the pixels Tukey rejected (weight 0) stay
         * rejected; the loss's own IRLS runs on the others from the Tukey
         * solution (Huber alone drifts back towards least squares when a
         * large region moves on its own; Cauchy's weights never reach 0) */
        s = fm__read_weights(p, p->sample);
        for (size_t i = 0; s == FM_OK && i < npix; ++i)
            p->inliers[i] = p->sample[i] > 0.f && (!mask || mask[i]);
        fm__plan_unbind(p);
        if (s == FM_OK)
            s = fm__plan_bind(p, flow, p->inliers);
        if (s == FM_OK)
            s = fm__robust_fit(p, NULL, &all, model, loss, 1, 30, 1.4e-7, &fit);
    }
    float *wbuf = weights_out ? weights_out : p->sample;
    if (s == FM_OK)
        s = fm__read_weights(p, wbuf);
    /* the methods whose robust estimate is the IRLS solution itself (the
     * table's FM_ROBUST_IRLS_DIRECT), finished per model; the others re-run
     * on the inliers or reweight their constraints */
    const int direct = (mi->needs & FM_ROBUST_IRLS_DIRECT) != 0;
    if (s == FM_OK && direct && model == FM_MODEL_GENERAL) {
        out->n_valid = all.n_valid;
        s = fm__general_finish(&fit.mw, fit.T, fit.omega, fit.E, fit.evals, fit.conv, out);
        if (s == FM_OK)
            s = fm__check_translation(p, NULL, out);
        /* the covariance of the weighted ML_ab fit, IRLS weights in H and S,
         * with its noise bias (fm__covariance_mlab) */
        if (s == FM_OK)
            s = fm__covariance_mlab(p, &fit.mw, p->wts, out);
        out->n_valid = all.n_valid;
        out->iterations = fit.iterations;
    } else if (s == FM_OK && direct && model == FM_MODEL_TRANSLATION) {
        /* [BH] 3.3 on the weighted moments: the IRLS solution itself */
        s = fm__bh_translation(&fit.mw, out);
        if (s == FM_OK)
            s = fm__report_covariance(p, (fm_objective)mi->cov_objective, p->wts, out);
        out->n_valid = all.n_valid;
        out->iterations = fit.iterations;
        if (fit.irls_conv)
            out->flags |= FM_FLAG_CONVERGED;
    } else if (s == FM_OK && direct && model == FM_MODEL_ROTATION) {
        s = fm__bh_rotation(&fit.mw, out);
        if (s == FM_OK)
            s = fm__report_covariance(p, (fm_objective)mi->cov_objective, p->wts, out);
        out->n_valid = all.n_valid;
        out->iterations = fit.iterations;
    } else if (s == FM_OK) {
        for (size_t i = 0; i < npix; ++i)
            p->inliers[i] = wbuf[i] >= 0.5f && (!mask || mask[i]);
        fm__plan_unbind(p);
        /* subspace methods reweight their constraint vectors from T
         * (subspace.c); the others run on the inliers */
        if (mi->needs & FM_NEEDS_CONSTRAINTS) {
            s = fm__subspace_robust(p, method, flow, mask, p->inliers, weights_out, loss, fit.T,
                                    out);
        } else if (model != FM_MODEL_GENERAL) {
            s = fm__estimate_field(p, mi, flow, p->inliers, out);
        } else {
            /* general motion (bh-ml2): ML_2 from the IRLS's T on its inliers
             * (every n-th row, fm__ml2_from), then the pixels again by its own
             * residuals (robust.c, fm__robust_reselect) and ML_2 again, until
             * T moves by less than 0.02 degrees (at most 4 reselections);
             * the estimate itself on the final pixels */
            double T[3] = {fit.T[0], fit.T[1], fit.T[2]};
            double w[3] = {fit.omega[0], fit.omega[1], fit.omega[2]};
            int evals = 0;
            for (int round = 0; s == FM_OK && round < 5; ++round) {
                const double T0[3] = {T[0], T[1], T[2]};
                if (round > 0 &&
                    (s = fm__robust_reselect(p, flow, mask, loss, T, w, p->inliers, wbuf)) != FM_OK)
                    break;
                if ((s = fm__plan_bind(p, flow, p->inliers)) == FM_OK)
                    s = fm__ml2_from(p, T, w, &evals);
                fm__plan_unbind(p);
                const double c = fabs(T0[0] * T[0] + T0[1] * T[1] + T0[2] * T[2]);
                if (c > cos(0.02 * 3.14159265358979323846 / 180))
                    break;
            }
            if (s == FM_OK &&
                (s = fm__robust_reselect(p, flow, mask, loss, T, w, p->inliers, wbuf)) == FM_OK &&
                (s = fm__estimate_field(p, mi, flow, p->inliers, out)) == FM_OK)
                out->iterations += evals;
        }
        out->iterations += fit.iterations;
    }
    fm__plan_unbind(p);
    if (s != FM_OK) {
        memset(out, 0, sizeof *out);
        out->method = method;
        out->model = model;
    } else {
        out->model = model;
    }
    return s;
}

/* Omega for a T given by the caller: [EB] eq. 14 (one given-T pass,
 * fm__given_t), with its covariance given T. */
fm_status fm_plan_rotation_given(fm_plan *p, const float *flow, const uint8_t *mask,
                                 const double T[3], fm_motion *out)
{
    if (!p || !flow || !T || !out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_plan_rotation_given: %s is NULL",
                        !p ? "plan" : !flow ? "flow" : !T ? "T" : "out");
    double t[3] = {T[0], T[1], T[2]};
    const double n = sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
    if (!(n >= FM_T_NORM_MIN && n <= FM_T_NORM_MAX))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "fm_plan_rotation_given: T must be finite and non-zero, with |T| in "
                        "[%g, %g] (its square a normal double), got |T| = %g", FM_T_NORM_MIN,
                        FM_T_NORM_MAX, n);
    for (int i = 0; i < 3; ++i)
        t[i] /= n;
    fm_status s = fm__plan_bind(p, flow, mask);
    if (s != FM_OK)
        return s;
    memset(out, 0, sizeof *out);
    double E, cnt, w[3], H[9];
    s = fm__given_t(p, t, 1, &E, w, &cnt, H);
    if (s == FM_OK && !(cnt > 0))
        s = fm__fail(FM_ERR_NO_VALID_PIXELS, "no valid pixel");
    memcpy(out->T, t, sizeof t);
    memcpy(out->omega, w, sizeof w);
    /* Omega's covariance given T (ML_2 sandwich, covariance.c) */
    if (s == FM_OK)
        s = fm__report_covariance(p, FM_OBJ_ML2_OMEGA, NULL, out);
    fm__plan_unbind(p);
    if (s != FM_OK) {
        memset(out, 0, sizeof *out);
        return s;
    }
    out->n_valid = (int64_t)llround(cnt);
    out->residual = E / cnt;
    out->flags = FM_FLAG_HAS_T | FM_FLAG_HAS_OMEGA;
    out->model = FM_MODEL_GENERAL;
    if ((s = fm__sym3_eigen(H, out->eigenvalues, out->eigenvectors)) != FM_OK)
        return s;
    out->condition = fm__condition(out->eigenvalues);
    return FM_OK;
}
