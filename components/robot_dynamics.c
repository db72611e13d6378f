/* Rigid-body dynamics of a kinematic tree in plain C: Featherstone's recursive Newton-Euler
 * (RNEA), articulated-body (ABA) and composite-rigid-body (CRBA) algorithms, with the same
 * joint model as pinocchio's RevoluteUnaligned / PrismaticUnaligned joints and its armature.
 * Plain C so that an FMU's sources/ rebuild it with nothing but a C compiler; the tests check
 * it against pinocchio's aba, rnea and crba.
 *
 * Spatial vectors are (angular; linear) in the body's joint frame, about its origin. A body's
 * pose in its parent's frame is (R, p): x_parent = R x_child + p. */
#include "robot_dynamics.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef double Mat6[36]; /* row-major */

typedef struct {
    int parent, type;
    double axis[3];     /* unit */
    double R0[9], p0[3]; /* placement of the joint frame in the parent's at q = 0 */
    Mat6 inertia;       /* spatial inertia in the joint frame */
    double armature;
} Body;

struct RobotDynamics {
    int n;
    double gravity[3];
    Body *body;
    /* workspace, per body */
    Mat6 *X;            /* motion transform parent -> body at the current q */
    double (*pos)[3];   /* its translation: the body's origin in the parent's frame */
    double (*v)[6], (*a)[6], (*f)[6], (*c)[6], (*U)[6], (*S)[6];
    Mat6 *IA;
    double *D, *u, *M, *rhs, *A; /* A: the reduced mass matrix of rd_forward_coupled */
    double *T, *bias, *xdd;        /* rd_forward_locked's coupling, the bias forces, its result */
    int *idx, *col; /* rd_forward_locked's free joints; the coordinate each body follows */
    int *lambda, *mark, ltl; /* the coordinates' tree (parent coordinate, -1: none); whether rd->A
                              * holds T'MT = L'L by that tree (ltl) or L L' dense */
};

/* ------------------------------------------------------------------ small linear algebra */

static void rot_axis(const double a[3], double q, double R[9]) { /* Rodrigues */
    const double c = cos(q), s = sin(q), t = 1 - c;
    R[0] = t * a[0] * a[0] + c;        R[1] = t * a[0] * a[1] - s * a[2]; R[2] = t * a[0] * a[2] + s * a[1];
    R[3] = t * a[0] * a[1] + s * a[2]; R[4] = t * a[1] * a[1] + c;        R[5] = t * a[1] * a[2] - s * a[0];
    R[6] = t * a[0] * a[2] - s * a[1]; R[7] = t * a[1] * a[2] + s * a[0]; R[8] = t * a[2] * a[2] + c;
}

static void mat3_mul(const double A[9], const double B[9], double C[9]) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

static void mat6_vec(const double *A, const double *x, double *y) {
    for (int i = 0; i < 6; i++) {
        double s = 0;
        for (int k = 0; k < 6; k++) s += A[6 * i + k] * x[k];
        y[i] = s;
    }
}

/* y = X x and y = X^T x for a motion transform X = [E 0; -E [p]x E]: its zero block skipped */
static void motion_vec(const double *X, const double *x, double *y) {
    for (int i = 0; i < 3; i++) y[i] = X[6 * i] * x[0] + X[6 * i + 1] * x[1] + X[6 * i + 2] * x[2];
    for (int i = 3; i < 6; i++) {
        double s = 0;
        for (int k = 0; k < 6; k++) s += X[6 * i + k] * x[k];
        y[i] = s;
    }
}

static void mat6T_vec(const double *X, const double *x, double *y) { /* X^T x */
    for (int i = 0; i < 3; i++) {
        double s = 0;
        for (int k = 0; k < 6; k++) s += X[6 * k + i] * x[k];
        y[i] = s;
    }
    for (int i = 3; i < 6; i++) y[i] = X[18 + i] * x[3] + X[24 + i] * x[4] + X[30 + i] * x[5];
}

/* 3 x 3 helpers of add_congruent, row-major */
static void rotate3(const double *E, const double *S, double *out) { /* E^T S E */
    double t[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) t[3 * i + j] = S[3 * i] * E[j] + S[3 * i + 1] * E[3 + j] + S[3 * i + 2] * E[6 + j];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) out[3 * i + j] = E[i] * t[j] + E[3 + i] * t[3 + j] + E[6 + i] * t[6 + j];
}

/* B += X^T A X: a spatial inertia A (symmetric) of a body moved into its parent's frame. X is
 * the motion transform [E 0; -E [p]x E] = diag(E, E) [1 0; -[p]x 1]: the rotation of A's three
 * blocks (E^T A_ij E), then the translation by cross products with p, about 200 multiplications
 * where the 6 x 6 products took 324 (Featherstone's, RBDA 2.13). */
