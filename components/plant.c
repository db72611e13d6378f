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
    double re, im;
} Cx;

typedef struct {
    RobotDynamics *rd;
    Coupling coupling; /* mimic joints: the bodies that follow the actuated joints */
    int locked[NJ];
    int any_locked;
    /* the Jacobian: the accelerations' by q, qd and the currents, the electrical rates */
    double jq[NJ * NJ], jqd[NJ * NJ], ji[NJ * NJ], response[NJ * NJ];
    double emf_rate[NJ], current_rate[NJ];
    int jacobian_ok;
    /* Radau IIA's A^-1 = T Lambda T^-1 (Lambda: a real eigenvalue, a complex pair), and the
     * two stage systems for the substep factor_dt (0: none) */
    double T[9], Ti[9], Lambda[9], eig[3];
    Cx sigma_real, sigma_complex, lu_real[NJ * NJ], lu_complex[NJ * NJ];
    int piv_real[NJ], piv_complex[NJ];
    double factor_dt;
    unsigned switches; /* enable/brake pattern the Jacobian was made with */
    double accelerations, jacobians, factorizations, iterations; /* the solver's work, counted */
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

/* Joint j's torque: the motor's, friction, the end stops. */
static double joint_torque(const Block *b, int j, double q, double qd, double cur) {
    const double *r = b->r;
    return motor_torque(b, j, cur) - r[V_Fv + j] * qd - r[V_Fc + j] * tanh(qd / r[V_FrictionVelocity]) +
           end_stop(b, j, q, qd);
}

/* The accelerations under the joint torques: ABA, or the reduced dynamics with mimic or
 * locked joints. */
static void accelerations(Plant *p, const double *q, const double *qd, const double *tau, double *qdd) {
    p->accelerations++;
    if (p->coupling.mimic)
        forward_coupled(p, q, qd, tau, qdd);
    else if (p->any_locked)
        rd_forward_locked(p->rd, q, qd, tau, p->locked, qdd);
    else
        rd_forward(p->rd, q, qd, tau, qdd);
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
        tau[j] = joint_torque(b, j, q[j], qd[j], cur[j]);
        dx[j] = p->locked[j] ? 0.0 : qd[j];
    }
    accelerations(p, q, qd, tau, dx + NJ);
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

static void radau_transformation(Plant *p);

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
    radau_transformation(p);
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

/* Complex numbers as pairs (Cx): C99's complex type is optional (MSVC has none). */
static Cx cx(double re, double im) { Cx z = {re, im}; return z; }
static Cx cx_mul(Cx a, Cx b) { return cx(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re); }
static Cx cx_div(Cx a, Cx b) {
    const double d = b.re * b.re + b.im * b.im;
    return cx((a.re * b.re + a.im * b.im) / d, (a.im * b.re - a.re * b.im) / d);
}
static Cx cx_sub(Cx a, Cx b) { return cx(a.re - b.re, a.im - b.im); }
static double cx_abs1(Cx a) { return fabs(a.re) + fabs(a.im); }

/* LU with partial pivoting of the m x m matrix a (row-major), in place; 0 if singular */
static int lu(Cx *a, int *piv, int m) {
    for (int k = 0; k < m; k++) {
        int p = k;
        for (int r = k + 1; r < m; r++)
            if (cx_abs1(a[r * m + k]) > cx_abs1(a[p * m + k])) p = r;
        piv[k] = p;
        if (!(cx_abs1(a[p * m + k]) > 0)) return 0; /* zero, or NaN */
        if (p != k)
            for (int c = 0; c < m; c++) {
                const Cx t = a[k * m + c];
                a[k * m + c] = a[p * m + c];
                a[p * m + c] = t;
            }
        for (int r = k + 1; r < m; r++) {
            const Cx f = a[r * m + k] = cx_div(a[r * m + k], a[k * m + k]);
            if (f.re != 0.0 || f.im != 0.0)
                for (int c = k + 1; c < m; c++) {
                    const Cx t = cx_mul(f, a[k * m + c]);
                    a[r * m + c].re -= t.re;
                    a[r * m + c].im -= t.im;
                }
        }
    }
    return 1;
}

static void lu_solve(const Cx *a, const int *piv, int m, Cx *x) {
    for (int k = 0; k < m; k++) { /* P x, then L and U */
        const Cx t = x[piv[k]];
        x[piv[k]] = x[k];
        x[k] = t;
    }
    for (int k = 0; k < m; k++)
        for (int r = k + 1; r < m; r++) {
            const Cx t = cx_mul(a[r * m + k], x[k]);
            x[r].re -= t.re;
            x[r].im -= t.im;
        }
    for (int k = m - 1; k >= 0; k--) {
        for (int c = k + 1; c < m; c++) {
            const Cx t = cx_mul(a[k * m + c], x[c]);
            x[k].re -= t.re;
            x[k].im -= t.im;
        }
        x[k] = cx_div(x[k], a[k * m + k]);
    }
}

/* The slopes of joint j's torque by its position, velocity and current: friction, stop and
 * motor are per joint, so these are exact where finite differences would straddle a kink. */
static void torque_slopes(const Block *b, int j, double q, double qd, double cur, double *dq,
                          double *dqd, double *di) {
    const double *r = b->r, vc = r[V_FrictionVelocity], th = tanh(qd / vc);
    const double motor = r[V_GearRatio + j] * r[V_Kt + j] * cur, limit = r[V_EffortLimit + j];
    *di = limit > 0 && fabs(motor) > limit ? 0.0 : r[V_GearRatio + j] * r[V_Kt + j];
    *dqd = -r[V_Fv + j] - r[V_Fc + j] * (1 - th * th) / vc;
    *dq = 0.0;
    if (!b->b[V_HasStops + j]) return;
    const double k = r[V_StopStiffness + j], d = r[V_StopDamping + j];
    const double hi = r[V_PosMax + j], lo = r[V_PosMin + j];
    if ((q > hi && -k * (q - hi) - d * qd < 0) || (q < lo && -k * (q - lo) - d * qd > 0)) {
        *dq = -k;
        *dqd -= d;
    }
}

/* How the accelerations answer a torque at each joint: (T' M T)^-1 of the free coordinates
 * (rd_forward_coupled's), zero for a locked joint; 0 if the mass matrix is singular. */
static int torque_response(Plant *p, const double *q, double *out) {
    const Coupling *c = &p->coupling;
    double qb[N_BODIES], T[N_BODIES * NJ], A[NJ * NJ];
    int free_joint[NJ], m = 0;
    couple(c, q, 1, qb);
    for (int j = 0; j < NJ; j++)
        if (!p->locked[j]) free_joint[m++] = j;
    memset(out, 0, sizeof(double) * NJ * NJ);
    if (m == 0) return 1;
    for (int i = 0; i < N_BODIES; i++)
        for (int r = 0; r < m; r++) T[i * m + r] = c->T[i * NJ + free_joint[r]];
    if (!rd_reduced_mass_inverse(p->rd, qb, T, m, A)) return 0;
    for (int r = 0; r < m; r++)
        for (int s = 0; s < m; s++) out[free_joint[r] * NJ + free_joint[s]] = A[r * m + s];
    return 1;
}

/* The Jacobian of the dynamics at x by its structure: dq/dt = qd; the electrical equation
 * per joint; the accelerations' slopes by q and qd at fixed torques by forward differences
 * of the ABA (2N + 1 evaluations, not 3N + 1 over the whole state), and through the torques
 * (friction, stops, motor) by the reduced inverse mass matrix, exactly. 0 if not finite. */
static int jacobian(Block *b, Plant *p, const double *x) {
    const double *q = x, *qd = x + NJ, *cur = x + 2 * NJ;
    double tau[NJ], qdd0[NJ], qdd[NJ], xt[NJ], dq[NJ], dqd[NJ], di[NJ], *Minv = p->response;
    p->jacobians++;
    p->jacobian_ok = 0;
    for (int j = 0; j < NJ; j++) {
        tau[j] = joint_torque(b, j, q[j], qd[j], cur[j]);
        torque_slopes(b, j, q[j], qd[j], cur[j], &dq[j], &dqd[j], &di[j]);
        const int on = b->b[V_enable + j] != 0;
        p->emf_rate[j] = on ? -b->r[V_Kb + j] * b->r[V_GearRatio + j] / b->r[V_L + j] : 0.0;
        p->current_rate[j] = on ? -b->r[V_R + j] / b->r[V_L + j] : 0.0;
    }
    accelerations(p, q, qd, tau, qdd0);
    for (int c = 0; c < NJ; c++)
        for (int k = 0; k < 2; k++) { /* k = 0: by q[c], 1: by qd[c] */
            double *J = k ? p->jqd : p->jq;
            if (k && p->locked[c]) { /* held: its velocity stays 0 */
                for (int r = 0; r < NJ; r++) J[r * NJ + c] = 0.0;
                continue;
            }
            memcpy(xt, k ? qd : q, sizeof xt);
            const double d = 1e-7 * fmax(1.0, fabs(xt[c]));
            xt[c] += d;
            accelerations(p, k ? q : xt, k ? xt : qd, tau, qdd);
            for (int r = 0; r < NJ; r++) J[r * NJ + c] = (qdd[r] - qdd0[r]) / d;
        }
    if (!torque_response(p, q, Minv)) return 0;
    for (int r = 0; r < NJ; r++)
        for (int c = 0; c < NJ; c++) {
            const double m = Minv[r * NJ + c];
            p->jq[r * NJ + c] += m * dq[c];
            if (!p->locked[c]) p->jqd[r * NJ + c] += m * dqd[c];
            p->ji[r * NJ + c] = m * di[c];
            if (!isfinite(p->jq[r * NJ + c]) || !isfinite(p->jqd[r * NJ + c]) || !isfinite(p->ji[r * NJ + c]))
                return 0; /* a diverged iterate */
        }
    p->jacobian_ok = 1;
    p->factor_dt = 0;
    return 1;
}

/* S(sigma) = sigma I - J, reduced to the velocities: with u_q = (r_q + u_qd) / sigma and
 * u_i = (r_i + e u_qd) / (sigma - c) (e, c the electrical rates) the system of a stage is
 * (sigma I - Jqd - Jq / sigma - Ji e / (sigma - c)) u_qd = r_qd + Jq r_q / sigma + Ji r_i / (sigma - c):
 * N x N where it was 3N x 3N, factorized in S. */
static int factorize_stage(Plant *p, Cx sigma, Cx *S, int *piv) {
    p->factorizations++;
    const Cx inv = cx_div(cx(1, 0), sigma);
    for (int c = 0; c < NJ; c++) {
        const Cx e = cx_div(cx(p->emf_rate[c], 0), cx(sigma.re - p->current_rate[c], sigma.im));
        const double free = !p->locked[c];
        for (int r = 0; r < NJ; r++) {
            const Cx a = cx_mul(cx(p->jq[r * NJ + c] * free, 0), inv), d = cx_mul(cx(p->ji[r * NJ + c], 0), e);
            S[r * NJ + c] = cx((r == c) * sigma.re - p->jqd[r * NJ + c] - a.re - d.re,
                               (r == c) * sigma.im - a.im - d.im);
        }
    }
    return lu(S, piv, NJ);
}

/* u := (sigma I - J)^-1 u for a stage vector u (q, qd, current), by S's factors */
static void solve_stage(const Plant *p, Cx sigma, const Cx *S, const int *piv, Cx *u) {
    Cx rq[NJ], ri[NJ], y[NJ];
    for (int j = 0; j < NJ; j++) {
        rq[j] = cx_div(u[j], sigma);
        ri[j] = cx_div(u[2 * NJ + j], cx(sigma.re - p->current_rate[j], sigma.im));
    }
    for (int r = 0; r < NJ; r++) {
        Cx v = u[NJ + r];
        for (int c = 0; c < NJ; c++) {
            const double a = p->jq[r * NJ + c], d = p->ji[r * NJ + c];
            v.re += a * rq[c].re + d * ri[c].re;
            v.im += a * rq[c].im + d * ri[c].im;
        }
        y[r] = v;
    }
    lu_solve(S, piv, NJ, y);
    for (int j = 0; j < NJ; j++) {
        const Cx vq = cx_div(y[j], sigma), vi = cx_mul(cx(p->emf_rate[j], 0), cx_div(y[j], cx(sigma.re - p->current_rate[j], sigma.im)));
        u[NJ + j] = y[j];
        u[j] = p->locked[j] ? rq[j] : cx(rq[j].re + vq.re, rq[j].im + vq.im);
        u[2 * NJ + j] = cx(ri[j].re + vi.re, ri[j].im + vi.im);
    }
}

/* Both stage systems for the substep dt: the real eigenvalue's and the complex pair's */
static int factorize(Plant *p, double dt) {
    p->sigma_real = cx(p->eig[0] / dt, 0);
    p->sigma_complex = cx(p->eig[1] / dt, -p->eig[2] / dt);
    p->factor_dt = 0;
    if (!factorize_stage(p, p->sigma_real, p->lu_real, p->piv_real) ||
        !factorize_stage(p, p->sigma_complex, p->lu_complex, p->piv_complex))
        return 0;
    p->factor_dt = dt;
    return 1;
}

static void inverse3(const double *a, double *out) { /* by cofactors */
    const double c0 = a[4] * a[8] - a[5] * a[7], c1 = a[5] * a[6] - a[3] * a[8], c2 = a[3] * a[7] - a[4] * a[6];
    const double det = a[0] * c0 + a[1] * c1 + a[2] * c2;
    const double m[9] = {c0, a[2] * a[7] - a[1] * a[8], a[1] * a[5] - a[2] * a[4],
                         c1, a[0] * a[8] - a[2] * a[6], a[2] * a[3] - a[0] * a[5],
                         c2, a[1] * a[6] - a[0] * a[7], a[0] * a[4] - a[1] * a[3]};
    for (int k = 0; k < 9; k++) out[k] = m[k] / det;
}

static void mul3(const double *a, const double *b, double *c) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) c[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

/* Hairer's transformation of the three stages: A^-1 = T Lambda T^-1 with Lambda's real
 * eigenvalue gamma and complex pair alpha +- i beta, so that one real and one complex system
 * replace the coupled 3-stage one. From A's characteristic polynomial and eigenvectors (the
 * cross product of two rows of A^-1 - lambda I), so nothing is copied from a table. */
static void radau_transformation(Plant *p) {
    double A[9], Ai[9], AT[9];
    for (int i = 0; i < 9; i++) A[i] = RA[i / 3][i % 3];
    inverse3(A, Ai);
    const double tr = Ai[0] + Ai[4] + Ai[8];
    const double c2 = Ai[0] * Ai[4] - Ai[1] * Ai[3] + Ai[0] * Ai[8] - Ai[2] * Ai[6] + Ai[4] * Ai[8] - Ai[5] * Ai[7];
    const double det = 1.0 / (A[0] * (A[4] * A[8] - A[5] * A[7]) - A[1] * (A[3] * A[8] - A[5] * A[6]) +
                              A[2] * (A[3] * A[7] - A[4] * A[6]));
    double g = tr; /* the real root of l^3 - tr l^2 + c2 l - det, by Newton from above */
    for (int k = 0; k < 100; k++) g -= (((g - tr) * g + c2) * g - det) / ((3 * g - 2 * tr) * g + c2);
    const double alpha = (tr - g) / 2, beta = sqrt(det / g - alpha * alpha);
    double M[9];
    for (int i = 0; i < 9; i++) M[i] = Ai[i] - (i % 4 == 0 ? g : 0.0);
    p->T[0] = M[1] * M[5] - M[2] * M[4];
    p->T[3] = M[2] * M[3] - M[0] * M[5];
    p->T[6] = M[0] * M[4] - M[1] * M[3];
    Cx m[6]; /* rows 0 and 1 of A^-1 - (alpha + i beta) I */
    for (int i = 0; i < 6; i++) m[i] = cx(Ai[i] - (i % 4 == 0 ? alpha : 0.0), i % 4 == 0 ? -beta : 0.0);
    const Cx v[3] = {cx_sub(cx_mul(m[1], m[5]), cx_mul(m[2], m[4])), cx_sub(cx_mul(m[2], m[3]), cx_mul(m[0], m[5])),
                     cx_sub(cx_mul(m[0], m[4]), cx_mul(m[1], m[3]))};
    for (int i = 0; i < 3; i++) {
        p->T[3 * i + 1] = v[i].re;
        p->T[3 * i + 2] = v[i].im;
    }
    inverse3(p->T, p->Ti);
    mul3(Ai, p->T, AT);
    mul3(p->Ti, AT, p->Lambda);
    p->eig[0] = p->Lambda[0];
    p->eig[1] = p->Lambda[4];
    p->eig[2] = p->Lambda[5];
}

/* One Newton iteration in the transformed stages W = (T^-1 (x) I) Z: the residual
 * T^-1 F(Z) - (Lambda W) / dt solved by the real and the complex system; returns the norm
 * of the change of Z relative to the tolerance (NaN-aware: a NaN is not converged). */
static double newton_iteration(Block *b, Plant *p, const double *x, double dt, double *Z, double *W) {
    double xt[NX], F[3 * NX];
    Cx u1[NX], u2[NX];
    const double *Ti = p->Ti, *T = p->T, *L = p->Lambda;
    p->iterations++;
    for (int i = 0; i < 3; i++) {
        for (int k = 0; k < NX; k++) xt[k] = x[k] + Z[i * NX + k];
        derivatives(b, p, xt, F + i * NX);
    }
    for (int k = 0; k < NX; k++) {
        double r[3];
        for (int i = 0; i < 3; i++)
            r[i] = Ti[3 * i] * F[k] + Ti[3 * i + 1] * F[NX + k] + Ti[3 * i + 2] * F[2 * NX + k] -
                   (L[3 * i] * W[k] + L[3 * i + 1] * W[NX + k] + L[3 * i + 2] * W[2 * NX + k]) / dt;
        u1[k] = cx(r[0], 0);
        u2[k] = cx(r[1], r[2]);
    }
    solve_stage(p, p->sigma_real, p->lu_real, p->piv_real, u1);
    solve_stage(p, p->sigma_complex, p->lu_complex, p->piv_complex, u2);
    double norm = 0;
    for (int k = 0; k < NX; k++) {
        const double dW[3] = {u1[k].re, u2[k].re, u2[k].im};
        for (int i = 0; i < 3; i++) {
            W[i * NX + k] += dW[i];
            const double dZ = T[3 * i] * dW[0] + T[3 * i + 1] * dW[1] + T[3 * i + 2] * dW[2];
            Z[i * NX + k] += dZ;
            const double e = fabs(dZ) / (NEWTON_TOL * (1.0 + fabs(x[k])));
            if (!(e <= norm)) norm = e; /* not fmax, which drops a NaN: a diverged iteration */
        }
    }
    return norm;
}

/* One substep x -> out of length dt: the collocation equations Z_i = dt sum_j a_ij f(x + Z_j)
 * by simplified Newton. The Jacobian and the factorizations are kept across substeps and
 * steps, the Jacobian recomputed when a switch changed or the iteration converges slowly,
 * the factorizations when it or the substep changed. */
static BlockStatus radau(Block *b, Plant *p, const double *x, double dt, double *out) {
    double Z[3 * NX] = {0}, W[3 * NX] = {0}, xt[NX];
    if ((!p->jacobian_ok && !jacobian(b, p, x)) || (p->factor_dt != dt && !factorize(p, dt))) {
        b->log(b, BLOCK_ERROR, "Plant: the Newton matrix is singular");
        return BLOCK_ERROR;
    }
    int fresh = 0;
    double previous = INFINITY;
    for (int it = 0; it < MAX_NEWTON; it++) {
        const double norm = newton_iteration(b, p, x, dt, Z, W);
        if (!isfinite(norm)) break;
        if (norm <= 1.0) {
            for (int k = 0; k < NX; k++) out[k] = x[k] + Z[2 * NX + k]; /* stiffly accurate */
            return BLOCK_OK;
        }
        if (norm > 0.2 * previous && !fresh) { /* slow: a Jacobian of where the step goes */
            for (int k = 0; k < NX; k++) xt[k] = x[k] + Z[2 * NX + k];
            if (!jacobian(b, p, xt) || !factorize(p, dt)) break;
            fresh = 1;
        }
        previous = norm;
    }
    p->jacobian_ok = 0; /* the caller halves the substep: from a Jacobian at its start */
    return BLOCK_ERROR;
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

#define MAX_CONTACTS 16 /* stop entries located per substep */
#define EDGE 1e-12      /* how close before a stop its entry is located, relative */

/* The cubic through g(0) = g0, g(1) = g1 with slopes d0, d1, at s */
static double hermite(double g0, double d0, double g1, double d1, double s) {
    const double s2 = s * s, s3 = s2 * s;
    return (2 * s3 - 3 * s2 + 1) * g0 + (s3 - 2 * s2 + s) * d0 + (-2 * s3 + 3 * s2) * g1 + (s3 - s2) * d1;
}

/* The earliest fraction s in (0, 1] of the substep x -> y (length dt) where a joint enters a
 * stop, from the cubic through both ends' positions and velocities; 2 if none enters. The
 * joint and the position just before its stop (the target of the location) in *joint, *edge. */
static double stop_entry(const Block *b, const double *x, const double *y, double dt, int *joint,
                         double *edge) {
    double first = 2.0;
    for (int j = 0; j < NJ; j++) {
        if (!b->b[V_HasStops + j]) continue;
        const double hi = b->r[V_PosMax + j], lo = b->r[V_PosMin + j];
        const double v0 = dt * x[NJ + j], v1 = dt * y[NJ + j];
        for (int side = 0; side < 2; side++) { /* up into PosMax, down into PosMin */
            const double e = side ? lo : hi, sign = side ? -1.0 : 1.0;
            const double q0 = sign * (x[j] - e), q1 = sign * (y[j] - e);
            if (q0 > -2 * EDGE * (1.0 + fabs(e))) continue; /* inside, or at the entry just located */
            /* Hermite's cubic g(s) of q - e: the first sample inside, then bisection; a contact
             * that begins and ends within the substep is found too */
            double a = 0.0, c = 2.0;
            for (int k = 1; k <= 16 && c > 1; k++)
                if (hermite(q0, sign * v0, q1, sign * v1, k / 16.0) > 0) c = k / 16.0;
            if (c > 1 || c >= first) continue;
            a = c - 1 / 16.0;
            for (int k = 0; k < 50; k++) {
                const double s = (a + c) / 2;
                if (hermite(q0, sign * v0, q1, sign * v1, s) > 0) c = s; else a = s;
            }
            first = c;
            *joint = j;
            /* just before the entry: a substep that ended inside would bend its collocation
             * polynomial by the damper's force at its end, on a stretch that had none */
            *edge = e - sign * EDGE * (1.0 + fabs(e));
        }
    }
    return first;
}

/* Whether a joint is inside one of its stops at x */
static int in_stop(const Block *b, const double *x) {
    for (int j = 0; j < NJ; j++)
        if (b->b[V_HasStops + j] && (x[j] > b->r[V_PosMax + j] || x[j] < b->r[V_PosMin + j])) return 1;
    return 0;
}

/* The spring-damper torque of the stop joint j is in at x, before end_stop's clamp: of the
 * sign that pushes out of the stop, else clamped to 0 (the damper never pulls). */
static double stop_push(const Block *b, int j, const double *x) {
    const double e = x[j] > b->r[V_PosMax + j] ? b->r[V_PosMax + j] : b->r[V_PosMin + j];
    return -b->r[V_StopStiffness + j] * (x[j] - e) - b->r[V_StopDamping + j] * x[NJ + j];
}

/* The joint whose damper's clamp switches (the torque's kink) between x and y inside a stop,
 * -1 if none. */
static int clamp_switch(const Block *b, const double *x, const double *y) {
    for (int j = 0; j < NJ; j++) {
        if (!b->b[V_HasStops + j]) continue;
        const double hi = b->r[V_PosMax + j], lo = b->r[V_PosMin + j];
        const int above = x[j] > hi && y[j] > hi, below = x[j] < lo && y[j] < lo;
        if ((above || below) && (stop_push(b, j, x) > 0) != (stop_push(b, j, y) > 0)) return j;
    }
    return -1;
}

/* x -> y over dt in FINE substeps, each ending where a damper's clamp switches (found by the
 * Illinois method on the push): the contact's spring is stiff, the clamp a kink. */
static BlockStatus finely(Block *b, Plant *p, const double *x, double dt, double *y) {
    double from[NX], at[NX];
    memcpy(from, x, sizeof from);
    for (int k = 0; k < FINE; k++) {
        if (advance(b, p, from, dt / FINE, y, 0) != BLOCK_OK) return BLOCK_ERROR;
        const int j = clamp_switch(b, from, y);
        if (j >= 0) {
            double t0 = 0, t1 = dt / FINE, g0 = stop_push(b, j, from), g1 = stop_push(b, j, y);
            for (int it = 0; it < 40 && t1 - t0 > 1e-12 * dt; it++) {
                double t = t1 - g1 * (t1 - t0) / (g1 - g0);
                if (!(t > t0 && t < t1)) t = (t0 + t1) / 2;
                if (advance(b, p, from, t, at, 0) != BLOCK_OK) return BLOCK_ERROR;
                const double g = stop_push(b, j, at);
                if ((g > 0) == (g1 > 0)) t1 = t, g1 = g, g0 /= 2; else t0 = t, g0 = g, g1 /= 2;
            }
            if (t0 > 0) { /* the switch, then the rest of this fine substep */
                if (advance(b, p, from, t0, at, 0) != BLOCK_OK ||
                    advance(b, p, at, dt / FINE - t0, y, 0) != BLOCK_OK)
                    return BLOCK_ERROR;
            }
        }
        memcpy(from, y, sizeof from);
    }
    return BLOCK_OK;
}

/* The instant in (0, left] after from where joint j reaches edge (the entry the cubic saw
 * near t): Newton on q_j(t) = edge, safeguarded by bisection of the bracket it keeps; the
 * state there in at. -1 if not found, -2 if a substep did not converge. */
static double onset(Block *b, Plant *p, const double *from, double left, int j, double edge,
                    double t, double *at) {
    const double sign = edge > from[j] ? 1.0 : -1.0; /* toward the stop */
    double before = 0.0, after = left;
    for (int k = 0; k < 60; k++) {
        if (advance(b, p, from, t, at, 0) != BLOCK_OK) return -2;
        const double g = sign * (at[j] - edge), v = sign * at[NJ + j];
        if (fabs(g) <= 0.1 * EDGE * (1.0 + fabs(edge))) return t;
        if (g > 0) after = t; else before = t;
        const double next = t - g / v;
        t = next > before && next < after ? next : (before + after) / 2;
    }
    return -1;
}

/* x -> y over dt with each stop entry an event: the substep ends where the joint enters and
 * restarts there, so no substep integrates across the damper's switching on; inside a stop,
 * substeps of a twentieth (its spring is stiff, its damper's clamp a kink). */
static BlockStatus through_stops(Block *b, Plant *p, const double *x, double dt, double *y) {
    double from[NX], at[NX], left = dt, edge = 0.0;
    int j = 0;
    memcpy(from, x, sizeof from);
    for (int contact = 0;; contact++) {
        if (advance(b, p, from, left, y, 0) != BLOCK_OK) return BLOCK_ERROR;
        const double s = stop_entry(b, from, y, left, &j, &edge);
        if (s > 1.0 || contact >= MAX_CONTACTS)
            return in_stop(b, from) || in_stop(b, y) ? finely(b, p, from, left, y) : BLOCK_OK;
        const double t = onset(b, p, from, left, j, edge, s * left, at);
        if (t == -2) return BLOCK_ERROR;
        if (!(t > 0)) return BLOCK_OK; /* not found: y, across it */
        memcpy(from, at, sizeof from);
        left -= t;
        if (left <= 1e-9 * dt) {
            memcpy(y, from, sizeof from);
            return BLOCK_OK;
        }
    }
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
        p->jacobian_ok = 0;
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
        if (through_stops(b, p, x, dt, y) != BLOCK_OK) return BLOCK_ERROR;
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
    b->r[V_solver_accelerations] = p->accelerations;
    b->r[V_solver_jacobians] = p->jacobians;
    b->r[V_solver_factorizations] = p->factorizations;
    b->r[V_solver_newton_size] = NJ;
    b->r[V_solver_iterations] = p->iterations;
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
