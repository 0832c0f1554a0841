/* status.c - status strings and the per-thread error message. */
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "internal.h"

#define FM_MSG_SIZE 16384
static _Thread_local char fm_msg[FM_MSG_SIZE];
static _Thread_local int32_t fm_cl_code;

const char *fm_status_string(fm_status status)
{
    switch (status) {
    case FM_OK: return "success";
    case FM_ERR_NULL_ARGUMENT: return "a required pointer argument was NULL";
    case FM_ERR_INVALID_ARGUMENT: return "an argument is out of range";
    case FM_ERR_SHAPE_MISMATCH: return "an array does not match the plan's shape";
    case FM_ERR_NO_VALID_PIXELS: return "no valid pixel in the flow field";
    case FM_ERR_DEGENERATE: return "the flow field does not determine the motion";
    case FM_ERR_NO_PLATFORM:
        return "no OpenCL platform found (install pocl-opencl-icd)";
    case FM_ERR_NO_DEVICE: return "no matching OpenCL device";
    case FM_ERR_BUILD_FAILED: return "OpenCL kernel compilation failed";
    case FM_ERR_OUT_OF_MEMORY: return "out of memory";
    case FM_ERR_OPENCL: return "OpenCL call failed";
    case FM_ERR_LAPACK: return "LAPACK routine failed";
    case FM_ERR_UNKNOWN_METHOD: return "unknown estimation method";
    case FM_ERR_DEVICE_UNSUPPORTED: return "the OpenCL device lacks a required feature";
    case FM_ERR_TOO_FEW_CONSTRAINTS: return "too few valid constraints for the method";
    case FM_ERR_FORKED:
        return "the library's OpenCL runtime was initialised before fork(); OpenCL cannot "
               "run in the child: use the spawn start method";
    }
    return "unknown status code";
}

const char *fm_last_error(void) { return fm_msg; }
int32_t fm_last_cl_error(void) { return fm_cl_code; }

fm_status fm__fail(fm_status status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(fm_msg, sizeof fm_msg, fmt, ap);
    va_end(ap);
    fm_cl_code = 0;
    return status;
}

const char *fm__cl_error_name(cl_int err)
{
    switch (err) {
#define C(x) case x: return #x;
    C(CL_SUCCESS) C(CL_DEVICE_NOT_FOUND) C(CL_DEVICE_NOT_AVAILABLE)
    C(CL_COMPILER_NOT_AVAILABLE) C(CL_MEM_OBJECT_ALLOCATION_FAILURE)
    C(CL_OUT_OF_RESOURCES) C(CL_OUT_OF_HOST_MEMORY) C(CL_BUILD_PROGRAM_FAILURE)
    C(CL_INVALID_VALUE) C(CL_INVALID_DEVICE) C(CL_INVALID_CONTEXT)
    C(CL_INVALID_COMMAND_QUEUE) C(CL_INVALID_MEM_OBJECT) C(CL_INVALID_PROGRAM)
    C(CL_INVALID_KERNEL_NAME) C(CL_INVALID_KERNEL) C(CL_INVALID_ARG_INDEX)
    C(CL_INVALID_ARG_VALUE) C(CL_INVALID_ARG_SIZE) C(CL_INVALID_KERNEL_ARGS)
    C(CL_INVALID_WORK_DIMENSION) C(CL_INVALID_WORK_GROUP_SIZE)
    C(CL_INVALID_WORK_ITEM_SIZE) C(CL_INVALID_GLOBAL_OFFSET)
    C(CL_INVALID_BUFFER_SIZE) C(CL_INVALID_GLOBAL_WORK_SIZE)
    C(CL_INVALID_BUILD_OPTIONS) C(CL_INVALID_PLATFORM)
#undef C
    case -1001: return "CL_PLATFORM_NOT_FOUND_KHR";
    }
    return "unknown OpenCL error";
}

fm_status fm__fail_cl(cl_int err, const char *what)
{
    fm_status s = FM_ERR_OPENCL;
    if (err == CL_OUT_OF_HOST_MEMORY || err == CL_MEM_OBJECT_ALLOCATION_FAILURE ||
        err == CL_OUT_OF_RESOURCES)
        s = FM_ERR_OUT_OF_MEMORY;
    else if (err == CL_BUILD_PROGRAM_FAILURE)
        s = FM_ERR_BUILD_FAILED;
    snprintf(fm_msg, sizeof fm_msg, "%s failed: %s (%d)", what, fm__cl_error_name(err),
             (int)err);
    fm_cl_code = err;
    return s;
}

void fm__set_cl_code(cl_int err) { fm_cl_code = err; }
