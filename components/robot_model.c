/* Robot Model (paper 3.4.1): eq. (1) along the desired trajectory. */
#include <stdlib.h>

#include "block.h"
#include "model.h"
#include "robot_dynamics.h"
#include "robot_params.h"

BlockStatus block_init(Block *b) {
    b->state = robot_from_parameters(b, &b->r[V_armature]);
    return b->state ? BLOCK_OK : BLOCK_ERROR;
}

void block_free(Block *b) {
    rd_free(b->state);
    b->state = NULL;
}

BlockStatus block_outputs(Block *b) {
    const double *in = &b->r[V_In];
    rd_inverse(b->state, in, in + N_JOINTS, in + 2 * N_JOINTS, &b->r[V_Out]);
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)b, (void)h;
    return BLOCK_OK;
}
