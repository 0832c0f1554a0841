/*
 * flowmotion.h - camera motion from a dense optical flow field.
 *
 * libflowmotion recovers the instantaneous motion of a camera relative to a
 * rigid scene from a dense optical flow field: the translation direction T
 * (a unit vector), the rotation rate Omega and a relative depth map. The
 * estimators are those of
 *   [BH]  A. R. Bruss and B. K. P. Horn, "Passive Navigation", CVGIP 21, 1983;
 *   [EB]  A. M. Earnshaw and S. D. Blostein, "The Performance of Camera
 *         Translation Direction Estimators From Optical Flow", PAMI 18, 1996.
 * The flow field is reduced to a fixed set of sums by OpenCL kernels (on the
 * CPU through PoCL by default); the host solves the resulting small problems
 * with LAPACKE.
 *
 * CONVENTIONS
 *   Flow      float32, row-major H x W x 2, interleaved (u, v) per pixel, as in
 *             Middlebury .flo files: u to the right, v downwards, in pixels per
 *             frame. The flow at pixel (row, col) is flow[2*(row*W + col) + 0/1].
 *   Camera    pinhole intrinsics fx, fy, cx, cy in pixels. Normalised image
 *             coordinates are x = (col - cx)/fx, y = (row - cy)/fy; the flow is
 *             normalised the same way (u/fx, v/fy).
 *   Motion    camera frame x right, y down, z forward (along the optical axis).
 *             Both papers' model: u = (1/Z) A T + B Omega with
 *               A = [[-1, 0, x], [0, -1, y]],
 *               B = [[x*y, -(1 + x^2), y], [1 + y^2, -x*y, -x]],
 *             T the camera's translational velocity, Omega its angular velocity
 *             in rad/frame, Z the depth of the scene point. T is returned with
 *             unit length, its sign chosen so that the depth is positive.
 *   Validity  a pixel is used when the optional mask is non-zero there and both
 *             u and v are finite with magnitude at most 1e9 (larger values are
 *             the .flo "unknown" marker). Results report how many were used.
 *
 * To turn a result into OpenCV's two-view convention (X2 = R X1 + t for a
 * point X1 in the first camera's frame), use R = Rodrigues(-Omega) and
 * t = -T (up to scale): the scene moves by -T - Omega x X relative to the
 * camera ([BH] eq. 1).
 *
 * OWNERSHIP AND THREADS
 *   Every object is created by fm_*_create and released by the matching
 *   fm_*_destroy, which accepts NULL. Input arrays are only read during the
 *   call that receives them; nothing is retained.
 *   Contexts are reference counted: fm_context_create returns the caller's
 *   reference, every plan and flow plan takes one of its own, and
 *   fm_context_destroy releases the caller's. The OpenCL context and program
 *   are freed when the last reference goes, so a context may be destroyed
 *   while its plans live: they keep working, and the last plan's destroy
 *   frees the context. After fm_context_destroy the caller must not pass that
 *   context to any function (its pointer is no longer the caller's). The
 *   counts are atomic (C11): plans of one context may be created and
 *   destroyed from any threads, concurrently with fm_context_destroy.
 *   A context may be shared by any number of plans, and plans of one context
 *   may be executed concurrently from different threads (each plan owns its
 *   command queue, kernels and buffers). A single plan must not be used by
 *   two threads at the same time, nor destroyed while a call on it runs.
 *   fm_last_error() is per thread.
 *
 * FORK
 *   PoCL's worker threads do not survive fork(): in a child of a process in
 *   which the library had already made an OpenCL call (any fm_context_create
 *   or fm_list_devices), OpenCL would wait for them forever. The library
 *   detects this (pthread_atfork): there fm_context_create, fm_list_devices,
 *   fm_plan_create, fm_flow_plan_create and every execute call return
 *   FM_ERR_FORKED at once, and the destroy functions free host memory only.
 *   A child forked before the library's first OpenCL call works normally.
 *   Start worker processes with a spawn (fork + exec) start method instead.
 *
 * ENVIRONMENT
 *   Before its first OpenCL call a process checks the PoCL variables that
 *   would crash or abort PoCL: POCL_MAX_PTHREAD_COUNT and
 *   POCL_PTHREAD_MIN_THREADS must be whole numbers from 1 to 4096 (and
 *   within RLIMIT_NPROC), POCL_MAX_WORK_GROUP_SIZE from 1 to 2^31 - 1,
 *   POCL_KERNEL_CACHE 0 or 1; otherwise FM_ERR_INVALID_ARGUMENT names the
 *   variable. It also checks the directory of PoCL's kernel cache
 *   (POCL_CACHE_DIR, else $XDG_CACHE_HOME/pocl/kcache, else
 *   $HOME/.cache/pocl/kcache, else /tmp/pocl/kcache): if it cannot be
 *   created or written, or has less than 32 MiB free, the library prints one
 *   warning line on stderr and sets POCL_CACHE_DIR (setenv, once, before any
 *   OpenCL call) to a private per-user directory flowmotion-pocl-cache-<uid>
 *   under $TMPDIR, /tmp or /var/tmp; if none is usable it fails with
 *   FM_ERR_INVALID_ARGUMENT naming each directory and why. Messages of
 *   failed kernel builds and of missing devices name the cache directory.
 */
