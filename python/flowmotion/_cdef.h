/* cffi declarations of flowmotion.h (kept to what the wrapper uses). cffi
 * compiles these against the real header, so they cannot drift silently. */
typedef enum fm_status {
    FM_OK = 0, FM_ERR_NULL_ARGUMENT = 1, FM_ERR_INVALID_ARGUMENT = 2,
    FM_ERR_SHAPE_MISMATCH = 3, FM_ERR_NO_VALID_PIXELS = 4, FM_ERR_DEGENERATE = 5,
    FM_ERR_NO_PLATFORM = 6, FM_ERR_NO_DEVICE = 7, FM_ERR_BUILD_FAILED = 8,
    FM_ERR_OUT_OF_MEMORY = 9, FM_ERR_OPENCL = 10, FM_ERR_LAPACK = 11,
    FM_ERR_UNKNOWN_METHOD = 12, FM_ERR_DEVICE_UNSUPPORTED = 13,
    FM_ERR_TOO_FEW_CONSTRAINTS = 14, FM_ERR_FORKED = 15
} fm_status;
typedef enum fm_method { FM_METHOD_AUTO = 20, ... } fm_method;

const char *fm_version(void);
const char *fm_status_string(fm_status status);
const char *fm_last_error(void);
int32_t fm_last_cl_error(void);
fm_status fm_method_from_name(const char *name, fm_method *out);
const char *fm_method_name(fm_method method);

typedef struct fm_camera { double fx, fy, cx, cy; } fm_camera;
typedef struct fm_options {
    uint32_t struct_size;
    int32_t spacing;
    int32_t mask_size;
    int32_t separable;
    double sigma_n;
    uint64_t seed;
    int32_t max_iterations;
    int32_t pixel_check;
    int32_t covariance;
    ...;
} fm_options;
void fm_options_init(fm_options *options);

#define FM_FLAG_HAS_T ...
#define FM_FLAG_HAS_OMEGA ...
#define FM_FLAG_AMBIGUOUS ...
#define FM_FLAG_SIGN_UNCERTAIN ...
#define FM_FLAG_CONVERGED ...
#define FM_FLAG_SWAPPED ...
#define FM_FLAG_WEAK_TRANSLATION ...
#define FM_FLAG_INCONSISTENT ...

typedef enum fm_model {
    FM_MODEL_NONE = 0, FM_MODEL_ROTATION = 1, FM_MODEL_TRANSLATION = 2, FM_MODEL_GENERAL = 3
} fm_model;
const char *fm_model_name(fm_model model);
#define FM_MAX_ALTERNATIVES ...
typedef struct fm_alternative {
    fm_model model;
    double T[3], omega[3];
    double cov[25];
    double tangent[6];
    double residual;
    double delta;
    ...;
} fm_alternative;

typedef struct fm_motion {
    fm_method method;
    uint32_t flags;
    double T[3];
    double omega[3];
    double eigenvalues[3];
    double eigenvectors[9];
    double condition;
    double residual;
    int64_t n_valid;
    int64_t n_constraints;
    double sigma_n;
    double translation_evidence;
    int32_t iterations;
    fm_model model;
    double cov[25];
    double tangent[6];
    double T_sigma_deg;
    double sigma_px;
    double kappa;
    double pixel_check;
    int32_t n_alternatives;
    fm_alternative alternatives[4];
    ...;
} fm_motion;

typedef struct fm_moments {
    int64_t n_valid;
    double G[6];
    double geom[15];
    double flow_u[10];
    double flow_v[10];
} fm_moments;

typedef struct fm_context fm_context;
typedef struct fm_plan fm_plan;

fm_status fm_context_create(const char *device, fm_context **out);
void fm_context_destroy(fm_context *context);
const char *fm_context_device_name(const fm_context *context);
fm_status fm_list_devices(char *buf, size_t size);
fm_status fm_plan_create(fm_context *context, int32_t width, int32_t height,
                         const fm_camera *camera, const fm_options *options, fm_plan **out);
void fm_plan_destroy(fm_plan *plan);
fm_status fm_plan_estimate(fm_plan *plan, fm_method method, const float *flow,
                           const uint8_t *mask, fm_motion *out);
fm_status fm_plan_estimate_batch(fm_plan *plan, fm_method method, const float *flows,
                                 size_t count, size_t stride, const uint8_t *masks,
                                 size_t mask_stride, fm_motion *out, size_t *done);
typedef enum fm_robust {
    FM_ROBUST_NONE = 0, FM_ROBUST_CAUCHY = 1, FM_ROBUST_HUBER = 2, FM_ROBUST_TUKEY = 3
} fm_robust;
fm_status fm_plan_estimate_robust(fm_plan *plan, fm_method method, const float *flow,
                                  const uint8_t *mask, fm_robust loss, fm_motion *out,
                                  float *weights);
fm_status fm_plan_depth(fm_plan *plan, const float *flow, const uint8_t *mask,
                        const fm_motion *motion, float *depth);
fm_status fm_plan_rotation_given(fm_plan *plan, const float *flow, const uint8_t *mask,
                                 const double T[3], fm_motion *out);
fm_status fm_plan_moments(fm_plan *plan, const float *flow, const uint8_t *mask,
                          fm_moments *out);

/* optical flow: coarse-to-fine Horn & Schunck (flow.py) */
typedef struct fm_hs_options {
    uint32_t struct_size;
    double alpha;
    int32_t levels;
    int32_t iterations;
    int32_t warps;
    int32_t median;
    double omega;
    double alpha_level_factor;
    double smooth_eps;
    double data_eps;
    ...;
} fm_hs_options;
void fm_hs_options_init(fm_hs_options *options);
typedef struct fm_flow_plan fm_flow_plan;
fm_status fm_flow_plan_create(fm_context *context, int32_t width, int32_t height,
                              const fm_hs_options *options, fm_flow_plan **out);
void fm_flow_plan_destroy(fm_flow_plan *plan);
int32_t fm_flow_plan_levels(const fm_flow_plan *plan);
fm_status fm_flow_plan_run(fm_flow_plan *plan, const float *frame0, const float *frame1,
                           float *flow_out);
#define FM_FLOW_NEAR_REACH ...
#define FM_FLOW_FEW_LEVELS ...
typedef struct fm_flow_report {
    int32_t levels;
    int32_t levels_auto;
    double reach;
    double max_flow;
    double near_fraction;
    uint32_t flags;
    int32_t runs;
    ...;
} fm_flow_report;
fm_status fm_flow_plan_report(const fm_flow_plan *plan, fm_flow_report *out);
