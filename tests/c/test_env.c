/* test_env.c - the PoCL environment (issue 10, section 4).
 *
 * Before the library's first OpenCL call a process checks the PoCL
 * variables that crash or abort PoCL, and the directory of PoCL's kernel
 * cache (flowmotion.h, ENVIRONMENT). What each case did before:
 *   POCL_MAX_PTHREAD_COUNT=-5             SIGSEGV inside PoCL
 *   POCL_MAX_PTHREAD_COUNT=100000         abort (pthread_create fails)
 *   POCL_MAX_WORK_GROUP_SIZE=0            abort (an assertion)
 *   POCL_CACHE_DIR= (empty)               abort (an assertion)
 *   HOME read-only, no XDG_CACHE_HOME,    "no device; install pocl-opencl-icd"
 *     no POCL_CACHE_DIR
 *   POCL_CACHE_DIR unwritable             "no device; install pocl-opencl-icd"
 *   POCL_CACHE_DIR on a full file system  FM_ERR_BUILD_FAILED with an empty log
 *   ... with 256 KiB left                 "LLVM ERROR: IO failure ...", exit(1)
 * Now: a bad variable is FM_ERR_INVALID_ARGUMENT naming it; an unusable
 * cache is replaced by a private one with exactly one warning line, and
 * estimates work; with no usable directory at all the error names each one.
 *
 * Every case runs in a child process (subprocess.h) with its own
 * environment, and checks the status, the message, the child's exit status
 * and its stderr. Read-only and full file systems are tmpfs mounts in a
 * private mount namespace of the child (unshare), so nothing outlives it;
 * without the privilege for that (not root) the unwritable directories are
 * chmod 0555 instead and the full file system is skipped. The fallback
 * cache goes to $PWD/env_tmp (TMPDIR), kept between runs so that only the
 * first run compiles the kernels. */
#define _GNU_SOURCE /* unshare, CLONE_NEWNS */
#include "test_util.h"
#include "subprocess.h"

#include <fcntl.h>
#include <sched.h>
#include <sys/mount.h>
#include <sys/stat.h>

#define SKIP 77

static char g_tmp[4096];  /* TMPDIR of the children: the fallback goes there */
static char g_root[4096]; /* scratch directories of this run */

typedef struct {
    const char *name;
    const char *env[8][2]; /* {variable, value}; value NULL: unset */
    int mount;             /* 0 none; 1 read-only tmpfs at g_root/ro; 2 full tmpfs at
                              g_root/full; 3 read-only tmpfs over TMPDIR, /tmp, /var/tmp too;
                              4 an empty 4 MiB tmpfs at g_root/full; 5 a 1 MiB one
                              with 256 KiB free */
    fm_status want;        /* of fm_context_create */
    const char *msg[3];    /* in the message, or (want == FM_OK) in the warning */
    int warnings;          /* warning lines expected on stderr */
} scenario;

