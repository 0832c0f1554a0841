/* test_fork.c - fork() and the OpenCL runtime (issue 10).
 *
 * PoCL's worker threads do not exist in a child process: fm_plan_create in
 * a child of a process that had created a context waited forever. Now every
 * entry point that would reach OpenCL returns FM_ERR_FORKED there at once,
 * with a message naming the spawn start method, and the destroy functions
 * free host memory without calling OpenCL. A child forked before the first
 * OpenCL call works normally. Every child runs under a time limit
 * (subprocess.h): a hang is a failure, not a stuck test.
 *
 *   1. before any OpenCL call: a child creates a context, plans and
 *      estimates, as a fresh process would;
 *   2. after the parent's first OpenCL call: every entry point in the child
 *      (new context, plans of the parent's context, execute calls on the
 *      parent's plan, flow plans, device list) returns FM_ERR_FORKED
 *      quickly; the inherited objects can be destroyed; a grandchild too;
 *      both _exit() and exit() (atexit handlers, PoCL's included) return;
 *   3. the parent is unaffected: its plans give the same answers. */
#include "test_util.h"
#include "subprocess.h"

/* LeakSanitizer's hook (sanitizer build): in a child forked after the
 * first OpenCL call, the parent's OpenCL objects cannot be released (that
 * would hang), so once dropped they are unreachable by design, and PoCL's
 * data held only by its worker threads (which do not exist in a child)
 * looks leaked too. Such children turn the leak check off for themselves;
 * the fresh child and test_lifetime check the library's own lifetimes. */
static int g_no_leak_check;
int __lsan_is_turned_off(void);
int __lsan_is_turned_off(void) { return g_no_leak_check; }

static const int W = 64, H = 48;
static const fm_camera CAM = {70, 72, 31.5, 24.0};
static float *g_flow, *g_f0, *g_f1;
static fm_context *g_ctx;
static fm_plan *g_plan;
static fm_flow_plan *g_fp;
static fm_motion g_want;

/* 1: a child of a parent that never touched OpenCL */
static int child_fresh(void *arg)
{
    (void)arg;
    fm_context *ctx = fm_test_context();
    fm_plan *p = NULL;
    fm_motion m;
    CHECK_OK(fm_plan_create(ctx, W, H, &CAM, NULL, &p));
    CHECK_OK(fm_plan_estimate(p, FM_METHOD_BH_GENERAL, g_flow, NULL, &m));
    CHECK(m.flags & FM_FLAG_HAS_T);
    printf("fresh child: T = (%.5f, %.5f, %.5f)\n", m.T[0], m.T[1], m.T[2]);
    fm_plan_destroy(p);
    fm_context_destroy(ctx);
    return fm_test_failures != 0;
}

#define CHECK_FORKED(expr)                                                                \
    do {                                                                                  \
        CHECK_STATUS(expr, FM_ERR_FORKED);                                                \
        CHECK(strstr(fm_last_error(), "fork") != NULL);                                   \
        CHECK(strstr(fm_last_error(), "spawn") != NULL);                                  \
    } while (0)

static int all_forked(void)
{
    fm_context *ctx = (fm_context *)1;
    fm_plan *p = (fm_plan *)1;
    fm_flow_plan *fp = (fm_flow_plan *)1;
    fm_motion m, batch[2];
    fm_moments mo;
    float *depth = malloc(sizeof(float) * W * H), *flow = malloc(sizeof(float) * 2 * W * H);
    const double T[3] = {0.3, -0.2, 0.93};
    char list[256];
    CHECK_FORKED(fm_context_create(NULL, &ctx));
    CHECK(ctx == NULL);
    CHECK_FORKED(fm_list_devices(list, sizeof list));
    CHECK_FORKED(fm_plan_create(g_ctx, W, H, &CAM, NULL, &p));
    CHECK(p == NULL);
    CHECK_FORKED(fm_flow_plan_create(g_ctx, W, H, NULL, &fp));
    CHECK(fp == NULL);
    CHECK_FORKED(fm_plan_estimate(g_plan, FM_METHOD_BH_GENERAL, g_flow, NULL, &m));
    CHECK_FORKED(fm_plan_estimate_batch(g_plan, FM_METHOD_BH_TRANSLATION, g_flow, 2, 0, NULL, 0,
                                        batch, NULL));
    CHECK_FORKED(fm_plan_estimate_robust(g_plan, FM_METHOD_BH_GENERAL, g_flow, NULL,
                                         FM_ROBUST_TUKEY, &m, NULL));
    CHECK_FORKED(fm_plan_depth(g_plan, g_flow, NULL, &g_want, depth));
    CHECK_FORKED(fm_plan_rotation_given(g_plan, g_flow, NULL, T, &m));
    CHECK_FORKED(fm_plan_moments(g_plan, g_flow, NULL, &mo));
    CHECK_FORKED(fm_flow_plan_run(g_fp, g_f0, g_f1, flow));
    CHECK(strcmp(fm_status_string(FM_ERR_FORKED), fm_status_string(FM_ERR_TOO_FEW_CONSTRAINTS)));
    CHECK(strstr(fm_status_string(FM_ERR_FORKED), "spawn") != NULL);
    /* argument checks still come first */
    CHECK_STATUS(fm_plan_estimate(NULL, FM_METHOD_BH_GENERAL, g_flow, NULL, &m),
                 FM_ERR_NULL_ARGUMENT);
    free(depth);
    free(flow);
    return fm_test_failures;
}