#ifndef FLOWMOTION_H
#define FLOWMOTION_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#if defined(_WIN32) && defined(FLOWMOTION_SHARED_BUILD)
#define FM_API __declspec(dllexport)
#elif defined(__GNUC__)
#define FM_API __attribute__((visibility("default")))
#else
#define FM_API
#endif

/* The version of this header: the one place it is written (CMakeLists.txt and
 * pyproject.toml read these three lines). */
#define FM_VERSION_MAJOR 0
#define FM_VERSION_MINOR 2
#define FM_VERSION_PATCH 0

/* The version of the library that is linked, "MAJOR.MINOR.PATCH" (compare with
 * FM_VERSION_* of the header a program was compiled with). A static string,
 * never NULL; any thread, at any time (no OpenCL call). */
FM_API const char *fm_version(void);

/* Status codes. The values are part of the ABI and never change. */
typedef enum fm_status {
    FM_OK = 0,
    FM_ERR_NULL_ARGUMENT = 1,      /* a required pointer was NULL */
    FM_ERR_INVALID_ARGUMENT = 2,   /* a size, stride, camera or option out of range, or a
                                      PoCL environment variable (see ENVIRONMENT) */
    FM_ERR_SHAPE_MISMATCH = 3,     /* an array does not match the plan */
    FM_ERR_NO_VALID_PIXELS = 4,    /* every pixel was masked or invalid */
    FM_ERR_DEGENERATE = 5,         /* the data cannot determine the motion */
    FM_ERR_NO_PLATFORM = 6,        /* no OpenCL platform (install pocl-opencl-icd) */
    FM_ERR_NO_DEVICE = 7,          /* no (matching) OpenCL device */
    FM_ERR_BUILD_FAILED = 8,       /* kernel compilation failed; message has the log */
    FM_ERR_OUT_OF_MEMORY = 9,      /* host or device allocation failed */
    FM_ERR_OPENCL = 10,            /* another OpenCL failure; see fm_last_cl_error() */
    FM_ERR_LAPACK = 11,            /* a LAPACKE routine reported failure */
    FM_ERR_UNKNOWN_METHOD = 12,    /* method id or name not known */
    FM_ERR_DEVICE_UNSUPPORTED = 13,/* device lacks a required feature (cl_khr_fp64) */
    FM_ERR_TOO_FEW_CONSTRAINTS = 14,/* fewer valid constraints than the method needs */
    FM_ERR_FORKED = 15             /* the process was forked after the library had
                                      initialised OpenCL in the parent (see FORK) */
} fm_status;

/* A short constant English description of a status; never NULL. */
FM_API const char *fm_status_string(fm_status status);

/* The detailed message of the last failing call on this thread (what was
 * wrong, with values; OpenCL build logs for FM_ERR_BUILD_FAILED). Owned by
 * the library, valid until the next failing call on the same thread. Empty
 * string when nothing has failed. */
FM_API const char *fm_last_error(void);

/* The OpenCL error code (a negative CL_* value) behind the last
 * FM_ERR_OPENCL / FM_ERR_OUT_OF_MEMORY / FM_ERR_BUILD_FAILED on this thread,
 * 0 if the last failure did not come from OpenCL. */
