/* SensorNMux (paper 3.2): sensor = [q; qd], eq. (4). The velocity is the displacement
 * over the sample period, as the encoder measures it. */
#include "block.h"
#include "model.h"

BlockStatus block_init(Block *b) {
    if (!(b->r[V_SamplePeriod] > 0)) {
        b->log(b, BLOCK_ERROR, "SensorMux: SamplePeriod must be positive");
        return BLOCK_ERROR;
    }
    return BLOCK_OK;
}

void block_free(Block *b) { (void)b; }

BlockStatus block_outputs(Block *b) {
    double *r = b->r;
    for (int j = 0; j < N_JOINTS; j++) {
        r[V_sensor + j] = r[V_Position + j];
        r[V_sensor + N_JOINTS + j] = r[V_Displacement + j] / r[V_SamplePeriod];
    }
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)b, (void)h;
    return BLOCK_OK;
}
