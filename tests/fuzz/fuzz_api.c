/* fuzz_api.c - libFuzzer harness for the public C entry points (issue 7).
 *
 * Each input describes one plan and one call on it: field size (3..48 per
 * side), camera (valid, extreme or raw doubles), options (valid or raw),
 * method (all 12 and invalid ids), mask (none, empty, full, random, sparse),
 * flow values (raw input bytes as floats, all-zero, all-equal specials such
 * as NaN / Inf / 1e30 / denormals / the 1e9 unknown boundary, rigid motion
 * with specials sprinkled in, pure rotation, a fronto-parallel plane, noise
 * of any magnitude) and the call: estimate, batch (also with strides, mask
 * strides and counts whose blocks cannot exist in memory: 2^62 + k floats
 * apart wrapped onto field 0 before issue 10), robust, depth, rotation
 * given T, moments, Horn-Schunck flow, device lookup and method names, and
 * plan / flow plan creation with raw 32-bit sizes.
 *
 * Beyond what ASan / UBSan catch, the harness aborts when a documented
 * promise of flowmotion.h is broken:
 *   - a status outside the enum, or a failure with an empty fm_last_error();
 *   - an FM_OK motion with a non-finite number, |T| != 1 when FM_FLAG_HAS_T
 *     (T = 0 otherwise), Omega != 0 without FM_FLAG_HAS_OMEGA, n_valid
 *     outside 1..W*H, eigenvalues not ascending, or another method id;
 *   - a second identical call giving a different answer (determinism);
 *   - fm_plan_estimate_batch disagreeing with fm_plan_estimate field by
 *     field, or *done not the index of the failing field; a block that
 *     cannot exist in memory not refused with FM_ERR_INVALID_ARGUMENT;
 *   - a plan size outside the documented range (>= 3 or >= 8 per side,
 *     fewer than 2^31 pixels) not refused with FM_ERR_INVALID_ARGUMENT;
 *   - a depth value other than NaN at an invalid pixel, a robust weight
 *     outside [0, 1] or non-zero at an invalid pixel;
 *   - a Horn-Schunck flow with a non-finite value on finite frames.
 * FM_FUZZ_SOFT=1 in the environment prints those checks instead of
 * aborting (to survey several findings in one run).
 *
 * KNOWN FINDINGS. A broken promise that was reported and is not fixed yet
 * (in sources this harness's author does not own) can be listed here and
 * tolerated with known(): printed once per run, it then does not stop the
 * fuzzer unless FM_FUZZ_STRICT=1. None is open now; the four findings so
 * far (K1-K4, tests/c/test_known_findings.c) are fixed and checked as
 * promises: K1 an option sigma_n above ~1e154 gave sigma_n = inf; K2 a
 * Horn-Schunck alpha below ~1e-19 gave a NaN flow; K4 batched bh-general
 * fields after the first got the first field's translation evidence (K3
 * came from the fault-injection test). */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <flowmotion.h>

static fm_context *g_ctx;
static int g_soft, g_strict;
static double g_sigma_option; /* options.sigma_n of the current plan (for messages) */

/* a known finding (see the header): 1 = tolerate it, after a note */
static __attribute__((unused)) int known(int id, const char *what)
{
    static int seen[8];
    if (g_strict)
        return 0;
    if (!seen[id]++)
        fprintf(stderr, "fuzz_api: known finding K%d (reported, not fixed): %s\n", id, what);
    return 1;
}

