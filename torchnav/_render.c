/* The walls renderer of torchnav.render in C (torchnav.caster): depth images and ground-truth
 * ranges of scenes of vertical walls on a flat floor, one pose after the other, in the torch
 * path's order of operations (_cast_segments, render_walls, gt_walls). libm's sin, cos and
 * hypot round differently from torch's in the last bits. The layout is _render.h's.
 * tn_render_image shades the image sensors' textured images in the same pass
 * (torchnav.images.ImageRenderer.shade, float32 like it).
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>

#include "_render.h"

/* the nearest wall's s along o + s d, and its index (the first nearest; 0 where none) */
static double cast_segments_at(const tn_caster *g, double ox, double oz, double dx, double dz,
                               int64_t *index) {
    double best = INFINITY;
    int64_t at = 0;
    double par0 = g->par_tol * hypot(dx, dz);
    for (int64_t i = 0; i < g->nwalls; i++) {
        double aox = g->ax[i] - ox, aoz = g->az[i] - oz;
        double denom = dx * g->ez[i] - dz * g->ex[i];
        double s = (aox * g->ez[i] - aoz * g->ex[i]) / denom;
        double u = (aox * dz - aoz * dx) / denom;
        double par = par0 * g->elen[i];
        if (fabs(denom) > par && s > 0 && u >= -g->edge_tol && u <= 1 + g->edge_tol && s < best) {
            best = s;
            at = i;
        }
    }
    if (index) *index = at;
    return best;
}

static double cast_segments(const tn_caster *g, double ox, double oz, double dx, double dz) {
    return cast_segments_at(g, ox, oz, dx, dz, NULL);
}

/* torchnav.render._floor_interval: [s_in, s_out] of the ray o + s d over the floor */
static void floor_interval(const tn_caster *g, double ox, double oz, double dx, double dz,
                           double *s_in, double *s_out) {
    double o[2] = {ox, oz}, d[2] = {dx, dz};
    double a[2] = {g->xmin, g->zmin}, b[2] = {g->xmax, g->zmax};
    *s_in = -INFINITY;
    *s_out = INFINITY;
    for (int ax = 0; ax < 2; ax++) {
        double t_lo, t_hi;
        if (d[ax] == 0) {
            int in = o[ax] >= a[ax] && o[ax] <= b[ax];
            t_lo = in ? -INFINITY : INFINITY;
            t_hi = in ? INFINITY : -INFINITY;
        } else {
            double t1 = (a[ax] - o[ax]) / d[ax], t2 = (b[ax] - o[ax]) / d[ax];
            t_lo = t1 < t2 ? t1 : t2;
            t_hi = t1 > t2 ? t1 : t2;
        }
        if (t_lo > *s_in) *s_in = t_lo;
        if (t_hi < *s_out) *s_out = t_hi;
    }
}

/* torchnav.render._render_walls_pitched: one 2-D cast per pixel */
static void render_one_pitched(const tn_caster *g, const double *p, double *depth,
                               uint8_t *valid) {
    double sin_h = sin(p[2]), cos_h = cos(p[2]);
    for (int64_t r = 0; r < g->h; r++) {
        for (int64_t j = 0; j < g->c; j++) {
            double dx = g->xs[j] * cos_h + g->fwd[r] * sin_h;
            double dz = g->fwd[r] * cos_h - g->xs[j] * sin_h;
            double s_wall = cast_segments(g, p[0], p[1], dx, dz);
            double s_in, s_out;
            floor_interval(g, p[0], p[1], dx, dz, &s_in, &s_out);
            double sf = g->s_floor[r];
            int floor_ok = sf >= s_in && sf <= s_out;
            double at_wall = g->hcam - g->drop[r] * s_wall;
            int wall_ok = at_wall >= 0 && at_wall <= g->height;
            double s = wall_ok ? s_wall : (floor_ok ? sf : INFINITY);
            int64_t q = r * g->c + j;
            int ok = s * g->norm[q] <= g->max_range;
            valid[q] = (uint8_t)ok;
            depth[q] = ok ? s * g->f : 0.0;
        }
    }
}

