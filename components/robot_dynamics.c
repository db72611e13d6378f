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

/* ABA's steps shared by its two loops (rd_forward, grouped_forward) are inlined into both: as
 * calls they cost a tenth more instructions a forward-dynamics call */
#if defined(__GNUC__)
#define SHARED_STEP static inline __attribute__((always_inline))
#else
#define SHARED_STEP static inline
#endif

typedef struct {
    int parent, type;
    int at;             /* where the joint's axis sits in a spatial vector: 0 (revolute), 3 */
    int turn;           /* how R(q) turns: about coordinate axis 0, 1, 2; not (3); else -1 */
    double axis[3];     /* unit */
    double R0[9], p0[3]; /* placement of the joint frame in the parent's at q = 0 */
    /* R(q) = K[0] + cos q K[1] + sin q K[2]: R0 times Rodrigues' rotation about the axis, its
     * constant parts multiplied out once (a revolute joint); R0 a (a prismatic one's direction) */
    double K[3][9], R0a[3];
    Mat6 inertia;       /* spatial inertia in the joint frame */
    double Io[9], h[3], m; /* its parts: rotational inertia about the origin, m c, the mass */
    double armature;
} Body;

/* Bodies that move with one coordinate (a leader and its mimic joints) and hang from one body,
 * with no descendant outside them: to the articulated-body recursion one joint (grouped_forward) */
typedef struct {
    int count;      /* the bodies that follow the coordinate */
    int attach;     /* the body they hang from (-1: the base; -2: not seen yet) */
    int first;      /* the first of them (the last the pass from the tip meets) */
    double U[6];    /* sum of X^T I J over them, in attach's frame */
    double D, u;    /* sum of J^T I J (and armature), the coordinate's force less the bias' */
} Group;

struct RobotDynamics {
    int n;
    double gravity[3];
    Body *body;
    /* workspace, per body */
    double (*R)[9];     /* the body's rotation in its parent's frame at the current q */
    double (*pos)[3];   /* its translation: the body's origin in the parent's frame */
    double (*v)[6], (*a)[6], (*f)[6], (*c)[6], (*U)[6];
    Mat6 *IA;
    double *Dinv, *u, *M, *rhs, *A; /* A: the reduced mass matrix of rd_forward_coupled */
    double *T, *bias, *xdd;        /* rd_forward_locked's coupling, the bias forces, its result */
    int *idx, *col; /* rd_forward_locked's free joints; the coordinate each body follows */
    int *lambda, *mark, ltl; /* the coordinates' tree (parent coordinate, -1: none); whether rd->A
                              * holds T'MT = L'L by that tree (ltl) or L L' dense */
    /* rd_forward_coupled by groups (coupling_groups): per body its multiplier (0: welded) and
     * group (-1: a joint of its own), its motion per unit rate of its group's coordinate J
     * and I J; per coordinate its group */
    double *t, (*J)[6], (*W)[6];
    int *follows, *grp; /* the coordinate each body follows (-1: welded), its group */
    Group *group;
    double *groups_T; /* the T they are of (a copy; m_groups 0: none yet), and whether it fits */
    int m_groups, groups_fit;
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

static void cross3(const double *a, const double *b, double *c) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

/* The motion transform X from the parent's frame to a child at pose (R, p), any R, applied by its
 * structure, 24 multiplications where the 6 x 6 matrix took 45: w_c = R^T w_p,
 * v_c = R^T (v_p - p x w_p). */
static void motion_in_general(const double R[9], const double p[3], const double *x, double *y) {
    double pw[3], t[3];
    cross3(p, x, pw);
    for (int k = 0; k < 3; k++) t[k] = x[3 + k] - pw[k];
    for (int i = 0; i < 3; i++) {
        y[i] = R[i] * x[0] + R[3 + i] * x[1] + R[6 + i] * x[2];
        y[3 + i] = R[i] * t[0] + R[3 + i] * t[1] + R[6 + i] * t[2];
    }
}

/* X^T f, a force from the child's frame to its parent's: f_p = R f_c, n_p = R n_c + p x f_p */
static void force_out_general(const double R[9], const double p[3], const double *f, double *y) {
    double pf[3];
    for (int i = 0; i < 3; i++) {
        y[i] = R[3 * i] * f[0] + R[3 * i + 1] * f[1] + R[3 * i + 2] * f[2];
        y[3 + i] = R[3 * i] * f[3] + R[3 * i + 1] * f[4] + R[3 * i + 2] * f[5];
    }
    cross3(p, y + 3, pf);
    for (int k = 0; k < 3; k++) y[k] += pf[k];
}

/* R S R^T of a 3 x 3 block S (rows 6 apart, in a spatial matrix), general R. S symmetric (its
 * upper triangle read): only the upper triangle of the result (45 multiplications, not 54),
 * mirrored, so that the sums stay exactly symmetric. */
static void rotate_symmetric(const double R[9], const double *S, double out[9]) {
    const double u[9] = {S[0], S[1], S[2], S[1], S[7], S[8], S[2], S[8], S[14]};
    double t[9]; /* S R^T */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) t[3 * i + j] = u[3 * i] * R[3 * j] + u[3 * i + 1] * R[3 * j + 1] + u[3 * i + 2] * R[3 * j + 2];
    for (int i = 0; i < 3; i++)
        for (int j = i; j < 3; j++)
            out[3 * i + j] = out[3 * j + i] = R[3 * i] * t[j] + R[3 * i + 1] * t[3 + j] + R[3 * i + 2] * t[6 + j];
}

static void rotate_general(const double R[9], const double *S, double out[9]) {
    double t[9]; /* S R^T */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) t[3 * i + j] = S[6 * i] * R[3 * j] + S[6 * i + 1] * R[3 * j + 1] + S[6 * i + 2] * R[3 * j + 2];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) out[3 * i + j] = R[3 * i] * t[j] + R[3 * i + 1] * t[3 + j] + R[3 * i + 2] * t[6 + j];
}

/* R S R^T for R the rotation by (c, s) about coordinate axis k, (i, j, k) cyclic: R mixes
 * two rows, then two columns (24 multiplications); c = 1, s = 0: a copy. S as above;
 * symmetric: mirrored. */
static inline void rotate_plane(const double *S, int symmetric, double c, double s, int i, int j, int k,
                                double *out) {
    double m[9], r[9]; /* S, then R S */
    for (int a = 0; a < 3; a++)
        for (int b = 0; b < 3; b++) m[3 * a + b] = symmetric && b < a ? S[6 * b + a] : S[6 * a + b];
    if (k < 0) {
        memcpy(out, m, sizeof m);
        return;
    }
    for (int b = 0; b < 3; b++) {
        r[3 * i + b] = c * m[3 * i + b] - s * m[3 * j + b];
        r[3 * j + b] = s * m[3 * i + b] + c * m[3 * j + b];
        r[3 * k + b] = m[3 * k + b];
    }
    for (int a = 0; a < 3; a++) {
        out[3 * a + i] = c * r[3 * a + i] - s * r[3 * a + j];
        out[3 * a + j] = s * r[3 * a + i] + c * r[3 * a + j];
        out[3 * a + k] = r[3 * a + k];
    }
    if (symmetric) out[3] = out[1], out[6] = out[2], out[7] = out[5];
}

