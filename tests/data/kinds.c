/* An FMI 3.0 co-simulation model written without robocosim's shell, for the tests of ports of
 * every type (Float32, Int64, UInt8, String, Binary, Enumeration, a Float64 array) and of an
 * FMU that asks to terminate: at t_end, doStep returns terminateSimulation = true.
 * Variables (value references as in kinds.xml, built by tests/testfmus.py):
 *   s[k] += sign * u[k] h per step (sign = +1 for mode up, -1 for down), total = sum s,
 *   y32 = 2 g32, n_out = n_in + steps, b_out = 255 - b_in, text_out = label ":" text_in,
 *   blob_out = blob_in reversed. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

typedef struct {
    double t, t_end, u[3], s[3];
    long long mode, n_in, steps;
    float g32;
    unsigned char b_in;
    char label[64], text_in[64], text_out[160];
    unsigned char blob_in[64], blob_out[64];
    size_t blob_size;
    double total;
    long long n_out;
} Kinds;

static void copy(char *to, size_t n, const char *from) {
    snprintf(to, n, "%s", from ? from : "");
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String n, fmi3String tok, fmi3String r, fmi3Boolean v,
                                         fmi3Boolean l, fmi3Boolean e, fmi3Boolean er,
                                         const fmi3ValueReference rv[], size_t nr,
                                         fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                         fmi3IntermediateUpdateCallback iu) {
    (void)n, (void)tok, (void)r, (void)v, (void)l, (void)e, (void)er, (void)rv, (void)nr, (void)env,
        (void)log, (void)iu;
    Kinds *k = calloc(1, sizeof *k);
    k->t_end = 1e9;
    k->mode = 1;
    copy(k->label, sizeof k->label, "kinds");
    k->g32 = 1.5f;
    k->b_in = 7;
    copy(k->text_in, sizeof k->text_in, "abc");
    k->blob_in[0] = 1, k->blob_in[1] = 2, k->blob_size = 2;
    k->u[0] = 1, k->u[1] = 2, k->u[2] = 3;
    return k;
}
fmi3Instance fmi3InstantiateModelExchange(fmi3String n, fmi3String t, fmi3String r, fmi3Boolean v,
                                          fmi3Boolean l, fmi3InstanceEnvironment e,
                                          fmi3LogMessageCallback m) {
    (void)n, (void)t, (void)r, (void)v, (void)l, (void)e, (void)m;
    return NULL;
}
fmi3Instance fmi3InstantiateScheduledExecution(fmi3String n, fmi3String t, fmi3String r,
                                               fmi3Boolean v, fmi3Boolean l,
                                               fmi3InstanceEnvironment e, fmi3LogMessageCallback m,
                                               fmi3ClockUpdateCallback c,
                                               fmi3LockPreemptionCallback lp,
                                               fmi3UnlockPreemptionCallback up) {
    (void)n, (void)t, (void)r, (void)v, (void)l, (void)e, (void)m, (void)c, (void)lp, (void)up;
    return NULL;
}
void fmi3FreeInstance(fmi3Instance i) { free(i); }
const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3EnterInitializationMode(fmi3Instance i, fmi3Boolean td, fmi3Float64 tol,
                                       fmi3Float64 t0, fmi3Boolean sd, fmi3Float64 stop) {
    (void)td, (void)tol, (void)sd, (void)stop;
    ((Kinds *)i)->t = t0;
    return fmi3OK;
}

static void outputs(Kinds *k) {
    snprintf(k->text_out, sizeof k->text_out, "%s:%s", k->label, k->text_in);
    for (size_t j = 0; j < k->blob_size; j++) k->blob_out[j] = k->blob_in[k->blob_size - 1 - j];
}

/* one function per type: vr -> address of its values and their count */
#define VALUES(name, ctype, cases)                                                                \
    static ctype *name(Kinds *k, fmi3ValueReference vr, size_t *n) {                              \
        *n = 1;                                                                                   \
        switch (vr) { cases }                                                                     \
        return NULL;                                                                              \
    }
VALUES(f64, double, case 0: return &k->t; case 1: return &k->t_end;
       case 14: *n = 3; return k->u; case 15: *n = 3; return k->s;
       case 16: k->total = k->s[0] + k->s[1] + k->s[2]; return &k->total;)
