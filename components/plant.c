/* Plant: the robot, its motors and what its joint cards measure.
 *
 * State x = [q; qd; current]. Per joint i (gear ratio G, joint side unless noted):
 *   L di/dt = v - R i - Kb G qd                   (v: polarity * voltage, clamped to V_max)
 *   tau     = sat(G Kt i, EffortLimit) - Fv qd - Fc tanh(qd / FrictionVelocity) + stop(q, qd)
 *   qdd     = ABA(q, qd, tau), the rotor inertia Jm G^2 added on the joint axis (armature)
 * stop(q, qd): with HasStops, beyond PosMax (below PosMin) a spring StopStiffness times the
 * depth and a damping StopDamping times qd that never pulls the joint into the stop.
 * A disabled power stage means no current (i = 0, di/dt = 0). An engaged brake holds its
 * joint (qd = 0, qdd = 0) against any torque, the other joints move under the reduced
 * dynamics. These two switches act at the start of a co-simulation step or at an event.
 *
 * Co-simulation integrates each step by Radau IIA on substeps of at most max_substep
 * (block_step). The encoders and index sensors are sampled at the end of each
 * communication step (model exchange: at time events every SamplePeriod), as a card latches
 * them at the sample instant. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "block.h"
#include "model.h"
#include "robot_dynamics.h"
#include "robot_params.h"

#define NJ N_JOINTS
#define NX (3 * NJ)

typedef struct {
    RobotDynamics *rd;
    Coupling coupling; /* mimic joints: the bodies that follow the actuated joints */
    int locked[NJ];
    int any_locked;
    double jacobian[NX * NX];
    double newton[9 * NX * NX]; /* I - dt (A (x) J), factorized */
    int pivots[3 * NX];
    double newton_dt; /* the substep W was factorized for, 0: none */
    unsigned switches; /* enable/brake pattern W was made with */
} Plant;

/* The actuated joints' accelerations with mimic joints (and locked joints) in the tree: the
 * reduced dynamics of the free joints' coordinates (rd_forward_coupled). */
static void forward_coupled(Plant *p, const double *q, const double *qd, const double *tau,
                            double *qdd) {
    const Coupling *c = &p->coupling;
    double qb[N_BODIES], qdb[N_BODIES], taub[N_BODIES], T[N_BODIES * NJ] = {0}, x[NJ];
    int free_joint[NJ], m = 0;
    couple(c, q, 1, qb);
    couple(c, qd, 0, qdb);
    for (int i = 0; i < N_BODIES; i++) taub[i] = 0.0;
    for (int j = 0; j < NJ; j++) {
        taub[c->body[j]] = tau[j];
        qdd[j] = 0.0;
        if (!p->locked[j]) free_joint[m++] = j;
    }
    for (int i = 0; i < N_BODIES; i++)
        for (int r = 0; r < m; r++) T[i * m + r] = c->T[i * NJ + free_joint[r]];
    rd_forward_coupled(p->rd, qb, qdb, taub, T, m, x);
    for (int r = 0; r < m; r++) qdd[free_joint[r]] = x[r];
}

/* The motor's torque at joint j for a current: G Kt i, saturated at the effort limit. */
static double motor_torque(const Block *b, int j, double current) {
    const double motor = b->r[V_GearRatio + j] * b->r[V_Kt + j] * current, limit = b->r[V_EffortLimit + j];
    return limit > 0 ? fmax(-limit, fmin(limit, motor)) : motor;
}

/* The torque of joint j's end stops: zero between them. */
static double end_stop(const Block *b, int j, double q, double qd) {
    if (!b->b[V_HasStops + j]) return 0.0;
    const double k = b->r[V_StopStiffness + j], d = b->r[V_StopDamping + j];
    if (q > b->r[V_PosMax + j]) return fmin(0.0, -k * (q - b->r[V_PosMax + j]) - d * qd);
    if (q < b->r[V_PosMin + j]) return fmax(0.0, -k * (q - b->r[V_PosMin + j]) - d * qd);
    return 0.0;
}

