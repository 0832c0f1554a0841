/* test_flow_hs.c - the Horn & Schunck flow plan: NULL, size, option and
 * non-finite input errors; level clamping and the automatic depth; a known
 * translation of a smooth texture is recovered, small (one level), a few
 * pixels (needs the pyramid) and 40-60 pixels (needs the automatic depth,
 * issue 11); the report flags a motion near the pyramid's reach. */
#include "test_util.h"

/* A smooth texture: a sum of random plane waves of periods 6..30 pixels,
 * evaluated exactly at any real position (so a shifted frame has no
 * interpolation error). */
#define NWAVES 12
#define TWO_PI 6.283185307179586
static double wave_k[NWAVES][2], wave_phase[NWAVES], wave_amp[NWAVES];

static void make_waves(void)
{
    for (int i = 0; i < NWAVES; ++i) {
        const double period = 6.0 + 24.0 * fm_test_uniform();
        const double theta = TWO_PI * fm_test_uniform();
        wave_k[i][0] = TWO_PI / period * cos(theta);
        wave_k[i][1] = TWO_PI / period * sin(theta);
        wave_phase[i] = TWO_PI * fm_test_uniform();
        wave_amp[i] = 0.5 + fm_test_uniform();
    }
}

static double texture(double x, double y)
{
    double s = 0;
    for (int i = 0; i < NWAVES; ++i)
        s += wave_amp[i] * sin(wave_k[i][0] * x + wave_k[i][1] * y + wave_phase[i]);
    return s;
}

/* A natural-looking texture for large motions: NATURAL waves of periods
 * log-uniform in 4..160 pixels with amplitudes proportional to the period
 * (a 1/f amplitude spectrum, as in natural images), so that no shift of
 * tens of pixels repeats it. */
#define NATURAL 160
static double nat_k[NATURAL][2], nat_phase[NATURAL], nat_amp[NATURAL];

static void make_natural(void)
{
    for (int i = 0; i < NATURAL; ++i) {
        const double period = 4.0 * exp(log(40.0) * fm_test_uniform());
        const double theta = TWO_PI * fm_test_uniform();
        nat_k[i][0] = TWO_PI / period * cos(theta);
        nat_k[i][1] = TWO_PI / period * sin(theta);
        nat_phase[i] = TWO_PI * fm_test_uniform();
        nat_amp[i] = period / 160.0 * (0.5 + fm_test_uniform());
    }
}

static double natural(double x, double y)
{
    double s = 0;
    for (int i = 0; i < NATURAL; ++i)
        s += nat_amp[i] * sin(nat_k[i][0] * x + nat_k[i][1] * y + nat_phase[i]);
    return s;
}

/* The mean error of a translation's flow over the pixels whose x + d lies
 * inside the frame (elsewhere frame1 has no match). */
static double shifted_error(const float *flow, int w, int h, double du, double dv)
{
    double s = 0;
    size_t n = 0;
    for (int r = 0; r < h; ++r)
        for (int c = 0; c < w; ++c) {
            if (c + du < 0 || c + du > w - 1 || r + dv < 0 || r + dv > h - 1)
                continue;
            const float *f = flow + 2 * ((size_t)r * w + c);
            s += hypot(f[0] - du, f[1] - dv);
            ++n;
        }
    return s / (double)n;
}

/* 40-60 pixel translations of the natural texture at 320 x 240: the
 * automatic depth (6 levels, the coarsest 10 x 8) follows them; 3 levels
 * (the coarsest 80 x 60) do not, and the report says so. */