VALUES(i64, long long, case 2: return &k->mode; case 6: return &k->n_in;)

#define GETSET(T, ctype, lookup)                                                                  \
    fmi3Status fmi3Get##T(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, ctype v[],   \
                          size_t nv) {                                                            \
        size_t at = 0, n;                                                                         \
        for (size_t j = 0; j < nvr; j++) {                                                        \
            ctype *p = lookup(i, vr[j], &n);                                                      \
            if (!p || at + n > nv) return fmi3Error;                                              \
            memcpy(v + at, p, n * sizeof *p);                                                     \
            at += n;                                                                              \
        }                                                                                         \
        return at == nv ? fmi3OK : fmi3Error;                                                     \
    }                                                                                             \
    fmi3Status fmi3Set##T(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr,              \
                          const ctype v[], size_t nv) {                                           \
        size_t at = 0, n;                                                                         \
        for (size_t j = 0; j < nvr; j++) {                                                        \
            ctype *p = lookup(i, vr[j], &n);                                                      \
            if (!p || at + n > nv || vr[j] == 0 || vr[j] == 16) return fmi3Error;                 \
            memcpy(p, v + at, n * sizeof *p);                                                     \
            at += n;                                                                              \
        }                                                                                         \
        return at == nv ? fmi3OK : fmi3Error;                                                     \
    }
GETSET(Float64, fmi3Float64, f64)

static long long *i64_get(Kinds *k, fmi3ValueReference vr, size_t *n) {
    if (vr == 7) {
        *n = 1;
        k->n_out = k->n_in + k->steps;
        return &k->n_out;
    }
    return i64(k, vr, n);
}
fmi3Status fmi3GetInt64(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, fmi3Int64 v[],
                        size_t nv) {
    size_t n;
    if (nvr != nv) return fmi3Error;
    for (size_t j = 0; j < nvr; j++) {
        long long *p = i64_get(i, vr[j], &n);
        if (!p) return fmi3Error;
        v[j] = *p;
    }
    return fmi3OK;
}
fmi3Status fmi3SetInt64(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Int64 v[], size_t nv) {
    size_t n;
    if (nvr != nv) return fmi3Error;
    for (size_t j = 0; j < nvr; j++) {
        long long *p = i64(i, vr[j], &n);
        if (!p) return fmi3Error;
        if (vr[j] == 2 && v[j] != 1 && v[j] != 2) return fmi3Error; /* not an item of mode */
        *p = v[j];
    }
    return fmi3OK;
}

