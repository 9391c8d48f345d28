/* Native kernels of the per-step sensors (torchnav.native): one call per environment step.
 *
 * Each function is the arithmetic of torchnav.fast's torch path (FastStereo, FlowFast) for
 * scenes of vertical walls, written as loops over one robot at a time, in the torch path's
 * order of operations. A distance differs from the torch path's by rounding only: libm's (or
 * libmvec's) exp/log/sin/cos/hypot round differently from torch's SLEEF in the last bits, the
 * window curves' Gaussians come from a recurrence (within 5e-12 relative), and the
 * segmentation compares tuning exponents where their order is clear (see tune_gt). Compiled
 * without -ffast-math and with -ffp-contract=off (no fused multiply-adds).
 *
 * Every array is float64 (or int64/uint8 where named), C-contiguous, owned by the caller.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#ifdef TN_MVEC
/* Built with -fopenmp-simd and glibc's libmvec: the loops marked "omp simd" below call its
 * vector exp and log (within 4 ulp, as accurate as torch's within rounding). */
#pragma omp declare simd notinbranch
extern double exp(double);
#pragma omp declare simd notinbranch
extern double log(double);
#endif

/* 1 where built with the vector exp and log (TN_MVEC), else 0 */
int tn_vectorized(void) {
#ifdef TN_MVEC
    return 1;
#else
    return 0;
#endif
}

typedef struct {
    int64_t nwalls;
    const double *ax, *az, *ex, *ez, *elen; /* [nwalls] start, edge, length */
    double height, xmin, zmin, xmax, zmax;  /* wall height, floor rectangle */
    double edge_tol, par_tol;
    int64_t h, c;                           /* rows, rendered columns */
    const double *xs;                       /* [c] image x of the columns */
    const double *ys;                       /* [h] image y of the rows */
    const double *norm;                     /* [h*c] |(x, y, f)| */
    const double *s_floor;                  /* [h] floor hit parameter, inf above */
    double f, hcam, max_range;
} tn_caster;

typedef struct {       /* a uniformly spaced bank (linear or log) and its read-out */
    int64_t n, k;      /* size, read-out neighbours */
    const double *bank;/* [n] (log values for log banks) */
    double step, scale;/* spacing; 1 / (2 sd^2) */
    double q;          /* exp(-2 scale step^2): the ratio of successive Gaussian ratios */
} tn_bank;

typedef struct {
    tn_caster cast;
    double fb, fb_t, sx2, sy2, eta, floor, drop, fill;
    int64_t ndir;
    const int64_t *pair; /* [2 ndir] positions of columns j0, then j0 + 1, among the rendered */
    const double *t, *cos_b; /* [ndir] */
    tn_bank dist;
} tn_stereo;

typedef struct {
    tn_caster cast;     /* all columns */
    double offset, f, floor, drop;
    const double *x, *y, *c_rot, *xy; /* [h*w] */
    const uint8_t *r_ok;               /* [h*w] */
    const double *r_safe;              /* [h*w] */
    /* eq. 9 */
    tn_bank yaw;                       /* linear bank, rad */
    const double *fy_row;              /* [h] f y of each row */
    /* eq. 10 */
    int64_t v_n, v_k;
    const double *v_tuned, *v_coords;  /* [v_n + 2 (v_k + 1)] padded log bank */
    double v_scale, v_lo, v_hi, v_g0, v_step, v_bank0, v_bank1;
    /* segmentation */
    double sx2, sy2, eta;
    /* eq. 11 */
    tn_bank speed;                     /* the magnitudes' log bank */
    int64_t sp_m;                      /* signed bank size */
    const int64_t *sp_inverse;         /* [sp_m] magnitude of each signed entry */
    const uint8_t *sp_positive;        /* [sp_m] */
    const double *sp_logabs;           /* [sp_m] */
    const uint8_t *y_nonzero;          /* [h*w] */
    const double *sign_y, *flat_r, *lterm; /* [h*w] */
    /* eq. 12 */
    int64_t ndir;
    const int64_t *j0;                 /* [ndir] left columns */
    const double *t, *cos_b;           /* [ndir] */
    const uint8_t *rb_ok;              /* [ndir*h] */
    const double *rb_safe;             /* [ndir*h] */
    tn_bank dist;
    double dist_fill;
} tn_flow;

