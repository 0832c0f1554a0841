/* flow_hs.c - optical flow from two frames: coarse-to-fine Horn & Schunck
 * with warping and (by default) Charbonnier penalties (kernels/hs.cl has the
 * equations).
 *
 * A flow plan fixes the frame size and the options, owns a command queue,
 * its kernel objects and every device buffer (both image pyramids, their
 * gradients at the current level, the red-black planes of the SOR, the
 * diffusivity, two flow buffers). fm_flow_plan_run checks and ranges the
 * frames on the host, uploads them, enqueues the whole schedule (per level:
 * gradients; per warp: diffusivity, linearisation, SOR sweeps, merge,
 * median; then upsampling), reads the flow back once and fills the report
 * (the flow against the pyramid's reach) on the host; nothing is allocated after
 * fm_flow_plan_create. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "passes.h" /* FM_SET_ARGS */

#define FM_HS_MAX_LEVELS 16
#define FM_HS_MIN_SIZE 8   /* smallest width / height of any pyramid level */
#define FM_HS_SIGMA 1.0    /* pyramid blur for decimation by 2 ([SRB]'s 1/sqrt(2 * 0.5)) */
#define FM_HS_PLANES 14    /* SOR planes, as in kernels/hs.cl */
#define FM_HS_NEAR_SHARE 0.01 /* FM_FLOW_NEAR_REACH: share of pixels past reach / 2 */

struct fm_flow_plan {
    fm_context *ctx;
    cl_command_queue queue;
    cl_kernel k_normalise, k_down, k_up, k_grad, k_deriv, k_sor, k_sor_fused, k_merge, k_median,
        k_diff;
    cl_mem img0[FM_HS_MAX_LEVELS], img1[FM_HS_MAX_LEVELS]; /* the two pyramids */
    cl_mem split;   /* the SOR's red-black planes (kernels/hs.cl), sized for level 0 */
    cl_mem flow[2]; /* float2 per pixel, ping-pong */
    cl_mem grad[2]; /* float2 gradients of the two frames at the current level */
    cl_mem hbuf;    /* h = sqrt(diffusivity) per pixel at the current level */
    int32_t lw[FM_HS_MAX_LEVELS], lh[FM_HS_MAX_LEVELS];
    int32_t stride[FM_HS_MAX_LEVELS];     /* P of the split layout */
    int32_t plane_size[FM_HS_MAX_LEVELS]; /* (h + 2) P floats */
    int32_t levels, levels_auto;
    cl_float8 taps; /* decimation weights, see fm_hs_downsample */
    fm_hs_options options;
    fm_flow_report report; /* of the last successful run */
};

void fm_hs_options_init(fm_hs_options *o)
{
    if (!o)
        return;
    memset(o, 0, sizeof *o);
    o->struct_size = sizeof *o;
    /* tuned on Yosemite (AAE) and scikit-image's stereo_motorcycle (end-point
     * error) together; the README has the measurements */
    o->alpha = 0.1;
    o->levels = 0;
    o->iterations = 20;
    o->warps = 4;
    o->median = 5;
    o->omega = 1.9;
    o->alpha_level_factor = 0.7;
    o->smooth_eps = 0.05;
    o->data_eps = 0.02;
}

