/* context.c - the process's OpenCL runtime (environment, kernel cache,
 * fork), platform and device selection, program compilation, and the
 * context's reference count.
 *
 * A context is created once per process (or per device) and compiles every
 * kernel of the library in one program; plans then only create kernel
 * objects from it. PoCL caches the compiled binary on disk (POCL_CACHE_DIR),
 * so a second process pays for a cache lookup, not a compilation.
 *
 * Before the library's first OpenCL call in a process (runtime_init) the
 * PoCL variables that crash or abort PoCL when out of range are checked,
 * and so is the directory PoCL will use for its kernel cache (PoCL 3.1's
 * rule, lib/CL/pocl_cache.c: POCL_CACHE_DIR if set, else
 * $XDG_CACHE_HOME/pocl/kcache, else $HOME/.cache/pocl/kcache, else
 * /tmp/pocl/kcache; "uncached" instead of "kcache" when POCL_KERNEL_CACHE is
 * not 1). PoCL cannot report an unusable cache: a directory it cannot create
 * makes it list no device, a full disk makes LLVM exit(1) from inside a
 * build. So a directory that cannot be created, written or that has less
 * than FM_CACHE_MIN_FREE bytes free is replaced, with one warning line on
 * stderr, by a private per-user directory under $TMPDIR, /tmp or /var/tmp
 * (POCL_CACHE_DIR is set to it in the process environment).
 *
 * fork(): PoCL's worker threads do not exist in a child process, and its
 * first call there waits for them forever. The pthread_atfork handlers below
 * (registered when the library is loaded, so that no fork can slip between
 * the first OpenCL call and the registration) mark a child forked after the
 * first OpenCL call; every entry point that would reach OpenCL then returns
 * FM_ERR_FORKED, and the destroy functions free host memory only. */
#define _POSIX_C_SOURCE 200809L /* mkstemp, statvfs, setenv, lstat, pthread_atfork */
#include <ctype.h>
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include "internal.h"

/* generated at build time from the kernels/ sources (cmake/embed_kernels.cmake) */
extern const char fm_kernel_source[];

#define FM_MAX_DEVICES 64

/* ---- the process's OpenCL runtime -------------------------------------- */

/* Free space a kernel cache directory needs: one cold build of the library's
 * program and kernels writes ~0.3 MiB of cache entries and a few MiB of
 * LLVM temporaries (measured with PoCL 3.1); the margin covers other
 * programs of the same process. */
#define FM_CACHE_MIN_FREE (32ull << 20)
/* PoCL starts this many worker threads at its initialisation (POCL_MAX_PTHREAD_COUNT,
 * POCL_PTHREAD_MIN_THREADS); negative values crash it, too many abort it */
#define FM_MAX_POCL_THREADS 4096

static pthread_mutex_t rt_lock = PTHREAD_MUTEX_INITIALIZER;
static atomic_int rt_ready;  /* 1 from just before the library's first OpenCL call */
static atomic_int rt_forked; /* 1 in a process forked after that */
static char rt_cache[1024];  /* the kernel cache directory PoCL was left to use */

static void rt_prepare(void) { pthread_mutex_lock(&rt_lock); }
static void rt_parent(void) { pthread_mutex_unlock(&rt_lock); }
static void rt_child(void)
{
    /* the forking thread held rt_lock (rt_prepare) and is the child's only thread */
    pthread_mutex_unlock(&rt_lock);
    if (atomic_load(&rt_ready))
        atomic_store(&rt_forked, 1);
}

__attribute__((constructor)) static void rt_register_fork_handlers(void)
{
    pthread_atfork(rt_prepare, rt_parent, rt_child);
}

int fm__forked(void) { return atomic_load_explicit(&rt_forked, memory_order_relaxed); }

fm_status fm__check_fork(const char *fn)
{
    if (!fm__forked())
        return FM_OK;
    return fm__fail(FM_ERR_FORKED,
                    "%s: this process was forked after the library had initialised its "
                    "OpenCL runtime in the parent; PoCL's worker threads do not survive "
                    "fork() and any OpenCL call here would hang. Use the library only in "
                    "processes that did not inherit it initialised: start workers with "
                    "multiprocessing's \"spawn\" (or \"forkserver\") start method, or fork "
                    "before the first context is created", fn);
}

