/* passes.c - every kernel launch of the motion library (see passes.h): one
 * function per pass, its inputs explicit, its sums returned. The per-row
 * partials of a pass are added on the host in double, in row order: each
 * row's value already carries only a bounded rounding error (see the
 * kernels). */
#include <math.h>
#include <string.h>

#include "passes.h"

cl_int fm__set_args(cl_kernel k, cl_uint first, const fm_karg *args, size_t n)
{
    for (size_t i = 0; i < n; ++i) {
        const cl_int e = clSetKernelArg(k, first + (cl_uint)i, args[i].size, args[i].value);
        if (e != CL_SUCCESS)
            return e;
    }
    return CL_SUCCESS;
}

/* Arguments 0..5 of every per-pixel kernel: (flow, mask, has_mask, width,
 * height, cam); returns the next index in *next. */
static cl_int set_field_args(fm_plan *p, cl_kernel k, const fm_field *f, cl_uint *next)
{
    const cl_int has_mask = f->mask != NULL;
    const cl_mem mask = f->mask ? f->mask : p->dummy_mask; /* not read without a mask */
    *next = 6;
    return FM_SET_ARGS(k, 0, FM_KARG(f->flow), FM_KARG(mask), FM_KARG(has_mask),
                       FM_KARG(p->width), FM_KARG(p->height), FM_KARG(p->cam_args));
}

/* Arguments 0..9 of the moments kernels: the field, the shape and the
 * coordinate tables, the partials. */
static cl_int set_moments_args(fm_plan *p, cl_kernel k, const fm_field *f)
{
    const cl_int has_mask = f->mask != NULL;
    const cl_mem mask = f->mask ? f->mask : p->dummy_mask;
    return FM_SET_ARGS(k, 0, FM_KARG(f->flow), FM_KARG(mask), FM_KARG(has_mask),
                       FM_KARG(p->width), FM_KARG(p->height), FM_KARG(p->xt), FM_KARG(p->xs),
                       FM_KARG(p->yt), FM_KARG(p->ys), FM_KARG(p->partial));
}

/* Launch k (arguments set) over `rows` work-items of one (see
 * kernels/moments.cl), read back `rows` partials of `width` doubles and
 * add them into sum. */
static fm_status reduce(fm_plan *p, cl_kernel k, size_t rows, int width, double *sum,
                        const char *what)
{
    const size_t local = 1;
    cl_int err = clEnqueueNDRangeKernel(p->queue, k, 1, NULL, &rows, &local, 0, NULL, NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, what);
    err = clEnqueueReadBuffer(p->queue, p->partial, CL_TRUE, 0, rows * width * sizeof(double),
                              p->partial_host, 0, NULL, NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, what);
    for (int j = 0; j < width; ++j)
        sum[j] = 0.0;
    for (size_t r = 0; r < rows; ++r) {
        const double *row = p->partial_host + r * width;
        for (int j = 0; j < width; ++j)
            sum[j] += row[j];
    }
    return FM_OK;
}

/* ---- moments --------------------------------------------------------------- */
fm_status fm__pass_moments_batch(fm_plan *p, const fm_field *f, int full, size_t nfields,
                                 size_t field_stride, size_t mask_stride)
{
    cl_kernel k = full ? p->k_moments : p->k_moments_t;
    const cl_long fs = (cl_long)field_stride, ms = (cl_long)(f->mask ? mask_stride : 0);
    const cl_int rpi = p->rows_per_item;
    cl_int err = set_moments_args(p, k, f);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, 10, FM_KARG(fs), FM_KARG(ms), FM_KARG(rpi));
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "setting the moments kernel's arguments");
    /* one launch for every field of the batch; work-groups of one item
     * (see kernels/moments.cl) */
    const size_t global[2] = {(size_t)p->moment_items, nfields}, local[2] = {1, 1};
    err = clEnqueueNDRangeKernel(p->queue, k, 2, NULL, global, local, 0, NULL, NULL);
    if (err == CL_SUCCESS)
        err = clEnqueueReadBuffer(p->queue, p->partial, CL_TRUE, 0,
                                  nfields * p->moment_items * FM_NMOM * sizeof(double),
                                  p->partial_host, 0, NULL, NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "running the moments pass");
    return FM_OK;
}

