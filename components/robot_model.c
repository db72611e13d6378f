/* Robot Model (paper 3.4.1): eq. (1) along the desired trajectory. */
#include <stdlib.h>

#include "block.h"
#include "model.h"
#include "robot_dynamics.h"
#include "robot_params.h"

typedef struct {
    RobotDynamics *rd;
    Coupling coupling;
} RobotModel;

BlockStatus block_init(Block *b) {
    RobotModel *m = calloc(1, sizeof *m);
    if (!m) return BLOCK_ERROR;
    if (!coupling_from_parameters(b, &m->coupling) ||
        !(m->rd = robot_from_parameters(b, &m->coupling, &b->r[V_armature]))) {
        free(m);
        return BLOCK_ERROR;
    }
    b->state = m;
    return BLOCK_OK;
}

void block_free(Block *b) {
    RobotModel *m = b->state;
    if (m) rd_free(m->rd);
    free(m);
    b->state = NULL;
}

BlockStatus block_outputs(Block *b) {
    RobotModel *m = b->state;
    const double *in = &b->r[V_In];
    if (!m->coupling.mimic) {
        rd_inverse(m->rd, in, in + N_JOINTS, in + 2 * N_JOINTS, &b->r[V_Out]);
        return BLOCK_OK;
    }
    /* the bodies move with the joints; each joint's torque is what it drives: T' tau_bodies */
    double q[N_BODIES], qd[N_BODIES], qdd[N_BODIES], tau[N_BODIES];
    couple(&m->coupling, in, 1, q);
    couple(&m->coupling, in + N_JOINTS, 0, qd);
    couple(&m->coupling, in + 2 * N_JOINTS, 0, qdd);
    rd_inverse(m->rd, q, qd, qdd, tau);
    for (int j = 0; j < N_JOINTS; j++) {
        double s = 0;
        for (int i = 0; i < N_BODIES; i++) s += m->coupling.T[i * N_JOINTS + j] * tau[i];
        b->r[V_Out + j] = s;
    }
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)b, (void)h;
    return BLOCK_OK;
}
