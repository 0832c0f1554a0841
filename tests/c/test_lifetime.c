/* test_lifetime.c - contexts are reference counted (issue 10, section 3).
 *
 * Destroying a context while plans lived freed the OpenCL context and
 * program under them: the next call on a plan was a use-after-free (wrong
 * status, crash, or a report of the sanitizer build). Now every plan and
 * flow plan holds a reference; fm_context_destroy releases the caller's and
 * the last one frees the OpenCL objects. Each case runs in a child process
 * (subprocess.h), so that a crash fails the test rather than ending it; the
 * sanitizer build (scripts/sanitize.sh) runs the same children under ASan.
 *
 *   1. destroy the context first, then use every call of the plan and the
 *      flow plan (bit-identical to before), then destroy them;
 *   2. threads: each runs estimates on its own plan of one context, which
 *      the main thread destroys while they run; the threads destroy their
 *      plans in any order;
 *   3. churn: contexts and plans created and destroyed in shuffled orders. */
#include "test_util.h"
#include "subprocess.h"

#include <pthread.h>

static const int W = 64, H = 48;
static const fm_camera CAM = {70, 72, 31.5, 24.0};
static float *g_flow, *g_f0, *g_f1;

static void make_inputs(void)
{
    const double T[3] = {0.3, -0.2, 0.93}, om[3] = {0.002, -0.001, 0.003};
    g_flow = malloc(sizeof(float) * 2 * W * H);
    fm_test_flow(W, H, &CAM, T, om, 2, 8, g_flow);
    g_f0 = malloc(sizeof(float) * W * H);
    g_f1 = malloc(sizeof(float) * W * H);
    for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
            g_f0[y * W + x] = (float)(100 + 50 * sin(0.3 * x) * cos(0.25 * y));
            g_f1[y * W + x] = (float)(100 + 50 * sin(0.3 * (x - 1)) * cos(0.25 * y));
        }
}

typedef struct {
    fm_motion general, robust, given, batch[2];
    fm_moments moments;
    float depth[64 * 48];
    float hs[2 * 64 * 48];
} results;

static void run_all(fm_plan *p, fm_flow_plan *fp, results *r)
{
    memset(r, 0, sizeof *r);
    const double T[3] = {0.3, -0.2, 0.93};
    CHECK_OK(fm_plan_estimate(p, FM_METHOD_BH_GENERAL, g_flow, NULL, &r->general));
    CHECK_OK(fm_plan_estimate_robust(p, FM_METHOD_BH_GENERAL, g_flow, NULL, FM_ROBUST_CAUCHY,
                                     &r->robust, NULL));
    CHECK_OK(fm_plan_rotation_given(p, g_flow, NULL, T, &r->given));
    CHECK_OK(fm_plan_depth(p, g_flow, NULL, &r->general, r->depth));
    CHECK_OK(fm_plan_moments(p, g_flow, NULL, &r->moments));
    CHECK_OK(fm_plan_estimate_batch(p, FM_METHOD_BH_TRANSLATION, g_flow, 2, 0, NULL, 0,
                                    r->batch, NULL));
    if (fp)
        CHECK_OK(fm_flow_plan_run(fp, g_f0, g_f1, r->hs));
}

/* Reuse freed heap memory of every small size class with a junk pattern:
 * a freed context read afterwards then holds garbage (without the sanitizer
 * a use-after-free would otherwise often read the old, intact bytes) */
static void **clobber_heap(void)
{
    void **blocks = malloc(sizeof(void *) * 256);
    for (int i = 0; i < 256; ++i) {
        const size_t n = 16 * (size_t)(i % 128 + 1);
        blocks[i] = malloc(n);
        memset(blocks[i], 0xA5, n);
    }
    return blocks;
}
static void free_blocks(void **blocks)
{
    for (int i = 0; i < 256; ++i)
        free(blocks[i]);
    free(blocks);
}

/* 1: the context first; the robust buffers are created after it went */
static int case_context_first(void *arg)
{
    (void)arg;
    make_inputs();
    results *before = malloc(sizeof *before), *after = malloc(sizeof *after);
    fm_context *ctx = fm_test_context();
    fm_plan *p = NULL, *q = NULL;
    fm_flow_plan *fp = NULL;
    fm_hs_options o;
    fm_hs_options_init(&o);
    o.levels = 2;
    o.iterations = 5;
    CHECK_OK(fm_plan_create(ctx, W, H, &CAM, NULL, &p));
    CHECK_OK(fm_flow_plan_create(ctx, W, H, &o, &fp));
    if (!p || !fp)
        return 1;
    run_all(p, fp, before);
    CHECK_OK(fm_plan_create(ctx, W, H, &CAM, NULL, &q)); /* never used before the destroy */
    fm_context_destroy(ctx);
    ctx = NULL;
    void **junk = clobber_heap();
    run_all(p, fp, after);
    CHECK(memcmp(before, after, sizeof *before) == 0);
    run_all(q, NULL, after);
    CHECK(memcmp(&before->general, &after->general, sizeof after->general) == 0);
    CHECK(memcmp(&before->robust, &after->robust, sizeof after->robust) == 0);
    fm_plan_destroy(p);
    run_all(q, fp, after); /* the context lives on in q and fp */
    CHECK(memcmp(before->hs, after->hs, sizeof after->hs) == 0);
    fm_flow_plan_destroy(fp);
    fm_plan_destroy(q); /* the last reference: frees the OpenCL context */
    free_blocks(junk);
    free(before);
    free(after);
    return fm_test_failures != 0;
}