static void add_congruent(const double *X, const double *p, const double *A, double *B) {
    double E[9], S[9], P[9], Q[9], Rm[9], W[9], Y[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) E[3 * i + j] = X[6 * i + j];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) S[3 * i + j] = A[6 * i + j];
    rotate3(E, S, P);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) S[3 * i + j] = A[6 * i + j + 3];
    rotate3(E, S, Q);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) S[3 * i + j] = A[6 * (i + 3) + j + 3];
    rotate3(E, S, Rm);
    for (int j = 0; j < 3; j++) { /* W = [p]x Rm, Y = [p]x Q^T, by columns */
        const double r[3] = {Rm[j], Rm[3 + j], Rm[6 + j]}, q[3] = {Q[3 * j], Q[3 * j + 1], Q[3 * j + 2]};
        W[j] = p[1] * r[2] - p[2] * r[1], W[3 + j] = p[2] * r[0] - p[0] * r[2], W[6 + j] = p[0] * r[1] - p[1] * r[0];
        Y[j] = p[1] * q[2] - p[2] * q[1], Y[3 + j] = p[2] * q[0] - p[0] * q[2], Y[6 + j] = p[0] * q[1] - p[1] * q[0];
    }
    for (int i = 0; i < 3; i++) {
        const double *w = W + 3 * i; /* row i of W [p]x: w x p */
        const double v[3] = {w[1] * p[2] - w[2] * p[1], w[2] * p[0] - w[0] * p[2], w[0] * p[1] - w[1] * p[0]};
        for (int j = 0; j < 3; j++) {
            const double b12 = Q[3 * i + j] + W[3 * i + j];
            B[6 * i + j] += P[3 * i + j] + Y[3 * i + j] + Y[3 * j + i] - v[j];
            B[6 * i + j + 3] += b12;
            B[6 * (j + 3) + i] += b12;
            B[6 * (i + 3) + j + 3] += Rm[3 * i + j];
        }
    }
}

static double dot6(const double *a, const double *b) {
    double s = 0;
    for (int k = 0; k < 6; k++) s += a[k] * b[k];
    return s;
}

static void cross3(const double *a, const double *b, double *c) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

/* v x u for motions: (w x uw; w x uv + vv x uw) */
static void cross_motion(const double *v, const double *u, double *out) {
    double t[3];
    cross3(v, u, out);
    cross3(v, u + 3, out + 3);
    cross3(v + 3, u, t);
    for (int k = 0; k < 3; k++) out[3 + k] += t[k];
}

/* v x* f for forces: (w x fn + vv x ff; w x ff) */
static void cross_force(const double *v, const double *f, double *out) {
    double t[3];
    cross3(v, f, out);
    cross3(v + 3, f + 3, t);
    for (int k = 0; k < 3; k++) out[k] += t[k];
    cross3(v, f + 3, out + 3);
}

/* The motion transform from the parent's frame to a child at pose (R, p):
 * w_c = R^T w_p, v_c = R^T (v_p - p x w_p). */
static void motion_transform(const double R[9], const double p[3], double *X) {
    memset(X, 0, sizeof(Mat6));
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) X[6 * i + j] = X[6 * (i + 3) + j + 3] = R[3 * j + i];
    const double px[9] = {0, -p[2], p[1], p[2], 0, -p[0], -p[1], p[0], 0};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double s = 0;
            for (int k = 0; k < 3; k++) s += R[3 * k + i] * px[3 * k + j];
            X[6 * (i + 3) + j] = -s;
        }
}

/* ------------------------------------------------------------------------------ the model */