FM_API int32_t fm_last_cl_error(void);

/* Estimation methods. The values are part of the ABI. */
typedef enum fm_method {
    /* [BH] section 3.3: pure translation, T = smallest eigenvector of the
     * 3x3 matrix G of the six flow moments a..f (eq. 38-42). */
    FM_METHOD_BH_TRANSLATION = 1,
    /* [BH] section 4: pure rotation, Omega = M^-1 n (eq. 66-70). */
    FM_METHOD_BH_ROTATION = 2,
    /* [BH] section 3.4: the Lagrange-constraint solution of eq. 55-60 at
     * every valid pixel, averaged (pure translation). */
    FM_METHOD_BH_LAGRANGE = 3,
    /* [BH] section 5: general motion, ML_ab norm (eq. 72-75). Omega solved
     * linearly for each T from the one-pass moments; T by a hemisphere
     * search and Newton refinement on the unit sphere. */
    FM_METHOD_BH_GENERAL = 4,
    /* [BH] section 3.2's ML_2 norm (eq. 17) for general motion: the squared
     * flow residual after the best depth and rotation, refined from the
     * bh-general solution by Gauss-Newton, without the pixels near the focus
     * of expansion whose translational flow is below 4 times the noise
     * (their direction A T is noise: they made the estimate noisier and its
     * first-order covariance too narrow). */
    FM_METHOD_BH_ML2 = 5,
    /* [BH] end of section 3.3: pure translation under W = 1 (a linear
     * equation) and under U^2 + V^2 = 1; both depend on the axes. */
    FM_METHOD_BH_TRANSLATION_WZ = 6,
    FM_METHOD_BH_TRANSLATION_UV = 7,
    /* [EB] section 2.2: smallest eigenvector of D = sum tau tau^T (eq. 5). */
    FM_METHOD_SUBSPACE_BIASED = 10,
    /* [EB] section 2.3: D of constraints dithered along s_i. */
    FM_METHOD_SUBSPACE_DITHERED = 11,
    /* [EB] section 2.4: Kanatani, D - sum Sigma_tau_i (eq. 7, 9, 10). */
    FM_METHOD_SUBSPACE_UNBIASED = 12,
    /* [EB] section 2.5: MacLean-Jepson whitening (eq. 11-13). */
    FM_METHOD_SUBSPACE_WHITENED = 13,
    /* [EB] section 2.7: T = cos(phi) v1 + sin(phi) v2 (eq. 16), phi by a
     * 1-D search of the flow residual, with eigenvector swapping (4.1). */
    FM_METHOD_SUBSPACE_OPTIMIZED = 14,
    /* The recommended default: least median of squares over tiles, Tukey
     * IRLS, then a choice among no motion / rotation / translation /
     * general motion by a penalised robust cost (GRIC-like), refinement of
     * the chosen model by [BH]'s ML_2 norm on the Tukey weights, and the
     * other solutions that fit about as well in `alternatives` (flagged
     * FM_FLAG_AMBIGUOUS when the data cannot tell them apart). The result's
     * `model` says which model was chosen; for "none" (including zero flow)
     * T and Omega are 0 and no flag is set. Robust by construction:
     * fm_plan_estimate_robust accepts it with FM_ROBUST_TUKEY or
     * FM_ROBUST_NONE (both the same) and returns its weights. See README,
     * "auto". */
    FM_METHOD_AUTO = 20
} fm_method;

/* Parse a method name ("bh-translation", ...). Returns FM_ERR_UNKNOWN_METHOD
 * (message lists the known names) for anything else. */
FM_API fm_status fm_method_from_name(const char *name, fm_method *out);
/* The name of a method, or NULL for an unknown value. */
FM_API const char *fm_method_name(fm_method method);

/* Pinhole intrinsics in pixels; fx and fy must be finite and positive,
 * cx and cy finite. fm_plan_create also refuses (FM_ERR_INVALID_ARGUMENT)
 * a camera whose image, of the plan's size, the float32 kernels cannot
 * represent: normalised coordinates |x| = |col - cx| / fx or |y| =
 * |row - cy| / fy above 1024 at a corner (a field of view past 179.9
 * degrees), or viewing directions spanning less than 2^-10 rad (0.056
 * degrees) from the image's central direction (a field of view below 0.11
 * degrees). See FM_CAMERA_* and README ("Valid cameras"). */