static inline double clampd(double v, double lo, double hi) {
    /* torch.clamp: NaN stays NaN */
    return v < lo ? lo : (v > hi ? hi : v);
}

static inline double rint_even(double x) {
    /* torch.round: to nearest, ties to even (exact for |x| < 2^52 in the default mode) */
    double a = fabs(x);
    if (!(a < 0x1p52)) return x;
    return copysign((a + 0x1p52) - 0x1p52, x);
}

static inline double gauss(double z, double scale, double efloor) {
    /* layers.tuning.gauss_of_difference: exp(max(-(z^2) scale, floor)), floor = layers.tuning.exp_floor */
    double e = (z * z) * (-scale);
    return exp(e < efloor ? efloor : e);
}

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

/* depth [h*c], valid [h*c] of one pose p = (x, z, heading) */
static void render(const tn_caster *g, const double *p, double *depth, uint8_t *valid) {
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

/* torchnav.render._gt_walls: ranges [n*nb] of horizontal rays at the directions beta [nb] */
int tn_ground_truth(const tn_caster *g, int64_t n, const double *poses, int64_t nb,
                    const double *beta, double *out) {
    int seen = 0 <= g->hcam && g->hcam <= g->height;
    for (int64_t b = 0; b < n; b++) {
        const double *p = poses + 3 * b;
        for (int64_t j = 0; j < nb; j++) {
            double t = g->max_range;
            if (seen) {
                double angle = p[2] + beta[j];
                double s = cast_segments(g, p[0], p[1], sin(angle), cos(angle));
                t = s <= g->max_range ? s : g->max_range;
            }
            out[b * nb + j] = t;
        }
    }
    return 0;
}

/* ------------------------------------------------------------------ tuning */

/* The segmentation compares the tunings tx = exp(ex), ty = exp(ey) (0 where the exponent is
 * at most the floor) with each other and with eta. exp is increasing and accurate to an ulp,
 * so where the exponents differ by more than TUNE_TOL relative, their order decides and no
 * exp is taken; closer than that, the exps are compared as torch compares them. */
#define TUNE_TOL 1e-12

static inline int tune_gt(double a, double b, double efloor) { /* exp-tuning(a) > (b) */
    if (!(a > efloor)) return 0;
    if (!(b > efloor)) return 1;
    double d = a - b, tol = TUNE_TOL * (1.0 + fabs(a) + fabs(b));
    if (d > tol) return 1;
    if (d < -tol) return 0;
    return exp(a) > exp(b);
}

static inline int above(double a, double eta, double ln_eta, double efloor) {
    /* exp-tuning(a) > eta; ln_eta = log(eta) */
    if (!(a > efloor)) return 0.0 > eta;
    if (!(eta > 0)) return 1; /* exp(a) > 0 >= eta */
    double d = a - ln_eta, tol = TUNE_TOL * (1.0 + fabs(a));
    if (d > tol) return 1;
    if (d < -tol) return 0;
    return exp(a) > eta;
}

/* layers.segmentation.segment of a map m [h*w] that is 0 where not ok: ground, wall [h*w] */
static void segment(int64_t h, int64_t w, const double *m, const uint8_t *ok, double sx2,
                    double sy2, double eta, double efloor, uint8_t *ground, uint8_t *wall) {
    memset(ground, 0, (size_t)(h * w));
    memset(wall, 0, (size_t)(h * w));
    double ln_eta = eta > 0 ? log(eta) : 0.0;
    for (int64_t r = 1; r + 1 < h; r++) {
        for (int64_t c = 1; c + 1 < w; c++) {
            int usable = 1;
            for (int64_t i = -1; i <= 1 && usable; i++)
                for (int64_t j = -1; j <= 1; j++)
                    if (!ok[(r + i) * w + c + j]) { usable = 0; break; }
            if (!usable) continue;
            const double *u = m + (r - 1) * w, *mid = m + r * w, *d = m + (r + 1) * w;
            /* torch: dx = m[:, j-1] - m[:, j+1]; gx = dx[r-1] + 2 dx[r] + dx[r+1] */
            double gx = (u[c - 1] - u[c + 1]) + 2 * (mid[c - 1] - mid[c + 1]);
            gx = gx + (d[c - 1] - d[c + 1]);
            /* dy = m[r+1] - m[r-1]; gy = dy[c-1] + 2 dy[c] + dy[c+1] */
            double gy = (d[c - 1] - u[c - 1]) + 2 * (d[c] - u[c]);
            gy = gy + (d[c + 1] - u[c + 1]);
            double ex = -(gx * gx) / sx2, ey = -(gy * gy) / sy2;
            int g = above(ex, eta, ln_eta, efloor) && tune_gt(ex, ey, efloor);
            ground[r * w + c] = (uint8_t)g;
            wall[r * w + c] = (uint8_t)(!g && above(ey, eta, ln_eta, efloor));
        }
    }
}

/* curve [n] of samples (u, w) (w > 0 counts), evaluated on the window of the bank that
 * spans the inputs (torchnav.fast._Tuning.window_curve), 0 elsewhere; floor dropped. */
static void window_curve(int64_t ns, const double *u, const double *w, const tn_bank *b,
                         int64_t margin, double efloor, double drop, double *curve) {
    int64_t n = b->n;
    memset(curve, 0, (size_t)n * sizeof(double));
    double umin = INFINITY, umax = -INFINITY;
    int any = 0;
    for (int64_t i = 0; i < ns; i++) {
        if (!(w[i] > 0)) continue;
        any = 1;
        if (u[i] < umin) umin = u[i];
        if (u[i] > umax) umax = u[i];
    }
    if (!any) return;
    double lo = clampd((umin - b->bank[0]) / b->step, -1e6, 1e6);
    double hi = clampd((umax - b->bank[0]) / b->step, -1e6, 1e6);
    /* the bracket clamped into the bank, then widened by the margin (see fast.py) */
    int64_t jlo = (int64_t)clampd(floor(lo), 0.0, (double)(n - 1)) - margin;
    int64_t jhi = (int64_t)clampd(ceil(hi), 0.0, (double)(n - 1)) + margin;
    if (jlo < 0) jlo = 0;
    if (jhi > n - 1) jhi = n - 1;
    /* exp(-scale (u - b_j)^2) over j: exact at the entry nearest u, then outwards by the
     * recurrence g_{j+1} = g_j r_j, r_{j+1} = r_j q of a uniform bank (3 exps a sample
     * instead of one per entry; within 5e-12 relative of the direct evaluation). The
     * values fall outwards, so clamping each at exp(floor) is the exponent's clamp. */
    double gfloor = exp(efloor);
    for (int64_t i = 0; i < ns; i++) {
        if (!(w[i] > 0)) continue;
        double ui = u[i], wi = w[i];
        double jd = clampd(rint_even((ui - b->bank[0]) / b->step), (double)jlo, (double)jhi);
        int64_t jp = (int64_t)jd;
        double zp = ui - b->bank[jp];
        double ep = -(zp * zp) * b->scale;
        double g = exp(ep < efloor ? efloor : ep);
        curve[jp] += g * wi;
        if (jp < jhi) {
            double z1 = ui - b->bank[jp + 1];
            double r = exp(-(z1 * z1) * b->scale - ep), v = g;
            for (int64_t j = jp + 1; j <= jhi; j++) {
                v *= r;
                r *= b->q;
                curve[j] += (v > gfloor ? v : gfloor) * wi;
            }
        }
        if (jp > jlo) {
            double z1 = ui - b->bank[jp - 1];
            double r = exp(-(z1 * z1) * b->scale - ep), v = g;
            for (int64_t j = jp - 1; j >= jlo; j--) {
                v *= r;
                r *= b->q;
                curve[j] += (v > gfloor ? v : gfloor) * wi;
            }
        }
    }
    for (int64_t j = jlo; j <= jhi; j++)
        if (!(curve[j] > drop)) curve[j] = 0.0;
}

static int64_t argmax(const double *v, int64_t n) {
    int64_t best = 0;
    for (int64_t i = 1; i < n; i++)
        if (v[i] > v[best]) best = i;
    return best;
}

/* layers.tuning.tuning_readout: value (exp of the mean if log_space), fill without peak.
 * With sign (signed_tuning_readout's positive entries), the neighbours of the other sign
 * than the argmax's are left out, and the value is negated for a negative argmax. */
static double readout(const double *curve, const double *coords, int64_t n, int64_t k,
                      int log_space, double fill, double *peak_out, const uint8_t *sign) {
    int64_t idx = argmax(curve, n);
    double peak = curve[idx], total = 0.0, num = 0.0;
    for (int64_t j = -k; j <= k; j++) {
        int64_t q = idx + j;
        int64_t qc = q < 0 ? 0 : (q > n - 1 ? n - 1 : q);
        int allowed = q >= 0 && q < n && (!sign || sign[qc] == sign[idx]);
        double w = allowed ? curve[qc] : 0.0;
        total += w;
        num += w * coords[qc];
    }
    double mean = num / (total > 0 ? total : 1.0);
    int good = peak > 0 && total > 0;
    if (peak_out) *peak_out = good ? peak : 0.0;
    double value = log_space ? exp(mean) : mean;
    if (sign && !sign[idx]) value = -value;
    return good ? value : fill;
}

/* The column curves and read-outs of eq. 8 / eq. 12: ranges, mask [ndir*h] -> out [ndir] */
static void column_distances(int64_t ndir, int64_t h, const double *ranges, const uint8_t *mask,
                             const tn_bank *b, double efloor, double drop, double fill,
                             double *u, double *w, double *curve, double *out) {
    for (int64_t l = 0; l < ndir; l++) {
        int64_t count = 0, ns = 0;
        for (int64_t r = 0; r < h; r++) count += mask[l * h + r];
        double inv = 1.0 / (double)(count > 1 ? count : 1);
        for (int64_t r = 0; r < h; r++) {
            double q = ranges[l * h + r];
            if (mask[l * h + r] && isfinite(q) && q > 0) {
                u[ns] = log(q);
                w[ns] = inv;
                ns++;
            }
        }
        window_curve(ns, u, w, b, b->k + 2, efloor, drop, curve);
        out[l] = readout(curve, b->bank, b->n, b->k, 1, fill, NULL, NULL);
    }
}

/* ------------------------------------------------------------------ stereo */

int tn_stereo_distances(const tn_stereo *s, int64_t n, const double *poses, double *out) {
    const tn_caster *g = &s->cast;
    int64_t h = g->h, c = g->c, L = s->ndir, np = h * c;
    double *depth = malloc(sizeof(double) * (size_t)(2 * np + 4 * L * h + s->dist.n));
    uint8_t *bytes = malloc((size_t)(3 * np + L * h));
    if (!depth || !bytes) { free(depth); free(bytes); return 1; }
    double *disp = depth + np, *ranges = disp + np, *u = ranges + L * h, *w = u + L * h;
    double *curve = w + 2 * L * h;
    uint8_t *valid = bytes, *ground = bytes + np, *wall = bytes + 2 * np, *mask = bytes + 3 * np;
    for (int64_t b = 0; b < n; b++) {
        render(g, poses + 3 * b, depth, valid);
        for (int64_t q = 0; q < np; q++) {
            double vf = valid[q] ? 1.0 : 0.0;
            disp[q] = s->fb * (vf / (depth[q] + (1.0 - vf)));
        }
        segment(h, c, disp, valid, s->sx2, s->sy2, s->eta, s->floor, ground, wall);
        for (int64_t l = 0; l < L; l++) {
            double t = s->t[l];
            int64_t c0 = s->pair[l], c1 = s->pair[l + L];
            for (int64_t r = 0; r < h; r++) {
                double sample = (1 - t) * disp[r * c + c0] + t * disp[r * c + c1];
                int m = (wall[r * c + c0] || t >= 1) && (wall[r * c + c1] || t <= 0) && sample > 0;
                mask[l * h + r] = (uint8_t)m;
                ranges[l * h + r] = s->fb_t / ((m ? sample : 1.0) * s->cos_b[l]);
            }
        }
        column_distances(L, h, ranges, mask, &s->dist, s->floor, s->drop, s->fill, u, w, curve,
                         out + L * b);
    }
    free(depth);
    free(bytes);
    return 0;
}

/* ------------------------------------------------------------------ flow */

static double yaw_estimate(const tn_flow *s, int64_t h, int64_t w, const uint8_t *valid,
                           double om, double *curve, int64_t *n_row /* scratch [h] */) {
    const tn_bank *b = &s->yaw;
    int64_t nk = b->n, k = b->k, total = 0;
    int64_t width = nk < 2 * k + 5 ? nk : 2 * k + 5;
    double jd = clampd(rint_even((om - b->bank[0]) / b->step), -1e6, 1e6);
    int64_t start = (int64_t)jd - (k + 2);
    if (start < 0) start = 0;
    if (start > nk - width) start = nk - width;
    for (int64_t r = 0; r < h; r++) {
        int64_t cnt = 0;
        for (int64_t c = 0; c < w; c++) cnt += valid[r * w + c];
        n_row[r] = cnt;
        total += cnt;
    }
    double denom = (double)(total > 1 ? total : 1);
    memset(curve, 0, sizeof(double) * (size_t)nk);
    for (int64_t i = 0; i < width; i++) {
        double bk = b->bank[start + i], part = 0.0;
        for (int64_t r = 0; r < h; r++) {
            double a = s->fy_row[r] * om;
            part += gauss(a - s->fy_row[r] * bk, b->scale, s->floor) * ((double)n_row[r] / denom);
        }
        curve[start + i] = part > s->drop ? part : 0.0;
    }
    return readout(curve, b->bank, nk, k, 0, 0.0, NULL, NULL);
}

/* The |V| map of eq. 10 for one frame, mag [np] (0 where not ok), and the translational
 * flow's magnitude tnorm [np]: layers.tuning.gaussian_readout(|(xt, yt)| / |(x, y)|, bank,
 * s_V, k, log_space=True, fast=True) as torchnav.fast.FlowFast._reciprocal_depth computes
 * it, in passes over the pixels so that the exps and logs run as vector calls (work:
 * np (2 k + 2) doubles, pos: np). */
static void reciprocal_depth_map(const tn_flow *s, int64_t np, const double *xt,
                                 const double *yt, const uint8_t *ok, double *tnorm,
                                 double *mag, double *work, int64_t *pos) {
    int64_t k = s->v_k, nw = 2 * k;
    double *ratio = work, *u = work + np, *e = work + 2 * np;
    const double tiny = 2.2250738585072014e-308, big = 1.7976931348623157e308;
    const double *restrict r_safe = s->r_safe;
    /* tnorm = |(xt, yt)| (torch.hypot) for this and the later stages: sqrt of the sum of
     * squares (within an ulp of hypot), hypot itself where the squares leave the safe range */
#pragma omp simd
    for (int64_t q = 0; q < np; q++) tnorm[q] = sqrt(xt[q] * xt[q] + yt[q] * yt[q]);
    for (int64_t q = 0; q < np; q++) {
        double t2 = xt[q] * xt[q] + yt[q] * yt[q];
        if (!(t2 >= 0x1p-1000 && t2 <= 0x1p1000) && (xt[q] != 0 || yt[q] != 0))
            tnorm[q] = hypot(xt[q], yt[q]);
    }
#pragma omp simd
    for (int64_t q = 0; q < np; q++) {
        double v = tnorm[q] / r_safe[q];
        ratio[q] = ok[q] ? v : 1.0;
    }
#pragma omp simd
    for (int64_t q = 0; q < np; q++) u[q] = log(clampd(ratio[q], tiny, big));
    for (int64_t q = 0; q < np; q++) {
        double uq = clampd(u[q], s->v_lo, s->v_hi);
        int64_t centre = (int64_t)clampd(rint_even((uq - s->v_g0) / s->v_step), 0.0,
                                         (double)(s->v_n - 1));
        const double *tuned = s->v_tuned + centre;
        double lr[3];
        for (int64_t i = 0; i < 3; i++) {
            double z = uq - tuned[k + i];
            lr[i] = -(z * z) * s->v_scale;
        }
        int64_t idx = k;
        if (lr[1] > lr[0]) idx = k + 1;
        if (lr[2] > lr[idx - k]) idx = k + 2;
        double best = lr[idx - k];
        double *eq = e + q * nw;
        for (int64_t j = -k, i = 0; j <= k; j++) {
            if (j == 0) continue;
            double z = uq - tuned[idx + j];
            double x = -(z * z) * s->v_scale - best;
            eq[i++] = x < s->floor ? s->floor : x;
        }
        pos[q] = centre + idx;
    }
#pragma omp simd
    for (int64_t i = 0; i < np * nw; i++) e[i] = exp(e[i]);
    for (int64_t q = 0; q < np; q++) {
        const double *coords = s->v_coords + pos[q], *eq = e + q * nw;
        double num = 0.0, den = 0.0;
        for (int64_t j = -k, i = 0; j <= k; j++) {
            double wt = j == 0 ? 1.0 : eq[i++]; /* exp(0) = 1 */
            num += wt * coords[j];
            den += wt;
        }
        u[q] = num / den;
    }
#pragma omp simd
    for (int64_t q = 0; q < np; q++) mag[q] = exp(u[q]);
    for (int64_t q = 0; q < np; q++) {
        if (!ok[q]) mag[q] = 0.0;
        else if (ratio[q] <= 0) mag[q] = s->v_bank0;
        else if (isinf(ratio[q]) && ratio[q] > 0) mag[q] = s->v_bank1;
    }
}

int tn_flow_distances(const tn_flow *s, int64_t n, const double *poses, const double *vz,
                      const double *om_in, double *out) {
    const tn_caster *g = &s->cast;
    int64_t h = g->h, w = g->c, np = h * w, L = s->ndir;
    int64_t nd = s->dist.n > s->speed.n ? s->dist.n : s->speed.n;
    size_t nf = (size_t)(9 * np + 3 * L * h + s->yaw.n + 2 * s->speed.n + s->sp_m + nd);
    double *depth = malloc(sizeof(double) * nf);
    uint8_t *bytes = malloc((size_t)(4 * np + L * h));
    double *work = malloc(sizeof(double) * (size_t)(np * (2 * s->v_k + 2)));
    int64_t *pos = malloc(sizeof(int64_t) * (size_t)np);
    if (!depth || !bytes || !work || !pos) {
        free(depth); free(bytes); free(work); free(pos);
        return 1;
    }
    double *xt = depth + np, *yt = xt + np, *tnorm = yt + np, *mag = tnorm + np;
    double *pu = mag + np, *pw = pu + np, *nu = pw + np, *nw = nu + np; /* eq. 11's samples */
    double *ranges = nw + np, *du = ranges + L * h, *dw = du + L * h;   /* eq. 12's */
    double *yaw_curve = dw + L * h, *acc = yaw_curve + s->yaw.n;
    double *curve = acc + 2 * s->speed.n, *dcurve = curve + s->sp_m;
    uint8_t *valid = bytes, *ok = bytes + np, *ground = bytes + 2 * np, *wall = bytes + 3 * np;
    uint8_t *mask = bytes + 4 * np;
    double f = s->f;
    for (int64_t b = 0; b < n; b++) {
        double om = om_in[b];
        render(g, poses + 3 * b, depth, valid);
        double om_e = yaw_estimate(s, h, w, valid, om, yaw_curve, pos); /* pos: scratch */
        double vscale = vz[b] - s->offset * om;
        const double *restrict x = s->x, *restrict y = s->y, *restrict c_rot = s->c_rot;
        const double *restrict xy = s->xy;
        const uint8_t *restrict r_ok = s->r_ok;
#pragma omp simd
        for (int64_t q = 0; q < np; q++) {
            double vf = valid[q] ? 1.0 : 0.0;
            double big_v = vscale * (vf / (depth[q] + (1.0 - vf)));
            int okq = valid[q] & r_ok[q];
            double okf = okq ? 1.0 : 0.0;
            ok[q] = (uint8_t)okq;
            xt[q] = ((big_v * x[q] - (om * c_rot[q]) / f) - ((-om_e) * c_rot[q]) / f) * okf;
            yt[q] = ((big_v * y[q] - ((om * x[q]) * y[q]) / f) - ((-om_e) * xy[q]) / f) * okf;
        }
        reciprocal_depth_map(s, np, xt, yt, ok, tnorm, mag, work, pos);
        segment(h, w, mag, ok, s->sx2, s->sy2, s->eta, s->floor, ground, wall);
        /* eq. 11: the signed speed curve from the ground pixels, positive-cos samples in
         * (pu, pw), negative ones in (nu, nw), each in pixel order */
        int64_t count = 0;
        for (int64_t q = 0; q < np; q++) count += ground[q] && s->y_nonzero[q];
        double cden = (double)(count > 1 ? count : 1);
        int64_t npos = 0, nneg = 0;
        for (int64_t q = 0; q < np; q++) {
            if (!(ground[q] && s->y_nonzero[q])) continue;
            double x_t = xt[q], y_t = yt[q], t_norm = tnorm[q];
            int moving = t_norm > 0;
            double t_safe = moving ? t_norm : 1.0;
            double cs = s->sign_y[q] * (x_t * s->x[q] + y_t * s->y[q]);
            cs = moving ? cs / (t_safe * s->flat_r[q]) : 0.0;
            double uu = log(t_safe) - s->lterm[q];
            double ww = fabs(cs) / cden;
            if (cs < 0) {
                nu[nneg] = uu;
                nw[nneg++] = ww;
            } else {
                pu[npos] = uu;
                pw[npos++] = ww;
            }
        }
        window_curve(npos, pu, pw, &s->speed, s->speed.k + 2, s->floor, s->drop, acc);
        window_curve(nneg, nu, nw, &s->speed, s->speed.k + 2, s->floor, s->drop,
                     acc + s->speed.n);
        for (int64_t j = 0; j < s->sp_m; j++)
            curve[j] = acc[s->sp_inverse[j] + (s->sp_positive[j] ? 0 : s->speed.n)];
        /* layers.tuning.signed_tuning_readout (the drop of the floor is already applied) */
        double conf;
        double vt = readout(curve, s->sp_logabs, s->sp_m, s->speed.k, 1, 0.0, &conf,
                            s->sp_positive);
        int defined = conf > 0 && isfinite(vt);
        /* eq. 12 */
        double speed = defined ? fabs(vt) : 1.0;
        for (int64_t l = 0; l < L; l++) {
            double t = s->t[l];
            int64_t c0 = s->j0[l], c1 = c0 + 1;
            for (int64_t r = 0; r < h; r++) {
                int64_t q0 = r * w + c0, q1 = r * w + c1;
                double t_col = (1 - t) * tnorm[q0] + t * tnorm[q1];
                int mk = (wall[q0] || t >= 1) && (wall[q1] || t <= 0) && s->rb_ok[l * h + r] && defined;
                int moving = t_col > 0;
                double den = (moving ? t_col : 1.0) * s->cos_b[l];
                mask[l * h + r] = (uint8_t)mk;
                ranges[l * h + r] = moving ? (speed * s->rb_safe[l * h + r]) / den : INFINITY;
            }
        }
        column_distances(L, h, ranges, mask, &s->dist, s->floor, s->drop, s->dist_fill, du, dw,
                         dcurve, out + L * b);
    }
    free(depth);
    free(bytes);
    free(work);
    free(pos);
    return 0;
}