RobotDynamics *rd_create(int n, const int *parent, const int *type, const double *axis,
                         const double *origin, const double *inertia, const double *armature,
                         const double *gravity, char *error, int len) {
    if (n < 1) {
        snprintf(error, (size_t)len, "no joints");
        return NULL;
    }
    RobotDynamics *rd = calloc(1, sizeof *rd);
    if (!rd) goto out_of_memory;
    rd->n = n;
    memcpy(rd->gravity, gravity, sizeof rd->gravity);
    const size_t N = (size_t)n;
    rd->body = calloc(N, sizeof *rd->body);
    rd->X = calloc(N, sizeof *rd->X);
    rd->pos = calloc(N, sizeof *rd->pos);
    rd->IA = calloc(N, sizeof *rd->IA);
    rd->v = calloc(N, sizeof *rd->v);
    rd->a = calloc(N, sizeof *rd->a);
    rd->f = calloc(N, sizeof *rd->f);
    rd->c = calloc(N, sizeof *rd->c);
    rd->U = calloc(N, sizeof *rd->U);
    rd->S = calloc(N, sizeof *rd->S);
    rd->D = calloc(N, sizeof *rd->D);
    rd->u = calloc(N, sizeof *rd->u);
    rd->M = calloc(N * N, sizeof *rd->M);
    rd->rhs = calloc(N, sizeof *rd->rhs);
    rd->A = calloc(N * N, sizeof *rd->A);
    rd->idx = calloc(N, sizeof *rd->idx);
    rd->col = calloc(N, sizeof *rd->col);
    rd->lambda = calloc(N, sizeof *rd->lambda);
    rd->mark = calloc(N, sizeof *rd->mark);
    rd->T = calloc(N * N, sizeof *rd->T);
    rd->bias = calloc(N, sizeof *rd->bias);
    rd->xdd = calloc(N, sizeof *rd->xdd);
    if (!rd->body || !rd->X || !rd->pos || !rd->IA || !rd->v || !rd->a || !rd->f || !rd->c || !rd->U ||
        !rd->S || !rd->D || !rd->u || !rd->M || !rd->rhs || !rd->A || !rd->idx || !rd->col || !rd->lambda || !rd->mark || !rd->T || !rd->bias || !rd->xdd)
        goto out_of_memory;
    for (int j = 0; j < n; j++) {
        Body *b = &rd->body[j];
        if (parent[j] < -1 || parent[j] >= j) {
            snprintf(error, (size_t)len, "joint %d: parent %d must be 0 (the base) or a joint "
                     "before it", j + 1, parent[j] + 1);
            goto invalid;
        }
        if (type[j] != RD_REVOLUTE && type[j] != RD_PRISMATIC) {
            snprintf(error, (size_t)len, "joint %d: unknown joint type %d", j + 1, type[j]);
            goto invalid;
        }
        b->parent = parent[j];
        b->type = type[j];
        const double *ax = axis + 3 * j;
        const double norm = sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2]);
        if (!(norm >= 1e-12) || !isfinite(norm)) {
            snprintf(error, (size_t)len, "joint %d: the axis is zero or not finite", j + 1);
            goto invalid;
        }
        for (int k = 0; k < 3; k++) b->axis[k] = ax[k] / norm;
        double *S = rd->S[j];
        for (int k = 0; k < 3; k++) {
            S[k] = b->type == RD_REVOLUTE ? b->axis[k] : 0.0;
            S[3 + k] = b->type == RD_PRISMATIC ? b->axis[k] : 0.0;
        }
        /* URDF's rpy: R = Rz(yaw) Ry(pitch) Rx(roll) */
        const double *o = origin + 6 * j;
        const double ex[3] = {1, 0, 0}, ey[3] = {0, 1, 0}, ez[3] = {0, 0, 1};
        double Rx[9], Ry[9], Rz[9], Rzy[9];
        rot_axis(ex, o[3], Rx);
        rot_axis(ey, o[4], Ry);
        rot_axis(ez, o[5], Rz);
        mat3_mul(Rz, Ry, Rzy);
        mat3_mul(Rzy, Rx, b->R0);
        memcpy(b->p0, o, 3 * sizeof(double));
        const double *in = inertia + 10 * j;
        const double m = in[0], *c = in + 1;
        if (!(m >= 0)) {
            snprintf(error, (size_t)len, "joint %d: negative mass", j + 1);
            goto invalid;
        }
        /* about the origin: I_o = I_c + m (|c|^2 1 - c c^T); coupling m [c]x */
        const double Ic[9] = {in[4], in[5], in[7], in[5], in[6], in[8], in[7], in[8], in[9]};
        const double cx[9] = {0, -c[2], c[1], c[2], 0, -c[0], -c[1], c[0], 0};
        const double cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
        double *I = b->inertia;
        for (int r = 0; r < 3; r++)
            for (int k = 0; k < 3; k++) {
                I[6 * r + k] = Ic[3 * r + k] + m * ((r == k) * cc - c[r] * c[k]);
                I[6 * r + k + 3] = m * cx[3 * r + k];
                I[6 * (r + 3) + k] = -m * cx[3 * r + k];
                I[6 * (r + 3) + k + 3] = m * (r == k);
            }
        b->armature = armature[j];
    }
    return rd;
out_of_memory:
    snprintf(error, (size_t)len, "out of memory");
invalid:
    rd_free(rd);
    return NULL;
}

void rd_free(RobotDynamics *rd) {
    if (!rd) return;
    free(rd->col);
    free(rd->lambda);
    free(rd->mark);
    free(rd->T);
    free(rd->bias);
    free(rd->xdd);
    free(rd->body);
    free(rd->X);
    free(rd->pos);
    free(rd->IA);
    free(rd->v);
    free(rd->a);
    free(rd->f);
    free(rd->c);
    free(rd->U);
    free(rd->S);
    free(rd->D);
    free(rd->u);
    free(rd->M);
    free(rd->rhs);
    free(rd->A);
    free(rd->idx);
    free(rd);
}