#define FM_CAMERA_MAX_NORMALISED 1024.0
#define FM_CAMERA_MIN_SPREAD_RAD 9.765625e-4 /* 2^-10 */
typedef struct fm_camera {
    double fx, fy, cx, cy;
} fm_camera;

/* Plan options. Always initialise with fm_options_init() before changing
 * fields, so that fields added later get their defaults. */
typedef struct fm_options {
    uint32_t struct_size;   /* set by fm_options_init; do not change */
    int32_t spacing;        /* subspace: grid spacing S of the constraint centres
                               (default 8; 1 = dense) */
    int32_t mask_size;      /* subspace: k of the k x k coefficient mask, odd,
                               3..31 (5..31 when separable); default 7 */
    int32_t separable;      /* subspace: 1 = c = c_x c_y^T with c_x orthogonal to
                               1, x, x^2; 0 (default) = full 2-D mask */
    double sigma_n;         /* flow noise standard deviation in pixels for
                               subspace-unbiased / -dithered; <= 0 (default):
                               estimated from the data */
    uint64_t seed;          /* subspace-dithered: seed of the dithering noise */
    int32_t max_iterations; /* iterative methods (default 100) */
    int32_t pixel_check;    /* subspace methods: 1 (default) = compare the estimate with
                               the pixel-level ML_2 fit refined from it (fm_motion's
                               pixel_check, FM_FLAG_INCONSISTENT); 0 = skip it (faster) */
    int32_t covariance;     /* 1 (default) = every estimate carries its covariance
                               (fm_motion's cov, T_sigma_deg, sigma_px, kappa); 0 = skip
                               it, for throughput: those fields are then NaN (its two
                               passes are most of a one-pass method's time on small
                               fields). Auto, and the subspace methods while pixel_check
                               is 1, need it and compute it anyway. */
} fm_options;

FM_API void fm_options_init(fm_options *options);

/* Result flags (bit mask). */
#define FM_FLAG_HAS_T          0x01u /* T was estimated */
#define FM_FLAG_HAS_OMEGA      0x02u /* Omega was estimated (else the model's 0) */
#define FM_FLAG_AMBIGUOUS      0x04u /* the two smallest eigenvalues are equal to
                                        working precision: T is not unique */
#define FM_FLAG_SIGN_UNCERTAIN 0x08u /* the depth-sign test was indifferent */
#define FM_FLAG_CONVERGED      0x10u /* iterative methods: the iteration converged */
#define FM_FLAG_SWAPPED        0x20u /* subspace-optimized started from v2, not v1 */
#define FM_FLAG_WEAK_TRANSLATION 0x40u /* general motion: after the rotation, the flow
                                        along A T is not clearly above the residual across
                                        it (see translation_evidence): the flow is (close
                                        to) a pure rotation and T is not determined */
#define FM_FLAG_INCONSISTENT   0x80u /* subspace methods: the pixel-level ML_2 fit near this
                                        T rejects it (pixel_check above 18.42, p < 1e-4): the
                                        constraint estimate is not what the pixels say (e.g.
                                        smooth, correlated flow errors); that fit is
                                        alternatives[0] */

/* Motion models: what a result assumes moves ([BH] sections 3-5). Every method
 * reports one: the pure-translation methods FM_MODEL_TRANSLATION, bh-rotation
 * FM_MODEL_ROTATION, the others FM_MODEL_GENERAL. */
typedef enum fm_model {
    FM_MODEL_NONE = 0,        /* no motion: the flow is zero within its noise */
    FM_MODEL_ROTATION = 1,    /* rotation only (T undetermined, reported as 0) */
    FM_MODEL_TRANSLATION = 2, /* translation only (Omega = 0) */
    FM_MODEL_GENERAL = 3      /* translation and rotation */
} fm_model;

/* "none", "rotation", "translation", "general"; NULL for other values. */
FM_API const char *fm_model_name(fm_model model);

/* Another solution that fits the flow about as well as the reported one
 * (a planar scene's twin, the other model of a lateral translation /
 * rotation confusion). Fields as in fm_motion. */
