/* An FMI 2.0 co-simulation model written without robocosim's shell that follows the standard's
 * state machine: the conformance suite must find nothing in it. Compiled with one of these,
 * it has a planted defect that the suite must find, with the right verdict:
 *   -DSEGV_IN_WRONG_STATE  fmi2DoStep before initialization dereferences NULL (crash)
 *   -DHANG_IN_DO_STEP      fmi2DoStep blocks for ever once t >= 0.05, using no CPU (hang)
 *   -DSLOW_IN_DO_STEP      fmi2DoStep computes for ever once t >= 0.05 (slow)
 *   -DCRASH_ON_FREE_NULL   fmi2FreeInstance(NULL) dereferences it (crash)
 *   -DACCEPT_WRONG_GUID    fmi2Instantiate accepts any GUID
 *   -DSEGV_WHEN_K_IS_3     fmi2DoStep dereferences NULL when k = 3 (a crash of one point of a sweep)
 *   -DOK_ON_UNKNOWN_VR     fmi2GetReal returns fmi2OK for an unknown value reference
 *   -DLEAK                 fmi2FreeInstance keeps the instance's memory (leaked instance)
 *   -DWARNING_IN_WRONG_STATE  fmi2DoStep before initialization returns fmi2Warning, not fmi2Error
 * y' = -k y + u (exact step), n counts the steps, b holds y at 0 while true.
 * Value references: Real 0 time, 1 k (fixed parameter), 2 u (input), 3 y (output);
 * Integer 4 n (output); Boolean 5 b (input). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

typedef enum { INSTANTIATED, INITIALIZATION, STEP, TERMINATED, FAILED } State;
static const char *state_names[] = {"Instantiated", "Initialization Mode", "Step Mode",
                                    "Terminated", "Error"};

typedef struct {
    State state;
    double t, k, u, y;
    int n, b, logging;
    char name[64];
    fmi2CallbackFunctions cb;
} Probe;

static fmi2Status fail(Probe *p, const char *fmt, ...) {
    char text[256];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    p->state = FAILED;
    if (p->cb.logger) p->cb.logger(p->cb.componentEnvironment, p->name, fmi2Error, "logStatusError", "%s", text);
    return fmi2Error;
}

/* whether the instance is in one of the states the calling function is allowed in */
#define IN(...) in_states(p, __func__, (const State[]){__VA_ARGS__}, sizeof((State[]){__VA_ARGS__}) / sizeof(State))
static int in_states(Probe *p, const char *f, const State *allowed, size_t n) {
    for (size_t i = 0; i < n; i++)
        if (p->state == allowed[i]) return 1;
    fail(p, "%s: not allowed in state %s", f, state_names[p->state]);
    return 0;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *f, fmi2Boolean visible, fmi2Boolean logging) {
    (void)res, (void)visible;
#ifdef ACCEPT_WRONG_GUID
    if (type != fmi2CoSimulation || !guid || !f) return NULL;
#else
    if (type != fmi2CoSimulation || !guid || strcmp(guid, "{6d1b2c1e-probe}") || !f) return NULL;
#endif
    Probe *p = calloc(1, sizeof *p);
    if (!p) return NULL;
    p->cb = *f;
    p->k = 2.0;
    p->y = 1.0;
    p->logging = logging;
    snprintf(p->name, sizeof p->name, "%s", name ? name : "");
    return p;
}
void fmi2FreeInstance(fmi2Component c) {
#ifdef CRASH_ON_FREE_NULL
    *(volatile State *)&((Probe *)c)->state = FAILED;  /* writes through NULL when c is NULL */
#endif
#ifdef LEAK
    (void)c;
#else
    free(c);
#endif
}
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    Probe *p = c;
    if (p->state == FAILED) return fmi2Error;
    if (n && !cats) return fail(p, "fmi2SetDebugLogging: categories is NULL");
    for (size_t i = 0; i < n; i++)
        if (!cats[i] || strcmp(cats[i], "logStatusError")) return fail(p, "fmi2SetDebugLogging: unknown category");
    p->logging = on;
    return fmi2OK;
}
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean stop_defined, fmi2Real stop) {
    Probe *p = c;
    (void)tol_defined, (void)tol, (void)stop_defined, (void)stop;
    if (!IN(INSTANTIATED)) return fmi2Error;
    if (!isfinite(t0)) return fail(p, "fmi2SetupExperiment: startTime is not finite");
    p->t = t0;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Probe *p = c;
    if (!IN(INSTANTIATED)) return fmi2Error;
    p->state = INITIALIZATION;
    return fmi2OK;
}
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Probe *p = c;
    if (!IN(INITIALIZATION)) return fmi2Error;
    p->state = STEP;
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c) {
    Probe *p = c;
    if (!IN(STEP)) return fmi2Error;
    p->state = TERMINATED;
    return fmi2OK;
}
fmi2Status fmi2Reset(fmi2Component c) {
    Probe *p = c;
    p->state = INSTANTIATED;
    p->t = 0, p->k = 2.0, p->u = 0, p->y = 1.0, p->n = 0, p->b = 0;
    return fmi2OK;
}

