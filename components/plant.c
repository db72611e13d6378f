/* Plant: the robot, its motors and what its joint cards measure.
 *
 * State x = [q; qd; current]. Per joint i (gear ratio G, joint side unless noted):
 *   L di/dt = v - R i - Kb G qd                   (v: polarity * voltage, clamped to V_max)
 *   tau     = G Kt i - Fv qd - Fc tanh(qd / FrictionVelocity)
 *   qdd     = ABA(q, qd, tau), the rotor inertia Jm G^2 added on the joint axis (armature)
 * A disabled power stage means no current (i = 0, di/dt = 0). An engaged brake holds its
 * joint (qd = 0, qdd = 0) against any torque, the other joints move under the reduced
 * dynamics. These two switches act at the start of a co-simulation step or at an event.
 *
 * Co-simulation integrates each step with Dormand-Prince 5(4) and step-size control. The
 * electrical time constant L/R (~0.1 ms) limits the substeps; at tolerance 1e-8 a 10 ms step
 * of Janus takes ~20 of them. The encoders and index sensors are sampled at the end of each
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
#define MAX_SUBSTEPS 1000000

typedef struct {
    RobotDynamics *rd;
    int locked[NJ];
    int any_locked;
    double h_next; /* the solver's step size proposal, kept across communication steps */
} Plant;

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
        tau[j] = G * r[V_Kt + j] * cur[j] - r[V_Fv + j] * qd[j] -
                 r[V_Fc + j] * tanh(qd[j] / r[V_FrictionVelocity]);
        dx[j] = p->locked[j] ? 0.0 : qd[j];
    }
    if (p->any_locked)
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

BlockStatus block_init(Block *b) {
    const double *r = b->r;
    char msg[160];
    for (int j = 0; j < NJ; j++) {
        const char *bad = !(r[V_R + j] > 0) ? "R" : !(r[V_L + j] > 0) ? "L"
                          : !(r[V_GearRatio + j] != 0) ? "GearRatio" : !(r[V_V_max + j] > 0) ? "V_max"
                          : !(r[V_Jm + j] >= 0) ? "Jm" : b->i[V_CountsPerRev + j] <= 0 ? "CountsPerRev"
                          : abs(b->i[V_MotorPolarity + j]) != 1 ? "MotorPolarity"
                          : abs(b->i[V_EncoderPolarity + j]) != 1 ? "EncoderPolarity" : NULL;
        if (bad) {
            snprintf(msg, sizeof msg, "Plant: %s[%d] is out of range", bad, j + 1);
            b->log(b, BLOCK_ERROR, msg);
            return BLOCK_ERROR;
        }
    }
    if (!(r[V_FrictionVelocity] > 0) || !(r[V_tolerance] > 0 && r[V_tolerance] < 0.1) ||
        !(r[V_SamplePeriod] > 0)) {
        b->log(b, BLOCK_ERROR, "Plant: FrictionVelocity and SamplePeriod must be positive, "
                               "tolerance between 0 and 0.1");
        return BLOCK_ERROR;
    }
    Plant *p = calloc(1, sizeof *p);
    if (!p) return BLOCK_ERROR;
    double armature[NJ];
    for (int j = 0; j < NJ; j++) armature[j] = r[V_Jm + j] * r[V_GearRatio + j] * r[V_GearRatio + j];
    p->rd = robot_from_parameters(b, armature);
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
    p->h_next = 1e-4;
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
        b->r[V_tau_motor + j] = b->r[V_GearRatio + j] * b->r[V_Kt + j] * x[2 * NJ + j];
    }
    return BLOCK_OK;
}