#define PROMISE(cond, ...)                                                                \
    do {                                                                                  \
        if (!(cond)) {                                                                    \
            fprintf(stderr, "fuzz_api: broken promise (%s:%d): %s\n  ", __FILE__,         \
                    __LINE__, #cond);                                                     \
            fprintf(stderr, __VA_ARGS__);                                                 \
            fprintf(stderr, "\n");                                                        \
            if (!g_soft)                                                                  \
                abort();                                                                  \
        }                                                                                 \
    } while (0)

/* ---- reading the input ------------------------------------------------- */
typedef struct {
    const uint8_t *p;
    size_t n, pos;
} reader;

static uint8_t rd8(reader *r) { return r->pos < r->n ? r->p[r->pos++] : 0; }
static uint16_t rd16(reader *r) { return (uint16_t)(rd8(r) | rd8(r) << 8); }
static uint32_t rd32(reader *r) { return (uint32_t)rd16(r) | (uint32_t)rd16(r) << 16; }
static uint64_t rd64(reader *r) { return (uint64_t)rd32(r) | (uint64_t)rd32(r) << 32; }
static double rdf64(reader *r)
{
    uint64_t b = rd64(r);
    double d;
    memcpy(&d, &b, sizeof d);
    return d;
}
static float rdf32(reader *r)
{
    uint32_t b = rd32(r);
    float f;
    memcpy(&f, &b, sizeof f);
    return f;
}
/* uniform in [lo, hi] from 16 bits */
static double rdu(reader *r, double lo, double hi) { return lo + (hi - lo) * rd16(r) / 65535.0; }

/* values that break arithmetic: the library must treat each honestly */
static const float specials[] = {
    0.0f, -0.0f, 1.0f, -1.0f, 0.5f, NAN, INFINITY, -INFINITY, 1e30f, -1e30f,
    1e9f, -1e9f, 1.00000006e9f /* first float above the unknown marker */, 1e10f,
    FLT_MAX, -FLT_MAX, FLT_MIN, 1e-40f /* denormal */, 1.4e-45f /* smallest denormal */,
    -1e-40f, 1e-20f, 3.0f, 1e4f, -123.25f};
#define NSPECIAL (sizeof specials / sizeof specials[0])
static float special(reader *r) { return specials[rd8(r) % NSPECIAL]; }

/* a small generator for per-pixel variation, seeded from the input */
static uint64_t mix(uint64_t *s)
{
    *s += 0x9E3779B97F4A7C15ull;
    uint64_t z = *s;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}
static double unif(uint64_t *s) { return (double)(mix(s) >> 11) / 9007199254740992.0; }

static const fm_method methods[] = {
    FM_METHOD_BH_TRANSLATION,    FM_METHOD_BH_ROTATION,        FM_METHOD_BH_LAGRANGE,
    FM_METHOD_BH_GENERAL,        FM_METHOD_BH_ML2,             FM_METHOD_BH_TRANSLATION_WZ,
    FM_METHOD_BH_TRANSLATION_UV, FM_METHOD_SUBSPACE_BIASED,    FM_METHOD_SUBSPACE_DITHERED,
    FM_METHOD_SUBSPACE_UNBIASED, FM_METHOD_SUBSPACE_WHITENED,  FM_METHOD_SUBSPACE_OPTIMIZED,
    (fm_method)0,                (fm_method)8,                 (fm_method)-1};
#define NMETHODS (sizeof methods / sizeof methods[0])

/* ---- building the inputs of a call -------------------------------------- */
static void make_camera(reader *r, int w, int h, fm_camera *cam)
{
    const uint8_t mode = rd8(r);
    if (mode < 160) { /* ordinary */
        cam->fx = rdu(r, 1.0, 4000.0);
        cam->fy = mode & 1 ? cam->fx : rdu(r, 1.0, 4000.0);
        cam->cx = rdu(r, -w, 2.0 * w);
        cam->cy = rdu(r, -h, 2.0 * h);
    } else if (mode < 220) { /* extreme but valid */
        static const double f[] = {1e-300, 1e-6, 1e-3, 0.1, 1e6, 1e12, 1e300, DBL_MAX};
        cam->fx = f[rd8(r) % 8];
        cam->fy = f[rd8(r) % 8];
        cam->cx = rd8(r) & 1 ? 1e12 : -0.5 * w;
        cam->cy = rd8(r) & 1 ? -1e12 : 0.5 * h;
    } else { /* raw bits: mostly invalid (NaN, <= 0, Inf) */
        cam->fx = rdf64(r);
        cam->fy = rdf64(r);
        cam->cx = rdf64(r);
        cam->cy = rdf64(r);
    }
}

static void make_options(reader *r, fm_options *o)
{
    fm_options_init(o);
    const uint8_t mode = rd8(r);
    o->spacing = 1 + rd8(r) % 12;
    o->mask_size = 3 + 2 * (rd8(r) % 8);
    o->separable = rd8(r) % 2;
    static const double sig[] = {0, -1, 1e-3, 0.1, 1, 1e6, 1e300, 5e-324};
    o->sigma_n = sig[rd8(r) % 8];
    o->seed = rd64(r);
    o->max_iterations = 1 + rd8(r) % 24;
    if (mode >= 232) { /* invalid or raw fields */
        switch (mode % 6) {
        case 0: o->spacing = (int32_t)rd32(r); break;
        case 1: o->mask_size = (int32_t)rd32(r); break;
        case 2: o->separable = (int32_t)rd32(r); break;
        case 3: o->sigma_n = rdf64(r); break;
        case 4: o->pixel_check = (int32_t)rd32(r); break;
        case 5: o->struct_size = rd32(r); break;
        }
    }
}

static void make_mask(reader *r, int w, int h, uint8_t *mask, int *use)
{
    const size_t n = (size_t)w * h;
    const uint8_t mode = rd8(r) % 8;
    *use = mode != 0 && mode != 1;
    uint64_t s = rd64(r);
    switch (mode) {
    case 2: memset(mask, 0, n); break;
    case 3: memset(mask, 1, n); break;
    case 4: for (size_t i = 0; i < n; ++i) mask[i] = (uint8_t)mix(&s); break;
    case 5: memset(mask, 0, n); mask[mix(&s) % n] = 7; break;
    case 6: /* a few pixels */
        memset(mask, 0, n);
        for (int k = rd8(r) % 24; k > 0; --k) mask[mix(&s) % n] = 1;
        break;
    case 7: /* one image half */
        for (size_t i = 0; i < n; ++i) mask[i] = (uint8_t)((int)(i % w) < w / 2);
        break;
    default: break;
    }
}

/* u = (1/Z) A T + B Omega in normalised units, in pixels */
static void rigid(int w, int h, const fm_camera *cam, const double T[3], const double om[3],
                  double zmin, double zmax, uint64_t *s, float *flow)
{
    const double fx = isfinite(cam->fx) && cam->fx > 0 ? cam->fx : 100;
    const double fy = isfinite(cam->fy) && cam->fy > 0 ? cam->fy : 100;
    const double cx = isfinite(cam->cx) ? cam->cx : 0, cy = isfinite(cam->cy) ? cam->cy : 0;
    for (int r = 0; r < h; ++r)
        for (int c = 0; c < w; ++c) {
            const double Z = zmin + (zmax - zmin) * unif(s);
            const double x = (c - cx) / fx, y = (r - cy) / fy;
            const double u = (-T[0] + x * T[2]) / Z + om[0] * x * y - om[1] * (1 + x * x) +
                             om[2] * y;
            const double v = (-T[1] + y * T[2]) / Z + om[0] * (1 + y * y) - om[1] * x * y -
                             om[2] * x;
            flow[2 * ((size_t)r * w + c)] = (float)(u * fx);
            flow[2 * ((size_t)r * w + c) + 1] = (float)(v * fy);
        }
}

static void make_flow(reader *r, int w, int h, const fm_camera *cam, float *flow)
{
    const size_t nf = (size_t)w * h * 2;
    const uint8_t mode = rd8(r) % 9;
    uint64_t s = rd64(r);
    double T[3] = {0, 0, 0}, om[3] = {0, 0, 0};
    switch (mode) {
    case 0: { /* the input's own bytes as floats, cyclically */
        const size_t avail = (r->n - r->pos) / 4;
        if (avail == 0) {
            memset(flow, 0, nf * sizeof(float));
            break;
        }
        const size_t start = r->pos;
        for (size_t i = 0; i < nf; ++i) {
            memcpy(&flow[i], r->p + start + 4 * (i % avail), 4);
        }
        break;
    }
    case 1: memset(flow, 0, nf * sizeof(float)); break;
    case 2: { /* all equal */
        const float u = special(r), v = special(r);
        for (size_t i = 0; i < nf; i += 2) {
            flow[i] = u;
            flow[i + 1] = v;
        }
        break;
    }
    case 3: /* rigid motion, then specials sprinkled in */
    case 4: /* pure rotation */
    case 5: /* fronto-parallel plane (constant depth), pure translation */
    case 6: /* rigid motion scaled by an extreme factor */
        for (int i = 0; i < 3; ++i) {
            T[i] = mode == 4 ? 0 : (int8_t)rd8(r) / 64.0;
            om[i] = mode == 5 ? 0 : (int8_t)rd8(r) * 1e-4;
        }
        if (mode == 5)
            rigid(w, h, cam, T, om, 4, 4, &s, flow);
        else
            rigid(w, h, cam, T, om, 1 + rd8(r) % 4, 5 + rd8(r) % 20, &s, flow);
        if (mode == 6) {
            static const float k[] = {1e-30f, 1e-12f, 1e-6f, 1e6f, 1e12f, 1e30f};
            const float f = k[rd8(r) % 6];
            for (size_t i = 0; i < nf; ++i)
                flow[i] *= f;
        }
        if (mode == 3)
            for (int n = rd8(r) % 16; n > 0; --n)
                flow[mix(&s) % nf] = special(r);
        break;
    case 7: { /* noise of any magnitude */
        static const double mag[] = {1e-38, 1e-20, 1e-6, 1, 1e3, 1e8, 1e20, 1e37};
        const double a = mag[rd8(r) % 8];
        for (size_t i = 0; i < nf; ++i)
            flow[i] = (float)(a * (2 * unif(&s) - 1));
        break;
    }
    case 8: { /* one row or column of specials in a smooth field */
        for (int i = 0; i < 3; ++i)
            T[i] = (int8_t)rd8(r) / 64.0;
        rigid(w, h, cam, T, om, 2, 6, &s, flow);
        const float v = special(r);
        const int row = rd8(r) % h;
        for (int c = 0; c < w; ++c)
            flow[2 * ((size_t)row * w + c) + (rd8(r) & 1)] = v;
        break;
    }
    }
}

/* ---- the promises ---------------------------------------------------------- */
static void check_status(fm_status s, const char *what)
{
    PROMISE(s >= FM_OK && s <= FM_ERR_FORKED, "%s returned status %d", what, (int)s);
    PROMISE(s != FM_ERR_FORKED, "%s returned FM_ERR_FORKED in a process that did not fork", what);
    if (s != FM_OK)
        PROMISE(fm_last_error()[0] != '\0', "%s failed (%s) with an empty message", what,
                fm_status_string(s));
}

static int finite_all(const double *v, int n)
{
    for (int i = 0; i < n; ++i)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

static void check_motion(const fm_motion *m, fm_method method, int64_t npix, const char *what)
{
    PROMISE(m->method == method, "%s: motion.method %d, asked %d", what, (int)m->method,
            (int)method);
    PROMISE(m->n_valid >= 1 && m->n_valid <= npix, "%s: n_valid %lld of %lld pixels", what,
            (long long)m->n_valid, (long long)npix);
    PROMISE(finite_all(m->T, 3) && finite_all(m->omega, 3), "%s (%s): T (%g %g %g) omega "
            "(%g %g %g) not finite", what, fm_method_name(method), m->T[0], m->T[1], m->T[2],
            m->omega[0], m->omega[1], m->omega[2]);
    PROMISE(finite_all(m->eigenvalues, 3) && finite_all(m->eigenvectors, 9),
            "%s (%s): eigen data not finite (%g %g %g)", what, fm_method_name(method),
            m->eigenvalues[0], m->eigenvalues[1], m->eigenvalues[2]);
    PROMISE(isfinite(m->sigma_n) && isfinite(m->translation_evidence),
            "%s (%s): sigma_n %g (option %g), translation_evidence %g", what,
            fm_method_name(method), m->sigma_n, g_sigma_option, m->translation_evidence);
    PROMISE(isfinite(m->condition) && isfinite(m->residual),
            "%s (%s): condition %g residual %g", what, fm_method_name(method), m->condition,
            m->residual);
    const double tn = sqrt(m->T[0] * m->T[0] + m->T[1] * m->T[1] + m->T[2] * m->T[2]);
    if (m->flags & FM_FLAG_HAS_T)
        PROMISE(fabs(tn - 1) < 1e-6, "%s (%s): |T| = %.17g", what, fm_method_name(method), tn);
    else
        PROMISE(tn == 0, "%s (%s): T set without FM_FLAG_HAS_T", what, fm_method_name(method));
    if (!(m->flags & FM_FLAG_HAS_OMEGA))
        PROMISE(m->omega[0] == 0 && m->omega[1] == 0 && m->omega[2] == 0,
                "%s (%s): omega set without FM_FLAG_HAS_OMEGA", what, fm_method_name(method));
    if (finite_all(m->eigenvalues, 3))
        PROMISE(m->eigenvalues[0] <= m->eigenvalues[1] && m->eigenvalues[1] <= m->eigenvalues[2],
                "%s (%s): eigenvalues not ascending (%g %g %g)", what, fm_method_name(method),
                m->eigenvalues[0], m->eigenvalues[1], m->eigenvalues[2]);
}

static int same_motion(const fm_motion *a, const fm_motion *b)
{
    return memcmp(a->T, b->T, sizeof a->T) == 0 && memcmp(a->omega, b->omega, sizeof a->omega) == 0 &&
           a->n_valid == b->n_valid && a->flags == b->flags &&
           memcmp(&a->residual, &b->residual, sizeof a->residual) == 0 &&
           memcmp(&a->translation_evidence, &b->translation_evidence,
                  sizeof a->translation_evidence) == 0;
}

static int pixel_valid(const float *flow, const uint8_t *mask, size_t i)
{
    const float u = flow[2 * i], v = flow[2 * i + 1];
    return (!mask || mask[i]) && isfinite(u) && isfinite(v) && fabsf(u) <= 1e9f &&
           fabsf(v) <= 1e9f;
}

/* ---- the calls ------------------------------------------------------------- */
static void op_estimate(fm_plan *plan, fm_method method, const float *flow, const uint8_t *mask,
                        int64_t npix, int repeat)
{
    fm_motion m, again;
    fm_status s = fm_plan_estimate(plan, method, flow, mask, &m);
    check_status(s, "fm_plan_estimate");
    if (s == FM_OK)
        check_motion(&m, method, npix, "fm_plan_estimate");
    if (repeat) {
        fm_status s2 = fm_plan_estimate(plan, method, flow, mask, &again);
        PROMISE(s2 == s, "repeated estimate: status %d then %d", (int)s, (int)s2);
        if (s == FM_OK && s2 == FM_OK)
            PROMISE(same_motion(&m, &again), "repeated %s estimate differs",
                    fm_method_name(method));
    }
}

static void op_batch(reader *r, fm_plan *plan, fm_method method, int w, int h,
                     const fm_camera *cam, const float *flow0, const uint8_t *mask0)
{
    const size_t nf = (size_t)w * h * 2, nm = nf / 2;
    const size_t count = rd8(r) % 5; /* 0..4 fields */
    const size_t extra = rd8(r) % 3, mextra = rd8(r) % 3;
    const size_t stride = extra ? nf + extra : (rd8(r) & 1 ? 0 : nf);
    const size_t sstride = stride ? stride : nf;
    const size_t mstride = mextra ? nm + mextra : 0, smstride = mstride ? mstride : nm;
    float *flows = malloc(sizeof(float) * (count ? count : 1) * sstride);
    uint8_t *masks = mask0 ? malloc((count ? count : 1) * smstride) : NULL;
    fm_motion *out = malloc(sizeof(fm_motion) * (count ? count : 1));
    if (!flows || (mask0 && !masks) || !out)
        abort();
    for (size_t i = 0; i < count; ++i) {
        if (i == 0)
            memcpy(flows, flow0, nf * sizeof(float));
        else
            make_flow(r, w, h, cam, flows + i * sstride);
        if (masks)
            memcpy(masks + i * smstride, mask0, nm);
    }
    size_t done = 12345;
    const int want_done = rd8(r) & 1;
    const uint8_t huge = rd8(r);
    if (huge >= 0xF0 && count >= 2) {
        /* blocks that cannot exist: refused before any address in them is
         * formed (ASan reports a read), *done 0, nothing written */
        const size_t k = rd8(r);
        size_t hs = stride, hms = mstride, hcount = count;
        switch (huge & 3) {
        case 0: hs = ((size_t)1 << 62) + k; break;
        case 1: hs = SIZE_MAX - k; break;
        case 2:
            if (masks)
                hms = ((size_t)1 << 63) + k;
            else
                hs = SIZE_MAX / 2 + 1 + k;
            break;
        default: hcount = SIZE_MAX / 2 + k; hs = 0; break;
        }
        memset(out, 0x5A, sizeof(fm_motion));
        fm_status hsx = fm_plan_estimate_batch(plan, method, flows, hcount, hs, masks, hms, out,
                                               &done);
        check_status(hsx, "fm_plan_estimate_batch (block too large)");
        const fm_status want = fm_method_name(method) ? FM_ERR_INVALID_ARGUMENT
                                                      : FM_ERR_UNKNOWN_METHOD;
        PROMISE(hsx == want, "batch of %zu fields, stride %zu, mask stride %zu: status %d, "
                "expected %d", hcount, hs, hms, (int)hsx, (int)want);
        PROMISE(done == 0, "refused batch: done %zu", done);
        const unsigned char *b = (const unsigned char *)out;
        for (size_t i = 0; i < sizeof(fm_motion); ++i)
            PROMISE(b[i] == 0x5A, "refused batch wrote its results");
        free(flows);
        free(masks);
        free(out);
        return;
    }
    fm_status s = fm_plan_estimate_batch(plan, method, flows, count, stride, masks, mstride, out,
                                         want_done ? &done : NULL);
    check_status(s, "fm_plan_estimate_batch");
    if (want_done) {
        PROMISE(done <= count, "batch: done %zu of %zu", done, count);
        if (s == FM_OK)
            PROMISE(done == count, "batch succeeded with done %zu of %zu", done, count);
    }
    /* every field against a single estimate: same status up to the failing one, same answer */
    const size_t upto = want_done ? done : (s == FM_OK ? count : 0);
    for (size_t i = 0; i < count && i <= upto; ++i) {
        fm_motion one;
        fm_status s1 = fm_plan_estimate(plan, method, flows + i * sstride,
                                        masks ? masks + i * smstride : NULL, &one);
        if (i < upto) {
            PROMISE(s1 == FM_OK, "batch field %zu succeeded, single estimate gave %d", i, (int)s1);
            if (s1 == FM_OK)
                PROMISE(same_motion(&one, &out[i]), "batch field %zu differs from the single "
                        "%s estimate", i, fm_method_name(method));
            check_motion(&out[i], method, (int64_t)nm, "batch");
        } else if (s != FM_OK && want_done) {
            PROMISE(s1 == s, "batch stopped at field %zu with %d, single estimate gave %d", i,
                    (int)s, (int)s1);
        }
    }
    free(flows);
    free(masks);
    free(out);
}

static void op_robust(reader *r, fm_plan *plan, fm_method method, const float *flow,
                      const uint8_t *mask, int64_t npix)
{
    const fm_robust loss = (fm_robust)(rd8(r) % 5); /* 4 is not a loss */
    float *wts = rd8(r) & 1 ? malloc(sizeof(float) * (size_t)npix) : NULL;
    fm_motion m;
    fm_status s = fm_plan_estimate_robust(plan, method, flow, mask, loss, &m, wts);
    check_status(s, "fm_plan_estimate_robust");
    if (s == FM_OK) {
        check_motion(&m, method, npix, "fm_plan_estimate_robust");
        if (wts && loss != FM_ROBUST_NONE)
            for (int64_t i = 0; i < npix; ++i) {
                PROMISE(wts[i] >= 0 && wts[i] <= 1, "robust weight %g at pixel %lld", wts[i],
                        (long long)i);
                if (!pixel_valid(flow, mask, (size_t)i))
                    PROMISE(wts[i] == 0, "robust weight %g at invalid pixel %lld", wts[i],
                            (long long)i);
            }
    }
    free(wts);
}

static void op_depth(reader *r, fm_plan *plan, fm_method method, const float *flow,
                     const uint8_t *mask, int64_t npix)
{
    fm_motion m;
    memset(&m, 0, sizeof m);
    fm_status s;
    if (rd8(r) & 1) {
        s = fm_plan_estimate(plan, method, flow, mask, &m);
        check_status(s, "fm_plan_estimate (for depth)");
        if (s != FM_OK)
            return;
    } else { /* any motion, finite or not */
        for (int i = 0; i < 3; ++i) {
            m.T[i] = rd8(r) & 1 ? special(r) : (int8_t)rd8(r) / 32.0;
            m.omega[i] = rd8(r) & 3 ? 0 : special(r);
        }
        m.flags = FM_FLAG_HAS_T | FM_FLAG_HAS_OMEGA;
    }
    float *depth = malloc(sizeof(float) * (size_t)npix);
    s = fm_plan_depth(plan, flow, mask, &m, depth);
    check_status(s, "fm_plan_depth");
    if (s == FM_OK)
        for (int64_t i = 0; i < npix; ++i)
            if (!pixel_valid(flow, mask, (size_t)i))
                PROMISE(isnan(depth[i]), "depth %g at invalid pixel %lld", depth[i],
                        (long long)i);
    free(depth);
}

static void op_given(reader *r, fm_plan *plan, const float *flow, const uint8_t *mask,
                     int64_t npix)
{
    double T[3];
    for (int i = 0; i < 3; ++i)
        T[i] = rd8(r) & 1 ? special(r) : (int8_t)rd8(r) / 16.0;
    fm_motion m;
    fm_status s = fm_plan_rotation_given(plan, flow, mask, T, &m);
    check_status(s, "fm_plan_rotation_given");
    if (s == FM_OK) {
        PROMISE(finite_all(m.omega, 3) && finite_all(m.T, 3) && isfinite(m.residual),
                "rotation_given: omega (%g %g %g) residual %g", m.omega[0], m.omega[1],
                m.omega[2], m.residual);
        PROMISE(m.n_valid >= 1 && m.n_valid <= npix, "rotation_given: n_valid %lld",
                (long long)m.n_valid);
    }
}

static void op_moments(fm_plan *plan, const float *flow, const uint8_t *mask, int64_t npix)
{
    fm_moments mo;
    fm_status s = fm_plan_moments(plan, flow, mask, &mo);
    check_status(s, "fm_plan_moments");
    if (s == FM_OK) {
        int64_t n = 0;
        for (int64_t i = 0; i < npix; ++i)
            n += pixel_valid(flow, mask, (size_t)i);
        PROMISE(mo.n_valid == n, "moments: n_valid %lld, %lld pixels are valid",
                (long long)mo.n_valid, (long long)n);
        PROMISE(mo.geom[0] == (double)n, "moments: geom[0] %g for %lld valid pixels",
                mo.geom[0], (long long)n);
    }
}

static void op_hs(reader *r, int w, int h)
{
    fm_hs_options o;
    fm_hs_options_init(&o);
    const uint8_t mode = rd8(r);
    o.levels = 1 + rd8(r) % 16;
    o.iterations = 1 + rd8(r) % 12;
    o.warps = 1 + rd8(r) % 3;
    o.median = rd8(r) & 1;
    static const double al[] = {0.15, 1e-6, 1e3, 0.01};
    o.alpha = al[rd8(r) % 4];
    o.omega = rdu(r, 0.05, 1.95);
    if (mode >= 240) { /* invalid values */
        switch (mode % 5) {
        case 0: o.alpha = rdf64(r); break;
        case 1: o.omega = rdf64(r); break;
        case 2: o.levels = (int32_t)rd32(r); break;
        case 3: o.iterations = -(int32_t)(rd8(r)); break;
        case 4: o.reserved = 3; break;
        }
    }
    fm_flow_plan *fp = NULL;
    fm_status s = fm_flow_plan_create(g_ctx, w, h, &o, &fp);
    check_status(s, "fm_flow_plan_create");
    if (s != FM_OK)
        return;
    const size_t n = (size_t)w * h;
    float *f0 = malloc(sizeof(float) * n), *f1 = malloc(sizeof(float) * n),
          *flow = malloc(sizeof(float) * 2 * n);
    uint64_t st = rd64(r);
    const uint8_t fill = rd8(r) % 4;
    const double scale = fill == 3 ? 1e30 : 255;
    const int dx = rd8(r) % 5 - 2, dy = rd8(r) % 5 - 2;
    for (size_t i = 0; i < n; ++i)
        f0[i] = fill == 1 ? 7.0f : (float)(scale * unif(&st));
    for (int y = 0; y < h; ++y) /* frame 1: frame 0 shifted by (dx, dy) */
        for (int x = 0; x < w; ++x) {
            const int xs = (x - dx + w) % w, ys = (y - dy + h) % h;
            f1[(size_t)y * w + x] = f0[(size_t)ys * w + xs];
        }
    int finite_frames = 1;
    if (fill == 2) { /* specials in the frames: refused with a message */
        f1[mix(&st) % n] = special(r);
        for (size_t i = 0; i < n; ++i)
            finite_frames &= isfinite(f1[i]) != 0;
    }
    s = fm_flow_plan_run(fp, f0, f1, flow);
    check_status(s, "fm_flow_plan_run");
    if (!finite_frames)
        PROMISE(s == FM_ERR_INVALID_ARGUMENT, "HS flow on a non-finite frame gave %d", (int)s);
    if (s == FM_OK)
        for (size_t i = 0; i < 2 * n; ++i)
            PROMISE(isfinite(flow[i]), "HS flow value %g at %zu (alpha %g omega %g)", flow[i],
                    i, o.alpha, o.omega);
    free(f0);
    free(f1);
    free(flow);
    fm_flow_plan_destroy(fp);
}

/* plan and flow plan creation with raw 32-bit sizes: what is out of range
 * is refused; valid sizes are created only while small (a valid 2^30-pixel
 * plan would take gigabytes) */
static void op_sizes(reader *r)
{
    const int32_t w = (int32_t)rd32(r), h = (int32_t)rd32(r);
    const int64_t npix = (int64_t)w * h;
    for (int flow_plan = 0; flow_plan < 2; ++flow_plan) {
        const int32_t lo = flow_plan ? 8 : 3;
        const int valid = w >= lo && h >= lo && npix <= INT32_MAX;
        if (valid && npix > 200000)
            continue;
        fm_status s;
        void *obj = (void *)1;
        if (flow_plan) {
            s = fm_flow_plan_create(g_ctx, w, h, NULL, (fm_flow_plan **)&obj);
            if (s == FM_OK)
                fm_flow_plan_destroy(obj);
        } else {
            const fm_camera cam = {100, 100, 0.5 * w, 0.5 * h};
            fm_options o;
            fm_options_init(&o);
            o.mask_size = 3;
            s = fm_plan_create(g_ctx, w, h, &cam, &o, (fm_plan **)&obj);
            if (s == FM_OK)
                fm_plan_destroy(obj);
        }
        check_status(s, flow_plan ? "fm_flow_plan_create (sizes)" : "fm_plan_create (sizes)");
        if (!valid)
            PROMISE(s == FM_ERR_INVALID_ARGUMENT && obj == NULL,
                    "%s %d x %d: status %d, object %p", flow_plan ? "flow plan" : "plan",
                    (int)w, (int)h, (int)s, obj);
        else
            PROMISE(s == FM_OK || s == FM_ERR_OUT_OF_MEMORY, "%s %d x %d: status %d (%s)",
                    flow_plan ? "flow plan" : "plan", (int)w, (int)h, (int)s, fm_last_error());
    }
}

static void op_names(reader *r)
{
    char name[40];
    size_t len = rd8(r) % sizeof name;
    for (size_t i = 0; i < len; ++i)
        name[i] = (char)rd8(r);
    name[len] = '\0';
    fm_method m;
    fm_status s = fm_method_from_name(name, &m);
    check_status(s, "fm_method_from_name");
    if (s == FM_OK)
        PROMISE(fm_method_name(m) && strcmp(fm_method_name(m), name) == 0,
                "method name round trip for \"%s\"", name);
    (void)fm_status_string((fm_status)(int8_t)rd8(r));
    /* device list into a buffer of any size, guarded on both sides */
    const size_t size = rd8(r) % 48;
    char buf[64 + 48];
    memset(buf, 0x5A, sizeof buf);
    s = fm_list_devices(buf + 32, size);
    check_status(s, "fm_list_devices");
    for (int i = 0; i < 32; ++i)
        PROMISE(buf[i] == 0x5A && buf[32 + size + i] == 0x5A,
                "fm_list_devices wrote outside a %zu-byte buffer", size);
    if (size > 0)
        PROMISE(memchr(buf + 32, '\0', size) != NULL, "fm_list_devices: no NUL in %zu bytes",
                size);
}

int LLVMFuzzerInitialize(int *argc, char ***argv)
{
    (void)argc;
    (void)argv;
    const char *soft = getenv("FM_FUZZ_SOFT");
    g_soft = soft && *soft == '1';
    const char *strict = getenv("FM_FUZZ_STRICT");
    g_strict = strict && *strict == '1';
    if (fm_context_create(NULL, &g_ctx) != FM_OK) {
        fprintf(stderr, "fuzz_api: no OpenCL context: %s\n", fm_last_error());
        exit(1);
    }
    return 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    reader r = {data, size, 0};
    const int w = 3 + rd8(&r) % 46, h = 3 + rd8(&r) % 46;
    const uint8_t op = rd8(&r);
    fm_method method = methods[rd8(&r) % NMETHODS];
    if ((op & 15) == 9) {
        op_names(&r);
        return 0;
    }
    if ((op & 15) == 10) {
        op_hs(&r, w + 5, h + 5);
        return 0;
    }
    if ((op & 15) == 12) {
        op_sizes(&r);
        return 0;
    }
    fm_camera cam;
    fm_options opt;
    make_camera(&r, w, h, &cam);
    make_options(&r, &opt);
    const int null_options = rd8(&r) % 8 == 0;
    fm_plan *plan = NULL;
    g_sigma_option = null_options ? 0 : opt.sigma_n;
    fm_status s = fm_plan_create(g_ctx, w, h, &cam, null_options ? NULL : &opt, &plan);
    check_status(s, "fm_plan_create");
    if (s != FM_OK) {
        PROMISE(plan == NULL, "failed fm_plan_create left *out = %p", (void *)plan);
        return 0;
    }
    const int64_t npix = (int64_t)w * h;
    float *flow = malloc(sizeof(float) * 2 * (size_t)npix);
    uint8_t *mask = malloc((size_t)npix);
    int use_mask = 0;
    make_mask(&r, w, h, mask, &use_mask);
    const uint8_t *mp = use_mask ? mask : NULL;
    const int repeat = rd8(&r) % 4 == 0;
    make_flow(&r, w, h, &cam, flow);
    switch (op & 15) {
    case 0: case 1: case 2: op_estimate(plan, method, flow, mp, npix, repeat); break;
    case 3: case 4: op_batch(&r, plan, method, w, h, &cam, flow, mp); break;
    case 5: op_robust(&r, plan, method, flow, mp, npix); break;
    case 6: op_depth(&r, plan, method, flow, mp, npix); break;
    case 7: op_given(&r, plan, flow, mp, npix); break;
    case 8: op_moments(plan, flow, mp, npix); break;
    default: /* every method on the same field */
        for (size_t i = 0; i < 12; ++i)
            op_estimate(plan, methods[i], flow, mp, npix, 0);
        break;
    }
    free(flow);
    free(mask);
    fm_plan_destroy(plan);
    return 0;
}
