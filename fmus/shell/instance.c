#define MODEL_VARIABLE_TABLE
#include "instance.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "lock.h"

#define MAGIC 0x524f424fu /* "ROBO" */

/* The one process-wide structure: which handles are live, and who to tell about a call on a
 * freed one. It holds no model data (instances never see each other); it exists so that a
 * call on a freed or foreign handle -- freeInstance twice above all -- is an error with a
 * message instead of a use-after-free.
 *
 * A handle is a Slot in one of the chunks below, not the Instance itself: chunks are never
 * freed while the binary is loaded, so any pointer can be checked by address alone (is it a
 * slot of one of ours?) and a slot read without a lock on every call. Why that is safe with
 * threads (FMI lets different instances be called from different threads at once, one
 * instance only from one at a time):
 * - a chunk's pointer is stored once, under the lock, with release; a reader loads it with
 *   acquire, so it sees the slots zeroed; a reader that misses a chunk being added is looking
 *   for a handle that is not in it (handles are handed out only after the chunk is published);
 * - a slot's inst is written only under the lock: with release when its instance is made
 *   (after the Instance is complete), NULL when freed. The only concurrent writes a reader can
 *   meet are to other slots, so it sees its own slot's inst exactly: the instance, or NULL
 *   once freed (freeing an instance while calling it from another thread is the importer's
 *   race, as it always was);
 * - a freed slot's ghost (the logger it had) is written and read under the lock only: the slow
 *   path of a call on a freed handle.
 * Freed slots are reused oldest first, and only once the newest chunk is used up: a stale
 * handle stays recognised as freed for as long as possible. */
typedef struct Slot Slot;
#define SLOT_BYTES 128 /* a power of 2: a handle's slot found by shifts, not divisions */
struct Slot {
    Instance *inst; /* the live instance; NULL when free (atomic: read without the lock) */
    Slot *next_free;
    Emit emit; /* the ghost of the last instance in it, for report_dead_handle */
    void *env;
    Logger logger;
    char name[SLOT_BYTES - 3 * sizeof(void *) - sizeof(Emit) - sizeof(Logger)];
};
typedef char slot_is_slot_bytes[sizeof(Slot) == SLOT_BYTES ? 1 : -1];
#define FIRST_CHUNK 8 /* chunk k holds FIRST_CHUNK << k slots: 8 (2^24 - 1) instances in all */
#define CHUNKS 24
static Lock registry_lock = LOCK_INITIALIZER;
static Slot *chunks[CHUNKS];  /* written once each, under the lock (atomic reads) */
static size_t used_in_newest; /* slots handed out of the newest chunk */
static Slot *oldest_free, *newest_free;
static size_t n_live;

static size_t chunk_size(size_t k) { return (size_t)FIRST_CHUNK << k; }

/* Under the lock: a slot never handed out, a freed one, or one in a new chunk; NULL when out
 * of memory. */
static Slot *take_slot(void) {
    size_t n = 0;
    while (n < CHUNKS && chunks[n]) n++;
    if (n && used_in_newest < chunk_size(n - 1)) return &chunks[n - 1][used_in_newest++];
    if (oldest_free) {
        Slot *s = oldest_free;
        oldest_free = s->next_free;
        if (!oldest_free) newest_free = NULL;
        return s;
    }
    Slot *chunk = n < CHUNKS ? calloc(chunk_size(n), sizeof *chunk) : NULL;
    if (!chunk) return NULL;
    ATOMIC_STORE_RELEASE(&chunks[n], chunk);
    used_in_newest = 1;
    return chunk;
}

static Slot *registry_add(Instance *inst) {
    lock_acquire(&registry_lock);
    Slot *s = take_slot();
    if (s) {
        s->emit = NULL; /* no ghost: the handle is live again */
        s->next_free = NULL;
        ATOMIC_STORE_RELEASE(&s->inst, inst);
        n_live++;
    }
    lock_release(&registry_lock);
    return s;
}

/* The slot that handle is, or NULL for a pointer we never handed out; by address only, no
 * lock, the handle never dereferenced before it is known to be a slot. */
static Slot *registry_slot(const void *handle) {
    const uintptr_t h = (uintptr_t)handle;
    for (size_t k = 0; k < CHUNKS; k++) {
        Slot *chunk = ATOMIC_LOAD_ACQUIRE(&chunks[k]);
        if (!chunk) break;
        const uintptr_t at = h - (uintptr_t)chunk; /* wraps to large below the chunk */
        if (at < chunk_size(k) * SLOT_BYTES) return at % SLOT_BYTES ? NULL : chunk + at / SLOT_BYTES;
    }
    return NULL;
}