void fm__pass_moments_of(const fm_plan *p, size_t field, fm_moments *out)
{
    double sum[FM_NMOM] = {0};
    const double *rows = p->partial_host + field * p->moment_items * FM_NMOM;
    for (int32_t r = 0; r < p->moment_items; ++r)
        for (int j = 0; j < FM_NMOM; ++j)
            sum[j] += rows[(size_t)r * FM_NMOM + j];
    fm__scale_sums(p, sum, out);
}

void fm__scale_sums(const fm_plan *p, const double *sum, fm_moments *out)
{
    /* The kernel sums the flow in pixels; the exact normalisation by fx, fy
     * is applied here, in double, to the finished sums. */
    const double ifx = 1.0 / p->camera.fx, ify = 1.0 / p->camera.fy;
    memset(out, 0, sizeof *out);
    out->n_valid = (int64_t)llround(sum[0]);
    out->G[0] = sum[1] * ify * ify;    /* a = sum v^2 */
    out->G[1] = sum[2] * ifx * ifx;    /* b = sum u^2 */
    out->G[2] = sum[3];                /* c = sum (xv - yu)^2 */
    out->G[3] = -sum[4] * ifx * ify;   /* d = -sum uv */
    out->G[4] = -sum[5] * ifx;         /* e = sum u (xv - yu) = -sum u q3 */
    out->G[5] = sum[6] * ify;          /* f = -sum v (xv - yu) = sum v q3 */
    out->geom[0] = sum[0];
    memcpy(out->geom + 1, sum + 7, 14 * sizeof(double));
    for (int k = 0; k < 10; ++k) {
        out->flow_u[k] = sum[21 + k] * ifx;
        out->flow_v[k] = sum[31 + k] * ify;
    }
}

fm_status fm__pass_moments(fm_plan *p, const fm_field *f, int full, fm_moments *out)
{
    fm_status s = fm__pass_moments_batch(p, f, full, 1, 0, 0);
    if (s == FM_OK)
        fm__pass_moments_of(p, 0, out);
    return s;
}

/* fm_moments_w over column tiles (weighted = 0) or the whole field weighted */
static fm_status moments_w(fm_plan *p, const fm_field *f, cl_mem wts, int weighted, int ntx,
                           int tile_w)
{
    const cl_int wflag = weighted, tw = tile_w;
    cl_kernel k = p->k_moments_w;
    const cl_mem wb = wts ? wts : p->dummy_mask; /* not read when unweighted */
    cl_int err = set_moments_args(p, k, f);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, 10, FM_KARG(wb), FM_KARG(wflag), FM_KARG(tw));
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "setting the weighted moments kernel's arguments");
    const size_t global[2] = {(size_t)p->height, (size_t)ntx}, local[2] = {1, 1};
    err = clEnqueueNDRangeKernel(p->queue, k, 2, NULL, global, local, 0, NULL, NULL);
    if (err == CL_SUCCESS)
        err = clEnqueueReadBuffer(p->queue, p->partial, CL_TRUE, 0,
                                  (size_t)p->height * ntx * FM_NMOM * sizeof(double),
                                  p->partial_host, 0, NULL, NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "running the weighted moments pass");
    return FM_OK;
}

fm_status fm__pass_weighted_moments(fm_plan *p, const fm_field *f, cl_mem wts, fm_moments *out)
{
    fm_status s = moments_w(p, f, wts, 1, 1, p->width);
    if (s != FM_OK)
        return s;
    double sum[FM_NMOM] = {0};
    for (int32_t r = 0; r < p->height; ++r)
        for (int j = 0; j < FM_NMOM; ++j)
            sum[j] += p->partial_host[(size_t)r * FM_NMOM + j];
    /* n_valid of weighted sums is the rounded sum of the weights; the
     * weights' sum itself is geom[0] */
    fm__scale_sums(p, sum, out);
    return FM_OK;
}

fm_status fm__pass_tile_moments(fm_plan *p, const fm_field *f, int ntx, int tile_w,
                                const double **partials)
{
    fm_status s = moments_w(p, f, NULL, 0, ntx, tile_w);
    *partials = s == FM_OK ? p->partial_host : NULL;
    return s;
}