/* depth [h*c], valid [h*c] of one pose p = (x, z, heading) */
static void render_one(const tn_caster *g, const double *p, double *depth, uint8_t *valid) {
    if (g->pitched) {
        render_one_pitched(g, p, depth, valid);
        return;
    }
    double sin_h = sin(p[2]), cos_h = cos(p[2]);
    double ox = p[0], oz = p[1];
    int inside = ox > g->xmin && ox < g->xmax && oz > g->zmin && oz < g->zmax;
    for (int64_t j = 0; j < g->c; j++) {
        double dx = g->xs[j] * cos_h + g->f * sin_h;
        double dz = g->f * cos_h - g->xs[j] * sin_h;
        double s_wall = cast_segments(g, ox, oz, dx, dz);
        double s_in = -INFINITY, s_out = INFINITY, t_far = INFINITY;
        if (inside) {
            double tx = (dx >= 0 ? g->xmax - ox : ox - g->xmin) / fabs(dx);
            double tz = (dz >= 0 ? g->zmax - oz : oz - g->zmin) / fabs(dz);
            t_far = tx < tz ? tx : tz;
        } else {
            double o[2] = {ox, oz}, d[2] = {dx, dz};
            double a[2] = {g->xmin, g->zmin}, b[2] = {g->xmax, g->zmax};
            for (int ax = 0; ax < 2; ax++) {
                double t_lo, t_hi;
                if (d[ax] == 0) {
                    int in = o[ax] >= a[ax] && o[ax] <= b[ax];
                    t_lo = in ? -INFINITY : INFINITY;
                    t_hi = in ? INFINITY : -INFINITY;
                } else {
                    double t1 = (a[ax] - o[ax]) / d[ax], t2 = (b[ax] - o[ax]) / d[ax];
                    t_lo = t1 < t2 ? t1 : t2;
                    t_hi = t1 > t2 ? t1 : t2;
                }
                if (t_lo > s_in) s_in = t_lo;
                if (t_hi < s_out) s_out = t_hi;
            }
        }
        for (int64_t r = 0; r < g->h; r++) {
            double sf = g->s_floor[r];
            int floor_ok = inside ? sf <= t_far : (sf >= s_in && sf <= s_out);
            double at_wall = g->hcam - g->ys[r] * s_wall;
            int wall_ok = at_wall >= 0 && at_wall <= g->height;
            double s = wall_ok ? s_wall : (floor_ok ? sf : INFINITY);
            int64_t q = r * g->c + j;
            int ok = s * g->norm[q] <= g->max_range;
            valid[q] = (uint8_t)ok;
            depth[q] = ok ? s * g->f : 0.0;
        }
    }
}

/* torchnav.render.gt_walls: ranges [n*nb] to the wall segments along the directions
 * beta [nb], whatever the walls' height */
int tn_ground_truth(const tn_caster *g, int64_t n, const double *poses, int64_t nb,
                    const double *beta, double *out) {
    for (int64_t b = 0; b < n; b++) {
        const double *p = poses + 3 * b;
        for (int64_t j = 0; j < nb; j++) {
            double angle = p[2] + beta[j];
            double s = cast_segments(g, p[0], p[1], sin(angle), cos(angle));
            out[b * nb + j] = s <= g->max_range ? s : g->max_range;
        }
    }
    return 0;
}

/* torchnav.render.render_walls: depth, valid [n][h*c] of the poses [n][3] */
int tn_render(const tn_caster *g, int64_t n, const double *poses, double *depth,
              uint8_t *valid) {
    int64_t np = g->h * g->c;
    for (int64_t b = 0; b < n; b++) render_one(g, poses + 3 * b, depth + b * np, valid + b * np);
    return 0;
}

/* torchnav.signals._disparity of the rendered depth: disp [n][h*c] = fb / Z where valid,
 * 0 elsewhere (the rendered depth is finite and positive where valid) */
