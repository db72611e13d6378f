/* ControllerNPIDFF (paper 3.4.2). The model's torque becomes the voltage that makes the motor
 * deliver it at the desired speed: v = R i + Kb G qd_d with G Kt i = tau_d + friction. */
#include <math.h>

#include "block.h"
#include "model.h"

BlockStatus block_init(Block *b) {
    for (int j = 0; j < N_JOINTS; j++)
        if (!(b->r[V_Kt + j] != 0 && b->r[V_GearRatio + j] != 0)) {
            b->log(b, BLOCK_ERROR, "ControllerPIDFF: Kt and GearRatio must be non-zero");
            return BLOCK_ERROR;
        }
    if (!(b->r[V_FrictionVelocity] > 0)) {
        b->log(b, BLOCK_ERROR, "ControllerPIDFF: FrictionVelocity must be positive");
        return BLOCK_ERROR;
    }
    return BLOCK_OK;
}

void block_free(Block *b) { (void)b; }

BlockStatus block_outputs(Block *b) {
    double *r = b->r;
    for (int k = 0; k < 3 * N_JOINTS; k++) r[V_In_model + k] = r[V_reference + k];
    for (int j = 0; j < N_JOINTS; j++) {
        const double G = r[V_GearRatio + j], qd = r[V_reference + N_JOINTS + j];
        const double tau = r[V_Out_model + j] + r[V_Fv + j] * qd +
                           r[V_Fc + j] * tanh(qd / r[V_FrictionVelocity]);
        r[V_feedforward + j] = r[V_R + j] * tau / (G * r[V_Kt + j]) + r[V_Kb + j] * G * qd;
        r[V_Ref + j] = r[V_reference + j];
        r[V_Sen + j] = r[V_sensor + j];
        r[V_act + j] = r[V_Out + j] + r[V_feedforward + j];
    }
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)b, (void)h;
    return BLOCK_OK;
}
