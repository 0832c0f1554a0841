/* fault_inject.h - OpenCL fault injection for the C tests (issue 7).
 *
 * A test that includes this header defines the OpenCL entry points the
 * library calls; linked with ENABLE_EXPORTS (-rdynamic), its definitions
 * take precedence over libOpenCL's for libflowmotion.so (ELF symbol
 * interposition) and forward to the real ones (dlsym RTLD_NEXT) unless a
 * fault is armed: fi_arm(F, n, code) makes the n-th call of F from now fail
 * with `code`, as a driver that ran out of memory, lost its device or
 * failed to compile would. The wrappers also count the OpenCL objects the
 * library holds (buffers, kernels, queues, programs, contexts), so a test
 * can check that a failing call released everything it had created.
 * Include in one translation unit only. */
#ifndef FM_FAULT_INJECT_H
#define FM_FAULT_INJECT_H
#ifndef _GNU_SOURCE
#define _GNU_SOURCE
#endif
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

#define CL_TARGET_OPENCL_VERSION 120
#include <CL/cl.h>

enum {
    FI_PLATFORM_IDS, FI_CREATE_CONTEXT, FI_CREATE_PROGRAM, FI_BUILD_PROGRAM, FI_CREATE_QUEUE,
    FI_CREATE_KERNEL, FI_CREATE_BUFFER, FI_ENQUEUE_KERNEL, FI_READ_BUFFER, FI_WRITE_BUFFER,
    FI_MAP_BUFFER, FI_FILL_BUFFER, FI_COUNT
};
static const char *const fi_names[FI_COUNT] = {
    "clGetPlatformIDs", "clCreateContext", "clCreateProgramWithSource", "clBuildProgram",
    "clCreateCommandQueue", "clCreateKernel", "clCreateBuffer", "clEnqueueNDRangeKernel",
    "clEnqueueReadBuffer", "clEnqueueWriteBuffer", "clEnqueueMapBuffer", "clEnqueueFillBuffer"};

static struct {
    long countdown; /* > 0: calls until the failing one */
    cl_int code;
    long calls, injected;
} fi_state[FI_COUNT];

/* live objects created through the library: index by kind */
enum { FI_MEM, FI_KERNEL, FI_QUEUE, FI_PROGRAM, FI_CONTEXT, FI_KINDS };
static long fi_live[FI_KINDS];
/* buffers created (successfully), and of them the read-only wraps of a
 * caller's array (CL_MEM_USE_HOST_PTR | CL_MEM_READ_ONLY: the binding of
 * the flow and mask, plan.c) (test_alloc.c) */
static long fi_buffers_made, fi_buffers_wrapped;

static void fi_arm(int f, long n, cl_int code)
{
    fi_state[f].countdown = n;
    fi_state[f].code = code;
}
static void fi_disarm_all(void)
{
    for (int f = 0; f < FI_COUNT; ++f)
        fi_state[f].countdown = 0;
}
/* 1 if the armed fault has not fired yet (the call made fewer calls than n) */
static int fi_pending(int f) { return fi_state[f].countdown > 0; }
static long fi_live_total(void)
{
    long n = 0;
    for (int k = 0; k < FI_KINDS; ++k)
        n += fi_live[k];
    return n;
}

static int fi_hit(int f)
{
    ++fi_state[f].calls;
    if (fi_state[f].countdown > 0 && --fi_state[f].countdown == 0) {
        ++fi_state[f].injected;
        return 1;
    }
    return 0;
}

static void *fi_real(const char *name)
{
    void *p = dlsym(RTLD_NEXT, name);
    if (!p) {
        fprintf(stderr, "fault_inject: no real %s: %s\n", name, dlerror());
        abort();
    }
    return p;
}
#define FI_REAL(type, name) static type real_; if (!real_) real_ = (type)fi_real(name)

CL_API_ENTRY cl_int CL_API_CALL clGetPlatformIDs(cl_uint n, cl_platform_id *p, cl_uint *np)
{
    typedef cl_int (*fn)(cl_uint, cl_platform_id *, cl_uint *);
    FI_REAL(fn, "clGetPlatformIDs");
    if (fi_hit(FI_PLATFORM_IDS))
        return fi_state[FI_PLATFORM_IDS].code;
    return real_(n, p, np);
}