static void large_motion(fm_context *ctx)
{
    const int w = 320, h = 240;
    const size_t npix = (size_t)w * h;
    float *f0 = malloc(npix * sizeof(float)), *f1 = malloc(npix * sizeof(float));
    float *flow = malloc(2 * npix * sizeof(float));
    make_natural();
    fm_flow_plan *fp = NULL, *few = NULL;
    fm_hs_options o;
    fm_hs_options_init(&o);
    CHECK_OK(fm_flow_plan_create(ctx, w, h, &o, &fp));
    CHECK(fm_flow_plan_levels(fp) == 6); /* 240 120 60 30 15 8 */
    o.levels = 3;
    CHECK_OK(fm_flow_plan_create(ctx, w, h, &o, &few));
    const double shifts[][2] = {{42.0, -27.5}, {-51.3, 14.2}, {8.6, 47.9}};
    for (size_t k = 0; k < sizeof shifts / sizeof shifts[0]; ++k) {
        const double du = shifts[k][0], dv = shifts[k][1];
        for (int r = 0; r < h; ++r)
            for (int c = 0; c < w; ++c) {
                f0[(size_t)r * w + c] = (float)natural(c, r);
                f1[(size_t)r * w + c] = (float)natural(c - du, r - dv);
            }
        fm_flow_report rep;
        CHECK_OK(fm_flow_plan_run(fp, f0, f1, flow));
        CHECK_OK(fm_flow_plan_report(fp, &rep));
        const double e = shifted_error(flow, w, h, du, dv);
        printf("shift (%+.1f, %+.1f), %d levels: mean end-point error %.3f px, report: reach "
               "%.0f px, largest flow %.1f px, flags %u\n", du, dv, rep.levels, e, rep.reach,
               rep.max_flow, rep.flags);
        CHECK(e < 0.5);
        CHECK(rep.levels == 6 && rep.levels_auto == 6 && rep.flags == 0);
        CHECK(rep.reach == FM_HS_REACH_PX * 32);
        CHECK_OK(fm_flow_plan_run(few, f0, f1, flow));
        CHECK_OK(fm_flow_plan_report(few, &rep));
        const double e3 = shifted_error(flow, w, h, du, dv);
        printf("  3 levels: mean end-point error %.3f px, near_fraction %.3f, flags %u\n", e3,
               rep.near_fraction, rep.flags);
        CHECK(e3 > 3); /* lost: the reason for the automatic depth */
        CHECK(rep.flags == (FM_FLOW_NEAR_REACH | FM_FLOW_FEW_LEVELS));
        CHECK(rep.levels == 3 && rep.levels_auto == 6 && rep.reach == FM_HS_REACH_PX * 4);
        CHECK(rep.runs == (int32_t)k + 1);
    }
    fm_flow_plan_destroy(few);
    fm_flow_plan_destroy(fp);
    free(f0);
    free(f1);
    free(flow);
}

/* frame1(x) = frame0(x - d): the flow is d everywhere. Intensities are
 * scaled to 0..1000 to show that the scale does not matter. */
static void make_pair(int w, int h, double du, double dv, float *f0, float *f1)
{
    for (int r = 0; r < h; ++r)
        for (int c = 0; c < w; ++c) {
            f0[(size_t)r * w + c] = (float)(500 + 80 * texture(c, r));
            f1[(size_t)r * w + c] = (float)(500 + 80 * texture(c - du, r - dv));
        }
}

/* mean and largest error of the flow over the pixels at least `border`
 * pixels inside (the flow near the border is filled in by smoothness where
 * frame1 has no match) */
static void flow_error(const float *flow, int w, int h, double du, double dv, int border,
                       double *mean, double *worst)
{
    double s = 0, m = 0;
    size_t n = 0;
    for (int r = border; r < h - border; ++r)
        for (int c = border; c < w - border; ++c) {
            const float *f = flow + 2 * ((size_t)r * w + c);
            const double e = hypot(f[0] - du, f[1] - dv);
            s += e;
            m = e > m ? e : m;
            ++n;
        }
    *mean = s / (double)n;
    *worst = m;
}