static void derivatives(Block *b, Plant *p, const double *x, double *dx) {
    const double *r = b->r;
    const double *q = x, *qd = x + NJ, *cur = x + 2 * NJ;
    double tau[NJ];
    for (int j = 0; j < NJ; j++) {
        const double G = r[V_GearRatio + j];
        double v = b->i[V_MotorPolarity + j] * r[V_voltage + j];
        const double vmax = r[V_V_max + j];
        v = v > vmax ? vmax : v < -vmax ? -vmax : v;
        dx[2 * NJ + j] = b->b[V_enable + j]
                             ? (v - r[V_R + j] * cur[j] - r[V_Kb + j] * G * qd[j]) / r[V_L + j]
                             : 0.0;
        tau[j] = motor_torque(b, j, cur[j]) - r[V_Fv + j] * qd[j] -
                 r[V_Fc + j] * tanh(qd[j] / r[V_FrictionVelocity]) + end_stop(b, j, q[j], qd[j]);
        dx[j] = p->locked[j] ? 0.0 : qd[j];
    }
    if (p->coupling.mimic)
        forward_coupled(p, q, qd, tau, dx + NJ);
    else if (p->any_locked)
        rd_forward_locked(p->rd, q, qd, tau, p->locked, dx + NJ);
    else
        rd_forward(p->rd, q, qd, tau, dx + NJ);
}

/* What the switches do at a step start or an event. Returns whether the state changed. */
static int apply_switches(Block *b, Plant *p) {
    int changed = 0;
    p->any_locked = 0;
    for (int j = 0; j < NJ; j++) {
        if (!b->b[V_enable + j] && b->r[V_current + j] != 0.0) {
            b->r[V_current + j] = 0.0;
            changed = 1;
        }
        p->locked[j] = b->b[V_brake + j] != 0;
        p->any_locked |= p->locked[j];
        if (p->locked[j] && b->r[V_qd + j] != 0.0) {
            b->r[V_qd + j] = 0.0;
            changed = 1;
        }
    }
    return changed;
}

static int32_t encoder_count(const Block *b, int j, double q) {
    const double turns = b->r[V_GearRatio + j] * (q - b->r[V_InitialPos + j]) / (2.0 * M_PI);
    /* a 32-bit counter: it wraps, as the card's does */
    return (int32_t)(uint32_t)(int64_t)llround(b->i[V_EncoderPolarity + j] * turns *
                                               b->i[V_CountsPerRev + j]);
}

static int crossed(double before, double after, double at) { return (before < at) != (after < at); }

static int unit_sign(int32_t s) { return s == 1 || s == -1; } /* not abs(): INT32_MIN */

BlockStatus block_init(Block *b) {
    const double *r = b->r;
    char msg[160];
    for (int j = 0; j < NJ; j++) {
        const char *bad = !(r[V_R + j] > 0) ? "R" : !(r[V_L + j] > 0) ? "L"
                          : !(r[V_GearRatio + j] != 0) ? "GearRatio" : !(r[V_V_max + j] > 0) ? "V_max"
                          : !(r[V_Jm + j] >= 0) ? "Jm" : b->i[V_CountsPerRev + j] <= 0 ? "CountsPerRev"
                          : !(r[V_EffortLimit + j] >= 0) ? "EffortLimit"
                          : !(r[V_StopStiffness + j] >= 0) ? "StopStiffness" : !(r[V_StopDamping + j] >= 0) ? "StopDamping"
                          : b->b[V_HasStops + j] && !(r[V_PosMin + j] < r[V_PosMax + j]) ? "PosMin"
                          : !unit_sign(b->i[V_MotorPolarity + j]) ? "MotorPolarity"
                          : !unit_sign(b->i[V_EncoderPolarity + j]) ? "EncoderPolarity" : NULL;
        if (bad) {
            snprintf(msg, sizeof msg, "Plant: %s[%d] is out of range", bad, j + 1);
            b->log(b, BLOCK_ERROR, msg);
            return BLOCK_ERROR;
        }
    }
    if (!(r[V_FrictionVelocity] > 0) || !(r[V_max_substep] > 0) || !(r[V_SamplePeriod] > 0)) {
        b->log(b, BLOCK_ERROR, "Plant: FrictionVelocity, max_substep and SamplePeriod must be positive");
        return BLOCK_ERROR;
    }
    Plant *p = calloc(1, sizeof *p);
    if (!p) return BLOCK_ERROR;
    double armature[NJ];
    for (int j = 0; j < NJ; j++) armature[j] = r[V_Jm + j] * r[V_GearRatio + j] * r[V_GearRatio + j];
    if (coupling_from_parameters(b, &p->coupling)) p->rd = robot_from_parameters(b, &p->coupling, armature);
    if (!p->rd) {
        free(p);
        return BLOCK_ERROR;
    }
    b->state = p;
    for (int j = 0; j < NJ; j++) {
        b->r[V_q + j] = b->r[V_q_sampled + j] = r[V_InitialPos + j];
        b->r[V_qd + j] = 0.0;
        b->i[V_encoder + j] = 0;
        b->b[V_index + j] = 0;
    }
    apply_switches(b, p);
    return BLOCK_OK;
}

