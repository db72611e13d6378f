/* Joint (paper 3.1). The displacement is the joint's motion during the last sample,
 * SensorSign * 2 pi (count - previous count) / (CountsPerRev * GearRatio); the position
 * integrates it from InitialPos, which keeps working when the card's counter wraps. */
#include <math.h>

#include "block.h"
#include "model.h"

BlockStatus block_init(Block *b) {
    const int32_t as = b->i[V_ActuatorSign], ss = b->i[V_SensorSign];
    if ((as != 1 && as != -1) || (ss != 1 && ss != -1)) {
        b->log(b, BLOCK_ERROR, "Joint: ActuatorSign and SensorSign must be +1 or -1");
        return BLOCK_ERROR;
    }
    if (!(b->r[V_GearRatio] != 0) || b->i[V_CountsPerRev] <= 0) {
        b->log(b, BLOCK_ERROR, "Joint: GearRatio must be non-zero and CountsPerRev positive");
        return BLOCK_ERROR;
    }
    b->r[V_position_prev] = b->r[V_InitialPos];
    return BLOCK_OK;
}

void block_free(Block *b) { (void)b; }

BlockStatus block_outputs(Block *b) {
    double *r = b->r;
    /* unsigned difference: a 32-bit counter that wrapped still gives the right increment */
    const int32_t delta = (int32_t)((uint32_t)b->i[V_DisplacementSensor] - (uint32_t)b->i[V_count_prev]);
    r[V_Displacement] = b->i[V_SensorSign] * 2.0 * M_PI * delta /
                        ((double)b->i[V_CountsPerRev] * r[V_GearRatio]);
    r[V_Position] = r[V_position_prev] + r[V_Displacement];
    r[V_VoltageActuator] = b->i[V_ActuatorSign] * r[V_Voltage];
    b->b[V_Index] = b->b[V_IndexSensor];
    b->b[V_ActuatorOn] = b->b[V_MotorOn];
    b->b[V_BrakeOn] = b->b[V_Brake] && b->b[V_BrakeApply];
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)h;
    b->i[V_count_prev] = b->i[V_DisplacementSensor];
    b->r[V_position_prev] = b->r[V_Position];
    return BLOCK_OK;
}