const char *fm__cache_dir(void) { return rt_cache; }

/* a PoCL integer variable, read with atoi() by PoCL: if set, a whole decimal
 * number in lo..hi */
static fm_status check_int_var(const char *name, long long lo, long long hi, const char *what)
{
    const char *v = getenv(name);
    if (!v)
        return FM_OK;
    int digits = *v != '\0';
    for (const char *c = v; *c; ++c)
        digits &= isdigit((unsigned char)*c) != 0;
    errno = 0;
    const long long n = digits ? strtoll(v, NULL, 10) : 0;
    if (!digits || errno == ERANGE || n < lo || n > hi)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "environment variable %s=\"%.40s\"%s is not valid: PoCL reads it as %s "
                        "and needs a whole number from %lld to %lld (unset it for PoCL's "
                        "default)", name, v, strlen(v) > 40 ? "..." : "", what, lo, hi);
    return FM_OK;
}

static fm_status check_pocl_env(void)
{
    /* the thread counts: PoCL starts max(MAX, MIN) threads at once */
    long long threads = FM_MAX_POCL_THREADS;
    struct rlimit rl;
    if (getrlimit(RLIMIT_NPROC, &rl) == 0 && rl.rlim_cur != RLIM_INFINITY &&
        (long long)rl.rlim_cur < threads)
        threads = (long long)rl.rlim_cur; /* the process could not start more */
    if (threads < 1)
        threads = 1;
    fm_status s;
    if ((s = check_int_var("POCL_MAX_PTHREAD_COUNT", 1, threads,
                           "the number of worker threads")) != FM_OK ||
        (s = check_int_var("POCL_PTHREAD_MIN_THREADS", 1, threads,
                           "the least number of worker threads")) != FM_OK ||
        (s = check_int_var("POCL_MAX_WORK_GROUP_SIZE", 1, INT_MAX,
                           "the largest work-group size")) != FM_OK)
        return s;
    /* PoCL reads any value not starting with 1 as "off" ("yes" included) */
    const char *kc = getenv("POCL_KERNEL_CACHE");
    if (kc && strcmp(kc, "0") != 0 && strcmp(kc, "1") != 0)
        return fm__fail(FM_ERR_INVALID_ARGUMENT,
                        "environment variable POCL_KERNEL_CACHE=\"%.40s\" is not valid: PoCL "
                        "takes only a leading 1 as on, so set 1 (keep compiled kernels on "
                        "disk, the default) or 0 (compile anew in every process)", kc);
    return FM_OK;
}

/* mkdir -p with mode 0777 & ~umask; 0 or an errno value */
static int make_dirs(const char *path)
{
    char buf[sizeof rt_cache];
    const size_t n = strlen(path);
    if (n == 0 || n >= sizeof buf)
        return n == 0 ? ENOENT : ENAMETOOLONG;
    memcpy(buf, path, n + 1);
    for (size_t i = 1; i <= n; ++i) {
        if (buf[i] != '/' && buf[i] != '\0')
            continue;
        const char c = buf[i];
        buf[i] = '\0';
        if (mkdir(buf, 0777) != 0 && errno != EEXIST)
            return errno;
        buf[i] = c;
    }
    struct stat st;
    if (stat(path, &st) != 0)
        return errno;
    return S_ISDIR(st.st_mode) ? 0 : ENOTDIR;
}

/* Can PoCL keep its cache in dir? Creates it (PoCL would), writes and
 * removes a probe file, checks the free space. 1 if usable; otherwise 0
 * with the reason in why. */
