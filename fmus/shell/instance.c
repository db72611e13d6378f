#define MODEL_VARIABLE_TABLE
#include "instance.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "lock.h"

#define MAGIC 0x524f424fu /* "ROBO" */

/* The one process-wide structure: which handles are live, and the last freed ones with their
 * loggers. It holds no model data (instances never see each other); it exists so that a call
 * on a freed or foreign handle -- freeInstance twice above all -- is an error with a message
 * instead of a use-after-free. */
#define GRAVEYARD 64
typedef struct {
    const void *handle;
    Emit emit;
    void *env;
    Logger logger;
    char name[64];
} Ghost;
static Lock registry_lock = LOCK_INITIALIZER;
static Instance **live;
static size_t n_live, cap_live;
static Ghost ghosts[GRAVEYARD];
static size_t next_ghost;

static int registry_add(Instance *inst) {
    int ok = 1;
    lock_acquire(&registry_lock);
    if (n_live == cap_live) {
        size_t cap = cap_live ? 2 * cap_live : 16;
        Instance **p = realloc(live, cap * sizeof *p);
        if (p) { live = p; cap_live = cap; } else ok = 0;
    }
    if (ok) live[n_live++] = inst;
    for (size_t k = 0; k < GRAVEYARD; k++) /* the address may be reused by malloc */
        if (ghosts[k].handle == inst) ghosts[k].handle = NULL;
    lock_release(&registry_lock);
    return ok;
}

static int registry_is_live(const void *handle) {
    int found = 0;
    lock_acquire(&registry_lock);
    for (size_t k = 0; k < n_live && !found; k++) found = live[k] == handle;
    lock_release(&registry_lock);
    return found;
}

static void registry_remove(Instance *inst) {
    lock_acquire(&registry_lock);
    for (size_t k = 0; k < n_live; k++)
        if (live[k] == inst) { live[k] = live[--n_live]; break; }
    Ghost *g = &ghosts[next_ghost++ % GRAVEYARD];
    g->handle = inst;
    g->emit = inst->emit;
    g->env = inst->env;
    g->logger = inst->logger;
    snprintf(g->name, sizeof g->name, "%s", inst->name ? inst->name : "");
    if (n_live == 0) { free(live); live = NULL; cap_live = 0; }
    lock_release(&registry_lock);
}

/* A call on a handle that is not live: tell the logger it had, if we still know it. */
static void report_dead_handle(const void *handle, const char *function) {
    Ghost g = {0};
    lock_acquire(&registry_lock);
    for (size_t k = 0; k < GRAVEYARD; k++)
        if (handle && ghosts[k].handle == handle) g = ghosts[k];
    lock_release(&registry_lock);
    if (!g.emit) return; /* NULL or a pointer we never made: nobody to tell */
    char msg[256];
    snprintf(msg, sizeof msg, "%s: instance \"%s\" was already freed", function, g.name);
    Instance ghost = {0};
    ghost.name = g.name;
    ghost.env = g.env;
    ghost.logger = g.logger;
    g.emit(&ghost, S_ERROR, "logStatusError", msg);
}

/* ------------------------------------------------------------------------------ logging */

void instance_log(Instance *inst, Status status, const char *category, const char *fmt, ...) {
    unsigned bit = !strcmp(category, "logEvents")          ? LOG_EVENTS
                   : !strcmp(category, "logStatusWarning") ? LOG_WARNING
                   : !strcmp(category, "logCalls")         ? LOG_CALLS
                                                           : LOG_ERROR;
    /* errors always reach the importer; the rest only when asked for */
    if (!inst->emit || (bit != LOG_ERROR && !(inst->logging_on && (inst->categories & bit))))
        return;
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    inst->emit(inst, status, category, msg);
}

/* One rule for every error, the standard's (FMI 2.0 2.1.3, FMI 3.0 2.2.3): after fmiError,
 * illegal arguments and calls in the wrong state included, the simulation cannot go on with
 * this instance; only getters, reset and free are allowed. */
