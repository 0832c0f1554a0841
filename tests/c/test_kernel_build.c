/* test_kernel_build.c - the library's OpenCL program builds without a single
 * warning (issue 10, section 1): a cold build, in a fresh PoCL cache, of the
 * embedded kernel source with the library's options; both the program's
 * build log (clGetProgramBuildInfo CL_PROGRAM_BUILD_LOG) and what the
 * compiler wrote to stderr meanwhile (PoCL prints "N warnings generated."
 * there) must be free of "warning".
 *
 * ctest runs it twice: on the machine's own CPU, and with PoCL targeting
 * haswell (AVX2, no AVX-512: POCL_LLVM_CPU_NAME=haswell
 * POCL_KERNELLIB_NAME=avx2), where float16 / double8 values passed to a
 * function made clang warn 58 times that the ABI changes. Exit 77 (skipped)
 * when the target cannot be set up (no OpenCL device). */
#define _GNU_SOURCE
#define CL_TARGET_OPENCL_VERSION 120
#include <CL/cl.h>
#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

extern const char fm_kernel_source[];

static int contains_nocase(const char *hay, const char *needle)
{
    const size_t n = strlen(needle);
    for (; *hay; ++hay) {
        size_t i = 0;
        while (i < n && hay[i] && tolower((unsigned char)hay[i]) == needle[i])
            ++i;
        if (i == n)
            return 1;
    }
    return 0;
}

static void remove_tree(const char *dir)
{
    char cmd[4200];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    if (system(cmd) != 0)
        fprintf(stderr, "note: could not remove %s\n", dir);
}

int main(void)
{
    /* a fresh kernel cache, so that the build is cold (set before PoCL
     * reads its environment at the first OpenCL call) */
    char cache[] = "/tmp/fm-kernel-build-XXXXXX";
    if (!mkdtemp(cache)) {
        perror("mkdtemp");
        return 1;
    }
    setenv("POCL_CACHE_DIR", cache, 1);
    const char *cpu = getenv("POCL_LLVM_CPU_NAME");
    printf("target: %s\n", cpu ? cpu : "(this machine's CPU)");

    cl_platform_id platform;
    cl_device_id device;
    cl_uint n = 0;
    if (clGetPlatformIDs(1, &platform, &n) != CL_SUCCESS || n == 0 ||
        clGetDeviceIDs(platform, CL_DEVICE_TYPE_CPU, 1, &device, NULL) != CL_SUCCESS) {
        printf("SKIP: no OpenCL CPU device\n");
        remove_tree(cache);
        return 77;
    }
    char name[256] = "";
    clGetDeviceInfo(device, CL_DEVICE_NAME, sizeof name, name, NULL);
    printf("device: %s\n", name);
    cl_int err;
    cl_context ctx = clCreateContext(NULL, 1, &device, NULL, NULL, &err);
    if (err != CL_SUCCESS) {
        printf("SKIP: clCreateContext failed (%d)\n", err);
        remove_tree(cache);
        return 77;
    }
    const char *src = fm_kernel_source;
    cl_program prog = clCreateProgramWithSource(ctx, 1, &src, NULL, &err);
    if (err != CL_SUCCESS) {
        printf("FAIL: clCreateProgramWithSource (%d)\n", err);
        return 1;
    }

    /* stderr to a file while the compiler runs */
    fflush(stderr);
    FILE *cap = tmpfile();
    const int saved = dup(2);
    if (!cap || saved < 0 || dup2(fileno(cap), 2) < 0) {
        perror("capturing stderr");
        return 1;
    }
    err = clBuildProgram(prog, 1, &device, "-cl-std=CL1.2", NULL, NULL);
    fflush(stderr);
    dup2(saved, 2);
    close(saved);
    static char errtext[1 << 16];
    rewind(cap);
    const size_t ne = fread(errtext, 1, sizeof errtext - 1, cap);
    errtext[ne] = '\0';
    fclose(cap);

    size_t len = 0;
    clGetProgramBuildInfo(prog, device, CL_PROGRAM_BUILD_LOG, 0, NULL, &len);
    char *log = calloc(len + 1, 1);
    if (!log)
        return 1;
    clGetProgramBuildInfo(prog, device, CL_PROGRAM_BUILD_LOG, len, log, NULL);

    int fails = 0;
    if (err != CL_SUCCESS) {
        printf("FAIL: clBuildProgram returned %d\n", err);
        ++fails;
    }
    if (contains_nocase(log, "warning")) {
        printf("FAIL: the build log holds warnings:\n%.4000s\n", log);
        ++fails;
    }
    if (contains_nocase(errtext, "warning")) {
        printf("FAIL: the build wrote warnings to stderr:\n%.4000s\n", errtext);
        ++fails;
    }
    printf("build log: %zu bytes, stderr during the build: %zu bytes\n", strlen(log), ne);
    free(log);
    clReleaseProgram(prog);
    clReleaseContext(ctx);
    remove_tree(cache);
    if (fails == 0)
        printf("OK: no warning\n");
    return fails ? 1 : 0;
}
