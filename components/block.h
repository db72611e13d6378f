/* The interface between a block's equations (components/) and the FMI shells (fmus/shell).
 * A component knows nothing of FMI: it reads and writes its variables through the arrays
 * below, at the offsets V_<name> that fmus/codegen generates from the block's declaration
 * (fmus/blocks/<Block>.toml) into "model.h". */
#ifndef BLOCK_H
#define BLOCK_H

#include <stdint.h>

/* POSIX's pi, which MSVC's math.h gives only with _USE_MATH_DEFINES (same tokens as glibc's) */
#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

typedef enum { BLOCK_OK = 0, BLOCK_WARNING = 1, BLOCK_ERROR = 3 } BlockStatus;

typedef struct Block Block;
struct Block {
    double *r;             /* Real variables in declaration order, vector elements contiguous */
    int32_t *i;            /* Integer variables */
    int *b;                /* Boolean variables, 0 or 1 */
    double time;           /* the block's time; the shell advances it after block_step */
    void *state;           /* the component's private state (block_init allocates it) */
    const char *resources; /* the FMU's resources folder as a plain path, or NULL */
    void (*log)(const Block *b, BlockStatus status, const char *message);
    void *host;            /* the shell's instance behind log */
};

/* Every component defines these. */

/* Parameters are final: check them, build what depends on them, set the initial state.
 * Called again (after block_free) when a parameter changes before initialization ends. */
BlockStatus block_init(Block *b);
void block_free(Block *b);
/* Outputs from the current inputs and state. Called before outputs are read whenever an
 * input or the state changed. */
BlockStatus block_outputs(Block *b);
/* Advance the state from b->time over a communication step h: discrete blocks latch their
 * state (the inputs were those of sample b->time), continuous ones integrate. */
BlockStatus block_step(Block *b, double h);

/* Blocks with continuous states (Model Exchange) also define: the state derivatives (their
 * der() variables) from the current inputs and state, after block_outputs; called only when
 * one is read (getDerivatives, or a get of one). */
BlockStatus block_derivatives(Block *b);
/* and: handle an event at b->time
 * (inputs of discrete variability may have changed, or a time event is due). Returns 1 if
 * the continuous states changed; *next_time is the next time event (< 0 for none). */
int block_event(Block *b, double *next_time);

#endif