static int mount_private(const scenario *sc)
{
    char ro[4200], full[4200];
    snprintf(ro, sizeof ro, "%s/ro", g_root);
    snprintf(full, sizeof full, "%s/full", g_root);
    if (geteuid() != 0) {
        if (sc->mount >= 2)
            return SKIP;
        return chmod(ro, 0555) == 0 ? 0 : SKIP; /* read-only for this user */
    }
    if (unshare(CLONE_NEWNS) != 0 || mount(NULL, "/", NULL, MS_REC | MS_PRIVATE, NULL) != 0) {
        printf("skipped: no private mount namespace (%s)\n", strerror(errno));
        return SKIP;
    }
    if (sc->mount == 1 || sc->mount == 3)
        if (mount("tmpfs", ro, "tmpfs", MS_RDONLY, "size=64k") != 0)
            return SKIP;
    if (sc->mount == 3) {
        const char *dirs[] = {g_tmp, "/tmp", "/var/tmp"};
        for (int i = 0; i < 3; ++i)
            if (mount("tmpfs", dirs[i], "tmpfs", MS_RDONLY, "size=64k") != 0)
                return SKIP;
    }
    if (sc->mount == 4) /* 4 MiB, empty: less than a kernel build may need */
        if (mount("tmpfs", full, "tmpfs", 0, "size=4m") != 0)
            return SKIP;
    if (sc->mount == 5) { /* 1 MiB with 256 KiB left: LLVM ran out in mid-build */
        if (mount("tmpfs", full, "tmpfs", 0, "size=1m") != 0)
            return SKIP;
        char fill[4300];
        snprintf(fill, sizeof fill, "%s/fill", full);
        const int fd = open(fill, O_WRONLY | O_CREAT | O_TRUNC, 0600);
        static char block[768 * 1024];
        if (fd < 0 || write(fd, block, sizeof block) != (ssize_t)sizeof block)
            return SKIP;
        close(fd);
    }
    if (sc->mount == 2) { /* 1 MiB, filled to the last block */
        if (mount("tmpfs", full, "tmpfs", 0, "size=1m") != 0)
            return SKIP;
        char fill[4300];
        snprintf(fill, sizeof fill, "%s/fill", full);
        const int fd = open(fill, O_WRONLY | O_CREAT | O_TRUNC, 0600);
        static char block[65536];
        while (fd >= 0 && write(fd, block, sizeof block) > 0)
            ;
        while (fd >= 0 && write(fd, block, 512) > 0)
            ;
        if (fd >= 0)
            close(fd);
    }
    return 0;
}

static int run_scenario(void *arg)
{
    const scenario *sc = arg;
    setenv("TMPDIR", g_tmp, 1);
    for (int i = 0; i < 8 && sc->env[i][0]; ++i) {
        if (sc->env[i][1])
            setenv(sc->env[i][0], sc->env[i][1], 1);
        else
            unsetenv(sc->env[i][0]);
    }
    if (sc->mount) {
        const int m = mount_private(sc);
        if (m)
            return m;
    }
    fm_context *ctx = NULL;
    const fm_status s = fm_context_create(NULL, &ctx);
    printf("%s: fm_context_create: %d (%s)%s%s\n", sc->name, (int)s, fm_status_string(s),
           s ? ": " : "", s ? fm_last_error() : "");
    CHECK_STATUS(s, sc->want);
    if (s != FM_OK) {
        CHECK(ctx == NULL);
        for (int i = 0; i < 3 && sc->msg[i]; ++i)
            CHECK(strstr(fm_last_error(), sc->msg[i]) != NULL);
        /* the device list says the same */
        char list[256];
        CHECK_STATUS(fm_list_devices(list, sizeof list), sc->want);
        return fm_test_failures != 0;
    }
    /* a working context: a plan and an estimate of a known motion */
    const int w = 40, h = 30;
    const fm_camera cam = {40, 40, 19.5, 14.5};
    const double T[3] = {0.2, -0.1, 0.97}, om[3] = {0, 0, 0};
    float *flow = malloc(sizeof(float) * 2 * w * h);
    fm_test_flow(w, h, &cam, T, om, 2, 8, flow);
    fm_plan *p = NULL;
    fm_motion m;
    CHECK_OK(fm_plan_create(ctx, w, h, &cam, NULL, &p));
    CHECK_OK(fm_plan_estimate(p, FM_METHOD_BH_TRANSLATION, flow, NULL, &m));
    /* noise-free float32 flow: T to float precision (condition ~1e3) */
    CHECK(fm_test_angle(m.T, T) < 1e-3);
    fm_plan_destroy(p);
    fm_context_destroy(ctx);
    free(flow);
    const char *cache = getenv("POCL_CACHE_DIR");
    printf("%s: POCL_CACHE_DIR is now %s\n", sc->name, cache ? cache : "(unset)");
    if (sc->warnings)
        CHECK(cache && strstr(cache, g_tmp) == cache);
    return fm_test_failures != 0;
}