static double *real(Probe *p, fmi2ValueReference vr) {
    return vr == 0 ? &p->t : vr == 1 ? &p->k : vr == 2 ? &p->u : vr == 3 ? &p->y : NULL;
}
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Probe *p = c;
    if (!IN(INITIALIZATION, STEP, TERMINATED, FAILED)) return fmi2Error;
    if (n && (!vr || !v)) return fail(p, "fmi2GetReal: NULL array");
    for (size_t i = 0; i < n; i++) {
        double *x = real(p, vr[i]);
#ifdef OK_ON_UNKNOWN_VR
        if (!x) continue;
#endif
        if (!x) return fail(p, "fmi2GetReal: unknown value reference %u", vr[i]);
        v[i] = *x;
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Probe *p = c;
    if (!IN(INSTANTIATED, INITIALIZATION, STEP)) return fmi2Error;
    if (n && (!vr || !v)) return fail(p, "fmi2SetReal: NULL array");
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 1 && p->state == STEP) return fail(p, "fmi2SetReal: k is a fixed parameter");
        if (vr[i] != 1 && vr[i] != 2) return fail(p, "fmi2SetReal: %u cannot be set", vr[i]);
        if (!isfinite(v[i])) return fail(p, "fmi2SetReal: a value that is not finite");
        if (vr[i] == 1 && !(v[i] > 0 && v[i] < 1e6)) return fail(p, "fmi2SetReal: k must be in (0, 1e6)");
        *real(p, vr[i]) = v[i];
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Probe *p = c;
    if (!IN(INITIALIZATION, STEP, TERMINATED, FAILED)) return fmi2Error;
    if (n && (!vr || !v)) return fail(p, "fmi2GetInteger: NULL array");
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 4) return fail(p, "fmi2GetInteger: unknown value reference %u", vr[i]);
        v[i] = p->n;
    }
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    Probe *p = c;
    if (!IN(INITIALIZATION, STEP, TERMINATED, FAILED)) return fmi2Error;
    if (n && (!vr || !v)) return fail(p, "fmi2GetBoolean: NULL array");
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 5) return fail(p, "fmi2GetBoolean: unknown value reference %u", vr[i]);
        v[i] = p->b;
    }
    return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    Probe *p = c;
    if (!IN(INSTANTIATED, INITIALIZATION, STEP)) return fmi2Error;
    if (n && (!vr || !v)) return fail(p, "fmi2SetBoolean: NULL array");
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 5) return fail(p, "fmi2SetBoolean: unknown value reference %u", vr[i]);
        p->b = v[i] != 0;
    }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    Probe *p = c;
    (void)v;
    if (!IN(INSTANTIATED, INITIALIZATION, STEP)) return fmi2Error;
    if (n && !vr) return fail(p, "fmi2SetInteger: NULL array");
    return n ? fail(p, "fmi2SetInteger: %u cannot be set", vr[0]) : fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nos) {
    Probe *p = c;
    (void)nos;
#ifdef SEGV_IN_WRONG_STATE
    if (p->state != STEP) *(volatile int *)NULL = 1;
#endif
#ifdef WARNING_IN_WRONG_STATE
    if (p->state != STEP) return fmi2Warning;
#endif
    if (!IN(STEP)) return fmi2Error;
    if (!isfinite(t) || !isfinite(h) || !(h > 0)) return fail(p, "fmi2DoStep: t, h must be finite, h > 0");
    if (fabs(t - p->t) > 1e-9 * (1 + fabs(t))) return fail(p, "fmi2DoStep: t = %g, not %g", t, p->t);
#ifdef HANG_IN_DO_STEP
    while (t >= 0.05) pause();
#endif
#ifdef SLOW_IN_DO_STEP
    for (volatile double x = 0; t >= 0.05; x += 1) {
    }
#endif
#ifdef SEGV_WHEN_K_IS_3
    if (p->k == 3.0) *(volatile int *)NULL = 1;
#endif
    const double e = exp(-p->k * h);
    p->y = p->b ? 0.0 : p->y * e + p->u / p->k * (1 - e);
    p->t = t + h;
    p->n++;
    return fmi2OK;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    Probe *p = c;
    if (!v) return fail(p, "fmi2GetBooleanStatus: NULL");
    if (s != fmi2Terminated) return fmi2Discard;
    *v = fmi2False;
    return fmi2OK;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    Probe *p = c;
    if (!v) return fail(p, "fmi2GetRealStatus: NULL");
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = p->t;
    return fmi2OK;
}

