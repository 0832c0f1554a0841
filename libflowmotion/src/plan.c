/* plan.c - a plan fixes the field shape and the camera, owns the command
 * queue, the kernel objects and every buffer (the passes that use them are
 * in passes.c), and binds the caller's field for one call. Nothing is
 * allocated after fm_plan_create (except the robust buffers, on first use:
 * robust.c). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "passes.h"

void fm_options_init(fm_options *o)
{
    if (!o)
        return;
    memset(o, 0, sizeof *o);
    o->struct_size = sizeof *o;
    o->spacing = 8;
    o->mask_size = 7;
    o->separable = 0;
    o->sigma_n = 0.0;
    o->seed = 0;
    o->max_iterations = 100;
    o->pixel_check = 1;
    o->covariance = 1;
}

static fm_status check_options(const fm_options *o, int32_t width, int32_t height)
{
    if (o->spacing < 1)
        return fm__fail(FM_ERR_INVALID_ARGUMENT, "option spacing must be >= 1, got %d",
                        (int)o->spacing);
    const int kmin = o->separable ? 5 : 3;
    if (o->mask_size < kmin || o->mask_size > 31 || o->mask_size % 2 == 0)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "option mask_size must be odd and in %d..31%s, got %d", kmin,
                        o->separable ? " for a separable mask" : "", (int)o->mask_size);
    if (o->mask_size > width || o->mask_size > height) {
        /* name the field and what it needs (the mask is usually the default
         * one, which the caller never chose) */
        const int k = (int)o->mask_size, side = width < height ? (int)width : (int)height;
        const int kfit = side % 2 ? side : side - 1; /* the largest odd mask that fits */
        const char *which = k == 7 ? "default " : "";
        if (kfit >= kmin)
            return fm__fail(FM_ERR_INVALID_ARGUMENT,
                            "the %d x %d field is too small for the subspace constraints with "
                            "the %s%d x %d%s mask (it needs at least %d x %d pixels; every plan "
                            "prepares them): set option mask_size to an odd value from %d to %d",
                            (int)width, (int)height, which, k, k,
                            o->separable ? " separable" : "", k, k, kmin, kfit);
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "the %d x %d field is too small for the subspace constraints with the "
                        "%s%d x %d separable mask (it needs at least %d x %d pixels, and a "
                        "separable mask at least 5 x 5; every plan prepares them): set option "
                        "separable to 0 and mask_size to 3",
                        (int)width, (int)height, which, k, k, k, k);
    }
    if (o->separable != 0 && o->separable != 1)
        return fm__fail(FM_ERR_INVALID_ARGUMENT, "option separable must be 0 or 1, got %d",
                        (int)o->separable);
    if (!isfinite(o->sigma_n) || o->sigma_n > 1e9)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "option sigma_n (flow noise, pixels) must be finite and at most 1e9 "
                        "(<= 0: estimate it), got %g", o->sigma_n);
    if (o->max_iterations < 1)
        return fm__fail(FM_ERR_INVALID_ARGUMENT, "option max_iterations must be >= 1, got %d",
                        (int)o->max_iterations);
    if (o->pixel_check != 0 && o->pixel_check != 1)
        return fm__fail(FM_ERR_INVALID_ARGUMENT, "option pixel_check must be 0 or 1, got %d",
                        (int)o->pixel_check);
    if (o->covariance != 0 && o->covariance != 1)
        return fm__fail(FM_ERR_INVALID_ARGUMENT, "option covariance must be 0 or 1, got %d",
                        (int)o->covariance);
    return FM_OK;
}