/* 2: threads */
#define NTHREADS 4
#define ROUNDS 12
typedef struct {
    fm_plan *plan;
    fm_flow_plan *fp;
    pthread_barrier_t *start;
    const fm_motion *want;
    int failures;
} worker;

static void *work(void *arg)
{
    worker *w = arg;
    pthread_barrier_wait(w->start);
    for (int i = 0; i < ROUNDS; ++i) {
        fm_motion m;
        if (fm_plan_estimate(w->plan, FM_METHOD_BH_GENERAL, g_flow, NULL, &m) != FM_OK ||
            memcmp(&m, w->want, sizeof m) != 0)
            ++w->failures;
    }
    fm_plan_destroy(w->plan);
    if (w->fp) {
        float *out = malloc(sizeof(float) * 2 * W * H);
        if (fm_flow_plan_run(w->fp, g_f0, g_f1, out) != FM_OK)
            ++w->failures;
        free(out);
        fm_flow_plan_destroy(w->fp);
    }
    return NULL;
}

static int case_threads(void *arg)
{
    (void)arg;
    make_inputs();
    fm_context *ctx = fm_test_context();
    fm_motion want;
    worker ws[NTHREADS];
    pthread_t th[NTHREADS];
    pthread_barrier_t start;
    pthread_barrier_init(&start, NULL, NTHREADS + 1);
    fm_hs_options o;
    fm_hs_options_init(&o);
    o.levels = 1;
    o.iterations = 2;
    for (int t = 0; t < NTHREADS; ++t) {
        memset(&ws[t], 0, sizeof ws[t]);
        CHECK_OK(fm_plan_create(ctx, W, H, &CAM, NULL, &ws[t].plan));
        if (t % 2)
            CHECK_OK(fm_flow_plan_create(ctx, W, H, &o, &ws[t].fp));
        if (!ws[t].plan)
            return 1;
        ws[t].start = &start;
        ws[t].want = &want;
    }
    CHECK_OK(fm_plan_estimate(ws[0].plan, FM_METHOD_BH_GENERAL, g_flow, NULL, &want));
    for (int t = 0; t < NTHREADS; ++t)
        pthread_create(&th[t], NULL, work, &ws[t]);
    pthread_barrier_wait(&start);
    fm_context_destroy(ctx); /* while the threads run */
    void **junk = clobber_heap();
    int failures = 0;
    for (int t = 0; t < NTHREADS; ++t) {
        pthread_join(th[t], NULL);
        failures += ws[t].failures;
    }
    pthread_barrier_destroy(&start);
    free_blocks(junk);
    CHECK(failures == 0);
    return fm_test_failures != 0;
}

/* 3: churn in shuffled orders */
static int case_churn(void *arg)
{
    (void)arg;
    make_inputs();
    fm_motion want;
    int have = 0;
    for (int round = 0; round < 6; ++round) {
        fm_context *ctx = fm_test_context();
        fm_plan *ps[3] = {NULL, NULL, NULL};
        for (int i = 0; i < 3; ++i)
            CHECK_OK(fm_plan_create(ctx, W, H, &CAM, NULL, &ps[i]));
        /* the context goes first, last, or between the plans */
        const int ctx_at = round % 4;
        int order[3] = {0, 1, 2};
        if (round & 1) {
            order[0] = 2;
            order[2] = 0;
        }
        for (int k = 0; k <= 3; ++k) {
            if (k == ctx_at) {
                fm_context_destroy(ctx);
                free_blocks(clobber_heap());
            }
            if (k == 3)
                break;
            fm_motion m;
            CHECK_OK(fm_plan_estimate(ps[order[k]], FM_METHOD_BH_GENERAL, g_flow, NULL, &m));
            if (!have) {
                want = m;
                have = 1;
            }
            CHECK(memcmp(&m, &want, sizeof m) == 0);
            fm_plan_destroy(ps[order[k]]);
        }
    }
    return fm_test_failures != 0;
}

int main(void)
{
    fm_child_result r;
    fm_test_child(case_context_first, NULL, 300, &r);
    if (!fm_test_child_ok(&r, "context destroyed before its plans"))
        ++fm_test_failures;
    fm_test_child(case_threads, NULL, 300, &r);
    if (!fm_test_child_ok(&r, "context destroyed while threads use its plans"))
        ++fm_test_failures;
    fm_test_child(case_churn, NULL, 300, &r);
    if (!fm_test_child_ok(&r, "contexts and plans destroyed in shuffled orders"))
        ++fm_test_failures;
    return fm_test_finish("test_lifetime");
}
