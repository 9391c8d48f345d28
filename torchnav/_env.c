/* The navigation environment's step in C (torchnav.envs.navigation.NavigationEnv.step where
 * the camera turns in place): torchnav.kinematics' advance, the straight move's collision
 * test (straight_collides, _hits), the rewards and counters of the step, the ground truth
 * at the new poses (tn_ground_truth of _render.c) and the state index (state_index). Each
 * expression is the torch path's, in its order of operations (compiled without fused
 * multiply-adds), so the poses, collisions, rewards and states are the torch path's bit for
 * bit: the sines and cosines of the headings come from the caller (torch's own), and the
 * rest is exact arithmetic, fmod and comparisons. The layout is _render.h's.
 */
#include <math.h>
#include <stdint.h>

#include "_render.h"

static inline double cross(double u0, double u1, double v0, double v1) {
    return u0 * v1 - u1 * v0; /* torchnav.kinematics._cross */
}

static inline double sign(double v) { return (double)((v > 0) - (v < 0)); }

/* torchnav.kinematics.point_segment_distance of the point (px, pz) to a -> b */
static double point_segment(double px, double pz, double ax, double az, double bx, double bz) {
    double ex = bx - ax, ez = bz - az;
    double len2 = ex * ex + ez * ez;
    double t = len2 > 0 ? ((px - ax) * ex + (pz - az) * ez) / len2 : 0.0;
    t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
    double cx = px - (ax + t * ex), cz = pz - (az + t * ez);
    return sqrt(cx * cx + cz * cz);
}

/* torchnav.kinematics._hits of the move p -> q against wall w = (ax, az, bx, bz) */
static int hits(double px, double pz, double qx, double qz, const double *w, double eps) {
    double ax = w[0], az = w[1], bx = w[2], bz = w[3];
    double dx = qx - px, dz = qz - pz, ex = bx - ax, ez = bz - az;
    double o0 = sign(cross(dx, dz, ax - px, az - pz));
    double o1 = sign(cross(dx, dz, bx - px, bz - pz));
    double o2 = sign(cross(ex, ez, px - ax, pz - az));
    double o3 = sign(cross(ex, ez, qx - ax, qz - az));
    if (o0 * o1 < 0 && o2 * o3 < 0) return 1;
    double d = point_segment(ax, az, px, pz, qx, qz);
    double d1 = point_segment(bx, bz, px, pz, qx, qz);
    double d2 = point_segment(px, pz, ax, az, bx, bz);
    double d3 = point_segment(qx, qz, ax, az, bx, bz);
    d = d1 < d ? d1 : d;
    d = d2 < d ? d2 : d;
    d = d3 < d ? d3 : d;
    return d <= eps;
}

/* torchnav.kinematics.straight_collides: only walls whose box (wall_boxes) meets the
 * move's box are tested (a move missing a box cannot touch its wall) */
static int collides(const tn_env *e, double px, double pz, double qx, double qz) {
    double lox = px < qx ? px : qx, hix = px < qx ? qx : px;
    double loz = pz < qz ? pz : qz, hiz = pz < qz ? qz : pz;
    for (int64_t i = 0; i < e->nwalls; i++) {
        const double *lo = e->box_lo + 2 * i, *hi = e->box_hi + 2 * i;
        if (!(lox <= hi[0] && loz <= hi[1] && hix >= lo[0] && hiz >= lo[1])) continue;
        if (hits(px, pz, qx, qz, e->walls + 4 * i, e->eps)) return 1;
    }
    return 0;
}

/* torch.bucketize(d, (bin0, bin1)) weighted 9, 3, 1: NaN counts as beyond both edges */
int tn_states(const tn_env *e, int64_t n, const double *distances, int64_t *states) {
    for (int64_t b = 0; b < n; b++) {
        int64_t s = 0;
        for (int64_t j = 0; j < 3; j++) {
            double d = distances[3 * b + j];
            s = 3 * s + !(d <= e->bin0) + !(d <= e->bin1);
        }
        states[b] = s;
    }
    return 0;
}

/* One step of n robots (see the file's comment). Inputs: actions [n], poses [n 3], their
 * headings' sin and cos [n], odometers and step counts [n]. Outputs: the new poses
 * [n 3], odometers and step counts, the reward, collision and truncation flags, the
 * motion (forward speed, yaw rate) of each action, the ground truth [n 3] at the new poses
 * and, where states is not NULL, their state indices. Returns 2 (nothing written) if an
 * action is out of range. */
int tn_env_step(const tn_env *e, const tn_caster *g, int64_t n, const int64_t *actions,
                const double *poses, const double *sin_h, const double *cos_h,
                const double *odometer, const int64_t *steps, double *new_poses,
                double *new_odometer, int64_t *new_steps, double *reward, uint8_t *collided,
                uint8_t *truncated, double *forward, double *turn, double *truth,
                int64_t *states) {
    for (int64_t b = 0; b < n; b++)
        if (actions[b] < 0 || actions[b] > 2) return 2;
    for (int64_t b = 0; b < n; b++) {
        const double *p = poses + 3 * b;
        double fwd = e->table[2 * actions[b]], trn = e->table[2 * actions[b] + 1];
        double x = p[0] + fwd * sin_h[b], z = p[1] + fwd * cos_h[b];
        /* wrap_heading: torch.remainder (fmod, then + 2 pi below 0), 2 pi itself to 0 */
        double h = fmod(p[2] + trn, e->two_pi);
        if (h != 0 && h < 0) h += e->two_pi;
        if (h >= e->two_pi) h = 0.0;
        int moved = x != p[0] || z != p[1];
        int hit = moved && collides(e, p[0], p[1], x, z);
        double *q = new_poses + 3 * b;
        q[0] = hit ? p[0] : x;
        q[1] = hit ? p[1] : z;
        q[2] = hit ? p[2] : h;
        reward[b] = (actions[b] != 0 ? e->turn_reward : 0.0) + (hit ? e->collision_reward : 0.0);
        new_odometer[b] = odometer[b] + (hit ? 0.0 : fwd);
        new_steps[b] = steps[b] + 1;
        collided[b] = (uint8_t)hit;
        truncated[b] = (uint8_t)(!hit && new_steps[b] >= e->max_steps);
        forward[b] = fwd;
        turn[b] = trn;
    }
    tn_ground_truth(g, n, new_poses, 3, e->beta, truth);
    if (states) tn_states(e, n, truth, states);
    return 0;
}
