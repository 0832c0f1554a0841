/* common.cl - definitions shared by every libflowmotion kernel.
 *
 * Kernels are compiled once per context; camera-dependent values that differ
 * between plans are passed as arguments (struct fm_cam, fm_cam_args on the
 * host).
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

/* Camera of a plan, passed by value to every kernel. */
typedef struct {
    double inv_fx, inv_fy; /* 1/fx, 1/fy */
    double cx, cy;         /* principal point, pixels */
} fm_cam;

/* Normalised coordinate and flow of one pixel, rounded once to float32 from
 * a double product: the rounding is then random from pixel to pixel instead
 * of a systematic scale error of 1/f rounded to float (which would bias
 * every sum the same way). */
inline float fm_norm_x(int col, fm_cam cam) { return (float)(((double)col - cam.cx) * cam.inv_fx); }
inline float fm_norm_y(int row, fm_cam cam) { return (float)(((double)row - cam.cy) * cam.inv_fy); }
inline float fm_norm_u(float u, fm_cam cam) { return (float)((double)u * cam.inv_fx); }
inline float fm_norm_v(float v, fm_cam cam) { return (float)((double)v * cam.inv_fy); }

/* A pixel is valid when both components are finite and |c| <= 1e9 (the .flo
 * "unknown" marker is 1e10). Tested on the bit pattern: NaN and Inf have the
 * largest magnitudes as unsigned integers, so one comparison excludes them,
 * and the test survives -cl-fast-relaxed-math (which may fold isnan away). */
#define FM_LIMIT_BITS 0x4e6e6b28u /* as_uint(1.0e9f) */
inline int fm_flow_valid(float u, float v)
{
    return ((as_uint(u) & 0x7fffffffu) <= FM_LIMIT_BITS) &
           ((as_uint(v) & 0x7fffffffu) <= FM_LIMIT_BITS);
}

/* Horizontal sum of a float8 in pairs, the two halves added in double. */
#define FM_HSUM8(a) ((double)(((a).s0 + (a).s1) + ((a).s2 + (a).s3)) + \
                     (double)(((a).s4 + (a).s5) + ((a).s6 + (a).s7)))

/* Without AVX-512, 512-bit vectors (float16, double8, long8) must not
 * cross a function call, builtins included: clang passes them differently
 * from the AVX-512 ABI and warns at every call ("... without 'avx512f'
 * enabled changes the ABI"; 58 warnings on stderr at each cold build on an
 * AVX2 CPU). There the macros below build them from and take them apart
 * into 256-bit halves (float8, double4), which AVX2 passes in one register;
 * the arithmetic on the whole vector stays an operator, so PoCL still emits
 * SIMD code for it; selects on them are written as the ternary operator.
 * With AVX-512 the 512-bit builtins are one instruction each and are kept
 * (the halves cost the given-T pass ~15% there). Tested by
 * tests/python/test_kernel_build.py on both targets. */
#ifdef __AVX512F__
#define FM_VLOAD16(p) vload16(0, (p))
#define FM_VSTORE16(a, p) vstore16((a), 0, (p))
#define FM_CVT_D8(f8) convert_double8(f8)
#define FM_CVT_L8(i8) convert_long8(i8)
#else
#define FM_VLOAD16(p) ((float16)(vload8(0, (p)), vload8(0, (p) + 8)))
#define FM_VSTORE16(a, p) do { vstore8((a).lo, 0, (p)); vstore8((a).hi, 0, (p) + 8); } while (0)
#define FM_CVT_D8(f8) ((double8)(convert_double4((f8).lo), convert_double4((f8).hi)))
#define FM_CVT_L8(i8) ((long8)(convert_long4((i8).lo), convert_long4((i8).hi)))
#endif

/* Validity of 8 interleaved pixels: u = f.even, v = f.odd of a float16. */
inline int8 fm_valid8(float8 u, float8 v)
{
    return (as_int8(as_uint8(u) & 0x7fffffffu) <= (int)FM_LIMIT_BITS) &
           (as_int8(as_uint8(v) & 0x7fffffffu) <= (int)FM_LIMIT_BITS);
}

/* Eight pixels of one row from `col` on into the float16 f (interleaved
 * u, v), the float8 xv (table xs) and the int8 ok (validity). Lanes from
 * `limit` on, and lanes past the end of the row, come back invalid and zero,
 * so that no load goes past the row (or the caller's array). A macro, not a
 * function: results through pointers kept PoCL from vectorising the loops
 * that use it (4x slower). */
#define FM_LOAD8(frow, mrow, has_mask, xs, col, width, limit, f, xv, ok)                    \
    do {                                                                                    \
        if ((col) + 8 <= (width)) {                                                         \
            f = FM_VLOAD16((frow) + 2 * (col));                                             \
            xv = vload8(0, (xs) + (col));                                                   \
            ok = fm_valid8(f.even, f.odd);                                                  \
            if (has_mask)                                                                   \
                ok &= convert_int8(vload8(0, (mrow) + (col))) != 0;                         \
            if ((limit) < 8)                                                                \
                ok &= (int8)(0, 1, 2, 3, 4, 5, 6, 7) < (limit);                             \
        } else {                                                                            \
            float fa_[16], xa_[8];                                                          \
            int oa_[8];                                                                     \
            for (int l_ = 0; l_ < 8; ++l_) {                                                \
                const int cc_ = (col) + l_, in_ = cc_ < (width) && l_ < (limit);            \
                fa_[2 * l_] = in_ ? (frow)[2 * cc_] : 0.f;                                  \
                fa_[2 * l_ + 1] = in_ ? (frow)[2 * cc_ + 1] : 0.f;                          \
                xa_[l_] = in_ ? (xs)[cc_] : 0.f;                                            \
                oa_[l_] = (in_ && fm_flow_valid(fa_[2 * l_], fa_[2 * l_ + 1]) &&            \
                           (!(has_mask) || (mrow)[cc_])) ? -1 : 0;                          \
            }                                                                               \
            f = FM_VLOAD16(fa_);                                                            \
            xv = vload8(0, xa_);                                                            \
            ok = vload8(0, oa_);                                                            \
        }                                                                                   \
    } while (0)