/* The three blocks of a spatial matrix A rotated by the body's R (R A_ij R^T): about a
 * coordinate axis (b->turn = 0, 1, 2: the joint's axis is one and R0 = 1, as for most URDF
 * joints) by its plane rotation, specialized by the compiler for each axis; not at all (3: a
 * prismatic joint with R0 = 1); else by the general R. */
static void rotate_blocks(const Body *b, const double R[9], const double *A, double P[9], double Q[9],
                          double C[9]) {
    switch (b->turn) { /* c = R_ii, s = R_ji */
    case 0:
        rotate_plane(A, 1, R[4], R[7], 1, 2, 0, P), rotate_plane(A + 3, 0, R[4], R[7], 1, 2, 0, Q);
        rotate_plane(A + 21, 1, R[4], R[7], 1, 2, 0, C);
        break;
    case 1:
        rotate_plane(A, 1, R[8], R[2], 2, 0, 1, P), rotate_plane(A + 3, 0, R[8], R[2], 2, 0, 1, Q);
        rotate_plane(A + 21, 1, R[8], R[2], 2, 0, 1, C);
        break;
    case 2:
        rotate_plane(A, 1, R[0], R[3], 0, 1, 2, P), rotate_plane(A + 3, 0, R[0], R[3], 0, 1, 2, Q);
        rotate_plane(A + 21, 1, R[0], R[3], 0, 1, 2, C);
        break;
    case 3:
        rotate_plane(A, 1, 1, 0, 0, 0, -1, P), rotate_plane(A + 3, 0, 1, 0, 0, 0, -1, Q), rotate_plane(A + 21, 1, 1, 0, 0, 0, -1, C);
        break;
    default:
        rotate_symmetric(R, A, P), rotate_general(R, A + 3, Q), rotate_symmetric(R, A + 21, C);
    }
}

/* y = R x for R the rotation by (c, s) about coordinate axis k, (i, j, k) cyclic */
static inline void turn_vec(double c, double s, int i, int j, int k, const double *x, double *y) {
    y[i] = c * x[i] - s * x[j];
    y[j] = s * x[i] + c * x[j];
    y[k] = x[k];
}

/* X^T f for body b by the structure of its R as in rotate_blocks: a turn about a
 * coordinate axis mixes two entries of each vector (8 multiplications, not 18) */
static void force_out(const Body *b, const double R[9], const double p[3], const double *f, double *y) {
    if (b->turn < 0 || b->turn > 2) {
        force_out_general(R, p, f, y);
        return;
    }
    /* c = R_ii, s = R_ji */
    if (b->turn == 0) turn_vec(R[4], R[7], 1, 2, 0, f, y), turn_vec(R[4], R[7], 1, 2, 0, f + 3, y + 3);
    else if (b->turn == 1) turn_vec(R[8], R[2], 2, 0, 1, f, y), turn_vec(R[8], R[2], 2, 0, 1, f + 3, y + 3);
    else turn_vec(R[0], R[3], 0, 1, 2, f, y), turn_vec(R[0], R[3], 0, 1, 2, f + 3, y + 3);
    double pf[3];
    cross3(p, y + 3, pf);
    for (int k = 0; k < 3; k++) y[k] += pf[k];
}

/* X x for body b by the structure of its R, as force_out (R^T: the turn by -s) */
static void motion_in(const Body *b, const double R[9], const double p[3], const double *x, double *y) {
    if (b->turn < 0 || b->turn > 2) {
        motion_in_general(R, p, x, y);
        return;
    }
    double pw[3], t[3];
    cross3(p, x, pw);
    for (int k = 0; k < 3; k++) t[k] = x[3 + k] - pw[k];
    if (b->turn == 0) turn_vec(R[4], -R[7], 1, 2, 0, x, y), turn_vec(R[4], -R[7], 1, 2, 0, t, y + 3);
    else if (b->turn == 1) turn_vec(R[8], -R[2], 2, 0, 1, x, y), turn_vec(R[8], -R[2], 2, 0, 1, t, y + 3);
    else turn_vec(R[0], -R[3], 0, 1, 2, x, y), turn_vec(R[0], -R[3], 0, 1, 2, t, y + 3);
}

/* B += X^T A X: a spatial inertia A (symmetric: the upper triangles of its diagonal blocks are
 * read) of body b moved into its parent's frame. X is the motion transform
 * [E 0; -E [p]x E] = diag(E, E) [1 0; -[p]x 1], E = R^T: the rotation of A's three blocks,
 * then the translation by cross products with p (Featherstone's, RBDA 2.13), the symmetric
 * blocks written by their upper triangles, mirrored. */
static void add_congruent(const Body *b, const double R[9], const double *p, const double *A, double *B) {
    double P[9], Q[9], Rm[9], W[9], Y[9];
    rotate_blocks(b, R, A, P, Q, Rm);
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
            B[6 * i + j + 3] += b12;
            B[6 * (j + 3) + i] += b12;
            if (j < i) continue;
            const double b11 = P[3 * i + j] + Y[3 * i + j] + Y[3 * j + i] - v[j], b22 = Rm[3 * i + j];
            B[6 * i + j] += b11;
            B[6 * (i + 3) + j + 3] += b22;
            if (j == i) continue;
            B[6 * j + i] += b11;
            B[6 * (j + 3) + i + 3] += b22;
        }
    }
}

static double dot6(const double *a, const double *b) {
    double s = 0;
    for (int k = 0; k < 6; k++) s += a[k] * b[k];
    return s;
}

/* v x* f for forces: (w x fn + vv x ff; w x ff) */
static void cross_force(const double *v, const double *f, double *out) {
    double t[3];
    cross3(v, f, out);
    cross3(v + 3, f + 3, t);
    for (int k = 0; k < 3; k++) out[k] += t[k];
    cross3(v, f + 3, out + 3);
}

/* A joint's motion subspace S is (axis; 0) or (0; axis): its products by the axis's three
 * entries at b->at, not six. S^T f: */
static double joint_dot(const Body *b, const double *f) {
    return b->axis[0] * f[b->at] + b->axis[1] * f[b->at + 1] + b->axis[2] * f[b->at + 2];
}

/* y = I S, I a spatial matrix: the columns at b->at times the axis (18 multiplications) */
static void joint_column(const Body *b, const double *I, double *y) {
    for (int r = 0; r < 6; r++) {
        const double *row = I + 6 * r + b->at;
        y[r] = row[0] * b->axis[0] + row[1] * b->axis[1] + row[2] * b->axis[2];
    }
}

/* v += S x */
static void joint_add(const Body *b, double x, double *v) {
    for (int k = 0; k < 3; k++) v[b->at + k] += b->axis[k] * x;
}

/* v x (S qd), the velocity-product acceleration, v the body's velocity: (w x s; vv x s) for a
 * revolute joint's s = axis qd, (0; w x s) for a prismatic one's */
static void joint_bias(const Body *b, const double *v, double qd, double *c) {
    const double s[3] = {b->axis[0] * qd, b->axis[1] * qd, b->axis[2] * qd};
    if (b->type == RD_REVOLUTE) {
        cross3(v, s, c);
        cross3(v + 3, s, c + 3);
    } else {
        c[0] = c[1] = c[2] = 0;
        cross3(v, s, c + 3);
    }
}

