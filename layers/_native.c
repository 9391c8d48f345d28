/* The native backend (layers.native): one function per equation, one composition per
 * pipeline, the distance-only torch pipelines' arithmetic in their order, a frame at a time,
 * reading the plan (_native.h). A distance differs from torch's by rounding only: exp, log,
 * hypot, the window recurrence (5e-12 relative), tune_gt. No -ffast-math, no FMA. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "_native.h"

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

static inline double clampd(double v, double lo, double hi) { /* torch.clamp: NaN stays */
    return v < lo ? lo : (v > hi ? hi : v);
}

static inline double rint_even(double x) {
    /* torch.round: to nearest, ties to even (exact for |x| < 2^52 in the default mode) */
    double a = fabs(x);
    if (!(a < 0x1p52)) return x;
    return copysign((a + 0x1p52) - 0x1p52, x);
}

/* The Gaussian tuning of every model (layers.tuning.log_gaussian): the exponent -z^2 scale,
 * scale = 1 / (2 sigma^2); with divide, -z^2 / scale, scale = 2 sigma^2 (eqs. 5-6) */
static inline double log_gauss(double z, double scale, int divide) {
    double sq = z * z;
    return divide ? -sq / scale : sq * (-scale);
}

static inline double gauss(double z, double scale, double efloor) { /* tuning.gaussian */
    double e = log_gauss(z, scale, 0);
    return exp(e < efloor ? efloor : e);
}

/* The segmentation compares tx = exp(ex), ty = exp(ey) (0 at or below the floor) with each
 * other and eta: exp is increasing, so exponents more than TUNE_TOL apart (relative) decide
 * by their order without an exp; closer ones compare the exps as torch does. */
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
            double ex = log_gauss(gx, sx2, 1), ey = log_gauss(gy, sy2, 1);
            int g = above(ex, eta, ln_eta, efloor) && tune_gt(ex, ey, efloor);
            ground[r * w + c] = (uint8_t)g;
            wall[r * w + c] = (uint8_t)(!g && above(ey, eta, ln_eta, efloor));
        }
    }
}