static int usable_cache_dir(const char *dir, char *why, size_t nwhy)
{
    if (!*dir) {
        snprintf(why, nwhy, "POCL_CACHE_DIR is set but empty");
        return 0;
    }
    int e = make_dirs(dir);
    if (e) {
        snprintf(why, nwhy, "cannot create it: %s", strerror(e));
        return 0;
    }
    char probe[sizeof rt_cache + 32];
    if (snprintf(probe, sizeof probe, "%s/.flowmotion-probe-XXXXXX", dir) >= (int)sizeof probe) {
        snprintf(why, nwhy, "the path is too long");
        return 0;
    }
    const int fd = mkstemp(probe);
    if (fd < 0) {
        snprintf(why, nwhy, "cannot write in it: %s", strerror(errno));
        return 0;
    }
    /* one block: an inode alone fits on a full file system */
    static const char block[4096];
    const ssize_t w = write(fd, block, sizeof block);
    e = w == (ssize_t)sizeof block ? 0 : w < 0 ? errno : ENOSPC;
    close(fd);
    unlink(probe);
    if (e) {
        snprintf(why, nwhy, "cannot write in it: %s", strerror(e));
        return 0;
    }
    struct statvfs fs;
    if (statvfs(dir, &fs) == 0) {
        const unsigned long long avail = (unsigned long long)fs.f_bavail * fs.f_frsize;
        if (avail < FM_CACHE_MIN_FREE) {
            snprintf(why, nwhy, "only %.1f MiB free of the %llu MiB a kernel build may need",
                     avail / 1048576.0, FM_CACHE_MIN_FREE >> 20);
            return 0;
        }
        if (fs.f_files > 0 && fs.f_favail < 256) {
            snprintf(why, nwhy, "only %llu free inodes", (unsigned long long)fs.f_favail);
            return 0;
        }
    }
    return 1;
}

/* The directory PoCL 3.1 will use (see the header), into out. */
static void pocl_cache_rule(char *out, size_t n)
{
    const char *kc = getenv("POCL_KERNEL_CACHE");
    const char *leaf = !kc || kc[0] == '1' ? "pocl/kcache" : "pocl/uncached";
    const char *d = getenv("POCL_CACHE_DIR"), *x = getenv("XDG_CACHE_HOME"),
               *h = getenv("HOME");
    if (d)
        snprintf(out, n, "%s", d);
    else if (x && *x)
        snprintf(out, n, "%s/%s", x, leaf);
    else if (h)
        snprintf(out, n, "%s/.cache/%s", h, leaf);
    else
        snprintf(out, n, "/tmp/%s", leaf);
}

/* A private per-user cache under base: created 0700, or an existing one of
 * ours (a directory, not a link, owned by this user, writable by no other). */
static int private_cache_dir(const char *base, char *out, size_t n, char *why, size_t nwhy)
{
    if (snprintf(out, n, "%s/flowmotion-pocl-cache-%lu", base, (unsigned long)geteuid()) >=
        (int)n) {
        snprintf(why, nwhy, "the path is too long");
        return 0;
    }
    if (mkdir(out, 0700) != 0 && errno != EEXIST) {
        snprintf(why, nwhy, "cannot create it: %s", strerror(errno));
        return 0;
    }
    struct stat st;
    if (lstat(out, &st) != 0 || !S_ISDIR(st.st_mode) || st.st_uid != geteuid() ||
        (st.st_mode & 022)) {
        snprintf(why, nwhy, "it exists and is not a private directory of this user");
        return 0;
    }
    return usable_cache_dir(out, why, nwhy);
}

/* Settle the kernel cache directory (see the header): FM_OK with rt_cache
 * set, after at most one warning line; or FM_ERR_INVALID_ARGUMENT naming
 * every directory tried. */
static fm_status settle_cache(void)
{
    char dir[sizeof rt_cache], why[256];
    pocl_cache_rule(dir, sizeof dir);
    if (usable_cache_dir(dir, why, sizeof why)) {
        snprintf(rt_cache, sizeof rt_cache, "%s", dir);
        return FM_OK;
    }
    char tried[2048], label[sizeof dir + 2];
    snprintf(label, sizeof label, *dir ? "%s" : "\"%s\"", dir);
    snprintf(tried, sizeof tried, "%s%s (%s)", getenv("POCL_CACHE_DIR") ? "POCL_CACHE_DIR " : "",
             label, why);
    const char *tmp = getenv("TMPDIR");
    const char *bases[] = {tmp && tmp[0] == '/' ? tmp : NULL, "/tmp", "/var/tmp"};
    for (size_t i = 0; i < sizeof bases / sizeof bases[0]; ++i) {
        if (!bases[i] || (i > 0 && bases[0] && strcmp(bases[i], bases[0]) == 0))
            continue;
        char alt[sizeof rt_cache], why2[256];
        if (private_cache_dir(bases[i], alt, sizeof alt, why2, sizeof why2)) {
            if (setenv("POCL_CACHE_DIR", alt, 1) != 0)
                return fm__fail(FM_ERR_OUT_OF_MEMORY, "setting POCL_CACHE_DIR: %s",
                                strerror(errno));
            snprintf(rt_cache, sizeof rt_cache, "%s", alt);
            fprintf(stderr,
                    "flowmotion: warning: PoCL kernel cache %s: %s; using %s instead "
                    "(set POCL_CACHE_DIR to choose another)\n", label, why, alt);
            return FM_OK;
        }
        const size_t used = strlen(tried);
        snprintf(tried + used, sizeof tried - used, "; %s (%s)", alt, why2);
    }
    return fm__fail(FM_ERR_INVALID_ARGUMENT,
                    "no usable directory for PoCL's kernel cache, which it needs to build "
                    "kernels: %s. Set POCL_CACHE_DIR to a writable directory with at least "
                    "%llu MiB free", tried, FM_CACHE_MIN_FREE >> 20);
}