/* The camera's image must be representable in the kernels' float32
 * coordinates and flows (flowmotion.h, FM_CAMERA_*). The model u = (1/Z)
 * A T + B Omega mixes terms of degree 0, 1 and 2 in the normalised
 * coordinates ([BH] eq. 8): at |x| = 1024 the degree-0 ones are 2^-20 ~
 * 8 FLT_EPSILON of the degree-2 ones, and float32 flow (relative rounding
 * FLT_EPSILON) holds no information below that (at |x| = 3e4, fx = 1e-3
 * px, bh-general was 24 degrees off; fx = 1e-6 px also overflows float32
 * in q q^T). Likewise a cone of viewing directions of angular radius r
 * leaves the quadratic terms (rotation, and the translation's expansion
 * against its lateral part) at ~r^2 of the flow: r >= 2^-10 keeps them at
 * >= 8 FLT_EPSILON (fx = 1e6 px on 64 x 48, r = 3e-5, was 57 degrees off;
 * fx = 1e30 underflows the coordinates). The limits are on the geometry
 * alone; how well a given field decides T within them is what the
 * condition, evidence and ambiguity flags report. */
static double dir_angle(const double a[3], const double b[3])
{
    const double c0 = a[1] * b[2] - a[2] * b[1], c1 = a[2] * b[0] - a[0] * b[2],
                 c2 = a[0] * b[1] - a[1] * b[0];
    return atan2(sqrt(c0 * c0 + c1 * c1 + c2 * c2), a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
}

static fm_status check_camera(const fm_camera *c, int32_t width, int32_t height)
{
    if (!(isfinite(c->fx) && c->fx > 0) || !(isfinite(c->fy) && c->fy > 0))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "camera focal lengths must be finite and positive, got fx=%g fy=%g",
                        c->fx, c->fy);
    if (!isfinite(c->cx) || !isfinite(c->cy))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "camera principal point must be finite, got cx=%g cy=%g", c->cx, c->cy);
    const double x0 = -c->cx / c->fx, x1 = (width - 1 - c->cx) / c->fx;
    const double y0 = -c->cy / c->fy, y1 = (height - 1 - c->cy) / c->fy;
    const double xm = fmax(fabs(x0), fabs(x1)), ym = fmax(fabs(y0), fabs(y1));
    if (!(xm <= FM_CAMERA_MAX_NORMALISED && ym <= FM_CAMERA_MAX_NORMALISED))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "camera fx=%g fy=%g cx=%g cy=%g: the %d x %d image reaches normalised "
                        "coordinates |x| = %.3g, |y| = %.3g ((pixel - principal point) / focal "
                        "length); the float32 kernels hold the motion model only up to %g (a "
                        "field of view below 179.9 degrees): check the focal length (pixels) "
                        "and the principal point", c->fx, c->fy, c->cx, c->cy, (int)width,
                        (int)height, xm, ym, FM_CAMERA_MAX_NORMALISED);
    /* the cone of viewing directions: its largest angle from the central
     * direction, at a corner (the angle to a fixed direction is quasi-convex
     * on the image plane) */
    const double centre[3] = {0.5 * (x0 + x1), 0.5 * (y0 + y1), 1.0};
    double spread = 0;
    for (int k = 0; k < 4; ++k) {
        const double corner[3] = {k & 1 ? x1 : x0, k & 2 ? y1 : y0, 1.0};
        spread = fmax(spread, dir_angle(centre, corner));
    }
    if (!(spread >= FM_CAMERA_MIN_SPREAD_RAD))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "camera fx=%g fy=%g cx=%g cy=%g: the %d x %d image spans viewing "
                        "directions only %.3g rad from its centre (a field of view of %.3g "
                        "degrees); the float32 kernels need at least %g rad (0.11 degrees) to "
                        "hold the model's quadratic terms: check the focal length (pixels)",
                        c->fx, c->fy, c->cx, c->cy, (int)width, (int)height, spread,
                        2 * spread * 180 / 3.14159265358979323846, FM_CAMERA_MIN_SPREAD_RAD);
    return FM_OK;
}