/* curve [n] of samples (u, w) (w > 0 counts), evaluated on the window of the bank that
 * spans the inputs (layers.tuning.window_curve), 0 elsewhere; floor dropped. */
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
    /* the bracket clamped into the bank, widened by the margin (layers.tuning.window_curve) */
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
        double ep = log_gauss(ui - b->bank[jp], b->scale, 0);
        double g = exp(ep < efloor ? efloor : ep);
        curve[jp] += g * wi;
        if (jp < jhi) {
            double r = exp(log_gauss(ui - b->bank[jp + 1], b->scale, 0) - ep), v = g;
            for (int64_t j = jp + 1; j <= jhi; j++) {
                v *= r;
                r *= b->q;
                curve[j] += (v > gfloor ? v : gfloor) * wi;
            }
        }
        if (jp > jlo) {
            double r = exp(log_gauss(ui - b->bank[jp - 1], b->scale, 0) - ep), v = g;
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

/* layers.tuning.readout: value (exp of the mean if log_space), fill without peak; with sign
 * (signed_readout's bank > 0) only the argmax's sign is averaged, negated if negative. */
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

/* eq. R4 (layers.reliability.log_spread): the unbiased variance of u [n], 0 for n < 2 */
static double log_spread(int64_t n, const double *u) {
    if (n < 2) return 0.0;
    double sum = 0.0, dev = 0.0;
    for (int64_t i = 0; i < n; i++) sum += u[i];
    double mean = sum / (double)n;
    for (int64_t i = 0; i < n; i++) dev += (u[i] - mean) * (u[i] - mean);
    return dev / (double)(n - 1);
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* the median of sorted v [n] (n >= 1): the mean of the two middle values for an even n,
 * as torch.nanquantile(0.5) */
static double median_sorted(int64_t n, const double *v) {
    double lo = v[(n - 1) / 2], hi = v[n / 2];
    return lo + 0.5 * (hi - lo);
}

/* eq. R1 (layers.reliability.robust_spread): (MAD_TO_SD MAD)^2 n / (n - 1) of u [n] (0 for
 * n < 2), the MAD the median of |u - median|, scratch [n] */
static double robust_spread(int64_t n, const double *u, double *scratch) {
    if (n < 2) return 0.0;
    memcpy(scratch, u, sizeof(double) * (size_t)n);
    qsort(scratch, (size_t)n, sizeof(double), cmp_double);
    double med = median_sorted(n, scratch);
    for (int64_t i = 0; i < n; i++) scratch[i] = fabs(u[i] - med);
    qsort(scratch, (size_t)n, sizeof(double), cmp_double);
    double sd = 1.4826 * median_sorted(n, scratch);
    return sd * sd * (double)n / (double)(n - 1);
}

/* The column curves and read-outs of eq. 8 / eq. 12: ranges, mask [ndir*h] -> out [ndir];
 * var (or NULL) [ndir]: eqs. R1-R2 (layers.reliability.reading_variance, the bank's
 * resolution step^2 / 12 included), with counts [ndir] (u's and w's room: h each at least) */
static void column_distances(int64_t ndir, int64_t h, const double *ranges, const uint8_t *mask,
                             const tn_bank *b, double efloor, double drop, double fill,
                             double *u, double *w, double *curve, double *out, double *conf,
                             double *var, double *counts) {
    double pool = 0.0, dof = 0.0;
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
        out[l] = readout(curve, b->bank, b->n, b->k, 1, fill, conf ? conf + l : NULL, NULL);
        if (var) {
            var[l] = robust_spread(ns, u, w);
            counts[l] = (double)ns;
            if (ns >= 2) { pool += var[l] * (double)(ns - 1); dof += (double)(ns - 1); }
        }
    }
    if (!var) return;
    pool = pool / (dof > 1 ? dof : 1);
    for (int64_t l = 0; l < ndir; l++) {
        double d = counts[l] > 1 ? counts[l] - 1 : 0;
        var[l] = (var[l] * d + pool) / (d + 1) / (counts[l] > 1 ? counts[l] : 1)
                 + b->step * b->step / 12;
    }
}

/* eq. R3 (layers.reliability.resolution): the smallest positive difference of the crop's
 * positive disparities at the direction columns (0: none), scratch [2 ndir h] */
static double resolution(const tn_stereo *s, const double *clean, double *scratch) {
    int64_t h = s->h, c = s->c, L = s->ndir, m = 0;
    for (int64_t k = 0; k < 2 * L; k++)
        for (int64_t r = 0; r < h; r++) {
            double v = clean[r * c + s->pair[k]];
            if (v > 0 && isfinite(v)) scratch[m++] = v;
        }
    qsort(scratch, (size_t)m, sizeof(double), cmp_double);
    double best = INFINITY;
    for (int64_t i = 1; i < m; i++) {
        double d = scratch[i] - scratch[i - 1];
        if (d > 0 && d < best) best = d;
    }
    return isfinite(best) ? best : 0.0;
}

/* eq. 8 (layers.stereo.stereo_ranges): the ranges f b / (d cos beta) at the direction
 * columns of the crop's disparity, and which count, mask, ranges [ndir*h] */
static void stereo_ranges(const tn_stereo *s, const double *clean, const uint8_t *wall,
                          uint8_t *mask, double *ranges) {
    int64_t h = s->h, c = s->c, L = s->ndir;
    for (int64_t l = 0; l < L; l++) {
        double t = s->t[l];
        int64_t c0 = s->pair[l], c1 = s->pair[l + L];
        for (int64_t r = 0; r < h; r++) {
            double sample = (1 - t) * clean[r * c + c0] + t * clean[r * c + c1];
            int m = (wall[r * c + c0] || t >= 1) && (wall[r * c + c1] || t <= 0) && sample > 0;
            mask[l * h + r] = (uint8_t)m;
            ranges[l * h + r] = s->fb / ((m ? sample : 1.0) * s->cos_b[l]);
        }
    }
}

/* The stereo pipeline (layers.perception.stereo_pipeline, distances only): disparity and
 * validity of the crop [n][h*c] -> out, conf (or NULL), var (or NULL: eqs. R1-R3) [n][ndir] */
int tn_stereo_distances(const tn_stereo *s, int64_t n, const double *disp, const uint8_t *valid,
                        double *out, double *conf, double *var) {
    int64_t h = s->h, c = s->c, L = s->ndir, np = h * c;
    double *clean = malloc(sizeof(double) * (size_t)(np + 6 * L * h + s->dist.n + L));
    uint8_t *bytes = malloc((size_t)(3 * np + L * h));
    if (!clean || !bytes) { free(clean); free(bytes); return 1; }
    double *ranges = clean + np, *u = ranges + L * h, *w = u + L * h;
    double *curve = w + 2 * L * h, *counts = curve + s->dist.n, *scratch = counts + L;
    uint8_t *ok = bytes, *ground = bytes + np, *wall = bytes + 2 * np, *mask = bytes + 3 * np;
    for (int64_t b = 0; b < n; b++) {
        const double *d = disp + b * np;
        const uint8_t *v = valid + b * np;
        for (int64_t q = 0; q < np; q++) {
            int okq = v[q] && isfinite(d[q]);
            ok[q] = (uint8_t)okq;
            clean[q] = okq ? d[q] : 0.0;
        }
        segment(h, c, clean, ok, s->sx2, s->sy2, s->eta, s->floor, ground, wall);
        stereo_ranges(s, clean, wall, mask, ranges);
        double *vb = var ? var + L * b : NULL;
        column_distances(L, h, ranges, mask, &s->dist, s->floor, s->drop, s->fill, u, w, curve,
                         out + L * b, conf ? conf + L * b : NULL, vb, counts);
        if (!vb) continue;
        double delta = resolution(s, clean, scratch);
        for (int64_t l = 0; l < L; l++) { /* eq. R3 */
            double dd = out[L * b + l] * s->cos_b[l] / s->fb, t = s->t[l];
            double mix = (1 - t) * (1 - t) + t * t;
            vb[l] += mix * (delta * delta / 12 * dd * dd);
        }
    }
    free(clean); free(bytes);
    return 0;
}

/* eq. 9 by rows (layers.flow._yaw_by_rows): for eq. 3's flow of yaw rate om the
 * residual is f y om on every valid pixel of a row */
static double yaw_by_rows(const tn_flow *s, const uint8_t *ok, double om, double *curve,
                          int64_t *n_row /* scratch [h] */) {
    const tn_bank *b = &s->yaw;
    int64_t h = s->h, w = s->w, nk = b->n, k = b->k, total = 0;
    int64_t width = nk < 2 * k + 5 ? nk : 2 * k + 5;
    double jd = clampd(rint_even((om - b->bank[0]) / b->step), -1e6, 1e6);
    int64_t start = (int64_t)jd - (k + 2);
    if (start < 0) start = 0;
    if (start > nk - width) start = nk - width;
    for (int64_t r = 0; r < h; r++) {
        int64_t cnt = 0;
        for (int64_t c = 0; c < w; c++) cnt += ok[r * w + c];
        n_row[r] = cnt;
        total += cnt;
    }
    double denom = (double)(total > 1 ? total : 1);
    memset(curve, 0, sizeof(double) * (size_t)nk);
    for (int64_t i = 0; i < width; i++) {
        double bk = b->bank[start + i], part = 0.0;
        for (int64_t r = 0; r < h; r++) {
            double fy = s->fy[r * w];
            double a = fy * om;
            part += gauss(a - fy * bk, b->scale, s->floor) * ((double)n_row[r] / denom);
        }
        curve[start + i] = part > s->drop ? part : 0.0;
    }
    return readout(curve, b->bank, nk, k, 0, 0.0, NULL, NULL);
}

/* eq. 9 over every valid pixel (layers.flow.yaw_curve_kernel): the residual
 * u_k = a - f y omega_k of each pixel (a = ydot x - xdot y) tuned for every bank entry k and
 * averaged. Along the uniform bank u falls by d = f y step an entry, so g_k = exp(-scale u_k^2)
 * follows g_{k+1} = g_k r_k, r_{k+1} = r_k exp(-2 scale d^2): exact exponentials at every
 * YAW_ANCHOR-th entry, the recurrence between, vectorised over the pixels (within about
 * 1e-13 relative of the direct evaluation; 15 exps a pixel instead of the bank's 101). A
 * pixel whose anchor lies below the normal range, where the recurrence would start from a
 * rounded value, is evaluated directly in that block (work: [5 np], low: [np]). */
#define YAW_ANCHOR 16
#define EXP_NORMAL (-708.0) /* exp of at least this is a normal double */
static double yaw_full(const tn_flow *s, const double *fx, const double *fy_flow,
                       const uint8_t *ok, double *curve, double *work, int64_t *low) {
    const tn_bank *b = &s->yaw;
    int64_t np = s->h * s->w, nk = b->n, total = 0;
    double *restrict a = work, *restrict g = a + np, *restrict r = g + np;
    double *restrict qv = r + np, *restrict wb = qv + np;
    const double *restrict fyg = s->fy;
    for (int64_t i = 0; i < np; i++) {
        total += ok[i];
        a[i] = ok[i] ? fy_flow[i] * s->x[i] - fx[i] * s->y[i] : 0.0;
    }
    double inv = 1.0 / (double)(total > 1 ? total : 1), gfloor = exp(s->floor);
#pragma omp simd
    for (int64_t i = 0; i < np; i++) {
        double d = fyg[i] * b->step;
        qv[i] = exp(-2.0 * b->scale * d * d);
    }
    for (int64_t j0 = 0; j0 < nk; j0 += YAW_ANCHOR) {
        int64_t j1 = j0 + YAW_ANCHOR < nk ? j0 + YAW_ANCHOR : nk, nlow = 0;
        double om0 = b->bank[j0], om1 = b->bank[j0 + 1 < nk ? j0 + 1 : j0];
#pragma omp simd
        for (int64_t i = 0; i < np; i++) {
            double u0 = a[i] - fyg[i] * om0, u1 = a[i] - fyg[i] * om1;
            double e0 = log_gauss(u0, b->scale, 0);
            wb[i] = e0;
            g[i] = exp(e0 < EXP_NORMAL ? EXP_NORMAL : e0);
            r[i] = exp(b->scale * (u0 - u1) * (u0 + u1)); /* exp(e_1 - e_0) */
        }
        for (int64_t i = 0; i < np; i++) {
            int below = !(wb[i] >= EXP_NORMAL);
            if (ok[i] && below) low[nlow++] = i;
            if (!ok[i] || below) g[i] = r[i] = 0.0;
            wb[i] = ok[i] && !below ? inv : 0.0;
        }
        for (int64_t j = j0; j < j1; j++) {
            double part = 0.0;
#pragma omp simd reduction(+ : part)
            for (int64_t i = 0; i < np; i++) {
                double v = g[i];
                part += (v > gfloor ? v : gfloor) * wb[i];
                g[i] = v * r[i];
                r[i] *= qv[i];
            }
            for (int64_t t = 0; t < nlow; t++) {
                int64_t i = low[t];
                part += gauss(a[i] - fyg[i] * b->bank[j], b->scale, s->floor) * inv;
            }
            curve[j] = part > s->drop ? part : 0.0;
        }
    }
    return readout(curve, b->bank, nk, b->k, 0, 0.0, NULL, NULL);
}

/* eq. 10's |V| map of one frame, mag [np] (0 where not ok), and tnorm [np] = |(xt, yt)|:
 * layers.tuning.per_element_readout's windowed read-out, in passes over the pixels so that
 * exp and log run as vector calls (work: np (2 k + 2) doubles, pos: np). */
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
        for (int64_t i = 0; i < 3; i++) lr[i] = log_gauss(uq - tuned[k + i], s->v_scale, 0);
        int64_t idx = k;
        if (lr[1] > lr[0]) idx = k + 1;
        if (lr[2] > lr[idx - k]) idx = k + 2;
        double best = lr[idx - k];
        double *eq = e + q * nw;
        for (int64_t j = -k, i = 0; j <= k; j++) {
            if (j == 0) continue;
            double x = log_gauss(uq - tuned[idx + j], s->v_scale, 0) - best;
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

/* eq. 3's rotation removed (layers.flow.rotational_flow_kernel): the translational flow
 * xt, yt [np] of the yaw rate om, 0 where not ok = ok0 & |(x, y)| > 0 */
static void translational_flow(const tn_flow *s, const double *fx, const double *fyv,
                               const uint8_t *ok0, double om, double *xt, double *yt,
                               uint8_t *ok) {
    const double *restrict c_rot = s->c_rot, *restrict xy = s->xy;
    const uint8_t *restrict r_ok = s->r_ok;
    double f = s->f;
    int64_t np = s->h * s->w;
#pragma omp simd
    for (int64_t q = 0; q < np; q++) {
        int okq = ok0[q] & r_ok[q];
        double okf = okq ? 1.0 : 0.0;
        ok[q] = (uint8_t)okq;
        xt[q] = (fx[q] - ((-om) * c_rot[q]) / f) * okf;
        yt[q] = (fyv[q] - ((-om) * xy[q]) / f) * okf;
    }
}

/* eq. 11 (layers.flow.translational_speed_kernel, windowed): the signed speed curve [sp_m]
 * from the ground pixels, positive-cos samples in (pu, pw), negative ones in (nu, nw), each
 * in pixel order (scratch [np] each, acc [2 speed.n]); returns vt, its confidence in conf */
static double speed(const tn_flow *s, const double *xt, const double *yt, const double *tnorm,
                    const uint8_t *ground, double *pu, double *pw, double *nu, double *nw,
                    double *acc, double *curve, double *conf) {
    int64_t np = s->h * s->w;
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
        cs = moving ? cs / (t_safe * s->r_safe[q]) : 0.0;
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
    /* layers.tuning.signed_readout (the drop of the floor is already applied) */
    return readout(curve, s->sp_logabs, s->sp_m, s->speed.k, 1, 0.0, conf, s->sp_positive);
}

/* eq. 12 (layers.flow._flow_ranges): mask, ranges [ndir*h] |vt| |(x, y)| / (|t| cos beta)
 * at the direction columns (inf without translational flow); speed = |vt| where defined */
static void flow_ranges(const tn_flow *s, const double *tnorm, const uint8_t *wall,
                        int defined, double speed, uint8_t *mask, double *ranges) {
    int64_t h = s->h, w = s->w;
    for (int64_t l = 0; l < s->ndir; l++) {
        double t = s->t[l];
        int64_t c0 = s->j0[l], c1 = c0 + 1;
        for (int64_t r = 0; r < h; r++) {
            int64_t q0 = r * w + c0, q1 = r * w + c1;
            double t_col = (1 - t) * tnorm[q0] + t * tnorm[q1];
            int mk = (wall[q0] || t >= 1) && (wall[q1] || t <= 0) && s->rb_ok[l * h + r]
                     && defined;
            int moving = t_col > 0;
            double den = (moving ? t_col : 1.0) * s->cos_b[l];
            mask[l * h + r] = (uint8_t)mk;
            ranges[l * h + r] = moving ? (speed * s->rb_safe[l * h + r]) / den : INFINITY;
        }
    }
}

/* eq. R4 of eq. 11's moving ground samples (layers.flow.translational_speed_kernel), the
 * speed bank's resolution included, scratch [np] */
static double speed_variance(const tn_flow *s, const double *tnorm, const uint8_t *ground,
                             double *scratch) {
    int64_t np = s->h * s->w, m = 0;
    for (int64_t q = 0; q < np; q++)
        if (ground[q] && s->y_nonzero[q] && tnorm[q] > 0) scratch[m++] = log(tnorm[q]) - s->lterm[q];
    return log_spread(m, scratch) / (double)(m > 1 ? m : 1)
           + s->speed.step * s->speed.step / 12;
}

/* eq. R5 (layers.reliability.scale_variance): (log(|vt| / |known|))^2, 0 where undefined */
static double scale_variance(double vt, double known) {
    double a = fabs(vt), k = fabs(known);
    if (!(isfinite(a) && isfinite(k) && a > 0 && k > 0)) return 0.0;
    double q = log(a / k);
    return q * q;
}

/* layers.flow._no_ground: without vt, a column with a wall sample that has translational
 * flow reads the floor's visibility limit at its lowest such sample, out [ndir] */
static void visibility_bound(const tn_flow *s, const double *tnorm, const uint8_t *wall,
                             double scale, double *out) {
    int64_t h = s->h, w = s->w;
    for (int64_t l = 0; l < s->ndir; l++) {
        double t = s->t[l];
        for (int64_t r = h - 1; r >= 0; r--) {
            int64_t q0 = r * w + s->j0[l], q1 = q0 + 1;
            double t_col = (1 - t) * tnorm[q0] + t * tnorm[q1];
            if ((wall[q0] || t >= 1) && (wall[q1] || t <= 0) && s->rb_ok[l * h + r]
                && t_col > 0) {
                if (isfinite(s->bound[l * h + r])) out[l] = s->bound[l * h + r] * scale;
                break;
            }
        }
    }
}

/* eqs. G4, G5 (layers.calibration.height_ratio): the running h / hcam after a frame with
 * speed vt (defined or not), the known motion's vt `known` and the estimate before, prev
 * (NAN: unknown, none) */
static double height_ratio(double vt, int defined, double known, double prev, double rate) {
    if (!(defined && isfinite(known) && known != 0.0 && vt != 0.0 && (known > 0) == (vt > 0)))
        return prev;
    double q = log(fabs(known) / fabs(vt));
    if (isnan(prev)) return exp(q);
    double lp = log(prev);
    return exp(lp + rate * (q - lp));
}

/* The flow pipeline (layers.perception.flow_pipeline, distances only): flow [n][2][h*w],
 * validity [n][h*w] -> out, conf_out (or NULL; 0 for a bound), var_out (or NULL: eqs. R1,
 * R2, R4, R5) [n][ndir]; omega_rows [n] (or NULL): eq. 3's analytic yaw rate, for eq. 9 by
 * rows; known_vt [n] (or NULL: unknown), read with s->calibrate or var_out, and with
 * s->calibrate previous [n] (or NULL: none) -> ratio_out [n] (or NULL) */
int tn_flow_distances(const tn_flow *s, int64_t n, const double *flow, const uint8_t *valid,
                      const double *omega_rows, const double *known_vt, const double *previous,
                      double *out, double *conf_out, double *var_out, double *ratio_out) {
    int64_t h = s->h, w = s->w, np = h * w, L = s->ndir;
    int64_t nd = s->dist.n > s->speed.n ? s->dist.n : s->speed.n;
    size_t nf = (size_t)(10 * np + 3 * L * h + s->yaw.n + 2 * s->speed.n + s->sp_m + nd + L);
    double *fx = malloc(sizeof(double) * nf);
    uint8_t *bytes = malloc((size_t)(5 * np + L * h));
    double *work = malloc(sizeof(double) * (size_t)(np * (2 * s->v_k + 2)));
    int64_t *pos = malloc(sizeof(int64_t) * (size_t)np);
    if (!fx || !bytes || !work || !pos) {
        free(fx); free(bytes); free(work); free(pos);
        return 1;
    }
    double *fyv = fx + np, *xt = fyv + np, *yt = xt + np, *tnorm = yt + np, *mag = tnorm + np;
    double *pu = mag + np, *pw = pu + np, *nu = pw + np, *nw = nu + np; /* eq. 11's samples */
    double *ranges = nw + np, *du = ranges + L * h, *dw = du + L * h;   /* eq. 12's */
    double *yaw_curve = dw + L * h, *acc = yaw_curve + s->yaw.n;
    double *curve = acc + 2 * s->speed.n, *dcurve = curve + s->sp_m, *counts = dcurve + nd;
    uint8_t *ok0 = bytes, *ok = bytes + np, *ground = bytes + 2 * np, *wall = bytes + 3 * np;
    uint8_t *mask = bytes + 5 * np;
    for (int64_t b = 0; b < n; b++) {
        const double *in_x = flow + 2 * b * np, *in_y = in_x + np;
        const uint8_t *v = valid + b * np;
        for (int64_t q = 0; q < np; q++) {
            int okq = v[q] && isfinite(in_x[q]) && isfinite(in_y[q]);
            ok0[q] = (uint8_t)okq;
            fx[q] = okq ? in_x[q] : 0.0;
            fyv[q] = okq ? in_y[q] : 0.0;
        }
        double om_e = omega_rows ? yaw_by_rows(s, ok0, omega_rows[b], yaw_curve, pos)
                                 : yaw_full(s, fx, fyv, ok0, yaw_curve, xt, pos);
        translational_flow(s, fx, fyv, ok0, om_e, xt, yt, ok);
        reciprocal_depth_map(s, np, xt, yt, ok, tnorm, mag, work, pos);
        segment(h, w, mag, ok, s->sx2, s->sy2, s->eta, s->floor, ground, wall);
        double conf;
        double vt = speed(s, xt, yt, tnorm, ground, pu, pw, nu, nw, acc, curve, &conf);
        int defined = conf > 0 && isfinite(vt);
        double scale = 1.0;
        if (s->calibrate) {
            double r = height_ratio(vt, defined, known_vt ? known_vt[b] : NAN,
                                    previous ? previous[b] : NAN, s->cal_rate);
            if (ratio_out) ratio_out[b] = r;
            if (!isnan(r)) scale = r;
        }
        flow_ranges(s, tnorm, wall, defined, defined ? fabs(vt * scale) : 1.0, mask, ranges);
        double *vb = var_out ? var_out + L * b : NULL;
        column_distances(L, h, ranges, mask, &s->dist, s->floor, s->drop, s->dist_fill, du, dw,
                         dcurve, out + L * b, conf_out ? conf_out + L * b : NULL, vb, counts);
        if (!defined && s->no_ground) visibility_bound(s, tnorm, wall, scale, out + L * b);
        if (!vb) continue;
        double shared = speed_variance(s, tnorm, ground, pu)
                        + scale_variance(vt * scale, known_vt ? known_vt[b] : NAN);
        for (int64_t l = 0; l < L; l++) vb[l] += shared; /* eqs. R4, R5 */
    }
    free(fx); free(bytes); free(work); free(pos);
    return 0;
}