Status instance_error(Instance *inst, const char *fmt, ...) {
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    instance_log(inst, S_ERROR, "logStatusError", "%s", msg);
    if (inst->magic == MAGIC && inst->state != ST_FATAL) inst->state = ST_ERROR;
    return S_ERROR;
}

static void block_log(const Block *b, BlockStatus status, const char *message) {
    Instance *inst = b->host;
    if (status == BLOCK_ERROR)
        instance_log(inst, S_ERROR, "logStatusError", "%s", message);
    else if (status == BLOCK_WARNING)
        instance_log(inst, S_WARNING, "logStatusWarning", "%s", message);
    else
        instance_log(inst, S_OK, "logEvents", "%s", message);
}

Status instance_set_logging(Instance *inst, int on, size_t n, const char *const categories[]) {
    unsigned bits = 0;
    if (n && !categories) return instance_error(inst, "setDebugLogging: categories is NULL");
    for (size_t k = 0; k < n; k++) {
        const char *c = categories[k];
        if (!c) return instance_error(inst, "setDebugLogging: category %lu is NULL", (unsigned long)k);
        if (!strcmp(c, "logEvents")) bits |= LOG_EVENTS;
        else if (!strcmp(c, "logStatusWarning")) bits |= LOG_WARNING;
        else if (!strcmp(c, "logStatusError")) bits |= LOG_ERROR;
        else if (!strcmp(c, "logCalls")) bits |= LOG_CALLS;
        else return instance_error(inst, "setDebugLogging: unknown log category \"%s\"", c);
    }
    inst->logging_on = on;
    inst->categories = n ? bits : (LOG_EVENTS | LOG_WARNING | LOG_ERROR | LOG_CALLS);
    return S_OK;
}

/* ---------------------------------------------------------------------------- lifecycle */

static void load_start_values(Instance *inst) {
    memcpy(inst->r, START_REAL, sizeof inst->r);
    memcpy(inst->i, START_INTEGER, sizeof inst->i);
    memcpy(inst->b, START_BOOLEAN, sizeof inst->b);
    inst->block.time = 0;
    inst->needs_init = 1;
    inst->dirty = 1;
}

/* strdup, which C99 does not have */
static char *copy_string(const char *s) {
    size_t n = strlen(s) + 1;
    char *copy = malloc(n);
    return copy ? memcpy(copy, s, n) : NULL;
}

Instance *instance_new(const char *name, const char *token, const char *resources,
                       int model_exchange, Emit emit, void *env, Logger logger, int logging_on) {
    Instance tmp = {0}; /* enough to log through before anything is allocated */
    tmp.name = (char *)(name ? name : "");
    tmp.emit = emit;
    tmp.env = env;
    tmp.logger = logger;
    if (!name || !*name) {
        instance_error(&tmp, "instantiate: the instance name is empty");
        return NULL;
    }
    if (!token || strcmp(token, INSTANTIATION_TOKEN) != 0) {
        instance_error(&tmp, "instantiate: GUID/instantiationToken \"%s\" does not match this "
                       "binary's \"%s\" (modelDescription.xml and binary from different builds?)",
                       token ? token : "(null)", INSTANTIATION_TOKEN);
        return NULL;
    }
    if (model_exchange && !HAS_MODEL_EXCHANGE) {
        instance_error(&tmp, "instantiate: %s supports co-simulation only", MODEL_NAME);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof *inst);
    if (!inst || !(inst->name = copy_string(name))) {
        free(inst);
        instance_error(&tmp, "instantiate: out of memory");
        return NULL;
    }
    inst->magic = MAGIC;
    inst->model_exchange = model_exchange;
    inst->state = ST_INSTANTIATED;
    inst->emit = emit;
    inst->env = env;
    inst->logger = logger;
    inst->logging_on = logging_on;
    inst->categories = LOG_EVENTS | LOG_WARNING | LOG_ERROR;
    inst->block.r = inst->r;
    inst->block.i = inst->i;
    inst->block.b = inst->b;
    inst->block.log = block_log;
    inst->block.host = inst;
    if (resources) {
        inst->resources = copy_string(resources);
        inst->block.resources = inst->resources;
        instance_log(inst, S_OK, "logEvents", "resources at \"%s\"", resources);
    }
    load_start_values(inst);
    if (!registry_add(inst)) {
        instance_error(&tmp, "instantiate: out of memory");
        free(inst->resources);
        free(inst->name);
        free(inst);
        return NULL;
    }
    return inst;
}

