/* The layout of torchnav's C code, the walls renderer (_render.c) and the environment's step
 * (_env.c): read by cffi (torchnav/caster.py, torchnav/envs/navigation.py), which fills each
 * field by name, and included by both sources. Plain declarations only (no preprocessor). */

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

/* The textured images of torchnav.images.ImageRenderer (a level camera): per wall its
 * material's texture coordinates, and the materials' mip pyramids (torchnav.textures). */
typedef struct {
    const float *wall_dir;       /* [nwalls 2] unit direction of each wall in the floor plane */
    const float *wall_start;     /* [nwalls 2] its start point */
    const float *wall_offset;    /* [nwalls 2] its texture offset (u, v) */
    const int64_t *wall_material; /* [nwalls] its material (0 is the floor) */
    float pitch_x;               /* the samples' pitch on the image plane along x, y */
    float pitch_y;
    float floor_tol;             /* a hit at most this high is on the floor */
    float sky;                   /* intensity where nothing is hit */
    int64_t depth;               /* mip levels per material */
    const float *texels;         /* all levels of all materials, row-major */
    const int64_t *offsets;      /* [materials depth] first texel of each level */
    const int64_t *masks;        /* [materials depth] its side - 1 (a power of two - 1) */
    float texel_cm;
} tn_shader;

int tn_render(const tn_caster *g, int64_t n, const double *poses, double *depth, uint8_t *valid);
typedef struct {
    double dx;
    double dz;
    float wdx;
    float wdz;
    float w0x;
    float w0z;
    float offu;
    float offv;
    float rx;
    int64_t material;
} shade_column;         /* scratch space of tn_render_image, one per column */

int tn_render_image(const tn_caster *g, const tn_shader *s, int64_t n, const double *poses,
                    double *depth, uint8_t *valid, float *value, shade_column *cols);
int tn_ground_truth(const tn_caster *g, int64_t n, const double *poses, int64_t nb,
                    const double *beta, double *out);
int tn_render_disparity(const tn_caster *g, int64_t n, const double *poses, double fb,
                        double *disp, uint8_t *valid);
int tn_render_flow(const tn_caster *g, int64_t n, const double *poses, const double *vz,
                   const double *om, double a, double *flow, uint8_t *valid);

typedef struct {
    int64_t nwalls;
    const double *walls;    /* [nwalls 4] the collision segments (x1, z1, x2, z2) */
    const double *box_lo;   /* [nwalls 2] their boxes (torchnav.kinematics.wall_boxes) */
    const double *box_hi;
    double eps;             /* touching tolerance, cm */
    const double *table;    /* [3 2] per action: forward cm, turn rad */
    double two_pi;
    double turn_reward;     /* the rewards as the torch path adds them (float32 values) */
    double collision_reward;
    int64_t max_steps;
    const double *beta;     /* [3] the visual directions, rad */
    double bin0;            /* the state's bin edges */
    double bin1;
} tn_env;

int tn_states(const tn_env *e, int64_t n, const double *distances, int64_t *states);
int tn_env_step(const tn_env *e, const tn_caster *g, int64_t n, const int64_t *actions,
                const double *poses, const double *sin_h, const double *cos_h,
                const double *odometer, const int64_t *steps, double *new_poses,
                double *new_odometer, int64_t *new_steps, double *reward, uint8_t *collided,
                uint8_t *truncated, double *forward, double *turn, double *truth,
                int64_t *states);
