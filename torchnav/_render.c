/* The walls renderer of torchnav.render in C (torchnav.caster): depth images and ground-truth
 * ranges of scenes of vertical walls on a flat floor, one pose after the other, in the torch
 * path's order of operations (_cast_segments, _render_walls, _gt_walls). libm's sin, cos and
 * hypot round differently from torch's in the last bits. The layout is _render.h's.
 */
#include <math.h>
#include <stdint.h>

#include "_render.h"

/* ------------------------------------------------------------------ rendering (walls) */

static double cast_segments(const tn_caster *g, double ox, double oz, double dx, double dz) {
    double best = INFINITY;
    double par0 = g->par_tol * hypot(dx, dz);
    for (int64_t i = 0; i < g->nwalls; i++) {
        double aox = g->ax[i] - ox, aoz = g->az[i] - oz;
        double denom = dx * g->ez[i] - dz * g->ex[i];
        double s = (aox * g->ez[i] - aoz * g->ex[i]) / denom;
        double u = (aox * dz - aoz * dx) / denom;
        double par = par0 * g->elen[i];
        if (fabs(denom) > par && s > 0 && u >= -g->edge_tol && u <= 1 + g->edge_tol && s < best)
            best = s;
    }
    return best;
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

/* torchnav.render._gt_walls: ranges [n*nb] to the wall segments along the directions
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

/* torchnav.render._render_walls: depth, valid [n][h*c] of the poses [n][3] */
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