CL_API_ENTRY cl_context CL_API_CALL
clCreateContext(const cl_context_properties *props, cl_uint nd, const cl_device_id *devs,
                void(CL_CALLBACK *notify)(const char *, const void *, size_t, void *),
                void *user, cl_int *err)
{
    typedef cl_context (*fn)(const cl_context_properties *, cl_uint, const cl_device_id *,
                             void(CL_CALLBACK *)(const char *, const void *, size_t, void *),
                             void *, cl_int *);
    FI_REAL(fn, "clCreateContext");
    if (fi_hit(FI_CREATE_CONTEXT)) {
        if (err)
            *err = fi_state[FI_CREATE_CONTEXT].code;
        return NULL;
    }
    cl_context c = real_(props, nd, devs, notify, user, err);
    fi_live[FI_CONTEXT] += c != NULL;
    return c;
}

CL_API_ENTRY cl_int CL_API_CALL clReleaseContext(cl_context c)
{
    typedef cl_int (*fn)(cl_context);
    FI_REAL(fn, "clReleaseContext");
    --fi_live[FI_CONTEXT];
    return real_(c);
}

CL_API_ENTRY cl_program CL_API_CALL clCreateProgramWithSource(cl_context c, cl_uint n,
                                                              const char **src,
                                                              const size_t *len, cl_int *err)
{
    typedef cl_program (*fn)(cl_context, cl_uint, const char **, const size_t *, cl_int *);
    FI_REAL(fn, "clCreateProgramWithSource");
    if (fi_hit(FI_CREATE_PROGRAM)) {
        if (err)
            *err = fi_state[FI_CREATE_PROGRAM].code;
        return NULL;
    }
    cl_program p = real_(c, n, src, len, err);
    fi_live[FI_PROGRAM] += p != NULL;
    return p;
}

CL_API_ENTRY cl_int CL_API_CALL clReleaseProgram(cl_program p)
{
    typedef cl_int (*fn)(cl_program);
    FI_REAL(fn, "clReleaseProgram");
    --fi_live[FI_PROGRAM];
    return real_(p);
}

CL_API_ENTRY cl_int CL_API_CALL clBuildProgram(cl_program p, cl_uint nd, const cl_device_id *d,
                                               const char *opts,
                                               void(CL_CALLBACK *notify)(cl_program, void *),
                                               void *user)
{
    typedef cl_int (*fn)(cl_program, cl_uint, const cl_device_id *, const char *,
                         void(CL_CALLBACK *)(cl_program, void *), void *);
    FI_REAL(fn, "clBuildProgram");
    if (fi_hit(FI_BUILD_PROGRAM))
        return fi_state[FI_BUILD_PROGRAM].code;
    return real_(p, nd, d, opts, notify, user);
}

CL_API_ENTRY cl_command_queue CL_API_CALL clCreateCommandQueue(cl_context c, cl_device_id d,
                                                               cl_command_queue_properties pr,
                                                               cl_int *err)
{
    typedef cl_command_queue (*fn)(cl_context, cl_device_id, cl_command_queue_properties,
                                   cl_int *);
    FI_REAL(fn, "clCreateCommandQueue");
    if (fi_hit(FI_CREATE_QUEUE)) {
        if (err)
            *err = fi_state[FI_CREATE_QUEUE].code;
        return NULL;
    }
    cl_command_queue q = real_(c, d, pr, err);
    fi_live[FI_QUEUE] += q != NULL;
    return q;
}

CL_API_ENTRY cl_int CL_API_CALL clReleaseCommandQueue(cl_command_queue q)
{
    typedef cl_int (*fn)(cl_command_queue);
    FI_REAL(fn, "clReleaseCommandQueue");
    --fi_live[FI_QUEUE];
    return real_(q);
}

CL_API_ENTRY cl_kernel CL_API_CALL clCreateKernel(cl_program p, const char *name, cl_int *err)
{
    typedef cl_kernel (*fn)(cl_program, const char *, cl_int *);
    FI_REAL(fn, "clCreateKernel");
    if (fi_hit(FI_CREATE_KERNEL)) {
        if (err)
            *err = fi_state[FI_CREATE_KERNEL].code;
        return NULL;
    }
    cl_kernel k = real_(p, name, err);
    fi_live[FI_KERNEL] += k != NULL;
    return k;
}

CL_API_ENTRY cl_int CL_API_CALL clReleaseKernel(cl_kernel k)
{
    typedef cl_int (*fn)(cl_kernel);
    FI_REAL(fn, "clReleaseKernel");
    --fi_live[FI_KERNEL];
    return real_(k);
}