static fm_status check_options(const fm_hs_options *o)
{
    /* alpha^2 enters the SOR update in float: below 1e-6 it underflows the
     * smoothness term and the linear systems become singular (NaN flow) */
    if (!(isfinite(o->alpha) && o->alpha >= 1e-6 && o->alpha <= 1e6))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "Horn-Schunck option alpha must be in [1e-6, 1e6] (intensities are "
                        "scaled to [0, 1]; 0.1 is the default), got %g", o->alpha);
    if (o->levels < 0 || o->levels > FM_HS_MAX_LEVELS)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "Horn-Schunck option levels must be 0 (automatic) or in 1..%d, got %d",
                        FM_HS_MAX_LEVELS, (int)o->levels);
    if (o->iterations < 1 || o->iterations > 100000)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "Horn-Schunck option iterations must be in 1..100000, got %d",
                        (int)o->iterations);
    if (o->warps < 1 || o->warps > 1000)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "Horn-Schunck option warps must be in 1..1000, got %d", (int)o->warps);
    if (o->median != 0 && o->median != 3 && o->median != 5)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "Horn-Schunck option median must be 0 (off), 3 or 5 (the window), "
                        "got %d", (int)o->median);
    if (!(o->omega > 0 && o->omega < 2))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "Horn-Schunck option omega (SOR relaxation) must be in (0, 2), got %g",
                        o->omega);
    if (!(o->alpha_level_factor >= 0.25 && o->alpha_level_factor <= 4))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "Horn-Schunck option alpha_level_factor must be in [0.25, 4] (alpha is "
                        "multiplied by it per coarser level; 0.7 is the default), got %g",
                        o->alpha_level_factor);
    /* eps^-2 enters the kernels in float: 1e-4..1e4 keeps it normal */
    const double eps[2] = {o->smooth_eps, o->data_eps};
    const char *eps_name[2] = {"smooth_eps", "data_eps"};
    for (int i = 0; i < 2; ++i)
        if (!(eps[i] == 0 || (eps[i] >= 1e-4 && eps[i] <= 1e4)))
            return fm__fail(FM_ERR_INVALID_ARGUMENT,
                            "Horn-Schunck option %s must be 0 (the square of Horn & Schunck) or "
                            "in [1e-4, 1e4] (the Charbonnier scale), got %g",
                            eps_name[i], eps[i]);
    if (o->reserved != 0)
        return fm__fail(FM_ERR_INVALID_ARGUMENT, "Horn-Schunck option reserved must be 0");
    return FM_OK;
}

static fm_status make_buffer(fm_flow_plan *p, size_t bytes, cl_mem *out, const char *what)
{
    if (p->ctx->max_alloc && bytes > p->ctx->max_alloc)
        return fm__fail(FM_ERR_OUT_OF_MEMORY,
                        "%s: %zu bytes exceed the device's largest allocation (%llu bytes)",
                        what, bytes, (unsigned long long)p->ctx->max_alloc);
    cl_int err;
    *out = clCreateBuffer(p->ctx->cl, CL_MEM_READ_WRITE, bytes, NULL, &err);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, what);
    return FM_OK;
}

