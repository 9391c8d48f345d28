/* The native backend's parameter layout: read by cffi (layers/native.py), which fills each
 * field by name, and included by _native.c. Plain declarations only (no preprocessor).
 * Every array is float64 (or int64/uint8 where named), C-contiguous, owned by the caller. */

typedef struct {
    int64_t n;            /* bank size */
    int64_t k;            /* read-out neighbours */
    const double *bank;   /* [n] coordinates: the values, or their logs for log banks */
    double step;          /* the coordinates' uniform spacing */
    double scale;         /* 1 / (2 sigma^2) */
    double q;             /* exp(-2 scale step^2): ratio of successive Gaussian ratios */
} tn_bank;

typedef struct {
    int64_t h;            /* rows */
    int64_t c;            /* columns of the crop (layers.stereo.crop_columns) */
    double fb;            /* f b */
    double sx2, sy2, eta; /* segmentation: 2 sigma^2 of each tuning, and the threshold */
    double floor;         /* layers.tuning.exp_floor(float64) */
    double drop;          /* curve entries at most this are 0 (layers.tuning.drop_floor) */
    double fill;          /* "far": the distance bank's upper end */
    int64_t ndir;         /* visual directions */
    const int64_t *pair;  /* [2 ndir] crop positions of the columns j0, then j0 + 1 */
    const double *t;      /* [ndir] interpolation weights */
    const double *cos_b;  /* [ndir] */
    tn_bank dist;         /* the log distance bank */
} tn_stereo;

typedef struct {
    int64_t h, w;
    double f, floor, drop;
    const double *x, *y;     /* [h w] image grid */
    const double *c_rot;     /* [h w] f^2 + x^2 */
    const double *xy;        /* [h w] x y */
    const double *fy;        /* [h w] f y */
    const uint8_t *r_ok;     /* [h w] |(x, y)| > 0 */
    const double *r_safe;    /* [h w] |(x, y)|, 1 where 0 */
    tn_bank yaw;             /* eq. 9: the linear bank in rad/frame */
    int64_t v_n, v_k;        /* eq. 10: the log bank's size, read-out neighbours */
    const double *v_tuned, *v_coords; /* [v_n + 2 (v_k + 1)] the padded log bank */
    double v_scale;
    double v_lo, v_hi;       /* inputs are clamped to [v_lo, v_hi] */
    double v_g0, v_step;     /* first log entry, and the spacing */
    double v_bank0, v_bank1; /* the bank's ends */
    double sx2, sy2, eta;    /* segmentation of |V| */
    tn_bank speed;           /* eq. 11: the magnitudes' log bank */
    int64_t sp_m;            /* signed bank size */
    const int64_t *sp_inverse;   /* [sp_m] magnitude of each signed entry */
    const uint8_t *sp_positive;  /* [sp_m] */
    const double *sp_logabs;     /* [sp_m] */
    const uint8_t *y_nonzero;    /* [h w] */
    const double *sign_y;        /* [h w] */
    const double *lterm;         /* [h w] log(|y| |(x, y)| / (hcam f)) */
    int64_t ndir;            /* eq. 12 */
    const int64_t *j0;       /* [ndir] left columns */
    const double *t;         /* [ndir] */
    const double *cos_b;     /* [ndir] */
    const uint8_t *rb_ok;    /* [ndir h] |(x_beta, y)| > 0 */
    const double *rb_safe;   /* [ndir h] */
    tn_bank dist;
    double dist_fill;
    int64_t no_ground;       /* 1: FlowParams.no_ground "bound", 0: "far" */
    const double *bound;     /* [ndir h] the visibility limits f hcam / (y cos beta) per row */
    int64_t calibrate;       /* 1: FlowParams.calibration "ground-plane" */
    double cal_rate;         /* its FlowParams.calibration_rate */
} tn_flow;

int tn_vectorized(void);
/* out [n ndir] the distances; conf [n ndir] their confidences, or NULL */
int tn_stereo_distances(const tn_stereo *s, int64_t n, const double *disp, const uint8_t *valid,
                        double *out, double *conf, double *var);
int tn_flow_distances(const tn_flow *s, int64_t n, const double *flow, const uint8_t *valid,
                      const double *omega_rows, const double *known_vt, const double *previous,
                      double *out, double *conf_out, double *var_out, double *ratio_out);
