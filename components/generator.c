/* nAxisGenPos: quintic moves. From (p0, v0, a0) at t_start to (p1, 0, 0) at t_end, the
 * polynomial is unique; so the velocity and the acceleration stay continuous when a moveTo
 * arrives in the middle of another, and the acceleration is bounded by the move's data. */
#include <math.h>
#include <stdio.h>

#include "block.h"
#include "model.h"

#define C(j, k) b->r[V_coefficients + 6 * (j) + (k)]

/* position, velocity and acceleration of joint j at time t */
static void evaluate(Block *b, int j, double t, double *p, double *v, double *a) {
    double s = t - b->r[V_t_start];
    if (t >= b->r[V_t_end]) s = b->r[V_t_end] - b->r[V_t_start]; /* at rest on the target */
    *p = C(j, 0) + s * (C(j, 1) + s * (C(j, 2) + s * (C(j, 3) + s * (C(j, 4) + s * C(j, 5)))));
    *v = C(j, 1) + s * (2 * C(j, 2) + s * (3 * C(j, 3) + s * (4 * C(j, 4) + s * 5 * C(j, 5))));
    *a = 2 * C(j, 2) + s * (6 * C(j, 3) + s * (12 * C(j, 4) + s * 20 * C(j, 5)));
    if (t >= b->r[V_t_end]) *v = *a = 0;
}

BlockStatus block_init(Block *b) {
    for (int j = 0; j < N_JOINTS; j++) {
        for (int k = 0; k < 6; k++) C(j, k) = 0;
        C(j, 0) = b->r[V_InitialPos + j];
    }
    b->r[V_t_start] = b->r[V_t_end] = b->time;
    b->i[V_last_command] = b->i[V_command];
    return BLOCK_OK;
}

void block_free(Block *b) { (void)b; }

BlockStatus block_outputs(Block *b) {
    for (int j = 0; j < N_JOINTS; j++)
        evaluate(b, j, b->time, &b->r[V_reference + j], &b->r[V_reference + N_JOINTS + j],
                 &b->r[V_reference + 2 * N_JOINTS + j]);
    b->b[V_moving] = b->time < b->r[V_t_end];
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)h;
    if (b->i[V_command] == b->i[V_last_command]) return BLOCK_OK;
    const double T = b->r[V_duration], t0 = b->time;
    if (!(T > 0) || !isfinite(T)) {
        b->log(b, BLOCK_ERROR, "Generator: moveTo duration must be positive");
        return BLOCK_ERROR;
    }
    for (int j = 0; j < N_JOINTS; j++) {
        double p0, v0, a0;
        evaluate(b, j, t0, &p0, &v0, &a0);
        const double d = b->r[V_target + j] - p0, T2 = T * T, T3 = T2 * T;
        C(j, 0) = p0;
        C(j, 1) = v0;
        C(j, 2) = a0 / 2;
        C(j, 3) = (20 * d - 12 * v0 * T - 3 * a0 * T2) / (2 * T3);
        C(j, 4) = (-30 * d + 16 * v0 * T + 3 * a0 * T2) / (2 * T3 * T);
        C(j, 5) = (12 * d - 6 * v0 * T - a0 * T2) / (2 * T3 * T2);
    }
    b->r[V_t_start] = t0;
    b->r[V_t_end] = t0 + T;
    b->i[V_last_command] = b->i[V_command];
    char msg[96];
    snprintf(msg, sizeof msg, "Generator: moveTo at t = %g s, duration %g s", t0, T);
    b->log(b, BLOCK_OK, msg);
    return BLOCK_OK;
}