/* Everything that must precede the library's first OpenCL call; cheap after
 * the first success. */
static fm_status runtime_init(const char *fn)
{
    fm_status s = fm__check_fork(fn);
    if (s != FM_OK || atomic_load(&rt_ready))
        return s;
    pthread_mutex_lock(&rt_lock);
    if (!atomic_load(&rt_ready)) {
        s = check_pocl_env();
        if (s == FM_OK)
            s = settle_cache();
        if (s == FM_OK)
            atomic_store(&rt_ready, 1); /* from here on a fork child is marked */
    }
    pthread_mutex_unlock(&rt_lock);
    return s;
}


typedef struct {
    cl_platform_id platform;
    cl_device_id device;
    cl_device_type type;
    char platform_name[256];
    char device_name[256];
} fm_device_entry;

static const char *no_platform_msg =
    "no OpenCL platform found: install an OpenCL driver, on Debian or Ubuntu "
    "`apt-get install pocl-opencl-icd` (OpenCL on the CPU) and the loader "
    "ocl-icd-libopencl1";

/* Collect every device of every platform, in platform order. */
static fm_status enumerate(fm_device_entry *out, int *count, const char *fn)
{
    fm_status s = runtime_init(fn);
    if (s != FM_OK)
        return s;
    cl_platform_id plats[16];
    cl_uint np = 0;
    cl_int err = clGetPlatformIDs(16, plats, &np);
    if (err == -1001 /* CL_PLATFORM_NOT_FOUND_KHR */ || (err == CL_SUCCESS && np == 0))
        return fm__fail(FM_ERR_NO_PLATFORM, "%s", no_platform_msg);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "clGetPlatformIDs");
    int n = 0;
    for (cl_uint p = 0; p < np && p < 16; ++p) {
        cl_device_id devs[FM_MAX_DEVICES];
        cl_uint nd = 0;
        if (clGetDeviceIDs(plats[p], CL_DEVICE_TYPE_ALL, FM_MAX_DEVICES, devs, &nd) !=
            CL_SUCCESS)
            continue;
        char pname[256] = "";
        clGetPlatformInfo(plats[p], CL_PLATFORM_NAME, sizeof pname, pname, NULL);
        for (cl_uint d = 0; d < nd && n < FM_MAX_DEVICES; ++d, ++n) {
            out[n].platform = plats[p];
            out[n].device = devs[d];
            out[n].type = 0;
            clGetDeviceInfo(devs[d], CL_DEVICE_TYPE, sizeof out[n].type, &out[n].type, NULL);
            snprintf(out[n].platform_name, sizeof out[n].platform_name, "%s", pname);
            out[n].device_name[0] = '\0';
            clGetDeviceInfo(devs[d], CL_DEVICE_NAME, sizeof out[n].device_name,
                            out[n].device_name, NULL);
        }
    }
    if (n == 0) {
        /* PoCL lists no device when POCL_DEVICES names none it has, or when
         * it could not set up its kernel cache */
        const char *pd = getenv("POCL_DEVICES");
        char sel[256] = "";
        if (pd)
            snprintf(sel, sizeof sel, "; POCL_DEVICES=\"%.80s\" chooses PoCL's drivers (its CPU "
                     "driver is \"pthread\"; unset it for all)", pd);
        return fm__fail(FM_ERR_NO_DEVICE,
                        "OpenCL platforms exist but report no device%s; PoCL kernel cache %s; "
                        "for the CPU install pocl-opencl-icd", sel, fm__cache_dir());
    }
    *count = n;
    return FM_OK;
}