fmi3Status fmi3GetFloat32(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float32 v[], size_t nv) {
    Kinds *k = i;
    if (nvr != nv) return fmi3Error;
    for (size_t j = 0; j < nvr; j++) {
        if (vr[j] == 4) v[j] = k->g32;
        else if (vr[j] == 5) v[j] = 2.0f * k->g32;
        else return fmi3Error;
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat32(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float32 v[], size_t nv) {
    if (nvr != nv) return fmi3Error;
    for (size_t j = 0; j < nvr; j++) {
        if (vr[j] != 4) return fmi3Error;
        ((Kinds *)i)->g32 = v[j];
    }
    return fmi3OK;
}
fmi3Status fmi3GetUInt8(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, fmi3UInt8 v[],
                        size_t nv) {
    Kinds *k = i;
    if (nvr != nv) return fmi3Error;
    for (size_t j = 0; j < nvr; j++) {
        if (vr[j] == 8) v[j] = k->b_in;
        else if (vr[j] == 9) v[j] = (fmi3UInt8)(255 - k->b_in);
        else return fmi3Error;
    }
    return fmi3OK;
}
fmi3Status fmi3SetUInt8(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3UInt8 v[], size_t nv) {
    if (nvr != nv) return fmi3Error;
    for (size_t j = 0; j < nvr; j++) {
        if (vr[j] != 8) return fmi3Error;
        ((Kinds *)i)->b_in = v[j];
    }
    return fmi3OK;
}
fmi3Status fmi3GetString(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr,
                         fmi3String v[], size_t nv) {
    Kinds *k = i;
    if (nvr != nv) return fmi3Error;
    outputs(k);
    for (size_t j = 0; j < nvr; j++) {
        if (vr[j] == 3) v[j] = k->label;
        else if (vr[j] == 10) v[j] = k->text_in;
        else if (vr[j] == 11) v[j] = k->text_out;
        else return fmi3Error;
    }
    return fmi3OK;
}
fmi3Status fmi3SetString(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr,
                         const fmi3String v[], size_t nv) {
    Kinds *k = i;
    if (nvr != nv) return fmi3Error;
    for (size_t j = 0; j < nvr; j++) {
        if (vr[j] == 3) copy(k->label, sizeof k->label, v[j]);
        else if (vr[j] == 10) copy(k->text_in, sizeof k->text_in, v[j]);
        else return fmi3Error;
    }
    return fmi3OK;
}
fmi3Status fmi3GetBinary(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, size_t sizes[],
                         fmi3Binary v[], size_t nv) {
    Kinds *k = i;
    if (nvr != nv) return fmi3Error;
    outputs(k);
    for (size_t j = 0; j < nvr; j++) {
        if (vr[j] != 12 && vr[j] != 13) return fmi3Error;
        v[j] = vr[j] == 12 ? k->blob_in : k->blob_out;
        sizes[j] = k->blob_size;
    }
    return fmi3OK;
}
fmi3Status fmi3SetBinary(fmi3Instance i, const fmi3ValueReference vr[], size_t nvr,
                         const size_t sizes[], const fmi3Binary v[], size_t nv) {
    Kinds *k = i;
    if (nvr != nv) return fmi3Error;
    for (size_t j = 0; j < nvr; j++) {
        if (vr[j] != 12 || sizes[j] > sizeof k->blob_in) return fmi3Error;
        memcpy(k->blob_in, v[j], sizes[j]);
        k->blob_size = sizes[j];
    }
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance i, fmi3Float64 t, fmi3Float64 h, fmi3Boolean nos,
                      fmi3Boolean *event, fmi3Boolean *terminate, fmi3Boolean *early,
                      fmi3Float64 *last) {
    (void)nos;
    Kinds *k = i;
    const double sign = k->mode == 1 ? 1.0 : -1.0;
    *event = *early = fmi3False;
#ifdef EARLY_RETURN /* a step across t_end ends there: it returns early and asks to terminate */
    if (t + h > k->t_end + 1e-12) h = k->t_end - t, *early = fmi3True;
#endif
    for (int j = 0; j < 3; j++) k->s[j] += sign * k->u[j] * h;
    k->steps++;
    k->t = t + h;
    *terminate = k->t >= k->t_end - 1e-12;
    *last = k->t;
    return fmi3OK;
}

#define OK(name, ...) fmi3Status name(__VA_ARGS__) { return fmi3OK; }
#define NO(name, ...) fmi3Status name(__VA_ARGS__) { return fmi3Error; }
#define NOGETSET(T)                                                                                \
    NO(fmi3Get##T, fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, fmi3##T v[], size_t nv) \
    NO(fmi3Set##T, fmi3Instance i, const fmi3ValueReference vr[], size_t nvr, const fmi3##T v[],    \
       size_t nv)
#pragma GCC diagnostic ignored "-Wunused-parameter"
OK(fmi3SetDebugLogging, fmi3Instance i, fmi3Boolean l, size_t n, const fmi3String c[])
OK(fmi3ExitInitializationMode, fmi3Instance i)
OK(fmi3Terminate, fmi3Instance i)
OK(fmi3EnterStepMode, fmi3Instance i)
NO(fmi3EnterEventMode, fmi3Instance i)
NO(fmi3Reset, fmi3Instance i)
NOGETSET(Int8)
NOGETSET(UInt16)
NOGETSET(Int16)
NOGETSET(Int32)
NOGETSET(UInt32)
NOGETSET(UInt64)
NOGETSET(Boolean)
NO(fmi3GetClock, fmi3Instance i, const fmi3ValueReference vr[], size_t n, fmi3Clock v[])
NO(fmi3SetClock, fmi3Instance i, const fmi3ValueReference vr[], size_t n, const fmi3Clock v[])
NO(fmi3GetNumberOfVariableDependencies, fmi3Instance i, fmi3ValueReference vr, size_t *n)
NO(fmi3GetVariableDependencies, fmi3Instance i, fmi3ValueReference d, size_t e[],
   fmi3ValueReference ind[], size_t ei[], fmi3DependencyKind k[], size_t n)
NO(fmi3GetFMUState, fmi3Instance i, fmi3FMUState *s)
NO(fmi3SetFMUState, fmi3Instance i, fmi3FMUState s)
NO(fmi3FreeFMUState, fmi3Instance i, fmi3FMUState *s)
NO(fmi3SerializedFMUStateSize, fmi3Instance i, fmi3FMUState s, size_t *n)
NO(fmi3SerializeFMUState, fmi3Instance i, fmi3FMUState s, fmi3Byte b[], size_t n)
NO(fmi3DeserializeFMUState, fmi3Instance i, const fmi3Byte b[], size_t n, fmi3FMUState *s)
NO(fmi3GetDirectionalDerivative, fmi3Instance i, const fmi3ValueReference u[], size_t nu,
   const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 r[],
   size_t nr)
NO(fmi3GetAdjointDerivative, fmi3Instance i, const fmi3ValueReference u[], size_t nu,
   const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 r[],
   size_t nr)
NO(fmi3EnterConfigurationMode, fmi3Instance i)
NO(fmi3ExitConfigurationMode, fmi3Instance i)
NO(fmi3GetIntervalDecimal, fmi3Instance i, const fmi3ValueReference vr[], size_t n,
   fmi3Float64 iv[], fmi3IntervalQualifier q[])
NO(fmi3GetIntervalFraction, fmi3Instance i, const fmi3ValueReference vr[], size_t n,
   fmi3UInt64 c[], fmi3UInt64 r[], fmi3IntervalQualifier q[])
NO(fmi3GetShiftDecimal, fmi3Instance i, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[])
NO(fmi3GetShiftFraction, fmi3Instance i, const fmi3ValueReference vr[], size_t n, fmi3UInt64 c[],
   fmi3UInt64 r[])
NO(fmi3SetIntervalDecimal, fmi3Instance i, const fmi3ValueReference vr[], size_t n,
   const fmi3Float64 iv[])
NO(fmi3SetIntervalFraction, fmi3Instance i, const fmi3ValueReference vr[], size_t n,
   const fmi3UInt64 c[], const fmi3UInt64 r[])
NO(fmi3SetShiftDecimal, fmi3Instance i, const fmi3ValueReference vr[], size_t n,
   const fmi3Float64 s[])
NO(fmi3SetShiftFraction, fmi3Instance i, const fmi3ValueReference vr[], size_t n,
   const fmi3UInt64 c[], const fmi3UInt64 r[])
NO(fmi3EvaluateDiscreteStates, fmi3Instance i)
NO(fmi3UpdateDiscreteStates, fmi3Instance i, fmi3Boolean *a, fmi3Boolean *b, fmi3Boolean *c,
   fmi3Boolean *d, fmi3Boolean *e, fmi3Float64 *f)
NO(fmi3EnterContinuousTimeMode, fmi3Instance i)
NO(fmi3CompletedIntegratorStep, fmi3Instance i, fmi3Boolean n, fmi3Boolean *e, fmi3Boolean *t)
NO(fmi3SetTime, fmi3Instance i, fmi3Float64 t)
NO(fmi3SetContinuousStates, fmi3Instance i, const fmi3Float64 x[], size_t n)
NO(fmi3GetContinuousStateDerivatives, fmi3Instance i, fmi3Float64 x[], size_t n)
NO(fmi3GetEventIndicators, fmi3Instance i, fmi3Float64 x[], size_t n)
NO(fmi3GetContinuousStates, fmi3Instance i, fmi3Float64 x[], size_t n)
NO(fmi3GetNominalsOfContinuousStates, fmi3Instance i, fmi3Float64 x[], size_t n)
NO(fmi3GetNumberOfEventIndicators, fmi3Instance i, size_t *n)
NO(fmi3GetNumberOfContinuousStates, fmi3Instance i, size_t *n)
NO(fmi3GetOutputDerivatives, fmi3Instance i, const fmi3ValueReference vr[], size_t n,
   const fmi3Int32 o[], fmi3Float64 v[], size_t nv)
NO(fmi3ActivateModelPartition, fmi3Instance i, fmi3ValueReference c, fmi3Float64 t)