void instance_free(void *handle, const char *function) {
    if (!registry_is_live(handle)) {
        report_dead_handle(handle, function);
        return;
    }
    Instance *inst = handle;
    instance_log(inst, S_OK, "logCalls", "%s", function);
    registry_remove(inst);
    if (inst->block.state) block_free(&inst->block);
    inst->magic = 0;
    free(inst->resources);
    free(inst->name);
    free(inst);
}

static const char *state_name(State s) {
    switch (s) {
    case ST_INSTANTIATED: return "Instantiated";
    case ST_INITIALIZATION: return "Initialization Mode";
    case ST_STEP_COMPLETE: return "Step Complete";
    case ST_EVENT: return "Event Mode";
    case ST_CONTINUOUS: return "Continuous-Time Mode";
    case ST_TERMINATED: return "Terminated";
    case ST_ERROR: return "Error";
    default: return "Fatal";
    }
}

Instance *instance_enter(void *handle, const char *function, unsigned allowed) {
    if (!registry_is_live(handle)) {
        report_dead_handle(handle, function);
        return NULL;
    }
    Instance *inst = handle;
    instance_log(inst, S_OK, "logCalls", "%s", function);
    if (!(inst->state & allowed)) {
        instance_error(inst, "%s: not allowed in state %s", function, state_name(inst->state));
        return NULL;
    }
    return inst;
}

/* Parameters are final for now: (re)build the block's state from them. */
static Status ensure_init(Instance *inst) {
    if (!inst->needs_init) return S_OK;
    if (inst->block.state) block_free(&inst->block);
    inst->block.state = NULL;
    BlockStatus s = block_init(&inst->block);
    if (s == BLOCK_ERROR) return S_ERROR;
    inst->needs_init = 0;
    inst->dirty = 1;
    return (Status)s;
}

static const char *nonfinite_name(double x) { return isnan(x) ? "NaN" : x > 0 ? "+Inf" : "-Inf"; }

/* A block's equations never hand a non-finite value on with an OK status: an overflow (inputs
 * too large, a singular mass matrix, a solver gone astray) is an error naming the variable. In
 * Model Exchange the states are the importer's: there it is Discard, which FMI 2.0.5 §2.1.3
 * recommends so that the importer retries with a smaller step; the instance stays usable. */
static Status check_finite(Instance *inst, const char *after) {
    for (size_t k = 1; k < NUM_VARIABLES; k++) {
        const VariableInfo *v = &VARIABLES[k];
        if (v->type != TYPE_REAL || v->offset < 0 || isfinite(inst->r[v->offset])) continue;
        if (inst->model_exchange) {
            instance_log(inst, S_DISCARD, "logStatusWarning", "%s: \"%s\" became %s %s at these "
                         "states: discarded, try a smaller step", MODEL_NAME, v->name,
                         nonfinite_name(inst->r[v->offset]), after);
            return S_DISCARD;
        }
        return instance_error(inst, "%s: \"%s\" became %s %s (an input or parameter out of "
                              "range?)", MODEL_NAME, v->name, nonfinite_name(inst->r[v->offset]), after);
    }
    return S_OK;
}

static Status ensure_outputs(Instance *inst) {
    Status s = ensure_init(inst);
    if (s > S_WARNING) return s;
    if (inst->dirty) {
        BlockStatus b = block_outputs(&inst->block);
        if (b == BLOCK_ERROR) return S_ERROR;
        Status finite = check_finite(inst, "computing the outputs");
        if (finite) return finite;  /* Discard keeps dirty: the next states are computed anew */
        inst->dirty = 0;
        if ((Status)b > s) s = (Status)b;
    }
    return s;
}