static fm_status make_buffer(fm_plan *p, size_t bytes, cl_mem *out, const char *what)
{
    /* Refuse what the device cannot hold up front: some drivers allocate
     * lazily and would fail later, inside a kernel launch. */
    if (p->ctx->max_alloc && bytes > p->ctx->max_alloc)
        return fm__fail(FM_ERR_OUT_OF_MEMORY,
                        "%s: %zu bytes exceed the device's largest allocation (%llu bytes)",
                        what, bytes, (unsigned long long)p->ctx->max_alloc);
    cl_int err;
    *out = clCreateBuffer(p->ctx->cl, CL_MEM_READ_WRITE, bytes, NULL, &err);
    if (err != CL_SUCCESS) {
        fm_status s = fm__fail_cl(err, what);
        return s;
    }
    return FM_OK;
}

fm_status fm_plan_create(fm_context *ctx, int32_t width, int32_t height,
                         const fm_camera *camera, const fm_options *options, fm_plan **out)
{
    if (!out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_plan_create: out is NULL");
    *out = NULL;
    if (!ctx || !camera)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_plan_create: %s is NULL",
                        !ctx ? "context" : "camera");
    fm_status s = fm__check_fork("fm_plan_create");
    if (s != FM_OK)
        return s;
    if (width < 3 || height < 3)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "field must be at least 3 x 3 pixels, got width=%d height=%d",
                        (int)width, (int)height);
    /* pixel counts and indices are 32-bit signed on the device and in the
     * host's kernel arguments (width * height as cl_int) */
    if ((int64_t)width * height > INT32_MAX)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "field of %d x %d pixels exceeds the limit of 2^31 - 1 pixels",
                        (int)width, (int)height);
    if ((s = check_camera(camera, width, height)) != FM_OK)
        return s;
    fm_options opt;
    fm_options_init(&opt);
    if (options) {
        if (options->struct_size != sizeof(fm_options))
            return fm__fail(FM_ERR_INVALID_ARGUMENT,
                            "options were not initialised with fm_options_init");
        opt = *options;
    }
    if ((s = check_options(&opt, width, height)) != FM_OK)
        return s;

    fm_plan *p = calloc(1, sizeof *p);
    if (!p)
        return fm__fail(FM_ERR_OUT_OF_MEMORY, "fm_plan_create: out of host memory");
    p->ctx = ctx;
    fm__context_retain(ctx); /* released by fm_plan_destroy, also on failure below */
    p->width = width;
    p->height = height;
    p->camera = *camera;
    p->options = opt;
    /* moments pass: at least ~4096 pixels per work-item (kernels/moments.cl) */
    p->rows_per_item = 4096 / width;
    p->rows_per_item = p->rows_per_item < 1 ? 1 : p->rows_per_item > 16 ? 16 : p->rows_per_item;
    p->moment_items = (height + p->rows_per_item - 1) / p->rows_per_item;
    p->cam_args.inv_fx = 1.0 / camera->fx;
    p->cam_args.inv_fy = 1.0 / camera->fy;
    p->cam_args.cx = camera->cx;
    p->cam_args.cy = camera->cy;

    cl_int err;
    p->queue = clCreateCommandQueue(ctx->cl, ctx->device, 0, &err);
    if (err != CL_SUCCESS) {
        s = fm__fail_cl(err, "clCreateCommandQueue");
        goto fail;
    }
    const char *names[] = {"fm_moments",     "fm_moments_t", "fm_depth",
                           "fm_constraints", "fm_constraints_dense", "fm_given_t",
                           "fm_evidence", "fm_lagrange", "fm_jacobian", "fm_gn_sums",
                           "fm_lagcorr"};
    cl_kernel *kernels[] = {&p->k_moments,     &p->k_moments_t,         &p->k_depth,
                            &p->k_constraints, &p->k_constraints_dense, &p->k_given_t,
                            &p->k_evidence, &p->k_lagrange, &p->k_jacobian, &p->k_gn_sums,
                            &p->k_lagcorr};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; ++i) {
        *kernels[i] = clCreateKernel(ctx->program, names[i], &err);
        if (err != CL_SUCCESS) {
            s = fm__fail_cl(err, "clCreateKernel");
            goto fail;
        }
    }
    const size_t npix = (size_t)width * height;
    /* the caller's flow is wrapped, not copied, but it must still fit one
     * device allocation */
    if (ctx->max_alloc && npix * 2 * sizeof(float) > ctx->max_alloc) {
        s = fm__fail(FM_ERR_OUT_OF_MEMORY,
                     "a %d x %d flow field (%zu bytes) would exceed the device's largest "
                     "allocation (%llu bytes)", (int)width, (int)height, npix * 2 * sizeof(float),
                     (unsigned long long)ctx->max_alloc);
        goto fail;
    }
    /* one scratch buffer for the per-row partials of whichever pass runs */
    p->k = opt.mask_size;
    p->spacing = opt.spacing;
    p->ncx = (width - p->k) / p->spacing + 1;
    p->ncy = (height - p->k) / p->spacing + 1;
    /* batches of up to max_batch fields share one moments launch; their
     * partials take at most ~8 MiB */
    p->max_batch = (size_t)(8u << 20) / ((size_t)height * FM_NMOM * sizeof(double));
    if (p->max_batch < 1)
        p->max_batch = 1;
    if (p->max_batch > 256)
        p->max_batch = 256;
    size_t nd = p->max_batch * (size_t)height * FM_NMOM;
    if ((size_t)p->ncy * FM_NCON > nd)
        nd = (size_t)p->ncy * FM_NCON;
    /* the covariance passes (covariance.c): the Jacobian sums and the
     * residual correlations from every n-th row, keeping at least
     * FM_COV_PIXELS pixels (every row of fields up to twice that) */
    {
        const int64_t np = (int64_t)width * height, step = np / FM_COV_PIXELS;
        const int64_t cap = height / 8 > 1 ? height / 8 : 1; /* >= 8 rows */
        p->cov_row_step = (int32_t)(step < 1 ? 1 : step > cap ? cap : step);
        p->lag_row_step = p->cov_row_step;
    }
    if ((size_t)height * FM_NCOV > nd)
        nd = (size_t)height * FM_NCOV;
    const size_t lag_rows = ((size_t)height + p->lag_row_step - 1) / p->lag_row_step;
    if (lag_rows * FM_NLAGROW > nd)
        nd = lag_rows * FM_NLAGROW;
    const size_t ncon = (size_t)p->ncx * p->ncy;
    p->partial_doubles = nd;
    if ((s = make_buffer(p, 64, &p->dummy_mask, "allocating the mask placeholder")) ||
        (s = make_buffer(p, nd * sizeof(double), &p->partial, "allocating the partials buffer")) ||
        (s = make_buffer(p, (size_t)p->k * ((p->k + 7) & ~7) * sizeof(float), &p->coef,
                         "allocating the mask coefficients")) ||
        (s = make_buffer(p, (size_t)width * sizeof(float), &p->xt, "allocating coordinates")) ||
        (s = make_buffer(p, (size_t)width * sizeof(float), &p->xs, "allocating coordinates")) ||
        (s = make_buffer(p, (size_t)height * sizeof(float), &p->yt, "allocating coordinates")) ||
        (s = make_buffer(p, (size_t)height * sizeof(float), &p->ys, "allocating coordinates")) ||
        (s = make_buffer(p, npix * sizeof(float), &p->cov_res,
                         "allocating the residual image (covariance)")) ||
        (s = make_buffer(p, ncon * 4 * sizeof(float), &p->taus,
                         "allocating the constraint vectors (covariance)")))
        goto fail;
    p->partial_host = malloc(nd * sizeof(double));
    p->batch_moments = malloc(p->max_batch * sizeof(fm_moments));
    p->tau_host = malloc(ncon * 4 * sizeof(float));
    p->con_r = malloc(ncon * sizeof(float));
    p->con_w = malloc(ncon * sizeof(float));
    p->con_sel = malloc(ncon * sizeof(float));
    p->con_keep = malloc(ncon);
    p->con_noise = malloc(ncon * 5 * sizeof(double));
    p->con_noise_ready = 0;
    /* the direction search's lattice (fm__general_fit, sphere.c) */
    p->lattice = malloc((size_t)(FM_LATTICE_MAX_GRID + fm__lattice_neq(FM_LATTICE_MAX_GRID)) *
                        sizeof *p->lattice);
    if (!p->tau_host || !p->con_r || !p->con_w || !p->con_sel || !p->con_keep || !p->con_noise ||
        !p->lattice) {
        s = fm__fail(FM_ERR_OUT_OF_MEMORY, "fm_plan_create: out of host memory");
        goto fail;
    }
    float *tab = malloc(sizeof(float) * (size_t)(width > height ? width : height) * 2);
    if (!p->partial_host || !tab || !p->batch_moments) {
        free(tab);
        s = fm__fail(FM_ERR_OUT_OF_MEMORY, "fm_plan_create: out of host memory");
        goto fail;
    }
    /* coordinate tables of kernels/moments.cl, rounded once from double */
    for (int32_t c = 0; c < width; ++c) {
        const double x = (c - camera->cx) / camera->fx;
        tab[c] = (float)x;
        tab[width + c] = (float)(x / camera->fy);
    }
    err = clEnqueueWriteBuffer(p->queue, p->xt, CL_TRUE, 0, sizeof(float) * width, tab, 0, NULL,
                               NULL);
    err |= clEnqueueWriteBuffer(p->queue, p->xs, CL_TRUE, 0, sizeof(float) * width, tab + width,
                                0, NULL, NULL);
    for (int32_t r = 0; r < height; ++r) {
        const double y = (r - camera->cy) / camera->fy;
        tab[r] = (float)y;
        tab[height + r] = (float)(y / camera->fx);
    }
    err |= clEnqueueWriteBuffer(p->queue, p->yt, CL_TRUE, 0, sizeof(float) * height, tab, 0,
                                NULL, NULL);
    err |= clEnqueueWriteBuffer(p->queue, p->ys, CL_TRUE, 0, sizeof(float) * height,
                                tab + height, 0, NULL, NULL);
    free(tab);
    if (err != CL_SUCCESS) {
        s = fm__fail_cl(err, "uploading the coordinate tables");
        goto fail;
    }
    if ((s = fm__plan_init_subspace(p)) != FM_OK)
        goto fail;
    *out = p;
    return FM_OK;
