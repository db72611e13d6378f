/* ControllerNPID (paper 3.3.2): the PIDs are blocks of their own; this one routes the vectors
 * to them and back. */
#include "block.h"
#include "model.h"

BlockStatus block_init(Block *b) {
    (void)b;
    return BLOCK_OK;
}

void block_free(Block *b) { (void)b; }

BlockStatus block_outputs(Block *b) {
    double *r = b->r;
    for (int j = 0; j < N_JOINTS; j++) {
        r[V_Ref + j] = r[V_reference + j];
        r[V_Sen + j] = r[V_sensor + j];
        r[V_act + j] = r[V_Out + j];
    }
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)b, (void)h;
    return BLOCK_OK;
}