int main(void)
{
    if (!getcwd(g_tmp, sizeof g_tmp - 64))
        return 1;
    strcat(g_tmp, "/env_tmp");
    mkdir(g_tmp, 0700);
    snprintf(g_root, sizeof g_root, "%s/run-%ld", g_tmp, (long)getpid());
    char ro[4200], full[4200], home_ro[4200], ro_cache[4300], full_cache[4300];
    snprintf(ro, sizeof ro, "%s/ro", g_root);
    snprintf(full, sizeof full, "%s/full", g_root);
    snprintf(ro_cache, sizeof ro_cache, "%s/cache", ro);
    snprintf(full_cache, sizeof full_cache, "%s/cache", full);
    snprintf(home_ro, sizeof home_ro, "%s/.cache/pocl/kcache", ro);
    mkdir(g_root, 0700);
    mkdir(ro, 0755);
    mkdir(full, 0755);

    const scenario cases[] = {
        /* variables PoCL would crash or abort on */
        {"threads -5", {{"POCL_MAX_PTHREAD_COUNT", "-5"}}, 0, FM_ERR_INVALID_ARGUMENT,
         {"POCL_MAX_PTHREAD_COUNT=\"-5\"", "1 to"}, 0},
        {"threads 100000", {{"POCL_MAX_PTHREAD_COUNT", "100000"}}, 0, FM_ERR_INVALID_ARGUMENT,
         {"POCL_MAX_PTHREAD_COUNT=\"100000\"", "worker threads"}, 0},
        {"threads 0", {{"POCL_MAX_PTHREAD_COUNT", "0"}}, 0, FM_ERR_INVALID_ARGUMENT,
         {"POCL_MAX_PTHREAD_COUNT"}, 0},
        {"threads empty", {{"POCL_MAX_PTHREAD_COUNT", ""}}, 0, FM_ERR_INVALID_ARGUMENT,
         {"POCL_MAX_PTHREAD_COUNT"}, 0},
        {"threads 4x", {{"POCL_MAX_PTHREAD_COUNT", "4x"}}, 0, FM_ERR_INVALID_ARGUMENT,
         {"POCL_MAX_PTHREAD_COUNT"}, 0},
        {"threads 2^63", {{"POCL_MAX_PTHREAD_COUNT", "9223372036854775808"}}, 0,
         FM_ERR_INVALID_ARGUMENT, {"POCL_MAX_PTHREAD_COUNT"}, 0},
        {"min threads -4", {{"POCL_PTHREAD_MIN_THREADS", "-4"}}, 0, FM_ERR_INVALID_ARGUMENT,
         {"POCL_PTHREAD_MIN_THREADS"}, 0},
        {"work-group 0", {{"POCL_MAX_WORK_GROUP_SIZE", "0"}}, 0, FM_ERR_INVALID_ARGUMENT,
         {"POCL_MAX_WORK_GROUP_SIZE"}, 0},
        {"work-group 2^31", {{"POCL_MAX_WORK_GROUP_SIZE", "2147483648"}}, 0,
         FM_ERR_INVALID_ARGUMENT, {"POCL_MAX_WORK_GROUP_SIZE"}, 0},
        {"kernel cache yes", {{"POCL_KERNEL_CACHE", "yes"}}, 0, FM_ERR_INVALID_ARGUMENT,
         {"POCL_KERNEL_CACHE", "0", "1"}, 0},
        /* good values pass without a word */
        {"threads 2", {{"POCL_MAX_PTHREAD_COUNT", "2"}, {"POCL_PTHREAD_MIN_THREADS", "1"}}, 0,
         FM_OK, {NULL}, 0},
        /* kernel caches PoCL cannot use */
        {"cache dir empty", {{"POCL_CACHE_DIR", ""}}, 0, FM_OK, {"set but empty"}, 1},
        {"cache dir read-only", {{"POCL_CACHE_DIR", ro_cache}}, 1, FM_OK,
         {ro_cache, "cannot"}, 1},
        {"HOME read-only",
         {{"POCL_CACHE_DIR", NULL}, {"XDG_CACHE_HOME", NULL}, {"HOME", ro}}, 1, FM_OK,
         {home_ro, "cannot"}, 1},
        {"XDG_CACHE_HOME read-only, cache off",
         {{"POCL_CACHE_DIR", NULL}, {"XDG_CACHE_HOME", ro}, {"POCL_KERNEL_CACHE", "0"}}, 1,
         FM_OK, {"pocl/uncached", "cannot"}, 1},
        {"cache dir on a full file system", {{"POCL_CACHE_DIR", full_cache}}, 2, FM_OK,
         {full_cache, "No space left"}, 1},
        {"cache dir with 256 KiB free", {{"POCL_CACHE_DIR", full_cache}}, 5, FM_OK,
         {full_cache, "only 0.2 MiB free"}, 1},
        {"cache dir with 4 MiB free", {{"POCL_CACHE_DIR", full_cache}}, 4, FM_OK,
         {full_cache, "only 4.0 MiB free"}, 1},
        {"nowhere to cache", {{"POCL_CACHE_DIR", ro_cache}}, 3, FM_ERR_INVALID_ARGUMENT,
         {ro_cache, "/var/tmp/flowmotion-pocl-cache-", "POCL_CACHE_DIR to a writable"}, 0},
    };
    int skipped = 0;
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; ++i) {
        const scenario *sc = &cases[i];
        fm_child_result r;
        fm_test_child(run_scenario, (void *)sc, 300, &r);
        if (!r.timed_out && WIFEXITED(r.status) && WEXITSTATUS(r.status) == SKIP) {
            printf("%s: skipped (%s)\n", sc->name, geteuid() ? "not root" : "mount refused");
            ++skipped;
            continue;
        }
        if (!fm_test_child_ok(&r, sc->name)) {
            ++fm_test_failures;
            continue;
        }
        const int warnings = fm_test_count_lines(r.out, "flowmotion: warning");
        if (warnings != sc->warnings) {
            fprintf(stderr, "%s: %d warning line(s), expected %d; output:\n%s\n", sc->name,
                    warnings, sc->warnings, r.out);
            ++fm_test_failures;
        }
        if (sc->warnings)
            for (int k = 0; k < 3 && sc->msg[k]; ++k)
                if (fm_test_count_lines(r.out, sc->msg[k]) < 1 ||
                    !strstr(strstr(r.out, "flowmotion: warning"), sc->msg[k])) {
                    fprintf(stderr, "%s: the warning does not say \"%s\":\n%s\n", sc->name,
                            sc->msg[k], r.out);
                    ++fm_test_failures;
                }
        /* nothing else on stderr: no PoCL or LLVM message, no second warning
         * (clang's "N warnings generated." of a cold kernel build is
         * tolerated here: the kernels' build log has its own test) */
        char prefix[128];
        snprintf(prefix, sizeof prefix, "%s: ", sc->name);
        for (const char *line = r.out; *line;) {
            const char *e = strchr(line, '\n');
            const size_t len = e ? (size_t)(e - line) : strlen(line);
            int count = 0, used = 0;
            const int clang_summary =
                sscanf(line, "%d warning%*[s] generated.%n", &count, &used) >= 1 && used > 0 &&
                (size_t)used == len;
            if (len && strncmp(line, prefix, strlen(prefix)) != 0 &&
                strncmp(line, "flowmotion: warning", 19) != 0 && !clang_summary) {
                fprintf(stderr, "%s: unexpected output line: %.*s\n", sc->name, (int)len, line);
                ++fm_test_failures;
            }
            line += len + (e != NULL);
        }
        fputs(r.out, stdout);
    }
    /* this run's scratch directories (the children's mounts died with them) */
    rmdir(ro);
    rmdir(full);
    rmdir(g_root);
    printf("test_env: %d case(s) skipped\n", skipped);
    return fm_test_finish("test_env");
}