static const char *type_name(cl_device_type t)
{
    if (t & CL_DEVICE_TYPE_CPU) return "CPU";
    if (t & CL_DEVICE_TYPE_GPU) return "GPU";
    if (t & CL_DEVICE_TYPE_ACCELERATOR) return "accelerator";
    return "other";
}

static int contains_nocase(const char *hay, const char *needle)
{
    size_t n = strlen(needle);
    for (; *hay; ++hay) {
        size_t i = 0;
        while (i < n && hay[i] &&
               tolower((unsigned char)hay[i]) == tolower((unsigned char)needle[i]))
            ++i;
        if (i == n)
            return 1;
    }
    return n == 0;
}

fm_status fm_list_devices(char *buf, size_t size)
{
    if (!buf)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_list_devices: buf is NULL");
    if (size > 0)
        buf[0] = '\0';
    fm_device_entry devs[FM_MAX_DEVICES];
    int n = 0;
    fm_status s = enumerate(devs, &n, "fm_list_devices");
    if (s != FM_OK)
        return s;
    size_t used = 0;
    for (int i = 0; i < n && used < size; ++i) {
        int w = snprintf(buf + used, size - used, "%d: %s / %s [%s]\n", i,
                         devs[i].platform_name, devs[i].device_name, type_name(devs[i].type));
        if (w < 0)
            break;
        used += (size_t)w;
    }
    return FM_OK;
}

/* Pick a device: by index, by name substring, or the first CPU device. */
static fm_status select_device(const char *spec, fm_device_entry *devs, int n, int *chosen)
{
    if (spec && *spec) {
        char *end = NULL;
        long idx = strtol(spec, &end, 10);
        if (end && *end == '\0') {
            if (idx < 0 || idx >= n)
                return fm__fail(FM_ERR_NO_DEVICE,
                                "device index %ld out of range: %d device(s) found", idx, n);
            *chosen = (int)idx;
            return FM_OK;
        }
        for (int i = 0; i < n; ++i)
            if (contains_nocase(devs[i].device_name, spec) ||
                contains_nocase(devs[i].platform_name, spec)) {
                *chosen = i;
                return FM_OK;
            }
        return fm__fail(FM_ERR_NO_DEVICE, "no OpenCL device matches \"%s\" (%d device(s) found; "
                        "see fm_list_devices or `flowmotion devices`)", spec, n);
    }
    for (int i = 0; i < n; ++i)
        if (devs[i].type & CL_DEVICE_TYPE_CPU) {
            *chosen = i;
            return FM_OK;
        }
    *chosen = 0; /* no CPU device: take the first one there is */
    return FM_OK;
}

static fm_status build_program(fm_context *ctx)
{
    const char *src = fm_kernel_source;
    cl_int err;
    ctx->program = clCreateProgramWithSource(ctx->cl, 1, &src, NULL, &err);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "clCreateProgramWithSource");
    /* FLOWMOTION_CL_OPTIONS appends build options for tuning experiments. */
    char opts[1024] = "-cl-std=CL1.2";
    const char *extra = getenv("FLOWMOTION_CL_OPTIONS");
    if (extra && *extra) {
        strncat(opts, " ", sizeof opts - strlen(opts) - 1);
        strncat(opts, extra, sizeof opts - strlen(opts) - 1);
    }
    err = clBuildProgram(ctx->program, 1, &ctx->device, opts, NULL, NULL);
    if (err == CL_SUCCESS)
        return FM_OK;
    size_t len = 0;
    clGetProgramBuildInfo(ctx->program, ctx->device, CL_PROGRAM_BUILD_LOG, 0, NULL, &len);
    char *log = malloc(len + 1);
    if (log) {
        log[0] = '\0';
        clGetProgramBuildInfo(ctx->program, ctx->device, CL_PROGRAM_BUILD_LOG, len, log, NULL);
        log[len] = '\0';
    }
    /* a full or vanished cache directory fails builds with an empty log */
    char space[96] = "";
    struct statvfs fs;
    if (statvfs(fm__cache_dir(), &fs) == 0)
        snprintf(space, sizeof space, ", %.1f MiB free",
                 (double)fs.f_bavail * fs.f_frsize / 1048576.0);
    else
        snprintf(space, sizeof space, ", not accessible: %s", strerror(errno));
    fm_status s = fm__fail(FM_ERR_BUILD_FAILED,
                           "OpenCL kernel build failed on %s (%s, options \"%s\"; PoCL kernel "
                           "cache %s%s); build log:\n%s",
                           ctx->device_name, fm__cl_error_name(err), opts, fm__cache_dir(),
                           space, log ? log : "(out of memory reading the log)");
    fm__set_cl_code(err);
    free(log);
    return s;
}