fm_status fm_flow_plan_create(fm_context *ctx, int32_t width, int32_t height,
                              const fm_hs_options *options, fm_flow_plan **out)
{
    if (!out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_flow_plan_create: out is NULL");
    *out = NULL;
    if (!ctx)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_flow_plan_create: context is NULL");
    fm_status s = fm__check_fork("fm_flow_plan_create");
    if (s != FM_OK)
        return s;
    if (width < FM_HS_MIN_SIZE || height < FM_HS_MIN_SIZE)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "frames must be at least %d x %d pixels, got width=%d height=%d",
                        FM_HS_MIN_SIZE, FM_HS_MIN_SIZE, (int)width, (int)height);
    /* the pixel count is a cl_int kernel argument (fm_hs_normalise) */
    if ((int64_t)width * height > INT32_MAX)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "frames of %d x %d pixels exceed the limit of 2^31 - 1 pixels",
                        (int)width, (int)height);
    fm_hs_options opt;
    fm_hs_options_init(&opt);
    if (options) {
        if (options->struct_size != sizeof(fm_hs_options))
            return fm__fail(FM_ERR_INVALID_ARGUMENT,
                            "Horn-Schunck options were not initialised with fm_hs_options_init");
        opt = *options;
    }
    if ((s = check_options(&opt)) != FM_OK)
        return s;

    fm_flow_plan *p = calloc(1, sizeof *p);
    if (!p)
        return fm__fail(FM_ERR_OUT_OF_MEMORY, "fm_flow_plan_create: out of host memory");
    p->ctx = ctx;
    fm__context_retain(ctx); /* released by fm_flow_plan_destroy, also on failure below */
    p->options = opt;
    /* level sizes: halve (rounding up) while the result stays >= 8 x 8, up
     * to options.levels, or as far as that goes (the automatic depth) */
    p->lw[0] = width;
    p->lh[0] = height;
    p->levels = 1;
    const int32_t want = opt.levels ? opt.levels : FM_HS_MAX_LEVELS;
    while (p->levels < want) {
        const int32_t w = (p->lw[p->levels - 1] + 1) / 2, h = (p->lh[p->levels - 1] + 1) / 2;
        if (w < FM_HS_MIN_SIZE || h < FM_HS_MIN_SIZE)
            break;
        p->lw[p->levels] = w;
        p->lh[p->levels] = h;
        ++p->levels;
    }
    p->levels_auto = 1;
    for (int32_t w = width, h = height; p->levels_auto < FM_HS_MAX_LEVELS; ++p->levels_auto) {
        w = (w + 1) / 2;
        h = (h + 1) / 2;
        if (w < FM_HS_MIN_SIZE || h < FM_HS_MIN_SIZE)
            break;
    }
    /* decimation taps: the Gaussian at the fine offsets -3..4 from 2 col,
     * measured from the coarse pixel's centre 2 col + 0.5 */
    double g[8], gs = 0;
    for (int k = 0; k < 8; ++k) {
        const double t = (k - 3) - 0.5;
        g[k] = exp(-0.5 * t * t / (FM_HS_SIGMA * FM_HS_SIGMA));
        gs += g[k];
    }
    for (int k = 0; k < 8; ++k)
        p->taps.s[k] = (cl_float)(g[k] / gs);
    /* split layout: rows of ceil(ceil(w / 2) / 8) float8 plus a guard each side */
    for (int l = 0; l < p->levels; ++l) {
        const int64_t half = (p->lw[l] + 1) / 2;
        p->stride[l] = (int32_t)(8 * ((half + 7) / 8) + 2);
        const int64_t ps = (int64_t)(p->lh[l] + 2) * p->stride[l];
        if (FM_HS_PLANES * ps > INT32_MAX) {
            s = fm__fail(FM_ERR_INVALID_ARGUMENT,
                         "frames of %d x %d pixels are too large for the flow plan's "
                         "buffers (2^31 floats)", (int)width, (int)height);
            goto fail;
        }
        p->plane_size[l] = (int32_t)ps;
    }

    cl_int err;
    p->queue = clCreateCommandQueue(ctx->cl, ctx->device, 0, &err);
    if (err != CL_SUCCESS) {
        s = fm__fail_cl(err, "clCreateCommandQueue");
        goto fail;
    }
    const char *names[] = {"fm_hs_normalise", "fm_hs_downsample", "fm_hs_upsample",
                           "fm_hs_gradient",  "fm_hs_derivatives", "fm_hs_sor",
                           "fm_hs_sor_fused", "fm_hs_merge",      "fm_hs_median",
                           "fm_hs_diffusivity"};
    cl_kernel *kernels[] = {&p->k_normalise, &p->k_down,      &p->k_up,
                            &p->k_grad,      &p->k_deriv,     &p->k_sor,
                            &p->k_sor_fused, &p->k_merge,     &p->k_median,
                            &p->k_diff};
    for (int i = 0; i < (int)(sizeof names / sizeof names[0]); ++i) {
        *kernels[i] = clCreateKernel(ctx->program, names[i], &err);
        if (err != CL_SUCCESS) {
            s = fm__fail_cl(err, "clCreateKernel (Horn-Schunck)");
            goto fail;
        }
        size_t wg = 0; /* the work-groups of enqueue2 have 128 or 64 work-items */
        err = clGetKernelWorkGroupInfo(*kernels[i], ctx->device, CL_KERNEL_WORK_GROUP_SIZE,
                                       sizeof wg, &wg, NULL);
        if (err == CL_SUCCESS && wg < 128) {
            s = fm__fail(FM_ERR_DEVICE_UNSUPPORTED,
                         "device \"%s\" runs kernel %s in work-groups of at most %zu "
                         "work-items; the flow plan needs 128",
                         ctx->device_name, names[i], wg);
            goto fail;
        }
    }
    const size_t npix = (size_t)width * height;
    for (int l = 0; l < p->levels; ++l) {
        const size_t bytes = (size_t)p->lw[l] * p->lh[l] * sizeof(float);
        if ((s = make_buffer(p, bytes, &p->img0[l], "allocating the frame0 pyramid")) ||
            (s = make_buffer(p, bytes, &p->img1[l], "allocating the frame1 pyramid")))
            goto fail;
    }
    if ((s = make_buffer(p, (size_t)FM_HS_PLANES * p->plane_size[0] * sizeof(float), &p->split,
                         "allocating the SOR planes")) ||
        (s = make_buffer(p, npix * sizeof(float), &p->hbuf, "allocating the diffusivity")) ||
        (s = make_buffer(p, npix * 2 * sizeof(float), &p->flow[0], "allocating a flow buffer")) ||
        (s = make_buffer(p, npix * 2 * sizeof(float), &p->flow[1], "allocating a flow buffer")) ||
        (s = make_buffer(p, npix * 2 * sizeof(float), &p->grad[0], "allocating a gradient buffer")) ||
        (s = make_buffer(p, npix * 2 * sizeof(float), &p->grad[1], "allocating a gradient buffer")))
        goto fail;
    *out = p;
    return FM_OK;