/* ---- given T ---------------------------------------------------------------- */
fm_status fm__pass_given_t(fm_plan *p, const fm_field *f, const double T[3], int ml2,
                           int row_step, cl_mem wts, double c2, double sum[FM_NGT])
{
    const cl_double4 t4 = {{T[0], T[1], T[2], 0.0}};
    const cl_int flag = ml2, weighted = wts != NULL, step = row_step;
    const cl_double cc2 = c2;
    const cl_mem wb = wts ? wts : p->dummy_mask; /* not read when unweighted */
    cl_kernel k = p->k_given_t;
    cl_uint a;
    cl_int err = set_field_args(p, k, f, &a);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, a, FM_KARG(t4), FM_KARG(flag), FM_KARG(p->xt), FM_KARG(step),
                          FM_KARG(wb), FM_KARG(weighted), FM_KARG(cc2), FM_KARG(p->partial));
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "setting the given-T kernel's arguments");
    const size_t rows = ((size_t)p->height + step - 1) / step;
    return reduce(p, k, rows, FM_NGT, sum, "running the given-T pass");
}

fm_status fm__pass_evidence(fm_plan *p, const fm_field *f, const double T[3],
                            const double omega[3], int row_step, cl_mem wts,
                            double sum[FM_NEV])
{
    const cl_double4 t4 = {{T[0], T[1], T[2], 0}};
    const cl_double4 w4 = {{omega[0], omega[1], omega[2], 0}};
    const cl_int step = row_step, weighted = wts != NULL;
    const cl_mem wb = wts ? wts : p->dummy_mask; /* not read when unweighted */
    cl_kernel k = p->k_evidence;
    cl_uint a;
    cl_int err = set_field_args(p, k, f, &a);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, a, FM_KARG(t4), FM_KARG(w4), FM_KARG(p->xt), FM_KARG(step),
                          FM_KARG(wb), FM_KARG(weighted), FM_KARG(p->partial));
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "setting the evidence kernel's arguments");
    return reduce(p, k, ((size_t)p->height + step - 1) / step, FM_NEV, sum,
                  "running the translation-evidence pass");
}

fm_status fm__pass_lagrange(fm_plan *p, const fm_field *f, const double adj[6],
                            double sum[FM_NLG])
{
    const cl_double8 a8 = {{adj[0], adj[1], adj[2], adj[3], adj[4], adj[5], 0, 0}};
    cl_kernel k = p->k_lagrange;
    cl_uint a;
    cl_int err = set_field_args(p, k, f, &a);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, a, FM_KARG(a8), FM_KARG(p->partial));
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "setting the Lagrange kernel's arguments");
    return reduce(p, k, (size_t)p->height, FM_NLG, sum, "running the Lagrange pass");
}

/* ---- robust ------------------------------------------------------------------ */
fm_status fm__pass_residuals(fm_plan *p, const fm_field *f, const double T[3],
                             const double omega[3], int mode, cl_mem res, float *res_host)
{
    const cl_float4 t4 = {{(cl_float)T[0], (cl_float)T[1], (cl_float)T[2], 0}};
    const cl_float4 w4 = {{(cl_float)omega[0], (cl_float)omega[1], (cl_float)omega[2], 0}};
    const cl_int cm = mode;
    cl_kernel k = p->k_residuals;
    cl_uint a;
    cl_int err = set_field_args(p, k, f, &a);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, a, FM_KARG(t4), FM_KARG(w4), FM_KARG(cm), FM_KARG(p->xt),
                          FM_KARG(res));
    /* one row per work-item, work-groups of one (kernels/robust.cl) */
    const size_t global = (size_t)p->height, local = 1;
    if (err == CL_SUCCESS)
        err = clEnqueueNDRangeKernel(p->queue, k, 1, NULL, &global, &local, 0, NULL, NULL);
    if (err == CL_SUCCESS)
        err = clEnqueueReadBuffer(p->queue, res, CL_TRUE, 0,
                                  (size_t)p->width * p->height * sizeof(float), res_host, 0,
                                  NULL, NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "running the residual pass");
    return FM_OK;
}

fm_status fm__pass_weights(fm_plan *p, cl_mem res, int loss, double cs, cl_mem wts)
{
    const cl_int n = p->width * p->height, l = (cl_int)loss;
    const cl_float c = (cl_float)cs;
    cl_kernel k = p->k_weights;
    cl_int err = FM_SET_ARGS(k, 0, FM_KARG(res), FM_KARG(n), FM_KARG(l), FM_KARG(c),
                             FM_KARG(wts));
    /* FM_WEIGHTS_BLOCK (kernels/robust.cl) values per work-item */
    const size_t global = ((size_t)n + FM_WEIGHTS_BLOCK - 1) / FM_WEIGHTS_BLOCK, local = 1;
    if (err == CL_SUCCESS)
        err = clEnqueueNDRangeKernel(p->queue, k, 1, NULL, &global, &local, 0, NULL, NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "running the weight pass");
    return FM_OK;
}