fail:
    fm_plan_destroy(p);
    return s;
}

static void robust_free_host(fm_plan *p);

/* The plan's own host memory, its reference to the context and the plan
 * itself: the last step of fm_plan_destroy, in a forked child as in the
 * process that made the plan. */
static void free_plan_memory(fm_plan *p)
{
    free(p->partial_host);
    free(p->batch_moments);
    free(p->tau_host);
    free(p->con_r);
    free(p->con_w);
    free(p->con_sel);
    free(p->con_keep);
    free(p->con_noise);
    free(p->lattice);
    fm__context_release(p->ctx);
    free(p);
}

void fm_plan_destroy(fm_plan *p)
{
    if (!p)
        return;
    if (fm__forked()) {
        /* a forked child: the OpenCL objects are the parent's runtime's,
         * which cannot run here (see flowmotion.h, FORK) */
        robust_free_host(p);
        free_plan_memory(p);
        return;
    }
    if (p->queue)
        clFinish(p->queue);
    fm__plan_unbind(p);
    fm__robust_release(p);
    cl_mem bufs[] = {p->dummy_mask, p->partial, p->coef, p->xt, p->xs, p->yt, p->ys,
                     p->cov_res, p->taus};
    for (size_t i = 0; i < sizeof bufs / sizeof bufs[0]; ++i)
        if (bufs[i])
            clReleaseMemObject(bufs[i]);
    cl_kernel ks[] = {p->k_moments,     p->k_moments_t,         p->k_depth,
                      p->k_constraints, p->k_constraints_dense, p->k_given_t,
                      p->k_evidence, p->k_lagrange, p->k_jacobian, p->k_gn_sums,
                      p->k_lagcorr};
    for (size_t i = 0; i < sizeof ks / sizeof ks[0]; ++i)
        if (ks[i])
            clReleaseKernel(ks[i]);
    if (p->queue)
        clReleaseCommandQueue(p->queue);
    free_plan_memory(p);
}