/* X[j] for the configuration q: the placement, then the joint's own motion */
static void kinematics(RobotDynamics *rd, const double *q) {
    for (int j = 0; j < rd->n; j++) {
        const Body *b = &rd->body[j];
        double R[9], p[3];
        if (b->type == RD_REVOLUTE) {
            double Rq[9];
            rot_axis(b->axis, q[j], Rq);
            mat3_mul(b->R0, Rq, R);
            memcpy(p, b->p0, sizeof p);
        } else {
            memcpy(R, b->R0, sizeof R);
            for (int k = 0; k < 3; k++)
                p[k] = b->p0[k] + q[j] * (b->R0[3 * k] * b->axis[0] + b->R0[3 * k + 1] * b->axis[1] +
                                          b->R0[3 * k + 2] * b->axis[2]);
        }
        motion_transform(R, p, rd->X[j]);
        memcpy(rd->pos[j], p, sizeof p);
    }
}

/* the base's spatial acceleration: gravity as an upward acceleration of the base */
static void base_acceleration(const RobotDynamics *rd, double *a0) {
    a0[0] = a0[1] = a0[2] = 0;
    for (int k = 0; k < 3; k++) a0[3 + k] = -rd->gravity[k];
}

/* RNEA at the configuration kinematics() last set */
static void rnea(RobotDynamics *rd, const double *qd, const double *qdd, double *tau) {
    const int n = rd->n;
    double a0[6], zero[6] = {0}, t[6], Iv[6];
    base_acceleration(rd, a0);
    for (int j = 0; j < n; j++) {
        const int p = rd->body[j].parent;
        const double *S = rd->S[j];
        double *v = rd->v[j], *a = rd->a[j];
        motion_vec(rd->X[j], p < 0 ? zero : rd->v[p], v);
        motion_vec(rd->X[j], p < 0 ? a0 : rd->a[p], a);
        double vJ[6];
        for (int k = 0; k < 6; k++) {
            vJ[k] = S[k] * qd[j];
            v[k] += vJ[k];
            a[k] += S[k] * qdd[j];
        }
        cross_motion(v, vJ, t);
        for (int k = 0; k < 6; k++) a[k] += t[k];
        mat6_vec(rd->body[j].inertia, a, rd->f[j]);
        mat6_vec(rd->body[j].inertia, v, Iv);
        cross_force(v, Iv, t);
        for (int k = 0; k < 6; k++) rd->f[j][k] += t[k];
    }
    for (int j = n - 1; j >= 0; j--) {
        tau[j] = dot6(rd->S[j], rd->f[j]) + rd->body[j].armature * qdd[j];
        const int p = rd->body[j].parent;
        if (p >= 0) {
            mat6T_vec(rd->X[j], rd->f[j], t);
            for (int k = 0; k < 6; k++) rd->f[p][k] += t[k];
        }
    }
}

void rd_inverse(RobotDynamics *rd, const double *q, const double *qd, const double *qdd,
                double *tau) {
    kinematics(rd, q);
    rnea(rd, qd, qdd, tau);
}

void rd_forward(RobotDynamics *rd, const double *q, const double *qd, const double *tau,
                double *qdd) {
    const int n = rd->n;
    kinematics(rd, q);
    double zero[6] = {0}, t[6], Iv[6];
    for (int j = 0; j < n; j++) { /* velocities, bias accelerations and forces */
        const int p = rd->body[j].parent;
        double *v = rd->v[j], vJ[6];
        motion_vec(rd->X[j], p < 0 ? zero : rd->v[p], v);
        for (int k = 0; k < 6; k++) {
            vJ[k] = rd->S[j][k] * qd[j];
            v[k] += vJ[k];
        }
        cross_motion(v, vJ, rd->c[j]);
        memcpy(rd->IA[j], rd->body[j].inertia, sizeof(Mat6));
        mat6_vec(rd->body[j].inertia, v, Iv);
        cross_force(v, Iv, rd->f[j]); /* the articulated bias force pA */
    }
    for (int j = n - 1; j >= 0; j--) { /* articulated inertias, tip to base */
        const double *S = rd->S[j];
        double *U = rd->U[j];
        mat6_vec(rd->IA[j], S, U);
        rd->D[j] = dot6(S, U) + rd->body[j].armature;
        rd->u[j] = tau[j] - dot6(S, rd->f[j]);
        const int p = rd->body[j].parent;
        if (p < 0) continue;
        Mat6 Ia;
        double pa[6];
        for (int r = 0; r < 6; r++)
            for (int k = 0; k < 6; k++) Ia[6 * r + k] = rd->IA[j][6 * r + k] - U[r] * U[k] / rd->D[j];
        mat6_vec(Ia, rd->c[j], pa);
        for (int k = 0; k < 6; k++) pa[k] += rd->f[j][k] + U[k] * rd->u[j] / rd->D[j];
        add_congruent(rd->X[j], rd->pos[j], Ia, rd->IA[p]);
        mat6T_vec(rd->X[j], pa, t);
        for (int k = 0; k < 6; k++) rd->f[p][k] += t[k];
    }
    double a0[6];
    base_acceleration(rd, a0);
    for (int j = 0; j < n; j++) { /* accelerations, base to tip */
        const int p = rd->body[j].parent;
        double *a = rd->a[j];
        motion_vec(rd->X[j], p < 0 ? a0 : rd->a[p], a);
        for (int k = 0; k < 6; k++) a[k] += rd->c[j][k];
        qdd[j] = (rd->u[j] - dot6(rd->U[j], a)) / rd->D[j];
        for (int k = 0; k < 6; k++) a[k] += rd->S[j][k] * qdd[j];
    }
}