#define FM_MAX_ALTERNATIVES 4
typedef struct fm_alternative {
    fm_model model;
    int32_t reserved;
    double T[3], omega[3];
    double cov[25];
    double tangent[6];
    double residual;         /* mean squared ML_2 residual (normalised units) */
    double delta;            /* (E_alt - E_best) / (kappa sigma^2): how much worse it fits,
                                in units of the noise variance (0 = as well) */
} fm_alternative;

/* The result of one estimate. All quantities in normalised units. */
typedef struct fm_motion {
    fm_method method;
    uint32_t flags;          /* FM_FLAG_* */
    double T[3];             /* unit translation direction, or 0 if not estimated */
    double omega[3];         /* rad/frame; 0 when the method assumes no rotation */
    double eigenvalues[3];   /* of the method's 3x3 matrix, ascending */
    double eigenvectors[9];  /* row-major; column j belongs to eigenvalues[j] */
    double condition;        /* eigenvalues[2]/eigenvalues[0] ([BH] sec. 3.3), capped
                                at 1/DBL_EPSILON; for bh-rotation that of M */
    double residual;         /* the method's minimised objective / n_valid */
    int64_t n_valid;         /* pixels used */
    int64_t n_constraints;   /* subspace methods: constraint vectors tau used */
    double sigma_n;          /* subspace: flow noise (pixels) used or estimated */
    double translation_evidence; /* general motion: rms flow along A T after Omega over
                                    the rms residual across it; below 2 sets
                                    FM_FLAG_WEAK_TRANSLATION (0 if not computed) */
    int32_t iterations;      /* objective evaluations of an iterative method */
    fm_model model;          /* the motion model the result belongs to (fm_model_name) */
    /* ---- how far to trust it (first-order perturbation of the method's own
     * equations; see "Covariance" in the README) ---- */
    double cov[25];          /* 5 x 5 row-major covariance of (t1, t2, Omega_x, Omega_y,
                                Omega_z): t1, t2 are the tangent-plane coordinates of T in
                                radians along tangent[0..2] and tangent[3..5]; Omega in
                                rad/frame. Rows and columns of what the model does not
                                estimate are 0 (rotation: t1, t2; translation: Omega). */
    double tangent[6];       /* e1, e2 of the tangent plane of T: a = the coordinate axis of
                                T's smallest |component|, e1 = unit(T x a), e2 = T x e1 */
    double T_sigma_deg;      /* sqrt(cov[0] + cov[6]) in degrees: the rms angular error of T
                                (0 when T is not estimated; NaN, as cov, sigma_px and kappa,
                                when fm_options.covariance is 0) */
    double sigma_px;         /* flow noise (pixels, per component) from the residuals */
    double kappa;            /* variance inflation for correlated residuals (1 = independent
                                pixels), already included in cov */
    double pixel_check;      /* subspace methods: d^T (C + C_px)^-1 d, d the tangent-plane
                                difference between T and the ML_2 fit refined from it on the
                                same pixels, C and C_px their T covariances: chi-square with
                                2 degrees of freedom if both estimate the same T (0 when not
                                computed); see FM_FLAG_INCONSISTENT */
    int32_t n_alternatives;  /* entries of alternatives[] in use */
    int32_t reserved;
    fm_alternative alternatives[FM_MAX_ALTERNATIVES]; /* other solutions, best first */
} fm_motion;

/* Raw sums of one pass, for advanced use and testing. Sums run over valid
 * pixels, in normalised units (x, y, u = u_px/fx, v = v_px/fy). */
typedef struct fm_moments {
    int64_t n_valid;
    double G[6];     /* sum of q q^T for q = (v, -u, u*y - v*x) ([BH] eq. 38, [EB] eq. 3):
                        order a, b, c, d, e, f of [BH] eq. 38, i.e.
                        G11, G22, G33, G12, G23, G13 */
    double geom[15]; /* sum x^i y^j for i + j <= 4, graded order:
                        1, x, y, x2, xy, y2, x3, x2y, xy2, y3, x4, x3y, x2y2, xy3, y4 */
    double flow_u[10]; /* sum u x^i y^j, i + j <= 3, same order (first 10) */
    double flow_v[10]; /* sum v x^i y^j */
} fm_moments;

