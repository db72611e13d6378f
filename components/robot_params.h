/* The robot of a block that includes fmus/blocks/_robot.toml, built from its parameters: the
 * bodies' dynamics and how the actuated joints move them (mimic joints). Include after model.h. */
#ifndef ROBOT_PARAMS_H
#define ROBOT_PARAMS_H

#include <stdio.h>
#include <string.h>

#include "block.h"
#include "robot_dynamics.h"

/* How the N actuated joints move the N_BODIES bodies: body[j] is actuated joint j's body, and
 * qd_body = T qd (T: N_BODIES x N_JOINTS, row-major) with q_body = T q + offset. Without mimic
 * joints T is the identity (mimic = 0). */
typedef struct {
    int mimic;
    int body[N_JOINTS];
    int column[N_BODIES]; /* the one joint each body follows: T's only nonzero in its row */
    double T[N_BODIES * N_JOINTS], offset[N_BODIES];
} Coupling;

/* The coupling from mimic_leader/multiplier/offset, or 0 (and a message) if they are not valid. */
static int coupling_from_parameters(Block *b, Coupling *c) {
    char msg[200];
    int column[N_BODIES], n = 0;
    memset(c, 0, sizeof *c);
    for (int i = 0; i < N_BODIES; i++) {
        column[i] = -1;
        if (b->i[V_mimic_leader + i] == 0) {
            if (n < N_JOINTS) c->body[n] = i;
            column[i] = n++;
        }
    }
    for (int i = 0; i < N_BODIES && n == N_JOINTS; i++) {
        const int32_t leader = b->i[V_mimic_leader + i];
        if (leader == 0) {
            c->T[i * N_JOINTS + column[i]] = 1.0;
            c->column[i] = column[i];
            continue;
        }
        if (leader < 1 || leader > N_BODIES || column[leader - 1] < 0) {
            snprintf(msg, sizeof msg, "%s: mimic_leader[%d] = %d is not an actuated joint", MODEL_NAME,
                     i + 1, (int)leader);
            b->log(b, BLOCK_ERROR, msg);
            return 0;
        }
        c->mimic = 1;
        c->column[i] = column[leader - 1];
        c->T[i * N_JOINTS + column[leader - 1]] = b->r[V_mimic_multiplier + i];
        c->offset[i] = b->r[V_mimic_offset + i];
    }
    if (n != N_JOINTS) {
        snprintf(msg, sizeof msg, "%s: %d joints have mimic_leader 0, not the %d actuated ones", MODEL_NAME,
                 n, N_JOINTS);
        b->log(b, BLOCK_ERROR, msg);
        return 0;
    }
    return 1;
}

/* The bodies' positions (offset) or velocities and accelerations (no offset) of the joints'. */
static void couple(const Coupling *c, const double *x, int with_offset, double *body) {
    for (int i = 0; i < N_BODIES; i++) /* T has one nonzero a row: O(bodies), not O(bodies N) */
        body[i] = (with_offset ? c->offset[i] : 0.0) + c->T[i * N_JOINTS + c->column[i]] * x[c->column[i]];
}

/* The dynamics of the bodies, armature[j] on actuated joint j's axis. */
static RobotDynamics *robot_from_parameters(Block *b, const Coupling *c, const double *armature) {
    int parent[N_BODIES], type[N_BODIES];
    double inertia[10 * N_BODIES], rotor[N_BODIES];
    char msg[300];
    for (int j = 0; j < N_BODIES; j++) {
        const int32_t p = b->i[V_parent + j]; /* counts joints from 1, 0 is the base */
        if (p < 0 || p > j) {
            snprintf(msg, sizeof msg, "%s: parent[%d] = %d must be 0 (the base) or a joint before "
                     "it", MODEL_NAME, j + 1, (int)p);
            b->log(b, BLOCK_ERROR, msg);
            return NULL;
        }
        parent[j] = p - 1;
        type[j] = b->i[V_joint_type + j];
        rotor[j] = 0.0;
        inertia[10 * j] = b->r[V_mass + j];
        for (int k = 0; k < 3; k++) inertia[10 * j + 1 + k] = b->r[V_com + 3 * j + k];
        for (int k = 0; k < 6; k++) inertia[10 * j + 4 + k] = b->r[V_inertia + 6 * j + k];
    }
    for (int j = 0; j < N_JOINTS; j++) rotor[c->body[j]] = armature[j];
    char error[256];
    RobotDynamics *rd = rd_create(N_BODIES, parent, type, &b->r[V_axis], &b->r[V_origin], inertia,
                                  rotor, &b->r[V_gravity], error, (int)sizeof error);
    if (!rd) {
        snprintf(msg, sizeof msg, "%s: robot data: %s", MODEL_NAME, error);
        b->log(b, BLOCK_ERROR, msg);
    }
    return rd;
}

#endif