static Instance *registry_live(const void *handle) {
    Slot *s = registry_slot(handle);
    return s ? ATOMIC_LOAD_ACQUIRE(&s->inst) : NULL;
}

static void registry_remove(Slot *s) {
    lock_acquire(&registry_lock);
    Instance *inst = s->inst;
    s->emit = inst->emit;
    s->env = inst->env;
    s->logger = inst->logger;
    snprintf(s->name, sizeof s->name, "%s", inst->name ? inst->name : "");
    ATOMIC_STORE_RELEASE(&s->inst, (Instance *)NULL);
    if (newest_free) newest_free->next_free = s;
    else oldest_free = s;
    newest_free = s;
    n_live--;
    lock_release(&registry_lock);
}

#if defined(__GNUC__)
/* The binary unloaded after its last instance was freed: the chunks go with it. Not while an
 * instance lives: at the process's exit a thread may still be calling one (the compiled
 * cycle's), and its handle must stay readable to the end. */
__attribute__((destructor)) static void registry_unload(void) {
    lock_acquire(&registry_lock);
    for (size_t k = 0; k < CHUNKS && !n_live; k++) {
        free(chunks[k]);
        chunks[k] = NULL;
    }
    lock_release(&registry_lock);
}
#endif

/* A call on a handle that is not live: tell the logger it had, if we still know it. */
static void report_dead_handle(const void *handle, const char *function) {
    Slot *s = registry_slot(handle);
    if (!s) return; /* NULL or a pointer we never made: nobody to tell */
    Slot g = {0};
    lock_acquire(&registry_lock);
    if (!s->inst) g = *s;
    lock_release(&registry_lock);
    if (!g.emit) return;
    char msg[256];
    snprintf(msg, sizeof msg, "%s: instance \"%s\" was already freed", function, g.name);
    Instance ghost = {0};
    ghost.name = g.name;
    ghost.env = g.env;
    ghost.logger = g.logger;
    g.emit(&ghost, S_ERROR, "logStatusError", msg);
}

/* ------------------------------------------------------------------------------ logging */

/* errors always reach the importer; the rest only when asked for */
static int logs(const Instance *inst, unsigned category) {
    return category == LOG_ERROR || (inst->logging_on && (inst->categories & category));
}

static const char *category_name(unsigned category) {
    switch (category) {
    case LOG_EVENTS: return "logEvents";
    case LOG_WARNING: return "logStatusWarning";
    case LOG_CALLS: return "logCalls";
    default: return "logStatusError";
    }
}

void instance_log(Instance *inst, Status status, unsigned category, const char *fmt, ...) {
    if (!inst->emit || !logs(inst, category)) return;
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    inst->emit(inst, status, category_name(category), msg);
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
    instance_log(inst, S_ERROR, LOG_ERROR, "%s", msg);
    if (inst->magic == MAGIC && inst->state != ST_FATAL) inst->state = ST_ERROR;
    return S_ERROR;
}

static void block_log(const Block *b, BlockStatus status, const char *message) {
    Instance *inst = b->host;
    if (status == BLOCK_ERROR)
        instance_log(inst, S_ERROR, LOG_ERROR, "%s", message);
    else if (status == BLOCK_WARNING)
        instance_log(inst, S_WARNING, LOG_WARNING, "%s", message);
    else
        instance_log(inst, S_OK, LOG_EVENTS, "%s", message);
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

void *instance_new(const char *name, const char *token, const char *resources,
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
        instance_log(inst, S_OK, LOG_EVENTS, "resources at \"%s\"", resources);
    }
    load_start_values(inst);
    Slot *handle = registry_add(inst);
    if (!handle) {
        instance_error(&tmp, "instantiate: out of memory");
        free(inst->resources);
        free(inst->name);
        free(inst);
    }
    return handle;
}