typedef struct fm_context fm_context;
typedef struct fm_plan fm_plan;

/* Create a context: OpenCL platform, device, programs. `device` selects the
 * device by index ("1") or by a case-insensitive substring of the device or
 * platform name; NULL means the environment variable FLOWMOTION_DEVICE if
 * set, otherwise the first CPU device. On success *out owns a new context,
 * to be released with fm_context_destroy. */
FM_API fm_status fm_context_create(const char *device, fm_context **out);
FM_API void fm_context_destroy(fm_context *context);
/* The device's name; owned by the context. */
FM_API const char *fm_context_device_name(const fm_context *context);

/* Enumerate the OpenCL devices as one text line each ("index: platform /
 * device [type]") into buf (always NUL-terminated when size > 0; lines
 * that do not fit are cut). Returns FM_ERR_NO_PLATFORM if there is none. */
FM_API fm_status fm_list_devices(char *buf, size_t size);

/* Create a plan for fields of width x height pixels (both >= 3, fewer than
 * 2^31 pixels) seen by `camera`. options may be NULL (defaults). The plan
 * allocates its device buffers once; executing it allocates nothing. The
 * plan holds a reference to context (see OWNERSHIP AND THREADS): the context
 * may be destroyed before the plan. */
FM_API fm_status fm_plan_create(fm_context *context, int32_t width, int32_t height,
                                const fm_camera *camera, const fm_options *options,
                                fm_plan **out);
FM_API void fm_plan_destroy(fm_plan *plan);

/* Estimate the motion from one flow field of the plan's shape
 * (height*width*2 floats, see CONVENTIONS). mask may be NULL or point to
 * height*width bytes (0 = ignore the pixel). On success *out is filled. */
FM_API fm_status fm_plan_estimate(fm_plan *plan, fm_method method, const float *flow,
                                  const uint8_t *mask, fm_motion *out);

/* Estimate `count` fields in one call. Field i is the height*width*2 floats
 * at flows + i*stride (stride in floats; 0 means contiguous fields, an
 * (N, H, W, 2) block); masks, if not NULL, likewise at masks + i*mask_stride
 * bytes (0 = contiguous). Results go to out[0..count-1]. The methods solved
 * from the one-pass moments (bh-translation, -wz, -uv, bh-rotation,
 * bh-general) reduce a whole chunk of fields in one kernel launch. On an
 * error at field i the fields before it are complete in out, *done (if not
 * NULL) is i, and the message names the field. A block that cannot exist
 * in memory ((count - 1) * stride + height*width*2 floats, or the same for
 * the masks, or count results, larger than PTRDIFF_MAX bytes or past the
 * end of the address space) is FM_ERR_INVALID_ARGUMENT before anything is
 * read. */
FM_API fm_status fm_plan_estimate_batch(fm_plan *plan, fm_method method, const float *flows,
                                        size_t count, size_t stride, const uint8_t *masks,
                                        size_t mask_stride, fm_motion *out, size_t *done);

/* Robust estimation against independently moving objects and gross flow
 * errors, for every method: a least-median-of-squares start over image
 * tiles, then iteratively reweighted least squares with the M-estimator
 * `loss` and the scale 1.4826 * median |residual|, in the method's motion
 * model (the residual is the flow error perpendicular to A T for general
 * motion and, with Omega = 0, for the translation methods bh-translation,
 * -wz, -uv and bh-lagrange; the flow error |u - B Omega| for bh-rotation).
 * Cauchy and Huber follow a Tukey pass: the pixels Tukey rejects stay
 * rejected (a redescending start; Huber's weights never reach zero).
 * bh-general, bh-translation and bh-rotation use the final weights
 * directly, the other methods run on the pixels of weight >= 0.5.
 * FM_METHOD_AUTO takes FM_ROBUST_TUKEY or FM_ROBUST_NONE (it is robust
 * either way). weights (NULL or height*width floats) receives each pixel's
 * final weight in [0, 1] (0 for invalid pixels). The first robust call on a
 * plan allocates its buffers (two float images). */