static int child_grandchild(void *arg)
{
    (void)arg;
    return all_forked() != 0;
}

/* 2: a child of a parent that made OpenCL calls */
static int child_after_init(void *arg)
{
    const int use_exit = *(const int *)arg;
    g_no_leak_check = 1; /* (and the grandchild's) */
    all_forked();
    /* a grandchild is just as forked */
    fm_child_result r;
    fm_test_child(child_grandchild, NULL, 60, &r);
    if (!fm_test_child_ok(&r, "grandchild"))
        ++fm_test_failures;
    /* the inherited objects go without OpenCL calls (which would hang) */
    fm_flow_plan_destroy(g_fp);
    fm_plan_destroy(g_plan);
    fm_context_destroy(g_ctx);
    fflush(stdout);
    if (!use_exit) /* as multiprocessing's children end */
        _exit(fm_test_failures != 0);
    return fm_test_failures != 0; /* exit(), atexit handlers (PoCL's included) and all */
}

int main(void)
{
    const double T[3] = {0.3, -0.2, 0.93}, om[3] = {0.002, -0.001, 0.003};
    g_flow = malloc(sizeof(float) * 2 * W * H);
    fm_test_flow(W, H, &CAM, T, om, 2, 8, g_flow);
    g_f0 = malloc(sizeof(float) * W * H);
    g_f1 = malloc(sizeof(float) * W * H);
    for (int i = 0; i < W * H; ++i) {
        g_f0[i] = (float)(100 + 50 * sin(0.3 * (i % W)) * cos(0.25 * (i / W)));
        g_f1[i] = (float)(100 + 50 * sin(0.3 * (i % W - 1)) * cos(0.25 * (i / W)));
    }

    fm_child_result r;
    fm_test_child(child_fresh, NULL, 300, &r);
    if (!fm_test_child_ok(&r, "child forked before any OpenCL call"))
        ++fm_test_failures;

    g_ctx = fm_test_context();
    CHECK_OK(fm_plan_create(g_ctx, W, H, &CAM, NULL, &g_plan));
    CHECK_OK(fm_flow_plan_create(g_ctx, W, H, NULL, &g_fp));
    if (!g_plan || !g_fp)
        return fm_test_finish("test_fork");
    CHECK_OK(fm_plan_estimate(g_plan, FM_METHOD_BH_GENERAL, g_flow, NULL, &g_want));
    float *hs = malloc(sizeof(float) * 2 * W * H), *hs2 = malloc(sizeof(float) * 2 * W * H);
    CHECK_OK(fm_flow_plan_run(g_fp, g_f0, g_f1, hs));

    for (int use_exit = 0; use_exit < 2; ++use_exit) {
        fm_test_child(child_after_init, &use_exit, 60, &r);
        if (!fm_test_child_ok(&r, use_exit ? "child after OpenCL, exit()"
                                           : "child after OpenCL, _exit()"))
            ++fm_test_failures;
    }

    /* 3: the parent goes on as before */
    fm_motion m;
    CHECK_OK(fm_plan_estimate(g_plan, FM_METHOD_BH_GENERAL, g_flow, NULL, &m));
    CHECK(memcmp(&m, &g_want, sizeof m) == 0);
    CHECK_OK(fm_flow_plan_run(g_fp, g_f0, g_f1, hs2));
    CHECK(memcmp(hs, hs2, sizeof(float) * 2 * W * H) == 0);
    fm_context *c2 = NULL;
    CHECK_OK(fm_context_create(NULL, &c2));
    fm_context_destroy(c2);
    fm_flow_plan_destroy(g_fp);
    fm_plan_destroy(g_plan);
    fm_context_destroy(g_ctx);
    free(hs);
    free(hs2);
    free(g_flow);
    free(g_f0);
    free(g_f1);
    return fm_test_finish("test_fork");
}