/* The joint-space inertia M into rd->M (n x n, row-major), by CRBA, at the configuration
 * kinematics() last set. */
static void mass_matrix(RobotDynamics *rd) {
    const int n = rd->n;
    for (int j = 0; j < n; j++) memcpy(rd->IA[j], rd->body[j].inertia, sizeof(Mat6));
    for (int j = n - 1; j >= 0; j--) /* composite inertias */
        if (rd->body[j].parent >= 0) add_congruent(rd->X[j], rd->pos[j], rd->IA[j], rd->IA[rd->body[j].parent]);
    for (int j = 0; j < n; j++) {
        double F[6], t[6];
        mat6_vec(rd->IA[j], rd->S[j], F);
        rd->M[j * n + j] = dot6(rd->S[j], F) + rd->body[j].armature;
        for (int i = j; rd->body[i].parent >= 0;) {
            mat6T_vec(rd->X[i], F, t);
            memcpy(F, t, sizeof F);
            i = rd->body[i].parent;
            rd->M[i * n + j] = rd->M[j * n + i] = dot6(rd->S[i], F);
        }
    }
}

/* The coordinates' tree of A = T'MT in rd->A (its lower triangle, m coordinates, rd->col set):
 * a coordinate's parent is that of the nearest body above its first body that follows one.
 * Returns whether every parent comes before its child, A is nonzero only between a coordinate
 * and those above it (a robot's branches: legs, arms, a gripper's fingers on its wrist), where
 * L'L by the tree has no fill-in (Featherstone, RBDA 6.5), and the branches are short enough
 * to gain (on average at most m / 4 coordinates above one). */
static int coordinate_tree(RobotDynamics *rd, int m) {
    const int n = rd->n;
    int *lambda = rd->lambda, *mark = rd->mark;
    for (int r = 0; r < m; r++) lambda[r] = -2; /* not seen */
    for (int i = 0; i < n; i++) {
        const int r = rd->col[i];
        if (r < 0 || lambda[r] != -2) continue;
        int l = rd->body[i].parent;
        while (l >= 0 && rd->col[l] < 0) l = rd->body[l].parent;
        lambda[r] = l >= 0 ? rd->col[l] : -1;
        if (lambda[r] >= r) return 0;
    }
    long depths = 0; /* a long chain gains nothing: the dense factor, and inverse, are cheaper */
    for (int r = 0; r < m; r++) {
        if (lambda[r] == -2) return 0;
        for (int k = lambda[r]; k >= 0; k = lambda[k]) depths++;
    }
    if (4 * depths > (long)m * m) return 0;
    for (int r = 0; r < m; r++) mark[r] = -1;
    for (int r = 0; r < m; r++) {
        for (int k = lambda[r]; k >= 0; k = lambda[k]) mark[k] = r;
        for (int k = 0; k < r; k++)
            if (rd->A[r * m + k] != 0 && mark[k] != r) return 0;
    }
    return 1;
}

/* A = L'L in place by the coordinates' tree (RBDA table 6.3); 0 if A is not positive definite */
static int ltl_factor(RobotDynamics *rd, int m) {
    double *A = rd->A;
    const int *lambda = rd->lambda;
    for (int k = m - 1; k >= 0; k--) {
        if (!(A[k * m + k] > 0)) return 0;
        A[k * m + k] = sqrt(A[k * m + k]);
        for (int i = lambda[k]; i >= 0; i = lambda[i]) A[k * m + i] /= A[k * m + k];
        for (int i = lambda[k]; i >= 0; i = lambda[i])
            for (int j = i; j >= 0; j = lambda[j]) A[i * m + j] -= A[k * m + i] * A[k * m + j];
    }
    return 1;
}

/* The Cholesky factor of A = T' M T into rd->A (its lower triangle), M by CRBA at the
 * configuration kinematics() last set; 0 if A
 * is singular. A over the one coordinate each body follows and the pairs of bodies on one
 * branch (M is zero for the others): O(n depth), where the dense product was O(m^2 n) and made
 * mimic joints cost far more than their count. */
