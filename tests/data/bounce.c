/* An FMI 2.0 model-exchange model written without robocosim's shell, for the tests of event
 * handling: a ball falls (h' = v, v' = -g) and bounces (state event h = 0: v = -e v, h = 0); at
 * t_kick a time event adds `kick` to its velocity. Value references: 0 h, 1 der(h), 2 v,
 * 3 der(v), 4 g, 5 e, 6 t_kick, 7 kick; Integer 8 bounces (how many so far). */
#include <stdlib.h>

#include "fmi2Functions.h"

typedef struct {
    double r[8];
    int bounces, kicked;
    double t;
} Ball;

enum { H, DER_H, V, DER_V, G, E, T_KICK, KICK };

fmi2Component fmi2Instantiate(fmi2String n, fmi2Type t, fmi2String g, fmi2String r,
                              const fmi2CallbackFunctions *f, fmi2Boolean v, fmi2Boolean l) {
    (void)n, (void)g, (void)r, (void)f, (void)v, (void)l;
    if (t != fmi2ModelExchange) return NULL;
    Ball *b = calloc(1, sizeof *b);
    b->r[H] = 1.0, b->r[G] = 9.81, b->r[E] = 0.7, b->r[T_KICK] = 0.35, b->r[KICK] = 2.0;
    return b;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

static void derivatives(Ball *b) {
    b->r[DER_H] = b->r[V];
    b->r[DER_V] = -b->r[G];
}
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Ball *b = c;
    derivatives(b);
    for (size_t i = 0; i < n; i++) {
        if (vr[i] > KICK) return fmi2Error;
        v[i] = b->r[vr[i]];
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] > KICK || vr[i] == DER_H || vr[i] == DER_V) return fmi2Error;
        ((Ball *)c)->r[vr[i]] = v[i];
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 8) return fmi2Error;
        v[i] = ((Ball *)c)->bounces;
    }
    return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) {
    ((Ball *)c)->t = t;
    return fmi2OK;
}
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t0,
                               fmi2Boolean d, fmi2Real e) {
    (void)a, (void)b, (void)d, (void)e;
    ((Ball *)c)->t = t0;
    return fmi2OK;
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    if (n != 2) return fmi2Error;
    x[0] = ((Ball *)c)->r[H], x[1] = ((Ball *)c)->r[V];
    return fmi2OK;
}
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    if (n != 2) return fmi2Error;
    ((Ball *)c)->r[H] = x[0], ((Ball *)c)->r[V] = x[1];
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) {
    if (n != 2) return fmi2Error;
    derivatives(c);
    dx[0] = ((Ball *)c)->r[DER_H], dx[1] = ((Ball *)c)->r[DER_V];
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) {
    if (n != 1) return fmi2Error;
    z[0] = ((Ball *)c)->r[H];
    return fmi2OK;
}
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) {
    Ball *b = c;
    e->newDiscreteStatesNeeded = fmi2False;
    e->terminateSimulation = fmi2False;
    e->nominalsOfContinuousStatesChanged = fmi2False;
    e->valuesOfContinuousStatesChanged = fmi2False;
    if (b->r[H] <= 0 && b->r[V] < 0) {
        b->r[H] = 0;
        b->r[V] = -b->r[E] * b->r[V];
        b->bounces++;
        e->valuesOfContinuousStatesChanged = fmi2True;
    }
    if (!b->kicked && b->t >= b->r[T_KICK] - 1e-12) {
        b->r[V] += b->r[KICK];
        b->kicked = 1;
        e->valuesOfContinuousStatesChanged = fmi2True;
    }
    e->nextEventTimeDefined = !b->kicked;
    e->nextEventTime = b->r[T_KICK];
    return fmi2OK;
}
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean a, fmi2Boolean *event,
                                       fmi2Boolean *terminate) {
    (void)c, (void)a;
    *event = *terminate = fmi2False;
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    (void)c;
    for (size_t i = 0; i < n; i++) x[i] = 1.0;
    return fmi2OK;
}
#define OK(name, ...) fmi2Status name(__VA_ARGS__) { return fmi2OK; }
#define NO(name, ...) fmi2Status name(__VA_ARGS__) { return fmi2Error; }
#pragma GCC diagnostic ignored "-Wunused-parameter"
OK(fmi2SetDebugLogging, fmi2Component c, fmi2Boolean l, size_t n, const fmi2String s[])
OK(fmi2EnterInitializationMode, fmi2Component c)
OK(fmi2ExitInitializationMode, fmi2Component c)
OK(fmi2Terminate, fmi2Component c)
OK(fmi2EnterEventMode, fmi2Component c)
OK(fmi2EnterContinuousTimeMode, fmi2Component c)
NO(fmi2Reset, fmi2Component c)
NO(fmi2GetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
NO(fmi2GetString, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
NO(fmi2SetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[])
NO(fmi2SetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[])
NO(fmi2SetString, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
NO(fmi2GetFMUstate, fmi2Component c, fmi2FMUstate *s)
NO(fmi2SetFMUstate, fmi2Component c, fmi2FMUstate s)
NO(fmi2FreeFMUstate, fmi2Component c, fmi2FMUstate *s)
NO(fmi2SerializedFMUstateSize, fmi2Component c, fmi2FMUstate s, size_t *n)
NO(fmi2SerializeFMUstate, fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
NO(fmi2DeSerializeFMUstate, fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
NO(fmi2GetDirectionalDerivative, fmi2Component c, const fmi2ValueReference a[], size_t na,
   const fmi2ValueReference b[], size_t nb, const fmi2Real x[], fmi2Real y[])
NO(fmi2SetRealInputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
   const fmi2Integer o[], const fmi2Real v[])
NO(fmi2GetRealOutputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
   const fmi2Integer o[], fmi2Real v[])
NO(fmi2DoStep, fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean n)
NO(fmi2CancelStep, fmi2Component c)
NO(fmi2GetStatus, fmi2Component c, const fmi2StatusKind s, fmi2Status *v)
NO(fmi2GetRealStatus, fmi2Component c, const fmi2StatusKind s, fmi2Real *v)
NO(fmi2GetIntegerStatus, fmi2Component c, const fmi2StatusKind s, fmi2Integer *v)
NO(fmi2GetBooleanStatus, fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v)
NO(fmi2GetStringStatus, fmi2Component c, const fmi2StatusKind s, fmi2String *v)