/* y = I v for a body's rigid inertia I = [Io [h]x; -[h]x m 1]: (Io w + h x vv; m vv - h x w) */
static void inertia_vec(const Body *b, const double *v, double *y) {
    double hv[3], hw[3];
    cross3(b->h, v + 3, hv);
    cross3(b->h, v, hw);
    for (int i = 0; i < 3; i++) {
        y[i] = b->Io[3 * i] * v[0] + b->Io[3 * i + 1] * v[1] + b->Io[3 * i + 2] * v[2] + hv[i];
        y[3 + i] = b->m * v[3 + i] - hw[i];
    }
}

/* ------------------------------------------------------------------------------ the model */

/* The joint's constants of kinematics(): where its axis sits, R(q)'s parts, R0 a */
static void joint_constants(Body *b) {
    const double *a = b->axis;
    const double ax[9] = {0, -a[2], a[1], a[2], 0, -a[0], -a[1], a[0], 0};
    b->at = b->type == RD_PRISMATIC ? 3 : 0;
    for (int i = 0; i < 3; i++) b->R0a[i] = b->R0[3 * i] * a[0] + b->R0[3 * i + 1] * a[1] + b->R0[3 * i + 2] * a[2];
    for (int i = 0; i < 3; i++) /* R0 Rq = R0 (cos q 1 + sin q [a]x + (1 - cos q) a a^T) */
        for (int j = 0; j < 3; j++) {
            b->K[0][3 * i + j] = b->R0a[i] * a[j];
            b->K[1][3 * i + j] = b->R0[3 * i + j] - b->K[0][3 * i + j];
        }
    mat3_mul(b->R0, ax, b->K[2]);
    int unit = 1, k = -1; /* R0 = 1 exactly; the axis is exactly +-e_k (the others 0) */
    for (int i = 0; i < 9; i++) unit &= b->R0[i] == (i % 4 == 0);
    for (int i = 0; i < 3; i++)
        if (fabs(a[i]) == 1 && a[(i + 1) % 3] == 0 && a[(i + 2) % 3] == 0) k = i;
    b->turn = !unit ? -1 : b->type == RD_PRISMATIC ? 3 : k;
}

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
    rd->R = calloc(N, sizeof *rd->R);
    rd->pos = calloc(N, sizeof *rd->pos);
    rd->IA = calloc(N, sizeof *rd->IA);
    rd->v = calloc(N, sizeof *rd->v);
    rd->a = calloc(N, sizeof *rd->a);
    rd->f = calloc(N, sizeof *rd->f);
    rd->c = calloc(N, sizeof *rd->c);
    rd->U = calloc(N, sizeof *rd->U);
    rd->Dinv = calloc(N, sizeof *rd->Dinv);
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
    rd->t = calloc(N, sizeof *rd->t);
    rd->J = calloc(N, sizeof *rd->J);
    rd->W = calloc(N, sizeof *rd->W);
    rd->grp = calloc(N, sizeof *rd->grp);
    rd->follows = calloc(N, sizeof *rd->follows);
    rd->group = calloc(N, sizeof *rd->group);
    rd->groups_T = calloc(N * N, sizeof *rd->groups_T);
    if (!rd->t || !rd->J || !rd->W || !rd->grp || !rd->follows || !rd->group || !rd->groups_T)
        goto out_of_memory;
    if (!rd->body || !rd->R || !rd->pos || !rd->IA || !rd->v || !rd->a || !rd->f || !rd->c || !rd->U ||
        !rd->Dinv || !rd->u || !rd->M || !rd->rhs || !rd->A || !rd->idx || !rd->col || !rd->lambda || !rd->mark || !rd->T || !rd->bias || !rd->xdd)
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
        joint_constants(b);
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
                b->Io[3 * r + k] = I[6 * r + k];
            }
        for (int k = 0; k < 3; k++) b->h[k] = m * c[k];
        b->m = m;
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
    free(rd->t);
    free(rd->J);
    free(rd->W);
    free(rd->grp);
    free(rd->follows);
    free(rd->group);
    free(rd->groups_T);
    free(rd->col);
    free(rd->lambda);
    free(rd->mark);
    free(rd->T);
    free(rd->bias);
    free(rd->xdd);
    free(rd->body);
    free(rd->R);
    free(rd->pos);
    free(rd->IA);
    free(rd->v);
    free(rd->a);
    free(rd->f);
    free(rd->c);
    free(rd->U);
    free(rd->Dinv);
    free(rd->u);
    free(rd->M);
    free(rd->rhs);
    free(rd->A);
    free(rd->idx);
    free(rd);
}

/* Each body's pose (R, p) in its parent's frame for the configuration q: the placement, then
 * the joint's own motion (R from its precomputed parts: 18 multiplications, not 45) */
static void kinematics(RobotDynamics *rd, const double *q) {
    for (int j = 0; j < rd->n; j++) {
        const Body *b = &rd->body[j];
        double *R = rd->R[j], *p = rd->pos[j];
        if (b->type == RD_REVOLUTE) {
            const double c = cos(q[j]), s = sin(q[j]);
            for (int k = 0; k < 9; k++) R[k] = b->K[0][k] + c * b->K[1][k] + s * b->K[2][k];
            memcpy(p, b->p0, 3 * sizeof *p);
        } else {
            memcpy(R, b->R0, 9 * sizeof *R);
            for (int k = 0; k < 3; k++) p[k] = b->p0[k] + q[j] * b->R0a[k];
        }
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
        const Body *b = &rd->body[j];
        const int p = b->parent;
        double *v = rd->v[j], *a = rd->a[j];
        motion_in(b, rd->R[j], rd->pos[j], p < 0 ? zero : rd->v[p], v);
        motion_in(b, rd->R[j], rd->pos[j], p < 0 ? a0 : rd->a[p], a);
        joint_add(b, qd[j], v);
        joint_add(b, qdd[j], a);
        joint_bias(b, v, qd[j], t);
        for (int k = 0; k < 6; k++) a[k] += t[k];
        inertia_vec(b, a, rd->f[j]);
        inertia_vec(b, v, Iv);
        cross_force(v, Iv, t);
        for (int k = 0; k < 6; k++) rd->f[j][k] += t[k];
    }
    for (int j = n - 1; j >= 0; j--) {
        tau[j] = joint_dot(&rd->body[j], rd->f[j]) + rd->body[j].armature * qdd[j];
        const int p = rd->body[j].parent;
        if (p >= 0) {
            force_out(&rd->body[j], rd->R[j], rd->pos[j], rd->f[j], t);
            for (int k = 0; k < 6; k++) rd->f[p][k] += t[k];
        }
    }
}

void rd_inverse(RobotDynamics *rd, const double *q, const double *qd, const double *qdd,
                double *tau) {
    kinematics(rd, q);
    rnea(rd, qd, qdd, tau);
}

/* Ia = IA - U U^T / D, one division for all; symmetric: of its diagonal blocks only the upper
 * triangles, which add_congruent reads (21 entries, not 36) */
SHARED_STEP void articulated_less_joint(const double *IA, const double *U, double Dinv, double *Ia) {
    double UD[6];
    for (int k = 0; k < 6; k++) UD[k] = U[k] * Dinv;
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) Ia[6 * i + 3 + j] = IA[6 * i + 3 + j] - U[i] * UD[3 + j];
        for (int j = i; j < 3; j++) {
            Ia[6 * i + j] = IA[6 * i + j] - U[i] * UD[j];
            Ia[6 * i + 21 + j] = IA[6 * i + 21 + j] - U[3 + i] * UD[3 + j];
        }
    }
}