fail:
    fm_flow_plan_destroy(p);
    return s;
}

void fm_flow_plan_destroy(fm_flow_plan *p)
{
    if (!p)
        return;
    if (fm__forked()) { /* the OpenCL objects are the parent's (flowmotion.h, FORK) */
        fm__context_release(p->ctx);
        free(p);
        return;
    }
    if (p->queue)
        clFinish(p->queue);
    for (int l = 0; l < FM_HS_MAX_LEVELS; ++l) {
        if (p->img0[l])
            clReleaseMemObject(p->img0[l]);
        if (p->img1[l])
            clReleaseMemObject(p->img1[l]);
    }
    cl_mem bufs[] = {p->split, p->hbuf, p->flow[0], p->flow[1], p->grad[0], p->grad[1]};
    for (size_t i = 0; i < sizeof bufs / sizeof bufs[0]; ++i)
        if (bufs[i])
            clReleaseMemObject(bufs[i]);
    cl_kernel ks[] = {p->k_normalise, p->k_down,  p->k_up,     p->k_grad,  p->k_deriv,
                      p->k_sor,       p->k_sor_fused, p->k_merge, p->k_median, p->k_diff};
    for (size_t i = 0; i < sizeof ks / sizeof ks[0]; ++i)
        if (ks[i])
            clReleaseKernel(ks[i]);
    if (p->queue)
        clReleaseCommandQueue(p->queue);
    fm__context_release(p->ctx);
    free(p);
}

int32_t fm_flow_plan_levels(const fm_flow_plan *p)
{
    return p ? p->levels : 0;
}

fm_status fm_flow_plan_report(const fm_flow_plan *p, fm_flow_report *out)
{
    if (!p || !out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_flow_plan_report: %s is NULL",
                        !p ? "plan" : "out");
    *out = p->report;
    return FM_OK;
}

/* Enqueue a 2-D kernel over (at least) gw x gh work-items in work-groups of
 * FM_HS_LOCAL; the kernels ignore the work-items past the edge. A fixed
 * work-group size matters on PoCL, which compiles a kernel once per local
 * size: with a NULL local size every new frame size (and every pyramid
 * level) would pay for new compilations, seconds in all. */
static cl_int enqueue2(fm_flow_plan *p, cl_kernel k, size_t gw, size_t gh, size_t lx, size_t ly)
{
    const size_t local[2] = {lx, ly};
    const size_t global[2] = {(gw + lx - 1) / lx * lx, (gh + ly - 1) / ly * ly};
    return clEnqueueNDRangeKernel(p->queue, k, 2, NULL, global, local, 0, NULL, NULL);
}
/* per-pixel kernels; kernels of 8 (SOR) or 16 (median) pixels per work-item */
#define FM_HS_LOCAL 32, 4
#define FM_HS_LOCAL_VEC 4, 16
/* Levels of at most this many pixels run all their SOR sweeps in a single
 * work-group launch (fm_hs_sor_fused): there the 2 x iterations launches of
 * fm_hs_sor cost more than the arithmetic, and more still on a busy CPU. */
#define FM_HS_FUSED_PIXELS 32768

/* Scan a frame: its range, and the first non-finite value. */
static fm_status scan_frame(const float *f, size_t n, int32_t w, const char *name, float *lo,
                            float *hi)
{
    float a = *lo, b = *hi;
    for (size_t i = 0; i < n; ++i) {
        const float x = f[i];
        if (!isfinite(x))
            return fm__fail(FM_ERR_INVALID_ARGUMENT,
                            "fm_flow_plan_run: %s is not finite at row %zu, column %zu (%g); "
                            "frames must be finite grey values",
                            name, i / (size_t)w, i % (size_t)w, (double)x);
        a = x < a ? x : a;
        b = x > b ? x : b;
    }
    *lo = a;
    *hi = b;
    return FM_OK;
}