/* --------------------------------------------------------------------------- variables */

static const VariableInfo *lookup(Instance *inst, const char *function, unsigned vr,
                                  VariableType type) {
    static const char *type_names[] = {"a Real", "an Integer", "a Boolean"};
    if (vr >= NUM_VARIABLES) {
        instance_error(inst, "%s: unknown value reference %u", function, vr);
        return NULL;
    }
    const VariableInfo *v = &VARIABLES[vr];
    if (v->type != type) {
        instance_error(inst, "%s: value reference %u (%s) is %s, not %s", function, vr,
                       v->name, type_names[v->type], type_names[type]);
        return NULL;
    }
    return v;
}

/* Whether variable v may be set now (FMI 2.0 table 2.2.7 / FMI 3.0 2.3.1). */
static int settable(Instance *inst, const char *function, const VariableInfo *v) {
    const char *why = NULL;
    switch (v->causality) {
    case CAUSALITY_PARAMETER:
        if (v->variability == VARIABILITY_FIXED && !(inst->state & (ST_INSTANTIATED | ST_INITIALIZATION)))
            why = "is a fixed parameter and initialization is over";
        else if (v->variability == VARIABILITY_TUNABLE &&
                 !(inst->state & (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT)))
            why = "is a tunable parameter, settable only in event mode or between steps";
        break;
    case CAUSALITY_INPUT:
        if (inst->model_exchange && v->variability != VARIABILITY_CONTINUOUS && inst->state == ST_CONTINUOUS)
            why = "is a discrete input, settable only in event mode";
        else if (!(inst->state & (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS)))
            why = "is an input and the instance is not running";
        break;
    case CAUSALITY_LOCAL:
        if (v->offset >= 0 && inst->state & (ST_INSTANTIATED | ST_INITIALIZATION)) {
            /* a local with a start value (a state's initial value) may be set before it runs */
            break;
        }
        why = "is a local variable";
        break;
    default:
        why = v->causality == CAUSALITY_INDEPENDENT ? "is the independent variable"
                                                     : "is computed by the model";
    }
    if (why) {
        instance_error(inst, "%s: \"%s\" %s", function, v->name, why);
        return 0;
    }
    if (v->causality == CAUSALITY_PARAMETER && inst->state & (ST_INSTANTIATED | ST_INITIALIZATION))
        inst->needs_init = 1;
    inst->dirty = 1;
    return 1;
}

#define DEFINE_SET(NAME, CTYPE, TYPE, ARRAY, CHECK)                                          \
    Status NAME(Instance *inst, const char *function, const unsigned vr[], size_t n,          \
                const CTYPE values[]) {                                                      \
        for (size_t k = 0; k < n; k++) {                                                     \
            const VariableInfo *v = lookup(inst, function, vr[k], TYPE);                     \
            if (!v || !settable(inst, function, v)) return S_ERROR;                          \
            CHECK;                                                                           \
            inst->ARRAY[v->offset] = values[k];                                              \
        }                                                                                    \
        return S_OK;                                                                         \
    }

DEFINE_SET(instance_set_real, double, TYPE_REAL, r,
           if (!isfinite(values[k])) return instance_error(inst, "%s: \"%s\" set to %s (not a "
                                                           "finite number)", function, v->name,
                                                           nonfinite_name(values[k])))
DEFINE_SET(instance_set_integer, int32_t, TYPE_INTEGER, i, (void)0)

Status instance_set_boolean(Instance *inst, const char *function, unsigned vr, int value) {
    const VariableInfo *v = lookup(inst, function, vr, TYPE_BOOLEAN);
    if (!v || !settable(inst, function, v)) return S_ERROR;
    inst->b[v->offset] = value != 0;
    return S_OK;
}