int tn_render_disparity(const tn_caster *g, int64_t n, const double *poses, double fb,
                        double *disp, uint8_t *valid) {
    int64_t np = g->h * g->c;
    for (int64_t b = 0; b < n; b++) {
        double *d = disp + b * np;
        uint8_t *v = valid + b * np;
        render_one(g, poses + 3 * b, d, v);
        for (int64_t q = 0; q < np; q++) d[q] = v[q] ? fb * (1.0 / d[q]) : 0.0;
    }
    return 0;
}

/* torchnav.signals._curvilinear_flow (eq. 3) of the rendered depth, all columns:
 * flow [n][2][h*c] for the motions (vz, om) [n] and the mounting offset a (a level
 * camera's: torchnav.caster takes a pitched camera's flow from its depth) */
int tn_render_flow(const tn_caster *g, int64_t n, const double *poses, const double *vz,
                   const double *om, double a, double *flow, uint8_t *valid) {
    int64_t h = g->h, c = g->c, np = h * c;
    double f = g->f;
    for (int64_t b = 0; b < n; b++) {
        double *fx = flow + 2 * b * np, *fy = fx + np;
        uint8_t *v = valid + b * np;
        render_one(g, poses + 3 * b, fx, v);
        double scale = vz[b] - a * om[b], w = om[b];
        for (int64_t r = 0; r < h; r++) {
            double y = g->ys[r];
            for (int64_t j = 0; j < c; j++) {
                int64_t q = r * c + j;
                double x = g->xs[j];
                if (!v[q]) {
                    fx[q] = 0.0;
                    fy[q] = 0.0;
                    continue;
                }
                double big_v = scale * (1.0 / fx[q]);
                fy[q] = big_v * y - ((w * x) * y) / f;
                fx[q] = big_v * x - (w * (f * f + x * x)) / f;
            }
        }
    }
    return 0;
}

/* torch.lerp's formula for float32 (both sides computed: a select, not a branch) */
static inline float lerp_f(float a, float b, float w) {
    float d = b - a;
    float both[2] = {b - d * (1.0f - w), a + w * d};
    return both[fabsf(w) < 0.5f];
}

/* the larger of two numbers (no NaN here) */
static inline float max_f(float a, float b) { return a > b ? a : b; }

/* torchnav.textures.TextureBank._bilinear: level ``slot`` at (u, v) cm, ``scale`` texels/cm */
static inline float bilinear(const tn_shader *s, int64_t slot, float scale, float u, float v) {
    int64_t off = s->offsets[slot], mask = s->masks[slot], n = mask + 1;
    float su = u * scale - 0.5f, sv = v * scale - 0.5f;
    float fu = floorf(su), fv = floorf(sv);
    float wu = su - fu, wv = sv - fv;
    int64_t iu = (int64_t)fu, iv = (int64_t)fv;
    int64_t c0 = iu & mask, c1 = (iu + 1) & mask;
    int64_t r0 = (iv & mask) * n + off, r1 = ((iv + 1) & mask) * n + off;
    const float *d = s->texels;
    float top = lerp_f(d[r0 + c0], d[r0 + c1], wu);
    float bottom = lerp_f(d[r1 + c0], d[r1 + c1], wu);
    return lerp_f(top, bottom, wv);
}

/* torchnav.textures.TextureBank.sample: trilinear at the mip level of the footprint (cm) */
static float sample(const tn_shader *s, int64_t material, float u, float v, float footprint) {
    int64_t top = s->depth - 1;
    float per_cm = 1.0f / s->texel_cm;
    float level = log2f(max_f(footprint, s->texel_cm) * per_cm);
    level = level < 0.0f ? 0.0f : (level > (float)top ? (float)top : level);
    float l0 = floorf(level);
    float frac = level - l0;
    int64_t i0 = (int64_t)l0;
    int64_t i1 = i0 + 1 < top ? i0 + 1 : top;
    int64_t base = material * s->depth;
    /* exp2(-level) * per_cm: exact for a whole level, as ldexpf */
    float lo = bilinear(s, base + i0, ldexpf(per_cm, (int)-i0), u, v);
    if (frac == 0.0f) return lo; /* lerp(lo, hi, 0) is lo */
    float hi = bilinear(s, base + i1, ldexpf(per_cm, (int)-i1), u, v);
    return lerp_f(lo, hi, frac);
}

