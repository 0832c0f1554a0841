/* test_util.h - shared helpers of the C tests: checks, a seeded generator,
 * and synthetic rigid-motion flow fields computed in double precision. */
#ifndef FM_TEST_UTIL_H
#define FM_TEST_UTIL_H
#define _POSIX_C_SOURCE 200809L /* setenv */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <flowmotion.h>

#if defined(__SANITIZE_ADDRESS__)
#include <sanitizer/lsan_interface.h>
#endif

static int fm_test_failures = 0;

#define CHECK(cond)                                                                      \
    do {                                                                                 \
        if (!(cond)) {                                                                   \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond);     \
            ++fm_test_failures;                                                          \
        }                                                                                \
    } while (0)

#define CHECK_STATUS(expr, want)                                                         \
    do {                                                                                 \
        fm_status got_ = (expr);                                                         \
        if (got_ != (want)) {                                                            \
            fprintf(stderr, "%s:%d: %s returned %d (%s), expected %d\n  message: %s\n",  \
                    __FILE__, __LINE__, #expr, (int)got_, fm_status_string(got_),        \
                    (int)(want), fm_last_error());                                       \
            ++fm_test_failures;                                                          \
        }                                                                                \
    } while (0)

#define CHECK_OK(expr) CHECK_STATUS(expr, FM_OK)

static int fm_test_finish(const char *name)
{
#if defined(__SANITIZE_ADDRESS__)
    /* LeakSanitizer's check now, while the process is quiet, instead of
     * at exit, when PoCL's worker threads may be ending under its tracer
     * (which then dies: "Tracer caught signal 11", google/sanitizers#1353;
     * scripts/sanitize.sh also reruns such a test). It reports and exits
     * as the exit-time check would, and runs once. */
    __lsan_do_leak_check();
#endif
    if (fm_test_failures) {
        fprintf(stderr, "%s: %d check(s) failed\n", name, fm_test_failures);
        return 1;
    }
    printf("%s: all checks passed\n", name);
    return 0;
}

/* xorshift64*: deterministic across platforms */
static uint64_t fm_test_rng = 0x9E3779B97F4A7C15ull;
static double fm_test_uniform(void)
{
    fm_test_rng ^= fm_test_rng >> 12;
    fm_test_rng ^= fm_test_rng << 25;
    fm_test_rng ^= fm_test_rng >> 27;
    return (double)((fm_test_rng * 2685821657736338717ull) >> 11) / 9007199254740992.0;
}

/* u = (1/Z) A T + B Omega in normalised units, converted to pixels; depth
 * uniform in [zmin, zmax]. */
static void fm_test_flow(int w, int h, const fm_camera *cam, const double T[3],
                         const double om[3], double zmin, double zmax, float *flow)
{
    for (int r = 0; r < h; ++r)
        for (int c = 0; c < w; ++c) {
            const double Z = zmin + (zmax - zmin) * fm_test_uniform();
            const double x = (c - cam->cx) / cam->fx, y = (r - cam->cy) / cam->fy;
            const double u = (-T[0] + x * T[2]) / Z + om[0] * x * y - om[1] * (1 + x * x) +
                             om[2] * y;
            const double v = (-T[1] + y * T[2]) / Z + om[0] * (1 + y * y) - om[1] * x * y -
                             om[2] * x;
            flow[2 * ((size_t)r * w + c)] = (float)(u * cam->fx);
            flow[2 * ((size_t)r * w + c) + 1] = (float)(v * cam->fy);
        }
}

static double fm_test_angle(const double a[3], const double b[3])
{
    const double cx = a[1] * b[2] - a[2] * b[1], cy = a[2] * b[0] - a[0] * b[2],
                 cz = a[0] * b[1] - a[1] * b[0];
    return atan2(sqrt(cx * cx + cy * cy + cz * cz), a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
}

static void fm_test_unit(double v[3])
{
    const double n = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    v[0] /= n; v[1] /= n; v[2] /= n;
}

static fm_context *fm_test_context(void)
{
    fm_context *ctx = NULL;
    fm_status s = fm_context_create(NULL, &ctx);
    if (s != FM_OK) {
        fprintf(stderr, "cannot create a context: %s\n%s\n", fm_status_string(s),
                fm_last_error());
        exit(1);
    }
    return ctx;
}
#endif