void block_free(Block *b) {
    Plant *p = b->state;
    if (p) rd_free(p->rd);
    free(p);
    b->state = NULL;
}

/* The state lives in r[] at V_q, V_qd, V_current: gather it into x and back. */
static void load_state(const Block *b, double *x) {
    for (int j = 0; j < NJ; j++) {
        x[j] = b->r[V_q + j];
        x[NJ + j] = b->r[V_qd + j];
        x[2 * NJ + j] = b->r[V_current + j];
    }
}

static void store_state(Block *b, const double *x) {
    for (int j = 0; j < NJ; j++) {
        b->r[V_q + j] = x[j];
        b->r[V_qd + j] = x[NJ + j];
        b->r[V_current + j] = x[2 * NJ + j];
    }
}

BlockStatus block_outputs(Block *b) {
    Plant *p = b->state;
    double x[NX], dx[NX];
    load_state(b, x);
    derivatives(b, p, x, dx);
    for (int j = 0; j < NJ; j++) {
        b->r[V_der_q + j] = dx[j];
        b->r[V_der_qd + j] = dx[NJ + j];
        b->r[V_der_current + j] = dx[2 * NJ + j];
        b->r[V_tau_motor + j] = motor_torque(b, j, x[2 * NJ + j]);
    }
    return BLOCK_OK;
}

/* Radau IIA, 3 stages, order 5: implicit, L-stable and stiffly accurate, so the electrical
 * time constant L/R (0.1 ms on Janus) does not limit the substep as it does any explicit
 * method. */
#define S6 2.449489742783178 /* sqrt(6) */
static const double RA[3][3] = {
    {(88 - 7 * S6) / 360, (296 - 169 * S6) / 1800, (-2 + 3 * S6) / 225},
    {(296 + 169 * S6) / 1800, (88 + 7 * S6) / 360, (-2 - 3 * S6) / 225},
    {(16 - S6) / 36, (16 + S6) / 36, 1.0 / 9}};
#define MAX_NEWTON 20
#define FINE 20 /* substeps per substep where a joint reverses */
#define NEWTON_TOL 1e-10 /* of the stage values, relative to 1 + |x| */
#define MAX_SUBSTEPS 100000 /* per communication step: about a second of CPU */

/* LU with partial pivoting of the m x m matrix a (row-major), in place; 0 if singular */
static int lu(double *a, int *piv, int m) {
    for (int k = 0; k < m; k++) {
        int p = k;
        for (int r = k + 1; r < m; r++)
            if (fabs(a[r * m + k]) > fabs(a[p * m + k])) p = r;
        piv[k] = p;
        if (a[p * m + k] == 0.0) return 0;
        if (p != k)
            for (int c = 0; c < m; c++) {
                const double t = a[k * m + c];
                a[k * m + c] = a[p * m + c];
                a[p * m + c] = t;
            }
        for (int r = k + 1; r < m; r++) {
            const double f = a[r * m + k] /= a[k * m + k];
            if (f != 0.0)
                for (int c = k + 1; c < m; c++) a[r * m + c] -= f * a[k * m + c];
        }
    }
    return 1;
}