typedef enum fm_robust {
    FM_ROBUST_NONE = 0,
    FM_ROBUST_CAUCHY = 1,
    FM_ROBUST_HUBER = 2,
    FM_ROBUST_TUKEY = 3
} fm_robust;
FM_API fm_status fm_plan_estimate_robust(fm_plan *plan, fm_method method, const float *flow,
                                         const uint8_t *mask, fm_robust loss, fm_motion *out,
                                         float *weights);

/* The relative depth map for a motion ([BH] eq. 34 / [EB] eq. 15):
 * Z = |A T|^2 / ((A T) . (u - B Omega)), in units of |T| per frame (T unit),
 * written to depth[row*width + col]; NaN where the pixel is invalid, where
 * A T vanishes (the focus of expansion) or the denominator is zero. Negative
 * values mean the flow there contradicts a positive depth. */
FM_API fm_status fm_plan_depth(fm_plan *plan, const float *flow, const uint8_t *mask,
                               const fm_motion *motion, float *depth);

/* For a given translation direction T (any length, not zero): Omega by
 * least squares ([EB] eq. 14, the minimiser of the flow residual after the
 * best depth), written to out->omega with out->T = T normalised and
 * out->residual the mean squared residual; eigen data are those of the 3x3
 * normal matrix. Then fm_plan_depth gives the depth of eq. 15. */
FM_API fm_status fm_plan_rotation_given(fm_plan *plan, const float *flow, const uint8_t *mask,
                                        const double T[3], fm_motion *out);

/* The raw sums of one pass over the field. */
FM_API fm_status fm_plan_moments(fm_plan *plan, const float *flow, const uint8_t *mask,
                                 fm_moments *out);

/* ---- optical flow from two frames: coarse-to-fine Horn & Schunck --------
 * Horn & Schunck, "Determining Optical Flow" (1981; [EB] reference 5): the
 * flow minimising the brightness-constancy error plus alpha^2 times the
 * flow gradient, on a Gaussian pyramid (factor 2), coarse to fine, with
 * frame1 warped by the current flow before each linearisation, red-black
 * SOR for the per-level equations and a median filter of the flow after
 * each warp. By default both terms use the Charbonnier penalty (a robust
 * square: data_eps, smooth_eps; 0 = Horn & Schunck's square), which keeps
 * flow edges at motion boundaries and discounts occluded pixels;
 * kernels/hs.cl has the equations. Everything runs on the context's device:
 * one upload of the two frames and one download of the flow per call.
 *
 * Frames are float32 grey, row-major height x width, of any intensity
 * scale: both are mapped to [0, 1] by their joint minimum and maximum, and
 * alpha and data_eps refer to that range. The result is the flow of
 * frame0's pixels towards frame1 (frame0(x) ~ frame1(x + flow(x))), float32
 * height x width x 2 in the library's convention (u right, v down, pixels
 * per frame), ready for fm_plan_estimate.
 *
 * Pyramid depth. levels = 0 (the default) chooses it from the frame size:
 * the deepest pyramid whose every level is at least 8 pixels on its smaller
 * side (each level halves the one above, rounding up), so the coarsest
 * level is 8..14 pixels on its smaller side (e.g. 6 levels for 320 x 240,
 * 7 for 741 x 500). A level follows displacements of up to about
 * FM_HS_REACH_PX of its own pixels, so the pyramid follows about
 * FM_HS_REACH_PX * 2^(levels - 1) pixels of the frame, at least a quarter of
 * the smaller side with the automatic depth; fm_flow_plan_levels tells the
 * depth in use and fm_flow_plan_report what the last run came near to.
 *
 * A flow plan owns its command queue, kernels and buffers (allocated once by
 * fm_flow_plan_create), so the threading rule of plans applies: flow plans
 * of one context may run concurrently, one flow plan is used by one thread
 * at a time. */