static Status prepare_get(Instance *inst) {
    if (inst->state & (ST_ERROR | ST_TERMINATED)) return S_OK; /* the last values, for debugging */
    return ensure_outputs(inst);
}

Status instance_get_real(Instance *inst, const char *function, const unsigned vr[], size_t n,
                         double values[]) {
    Status s = prepare_get(inst);
    if (s > S_WARNING) return s;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] == 0) { values[k] = inst->block.time; continue; }
        const VariableInfo *v = lookup(inst, function, vr[k], TYPE_REAL);
        if (!v) return S_ERROR;
        values[k] = inst->r[v->offset];
    }
    return s;
}

Status instance_get_integer(Instance *inst, const char *function, const unsigned vr[], size_t n,
                            int32_t values[]) {
    Status s = prepare_get(inst);
    if (s > S_WARNING) return s;
    for (size_t k = 0; k < n; k++) {
        const VariableInfo *v = lookup(inst, function, vr[k], TYPE_INTEGER);
        if (!v) return S_ERROR;
        values[k] = inst->i[v->offset];
    }
    return s;
}

Status instance_get_boolean(Instance *inst, const char *function, unsigned vr, int *value) {
    Status s = prepare_get(inst);
    if (s > S_WARNING) return s;
    const VariableInfo *v = lookup(inst, function, vr, TYPE_BOOLEAN);
    if (!v) return S_ERROR;
    *value = inst->b[v->offset];
    return s;
}

/* ------------------------------------------------------------------------- simulation */

Status instance_check_experiment(Instance *inst, const char *function, int tolerance_defined,
                                 double tolerance, double start, int stop_defined, double stop) {
    if (!isfinite(start))
        return instance_error(inst, "%s: startTime %g is not finite", function, start);
    if (stop_defined && !(isfinite(stop) && stop >= start))
        return instance_error(inst, "%s: stopTime %g is not a finite time after startTime %g",
                              function, stop, start);
    if (tolerance_defined && !(isfinite(tolerance) && tolerance > 0))
        return instance_error(inst, "%s: tolerance %g is not positive", function, tolerance);
    return S_OK;
}

Status instance_enter_initialization(Instance *inst, double start_time) {
    inst->block.time = start_time;
    inst->state = ST_INITIALIZATION;
    return S_OK;
}

Status instance_exit_initialization(Instance *inst) {
    Status s = ensure_outputs(inst);
    if (s > S_WARNING) {
        inst->state = ST_ERROR;
        return s;
    }
    if (inst->model_exchange) {
        int changed, defined;
        double next;
        inst->state = ST_EVENT;
        return instance_event_update(inst, &changed, &defined, &next);
    }
    inst->state = ST_STEP_COMPLETE;
    return s;
}

Status instance_do_step(Instance *inst, double t, double h) {
    if (!isfinite(t))
        return instance_error(inst, "doStep: currentCommunicationPoint %g is not finite", t);
    if (!(h > 0) || !isfinite(h) || !isfinite(t + h))
        return instance_error(inst, "doStep: communication step size %g must be positive and finite", h);
    const double tol = 1e-9 * fmax(1.0, fabs(t));
    if (fabs(t - inst->block.time) > tol)
        return instance_error(inst, "doStep: currentCommunicationPoint %.17g is not the instance's "
                              "time %.17g", t, inst->block.time);
    Status s = ensure_outputs(inst); /* the outputs at t are what the step starts from */
    if (s > S_WARNING) { inst->state = ST_ERROR; return s; }
    BlockStatus b = block_step(&inst->block, h);
    if (b == BLOCK_ERROR) {
        inst->state = ST_ERROR;
        return S_ERROR;
    }
    if (check_finite(inst, "in doStep")) return S_ERROR;
    inst->block.time = t + h;
    inst->dirty = 1;
    return (Status)b > s ? (Status)b : s;
}

Status instance_reset(Instance *inst) {
    if (inst->block.state) block_free(&inst->block);
    inst->block.state = NULL;
    load_start_values(inst);
    inst->state = ST_INSTANTIATED;
    return S_OK;
}