fm_status fm__pass_irls(fm_plan *p, const fm_field *f, const double T[3], const double omega[3],
                        int mode, int loss, double cs, int full, cl_mem res, cl_mem wts,
                        const float bracket[2], cl_mem sel, cl_mem counts, int64_t count[3],
                        fm_moments *out)
{
    static const cl_int zero[3] = {0, 0, 0}; /* outlives the enqueued write */
    const cl_float4 t4 = {{(cl_float)T[0], (cl_float)T[1], (cl_float)T[2], 0}};
    const cl_float4 w4 = {{(cl_float)omega[0], (cl_float)omega[1], (cl_float)omega[2], 0}};
    const cl_int cm = mode, l = loss, fl = full;
    const cl_float c = (cl_float)cs, lo = bracket ? bracket[0] : 0.f,
                   hi = bracket ? bracket[1] : 0.f;
    cl_kernel k = p->k_irls;
    cl_uint a;
    cl_int err = set_field_args(p, k, f, &a);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, a, FM_KARG(t4), FM_KARG(w4), FM_KARG(cm), FM_KARG(p->xt),
                          FM_KARG(p->xs), FM_KARG(p->yt), FM_KARG(p->ys), FM_KARG(res),
                          FM_KARG(l), FM_KARG(c), FM_KARG(wts), FM_KARG(fl), FM_KARG(p->partial),
                          FM_KARG(lo), FM_KARG(hi), FM_KARG(counts), FM_KARG(sel));
    if (err == CL_SUCCESS && bracket)
        err = clEnqueueWriteBuffer(p->queue, counts, CL_FALSE, 0, sizeof zero, zero, 0, NULL,
                                   NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "setting the IRLS kernel's arguments");
    double sum[FM_NMOM];
    fm_status s = reduce(p, k, (size_t)p->height, FM_NMOM, sum, "running the IRLS pass");
    if (s != FM_OK)
        return s;
    if (bracket) {
        cl_int n[3];
        err = clEnqueueReadBuffer(p->queue, counts, CL_TRUE, 0, sizeof n, n, 0, NULL, NULL);
        if (err != CL_SUCCESS)
            return fm__fail_cl(err, "reading the IRLS pass's counts");
        for (int i = 0; i < 3; ++i)
            count[i] = n[i];
    }
    fm__scale_sums(p, sum, out);
    return FM_OK;
}

/* ---- constraints ---------------------------------------------------------- */
fm_status fm__pass_constraints(fm_plan *p, const fm_field *f, double sigma_d, uint64_t seed,
                               int write_tau, double sum[FM_NCON])
{
    const cl_int wt = write_tau;
    cl_kernel k = p->spacing == 1 ? p->k_constraints_dense : p->k_constraints;
    const cl_float sd = (cl_float)sigma_d;
    const cl_uint lo = (cl_uint)(seed & 0xffffffffu), hi = (cl_uint)(seed >> 32);
    cl_uint a;
    cl_int err = set_field_args(p, k, f, &a);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, a, FM_KARG(p->coef), FM_KARG(p->k), FM_KARG(p->spacing),
                          FM_KARG(p->ncx), FM_KARG(p->ncy), FM_KARG(p->x0), FM_KARG(p->y0),
                          FM_KARG(sd), FM_KARG(lo), FM_KARG(hi), FM_KARG(p->xt), FM_KARG(p->xs),
                          FM_KARG(p->yt), FM_KARG(p->ys), FM_KARG(p->partial), FM_KARG(p->taus),
                          FM_KARG(wt));
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "setting the constraint kernel's arguments");
    fm_status s = reduce(p, k, (size_t)p->ncy, FM_NCON, sum, "running the constraint pass");
    if (s != FM_OK || !write_tau)
        return s;
    /* the per-constraint vectors, for the covariance and the robust
     * reweighting (a few bytes per constraint) */
    const size_t nc = (size_t)p->ncx * p->ncy;
    const cl_int e = clEnqueueReadBuffer(p->queue, p->taus, CL_TRUE, 0, nc * 4 * sizeof(float),
                                         p->tau_host, 0, NULL, NULL);
    if (e != CL_SUCCESS)
        return fm__fail_cl(e, "reading the constraint vectors");
    return FM_OK;
}

