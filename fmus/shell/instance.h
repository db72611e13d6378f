/* The part of an FMU instance that does not depend on the FMI version: the variables, the
 * call-sequence state machine, logging, and the link to the block's equations.
 * fmi2.c and fmi3.c translate their API onto this. */
#ifndef INSTANCE_H
#define INSTANCE_H

#include <stddef.h>
#include <stdint.h>

#include "block.h"

typedef enum { TYPE_REAL, TYPE_INTEGER, TYPE_BOOLEAN } VariableType;
typedef enum {
    CAUSALITY_INDEPENDENT, CAUSALITY_PARAMETER, CAUSALITY_CALCULATEDPARAMETER,
    CAUSALITY_INPUT, CAUSALITY_OUTPUT, CAUSALITY_LOCAL
} Causality;
typedef enum {
    VARIABILITY_CONSTANT, VARIABILITY_FIXED, VARIABILITY_TUNABLE, VARIABILITY_DISCRETE,
    VARIABILITY_CONTINUOUS
} Variability;

typedef struct {
    VariableType type;
    Causality causality;
    Variability variability;
    int offset; /* into Block.r / .i / .b; -1 for time */
    const char *name;
} VariableInfo;

#include "model.h"

/* The states of FMI 2's and FMI 3's call sequences, as bits so that a call names the set of
 * states it is allowed in. */
typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INITIALIZATION = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2, /* CS: between doSteps */
    ST_EVENT = 1 << 3,         /* ME: event mode */
    ST_CONTINUOUS = 1 << 4,    /* ME: continuous-time mode */
    ST_TERMINATED = 1 << 5,
    ST_ERROR = 1 << 6,
    ST_FATAL = 1 << 7
} State;
#define ST_ANY_BUT_FATAL 0x7f

/* Status codes, equal in FMI 2 and FMI 3 for OK/Warning/Discard/Error/Fatal. */
typedef enum { S_OK = 0, S_WARNING = 1, S_DISCARD = 2, S_ERROR = 3, S_FATAL = 4 } Status;

/* The log categories, as bits (instance_log takes one; errors are always logged) */
enum { LOG_EVENTS = 1, LOG_WARNING = 2, LOG_ERROR = 4, LOG_CALLS = 8 };

typedef struct Instance Instance;
/* The importer's logger, of FMI 2's or FMI 3's type: ISO C converts function pointers only to
 * function pointers, never through void * */
typedef void (*Logger)(void);
/* Hands one message to the importer's logger, in the form its FMI version wants. */
typedef void (*Emit)(Instance *inst, Status status, const char *category, const char *message);

struct Instance {
    uint32_t magic;
    char *name;
    int model_exchange;
    State state;
    int logging_on;
    unsigned categories; /* LOG_* bits */
    Emit emit;
    void *env;    /* the importer's componentEnvironment / instanceEnvironment */
    Logger logger; /* the importer's logger function, cast back by emit */
    char *resources;
    int needs_init; /* a parameter changed: block_init again before computing */
    int dirty;      /* inputs or state changed: block_outputs before outputs are read */
    int derivatives_stale; /* the outputs changed since block_derivatives: again before one is read */
    Block block;
    double r[NUM_REALS + 1];
    int32_t i[NUM_INTEGERS + 1];
    int b[NUM_BOOLEANS + 1];
};

/* name/token/resources as the importer gave them; resources already decoded to a path.
 * Returns the handle the importer is given (not the Instance: instance_enter turns it into
 * one), or NULL on failure after logging why through emit. */
void *instance_new(const char *name, const char *token, const char *resources,
                       int model_exchange, Emit emit, void *env, Logger logger, int logging_on);
void instance_free(void *handle, const char *function);

/* Checks that handle is a live instance and the call is allowed in its state; logs the
 * call under logCalls. Returns the instance or NULL (after logging the error). */
Instance *instance_enter(void *handle, const char *function, unsigned allowed);

/* the format checks of GCC and Clang; MSVC has none */
#if defined(__GNUC__)
#define PRINTF_LIKE(f, a) __attribute__((format(printf, f, a)))
#else
#define PRINTF_LIKE(f, a)
#endif
void instance_log(Instance *inst, Status status, unsigned category, const char *fmt, ...)
    PRINTF_LIKE(4, 5);
Status instance_error(Instance *inst, const char *fmt, ...) PRINTF_LIKE(2, 3);
Status instance_set_logging(Instance *inst, int on, size_t n, const char *const categories[]);

/* Variable access by value reference, with the checks FMI asks for. */
Status instance_set_real(Instance *inst, const char *function, const unsigned vr[], size_t n,
                         const double values[]);
Status instance_set_integer(Instance *inst, const char *function, const unsigned vr[], size_t n,
                            const int32_t values[]);
Status instance_set_boolean(Instance *inst, const char *function, unsigned vr, int value);
Status instance_get_real(Instance *inst, const char *function, const unsigned vr[], size_t n,
                         double values[]);
Status instance_get_integer(Instance *inst, const char *function, const unsigned vr[], size_t n,
                            int32_t values[]);
Status instance_get_boolean(Instance *inst, const char *function, unsigned vr, int *value);

/* setupExperiment's / enterInitializationMode's arguments: finite times, stop after start. */
Status instance_check_experiment(Instance *inst, const char *function, int tolerance_defined,
                                 double tolerance, double start, int stop_defined, double stop);
Status instance_enter_initialization(Instance *inst, double start_time);
Status instance_exit_initialization(Instance *inst);
Status instance_do_step(Instance *inst, double t, double h);
Status instance_reset(Instance *inst);

/* Model Exchange */
Status instance_set_time(Instance *inst, double t);
Status instance_event_update(Instance *inst, int *states_changed, int *next_defined, double *next);
Status instance_get_states(Instance *inst, double x[], size_t nx);
Status instance_set_states(Instance *inst, const double x[], size_t nx);
Status instance_get_derivatives(Instance *inst, double dx[], size_t nx);
Status instance_get_nominals(Instance *inst, double x[], size_t nx);

/* FMI 2's resource location: a file: URI with %-escapes (file:/path or file:///path) to a
 * plain path, malloc'ed; NULL if it is not a file: URI. */
char *instance_uri_to_path(const char *uri);

#endif
