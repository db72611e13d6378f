/* A minimal FMI 2.0 co-simulation model written without robocosim's shell, for the tests that
 * run FMUs this project did not build: x' = -k x + u (mode 1, "decay") or x' = k x + u (mode 2,
 * "growth"), y = x, stepped exactly. A step that would pass t_end returns fmi2Discard and
 * fmi2Terminated is true: the FMU asks to end the simulation. label (a String parameter) is
 * echoed in the String output note. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    double k, u, x, t, t_end;
    int mode, terminated;
    char label[64], note[96];
} Decay;

fmi2Component fmi2Instantiate(fmi2String n, fmi2Type t, fmi2String g, fmi2String r,
                              const fmi2CallbackFunctions *f, fmi2Boolean v, fmi2Boolean l) {
    (void)n, (void)t, (void)g, (void)r, (void)f, (void)v, (void)l;
    Decay *d = calloc(1, sizeof *d);
    d->k = 2.0;
    d->x = 1.0;
    d->t_end = 1e300;
    d->mode = 1;
    snprintf(d->label, sizeof d->label, "decay");
    return d;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t0,
                               fmi2Boolean d, fmi2Real e) {
    (void)a, (void)b, (void)d, (void)e;
    ((Decay *)c)->t = t0;
    return fmi2OK;
}
static double *var(Decay *d, fmi2ValueReference vr) {
    return vr == 0 ? &d->t : vr == 1 ? &d->k : vr == 2 ? &d->u : vr == 3 ? &d->x
         : vr == 4 ? &d->t_end : NULL;
}
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
#ifdef GET_FAILS_ABOVE /* a get that fails once the input u is above this */
    if (((Decay *)c)->u > GET_FAILS_ABOVE) return fmi2Error;
#endif
    for (size_t i = 0; i < n; i++) {
        double *p = var(c, vr[i]);
        if (!p) return fmi2Error;
        v[i] = *p;
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    for (size_t i = 0; i < n; i++) {
        double *p = var(c, vr[i]);
        if (!p) return fmi2Error;
        *p = v[i];
    }
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nos) {
    (void)t, (void)nos;
    Decay *d = c;
    if (d->t + h > d->t_end + 1e-12) {
        d->terminated = 1;
        return fmi2Discard;
    }
    const double a = d->mode == 1 ? -d->k : d->k, e = exp(a * h);
    d->x = d->x * e + d->u / a * (e - 1);
    d->t += h;
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 5) return fmi2Error;
        v[i] = ((Decay *)c)->mode;
    }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 5 || v[i] < 1 || v[i] > 2) return fmi2Error;
        ((Decay *)c)->mode = v[i];
    }
    return fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    Decay *d = c;
    snprintf(d->note, sizeof d->note, "%s x=%.3f", d->label, d->x);
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 6 && vr[i] != 7) return fmi2Error;
        v[i] = vr[i] == 6 ? d->label : d->note;
    }
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 6) return fmi2Error;
        snprintf(((Decay *)c)->label, sizeof ((Decay *)c)->label, "%s", v[i] ? v[i] : "");
    }
    return fmi2OK;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    if (s != fmi2Terminated) return fmi2Discard;
    *v = ((Decay *)c)->terminated;
    return fmi2OK;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((Decay *)c)->t;
    return fmi2OK;
}
#define OK(name, ...) fmi2Status name(__VA_ARGS__) { return fmi2OK; }
#define NO(name, ...) fmi2Status name(__VA_ARGS__) { return fmi2Error; }
#pragma GCC diagnostic ignored "-Wunused-parameter"
OK(fmi2SetDebugLogging, fmi2Component c, fmi2Boolean l, size_t n, const fmi2String s[])
OK(fmi2EnterInitializationMode, fmi2Component c)
OK(fmi2ExitInitializationMode, fmi2Component c)
OK(fmi2Terminate, fmi2Component c)
OK(fmi2Reset, fmi2Component c)
NO(fmi2GetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
NO(fmi2SetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[])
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