static int reduced_mass(RobotDynamics *rd, const double *T, int m) {
    const int n = rd->n;
    double *A = rd->A, *M = rd->M;
    int *col = rd->col;
    mass_matrix(rd);
    for (int i = 0; i < n; i++) {
        col[i] = -1;
        for (int r = 0; r < m && col[i] < 0; r++)
            if (T[i * m + r] != 0) col[i] = r;
    }
    for (int r = 0; r < m; r++)
        for (int k = 0; k <= r; k++) A[r * m + k] = 0;
    for (int i = 0; i < n; i++) {
        const int r = col[i];
        if (r < 0) continue;
        const double t = T[i * m + r];
        A[r * m + r] += t * t * M[i * n + i];
        for (int l = rd->body[i].parent; l >= 0; l = rd->body[l].parent) { /* (i, l) and (l, i) */
            const int k = col[l];
            if (k < 0) continue;
            const double v = t * M[i * n + l] * T[l * m + k];
            if (k == r) A[r * m + r] += 2 * v;
            else A[(r > k ? r : k) * m + (r > k ? k : r)] += v;
        }
    }
    rd->ltl = coordinate_tree(rd, m);
    if (rd->ltl) return ltl_factor(rd, m);
    for (int r = 0; r < m; r++) /* Cholesky: the reduced mass matrix is positive definite */
        for (int k = 0; k <= r; k++) {
            double s = A[r * m + k];
            for (int l = 0; l < k; l++) s -= A[r * m + l] * A[k * m + l];
            if (k < r) A[r * m + k] = s / A[k * m + k];
            else if (s > 0) A[r * m + r] = sqrt(s);
            else return 0;
        }
    return 1;
}

/* x := A^-1 x by the factor in rd->A: L' y = x, then L x = y by the tree (ltl), else
 * L y = x, then L' x = y */
static void reduced_solve(const RobotDynamics *rd, int m, double *x) {
    const double *A = rd->A;
    if (rd->ltl) {
        const int *lambda = rd->lambda;
        for (int k = m - 1; k >= 0; k--) {
            x[k] /= A[k * m + k];
            for (int i = lambda[k]; i >= 0; i = lambda[i]) x[i] -= A[k * m + i] * x[k];
        }
        for (int k = 0; k < m; k++) {
            for (int i = lambda[k]; i >= 0; i = lambda[i]) x[k] -= A[k * m + i] * x[i];
            x[k] /= A[k * m + k];
        }
        return;
    }
    for (int r = 0; r < m; r++) {
        for (int l = 0; l < r; l++) x[r] -= A[r * m + l] * x[l];
        x[r] /= A[r * m + r];
    }
    for (int r = m - 1; r >= 0; r--) {
        for (int l = r + 1; l < m; l++) x[r] -= A[l * m + r] * x[l];
        x[r] /= A[r * m + r];
    }
}

void rd_forward_coupled(RobotDynamics *rd, const double *q, const double *qd, const double *tau,
                        const double *T, int m, double *x) {
    const int n = rd->n;
    double *bias = rd->bias;
    for (int j = 0; j < n; j++) rd->rhs[j] = 0;
    kinematics(rd, q); /* once for both: RNEA's bias and CRBA's mass */
    rnea(rd, qd, rd->rhs, bias); /* C qd + g */
    if (!reduced_mass(rd, T, m)) { /* NaN: singular, the shell says so */
        for (int r = 0; r < m; r++) x[r] = NAN;
        return;
    }
    for (int r = 0; r < m; r++) x[r] = 0;
    for (int i = 0; i < n; i++) /* x = T' (tau - bias) */
        if (rd->col[i] >= 0) x[rd->col[i]] += T[i * m + rd->col[i]] * (tau[i] - bias[i]);
    reduced_solve(rd, m, x);
}

int rd_reduced_mass_inverse(RobotDynamics *rd, const double *q, const double *T, int m,
                            double *inverse) {
    kinematics(rd, q);
    if (!reduced_mass(rd, T, m)) return 0;
    const double *L = rd->A;
    double *x = rd->rhs;
    if (rd->ltl) { /* a solve a column: O(m depth) each */
        for (int c = 0; c < m; c++) {
            for (int r = 0; r < m; r++) x[r] = r == c;
            reduced_solve(rd, m, x);
            for (int r = 0; r < m; r++) inverse[r * m + c] = x[r];
        }
        return 1;
    }
    for (int c = 0; c < m; c++) { /* column c of A^-1 below the diagonal: L y = e_c is zero */
        for (int r = c; r < m; r++) { /* above c, and rows c.. of L' x = y need no others */
            double v = r == c;
            for (int l = c; l < r; l++) v -= L[r * m + l] * x[l];
            x[r] = v / L[r * m + r];
        }
        for (int r = m - 1; r >= c; r--) {
            double v = x[r];
            for (int l = r + 1; l < m; l++) v -= L[l * m + r] * x[l];
            x[r] = v / L[r * m + r];
            inverse[r * m + c] = inverse[c * m + r] = x[r]; /* A^-1 is symmetric */
        }
    }
    return 1;
}