/* ABA at a joint from the tip: its U = IA S, 1 / D, u = tau - S^T pA, and, where it has a
 * parent, its articulated inertia less the joint's share moved into the parent's; its bias
 * force for the parent (pa = pA + Ia c + U u / D, Ia c = IA c - U (U c) / D) into pa */
SHARED_STEP void articulate_joint(RobotDynamics *rd, int j, const double *tau, double *pa) {
    const Body *b = &rd->body[j];
    double *U = rd->U[j];
    joint_column(b, rd->IA[j], U);
    rd->Dinv[j] = 1 / (joint_dot(b, U) + b->armature);
    rd->u[j] = tau[j] - joint_dot(b, rd->f[j]);
    if (b->parent < 0) return;
    Mat6 Ia;
    articulated_less_joint(rd->IA[j], U, rd->Dinv[j], Ia);
    mat6_vec(rd->IA[j], rd->c[j], pa);
    const double w = (rd->u[j] - dot6(U, rd->c[j])) * rd->Dinv[j];
    for (int k = 0; k < 6; k++) pa[k] += rd->f[j][k] + U[k] * w;
    add_congruent(b, rd->R[j], rd->pos[j], Ia, rd->IA[b->parent]);
}

/* a force of body j (its frame) added to its parent's f */
SHARED_STEP void force_to_parent(RobotDynamics *rd, int j, const double *f) {
    double t[6];
    force_out(&rd->body[j], rd->R[j], rd->pos[j], f, t);
    for (int k = 0; k < 6; k++) rd->f[rd->body[j].parent][k] += t[k];
}

/* ABA's pass from the tip to the base: each body's articulated inertia and bias force, less
 * its joint's share, moved into its parent's */
static void articulated_inertias(RobotDynamics *rd, const double *tau) {
    for (int j = rd->n - 1; j >= 0; j--) {
        double pa[6];
        articulate_joint(rd, j, tau, pa);
        if (rd->body[j].parent >= 0) force_to_parent(rd, j, pa);
    }
}

/* ABA's pass from the base at body j: its velocity, bias acceleration c = v x S qd, rigid
 * inertia as its articulated one and bias force pA = v x* I v */
SHARED_STEP void velocity_and_bias(RobotDynamics *rd, int j, const double *qd) {
    static const double zero[6] = {0};
    const Body *b = &rd->body[j];
    double *v = rd->v[j], Iv[6];
    motion_in(b, rd->R[j], rd->pos[j], b->parent < 0 ? zero : rd->v[b->parent], v);
    joint_add(b, qd[j], v);
    joint_bias(b, v, qd[j], rd->c[j]);
    memcpy(rd->IA[j], b->inertia, sizeof(Mat6));
    inertia_vec(b, v, Iv);
    cross_force(v, Iv, rd->f[j]);
}

/* body j's acceleration without its joint's: X a_parent + c (a0 the base's) */
SHARED_STEP void acceleration_in(RobotDynamics *rd, int j, const double *a0) {
    const Body *b = &rd->body[j];
    double *a = rd->a[j];
    motion_in(b, rd->R[j], rd->pos[j], b->parent < 0 ? a0 : rd->a[b->parent], a);
    for (int k = 0; k < 6; k++) a[k] += rd->c[j][k];
}

void rd_forward(RobotDynamics *rd, const double *q, const double *qd, const double *tau,
                double *qdd) {
    kinematics(rd, q);
    for (int j = 0; j < rd->n; j++) velocity_and_bias(rd, j, qd);
    articulated_inertias(rd, tau);
    double a0[6];
    base_acceleration(rd, a0);
    for (int j = 0; j < rd->n; j++) { /* accelerations, base to tip */
        acceleration_in(rd, j, a0);
        qdd[j] = (rd->u[j] - dot6(rd->U[j], rd->a[j])) * rd->Dinv[j];
        joint_add(&rd->body[j], qdd[j], rd->a[j]);
    }
}

/* ------------------------------------------------------------ coupled joints by ABA (groups) */

/* T (n x m) as groups the articulated-body recursion takes: each body follows at most one
 * coordinate (col[i], at the multiplier t[i]; none: welded); a coordinate followed by more
 * than one body, or by one at a multiplier other than 1, is a group (grp[i]), with the bodies
 * welded to its bodies. Every group hangs from one body and has no descendant outside it, as
 * a gripper's mimic fingers. 0 where T is not of that form (the reduced mass matrix then). */
static int find_groups(RobotDynamics *rd, const double *T, int m) {
    const int n = rd->n;
    int *col = rd->follows, *grp = rd->grp;
    for (int r = 0; r < m; r++) rd->group[r].count = 0, rd->group[r].attach = -2, rd->group[r].first = -1;
    for (int i = 0; i < n; i++) {
        col[i] = -1;
        rd->t[i] = 0.0;
        for (int r = 0; r < m; r++) {
            if (T[i * m + r] == 0) continue;
            if (col[i] >= 0) return 0; /* two coordinates */
            col[i] = r;
            rd->t[i] = T[i * m + r];
        }
        if (col[i] >= 0) rd->group[col[i]].count++;
    }
    for (int i = 0; i < n; i++) {
        const int r = col[i], p = rd->body[i].parent;
        grp[i] = r >= 0 ? (rd->group[r].count > 1 || rd->t[i] != 1.0 ? r : -1) : p >= 0 ? grp[p] : -1;
        if (p >= 0 && grp[p] >= 0 && grp[i] != grp[p]) return 0; /* a descendant outside */
        if (grp[i] < 0 || (p >= 0 && grp[p] == grp[i])) continue;
        Group *g = &rd->group[grp[i]]; /* one of its bodies that hangs from outside it */
        if (g->attach != -2 && g->attach != p) return 0;
        g->attach = p;
        if (g->first < 0) g->first = i;
    }
    return 1;
}

/* find_groups of T, kept while T is the same (a mimic coupling is constant: one comparison a
 * call where finding them scans T) */
static int coupling_groups(RobotDynamics *rd, const double *T, int m) {
    const size_t size = (size_t)rd->n * (size_t)m * sizeof *T;
    if (m != rd->m_groups || memcmp(T, rd->groups_T, size) != 0) {
        rd->groups_fit = find_groups(rd, T, m);
        memcpy(rd->groups_T, T, size);
        rd->m_groups = m;
    }
    return rd->groups_fit;
}

/* ABA's pass from the base for the groups' bodies: J = X J_parent + t S (its motion per unit
 * rate of the coordinate, relative to the body the group hangs from), the bias accelerations
 * summed the same way (c), the bias force I c + v x* I v (f), I J (W); and each group's
 * J^T I J (D) and its coordinate's force less J^T f (u). */
static void group_body(RobotDynamics *rd, int j, const double *tau) {
    const Body *b = &rd->body[j];
    const int p = b->parent;
    Group *g = &rd->group[rd->grp[j]];
    double *J = rd->J[j], *c = rd->c[j], t[6];
    if (p >= 0 && rd->grp[p] == rd->grp[j]) {
        motion_in(b, rd->R[j], rd->pos[j], rd->J[p], J);
        motion_in(b, rd->R[j], rd->pos[j], rd->c[p], t);
        for (int k = 0; k < 6; k++) c[k] += t[k];
    } else {
        memset(J, 0, 6 * sizeof *J);
    }
    joint_add(b, rd->t[j], J);
    inertia_vec(b, c, t);
    for (int k = 0; k < 6; k++) rd->f[j][k] += t[k];
    inertia_vec(b, J, rd->W[j]);
    g->D += dot6(J, rd->W[j]) + rd->t[j] * rd->t[j] * b->armature;
    g->u += rd->t[j] * tau[j] - dot6(J, rd->f[j]);
}