/* ------------------------------------------------------------------ Model Exchange */

Status instance_set_time(Instance *inst, double t) {
    if (!isfinite(t)) return instance_error(inst, "setTime: time %g is not finite", t);
    inst->block.time = t;
    inst->dirty = 1;
    return S_OK;
}

Status instance_event_update(Instance *inst, int *states_changed, int *next_defined, double *next) {
    *states_changed = 0;
    *next_defined = 0;
    *next = 0;
#if HAS_MODEL_EXCHANGE
    Status s = ensure_init(inst);
    if (s > S_WARNING) return s;
    double te = -1;
    *states_changed = block_event(&inst->block, &te);
    inst->dirty = 1;
    if (te >= 0) {
        *next_defined = 1;
        *next = te;
    }
#else
    (void)inst;
#endif
    return S_OK;
}

static Status check_nx(Instance *inst, size_t nx, const void *x, const char *function) {
    if (nx && !x) return instance_error(inst, "%s: the array is NULL", function);
    if (nx != NUM_STATES)
        return instance_error(inst, "%s: %lu states asked for, the model has %d", function,
                              (unsigned long)nx,
                              NUM_STATES);
    return S_OK;
}

Status instance_get_states(Instance *inst, double x[], size_t nx) {
    if (check_nx(inst, nx, x, "getContinuousStates")) return S_ERROR;
    Status s = ensure_init(inst);
    if (s > S_WARNING) return s;
    for (size_t k = 0; k < nx; k++) x[k] = inst->r[STATE_OFFSETS[k]];
    return S_OK;
}

Status instance_set_states(Instance *inst, const double x[], size_t nx) {
    if (check_nx(inst, nx, x, "setContinuousStates")) return S_ERROR;
    for (size_t k = 0; k < nx; k++) {
        if (!isfinite(x[k]))
            return instance_error(inst, "setContinuousStates: state %lu set to %s (not a finite "
                                  "number)", (unsigned long)k, nonfinite_name(x[k]));
        inst->r[STATE_OFFSETS[k]] = x[k];
    }
    inst->dirty = 1;
    return S_OK;
}

Status instance_get_derivatives(Instance *inst, double dx[], size_t nx) {
    if (check_nx(inst, nx, dx, "getDerivatives")) return S_ERROR;
    Status s = ensure_outputs(inst);
    if (s > S_WARNING) return s;
    for (size_t k = 0; k < nx; k++) dx[k] = inst->r[DERIVATIVE_OFFSETS[k]];
    return s;
}

Status instance_get_nominals(Instance *inst, double x[], size_t nx) {
    if (check_nx(inst, nx, x, "getNominalsOfContinuousStates")) return S_ERROR;
    for (size_t k = 0; k < nx; k++) x[k] = 1.0;
    return S_OK;
}

/* ---------------------------------------------------------------------- resources */

static int hexval(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

char *instance_uri_to_path(const char *uri) {
    if (!uri || strncmp(uri, "file:", 5) != 0) return NULL;
    const char *p = uri + 5;
    if (!strncmp(p, "///", 3)) p += 2;              /* file:///path -> /path */
    else if (!strncmp(p, "//localhost/", 12)) p += 11; /* file://localhost/path */
    else if (!strncmp(p, "//", 2)) return NULL;       /* another host */
    char *path = malloc(strlen(p) + 1), *o = path;
    if (!path) return NULL;
    for (; *p; p++) {
        int hi, lo;
        if (*p == '%' && (hi = hexval(p[1])) >= 0 && (lo = hexval(p[2])) >= 0) {
            *o++ = (char)(hi * 16 + lo);
            p += 2;
        } else {
            *o++ = *p;
        }
    }
    *o = 0;
#ifdef _WIN32
    /* file:///C:/dir names C:/dir on Windows */
    if (path[0] == '/' && path[1] && path[2] == ':') memmove(path, path + 1, strlen(path));
#endif
    return path;
}
