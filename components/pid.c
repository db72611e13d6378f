/* PID (paper 3.3.1): eq. (6), the incremental (velocity) form with saturation. Storing the
 * saturated u[k-1] is what keeps the integral from winding up. */
#include "block.h"
#include "model.h"

BlockStatus block_init(Block *b) {
    if (b->r[V_u_min] > b->r[V_u_max]) {
        b->log(b, BLOCK_ERROR, "PID: u_min is greater than u_max");
        return BLOCK_ERROR;
    }
    return BLOCK_OK;
}

void block_free(Block *b) { (void)b; }

BlockStatus block_outputs(Block *b) {
    double *r = b->r;
    const double e = r[V_Ref] - r[V_Sen];
    double u = r[V_u1] + r[V_Kp] * (e - r[V_e1]) + r[V_Ki] * e +
               r[V_Kd] * (e - 2.0 * r[V_e1] + r[V_e2]);
    if (u > r[V_u_max]) u = r[V_u_max];
    if (u < r[V_u_min]) u = r[V_u_min];
    r[V_e] = e;
    r[V_Out] = u;
    return BLOCK_OK;
}

BlockStatus block_step(Block *b, double h) {
    (void)h; /* the gains are per sample */
    double *r = b->r;
    r[V_e2] = r[V_e1];
    r[V_e1] = r[V_e];
    r[V_u1] = r[V_Out];
    return BLOCK_OK;
}