CL_API_ENTRY cl_mem CL_API_CALL clCreateBuffer(cl_context c, cl_mem_flags flags, size_t size,
                                               void *host, cl_int *err)
{
    typedef cl_mem (*fn)(cl_context, cl_mem_flags, size_t, void *, cl_int *);
    FI_REAL(fn, "clCreateBuffer");
    if (fi_hit(FI_CREATE_BUFFER)) {
        if (err)
            *err = fi_state[FI_CREATE_BUFFER].code;
        return NULL;
    }
    cl_mem m = real_(c, flags, size, host, err);
    fi_live[FI_MEM] += m != NULL;
    if (m) {
        ++fi_buffers_made;
        if ((flags & CL_MEM_USE_HOST_PTR) && (flags & CL_MEM_READ_ONLY))
            ++fi_buffers_wrapped;
    }
    return m;
}

CL_API_ENTRY cl_int CL_API_CALL clReleaseMemObject(cl_mem m)
{
    typedef cl_int (*fn)(cl_mem);
    FI_REAL(fn, "clReleaseMemObject");
    --fi_live[FI_MEM];
    return real_(m);
}

CL_API_ENTRY cl_int CL_API_CALL clEnqueueNDRangeKernel(cl_command_queue q, cl_kernel k,
                                                       cl_uint dim, const size_t *off,
                                                       const size_t *global, const size_t *local,
                                                       cl_uint nw, const cl_event *wl,
                                                       cl_event *ev)
{
    typedef cl_int (*fn)(cl_command_queue, cl_kernel, cl_uint, const size_t *, const size_t *,
                         const size_t *, cl_uint, const cl_event *, cl_event *);
    FI_REAL(fn, "clEnqueueNDRangeKernel");
    if (fi_hit(FI_ENQUEUE_KERNEL))
        return fi_state[FI_ENQUEUE_KERNEL].code;
    return real_(q, k, dim, off, global, local, nw, wl, ev);
}

CL_API_ENTRY cl_int CL_API_CALL clEnqueueReadBuffer(cl_command_queue q, cl_mem m, cl_bool block,
                                                    size_t off, size_t size, void *ptr,
                                                    cl_uint nw, const cl_event *wl,
                                                    cl_event *ev)
{
    typedef cl_int (*fn)(cl_command_queue, cl_mem, cl_bool, size_t, size_t, void *, cl_uint,
                         const cl_event *, cl_event *);
    FI_REAL(fn, "clEnqueueReadBuffer");
    if (fi_hit(FI_READ_BUFFER))
        return fi_state[FI_READ_BUFFER].code;
    return real_(q, m, block, off, size, ptr, nw, wl, ev);
}

CL_API_ENTRY cl_int CL_API_CALL clEnqueueWriteBuffer(cl_command_queue q, cl_mem m,
                                                     cl_bool block, size_t off, size_t size,
                                                     const void *ptr, cl_uint nw,
                                                     const cl_event *wl, cl_event *ev)
{
    typedef cl_int (*fn)(cl_command_queue, cl_mem, cl_bool, size_t, size_t, const void *,
                         cl_uint, const cl_event *, cl_event *);
    FI_REAL(fn, "clEnqueueWriteBuffer");
    if (fi_hit(FI_WRITE_BUFFER))
        return fi_state[FI_WRITE_BUFFER].code;
    return real_(q, m, block, off, size, ptr, nw, wl, ev);
}

CL_API_ENTRY void *CL_API_CALL clEnqueueMapBuffer(cl_command_queue q, cl_mem m, cl_bool block,
                                                  cl_map_flags fl, size_t off, size_t size,
                                                  cl_uint nw, const cl_event *wl, cl_event *ev,
                                                  cl_int *err)
{
    typedef void *(*fn)(cl_command_queue, cl_mem, cl_bool, cl_map_flags, size_t, size_t,
                        cl_uint, const cl_event *, cl_event *, cl_int *);
    FI_REAL(fn, "clEnqueueMapBuffer");
    if (fi_hit(FI_MAP_BUFFER)) {
        if (err)
            *err = fi_state[FI_MAP_BUFFER].code;
        return NULL;
    }
    return real_(q, m, block, fl, off, size, nw, wl, ev, err);
}

CL_API_ENTRY cl_int CL_API_CALL clEnqueueFillBuffer(cl_command_queue q, cl_mem m,
                                                    const void *pat, size_t psize, size_t off,
                                                    size_t size, cl_uint nw, const cl_event *wl,
                                                    cl_event *ev)
{
    typedef cl_int (*fn)(cl_command_queue, cl_mem, const void *, size_t, size_t, size_t,
                         cl_uint, const cl_event *, cl_event *);
    FI_REAL(fn, "clEnqueueFillBuffer");
    if (fi_hit(FI_FILL_BUFFER))
        return fi_state[FI_FILL_BUFFER].code;
    return real_(q, m, pat, psize, off, size, nw, wl, ev);
}
#endif