/* The robust buffers (residuals, weights, their host scratch) and kernels,
 * owned by the plan and made on the first robust call (robust.c, auto.c):
 * 4 floats + 1 byte a pixel on the host, 3 floats on the device; and the
 * tile scratch of the least-median starts (FM_TILES^2 tiles, ~0.3 MB). */
fm_status fm__robust_prepare(fm_plan *p)
{
    if (p->res && p->wts && p->sel && p->sel_counts && p->k_residuals && p->k_weights &&
        p->k_moments_w && p->k_irls && p->res_host &&
        p->sample && p->inliers && p->tile_tm && p->tile_prep && p->tile_err && p->tile_usable)
        return FM_OK;
    /* a previous attempt may have failed half-way: start clean */
    fm__robust_release(p);
    const size_t npix = (size_t)p->width * p->height;
    cl_int err;
    fm_status s = FM_OK;
    p->res = clCreateBuffer(p->ctx->cl, CL_MEM_READ_WRITE, npix * sizeof(float), NULL, &err);
    if (err == CL_SUCCESS)
        p->wts = clCreateBuffer(p->ctx->cl, CL_MEM_READ_WRITE, npix * sizeof(float), NULL, &err);
    if (err == CL_SUCCESS)
        p->sel = clCreateBuffer(p->ctx->cl, CL_MEM_READ_WRITE, npix * sizeof(float), NULL, &err);
    if (err == CL_SUCCESS)
        p->sel_counts = clCreateBuffer(p->ctx->cl, CL_MEM_READ_WRITE, 3 * sizeof(cl_int), NULL,
                                       &err);
    if (err != CL_SUCCESS)
        s = fm__fail_cl(err, "allocating the robust buffers");
    if (s == FM_OK) {
        p->k_residuals = clCreateKernel(p->ctx->program, "fm_residuals", &err);
        if (err == CL_SUCCESS)
            p->k_weights = clCreateKernel(p->ctx->program, "fm_weights", &err);
        if (err == CL_SUCCESS)
            p->k_moments_w = clCreateKernel(p->ctx->program, "fm_moments_w", &err);
        if (err == CL_SUCCESS)
            p->k_irls = clCreateKernel(p->ctx->program, "fm_irls", &err);
        if (err != CL_SUCCESS)
            s = fm__fail_cl(err, "clCreateKernel (robust)");
    }
    if (s == FM_OK) {
        p->res_host = malloc(npix * sizeof(float));
        p->sample = malloc(2 * npix * sizeof(float)); /* two images of scratch (auto.c) */
        p->inliers = malloc(npix);
        const size_t nt = (size_t)FM_TILES * FM_TILES;
        p->tile_tm = malloc(nt * sizeof *p->tile_tm);
        p->tile_prep = malloc(nt * FM_REGION_BYTES);
        p->tile_err = malloc(nt * sizeof *p->tile_err);
        p->tile_usable = malloc(nt * sizeof *p->tile_usable);
        if (!p->res_host || !p->sample || !p->inliers || !p->tile_tm || !p->tile_prep ||
            !p->tile_err || !p->tile_usable)
            s = fm__fail(FM_ERR_OUT_OF_MEMORY, "out of host memory for robust estimation");
    }
    if (s != FM_OK)
        fm__robust_release(p);
    return s;
}

