/* The robot of a block that includes fmus/blocks/_robot.toml, built from its parameters.
 * Include after model.h. */
#ifndef ROBOT_PARAMS_H
#define ROBOT_PARAMS_H

#include <stdio.h>

#include "block.h"
#include "robot_dynamics.h"

static RobotDynamics *robot_from_parameters(Block *b, const double *armature) {
    int parent[N_JOINTS], type[N_JOINTS];
    double inertia[10 * N_JOINTS];
    char msg[300];
    for (int j = 0; j < N_JOINTS; j++) {
        const int32_t p = b->i[V_parent + j]; /* counts joints from 1, 0 is the base */
        if (p < 0 || p > j) {
            snprintf(msg, sizeof msg, "%s: parent[%d] = %d must be 0 (the base) or a joint before "
                     "it", MODEL_NAME, j + 1, (int)p);
            b->log(b, BLOCK_ERROR, msg);
            return NULL;
        }
        parent[j] = p - 1;
        type[j] = b->i[V_joint_type + j];
        inertia[10 * j] = b->r[V_mass + j];
        for (int k = 0; k < 3; k++) inertia[10 * j + 1 + k] = b->r[V_com + 3 * j + k];
        for (int k = 0; k < 6; k++) inertia[10 * j + 4 + k] = b->r[V_inertia + 6 * j + k];
    }
    char error[256];
    RobotDynamics *rd = rd_create(N_JOINTS, parent, type, &b->r[V_axis], &b->r[V_origin], inertia,
                                  armature, &b->r[V_gravity], error, (int)sizeof error);
    if (!rd) {
        snprintf(msg, sizeof msg, "%s: robot data: %s", MODEL_NAME, error);
        b->log(b, BLOCK_ERROR, msg);
    }
    return rd;
}

#endif