void rd_forward_locked(RobotDynamics *rd, const double *q, const double *qd, const double *tau,
                       const int *locked, double *qdd) {
    const int n = rd->n;
    int nf = 0, *idx = rd->idx;
    for (int j = 0; j < n; j++)
        if (!locked[j]) idx[nf++] = j;
    double *T = rd->T; /* the free joints' columns of the identity */
    memset(T, 0, (size_t)n * (size_t)(nf ? nf : 1) * sizeof *T);
    for (int r = 0; r < nf; r++) T[idx[r] * nf + r] = 1.0;
    rd_forward_coupled(rd, q, qd, tau, T, nf, rd->xdd);
    for (int j = 0; j < n; j++) qdd[j] = 0.0;
    for (int r = 0; r < nf; r++) qdd[idx[r]] = rd->xdd[r];
}

/* --------------------------------------------------------------------------- stage systems */

struct RdStage {
    int n, complex; /* whether the last factor had an imaginary part */
    Mat6 *X, *IAr, *IAi;  /* the factor's pose; the articulated inertias, real and imaginary */
    double (*pos)[3], (*Ur)[6], (*Ui)[6], *Dr, *Di; /* U = IA S and 1 / (S' U + armature + a) */
    double (*pr)[6], (*pi)[6], *wr, *wi;            /* a solve's bias forces and u / D */
    int *locked;
};

RdStage *rd_stage_create(int n) {
    RdStage *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    const size_t N = (size_t)n;
    s->n = n;
    s->X = calloc(N, sizeof *s->X);
    s->IAr = calloc(N, sizeof *s->IAr);
    s->IAi = calloc(N, sizeof *s->IAi);
    s->pos = calloc(N, sizeof *s->pos);
    s->Ur = calloc(N, sizeof *s->Ur);
    s->Ui = calloc(N, sizeof *s->Ui);
    s->pr = calloc(N, sizeof *s->pr);
    s->pi = calloc(N, sizeof *s->pi);
    s->Dr = calloc(N, sizeof *s->Dr);
    s->Di = calloc(N, sizeof *s->Di);
    s->wr = calloc(N, sizeof *s->wr);
    s->wi = calloc(N, sizeof *s->wi);
    s->locked = calloc(N, sizeof *s->locked);
    if (!s->X || !s->IAr || !s->IAi || !s->pos || !s->Ur || !s->Ui || !s->pr || !s->pi || !s->Dr ||
        !s->Di || !s->wr || !s->wi || !s->locked) {
        rd_stage_free(s);
        return NULL;
    }
    return s;
}

void rd_stage_free(RdStage *s) {
    if (!s) return;
    free(s->X);
    free(s->IAr);
    free(s->IAi);
    free(s->pos);
    free(s->Ur);
    free(s->Ui);
    free(s->pr);
    free(s->pi);
    free(s->Dr);
    free(s->Di);
    free(s->wr);
    free(s->wi);
    free(s->locked);
    free(s);
}

/* Ia = IA - U U' / D over the complex numbers (re, im parts), U U' / D symmetric */
static void articulated_rest(const double *IAr, const double *IAi, const double *Ur, const double *Ui,
                             double dr, double di, double *Iar, double *Iai) {
    for (int r = 0; r < 6; r++)
        for (int k = r; k < 6; k++) {
            const double wr = Ur[r] * Ur[k] - Ui[r] * Ui[k], wi = Ur[r] * Ui[k] + Ui[r] * Ur[k];
            Iar[6 * r + k] = Iar[6 * k + r] = IAr[6 * r + k] - (wr * dr - wi * di);
            Iai[6 * r + k] = Iai[6 * k + r] = IAi[6 * r + k] - (wr * di + wi * dr);
        }
}