void fm__robust_release(fm_plan *p)
{
    if (p->res)
        clReleaseMemObject(p->res);
    if (p->wts)
        clReleaseMemObject(p->wts);
    if (p->sel)
        clReleaseMemObject(p->sel);
    if (p->sel_counts)
        clReleaseMemObject(p->sel_counts);
    if (p->k_residuals)
        clReleaseKernel(p->k_residuals);
    if (p->k_weights)
        clReleaseKernel(p->k_weights);
    if (p->k_moments_w)
        clReleaseKernel(p->k_moments_w);
    if (p->k_irls)
        clReleaseKernel(p->k_irls);
    p->res = p->wts = p->sel = p->sel_counts = NULL;
    p->k_residuals = p->k_weights = p->k_moments_w = p->k_irls = NULL;
    robust_free_host(p);
}

/* the host half of the robust buffers (also all a forked child can free) */
static void robust_free_host(fm_plan *p)
{
    free(p->res_host);
    free(p->sample);
    free(p->inliers);
    free(p->tile_tm);
    free(p->tile_prep);
    free(p->tile_err);
    free(p->tile_usable);
    p->res_host = p->sample = NULL;
    p->inliers = NULL;
    p->tile_tm = NULL;
    p->tile_prep = NULL;
    p->tile_err = NULL;
    p->tile_usable = NULL;
}

