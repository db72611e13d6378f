/* Rigid-body dynamics of a kinematic tree (ABA, RNEA, CRBA; robot_dynamics.c). The robot is
 * described by plain arrays (the FMU's parameters), so one source serves every robot. */
#ifndef ROBOT_DYNAMICS_H
#define ROBOT_DYNAMICS_H

enum { RD_REVOLUTE = 0, RD_PRISMATIC = 1 };

typedef struct RobotDynamics RobotDynamics;

/* Joint j (0-based) hangs from joint parent[j] (-1: the fixed base).
 *   type[j]           RD_REVOLUTE or RD_PRISMATIC, about/along axis[3j..3j+2] (joint frame)
 *   origin[6j..6j+5]  x y z roll pitch yaw of the joint frame in its parent's frame
 *   inertia[10j..]    mass, centre of mass x y z, Ixx Ixy Iyy Ixz Iyz Izz about the centre
 *                     of mass, all in the joint frame
 *   armature[j]       inertia added on the joint axis (rotor inertia times gear ratio squared)
 *   gravity[3]        gravity vector in the base frame
 * Returns NULL (and a message in error[0..len-1]) if the description is not valid.
 * The model is pinocchio's with RevoluteUnaligned / PrismaticUnaligned joints and armature. */
RobotDynamics *rd_create(int n, const int *parent, const int *type, const double *axis,
                         const double *origin, const double *inertia, const double *armature,
                         const double *gravity, char *error, int len);
void rd_free(RobotDynamics *rd);

/* Forward dynamics (ABA): qdd = M(q)^-1 (tau - C(q,qd) qd - g(q)). */
void rd_forward(RobotDynamics *rd, const double *q, const double *qd, const double *tau,
                double *qdd);
/* Forward dynamics with the joints where locked[j] != 0 held still (qd[j] = qdd[j] = 0):
 * the reduced mass matrix of the free joints is solved instead of running ABA (NaN if it is
 * singular). */
void rd_forward_locked(RobotDynamics *rd, const double *q, const double *qd, const double *tau,
                       const int *locked, double *qdd);
/* Forward dynamics of m coordinates x coupled to the joints by qd = T xd (T: n x m, row-major,
 * constant): xdd = (T' M T)^-1 T' (tau - C(q,qd) qd - g(q)), as for mimic joints that follow a
 * leader (q = multiplier q_leader + offset) or locked joints (T the free joints' columns): each
 * row of T has at most one nonzero (a body follows one coordinate). Where the bodies of each
 * coordinate hang from one body with nothing else below them (a gripper's mimic fingers,
 * locked joints) by ABA, each such group one joint: O(n); else by the reduced mass matrix
 * (CRBA). NaN if T' M T is singular. */
void rd_forward_coupled(RobotDynamics *rd, const double *q, const double *qd, const double *tau,
                        const double *T, int m, double *xdd);
/* (T' M(q) T)^-1 into inverse (m x m, row-major): how the coordinates of rd_forward_coupled
 * accelerate under a generalized force on them. Returns 0 if T' M T is singular. */
int rd_reduced_mass_inverse(RobotDynamics *rd, const double *q, const double *T, int m,
                            double *inverse);
/* Inverse dynamics (RNEA): tau = M(q) qdd + C(q,qd) qd + g(q). */
void rd_inverse(RobotDynamics *rd, const double *q, const double *qd, const double *qdd,
                double *tau);

/* A stage system of an implicit integrator's Newton iteration: P = M(q) + diag(a), a complex
 * per joint (a_im may be NULL: real), the joints where locked[j] != 0 welded (left out). It is
 * factorized by the articulated-body recursion at zero velocity and gravity, O(n) where a
 * dense factor of M is O(n^3), so that P x = b costs two passes over the tree. */
typedef struct RdStage RdStage;
RdStage *rd_stage_create(int n);
void rd_stage_free(RdStage *s);
/* P's articulated factor into s; 0 if P is singular or not finite. */
int rd_stage_factor(RobotDynamics *rd, RdStage *s, const double *q, const double *a_re,
                    const double *a_im, const int *locked);
/* x := P^-1 x (x_im NULL: a real P and x), 0 at the locked joints. */
void rd_stage_solve(const RobotDynamics *rd, RdStage *s, double *x_re, double *x_im);
/* The stage system with the joints moving at qd (0 at the locked joints, NULL: at rest):
 * P = M(q) + dID/dqd(q, qd) / sigma + diag(a), sigma P the Newton matrix of the velocities
 * whose accelerations' slope by qd at fixed torques is -M^-1 dID/dqd (Coriolis and
 * centrifugal). Factorized by the same recursion, exact to first order in |qd| / |sigma| (the
 * error of O((|v| / |sigma|)^2), |v| the bodies' velocities). 0 if P is singular or not
 * finite. */
int rd_stage_factor_moving(RobotDynamics *rd, RdStage *s, const double *q, const double *qd, double sigma_re,
                           double sigma_im, const double *a_re, const double *a_im, const int *locked);
/* x := P^-1 (x + M r) (r NULL: P^-1 x; r_im NULL: real r), r's locked joints taken as 0:
 * M r costs one more pass over the tree, and no solve by M is needed. */
void rd_stage_solve_mass(const RobotDynamics *rd, RdStage *s, double *x_re, double *x_im, const double *r_re,
                         const double *r_im);
#endif