static cl_int set_args_down(fm_flow_plan *p, cl_mem src, int l, cl_mem dst)
{
    return FM_SET_ARGS(p->k_down, 0, FM_KARG(src), FM_KARG(p->lw[l - 1]), FM_KARG(p->lh[l - 1]),
                       FM_KARG(dst), FM_KARG(p->lw[l]), FM_KARG(p->lh[l]), FM_KARG(p->taps));
}

/* Enqueue the whole schedule; the caller reads flow[*cur] afterwards. */
static cl_int enqueue_schedule(fm_flow_plan *p, double lo, double scale, int *cur_out,
                               const char **what)
{
    const fm_hs_options *o = &p->options;
    cl_int e;
    /* intensities to [0, 1] */
    *what = "normalising the frames";
    const cl_int n0 = p->lw[0] * p->lh[0];
    const size_t gl = 128, gn = ((size_t)n0 + gl - 1) / gl * gl;
    cl_mem both[2] = {p->img0[0], p->img1[0]};
    const cl_double clo = lo, cscale = scale;
    for (int f = 0; f < 2; ++f) {
        e = FM_SET_ARGS(p->k_normalise, 0, FM_KARG(both[f]), FM_KARG(n0), FM_KARG(clo),
                        FM_KARG(cscale));
        if (e == CL_SUCCESS)
            e = clEnqueueNDRangeKernel(p->queue, p->k_normalise, 1, NULL, &gn, &gl, 0, NULL,
                                       NULL);
        if (e != CL_SUCCESS)
            return e;
    }
    /* the Gaussian pyramids */
    *what = "building the image pyramids";
    for (int l = 1; l < p->levels; ++l) {
        if ((e = set_args_down(p, p->img0[l - 1], l, p->img0[l])) != CL_SUCCESS ||
            (e = enqueue2(p, p->k_down, p->lw[l], p->lh[l], FM_HS_LOCAL)) != CL_SUCCESS ||
            (e = set_args_down(p, p->img1[l - 1], l, p->img1[l])) != CL_SUCCESS ||
            (e = enqueue2(p, p->k_down, p->lw[l], p->lh[l], FM_HS_LOCAL)) != CL_SUCCESS)
            return e;
    }
    /* zero flow at the coarsest level */
    *what = "initialising the flow";
    int cur = 0;
    const int top = p->levels - 1;
    const cl_float zero = 0.0f;
    e = clEnqueueFillBuffer(p->queue, p->flow[cur], &zero, sizeof zero, 0,
                            (size_t)p->lw[top] * p->lh[top] * 2 * sizeof(float), 0, NULL, NULL);
    if (e != CL_SUCCESS)
        return e;
    const cl_float omega = (cl_float)o->omega;
    const cl_float inv_seps2 = o->smooth_eps > 0 ? (cl_float)(1.0 / (o->smooth_eps * o->smooth_eps)) : 0;
    const cl_float inv_deps2 = o->data_eps > 0 ? (cl_float)(1.0 / (o->data_eps * o->data_eps)) : 0;
    const cl_int msize = o->median;
    if (o->smooth_eps == 0) { /* the square: h = 1 everywhere, for every level */
        const cl_float one = 1.0f;
        *what = "initialising the diffusivity";
        e = clEnqueueFillBuffer(p->queue, p->hbuf, &one, sizeof one, 0,
                                (size_t)p->lw[0] * p->lh[0] * sizeof(float), 0, NULL, NULL);
        if (e != CL_SUCCESS)
            return e;
    }
    for (int l = top; l >= 0; --l) {
        const cl_int w = p->lw[l], h = p->lh[l], P = p->stride[l], ps = p->plane_size[l];
        /* a = (alpha f^l)^2, kept >= 1e-30 so that a W stays a normal float
         * (kernels/hs.cl); coarser levels run twice the warps */
        const double al = o->alpha * pow(o->alpha_level_factor, l);
        const cl_float a = (cl_float)fmax(al * al, 1e-30);
        const int warps = l == 0 ? o->warps : 2 * o->warps;
        if (l < top) { /* coarse flow to this level, values x 2 */
            *what = "upsampling the flow";
            const cl_int cw = p->lw[l + 1], ch = p->lh[l + 1];
            e = FM_SET_ARGS(p->k_up, 0, FM_KARG(p->flow[cur]), FM_KARG(cw), FM_KARG(ch),
                            FM_KARG(p->flow[1 - cur]), FM_KARG(w), FM_KARG(h));
            if (e != CL_SUCCESS || (e = enqueue2(p, p->k_up, w, h, FM_HS_LOCAL)) != CL_SUCCESS)
                return e;
            cur = 1 - cur;
        }
        /* the gradients of both frames at this level */
        *what = "differentiating the frames";
        cl_mem imgs[2] = {p->img0[l], p->img1[l]};
        for (int f = 0; f < 2; ++f) {
            e = FM_SET_ARGS(p->k_grad, 0, FM_KARG(imgs[f]), FM_KARG(w), FM_KARG(h),
                            FM_KARG(p->grad[f]));
            if (e != CL_SUCCESS || (e = enqueue2(p, p->k_grad, w, h, FM_HS_LOCAL)) != CL_SUCCESS)
                return e;
        }
        /* guards and padding of this level's split layout must be zero */
        *what = "clearing the SOR planes";
        e = clEnqueueFillBuffer(p->queue, p->split, &zero, sizeof zero, 0,
                                (size_t)FM_HS_PLANES * ps * sizeof(float), 0, NULL, NULL);
        if (e != CL_SUCCESS)
            return e;
        for (int k = 0; k < warps; ++k) {
            if (o->smooth_eps > 0) {
                *what = "computing the diffusivity";
                e = FM_SET_ARGS(p->k_diff, 0, FM_KARG(p->flow[cur]), FM_KARG(w), FM_KARG(h),
                                FM_KARG(inv_seps2), FM_KARG(p->hbuf));
                if (e != CL_SUCCESS ||
                    (e = enqueue2(p, p->k_diff, w, h, FM_HS_LOCAL)) != CL_SUCCESS)
                    return e;
            }
            *what = "linearising the brightness constraint";
            e = FM_SET_ARGS(p->k_deriv, 0, FM_KARG(p->img0[l]), FM_KARG(p->grad[0]),
                            FM_KARG(p->img1[l]), FM_KARG(p->grad[1]), FM_KARG(p->flow[cur]),
                            FM_KARG(w), FM_KARG(h), FM_KARG(a), FM_KARG(inv_deps2),
                            FM_KARG(p->hbuf), FM_KARG(p->split), FM_KARG(P), FM_KARG(ps));
            if (e != CL_SUCCESS || (e = enqueue2(p, p->k_deriv, w, h, FM_HS_LOCAL)) != CL_SUCCESS)
                return e;
            *what = "running the SOR sweeps";
            const int fused = (int64_t)w * h <= FM_HS_FUSED_PIXELS;
            cl_kernel ksor = fused ? p->k_sor_fused : p->k_sor;
            const cl_int iters = o->iterations;
            e = FM_SET_ARGS(ksor, 0, FM_KARG(p->split), FM_KARG(P), FM_KARG(ps), FM_KARG(h),
                            FM_KARG(omega));
            if (fused) {
                const size_t one = 128;
                if (e == CL_SUCCESS)
                    e = FM_SET_ARGS(ksor, 5, FM_KARG(iters));
                if (e != CL_SUCCESS || (e = clEnqueueNDRangeKernel(p->queue, ksor, 1, NULL, &one,
                                                                   &one, 0, NULL, NULL)))
                    return e;
            }
            for (int it = 0; it < o->iterations && !fused; ++it)
                for (cl_int colour = 0; colour < 2; ++colour) {
                    e = FM_SET_ARGS(p->k_sor, 5, FM_KARG(colour));
                    if (e != CL_SUCCESS ||
                        (e = enqueue2(p, p->k_sor, (size_t)(P - 2) / 8, h, FM_HS_LOCAL_VEC)) != CL_SUCCESS)
                        return e;
                }
            *what = "merging the SOR planes";
            e = FM_SET_ARGS(p->k_merge, 0, FM_KARG(p->split), FM_KARG(P), FM_KARG(ps),
                            FM_KARG(p->flow[cur]), FM_KARG(w), FM_KARG(h));
            if (e != CL_SUCCESS || (e = enqueue2(p, p->k_merge, w, h, FM_HS_LOCAL)) != CL_SUCCESS)
                return e;
            if (msize) {
                *what = "median-filtering the flow";
                e = FM_SET_ARGS(p->k_median, 0, FM_KARG(p->flow[cur]), FM_KARG(p->flow[1 - cur]),
                                FM_KARG(w), FM_KARG(h), FM_KARG(msize));
                if (e != CL_SUCCESS ||
                    (e = enqueue2(p, p->k_median, (size_t)(w + 15) / 16, h, FM_HS_LOCAL_VEC)) != CL_SUCCESS)
                    return e;
                cur = 1 - cur;
            }
        }
    }
    *cur_out = cur;
    return CL_SUCCESS;
}

