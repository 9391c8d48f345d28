/* The walls renderer's layout: read by cffi (torchnav/caster.py), which fills each field by
 * name, and included by _render.c. Plain declarations only (no preprocessor). */

typedef struct {
    int64_t nwalls;
    const double *ax;       /* [nwalls] wall start points, edge vectors and lengths */
    const double *az;
    const double *ex;
    const double *ez;
    const double *elen;
    double height;          /* the walls' height */
    double xmin;            /* the floor rectangle */
    double zmin;
    double xmax;
    double zmax;
    double edge_tol;        /* torchnav.render's edge slack and parallel tolerance */
    double par_tol;
    int64_t h;              /* rows, rendered columns */
    int64_t c;
    const double *xs;       /* [c] image x of the columns */
    const double *ys;       /* [h] image y of the rows */
    const double *norm;     /* [h c] |(x, y, f)| */
    const double *s_floor;  /* [h] floor hit parameter, inf above the horizon */
    double f;
    double hcam;
    double max_range;
    int64_t pitched;        /* 1: a pitched camera, each pixel its own horizontal ray */
    const double *fwd;      /* [h] pitched: forward part of a row's rays, f cos p - y sin p */
    const double *drop;     /* [h] pitched: their fall per unit s, y cos p + f sin p */
} tn_caster;

int tn_render(const tn_caster *g, int64_t n, const double *poses, double *depth, uint8_t *valid);
int tn_ground_truth(const tn_caster *g, int64_t n, const double *poses, int64_t nb,
                    const double *beta, double *out);
int tn_render_disparity(const tn_caster *g, int64_t n, const double *poses, double fb,
                        double *disp, uint8_t *valid);
int tn_render_flow(const tn_caster *g, int64_t n, const double *poses, const double *vz,
                   const double *om, double a, double *flow, uint8_t *valid);