int rd_stage_factor(RobotDynamics *rd, RdStage *s, const double *q, const double *a_re,
                    const double *a_im, const int *locked) {
    const int n = rd->n;
    kinematics(rd, q);
    memcpy(s->X, rd->X, (size_t)n * sizeof *s->X);
    memcpy(s->pos, rd->pos, (size_t)n * sizeof *s->pos);
    s->complex = a_im != NULL;
    for (int j = 0; j < n; j++) {
        memcpy(s->IAr[j], rd->body[j].inertia, sizeof(Mat6));
        memset(s->IAi[j], 0, sizeof(Mat6));
        s->locked[j] = locked && locked[j];
    }
    for (int j = n - 1; j >= 0; j--) { /* tip to base, as ABA's articulated inertias */
        const int p = rd->body[j].parent;
        Mat6 Iar, Iai;
        if (s->locked[j]) { /* welded: the whole inertia moves with the parent */
            memcpy(Iar, s->IAr[j], sizeof Iar);
            memcpy(Iai, s->IAi[j], sizeof Iai);
        } else {
            mat6_vec(s->IAr[j], rd->S[j], s->Ur[j]);
            if (s->complex) mat6_vec(s->IAi[j], rd->S[j], s->Ui[j]);
            const double dr = dot6(rd->S[j], s->Ur[j]) + rd->body[j].armature + a_re[j];
            const double di = s->complex ? dot6(rd->S[j], s->Ui[j]) + a_im[j] : 0.0, d2 = dr * dr + di * di;
            if (!(d2 > 0) || !isfinite(d2)) return 0;
            s->Dr[j] = dr / d2;
            s->Di[j] = -di / d2;
            if (p < 0) continue;
            if (s->complex) articulated_rest(s->IAr[j], s->IAi[j], s->Ur[j], s->Ui[j], s->Dr[j], s->Di[j], Iar, Iai);
            else
                for (int r = 0; r < 6; r++)
                    for (int k = r; k < 6; k++)
                        Iar[6 * r + k] = Iar[6 * k + r] = s->IAr[j][6 * r + k] - s->Ur[j][r] * s->Ur[j][k] * s->Dr[j];
        }
        if (p < 0) continue;
        add_congruent(s->X[j], s->pos[j], Iar, s->IAr[p]);
        if (s->complex) add_congruent(s->X[j], s->pos[j], Iai, s->IAi[p]);
    }
    return 1;
}

/* pA[p] += X' v (the imaginary part too where there is one) */
static void to_parent(const RdStage *s, int j, int p, const double *vr, const double *vi) {
    double t[6];
    mat6T_vec(s->X[j], vr, t);
    for (int k = 0; k < 6; k++) s->pr[p][k] += t[k];
    if (!s->complex) return;
    mat6T_vec(s->X[j], vi, t);
    for (int k = 0; k < 6; k++) s->pi[p][k] += t[k];
}

void rd_stage_solve(const RobotDynamics *rd, RdStage *s, double *xr, double *xi) {
    const int n = rd->n, cx = s->complex;
    double zero[6] = {0};
    for (int j = 0; j < n; j++) {
        memset(s->pr[j], 0, sizeof s->pr[j]);
        memset(s->pi[j], 0, sizeof s->pi[j]);
    }
    for (int j = n - 1; j >= 0; j--) { /* the bias forces, tip to base */
        const int p = rd->body[j].parent;
        if (s->locked[j]) {
            if (p >= 0) to_parent(s, j, p, s->pr[j], s->pi[j]);
            continue;
        }
        const double ur = xr[j] - dot6(rd->S[j], s->pr[j]), ui = cx ? xi[j] - dot6(rd->S[j], s->pi[j]) : 0.0;
        const double wr = s->wr[j] = ur * s->Dr[j] - ui * s->Di[j], wi = s->wi[j] = ur * s->Di[j] + ui * s->Dr[j];
        if (p < 0) continue;
        double par[6], pai[6];
        for (int k = 0; k < 6; k++) {
            par[k] = s->pr[j][k] + s->Ur[j][k] * wr - s->Ui[j][k] * wi;
            pai[k] = s->pi[j][k] + s->Ur[j][k] * wi + s->Ui[j][k] * wr;
        }
        to_parent(s, j, p, par, pai);
    }
    for (int j = 0; j < n; j++) { /* the accelerations, base to tip (in pr, pi: no longer needed) */
        const int p = rd->body[j].parent;
        double *ar = s->pr[j], *ai = s->pi[j];
        motion_vec(s->X[j], p < 0 ? zero : s->pr[p], ar);
        if (cx) motion_vec(s->X[j], p < 0 ? zero : s->pi[p], ai);
        if (s->locked[j]) {
            xr[j] = 0.0;
            if (cx) xi[j] = 0.0;
            continue;
        }
        const double sr = dot6(s->Ur[j], ar) - (cx ? dot6(s->Ui[j], ai) : 0.0);
        const double si = cx ? dot6(s->Ur[j], ai) + dot6(s->Ui[j], ar) : 0.0;
        xr[j] = s->wr[j] - (sr * s->Dr[j] - si * s->Di[j]);
        if (cx) xi[j] = s->wi[j] - (sr * s->Di[j] + si * s->Dr[j]);
        for (int k = 0; k < 6; k++) {
            ar[k] += rd->S[j][k] * xr[j];
            if (cx) ai[k] += rd->S[j][k] * xi[j];
        }
    }
}