static void lu_solve(const double *a, const int *piv, int m, double *x) {
    for (int k = 0; k < m; k++) { /* P x, then L and U */
        const double t = x[piv[k]];
        x[piv[k]] = x[k];
        x[k] = t;
    }
    for (int k = 0; k < m; k++)
        for (int r = k + 1; r < m; r++) x[r] -= a[r * m + k] * x[k];
    for (int k = m - 1; k >= 0; k--) {
        for (int c = k + 1; c < m; c++) x[k] -= a[k * m + c] * x[c];
        x[k] /= a[k * m + k];
    }
}

/* J = df/dx at x by forward differences, then W = I - dt (A (x) J), factorized */
static int newton_matrix(Block *b, Plant *p, const double *x, double dt) {
    const int m = 3 * NX;
    double f0[NX], xt[NX], ft[NX];
    double *J = p->jacobian, *W = p->newton;
    derivatives(b, p, x, f0);
    for (int c = 0; c < NX; c++) {
        const double d = 1e-7 * fmax(1.0, fabs(x[c]));
        memcpy(xt, x, sizeof xt);
        xt[c] += d;
        derivatives(b, p, xt, ft);
        for (int r = 0; r < NX; r++) {
            J[r * NX + c] = (ft[r] - f0[r]) / d;
            if (!isfinite(J[r * NX + c])) return p->newton_dt = 0, 0; /* a diverged iterate */
        }
    }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            for (int r = 0; r < NX; r++)
                for (int c = 0; c < NX; c++)
                    W[(i * NX + r) * m + j * NX + c] = (i == j && r == c) - dt * RA[i][j] * J[r * NX + c];
    p->newton_dt = dt;
    return lu(W, p->pivots, m);
}

/* One substep x -> out of length dt: the collocation equations Z_i = dt sum_j a_ij f(x + Z_j)
 * by simplified Newton. The Jacobian is kept across substeps and steps, and recomputed when
 * the substep or a switch changed or the iteration converges slowly. */
static BlockStatus radau(Block *b, Plant *p, const double *x, double dt, double *out) {
    const int m = 3 * NX;
    double xt[NX], Z[3 * NX], F[3 * NX], G[3 * NX];
    if (p->newton_dt != dt && !newton_matrix(b, p, x, dt)) {
        b->log(b, BLOCK_ERROR, "Plant: the Newton matrix is singular");
        return BLOCK_ERROR;
    }
    memset(Z, 0, sizeof Z);
    int fresh = 0;
    double previous = INFINITY;
    for (int it = 0; it < MAX_NEWTON; it++) {
        for (int i = 0; i < 3; i++) {
            for (int k = 0; k < NX; k++) xt[k] = x[k] + Z[i * NX + k];
            derivatives(b, p, xt, F + i * NX);
        }
        for (int i = 0; i < 3; i++)
            for (int k = 0; k < NX; k++)
                G[i * NX + k] = -Z[i * NX + k] + dt * (RA[i][0] * F[k] + RA[i][1] * F[NX + k] +
                                                       RA[i][2] * F[2 * NX + k]);
        lu_solve(p->newton, p->pivots, m, G);
        double norm = 0;
        for (int k = 0; k < m; k++) {
            Z[k] += G[k];
            const double e = fabs(G[k]) / (NEWTON_TOL * (1.0 + fabs(x[k % NX])));
            if (!(e <= norm)) norm = e; /* not fmax, which drops a NaN: a diverged iteration */
        }
        if (!isfinite(norm)) break;
        if (norm <= 1.0) {
            for (int k = 0; k < NX; k++) out[k] = x[k] + Z[2 * NX + k]; /* stiffly accurate */
            return BLOCK_OK;
        }
        if (norm > 0.2 * previous && !fresh) { /* slow: a Jacobian of where the step goes */
            for (int k = 0; k < NX; k++) xt[k] = x[k] + Z[2 * NX + k];
            if (!newton_matrix(b, p, xt, dt)) break;
            fresh = 1;
        }
        previous = norm;
    }
    return BLOCK_ERROR; /* the caller halves the substep */
}

