/* A controller built on the Robot Model (paper 3.4.1), as ControllerNPIDFF (3.4.2) is, but with
 * the model evaluated along the measured motion instead of the desired one:
 *   Law 1, PD + gravity compensation: the model at rest at the measured q gives the gravity
 *     torque G(q); act = PID + the voltage of that torque at stall (R G(q) / (G Kt)).
 *   Law 2, computed torque: the PIDs give the acceleration correction, the model the torque
 *     D(q) (qdd_d + u) + H(q, qd) + G(q); act = the voltage that makes the motor deliver it,
 *     friction included, at the measured speed: v = R i + Kb G qd, G Kt i = tau + friction. */
#include <math.h>

#include "block.h"
#include "model.h"

BlockStatus block_init(Block *b) {
    if (b->i[V_Law] != 1 && b->i[V_Law] != 2) {
        b->log(b, BLOCK_ERROR, "ControllerModel: Law must be 1 (PD + gravity compensation) or 2 (computed torque)");
        return BLOCK_ERROR;
    }
    for (int j = 0; j < N_JOINTS; j++)
        if (!(b->r[V_Kt + j] != 0 && b->r[V_GearRatio + j] != 0)) {
            b->log(b, BLOCK_ERROR, "ControllerModel: Kt and GearRatio must be non-zero");
            return BLOCK_ERROR;
        }
    if (!(b->r[V_FrictionVelocity] > 0)) {
        b->log(b, BLOCK_ERROR, "ControllerModel: FrictionVelocity must be positive");
        return BLOCK_ERROR;
    }
    return BLOCK_OK;
}

void block_free(Block *b) { (void)b; }

BlockStatus block_outputs(Block *b) {
    double *r = b->r;
    const int computed_torque = b->i[V_Law] == 2;
    for (int j = 0; j < N_JOINTS; j++) {
        const double q = r[V_sensor + j], qd = r[V_sensor + N_JOINTS + j];
        r[V_In_model + j] = q;
        r[V_In_model + N_JOINTS + j] = computed_torque ? qd : 0.0;
        r[V_In_model + 2 * N_JOINTS + j] = computed_torque ? r[V_reference + 2 * N_JOINTS + j] + r[V_Out + j] : 0.0;
        r[V_Ref + j] = r[V_reference + j];
        r[V_Sen + j] = q;
    }
    for (int j = 0; j < N_JOINTS; j++) {
        const double G = r[V_GearRatio + j], qd = r[V_sensor + N_JOINTS + j];
        double tau = r[V_Out_model + j], v;
        if (computed_torque) {
            tau += r[V_Fv + j] * qd + r[V_Fc + j] * tanh(qd / r[V_FrictionVelocity]);
            v = r[V_R + j] * tau / (G * r[V_Kt + j]) + r[V_Kb + j] * G * qd;
        } else {
            v = r[V_R + j] * tau / (G * r[V_Kt + j]);
        }
        r[V_feedforward + j] = v;
        r[V_act + j] = computed_torque ? v : r[V_Out + j] + v;
    }
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)b, (void)h;
    return BLOCK_OK;
}