/* Zero copy: on a CPU device the kernels read the caller's memory in place
 * (PoCL uses a CL_MEM_USE_HOST_PTR buffer's pointer as its storage). Making
 * the buffer object allocates no data; it is released before the call
 * returns, after the queue has finished, so the caller's array is never
 * used after the call. */
fm_status fm__plan_bind(fm_plan *p, const float *flow, const uint8_t *mask)
{
    const size_t npix = (size_t)p->width * p->height;
    return fm__plan_bind_range(p, flow, npix * 2, mask, npix);
}

fm_status fm__plan_bind_range(fm_plan *p, const float *flow, size_t nfloats, const uint8_t *mask,
                              size_t nbytes_mask)
{
    /* every execute call binds its field before its first OpenCL call */
    fm_status s = fm__check_fork("executing a plan");
    if (s != FM_OK)
        return s;
    cl_int err;
    fm__plan_unbind(p);
    p->field.flow = clCreateBuffer(p->ctx->cl, CL_MEM_READ_ONLY | CL_MEM_USE_HOST_PTR,
                                   nfloats * sizeof(float), (void *)flow, &err);
    if (err != CL_SUCCESS) {
        p->field.flow = NULL;
        return fm__fail_cl(err, "wrapping the flow field");
    }
    if (mask) {
        p->field.mask = clCreateBuffer(p->ctx->cl, CL_MEM_READ_ONLY | CL_MEM_USE_HOST_PTR,
                                       nbytes_mask, (void *)mask, &err);
        if (err != CL_SUCCESS) {
            p->field.mask = NULL;
            fm__plan_unbind(p);
            return fm__fail_cl(err, "wrapping the mask");
        }
    }
    return FM_OK;
}

void fm__plan_unbind(fm_plan *p)
{
    if (p->field.flow || p->field.mask)
        clFinish(p->queue);
    if (p->field.flow)
        clReleaseMemObject(p->field.flow);
    if (p->field.mask)
        clReleaseMemObject(p->field.mask);
    p->field.flow = p->field.mask = NULL;
}

/* Common validation of the arrays passed to an execute call. */
static fm_status check_exec(const fm_plan *p, const float *flow, const char *fn)
{
    if (!p)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "%s: plan is NULL", fn);
    if (!flow)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "%s: flow is NULL", fn);
    return fm__check_fork(fn);
}