/* Dormand-Prince 5(4) tableau */
static const double A21 = 1.0 / 5, A31 = 3.0 / 40, A32 = 9.0 / 40, A41 = 44.0 / 45, A42 = -56.0 / 15,
                    A43 = 32.0 / 9, A51 = 19372.0 / 6561, A52 = -25360.0 / 2187, A53 = 64448.0 / 6561,
                    A54 = -212.0 / 729, A61 = 9017.0 / 3168, A62 = -355.0 / 33, A63 = 46732.0 / 5247,
                    A64 = 49.0 / 176, A65 = -5103.0 / 18656, B1 = 35.0 / 384, B3 = 500.0 / 1113,
                    B4 = 125.0 / 192, B5 = -2187.0 / 6784, B6 = 11.0 / 84,
                    E1 = 71.0 / 57600, E3 = -71.0 / 16695, E4 = 71.0 / 1920, E5 = -17253.0 / 339200,
                    E6 = 22.0 / 525, E7 = -1.0 / 40;

BlockStatus block_step(Block *b, double h) {
    Plant *p = b->state;
    apply_switches(b, p);
    const double tol = b->r[V_tolerance];
    double x[NX], y[NX], xt[NX], k1[NX], k2[NX], k3[NX], k4[NX], k5[NX], k6[NX], k7[NX];
    int index[NJ] = {0};
    load_state(b, x);
    derivatives(b, p, x, k1);
    double t = 0, dt = p->h_next < h ? p->h_next : h;
    long steps = 0;
    while (t < h) {
        if (++steps > MAX_SUBSTEPS) {
            b->log(b, BLOCK_ERROR, "Plant: the solver needs too many steps (a stiff or unstable model?)");
            return BLOCK_ERROR;
        }
        const int last = t + dt >= h * (1 - 1e-12);
        if (last) dt = h - t;
        for (int k = 0; k < NX; k++) xt[k] = x[k] + dt * A21 * k1[k];
        derivatives(b, p, xt, k2);
        for (int k = 0; k < NX; k++) xt[k] = x[k] + dt * (A31 * k1[k] + A32 * k2[k]);
        derivatives(b, p, xt, k3);
        for (int k = 0; k < NX; k++) xt[k] = x[k] + dt * (A41 * k1[k] + A42 * k2[k] + A43 * k3[k]);
        derivatives(b, p, xt, k4);
        for (int k = 0; k < NX; k++)
            xt[k] = x[k] + dt * (A51 * k1[k] + A52 * k2[k] + A53 * k3[k] + A54 * k4[k]);
        derivatives(b, p, xt, k5);
        for (int k = 0; k < NX; k++)
            xt[k] = x[k] + dt * (A61 * k1[k] + A62 * k2[k] + A63 * k3[k] + A64 * k4[k] + A65 * k5[k]);
        derivatives(b, p, xt, k6);
        for (int k = 0; k < NX; k++)
            y[k] = x[k] + dt * (B1 * k1[k] + B3 * k3[k] + B4 * k4[k] + B5 * k5[k] + B6 * k6[k]);
        derivatives(b, p, y, k7);
        double err = 0;
        for (int k = 0; k < NX; k++) {
            const double e = dt * (E1 * k1[k] + E3 * k3[k] + E4 * k4[k] + E5 * k5[k] + E6 * k6[k] +
                                   E7 * k7[k]);
            const double sc = tol + tol * fmax(fabs(x[k]), fabs(y[k]));
            err += (e / sc) * (e / sc);
        }
        err = sqrt(err / NX);
        if (!isfinite(err)) {
            b->log(b, BLOCK_ERROR, "Plant: the state is not finite");
            return BLOCK_ERROR;
        }
        const double factor = err > 0 ? fmin(5.0, fmax(0.2, 0.9 * pow(err, -0.2))) : 5.0;
        if (err <= 1.0) {
            for (int j = 0; j < NJ; j++)
                index[j] |= crossed(x[j], y[j], b->r[V_IndexPos + j]);
            t = last ? h : t + dt;
            memcpy(x, y, sizeof x);
            memcpy(k1, k7, sizeof k1); /* first same as last */
            if (!last) p->h_next = dt * factor;
            dt *= factor;
        } else {
            dt *= fmin(1.0, factor);
        }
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