fm_status fm_context_create(const char *device, fm_context **out)
{
    if (!out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_context_create: out is NULL");
    *out = NULL;
    fm_device_entry devs[FM_MAX_DEVICES];
    int n = 0, idx = 0;
    fm_status s = enumerate(devs, &n, "fm_context_create");
    if (s != FM_OK)
        return s;
    const char *spec = device ? device : getenv("FLOWMOTION_DEVICE");
    if ((s = select_device(spec, devs, n, &idx)) != FM_OK)
        return s;

    cl_device_fp_config fp64 = 0;
    clGetDeviceInfo(devs[idx].device, CL_DEVICE_DOUBLE_FP_CONFIG, sizeof fp64, &fp64, NULL);
    if (fp64 == 0)
        return fm__fail(FM_ERR_DEVICE_UNSUPPORTED,
                        "device \"%s\" has no double precision (cl_khr_fp64), which the "
                        "reductions need to stay accurate on large images",
                        devs[idx].device_name);

    fm_context *ctx = calloc(1, sizeof *ctx);
    if (!ctx)
        return fm__fail(FM_ERR_OUT_OF_MEMORY, "fm_context_create: out of host memory");
    atomic_init(&ctx->refs, 1); /* the caller's */
    ctx->platform = devs[idx].platform;
    ctx->device = devs[idx].device;
    memcpy(ctx->device_name, devs[idx].device_name, sizeof ctx->device_name);
    memcpy(ctx->platform_name, devs[idx].platform_name, sizeof ctx->platform_name);
    clGetDeviceInfo(ctx->device, CL_DEVICE_MAX_MEM_ALLOC_SIZE, sizeof ctx->max_alloc,
                    &ctx->max_alloc, NULL);
    clGetDeviceInfo(ctx->device, CL_DEVICE_GLOBAL_MEM_SIZE, sizeof ctx->global_mem,
                    &ctx->global_mem, NULL);

    cl_context_properties props[] = {CL_CONTEXT_PLATFORM, (cl_context_properties)ctx->platform,
                                     0};
    cl_int err;
    ctx->cl = clCreateContext(props, 1, &ctx->device, NULL, NULL, &err);
    if (err != CL_SUCCESS) {
        s = fm__fail_cl(err, "clCreateContext");
        fm_context_destroy(ctx);
        return s;
    }
    if ((s = build_program(ctx)) != FM_OK) {
        fm_context_destroy(ctx);
        return s;
    }
    *out = ctx;
    return FM_OK;
}

/* Reference counting: the caller's reference (fm_context_create /
 * fm_context_destroy) and one per plan and flow plan. The OpenCL program and
 * context go with the last reference; the release that drops the count to
 * zero is ordered after every other holder's last use (acq_rel). */
void fm__context_retain(fm_context *ctx)
{
    atomic_fetch_add_explicit(&ctx->refs, 1, memory_order_relaxed);
}

void fm__context_release(fm_context *ctx)
{
    if (!ctx || atomic_fetch_sub_explicit(&ctx->refs, 1, memory_order_acq_rel) != 1)
        return;
    /* in a forked child the OpenCL objects belong to the parent's runtime,
     * which does not run here: free the host memory only */
    if (!fm__forked()) {
        if (ctx->program)
            clReleaseProgram(ctx->program);
        if (ctx->cl)
            clReleaseContext(ctx->cl);
    }
    free(ctx);
}

void fm_context_destroy(fm_context *ctx) { fm__context_release(ctx); }

const char *fm_context_device_name(const fm_context *ctx)
{
    return ctx ? ctx->device_name : "";
}