/* what a co-simulation FMU without these capabilities answers: an error, in any state */
#define NO(name, ...)                                                                              \
    fmi2Status name(__VA_ARGS__) { return fail((Probe *)c, #name ": not supported"); }
#pragma GCC diagnostic ignored "-Wunused-parameter"
NO(fmi2GetString, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
NO(fmi2SetString, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
NO(fmi2GetFMUstate, fmi2Component c, fmi2FMUstate *s)
NO(fmi2SetFMUstate, fmi2Component c, fmi2FMUstate s)
NO(fmi2FreeFMUstate, fmi2Component c, fmi2FMUstate *s)
NO(fmi2SerializedFMUstateSize, fmi2Component c, fmi2FMUstate s, size_t *n)
NO(fmi2SerializeFMUstate, fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
NO(fmi2DeSerializeFMUstate, fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
NO(fmi2GetDirectionalDerivative, fmi2Component c, const fmi2ValueReference a[], size_t na,
   const fmi2ValueReference b[], size_t nb, const fmi2Real x[], fmi2Real y[])
NO(fmi2EnterEventMode, fmi2Component c)
NO(fmi2NewDiscreteStates, fmi2Component c, fmi2EventInfo *e)
NO(fmi2EnterContinuousTimeMode, fmi2Component c)
NO(fmi2CompletedIntegratorStep, fmi2Component c, fmi2Boolean a, fmi2Boolean *b, fmi2Boolean *d)
NO(fmi2SetTime, fmi2Component c, fmi2Real t)
NO(fmi2SetContinuousStates, fmi2Component c, const fmi2Real x[], size_t n)
NO(fmi2GetDerivatives, fmi2Component c, fmi2Real x[], size_t n)
NO(fmi2GetEventIndicators, fmi2Component c, fmi2Real x[], size_t n)
NO(fmi2GetContinuousStates, fmi2Component c, fmi2Real x[], size_t n)
NO(fmi2GetNominalsOfContinuousStates, fmi2Component c, fmi2Real x[], size_t n)
NO(fmi2SetRealInputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
   const fmi2Integer o[], const fmi2Real v[])
NO(fmi2GetRealOutputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
   const fmi2Integer o[], fmi2Real v[])
NO(fmi2CancelStep, fmi2Component c)
NO(fmi2GetStatus, fmi2Component c, const fmi2StatusKind s, fmi2Status *v)
NO(fmi2GetIntegerStatus, fmi2Component c, const fmi2StatusKind s, fmi2Integer *v)
NO(fmi2GetStringStatus, fmi2Component c, const fmi2StatusKind s, fmi2String *v)