/* The report of a run (flowmotion.h): the flow's size against the reach of
 * the pyramid. */
static void make_report(fm_flow_plan *p, const float *flow)
{
    const size_t npix = (size_t)p->lw[0] * p->lh[0];
    fm_flow_report *r = &p->report;
    r->levels = p->levels;
    r->levels_auto = p->levels_auto;
    r->reach = FM_HS_REACH_PX * ldexp(1.0, p->levels - 1);
    const double half2 = 0.25 * r->reach * r->reach;
    double max2 = 0;
    size_t near = 0;
    for (size_t i = 0; i < npix; ++i) {
        const double u = flow[2 * i], v = flow[2 * i + 1], m2 = u * u + v * v;
        max2 = m2 > max2 ? m2 : max2;
        near += m2 > half2;
    }
    r->max_flow = sqrt(max2);
    r->near_fraction = (double)near / (double)npix;
    r->flags = 0;
    if (r->near_fraction > FM_HS_NEAR_SHARE)
        r->flags |= FM_FLOW_NEAR_REACH;
    if (p->options.levels != 0 && p->options.levels < p->levels_auto)
        r->flags |= FM_FLOW_FEW_LEVELS;
    ++r->runs;
}

fm_status fm_flow_plan_run(fm_flow_plan *p, const float *frame0, const float *frame1,
                           float *flow_out)
{
    if (!p)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_flow_plan_run: plan is NULL");
    if (!frame0 || !frame1 || !flow_out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_flow_plan_run: %s is NULL",
                        !frame0 ? "frame0" : !frame1 ? "frame1" : "flow_out");
    fm_status s = fm__check_fork("fm_flow_plan_run");
    if (s != FM_OK)
        return s;
    const int32_t w = p->lw[0];
    const size_t npix = (size_t)w * p->lh[0];
    float lo = INFINITY, hi = -INFINITY;
    s = scan_frame(frame0, npix, w, "frame0", &lo, &hi);
    if (s == FM_OK)
        s = scan_frame(frame1, npix, w, "frame1", &lo, &hi);
    if (s != FM_OK)
        return s;
    /* constant frames: any scale gives zero gradients and the zero flow */
    const double range = (double)hi - (double)lo;
    const double scale = range > 0 ? 1.0 / range : 1.0;

    cl_int e = clEnqueueWriteBuffer(p->queue, p->img0[0], CL_TRUE, 0, npix * sizeof(float),
                                    frame0, 0, NULL, NULL);
    if (e == CL_SUCCESS)
        e = clEnqueueWriteBuffer(p->queue, p->img1[0], CL_TRUE, 0, npix * sizeof(float), frame1,
                                 0, NULL, NULL);
    if (e != CL_SUCCESS)
        return fm__fail_cl(e, "uploading the frames");
    int cur = 0;
    const char *what = "";
    e = enqueue_schedule(p, lo, scale, &cur, &what);
    if (e != CL_SUCCESS) {
        clFinish(p->queue);
        return fm__fail_cl(e, what);
    }
    e = clEnqueueReadBuffer(p->queue, p->flow[cur], CL_TRUE, 0, npix * 2 * sizeof(float),
                            flow_out, 0, NULL, NULL);
    if (e != CL_SUCCESS)
        return fm__fail_cl(e, "reading the flow back");
    make_report(p, flow_out);
    return FM_OK;
}