/* A group's share of the articulated inertia and bias force of the body it hangs from, once
 * all its bodies are in: their rigid inertia and bias forces came as a welded body's, less
 * U U^T / D, plus U u / D (the coordinate free to move: as ABA's joint, U over the group). */
static void close_group(RobotDynamics *rd, const Group *g) {
    if (g->attach < 0) return;
    double *IA = rd->IA[g->attach], *f = rd->f[g->attach];
    const double Dinv = 1 / g->D;
    for (int i = 0; i < 6; i++) {
        f[i] += g->U[i] * g->u * Dinv;
        for (int k = 0; k < 6; k++) IA[6 * i + k] -= g->U[i] * g->U[k] * Dinv;
    }
}

/* ABA's pass from the tip: a joint of its own as ABA's; a welded body and a group's body move
 * their whole inertia and bias force into the parent, and I J into the group's U */
static void grouped_inertias(RobotDynamics *rd, const double *tau) {
    for (int j = rd->n - 1; j >= 0; j--) {
        const Body *b = &rd->body[j];
        const int p = b->parent, r = rd->grp[j];
        double pa[6] = {0}, t[6];
        if (r < 0 && rd->follows[j] >= 0) {
            articulate_joint(rd, j, tau, pa);
        } else { /* welded, or a group's (its c and f are the sums already) */
            if (r < 0) mat6_vec(rd->IA[j], rd->c[j], pa);
            for (int k = 0; k < 6; k++) pa[k] += rd->f[j][k];
            if (p >= 0) add_congruent(b, rd->R[j], rd->pos[j], rd->IA[j], rd->IA[p]);
        }
        if (r >= 0) { /* I J towards the body the group hangs from */
            force_out(b, rd->R[j], rd->pos[j], rd->W[j], t);
            double *into = p >= 0 && rd->grp[p] == r ? rd->W[p] : rd->group[r].U;
            for (int k = 0; k < 6; k++) into[k] += t[k];
        }
        if (p >= 0) force_to_parent(rd, j, pa);
        if (r >= 0 && rd->group[r].first == j) close_group(rd, &rd->group[r]);
    }
}

/* rd_forward_coupled where T is of groups (coupling_groups): ABA with each group one joint,
 * O(n), where the reduced mass matrix costs CRBA and a factor */
static void grouped_forward(RobotDynamics *rd, const double *qd, const double *tau, int m, double *x) {
    for (int r = 0; r < m; r++) {
        Group *g = &rd->group[r];
        g->D = g->u = 0;
        memset(g->U, 0, sizeof g->U);
    }
    for (int j = 0; j < rd->n; j++) {
        velocity_and_bias(rd, j, qd);
        if (rd->grp[j] >= 0) group_body(rd, j, tau);
    }
    grouped_inertias(rd, tau);
    double a0[6];
    base_acceleration(rd, a0);
    for (int j = 0; j < rd->n; j++) {
        const int r = rd->grp[j];
        if (r >= 0) { /* no body outside the group hangs from it: its coordinate alone */
            const Group *g = &rd->group[r];
            if (g->first == j) x[r] = (g->u - dot6(g->U, g->attach < 0 ? a0 : rd->a[g->attach])) / g->D;
            continue;
        }
        acceleration_in(rd, j, a0);
        if (rd->follows[j] < 0) continue; /* welded */
        const double xdd = (rd->u[j] - dot6(rd->U[j], rd->a[j])) * rd->Dinv[j];
        x[rd->follows[j]] = xdd;
        joint_add(&rd->body[j], xdd, rd->a[j]);
    }
}

/* The joint-space inertia M into rd->M (n x n, row-major), by CRBA, at the configuration
 * kinematics() last set. */
