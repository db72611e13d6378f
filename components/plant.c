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
/* From this many joints the stage systems are solved by the tree's recursion (O(N) a solve, the
 * Coriolis slope to first order in qd / sigma, the gravity's left to the iteration) rather than
 * by dense LU of the full Jacobian (O(N^2) a solve, O(N^3) a factor, 2N + 1 RNEA calls a
 * Jacobian). Instructions a sample of the chains (benchmarks/plant.py --cycle), dense and the
 * tree's without the Coriolis slope: N = 8 263 k, 286 k; 24: 1.29 M, 1.26 M; 48: 3.32 M,
 * 2.73 M; 64: 4.96 M, 3.85 M; with it, N = 64: 3.46 M (5.2 Newton iterations a sample, not 7). */
#define ARTICULATED_FROM 24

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
    /* its parts: the accelerations' slopes at fixed torques (ABA's), and the torques' slopes
     * per joint (friction, motor, stops) that reach them through the response */
    double aq[NJ * NJ], aqd[NJ * NJ], slope_q[NJ], slope_qd[NJ], slope_i[NJ];
    double emf_rate[NJ], current_rate[NJ];
    int jacobian_ok;
    /* without mimic joints the stage systems are the tree's own (rd_stage_factor_moving): the
     * Jacobian's torque slopes and Coriolis slope through the mass matrix of its state, its
     * gravity's slope left to the iteration (exact: the full Jacobian, where the iteration is slow) */
    int articulated, exact;
    RdStage *stage_real, *stage_complex;
    double jacobian_q[NJ], jacobian_qd[NJ];
    /* Radau IIA's A^-1 = T Lambda T^-1 (Lambda: a real eigenvalue, a complex pair), and the
     * two stage systems for the substep factor_dt (0: none) */
    double T[9], Ti[9], Lambda[9], eig[3];
    double sigma_real, lu_real[NJ * NJ]; /* the real system in real arithmetic: a third of the work */
    Cx sigma_complex, lu_complex[NJ * NJ];
    int piv_real[NJ], piv_complex[NJ];
    double factor_dt;
    double contact_dt; /* the next substep's length in a stop (contact_substep) */
    /* the last converged substep (start, length, stages, end): its collocation polynomial
     * gives the next one's starting values */
    double last_x[NX], last_dt, last_Z[3 * NX], last_end[NX];
    unsigned switches; /* enable/brake pattern the Jacobian was made with */
    /* per joint the branch of its stops' torque: in co-simulation whether the spring-damper
     * pushes, from a substep's start and held over it (stop_branches); else STOP_LAW */
    int stop_on[NJ];
    int jacobian_stop_on[NJ]; /* the branches the Jacobian was made with */
    double accelerations, jacobians, factorizations, iterations; /* the solver's work, counted */
    double retorques; /* Jacobians whose torque slopes alone were made again */
    /* how stale the Jacobian has grown: the fewest Newton iterations a substep took on it, and
     * the forward-dynamics calls spent in iterations beyond that (newton_stale) */
    int newton_base;
    double newton_excess;
} Plant;

/* The actuated joints' accelerations with mimic joints (and locked joints) in the tree: the
 * reduced dynamics of the free joints' coordinates (rd_forward_coupled). */