/* ---- covariance ------------------------------------------------------------ */
fm_status fm__pass_jacobian(fm_plan *p, const fm_field *f, const double T[3],
                            const double omega[3], const double e1[3], const double e2[3],
                            int kobj, cl_mem wts, int row_step, double amin2, int gn,
                            cl_mem res, double sum[FM_NCOV], size_t *srows_out)
{
    const cl_double4 t4 = {{T[0], T[1], T[2], 0}}, w4 = {{omega[0], omega[1], omega[2], 0}};
    const cl_double4 a4 = {{e1[0], e1[1], e1[2], 0}}, b4 = {{e2[0], e2[1], e2[2], 0}};
    const cl_int ko = kobj, has_w = wts != NULL, sum_step = row_step;
    const cl_mem wb = wts ? wts : p->dummy_mask;
    const cl_double px2 = p->camera.fx * p->camera.fy, am2 = amin2;
    cl_kernel k = gn ? p->k_gn_sums : p->k_jacobian;
    cl_uint a;
    cl_int err = set_field_args(p, k, f, &a);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, a, FM_KARG(t4), FM_KARG(w4), FM_KARG(a4), FM_KARG(b4), FM_KARG(ko),
                          FM_KARG(wb), FM_KARG(has_w), FM_KARG(p->xt), FM_KARG(px2),
                          FM_KARG(sum_step), FM_KARG(am2), FM_KARG(res), FM_KARG(p->partial));
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "setting the Jacobian kernel's arguments");
    /* one work-item per row (each writes its residuals), partial sums of
     * every sum_step-th row */
    const size_t rows = (size_t)p->height, local = 1;
    const size_t srows = (rows + sum_step - 1) / sum_step;
    err = clEnqueueNDRangeKernel(p->queue, k, 1, NULL, &rows, &local, 0, NULL, NULL);
    if (err == CL_SUCCESS)
        err = clEnqueueReadBuffer(p->queue, p->partial, CL_TRUE, 0,
                                  srows * FM_NCOV * sizeof(double), p->partial_host, 0, NULL,
                                  NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "running the Jacobian pass (covariance)");
    for (int j = 0; j < FM_NCOV; ++j)
        sum[j] = 0;
    for (size_t r = 0; r < srows; ++r)
        for (int j = 0; j < FM_NCOV; ++j)
            sum[j] += p->partial_host[r * FM_NCOV + j];
    *srows_out = srows;
    return FM_OK;
}

fm_status fm__pass_lagcorr(fm_plan *p, cl_mem res, int row_step, double sums[FM_NLAGROW])
{
    const cl_int step = row_step;
    cl_kernel k = p->k_lagcorr;
    cl_int err = FM_SET_ARGS(k, 0, FM_KARG(res), FM_KARG(p->width), FM_KARG(p->height),
                             FM_KARG(step), FM_KARG(p->partial));
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "setting the residual-correlation kernel's arguments");
    return reduce(p, k, ((size_t)p->height + step - 1) / step, FM_NLAGROW, sums,
                  "running the residual-correlation pass (covariance)");
}

/* ---- depth ------------------------------------------------------------------ */
fm_status fm__pass_depth(fm_plan *p, const fm_field *f, const double Tunit[3],
                         const double omega[3], cl_mem out)
{
    const cl_float4 t4 = {{(cl_float)Tunit[0], (cl_float)Tunit[1], (cl_float)Tunit[2], 0}};
    const cl_float4 w4 = {{(cl_float)omega[0], (cl_float)omega[1], (cl_float)omega[2], 0}};
    cl_kernel k = p->k_depth;
    cl_uint a;
    cl_int err = set_field_args(p, k, f, &a);
    if (err == CL_SUCCESS)
        err = FM_SET_ARGS(k, a, FM_KARG(t4), FM_KARG(w4), FM_KARG(out));
    const size_t global[2] = {(size_t)p->width, (size_t)p->height};
    if (err == CL_SUCCESS)
        err = clEnqueueNDRangeKernel(p->queue, k, 2, NULL, global, NULL, 0, NULL, NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "computing the depth map");
    return FM_OK;
}
