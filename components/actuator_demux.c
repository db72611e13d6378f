/* ActuatorNDemux (paper 3.2): act, eq. (5), into the joints' voltages. */
#include "block.h"
#include "model.h"

BlockStatus block_init(Block *b) {
    (void)b;
    return BLOCK_OK;
}

void block_free(Block *b) { (void)b; }

BlockStatus block_outputs(Block *b) {
    for (int j = 0; j < N_JOINTS; j++) b->r[V_Voltage + j] = b->r[V_act + j];
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)b, (void)h;
    return BLOCK_OK;
}