static void mass_matrix(RobotDynamics *rd) {
    const int n = rd->n;
    for (int j = 0; j < n; j++) memcpy(rd->IA[j], rd->body[j].inertia, sizeof(Mat6));
    for (int j = n - 1; j >= 0; j--) /* composite inertias */
        if (rd->body[j].parent >= 0) add_congruent(&rd->body[j], rd->R[j], rd->pos[j], rd->IA[j], rd->IA[rd->body[j].parent]);
    for (int j = 0; j < n; j++) {
        double F[6], t[6];
        joint_column(&rd->body[j], rd->IA[j], F);
        rd->M[j * n + j] = joint_dot(&rd->body[j], F) + rd->body[j].armature;
        for (int i = j; rd->body[i].parent >= 0;) {
            force_out(&rd->body[i], rd->R[i], rd->pos[i], F, t);
            memcpy(F, t, sizeof F);
            i = rd->body[i].parent;
            rd->M[i * n + j] = rd->M[j * n + i] = joint_dot(&rd->body[i], F);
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
    if (coupling_groups(rd, T, m)) {
        grouped_forward(rd, qd, tau, m, x);
        return;
    }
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

/* P = M + dID/dqd / sigma + diag(a), factorized by the articulated-body recursion. With y the
 * joints' velocity changes, sigma P y is RNEA linearized at (q, qd) in delta qd = y,
 * delta qdd = sigma y, plus sigma a y: per body
 *   dv_i = X dv_p + S y_i,   da_i = X da_p + sigma S y_i + v_i x S y_i + dv_i x S qd_i,
 *   df_i = I da_i + dv_i x* (I v_i) + v_i x* (I dv_i) + the children's,   S' df_i.
 * alpha = da / sigma differs from dv by O(|v| / |sigma|) y; put for dv in the terms over
 * sigma, an error O((|v| / |sigma|)^2), it leaves one 6-vector recursion
 *   alpha_i = X^ alpha_p + S^ y_i,   df_i / sigma = I^ alpha_i + the children's, with
 *   X^ = (1 + J / sigma) X, J x = x x S qd_i;   S^ = S + (v_i x S) / sigma;
 *   I^ = I + B / sigma, B x = x x* (I v_i) + v_i x* (I x),
 * and ABA's elimination with separate right and left vectors: U = IA S^, V' = S' IA,
 * D = S' IA S^ + armature + a, (IA - U V' / D)(1 + J / sigma) into the parent. At qd = 0 it
 * is exact (S^ = S, I^ = I, X^ = X) and symmetric. */
struct RdStage {
    int n, complex, moving;      /* an imaginary part; qd != 0 somewhere (the slope counts) */
    double sr, si;               /* 1 / sigma (0 at rest) */
    Mat6 *IAr, *IAi;             /* the articulated inertias, real and imaginary */
    double (*R)[9], (*pos)[3];   /* the factor's pose */
    double (*Sr)[6], (*Si)[6];   /* S^, the joint's subspace turned by the body's velocity */
    double (*Ur)[6], (*Ui)[6];   /* U = IA S^ */
    double (*Vr)[6], (*Vi)[6];   /* V = IA' S */
    double *Dr, *Di;             /* 1 / D */
    double (*pr)[6], (*pi)[6];   /* a solve's bias forces, then its accelerations */
    double (*ar)[6], (*ai)[6];   /* a solve's accelerations under r at rest (M r) */
    double *wr, *wi;             /* a solve's u / D */
    double *qd;                  /* the factor's joint velocities, 0 at the locked joints */
    double (*cr)[3], (*ci)[3];   /* axis qd / sigma: X^ a = a + a x (S qd / sigma) */
    double (*v)[6];              /* the bodies' velocities at them */
    int *locked;
};

RdStage *rd_stage_create(int n) {
    RdStage *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    const size_t N = (size_t)n;
    s->n = n;
    s->R = calloc(N, sizeof *s->R);
    s->pos = calloc(N, sizeof *s->pos);
    s->IAr = calloc(N, sizeof *s->IAr);
    s->IAi = calloc(N, sizeof *s->IAi);
    s->Sr = calloc(N, sizeof *s->Sr);
    s->Si = calloc(N, sizeof *s->Si);
    s->Ur = calloc(N, sizeof *s->Ur);
    s->Ui = calloc(N, sizeof *s->Ui);
    s->Vr = calloc(N, sizeof *s->Vr);
    s->Vi = calloc(N, sizeof *s->Vi);
    s->pr = calloc(N, sizeof *s->pr);
    s->pi = calloc(N, sizeof *s->pi);
    s->ar = calloc(N, sizeof *s->ar);
    s->ai = calloc(N, sizeof *s->ai);
    s->v = calloc(N, sizeof *s->v);
    s->Dr = calloc(N, sizeof *s->Dr);
    s->Di = calloc(N, sizeof *s->Di);
    s->wr = calloc(N, sizeof *s->wr);
    s->wi = calloc(N, sizeof *s->wi);
    s->qd = calloc(N, sizeof *s->qd);
    s->cr = calloc(N, sizeof *s->cr);
    s->ci = calloc(N, sizeof *s->ci);
    s->locked = calloc(N, sizeof *s->locked);
    if (!s->R || !s->pos || !s->IAr || !s->IAi || !s->Sr || !s->Si || !s->Ur || !s->Ui || !s->Vr ||
        !s->Vi || !s->pr || !s->pi || !s->ar || !s->ai || !s->v || !s->Dr || !s->Di || !s->wr ||
        !s->wi || !s->qd || !s->cr || !s->ci || !s->locked) {
        rd_stage_free(s);
        return NULL;
    }
    return s;
}

void rd_stage_free(RdStage *s) {
    if (!s) return;
    free(s->R);
    free(s->pos);
    free(s->IAr);
    free(s->IAi);
    free(s->Sr);
    free(s->Si);
    free(s->Ur);
    free(s->Ui);
    free(s->Vr);
    free(s->Vi);
    free(s->pr);
    free(s->pi);
    free(s->ar);
    free(s->ai);
    free(s->v);
    free(s->Dr);
    free(s->Di);
    free(s->wr);
    free(s->wi);
    free(s->qd);
    free(s->cr);
    free(s->ci);
    free(s->locked);
    free(s);
}

/* Body j's velocity at the factor's qd (its parent's set), its I^ = I + B / sigma into IA and
 * its S^ = S + (v x S) / sigma (at rest: I and S). B = H + crf(v) I with H x = x x* (I v):
 * for I v = (n; f), H = [-[n]x -[f]x; -[f]x 0]. */
static void stage_body(const RobotDynamics *rd, RdStage *s, int j) {
    const Body *b = &rd->body[j];
    double *v = s->v[j], zero[6] = {0}, h[6], c[6], B[36];
    motion_in(b, s->R[j], s->pos[j], b->parent < 0 ? zero : s->v[b->parent], v);
    joint_add(b, s->qd[j], v);
    memcpy(s->IAr[j], b->inertia, sizeof(Mat6));
    if (s->complex) memset(s->IAi[j], 0, sizeof(Mat6));
    memset(s->Sr[j], 0, sizeof s->Sr[j]);
    memset(s->Si[j], 0, sizeof s->Si[j]);
    joint_add(b, 1.0, s->Sr[j]);
    if (!s->moving) return;
    inertia_vec(b, v, h);
    for (int k = 0; k < 6; k++) { /* crf(v) I, a column at a time (I symmetric: its row k) */
        cross_force(v, b->inertia + 6 * k, c);
        for (int r = 0; r < 6; r++) B[6 * r + k] = c[r];
    }
    const double *n = h, *f = h + 3;
    const double N[9] = {0, -n[2], n[1], n[2], 0, -n[0], -n[1], n[0], 0}; /* [n]x */
    const double F[9] = {0, -f[2], f[1], f[2], 0, -f[0], -f[1], f[0], 0}; /* [f]x */
    for (int r = 0; r < 3; r++) /* + H */
        for (int k = 0; k < 3; k++) B[6 * r + k] -= N[3 * r + k], B[6 * r + k + 3] -= F[3 * r + k], B[6 * (r + 3) + k] -= F[3 * r + k];
    for (int k = 0; k < 36; k++) {
        s->IAr[j][k] += s->sr * B[k];
        if (s->complex) s->IAi[j][k] = s->si * B[k];
    }
    joint_bias(b, v, 1.0, c); /* v x S */
    for (int k = 0; k < 6; k++) s->Sr[j][k] += s->sr * c[k], s->Si[j][k] = s->si * c[k];
    for (int k = 0; k < 3; k++) s->cr[j][k] = b->axis[k] * s->qd[j] * s->sr, s->ci[j][k] = b->axis[k] * s->qd[j] * s->si;
}

/* x x c for a 3-vector x with stride d: y = x x c */
static void cross_strided(const double *x, int d, const double *c, double *y) {
    y[0] = x[d] * c[2] - x[2 * d] * c[1];
    y[1] = x[2 * d] * c[0] - x[0] * c[2];
    y[2] = x[0] * c[1] - x[d] * c[0];
}

/* A (1 + J / sigma), J x = x x S qd in place: the parent's acceleration turned by the joint's
 * motion (X^). With c = axis qd: J = -diag([c]x, [c]x) (revolute), [0 0; -[c]x 0] (prismatic);
 * a row m' of A times -[c]x is (c x m)' = -(m x c)'. */
SHARED_STEP void turned(const Body *b, const RdStage *s, double qd, double *Ar, double *Ai, const int cx) {
    if (qd == 0.0) return;
    const double c[3] = {b->axis[0] * qd, b->axis[1] * qd, b->axis[2] * qd};
    const int blocks = b->type == RD_REVOLUTE ? 2 : 1, from = b->type == RD_REVOLUTE ? 0 : 3;
    for (int r = 0; r < 6; r++)
        for (int k = 0; k < blocks; k++) {
            double jr[3], ji[3] = {0, 0, 0}; /* (A J) row r, columns 3k..3k+2: -(A_r,from.. x c) */
            cross_strided(Ar + 6 * r + from + 3 * k, 1, c, jr);
            if (cx) cross_strided(Ai + 6 * r + from + 3 * k, 1, c, ji);
            for (int m = 0; m < 3; m++) {
                const int at = 6 * r + 3 * k + m;
                Ar[at] -= cx ? jr[m] * s->sr - ji[m] * s->si : jr[m] * s->sr;
                if (cx) Ai[at] -= jr[m] * s->si + ji[m] * s->sr;
            }
        }
}

/* Body j's joint out of its articulated inertia IA[j]: U, V, 1 / D into s, the rest
 * (IA - U V' / D)(1 + J / sigma) into Ir, Ii. 0 if D is 0 or not finite. */
SHARED_STEP int eliminate(const Body *b, RdStage *s, int j, double a_re, double a_im, double *Ir, double *Ii,
                          const int cx) {
    const double *Ar = s->IAr[j], *Ai = s->IAi[j], *Sr = s->Sr[j], *Si = s->Si[j];
    double *Ur = s->Ur[j], *Ui = s->Ui[j], *Vr = s->Vr[j], *Vi = s->Vi[j];
    for (int r = 0; r < 6; r++) {
        double ur = 0, ui = 0, vr = 0, vi = 0;
        for (int k = 0; k < 6; k++) ur += Ar[6 * r + k] * Sr[k];
        for (int m = 0; m < 3; m++) vr += b->axis[m] * Ar[6 * (b->at + m) + r];
        if (cx) {
            for (int k = 0; k < 6; k++) ur -= Ai[6 * r + k] * Si[k], ui += Ar[6 * r + k] * Si[k] + Ai[6 * r + k] * Sr[k];
            for (int m = 0; m < 3; m++) vi += b->axis[m] * Ai[6 * (b->at + m) + r];
        }
        Ur[r] = ur, Ui[r] = ui, Vr[r] = vr, Vi[r] = vi;
    }
    const double dr = joint_dot(b, Ur) + b->armature + a_re, di = joint_dot(b, Ui) + a_im, d2 = dr * dr + di * di;
    if (!(d2 > 0) || !isfinite(d2)) return 0;
    const double Dr = s->Dr[j] = dr / d2, Di = s->Di[j] = -di / d2;
    for (int r = 0; r < 6; r++) {
        const double gr = Ur[r] * Dr - Ui[r] * Di, gi = Ur[r] * Di + Ui[r] * Dr; /* U / D */
        for (int k = 0; k < 6; k++) {
            Ir[6 * r + k] = Ar[6 * r + k] - (cx ? gr * Vr[k] - gi * Vi[k] : gr * Vr[k]);
            if (cx) Ii[6 * r + k] = Ai[6 * r + k] - (gr * Vi[k] + gi * Vr[k]);
        }
    }
    turned(b, s, s->qd[j], Ir, Ii, cx);
    return 1;
}

/* B += X' A X for any A (not symmetric): with A' = diag(R, R) A diag(R', R') (its four blocks
 * rotated as in rotate_blocks) and P = [p]x, X' A X = [A11' + P A21' - B12 P, B12; A21' - A22' P,
 * A22'] where B12 = A12' + P A22' (RBDA 2.13 without the symmetry). */
static void add_congruent_any(const Body *b, const double R[9], const double *p, const double *A, double *B) {
    double Q[4][9]; /* A11', A12', A21', A22' */
    static const int at[4] = {0, 3, 18, 21};
    for (int k = 0; k < 4; k++) {
        switch (b->turn) {
        case 0: rotate_plane(A + at[k], 0, R[4], R[7], 1, 2, 0, Q[k]); break;
        case 1: rotate_plane(A + at[k], 0, R[8], R[2], 2, 0, 1, Q[k]); break;
        case 2: rotate_plane(A + at[k], 0, R[0], R[3], 0, 1, 2, Q[k]); break;
        case 3: rotate_plane(A + at[k], 0, 1, 0, 0, 0, -1, Q[k]); break;
        default: rotate_general(R, A + at[k], Q[k]);
        }
    }
    double B12[9], t[3];
    for (int k = 0; k < 3; k++) { /* P M a column at a time: p x M_k */
        const double m[3] = {Q[3][k], Q[3][3 + k], Q[3][6 + k]};
        cross3(p, m, t);
        for (int r = 0; r < 3; r++) B12[3 * r + k] = Q[1][3 * r + k] + t[r];
    }
    for (int k = 0; k < 3; k++) {
        const double m[3] = {Q[2][k], Q[2][3 + k], Q[2][6 + k]};
        cross3(p, m, t);
        for (int r = 0; r < 3; r++) Q[0][3 * r + k] += t[r]; /* + P A21' */
    }
    for (int r = 0; r < 3; r++) {
        double u[3], w[3]; /* M P a row at a time: m' [p]x = (m x p)' */
        cross_strided(B12 + 3 * r, 1, p, u);
        cross_strided(Q[3] + 3 * r, 1, p, w);
        for (int k = 0; k < 3; k++) {
            B[6 * r + k] += Q[0][3 * r + k] - u[k];
            B[6 * r + 3 + k] += B12[3 * r + k];
            B[6 * (r + 3) + k] += Q[2][3 * r + k] - w[k];
            B[6 * (r + 3) + 3 + k] += Q[3][3 * r + k];
        }
    }
}

/* Tip to base, as ABA's articulated inertias, for a real (cx 0) or a complex factor (as stage_solve) */
SHARED_STEP int articulate_stage(const RobotDynamics *rd, RdStage *s, const double *a_re, const double *a_im,
                                 const int cx) {
    for (int j = rd->n - 1; j >= 0; j--) {
        const Body *b = &rd->body[j];
        const int p = b->parent;
        Mat6 Ir, Ii;
        if (s->locked[j]) { /* welded: the whole inertia moves with the parent */
            memcpy(Ir, s->IAr[j], sizeof Ir);
            if (cx) memcpy(Ii, s->IAi[j], sizeof Ii);
        } else if (!eliminate(b, s, j, a_re[j], a_im ? a_im[j] : 0.0, Ir, Ii, cx)) {
            return 0;
        }
        if (p < 0) continue;
        add_congruent_any(b, s->R[j], s->pos[j], Ir, s->IAr[p]);
        if (cx) add_congruent_any(b, s->R[j], s->pos[j], Ii, s->IAi[p]);
    }
    return 1;
}

int rd_stage_factor_moving(RobotDynamics *rd, RdStage *s, const double *q, const double *qd, double sigma_re,
                           double sigma_im, const double *a_re, const double *a_im, const int *locked) {
    const int n = rd->n;
    const double d = sigma_re * sigma_re + sigma_im * sigma_im;
    kinematics(rd, q);
    memcpy(s->R, rd->R, (size_t)n * sizeof *s->R);
    memcpy(s->pos, rd->pos, (size_t)n * sizeof *s->pos);
    s->moving = 0;
    for (int j = 0; j < n; j++) {
        s->locked[j] = locked && locked[j];
        s->qd[j] = qd && !s->locked[j] ? qd[j] : 0.0;
        s->moving |= s->qd[j] != 0.0;
    }
    if (s->moving && !(d > 0 && isfinite(d))) return 0;
    s->sr = s->moving ? sigma_re / d : 0.0;
    s->si = s->moving ? -sigma_im / d : 0.0;
    s->complex = a_im != NULL || s->si != 0.0;
    for (int j = 0; j < n; j++) stage_body(rd, s, j); /* base to tip: the velocities */
    return s->complex ? articulate_stage(rd, s, a_re, a_im, 1) : articulate_stage(rd, s, a_re, a_im, 0);
}

int rd_stage_factor(RobotDynamics *rd, RdStage *s, const double *q, const double *a_re,
                    const double *a_im, const int *locked) {
    return rd_stage_factor_moving(rd, s, q, NULL, 1.0, 0.0, a_re, a_im, locked);
}

/* pA[p] += X' v (the imaginary part too where there is one) */
SHARED_STEP void to_parent(const RobotDynamics *rd, const RdStage *s, int j, const double *vr, const double *vi,
                           const int cx) {
    const Body *b = &rd->body[j];
    const int p = b->parent;
    double t[6];
    force_out(b, s->R[j], s->pos[j], vr, t);
    for (int k = 0; k < 6; k++) s->pr[p][k] += t[k];
    if (!cx) return;
    force_out(b, s->R[j], s->pos[j], vi, t);
    for (int k = 0; k < 6; k++) s->pi[p][k] += t[k];
}

/* M r's share of a solve (r NULL: none): each body's force I da under the accelerations of r at
 * rest (da_j = X da_p + S r_j, r_j = 0 at a locked joint) into s->p, whose pass up the tree
 * adds the children's as M r's columns do; the armature's share into x. The bias forces are
 * what the joints' torques overcome: -I da (da of -r). */
SHARED_STEP void mass_forces(const RobotDynamics *rd, RdStage *s, const double *rr, const double *ri, double *xr,
                             double *xi, const int cx) {
    const int n = rd->n, im = cx && ri;
    double zero[6] = {0};
    for (int j = 0; j < n; j++) {
        const Body *b = &rd->body[j];
        const int p = b->parent;
        if (!rr) {
            memset(s->pr[j], 0, sizeof s->pr[j]);
            memset(s->pi[j], 0, sizeof s->pi[j]);
            continue;
        }
        motion_in(b, s->R[j], s->pos[j], p < 0 ? zero : s->ar[p], s->ar[j]);
        if (!s->locked[j]) joint_add(b, -rr[j], s->ar[j]), xr[j] += b->armature * rr[j];
        inertia_vec(b, s->ar[j], s->pr[j]);
        if (!im) {
            memset(s->pi[j], 0, sizeof s->pi[j]);
            continue;
        }
        motion_in(b, s->R[j], s->pos[j], p < 0 ? zero : s->ai[p], s->ai[j]);
        if (!s->locked[j]) joint_add(b, -ri[j], s->ai[j]), xi[j] += b->armature * ri[j];
        inertia_vec(b, s->ai[j], s->pi[j]);
    }
}

/* a += a x c, c = S qd / sigma (complex: c_r + i c_i): the turn of X^; a revolute joint's
 * S qd = (c; 0) turns both halves, a prismatic one's (0; c) moves the linear by the angular */
SHARED_STEP void turn_acceleration(const Body *b, const double *c_r, const double *c_i, const int cx, double *ar,
                                   double *ai) {
    const int revolute = b->type == RD_REVOLUTE;
    double t[4][3];
    for (int h = 0; h < 1 + revolute; h++) { /* from x = a's angular (h = 0) or linear half into y */
        const double *xr = ar + 3 * h, *xi = ai + 3 * h;
        double *yr = ar + (revolute ? 3 * h : 3), *yi = ai + (revolute ? 3 * h : 3);
        cross3(xr, c_r, t[0]);
        if (cx) cross3(xi, c_i, t[1]), cross3(xr, c_i, t[2]), cross3(xi, c_r, t[3]);
        for (int k = 0; k < 3; k++) {
            yr[k] += t[0][k] - (cx ? t[1][k] : 0.0);
            if (cx) yi[k] += t[2][k] + t[3][k];
        }
    }
}

/* The accelerations' pass, base to tip: a := X^ a_p, the joint's x, a += S^ x */
SHARED_STEP void stage_accelerations(const RobotDynamics *rd, RdStage *s, double *xr, double *xi, const int cx) {
    const int n = rd->n;
    double zero[6] = {0};
    for (int j = 0; j < n; j++) {
        const Body *b = &rd->body[j];
        const int p = b->parent;
        double *ar = s->pr[j], *ai = s->pi[j];
        motion_in(b, s->R[j], s->pos[j], p < 0 ? zero : s->pr[p], ar);
        if (cx) motion_in(b, s->R[j], s->pos[j], p < 0 ? zero : s->pi[p], ai);
        if (s->locked[j]) {
            xr[j] = 0.0;
            if (cx) xi[j] = 0.0;
            continue;
        }
        if (s->qd[j] != 0.0) turn_acceleration(b, s->cr[j], s->ci[j], cx, ar, ai); /* X^ = (1 + J / sigma) X */
        const double *Vr = s->Vr[j], *Vi = s->Vi[j];
        const double tr = dot6(Vr, ar) - (cx ? dot6(Vi, ai) : 0.0), ti = cx ? dot6(Vr, ai) + dot6(Vi, ar) : 0.0;
        const double yr = s->wr[j] - (tr * s->Dr[j] - ti * s->Di[j]), yi = cx ? s->wi[j] - (tr * s->Di[j] + ti * s->Dr[j]) : 0.0;
        xr[j] = yr;
        if (cx) xi[j] = yi;
        if (!s->moving) {
            joint_add(b, yr, ar);
            if (cx) joint_add(b, yi, ai);
            continue;
        }
        const double *Sr = s->Sr[j], *Si = s->Si[j];
        for (int k = 0; k < 6; k++) {
            ar[k] += Sr[k] * yr - Si[k] * yi;
            if (cx) ai[k] += Sr[k] * yi + Si[k] * yr;
        }
    }
}

/* rd_stage_solve_mass for a real (cx 0) or a complex factor: the compiler's copy of each
 * leaves the other's tests and imaginary parts out of the loops */
SHARED_STEP void stage_solve(const RobotDynamics *rd, RdStage *s, double *xr, double *xi, const double *rr,
                             const double *ri, const int cx) {
    const int n = rd->n;
    mass_forces(rd, s, rr, ri, xr, xi, cx);
    for (int j = n - 1; j >= 0; j--) { /* the bias forces, tip to base */
        const Body *b = &rd->body[j];
        const int p = b->parent;
        if (s->locked[j]) {
            if (p >= 0) to_parent(rd, s, j, s->pr[j], s->pi[j], cx);
            continue;
        }
        const double ur = xr[j] - joint_dot(b, s->pr[j]), ui = cx ? xi[j] - joint_dot(b, s->pi[j]) : 0.0;
        const double wr = s->wr[j] = cx ? ur * s->Dr[j] - ui * s->Di[j] : ur * s->Dr[j];
        const double wi = s->wi[j] = cx ? ur * s->Di[j] + ui * s->Dr[j] : 0.0;
        if (p < 0) continue;
        double par[6], pai[6];
        for (int k = 0; k < 6; k++) {
            par[k] = s->pr[j][k] + s->Ur[j][k] * wr - (cx ? s->Ui[j][k] * wi : 0.0);
            pai[k] = cx ? s->pi[j][k] + s->Ur[j][k] * wi + s->Ui[j][k] * wr : 0.0;
        }
        to_parent(rd, s, j, par, pai, cx);
    }
    stage_accelerations(rd, s, xr, xi, cx); /* the accelerations, in pr, pi (no longer needed) */
}

void rd_stage_solve_mass(const RobotDynamics *rd, RdStage *s, double *xr, double *xi, const double *rr,
                         const double *ri) {
    if (s->complex) stage_solve(rd, s, xr, xi, rr, ri, 1);
    else stage_solve(rd, s, xr, xi, rr, ri, 0);
}

void rd_stage_solve(const RobotDynamics *rd, RdStage *s, double *xr, double *xi) {
    rd_stage_solve_mass(rd, s, xr, xi, NULL, NULL);
}