void instance_free(void *handle, const char *function) {
    Instance *inst = registry_live(handle);
    if (!inst) {
        report_dead_handle(handle, function);
        return;
    }
    instance_log(inst, S_OK, LOG_CALLS, "%s", function);
    registry_remove(handle);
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

/* instance_enter's rarer cases: a dead handle, a call to log, a call in the wrong state */
#if defined(__GNUC__)
__attribute__((noinline))
#endif
static Instance *enter_slowly(Instance *inst, void *handle, const char *function, unsigned allowed) {
    if (!inst) {
        report_dead_handle(handle, function);
        return NULL;
    }
    instance_log(inst, S_OK, LOG_CALLS, "%s", function);
    if (!(inst->state & allowed)) {
        instance_error(inst, "%s: not allowed in state %s", function, state_name(inst->state));
        return NULL;
    }
    return inst;
}

Instance *instance_enter(void *handle, const char *function, unsigned allowed) {
    Instance *inst = registry_live(handle);
    /* the common case in a few instructions: no registers to save, no call, no formatting */
    if (inst && !logs(inst, LOG_CALLS) && (inst->state & allowed)) return inst;
    return enter_slowly(inst, handle, function, allowed);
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

/* The name of the Real at offset, for a message */
static const char *real_name(int offset) {
    for (size_t k = 1; k < NUM_VARIABLES; k++)
        if (VARIABLES[k].type == TYPE_REAL && VARIABLES[k].offset == offset) return VARIABLES[k].name;
    return "?";
}

/* A block's equations never hand a non-finite value on with an OK status: an overflow (inputs
 * too large, a singular mass matrix, a solver gone astray) is an error naming the variable. In
 * Model Exchange the states are the importer's: there it is Discard, which FMI 2.0.5 §2.1.3
 * recommends so that the importer retries with a smaller step; the instance stays usable.
 * Only what the block computes is looked at (COMPUTED_REALS: its outputs, locals -- the states
 * among them -- and calculated parameters): a parameter or an input holds its
 * start value (a C literal, finite) or what a set checked, and a block writes neither (block.h:
 * it computes outputs and its state; the FMU's parameters are the importer's). The state
 * derivatives are DERIVATIVE_REALS, checked where they are computed. */
static Status check_finite(Instance *inst, const int *runs, const char *after) {
    for (const int *run = runs; run[0] >= 0; run += 2) {
        /* x * 0 is 0 for a finite x, NaN for an infinite or NaN one; the sum of them is NaN if
         * any is (no branch per variable: a loop the compiler vectorizes) */
        double sum = 0;
        for (int k = run[0]; k < run[1]; k++) sum += inst->r[k] * 0.0;
        if (sum == 0) continue;
        int o = run[0];
        while (isfinite(inst->r[o])) o++;
        const double x = inst->r[o];
        if (inst->model_exchange) {
            instance_log(inst, S_DISCARD, LOG_WARNING, "%s: \"%s\" became %s %s at these "
                         "states: discarded, try a smaller step", MODEL_NAME, real_name(o),
                         nonfinite_name(x), after);
            return S_DISCARD;
        }
        return instance_error(inst, "%s: \"%s\" became %s %s (an input or parameter out of "
                              "range?)", MODEL_NAME, real_name(o), nonfinite_name(x), after);
    }
    return S_OK;
}

static Status ensure_outputs(Instance *inst) {
    Status s = ensure_init(inst);
    if (s > S_WARNING) return s;
    if (inst->dirty) {
        BlockStatus b = block_outputs(&inst->block);
        if (b == BLOCK_ERROR) return S_ERROR;
        Status finite = check_finite(inst, COMPUTED_REALS, "computing the outputs");
        if (finite) return finite;  /* Discard keeps dirty: the next states are computed anew */
        inst->dirty = 0;
        inst->derivatives_stale = 1;
        if ((Status)b > s) s = (Status)b;
    }
    return s;
}

/* The state derivatives, computed when one is read (getDerivatives, or a get of der(x)), not
 * at every change of an input or the state: a co-simulation loop reads none, and for the
 * Plant they are a forward-dynamics call each time (two a sample otherwise). */
static Status ensure_derivatives(Instance *inst) {
    Status s = ensure_outputs(inst);
#if HAS_MODEL_EXCHANGE
    if (s > S_WARNING || !inst->derivatives_stale) return s;
    if (block_derivatives(&inst->block) == BLOCK_ERROR) return S_ERROR;
    Status finite = check_finite(inst, DERIVATIVE_REALS, "computing the derivatives");
    if (finite) return finite; /* Discard keeps them stale */
    inst->derivatives_stale = 0;
#endif
    return s;
}

static int is_derivative(int offset) {
    for (const int *run = DERIVATIVE_REALS; run[0] >= 0; run += 2)
        if (offset >= run[0] && offset < run[1]) return 1;
    return 0;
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
        if (inst->derivatives_stale && v->causality == CAUSALITY_LOCAL && is_derivative(v->offset) &&
            !(inst->state & (ST_ERROR | ST_TERMINATED))) {
            const Status d = ensure_derivatives(inst);
            if (d > S_WARNING) return d;
            if (d > s) s = d;
        }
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
    if (check_finite(inst, COMPUTED_REALS, "in doStep")) return S_ERROR;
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
    Status s = ensure_derivatives(inst);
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