int main(void)
{
    fm_context *ctx = fm_test_context();
    const int w = 96, h = 80;
    const size_t npix = (size_t)w * h;
    float *f0 = malloc(npix * sizeof(float)), *f1 = malloc(npix * sizeof(float));
    float *flow = malloc(2 * npix * sizeof(float));
    fm_flow_plan *fp = NULL;
    fm_hs_options o;

    /* NULL pointers and sizes */
    CHECK_STATUS(fm_flow_plan_create(NULL, w, h, NULL, &fp), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_flow_plan_create(ctx, w, h, NULL, NULL), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_flow_plan_create(ctx, 7, h, NULL, &fp), FM_ERR_INVALID_ARGUMENT);
    CHECK(fp == NULL);
    CHECK(strstr(fm_last_error(), "width=7") != NULL);
    CHECK_STATUS(fm_flow_plan_create(ctx, w, -1, NULL, &fp), FM_ERR_INVALID_ARGUMENT);
    CHECK_STATUS(fm_flow_plan_create(ctx, 1 << 16, 1 << 16, NULL, &fp), FM_ERR_INVALID_ARGUMENT);
    CHECK(strstr(fm_last_error(), "2^31") != NULL);

    /* options: must come from fm_hs_options_init, and be in range */
    memset(&o, 0, sizeof o);
    CHECK_STATUS(fm_flow_plan_create(ctx, w, h, &o, &fp), FM_ERR_INVALID_ARGUMENT);
    CHECK(strstr(fm_last_error(), "fm_hs_options_init") != NULL);
    struct { const char *field; double value; } bad[] = {
        {"alpha", 0}, {"alpha", -1}, {"alpha", NAN}, {"levels", -1}, {"levels", 17},
        {"iterations", 0}, {"warps", 0}, {"median", 1}, {"median", 4}, {"omega", 0}, {"omega", 2},
        {"alpha_level_factor", 0.2}, {"alpha_level_factor", 5}, {"alpha_level_factor", NAN},
        {"smooth_eps", -1}, {"smooth_eps", 1e-5}, {"smooth_eps", 2e4}, {"smooth_eps", NAN},
        {"data_eps", -0.1}, {"data_eps", 5e-5}, {"data_eps", INFINITY}, {"reserved", 1}};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; ++i) {
        fm_hs_options_init(&o);
        if (!strcmp(bad[i].field, "alpha")) o.alpha = bad[i].value;
        if (!strcmp(bad[i].field, "levels")) o.levels = (int32_t)bad[i].value;
        if (!strcmp(bad[i].field, "iterations")) o.iterations = (int32_t)bad[i].value;
        if (!strcmp(bad[i].field, "warps")) o.warps = (int32_t)bad[i].value;
        if (!strcmp(bad[i].field, "median")) o.median = (int32_t)bad[i].value;
        if (!strcmp(bad[i].field, "omega")) o.omega = bad[i].value;
        if (!strcmp(bad[i].field, "alpha_level_factor")) o.alpha_level_factor = bad[i].value;
        if (!strcmp(bad[i].field, "smooth_eps")) o.smooth_eps = bad[i].value;
        if (!strcmp(bad[i].field, "data_eps")) o.data_eps = bad[i].value;
        if (!strcmp(bad[i].field, "reserved")) o.reserved = (int32_t)bad[i].value;
        CHECK_STATUS(fm_flow_plan_create(ctx, w, h, &o, &fp), FM_ERR_INVALID_ARGUMENT);
        CHECK(fp == NULL);
        CHECK(strstr(fm_last_error(), bad[i].field) != NULL);
    }

    /* the defaults; the boundary values of the new options are accepted */
    fm_hs_options_init(&o);
    CHECK(o.levels == 0 && o.iterations == 20 && o.warps == 4 && o.median == 5);
    CHECK(o.alpha == 0.1 && o.omega == 1.9 && o.alpha_level_factor == 0.7);
    CHECK(o.smooth_eps == 0.05 && o.data_eps == 0.02 && o.reserved == 0);
    const double edge[][3] = {{0.25, 0, 0}, {4, 1e-4, 1e4}, {1, 1e4, 1e-4}};
    for (size_t i = 0; i < sizeof edge / sizeof edge[0]; ++i) {
        fm_hs_options_init(&o);
        o.alpha_level_factor = edge[i][0];
        o.smooth_eps = edge[i][1];
        o.data_eps = edge[i][2];
        CHECK_OK(fm_flow_plan_create(ctx, 16, 16, &o, &fp));
        fm_flow_plan_destroy(fp);
    }

    /* the pyramid stops before a level under 8 pixels: 20 -> 10 (-> 5),
     * whether the levels are automatic or asked for */
    fm_hs_options_init(&o);
    CHECK_OK(fm_flow_plan_create(ctx, 20, 30, &o, &fp));
    CHECK(fm_flow_plan_levels(fp) == 2);
    fm_flow_plan_destroy(fp);
    o.levels = 4;
    CHECK_OK(fm_flow_plan_create(ctx, 20, 30, &o, &fp));
    CHECK(fm_flow_plan_levels(fp) == 2);
    fm_flow_plan_destroy(fp);
    fm_flow_plan_destroy(NULL);
    CHECK(fm_flow_plan_levels(NULL) == 0);
    /* the automatic depth: every level at least 8 pixels on its smaller side */
    const int32_t sizes[][3] = {{8, 8, 1}, {15, 40, 2}, {40, 14, 1}, {16, 16, 2}, {320, 240, 6}, {316, 252, 6},
                                {741, 500, 7}, {640, 480, 7}, {1920, 1080, 8}, {100000, 16, 2}};
    for (size_t i = 0; i < sizeof sizes / sizeof sizes[0]; ++i) {
        fm_hs_options_init(&o);
        CHECK_OK(fm_flow_plan_create(ctx, sizes[i][0], sizes[i][1], &o, &fp));
        if (fm_flow_plan_levels(fp) != sizes[i][2])
            fprintf(stderr, "%d x %d: %d levels, expected %d\n", (int)sizes[i][0],
                    (int)sizes[i][1], (int)fm_flow_plan_levels(fp), (int)sizes[i][2]);
        CHECK(fm_flow_plan_levels(fp) == sizes[i][2]);
        fm_flow_report rep;
        CHECK_OK(fm_flow_plan_report(fp, &rep));
        CHECK(rep.runs == 0 && rep.flags == 0); /* before any run: zero */
        fm_flow_plan_destroy(fp);
    }

    CHECK_OK(fm_flow_plan_create(ctx, w, h, NULL, &fp));
    CHECK(fm_flow_plan_levels(fp) == 4); /* 96x80 -> 48x40 -> 24x20 -> 12x10 */
    fm_flow_report rep0;
    CHECK_STATUS(fm_flow_plan_report(NULL, &rep0), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_flow_plan_report(fp, NULL), FM_ERR_NULL_ARGUMENT);
    CHECK(strstr(fm_last_error(), "out") != NULL);

    /* NULL arrays and non-finite values at run time */
    make_waves();
    make_pair(w, h, 0.0, 0.0, f0, f1);
    CHECK_STATUS(fm_flow_plan_run(NULL, f0, f1, flow), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_flow_plan_run(fp, NULL, f1, flow), FM_ERR_NULL_ARGUMENT);
    CHECK(strstr(fm_last_error(), "frame0") != NULL);
    CHECK_STATUS(fm_flow_plan_run(fp, f0, NULL, flow), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_flow_plan_run(fp, f0, f1, NULL), FM_ERR_NULL_ARGUMENT);
    f1[5 * w + 7] = NAN;
    CHECK_STATUS(fm_flow_plan_run(fp, f0, f1, flow), FM_ERR_INVALID_ARGUMENT);
    CHECK(strstr(fm_last_error(), "frame1 is not finite at row 5, column 7") != NULL);
    f1[5 * w + 7] = INFINITY;
    CHECK_STATUS(fm_flow_plan_run(fp, f0, f1, flow), FM_ERR_INVALID_ARGUMENT);

    /* identical frames: zero flow; constant frames: zero flow */
    make_pair(w, h, 0.0, 0.0, f0, f1);
    CHECK_OK(fm_flow_plan_run(fp, f0, f1, flow));
    double mean, worst;
    flow_error(flow, w, h, 0, 0, 0, &mean, &worst);
    CHECK(worst < 1e-4);
    for (size_t i = 0; i < npix; ++i)
        f0[i] = f1[i] = 42.0f;
    CHECK_OK(fm_flow_plan_run(fp, f0, f1, flow));
    flow_error(flow, w, h, 0, 0, 0, &mean, &worst);
    CHECK(worst == 0);

    /* sub-pixel and multi-pixel translations */
    const double shifts[][2] = {{0.6, -0.3}, {-1.4, 0.9}, {3.7, 2.2}, {-4.5, -3.0}};
    for (size_t i = 0; i < sizeof shifts / sizeof shifts[0]; ++i) {
        const double du = shifts[i][0], dv = shifts[i][1];
        make_pair(w, h, du, dv, f0, f1);
        CHECK_OK(fm_flow_plan_run(fp, f0, f1, flow));
        flow_error(flow, w, h, du, dv, 8, &mean, &worst);
        printf("shift (%+.1f, %+.1f): mean error %.4f px, worst %.4f px (8-pixel border "
               "excluded)\n", du, dv, mean, worst);
        CHECK(mean < 0.03);
        CHECK(worst < 0.15);
    }

    /* the intensity scale does not matter, to the ends of the float range */
    float *ref = malloc(2 * npix * sizeof(float));
    make_pair(w, h, 1.2, -0.7, f0, f1);
    CHECK_OK(fm_flow_plan_run(fp, f0, f1, ref));
    const float scales[] = {3e34f, 1e-30f, -1.0f};
    for (size_t s = 0; s < sizeof scales / sizeof scales[0]; ++s) {
        make_pair(w, h, 1.2, -0.7, f0, f1);
        for (size_t i = 0; i < npix; ++i) {
            f0[i] = (f0[i] - 500) * scales[s];
            f1[i] = (f1[i] - 500) * scales[s];
        }
        CHECK_OK(fm_flow_plan_run(fp, f0, f1, flow));
        double md = 0;
        for (size_t i = 0; i < 2 * npix; ++i)
            md = fmax(md, fabs((double)flow[i] - ref[i]));
        printf("intensities x %g: largest flow difference %.2e px\n", (double)scales[s], md);
        /* a negative scale inverts the contrast, which brightness constancy
         * does not see */
        CHECK(md < 2e-3);
    }
    free(ref);

    /* Horn & Schunck's squares (both eps 0), one alpha, still recover a
     * shift (the schedule without the Charbonnier weights) */
    fm_hs_options_init(&o);
    o.smooth_eps = 0;
    o.data_eps = 0;
    o.alpha_level_factor = 1;
    o.alpha = 0.15;
    fm_flow_plan *sq = NULL;
    CHECK_OK(fm_flow_plan_create(ctx, w, h, &o, &sq));
    make_pair(w, h, 2.3, -1.6, f0, f1);
    CHECK_OK(fm_flow_plan_run(sq, f0, f1, flow));
    flow_error(flow, w, h, 2.3, -1.6, 8, &mean, &worst);
    printf("squares, shift (+2.3, -1.6): mean error %.4f px, worst %.4f px\n", mean, worst);
    CHECK(mean < 0.03 && worst < 0.15);
    fm_flow_plan_destroy(sq);

    /* one level only handles small motions */
    fm_hs_options_init(&o);
    o.levels = 1;
    o.iterations = 60;
    fm_flow_plan *one = NULL;
    CHECK_OK(fm_flow_plan_create(ctx, w, h, &o, &one));
    CHECK(fm_flow_plan_levels(one) == 1);
    make_pair(w, h, 0.4, 0.25, f0, f1);
    CHECK_OK(fm_flow_plan_run(one, f0, f1, flow));
    flow_error(flow, w, h, 0.4, 0.25, 8, &mean, &worst);
    printf("one level, shift (+0.4, +0.25): mean error %.4f px\n", mean);
    CHECK(mean < 0.03);
    fm_flow_plan_destroy(one);

    fm_flow_plan_destroy(fp);
    large_motion(ctx);
    fm_context_destroy(ctx);
    free(f0);
    free(f1);
    free(flow);
    return fm_test_finish("test_flow_hs");
}