/* per column of tn_render_image: its ray's floor-plane direction and its nearest wall */
static void shade_columns(const tn_caster *g, const tn_shader *s, const double *p,
                          double sin_h, double cos_h, shade_column *cols) {
    double f = g->f;
    float sin32 = (float)sin_h, cos32 = (float)cos_h;
    for (int64_t j = 0; j < g->c; j++) {
        shade_column *k = cols + j;
        k->dx = g->xs[j] * cos_h + f * sin_h;
        k->dz = f * cos_h - g->xs[j] * sin_h;
        int64_t w = 0;
        if (g->nwalls > 0) cast_segments_at(g, p[0], p[1], k->dx, k->dz, &w);
        k->wdx = s->wall_dir[2 * w];
        k->wdz = s->wall_dir[2 * w + 1];
        k->w0x = s->wall_start[2 * w];
        k->w0z = s->wall_start[2 * w + 1];
        k->offu = s->wall_offset[2 * w];
        k->offv = s->wall_offset[2 * w + 1];
        k->material = s->wall_material[w];
        /* the wall's normal n = (-wd_z, 0, wd_x): n.R, n.F and n.D of the column's ray */
        float n_r = -k->wdz * cos32 - k->wdx * sin32;
        float n_f = -k->wdz * sin32 + k->wdx * cos32;
        float n_d = (float)g->xs[j] * n_r + (float)f * n_f;
        k->rx = n_r / (fabsf(n_d) > 1e-9f ? n_d : 1e-9f);
    }
}

/* torchnav.images.ImageRenderer.shade of a level camera: intensities value [n][h*c] of the
 * poses [n][3], with their depth and validity; the wall of a pixel is its column's nearest.
 * cols: scratch space for c columns. Rows outer, so that the texture is read along its rows. */
int tn_render_image(const tn_caster *g, const tn_shader *s, int64_t n, const double *poses,
                    double *depth, uint8_t *valid, float *value, shade_column *cols) {
    int64_t h = g->h, c = g->c, np = h * c;
    double f = g->f;
    float hcam = (float)g->hcam;
    for (int64_t b = 0; b < n; b++) {
        const double *p = poses + 3 * b;
        double *dep = depth + b * np;
        uint8_t *ok = valid + b * np;
        float *out = value + b * np;
        render_one(g, p, dep, ok);
        double sin_h = sin(p[2]), cos_h = cos(p[2]);
        float sin32 = (float)sin_h, cos32 = (float)cos_h;
        shade_columns(g, s, p, sin_h, cos_h, cols);
        for (int64_t r = 0; r < h; r++) {
            float y = (float)g->ys[r];
            float ry = -1.0f / (fabsf(y) > 1e-9f ? y : 1e-9f);
            for (int64_t j = 0; j < c; j++) {
                int64_t q = r * c + j;
                if (!ok[q]) {
                    out[q] = s->sky;
                    continue;
                }
                const shade_column *k = cols + j;
                double t64 = dep[q] / f;
                float px = (float)(p[0] + t64 * k->dx), pz = (float)(p[1] + t64 * k->dz);
                float t = (float)t64;
                float py = hcam - t * y;
                float dx32 = (float)k->dx, dz32 = (float)k->dz;
                if (py <= s->floor_tol) {
                    float gx = ry * dx32, gy = 1.0f + ry * y, gz = ry * dz32;
                    float gf = sqrtf(gx * gx + gy * gy + gz * gz);
                    out[q] = sample(s, 0, px, pz, t * max_f(s->pitch_x, gf * s->pitch_y));
                } else {
                    float u = (px - k->w0x) * k->wdx + (pz - k->w0z) * k->wdz + k->offu;
                    float gx = cos32 - k->rx * dx32, gy = k->rx * y, gz = sin32 + k->rx * dz32;
                    float gw = sqrtf(gx * gx + gy * gy + gz * gz);
                    out[q] = sample(s, k->material, u, py + k->offv,
                                    t * max_f(gw * s->pitch_x, s->pitch_y));
                }
            }
        }
    }
    return 0;
}