typedef struct fm_hs_options {
    uint32_t struct_size; /* set by fm_hs_options_init; do not change */
    double alpha;         /* smoothness weight at the finest level (intensities in
                             [0, 1]); in [1e-6, 1e6], default 0.1 */
    int32_t levels;       /* pyramid levels: 0 = automatic (default, see above) or
                             1..16; fewer are used when the coarsest level would be
                             under 8 pixels wide or high (see fm_flow_plan_levels) */
    int32_t iterations;   /* red-black SOR sweeps per warp, 1..100000, default 20 */
    int32_t warps;        /* linearisations (warps) at the finest level, 1..1000,
                             default 4; every coarser level runs twice as many
                             (they cost a quarter or less each) */
    int32_t median;       /* window of the median filter of the flow after each
                             warp: 5 (default, 5x5), 3 (3x3) or 0 (none) */
    double omega;         /* SOR relaxation factor, in (0, 2), default 1.9 */
    double alpha_level_factor; /* alpha at level l (0 = finest) is alpha * factor^l;
                             in [0.25, 4], default 0.7 (1 = one alpha for all levels) */
    double smooth_eps;    /* Charbonnier scale of |grad flow| (pixels per pixel):
                             0 (Horn & Schunck's square) or in [1e-4, 1e4], default 0.05 */
    double data_eps;      /* Charbonnier scale of the brightness residual (of the
                             [0, 1] range): 0 (square) or in [1e-4, 1e4], default 0.02 */
    int32_t reserved;     /* must be 0 */
} fm_hs_options;

FM_API void fm_hs_options_init(fm_hs_options *options);

/* The displacement, in pixels of the coarsest level, that a pyramid is
 * taken to follow (measured: a 40-60 pixel translation of a natural-looking
 * texture is followed when it is under about 4 pixels at the coarsest
 * level, and lost in some scenes above; see the README). */
#define FM_HS_REACH_PX 4.0

typedef struct fm_flow_plan fm_flow_plan;

/* Create a flow plan for frames of width x height pixels (both >= 8, fewer
 * than 2^31 pixels); options may be NULL (defaults). The plan holds a
 * reference to context, like a plan: the context may be destroyed first. */
FM_API fm_status fm_flow_plan_create(fm_context *context, int32_t width, int32_t height,
                                     const fm_hs_options *options, fm_flow_plan **out);
FM_API void fm_flow_plan_destroy(fm_flow_plan *plan);
/* The number of pyramid levels the plan uses (the automatic depth for
 * options.levels = 0, else <= options.levels), 0 for NULL. */
FM_API int32_t fm_flow_plan_levels(const fm_flow_plan *plan);

/* Flow from frame0 to frame1 (height*width floats each, every value finite)
 * into flow_out (height*width*2 floats). FM_ERR_INVALID_ARGUMENT names the
 * first non-finite pixel. Allocates nothing. Also fills the plan's report
 * (fm_flow_plan_report), with one pass over the flow on the host. */
FM_API fm_status fm_flow_plan_run(fm_flow_plan *plan, const float *frame0, const float *frame1,
                                  float *flow_out);

/* Flags of fm_flow_report. Where FM_FLOW_NEAR_REACH is set the flow may be
 * wrong: the motion is (nearly) beyond what the pyramid follows, and a flow
 * that lost the motion is still large there (measured: 40-60 px
 * translations at 2-5 levels, whose flow is off by 1-54 px, all set it).
 * Frames that do not show the same scene are not detected. */
#define FM_FLOW_NEAR_REACH 1u /* over 1% of the pixels moved more than half the reach */
#define FM_FLOW_FEW_LEVELS 2u /* options.levels was given and is fewer than the automatic
                                 depth for this frame size (informational) */

/* What the last successful fm_flow_plan_run found (all zero before one). */
typedef struct fm_flow_report {
    int32_t levels;       /* pyramid levels in use */
    int32_t levels_auto;  /* the automatic depth for this frame size */
    double reach;         /* FM_HS_REACH_PX * 2^(levels - 1), pixels */
    double max_flow;      /* the largest |flow|, pixels */
    double near_fraction; /* the share of pixels with |flow| > reach / 2 */
    uint32_t flags;       /* FM_FLOW_* */
    int32_t runs;         /* successful runs of the plan so far */
} fm_flow_report;

/* Copy the plan's report of its last run to *out. NULL arguments:
 * FM_ERR_NULL_ARGUMENT. Same threading rule as fm_flow_plan_run. */
FM_API fm_status fm_flow_plan_report(const fm_flow_plan *plan, fm_flow_report *out);

#ifdef __cplusplus
}
#endif
#endif /* FLOWMOTION_H */