/* x -> y over dt by radau, halving the substep where Newton does not converge */
static BlockStatus advance(Block *b, Plant *p, const double *x, double dt, double *y, int depth) {
    if (radau(b, p, x, dt, y) == BLOCK_OK) return BLOCK_OK;
    double mid[NX];
    if (depth >= 10 || advance(b, p, x, dt / 2, mid, depth + 1) != BLOCK_OK ||
        advance(b, p, mid, dt / 2, y, depth + 1) != BLOCK_OK) {
        if (depth == 0) b->log(b, BLOCK_ERROR, "Plant: the solver did not converge");
        return BLOCK_ERROR;
    }
    return BLOCK_OK;
}

/* Whether a joint's velocity swept through the band of a few FrictionVelocity around zero
 * where the regularized Coulomb friction bends sharply. A joint at rest, whose velocity
 * dithers inside the band by less than FrictionVelocity, sees the friction nearly linear. */
static int near_reversal(const Block *b, const double *x, const double *y) {
    const double vc = b->r[V_FrictionVelocity], band = 3 * vc;
    for (int j = 0; j < NJ; j++) {
        const double a = x[NJ + j], c = y[NJ + j];
        if (b->r[V_Fc + j] != 0 && fmin(a, c) < band && fmax(a, c) > -band && fabs(c - a) > 0.5 * vc)
            return 1;
    }
    return 0;
}

/* Communication step: Radau IIA substeps of at most max_substep; where a joint reverses
 * (and the Coulomb friction turns around over a few FrictionVelocity), substeps of
 * max_substep / 20 instead, or the kink of the friction would cost the order. */
BlockStatus block_step(Block *b, double h) {
    Plant *p = b->state;
    apply_switches(b, p);
    unsigned pattern = 0;
    for (int j = 0; j < NJ; j++) pattern = pattern * 31u + 2u * (b->b[V_enable + j] != 0) + p->locked[j];
    if (pattern != p->switches) { /* df/dx changes with them */
        p->switches = pattern;
        p->newton_dt = 0;
    }
    const double substeps = ceil(h / b->r[V_max_substep] - 1e-9);
    if (!(substeps <= MAX_SUBSTEPS)) { /* a step that would run for hours, or overflow */
        char msg[200];
        snprintf(msg, sizeof msg, "Plant: a step of %g s needs %.3g substeps of max_substep = %g s, "
                 "more than %d: take shorter steps or a larger max_substep", h, substeps,
                 b->r[V_max_substep], MAX_SUBSTEPS);
        b->log(b, BLOCK_ERROR, msg);
        return BLOCK_ERROR;
    }
    const int n = substeps < 1 ? 1 : (int)substeps;
    const double dt = h / n;
    double x[NX], y[NX];
    int index[NJ] = {0};
    load_state(b, x);
    for (int step = 0; step < n; step++) {
        if (advance(b, p, x, dt, y, 0) != BLOCK_OK) return BLOCK_ERROR;
        if (near_reversal(b, x, y)) {
            double fine[NX];
            memcpy(fine, x, sizeof fine);
            for (int k = 0; k < FINE; k++) {
                if (advance(b, p, fine, dt / FINE, y, 0) != BLOCK_OK) return BLOCK_ERROR;
                memcpy(fine, y, sizeof fine);
            }
        }
        for (int j = 0; j < NJ; j++) index[j] |= crossed(x[j], y[j], b->r[V_IndexPos + j]);
        memcpy(x, y, sizeof x);
    }
    store_state(b, x);
    for (int j = 0; j < NJ; j++) {
        b->i[V_encoder + j] = encoder_count(b, j, x[j]);
        b->b[V_index + j] = index[j];
        b->r[V_q_sampled + j] = x[j];
    }
    return BLOCK_OK;
}

int block_event(Block *b, double *next_time) {
    Plant *p = b->state;
    const int changed = apply_switches(b, p);
    for (int j = 0; j < NJ; j++) {
        const double q = b->r[V_q + j];
        b->i[V_encoder + j] = encoder_count(b, j, q);
        b->b[V_index + j] = crossed(b->r[V_q_sampled + j], q, b->r[V_IndexPos + j]);
        b->r[V_q_sampled + j] = q;
    }
    const double T = b->r[V_SamplePeriod];
    *next_time = (floor(b->time / T + 1e-9) + 1.0) * T;
    return changed;
}