static void forward_coupled(Plant *p, const double *q, const double *qd, const double *tau,
                            double *qdd) {
    const Coupling *c = &p->coupling;
    double qb[N_BODIES], qdb[N_BODIES], taub[N_BODIES], T[N_BODIES * NJ], x[NJ];
    int free_joint[NJ], m = 0;
    couple(c, q, 1, qb);
    couple(c, qd, 0, qdb);
    for (int i = 0; i < N_BODIES; i++) taub[i] = 0.0;
    for (int j = 0; j < NJ; j++) {
        taub[c->body[j]] = tau[j];
        qdd[j] = 0.0;
        if (!p->locked[j]) free_joint[m++] = j;
    }
    if (m == NJ) { /* none locked: the coupling's own columns */
        rd_forward_coupled(p->rd, qb, qdb, taub, c->T, m, x);
    } else { /* the free joints' columns */
        memset(T, 0, sizeof T);
        for (int i = 0; i < N_BODIES; i++)
            for (int r = 0; r < m; r++) T[i * m + r] = c->T[i * NJ + free_joint[r]];
        rd_forward_coupled(p->rd, qb, qdb, taub, T, m, x);
    }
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

enum { STOP_LAW = -1 }; /* a branch: end_stop's law, where no substep holds a branch */

/* Whether joint j has stops that can push */
static int stops_matter(const Block *b, int j) {
    return b->b[V_HasStops + j] && (b->r[V_StopStiffness + j] > 0 || b->r[V_StopDamping + j] > 0);
}

/* The spring-damper of the stop nearer to q (unclamped: it may pull), its edge in *edge and
 * the sign of the way into it in *sign (+1: PosMax). */
static double stop_push(const Block *b, int j, double q, double qd, double *edge, double *sign) {
    const double hi = b->r[V_PosMax + j], lo = b->r[V_PosMin + j];
    *sign = q > 0.5 * (hi + lo) ? 1.0 : -1.0;
    *edge = *sign > 0 ? hi : lo;
    return -b->r[V_StopStiffness + j] * (q - *edge) - b->r[V_StopDamping + j] * qd;
}

/* How far joint j is into pushing by its stop, in radians: > 0 where end_stop's law pushes
 * (inside the stop, the spring-damper pushing out), < 0 where it gives 0; continuous, so that
 * its sign changes are the stops' events: the entry (the depth crosses 0) and the damper's
 * clamp (the push crosses 0). The depth, or the push over the stiffness if that is less. */
static double stop_engagement(const Block *b, int j, double q, double qd) {
    double edge, sign;
    const double push = stop_push(b, j, q, qd, &edge, &sign), out = -sign * push, k = b->r[V_StopStiffness + j];
    return fmin(sign * (q - edge), k > 0 ? out / k : out);
}

/* Joint j's torque: the motor's, friction, the end stops by their branch. */
static double joint_torque(const Block *b, int j, double q, double qd, double cur, int branch) {
    const double *r = b->r;
    double edge, sign;
    const double stop = branch == STOP_LAW ? end_stop(b, j, q, qd) : branch ? stop_push(b, j, q, qd, &edge, &sign) : 0.0;
    return motor_torque(b, j, cur) - r[V_Fv + j] * qd - r[V_Fc + j] * tanh(qd / r[V_FrictionVelocity]) + stop;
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

/* The voltage at joint j's motor: the input by its polarity, clamped to +-V_max. */
static double motor_voltage(const Block *b, int j) {
    const double v = b->i[V_MotorPolarity + j] * b->r[V_voltage + j], vmax = b->r[V_V_max + j];
    return v > vmax ? vmax : v < -vmax ? -vmax : v;
}

static void derivatives(Block *b, Plant *p, const double *x, double *dx) {
    const double *r = b->r;
    const double *q = x, *qd = x + NJ, *cur = x + 2 * NJ;
    double tau[NJ];
    for (int j = 0; j < NJ; j++) {
        const double G = r[V_GearRatio + j], v = motor_voltage(b, j);
        dx[2 * NJ + j] = b->b[V_enable + j]
                             ? (v - r[V_R + j] * cur[j] - r[V_Kb + j] * G * qd[j]) / r[V_L + j]
                             : 0.0;
        tau[j] = joint_torque(b, j, q[j], qd[j], cur[j], p->stop_on[j]);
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
    if (!p->coupling.mimic && NJ >= ARTICULATED_FROM) {
        p->stage_real = rd_stage_create(NJ);
        p->stage_complex = rd_stage_create(NJ);
        p->articulated = p->stage_real && p->stage_complex;
    }
    radau_transformation(p);
    for (int j = 0; j < NJ; j++) p->stop_on[j] = STOP_LAW;
    p->contact_dt = r[V_max_substep] / 20; /* a first guess: the estimate sets the rest */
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
    if (p) {
        rd_free(p->rd);
        rd_stage_free(p->stage_real);
        rd_stage_free(p->stage_complex);
    }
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
    for (int j = 0; j < NJ; j++) b->r[V_tau_motor + j] = motor_torque(b, j, b->r[V_current + j]);
    return BLOCK_OK;
}

BlockStatus block_derivatives(Block *b) {
    double x[NX], dx[NX];
    load_state(b, x);
    derivatives(b, b->state, x, dx);
    for (int j = 0; j < NJ; j++) {
        b->r[V_der_q + j] = dx[j];
        b->r[V_der_qd + j] = dx[NJ + j];
        b->r[V_der_current + j] = dx[2 * NJ + j];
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
#define NEWTON_TOL 1e-10 /* the RMS of the stage values' change, each relative to 1 + |x| */
#define CONTACT_TOL 1e-7 /* the local error of a substep in a stop, relative to 1 + |x| */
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

/* lu and lu_solve in real arithmetic, for the real eigenvalue's system */
static int lu_real(double *a, int *piv, int m) {
    for (int k = 0; k < m; k++) {
        int p = k;
        for (int r = k + 1; r < m; r++)
            if (fabs(a[r * m + k]) > fabs(a[p * m + k])) p = r;
        piv[k] = p;
        if (!(fabs(a[p * m + k]) > 0)) return 0; /* zero, or NaN */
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

static void lu_real_solve(const double *a, const int *piv, int m, double *x) {
    for (int k = 0; k < m; k++) {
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

/* The slopes of joint j's torque by its position, velocity and current: friction, stop and
 * motor are per joint, so these are exact where finite differences would straddle a kink. */
static void torque_slopes(const Block *b, int j, double q, double qd, double cur, int branch, double *dq,
                          double *dqd, double *di) {
    const double *r = b->r, vc = r[V_FrictionVelocity], th = tanh(qd / vc);
    const double motor = r[V_GearRatio + j] * r[V_Kt + j] * cur, limit = r[V_EffortLimit + j];
    *di = limit > 0 && fabs(motor) > limit ? 0.0 : r[V_GearRatio + j] * r[V_Kt + j];
    *dqd = -r[V_Fv + j] - r[V_Fc + j] * (1 - th * th) / vc;
    *dq = 0.0;
    if (branch == STOP_LAW ? !(b->b[V_HasStops + j] && stop_engagement(b, j, q, qd) > 0) : !branch) return;
    {
        const double k = r[V_StopStiffness + j], d = r[V_StopDamping + j];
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

/* The Jacobian from its parts: J = A + (T'MT)^-1 diag(torque slopes). 0 if not finite. */
static int compose_jacobian(Plant *p) {
    const double *Minv = p->response;
    for (int r = 0; r < NJ; r++)
        for (int c = 0; c < NJ; c++) {
            const double m = Minv[r * NJ + c];
            p->jq[r * NJ + c] = p->aq[r * NJ + c] + m * p->slope_q[c];
            p->jqd[r * NJ + c] = p->locked[c] ? 0.0 : p->aqd[r * NJ + c] + m * p->slope_qd[c];
            p->ji[r * NJ + c] = m * p->slope_i[c];
            if (!isfinite(p->jq[r * NJ + c]) || !isfinite(p->jqd[r * NJ + c]) || !isfinite(p->ji[r * NJ + c]))
                return 0; /* a diverged iterate */
        }
    p->factor_dt = 0;
    return 1;
}

/* Whether the stage systems are the tree's now (not the full Jacobian's dense LU) */
static int tree_stages(const Plant *p) { return p->articulated && !p->exact; }

/* The accelerations' slopes by q and qd at fixed torques into aq and aqd, at the state
 * (q, qd) whose accelerations are qdd0 and whose response is p->response, by forward
 * differences of the inverse dynamics (RNEA, half an ABA's work, where the reduced dynamics of
 * mimic joints cost a mass matrix and its factor every call): the accelerations satisfy
 * T'(tau - ID(q, qd, T qdd)) = 0, so with qdd held d qdd = -(T'MT)^-1 T' d ID. */
static void acceleration_slopes(Plant *p, const double *q, const double *qd, const double *qdd0) {
    const Coupling *cp = &p->coupling;
    double qb[N_BODIES], qdb[N_BODIES], qddb[N_BODIES], id0[N_BODIES], id[N_BODIES], xt[N_BODIES], g[NJ];
    const int *col = cp->column; /* the coordinate each body follows */
    couple(cp, q, 1, qb);
    couple(cp, qd, 0, qdb);
    couple(cp, qdd0, 0, qddb);
    rd_inverse(p->rd, qb, qdb, qddb, id0);
    for (int c = 0; c < NJ; c++)
        for (int k = 0; k < 2; k++) { /* k = 0: by q[c], 1: by qd[c] */
            double *J = k ? p->aqd : p->aq;
            if (k && p->locked[c]) { /* held: its velocity stays 0 */
                for (int r = 0; r < NJ; r++) J[r * NJ + c] = 0.0;
                continue;
            }
            const double d = 1e-7 * fmax(1.0, fabs(k ? qd[c] : q[c]));
            memcpy(xt, k ? qdb : qb, sizeof xt);
            for (int i = 0; i < N_BODIES; i++) xt[i] += d * cp->T[i * NJ + c];
            rd_inverse(p->rd, k ? qb : xt, k ? xt : qdb, qddb, id);
            memset(g, 0, sizeof g);
            for (int i = 0; i < N_BODIES; i++) g[col[i]] += cp->T[i * NJ + col[i]] * (id[i] - id0[i]) / d; /* T' d ID */
            for (int r = 0; r < NJ; r++) {
                double v = 0;
                for (int s = 0; s < NJ; s++) v -= p->response[r * NJ + s] * g[s];
                J[r * NJ + c] = v;
            }
        }
}

/* The Jacobian of the dynamics at x by its structure: dq/dt = qd; the electrical equation
 * per joint; the accelerations' slopes by q and qd at fixed torques (acceleration_slopes: one
 * forward-dynamics call and 2N + 1 of the inverse dynamics), and through the torques
 * (friction, stops, motor) by the reduced inverse mass matrix, exactly. 0 if not finite. */
static int jacobian(Block *b, Plant *p, const double *x) {
    const double *q = x, *qd = x + NJ, *cur = x + 2 * NJ;
    double tau[NJ], qdd0[NJ];
    p->jacobians++;
    p->jacobian_ok = 0;
    for (int j = 0; j < NJ; j++) {
        tau[j] = joint_torque(b, j, q[j], qd[j], cur[j], p->stop_on[j]);
        torque_slopes(b, j, q[j], qd[j], cur[j], p->stop_on[j], &p->slope_q[j], &p->slope_qd[j], &p->slope_i[j]);
        const int on = b->b[V_enable + j] != 0;
        p->emf_rate[j] = on ? -b->r[V_Kb + j] * b->r[V_GearRatio + j] / b->r[V_L + j] : 0.0;
        p->current_rate[j] = on ? -b->r[V_R + j] / b->r[V_L + j] : 0.0;
    }
    if (tree_stages(p)) { /* the state is all the stage systems need */
        memcpy(p->jacobian_q, q, sizeof p->jacobian_q);
        for (int j = 0; j < NJ; j++) p->jacobian_qd[j] = p->locked[j] ? 0.0 : qd[j];
        p->factor_dt = 0;
    } else {
        accelerations(p, q, qd, tau, qdd0);
        if (!torque_response(p, q, p->response)) return 0;
        acceleration_slopes(p, q, qd, qdd0);
        if (!compose_jacobian(p)) return 0;
    }
    p->jacobian_ok = 1;
    p->newton_base = 0;
    p->newton_excess = 0;
    memcpy(p->jacobian_stop_on, p->stop_on, sizeof p->stop_on);
    return 1;
}

/* Whether two slopes of a joint's torque differ enough to matter to Newton: a motor that
 * saturates or comes out of it (G Kt or 0), friction turning around (its slope several
 * times the viscous one). */
static int slopes_differ(double a, double b) { return fabs(a - b) > 0.25 * (fabs(a) + fabs(b)); }

/* The Jacobian's torque slopes again at x where they changed, without a call of the
 * dynamics (the accelerations' slopes at fixed torques and the response kept): where the
 * motion is violent the currents cross the effort limit every sample, whose kink leaves the
 * Jacobian wrong by G Kt (T'MT)^-1 in that joint's column. Returns whether it changed. */
static int retorque(Block *b, Plant *p, const double *x) {
    double dq[NJ], dqd[NJ], di[NJ];
    int changed = 0;
    for (int j = 0; j < NJ; j++) {
        torque_slopes(b, j, x[j], x[NJ + j], x[2 * NJ + j], p->stop_on[j], &dq[j], &dqd[j], &di[j]);
        changed |= slopes_differ(dq[j], p->slope_q[j]) || slopes_differ(dqd[j], p->slope_qd[j]) ||
                   slopes_differ(di[j], p->slope_i[j]);
    }
    if (!changed) return 0;
    memcpy(p->slope_q, dq, sizeof dq);
    memcpy(p->slope_qd, dqd, sizeof dqd);
    memcpy(p->slope_i, di, sizeof di);
    p->retorques++;
    if (tree_stages(p)) { /* the stage systems take the slopes as they are */
        p->factor_dt = 0;
        return 1;
    }
    return compose_jacobian(p) ? 1 : -1;
}

/* The stage system of sigma by the tree's own recursion, for a Jacobian that reaches the
 * accelerations through the torques (per joint: friction, stops, the motor's current) and
 * the Coriolis slope at fixed torques, -M^-1 C with C = dID/dqd: its velocities y solve
 * (sigma I + M^-1 (C - D)) y = r_qd + M^-1 g with g = slope_q r_q + slope_i r_i (the gravity's
 * slope left out), so P y = (M r_qd + g) / sigma with P = M + (C - D) / sigma: the tree's
 * factor (stage, rd_stage_factor_moving, C to first order in qd / sigma; a real sigma's has
 * no imaginary part) and M r_qd in the solve's passes, O(N). Locked joints are welded and
 * keep y = r_qd / sigma (their rows of J are 0). */
static void articulated_velocities(const Plant *p, Cx sigma, RdStage *stage, const Cx *rq, const Cx *ri,
                                   const Cx *rqd, Cx *y) {
    double br[NJ], bi[NJ], rr[NJ], rim[NJ];
    const int complex = sigma.im != 0.0;
    for (int j = 0; j < NJ; j++) {
        br[j] = p->slope_q[j] * rq[j].re + p->slope_i[j] * ri[j].re;
        bi[j] = p->slope_q[j] * rq[j].im + p->slope_i[j] * ri[j].im;
        rr[j] = p->locked[j] ? 0.0 : rqd[j].re;
        rim[j] = p->locked[j] ? 0.0 : rqd[j].im;
    }
    rd_stage_solve_mass(p->rd, stage, br, complex ? bi : NULL, rr, complex ? rim : NULL);
    for (int j = 0; j < NJ; j++)
        y[j] = p->locked[j] ? cx_div(rqd[j], sigma) : cx_div(cx(br[j], complex ? bi[j] : 0.0), sigma);
}

/* D(sigma) of both stage systems and M + (C - D) / sigma's articulated factors at the
 * Jacobian's state */
static int factorize_articulated(Plant *p) {
    double ar[NJ], ac[NJ], aci[NJ];
    const Cx sigma[2] = {cx(p->sigma_real, 0), p->sigma_complex};
    for (int k = 0; k < 2; k++)
        for (int j = 0; j < NJ; j++) {
            const Cx e = cx_div(cx(p->emf_rate[j] * p->slope_i[j], 0), cx(sigma[k].re - p->current_rate[j], sigma[k].im));
            const Cx q = cx_div(cx(p->slope_q[j], 0), sigma[k]);
            const Cx D = cx(p->slope_qd[j] + q.re + e.re, q.im + e.im), a = cx_div(D, sigma[k]);
            if (k) ac[j] = -a.re, aci[j] = -a.im;
            else ar[j] = -a.re;
        }
    p->factorizations += 2;
    return rd_stage_factor_moving(p->rd, p->stage_real, p->jacobian_q, p->jacobian_qd, sigma[0].re, 0.0, ar, NULL,
                                  p->locked) &&
           rd_stage_factor_moving(p->rd, p->stage_complex, p->jacobian_q, p->jacobian_qd, sigma[1].re, sigma[1].im,
                                  ac, aci, p->locked);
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
    if (tree_stages(p)) {
        articulated_velocities(p, sigma, p->stage_complex, rq, ri, u + NJ, y);
    } else {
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
    }
    for (int j = 0; j < NJ; j++) {
        const Cx vq = cx_div(y[j], sigma), vi = cx_mul(cx(p->emf_rate[j], 0), cx_div(y[j], cx(sigma.re - p->current_rate[j], sigma.im)));
        u[NJ + j] = y[j];
        u[j] = p->locked[j] ? rq[j] : cx(rq[j].re + vq.re, rq[j].im + vq.im);
        u[2 * NJ + j] = cx(ri[j].re + vi.re, ri[j].im + vi.im);
    }
}

/* factorize_stage and solve_stage for the real eigenvalue sigma, in real arithmetic */
static int factorize_real_stage(Plant *p, double sigma, double *S, int *piv) {
    p->factorizations++;
    for (int c = 0; c < NJ; c++) {
        const double e = p->emf_rate[c] / (sigma - p->current_rate[c]), q = !p->locked[c] / sigma;
        for (int r = 0; r < NJ; r++)
            S[r * NJ + c] = (r == c) * sigma - p->jqd[r * NJ + c] - p->jq[r * NJ + c] * q - p->ji[r * NJ + c] * e;
    }
    return lu_real(S, piv, NJ);
}

static void solve_real_stage(const Plant *p, double sigma, const double *S, const int *piv, double *u) {
    double rq[NJ], ri[NJ], y[NJ];
    for (int j = 0; j < NJ; j++) {
        rq[j] = u[j] / sigma;
        ri[j] = u[2 * NJ + j] / (sigma - p->current_rate[j]);
    }
    if (tree_stages(p)) {
        Cx zq[NJ], zi[NJ], zqd[NJ], zy[NJ];
        for (int j = 0; j < NJ; j++) zq[j] = cx(rq[j], 0), zi[j] = cx(ri[j], 0), zqd[j] = cx(u[NJ + j], 0);
        articulated_velocities(p, cx(sigma, 0), p->stage_real, zq, zi, zqd, zy);
        for (int j = 0; j < NJ; j++) y[j] = zy[j].re;
    } else {
        for (int r = 0; r < NJ; r++) {
            double v = u[NJ + r];
            for (int c = 0; c < NJ; c++) v += p->jq[r * NJ + c] * rq[c] + p->ji[r * NJ + c] * ri[c];
            y[r] = v;
        }
        lu_real_solve(S, piv, NJ, y);
    }
    for (int j = 0; j < NJ; j++) {
        u[NJ + j] = y[j];
        u[j] = p->locked[j] ? rq[j] : rq[j] + y[j] / sigma;
        u[2 * NJ + j] = ri[j] + p->emf_rate[j] * y[j] / (sigma - p->current_rate[j]);
    }
}

/* Both stage systems for the substep dt: the real eigenvalue's and the complex pair's */
static int factorize(Plant *p, double dt) {
    p->sigma_real = p->eig[0] / dt;
    p->sigma_complex = cx(p->eig[1] / dt, -p->eig[2] / dt);
    p->factor_dt = 0;
    if (tree_stages(p) ? !factorize_articulated(p)
                                     : !factorize_real_stage(p, p->sigma_real, p->lu_real, p->piv_real) ||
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
 * T^-1 F(Z) - (Lambda W) / dt solved by the real and the complex system; returns the RMS of
 * the change of Z relative to the tolerance, as radau5's (a NaN stays NaN: not converged). The
 * RMS, not the largest component: that grows with N, a long chain's tip setting it. */
static double newton_iteration(Block *b, Plant *p, const double *x, double dt, double *Z, double *W) {
    double xt[NX], F[3 * NX];
    double u1[NX];
    Cx u2[NX];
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
        u1[k] = r[0];
        u2[k] = cx(r[1], r[2]);
    }
    solve_real_stage(p, p->sigma_real, p->lu_real, p->piv_real, u1);
    solve_stage(p, p->sigma_complex, p->lu_complex, p->piv_complex, u2);
    double norm = 0;
    for (int k = 0; k < NX; k++) {
        const double dW[3] = {u1[k], u2[k].re, u2[k].im};
        for (int i = 0; i < 3; i++) {
            W[i * NX + k] += dW[i];
            const double dZ = T[3 * i] * dW[0] + T[3 * i + 1] * dW[1] + T[3 * i + 2] * dW[2];
            Z[i * NX + k] += dZ;
            const double e = dZ / (NEWTON_TOL * (1.0 + fabs(x[k])));
            norm += e * e;
        }
    }
    return sqrt(norm / (3 * NX));
}

/* The stops' branches of a substep from x, held over it: whether each joint's spring-damper
 * pushes there. A stop's torque switched on (or clamped) within a substep would meet a
 * Jacobian of its start that knows nothing of it: on a long chain the damper brakes a joint's
 * effective inertia at 1e6 /s, and Newton diverged at every substep length. With the branch
 * held the right-hand side is smooth; where it changes is located as an event (through_stops). */
static void stop_branches(const Block *b, Plant *p, const double *x) {
    for (int j = 0; j < NJ; j++) p->stop_on[j] = stops_matter(b, j) && stop_engagement(b, j, x[j], x[NJ + j]) > 0;
}

/* One substep x -> out of length dt: the collocation equations Z_i = dt sum_j a_ij f(x + Z_j)
 * by simplified Newton. The Jacobian and the factorizations are kept across substeps and
 * steps, the Jacobian recomputed when a switch changed or the iteration converges slowly,
 * the factorizations when it or the substep changed. */
static double local_error(Block *b, Plant *p, const double *x, double dt, const double *Z);

/* The currents' stages given the velocities' (in Z): the electrical equation is linear per
 * joint, L di/dt = v - R i - Kb G qd, so its collocation equations (I + dt R/L A) Zi =
 * dt A (v - R i0 - Kb G (qd0 + Zqd)) / L are solved outright, 3 x 3 a joint. A polynomial
 * through the last substep runs off (L/R is far below the substep), and zero leaves the first
 * Newton iteration to find where the new voltage takes the current. */
static void current_stages(const Block *b, const double *x, double dt, double *Z) {
    const double *r = b->r;
    for (int j = 0; j < NJ; j++) {
        if (!b->b[V_enable + j]) {
            for (int i = 0; i < 3; i++) Z[i * NX + 2 * NJ + j] = 0.0;
            continue;
        }
        const double L = r[V_L + j], R = r[V_R + j], K = r[V_Kb + j] * r[V_GearRatio + j], v = motor_voltage(b, j);
        double M[9], Mi[9], rhs[3];
        for (int i = 0; i < 3; i++) {
            rhs[i] = 0.0;
            for (int l = 0; l < 3; l++) {
                M[3 * i + l] = (i == l) + dt * R / L * RA[i][l];
                rhs[i] += dt * RA[i][l] * (v - R * x[2 * NJ + j] - K * (x[NJ + j] + Z[l * NX + NJ + j])) / L;
            }
        }
        inverse3(M, Mi);
        for (int i = 0; i < 3; i++) Z[i * NX + 2 * NJ + j] = Mi[3 * i] * rhs[0] + Mi[3 * i + 1] * rhs[1] + Mi[3 * i + 2] * rhs[2];
    }
}

/* Starting values of the stages of the substep x, dt (Z, and W = (T^-1 (x) I) Z) from the last
 * converged substep's collocation polynomial (through 0 at its start and its stages Z_i at
 * c_i): extrapolated where this substep continues it, interpolated where it restarts from
 * the same state (an event's location); zero otherwise. Returns whether it gave them. */
static int starting_values(const Block *b, const Plant *p, const double *x, double dt, double *Z, double *W) {
    const double c[4] = {0, (4 - S6) / 10, (4 + S6) / 10, 1};
    const int same = p->last_dt > 0 && !memcmp(x, p->last_x, sizeof p->last_x);
    if (!same && !(p->last_dt > 0 && !memcmp(x, p->last_end, sizeof p->last_end))) return 0;
    for (int i = 0; i < 3; i++) {
        const double s = (same ? 0.0 : 1.0) + c[i + 1] * dt / p->last_dt;
        double l[4]; /* Lagrange's weights at s */
        for (int k = 0; k < 4; k++) {
            l[k] = 1.0;
            for (int m = 0; m < 4; m++)
                if (m != k) l[k] *= (s - c[m]) / (c[k] - c[m]);
        }
        for (int k = 0; k < 2 * NJ; k++) /* not the currents: stiff, their polynomial runs off */
            Z[i * NX + k] = l[1] * p->last_Z[k] + l[2] * p->last_Z[NX + k] + l[3] * p->last_Z[2 * NX + k] -
                            (same ? 0.0 : p->last_Z[2 * NX + k]);
    }
    current_stages(b, x, dt, Z);
    for (int i = 0; i < 3; i++)
        for (int k = 0; k < NX; k++)
            W[i * NX + k] = p->Ti[3 * i] * Z[k] + p->Ti[3 * i + 1] * Z[NX + k] + p->Ti[3 * i + 2] * Z[2 * NX + k];
    return 1;
}

/* After a converged substep of `iterations`: whether the Jacobian is to be made again at the
 * next substep's start. A Jacobian kept across steps goes stale as the robot moves (the
 * gravity's and Coriolis' slopes): a long chain or a humanoid then needs 5 to 8 iterations a
 * substep instead of 2 or 3, each of 3 forward-dynamics calls. It is renewed once the calls
 * spent beyond the fewest iterations it has taken (not its first substep's: a Jacobian made
 * within a slow substep counts that substep's) add up to what a Jacobian costs (2N + 1): the
 * rule of renting skis, never more than twice the work of the best schedule in hindsight. The
 * tree's stage systems (factorize_articulated) cost about six forward-dynamics calls since
 * they carry the Coriolis slope, but a kept factor's rate grows from 1e-5 to 1e-4 within a
 * substep or two: renewed once three calls were spent beyond the fewest (measured against
 * six on the 64-link chain: fewer instructions). */
static void newton_stale(Plant *p, int iterations) {
    if (!p->newton_base || iterations < p->newton_base) p->newton_base = iterations; /* the fewest */
    if (iterations > p->newton_base) p->newton_excess += 3.0 * (iterations - p->newton_base);
    if (p->newton_excess >= (tree_stages(p) ? 3 : 2 * NJ + 1)) p->jacobian_ok = 0;
}

static BlockStatus radau(Block *b, Plant *p, const double *x, double dt, double *out, double *error) {
    double Z[3 * NX] = {0}, W[3 * NX] = {0}, xt[NX];
    if (p->articulated && p->exact) p->exact = 0, p->jacobian_ok = 0; /* back from the full Jacobian */
    if (memcmp(p->stop_on, p->jacobian_stop_on, sizeof p->stop_on) != 0) p->jacobian_ok = 0;
    if (p->jacobian_ok && retorque(b, p, x) < 0) p->jacobian_ok = 0;
    if ((!p->jacobian_ok && !jacobian(b, p, x)) || (p->factor_dt != dt && !factorize(p, dt))) {
        b->log(b, BLOCK_ERROR, "Plant: the Newton matrix is singular");
        return BLOCK_ERROR;
    }
    int fresh = 0, retorqued = 0, guessed = starting_values(b, p, x, dt, Z, W);
    double previous = INFINITY;
    for (int it = 0; it < MAX_NEWTON; it++) {
        const double norm = newton_iteration(b, p, x, dt, Z, W);
        if (!isfinite(norm) && guessed) { /* the guess led astray: from zero once more */
            guessed = it = 0;
            memset(Z, 0, sizeof Z);
            memset(W, 0, sizeof W);
            previous = INFINITY;
            continue;
        }
        if (!isfinite(norm)) break;
        const double rate = norm / previous; /* Hairer's: the iterate's distance to the solution */
        if (norm <= 1.0 || (it > 0 && rate < 1.0 && rate / (1.0 - rate) * norm <= 1.0)) {

            for (int k = 0; k < NX; k++) out[k] = x[k] + Z[2 * NX + k]; /* stiffly accurate */
            if (error) *error = local_error(b, p, x, dt, Z);
            memcpy(p->last_x, x, sizeof p->last_x);
            memcpy(p->last_Z, Z, sizeof p->last_Z);
            memcpy(p->last_end, out, sizeof p->last_end);
            p->last_dt = dt;
            newton_stale(p, it + 1);
            return BLOCK_OK;
        }
        if (norm > 0.2 * previous && !fresh) { /* slow: a Jacobian of where the step goes, its */
            for (int k = 0; k < NX; k++) xt[k] = x[k] + Z[2 * NX + k]; /* torque slopes first */
            if (tree_stages(p)) { /* the gravity's and Coriolis' slopes too */
                p->exact = 1;
                if (!jacobian(b, p, xt) || !factorize(p, dt)) break;
                fresh = 1;
                previous = norm;
                continue;
            }
            const int changed = retorqued ? 0 : retorque(b, p, xt);
            retorqued = 1;
            if (changed < 0 || (!changed && !jacobian(b, p, xt)) || !factorize(p, dt)) break;
            fresh = !changed;
        }
        previous = norm;
    }
    p->jacobian_ok = 0; /* the caller halves the substep: from a Jacobian at its start */
    return BLOCK_ERROR;
}

/* The RMS over the state of e / (CONTACT_TOL (1 + |x|)), e the local error of the substep
 * x -> x + Z_3 (length dt) by Radau IIA's embedded estimate of order 3 (Hairer & Wanner,
 * Solving ODEs II, IV.8, (8.19)-(8.20)): e = (gamma / dt I - J)^-1 (f(x) + sum_i d_i Z_i / dt),
 * d = (-(13 + 7 sqrt 6), -13 + 7 sqrt 6, -1) / 3, the weights that leave e = O(dt^4); where it
 * is large, once more through f at x + e (their remedy, for stiff components). */
static double local_error(Block *b, Plant *p, const double *x, double dt, const double *Z) {
    static const double d[3] = {-(13 + 7 * S6) / 3, (-13 + 7 * S6) / 3, -1.0 / 3};
    double f[NX], F2[NX], xt[NX], e[NX], error = 0;
    derivatives(b, p, x, f);
    for (int k = 0; k < NX; k++) F2[k] = (d[0] * Z[k] + d[1] * Z[NX + k] + d[2] * Z[2 * NX + k]) / dt;
    for (int pass = 0; pass < 2; pass++) {
        for (int k = 0; k < NX; k++) e[k] = f[k] + F2[k];
        solve_real_stage(p, p->sigma_real, p->lu_real, p->piv_real, e);
        error = 0;
        for (int k = 0; k < NX; k++) {
            const double r = e[k] / (CONTACT_TOL * (1.0 + fabs(x[k])));
            error += r * r;
        }
        error = sqrt(error / NX);
        if (!(error > 1.0) || pass) break;
        for (int k = 0; k < NX; k++) xt[k] = x[k] + e[k];
        derivatives(b, p, xt, f);
    }
    return error;
}

/* x -> y over dt by radau, halving the substep where Newton does not converge */
static BlockStatus advance(Block *b, Plant *p, const double *x, double dt, double *y, int depth) {
    if (radau(b, p, x, dt, y, NULL) == BLOCK_OK) return BLOCK_OK;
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

#define MAX_EVENTS 32 /* stop events located per substep */

/* The cubic through g(0) = g0, g(1) = g1 with slopes d0, d1, at s; its slope in *slope */
static double hermite(double g0, double d0, double g1, double d1, double s, double *slope) {
    const double s2 = s * s, s3 = s2 * s;
    *slope = (6 * s2 - 6 * s) * g0 + (3 * s2 - 4 * s + 1) * d0 + (6 * s - 6 * s2) * g1 + (3 * s2 - 2 * s) * d1;
    return (2 * s3 - 3 * s2 + 1) * g0 + (s3 - 2 * s2 + s) * d0 + (-2 * s3 + 3 * s2) * g1 + (s3 - s2) * d1;
}

/* The earliest fraction s in (0, 1] of the substep x -> y (length dt, the stops' branches held)
 * where a joint's engagement changes sign against its branch (sampled on the cubic through
 * both ends' positions and velocities, so that a contact that begins and ends within the
 * substep is seen too; the end exact); 2 if none. The joint in *joint. */
static double stop_event(const Block *b, const Plant *p, const double *x, const double *y, double dt,
                         int *joint) {
    double first = 2.0;
    for (int j = 0; j < NJ; j++) {
        if (!stops_matter(b, j)) continue;
        for (int k = 1; k <= 16 && k / 16.0 < first; k++) {
            double slope;
            const double q = k == 16 ? y[j] : hermite(x[j], dt * x[NJ + j], y[j], dt * y[NJ + j], k / 16.0, &slope);
            const double qd = k == 16 ? y[NJ + j] : slope / dt;
            if ((stop_engagement(b, j, q, qd) > 0) != p->stop_on[j]) {
                first = k / 16.0;
                *joint = j;
            }
        }
    }
    return first;
}

/* The instant t in (0, left] after from where joint j's engagement changes sign (the event the
 * cubic saw near s left): the Illinois method on the engagement along the substeps from `from`,
 * the bracket's end past the event returned, the state there in at (so the next substep's
 * branch is the new one). -1 if no change is found, -2 if a substep did not converge. */
static double event_time(Block *b, Plant *p, const double *from, const double *y, double left, int j,
                         double s, double *at) {
    const int branch = p->stop_on[j];
    double t0 = 0.0, g0 = stop_engagement(b, j, from[j], from[NJ + j]), t1 = left, trial[NX];
    memcpy(at, y, sizeof trial);
    if (s < 1.0) { /* the cubic's sample, if the substeps agree */
        if (advance(b, p, from, s * left, trial, 0) != BLOCK_OK) return -2;
        if ((stop_engagement(b, j, trial[j], trial[NJ + j]) > 0) != branch) {
            t1 = s * left;
            memcpy(at, trial, sizeof trial);
        }
    }
    double g1 = stop_engagement(b, j, at[j], at[NJ + j]);
    if ((g1 > 0) == branch) return -1;
    for (int k = 0; k < 100 && t1 - t0 > 1e-12 * left; k++) {
        double t = t1 - g1 * (t1 - t0) / (g1 - g0);
        if (!(t > t0 && t < t1)) t = 0.5 * (t0 + t1);
        if (advance(b, p, from, t, trial, 0) != BLOCK_OK) return -2;
        const double g = stop_engagement(b, j, trial[j], trial[NJ + j]);
        if ((g > 0) != branch) { /* past the event: the new end */
            t1 = t, g1 = g, g0 *= 0.5;
            memcpy(at, trial, sizeof trial);
        } else {
            t0 = t, g0 = g, g1 *= 0.5;
        }
    }
    return t1;
}

static int in_contact(const Block *b, const double *x);

/* x -> y in a stop: a substep of at most left whose local error is within CONTACT_TOL (its
 * length in *h), the next one's length from this one's error. A contact's damper brakes the
 * joint's effective inertia (1 / (M^-1)_jj, on a long chain far below the M_jj it is sized
 * on) at rates up to 1e6 /s: L-stable Radau IIA stays stable on any substep, but is accurate
 * only on substeps that resolve the transient, which only the estimate knows. */
static BlockStatus contact_substep(Block *b, Plant *p, const double *x, double left, double *y, double *h) {
    double t = fmin(left, p->contact_dt), error = 0;
    for (int k = 0; k < 200 && t > 1e-15 * left; k++) {
        const BlockStatus s = radau(b, p, x, t, y, &error);
        const double grow = s != BLOCK_OK ? 0.25 : error > 0 ? fmin(4.0, fmax(0.2, 0.9 * pow(error, -0.25))) : 4.0;
        if (s == BLOCK_OK && error <= 1.0) {
            *h = t;
            p->contact_dt = grow >= 1.0 && grow <= 1.2 ? t : fmax(t * grow, 1e-12); /* kept: no new LU */
            return BLOCK_OK;
        }
        t *= fmin(grow, 0.9);
    }
    b->log(b, BLOCK_ERROR, "Plant: the solver did not converge");
    return BLOCK_ERROR;
}

/* x -> y over dt with each stop event (an entry, the damper's clamp) located: a substep
 * holds the stops' branches of its start (stop_branches), so it integrates a smooth right-hand
 * side, and ends where a branch changes, the next one starting there with the new branch. */
static BlockStatus through_stops(Block *b, Plant *p, const double *x, double dt, double *y) {
    double from[NX], at[NX], left = dt;
    int j = 0, events = 0;
    memcpy(from, x, sizeof from);
    for (;;) {
        stop_branches(b, p, from);
        double h = left;
        if (in_contact(b, from) ? contact_substep(b, p, from, left, y, &h) != BLOCK_OK
                                : advance(b, p, from, h, y, 0) != BLOCK_OK)
            return BLOCK_ERROR;
        const double s = events < MAX_EVENTS ? stop_event(b, p, from, y, h, &j) : 2.0;
        double t = h;
        if (s <= 1.0) {
            t = event_time(b, p, from, y, h, j, s, at);
            if (t == -2) return BLOCK_ERROR;
            if (t > 0) events++; else t = h; /* not found: y, across it */
        }
        if (t == h && h == left) return BLOCK_OK;
        memcpy(from, t == h ? y : at, sizeof from);
        left -= t;
        if (left <= 1e-12 * dt) {
            memcpy(y, from, sizeof from);
            return BLOCK_OK;
        }
    }
}

/* Whether a joint is inside one of its stops at x */
static int in_contact(const Block *b, const double *x) {
    for (int j = 0; j < NJ; j++)
        if (stops_matter(b, j) && (x[j] > b->r[V_PosMax + j] || x[j] < b->r[V_PosMin + j])) return 1;
    return 0;
}

/* Outside a step (model exchange, the outputs) the stops act by their law alone. */
static void stops_act(Plant *p) {
    for (int j = 0; j < NJ; j++) p->stop_on[j] = STOP_LAW;
}

/* x over n substeps of dt; where a joint reverses (and the Coulomb friction turns around over
 * a few FrictionVelocity), the substep redone in FINE, or the kink of the friction would cost
 * the order. Whether a joint passed its index sensor, into index. */
static BlockStatus substeps_of(Block *b, Plant *p, double *x, int n, double dt, int *index) {
    double y[NX], fine[NX];
    for (int step = 0; step < n; step++) {
        if (through_stops(b, p, x, dt, y) != BLOCK_OK) return BLOCK_ERROR;
        if (near_reversal(b, x, y)) {
            memcpy(fine, x, sizeof fine);
            for (int k = 0; k < FINE; k++) {
                if (through_stops(b, p, fine, dt / FINE, y) != BLOCK_OK) return BLOCK_ERROR;
                memcpy(fine, y, sizeof fine);
            }
        }
        for (int j = 0; j < NJ; j++) index[j] |= crossed(x[j], y[j], b->r[V_IndexPos + j]);
        memcpy(x, y, sizeof y);
    }
    return BLOCK_OK;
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
    double x[NX];
    int index[NJ] = {0};
    load_state(b, x);
    const BlockStatus status = substeps_of(b, p, x, n, h / n, index);
    stops_act(p);
    if (status != BLOCK_OK) return status;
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