fm_status fm_plan_moments(fm_plan *p, const float *flow, const uint8_t *mask, fm_moments *out)
{
    fm_status s = check_exec(p, flow, "fm_plan_moments");
    if (s != FM_OK)
        return s;
    if (!out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_plan_moments: out is NULL");
    if ((s = fm__plan_bind(p, flow, mask)) != FM_OK)
        return s;
    s = fm__pass_moments(p, &p->field, 1, out);
    fm__plan_unbind(p);
    return s;
}

fm_status fm_plan_depth(fm_plan *p, const float *flow, const uint8_t *mask,
                        const fm_motion *motion, float *depth)
{
    fm_status s = check_exec(p, flow, "fm_plan_depth");
    if (s != FM_OK)
        return s;
    if (!motion || !depth)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_plan_depth: %s is NULL",
                        !motion ? "motion" : "depth");
    const double *T = motion->T, *w = motion->omega;
    for (int i = 0; i < 3; ++i)
        if (!isfinite(T[i]) || !isfinite(w[i]))
            return fm__fail(FM_ERR_INVALID_ARGUMENT, "fm_plan_depth: motion is not finite");
    const double tn = sqrt(T[0] * T[0] + T[1] * T[1] + T[2] * T[2]);
    if (T[0] == 0 && T[1] == 0 && T[2] == 0)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "fm_plan_depth: the motion has no translation (T = 0), so depth is "
                        "undefined; estimate with a method that recovers T");
    /* as fm_plan_rotation_given: |T|^2 must be a normal double (T = 1e200 x
     * (1, 1, 1) overflowed to |T| = inf and gave T / |T| = 0: NaN depth) */
    if (!(tn >= FM_T_NORM_MIN && tn <= FM_T_NORM_MAX))
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "fm_plan_depth: |T| = %g is outside [%g, %g] (its square overflows or "
                        "underflows); pass T as a direction of moderate length (the depth is "
                        "in units of |T|)", tn, FM_T_NORM_MIN, FM_T_NORM_MAX);
    /* the rotational flow B Omega ([BH] eq. 8) at the image's pixels, in
     * pixels: beyond the 1e9 of any valid flow (and of float32, in which the
     * kernel works) the depth would be 0 or NaN everywhere (Omega = 1e39) */
    {
        const fm_camera *c = &p->camera;
        const double xm = fmax(fabs(c->cx), fabs(p->width - 1 - c->cx)) / c->fx;
        const double ym = fmax(fabs(c->cy), fabs(p->height - 1 - c->cy)) / c->fy;
        const double wm = fmax(fabs(w[0]), fmax(fabs(w[1]), fabs(w[2])));
        const double rot = wm * (1 + xm * xm + ym * ym + xm * ym + xm + ym) * fmax(c->fx, c->fy);
        if (!(rot <= 1e9))
            return fm__fail(FM_ERR_INVALID_ARGUMENT,
                            "fm_plan_depth: Omega = (%g, %g, %g) rad/frame makes a rotational "
                            "flow of up to %.3g pixels/frame on this camera, beyond the 1e9 of "
                            "any valid flow: not a motion this field can have", w[0], w[1],
                            w[2], rot);
    }
    if ((s = fm__plan_bind(p, flow, mask)) != FM_OK)
        return s;
    /* into the plan's residual image (p->cov_res, a float per pixel: scratch
     * of one call, free between calls), then read into the caller's array:
     * no buffer object per call (the kernel writes every pixel) */
    const size_t bytes = (size_t)p->width * p->height * sizeof(float);
    cl_int err = CL_SUCCESS;
    const double tu[3] = {T[0] / tn, T[1] / tn, T[2] / tn};
    s = fm__pass_depth(p, &p->field, tu, w, p->cov_res);
    if (s == FM_OK)
        err = clEnqueueReadBuffer(p->queue, p->cov_res, CL_TRUE, 0, bytes, depth, 0, NULL, NULL);
    fm__plan_unbind(p);
    if (s != FM_OK)
        return s;
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "computing the depth map");
    return FM_OK;
}
