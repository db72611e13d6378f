/* The Sampler's cycle in C: the port-order schedule that cosim/master.py plans, compiled into
 * one call per run of samples. Each op is one FMI call on one component with an array of
 * value references, as the Python loop makes them, without the interpreter in between. */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <signal.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

enum { OP_READ = 0, OP_WRITE = 1, OP_STEP = 2 };
enum { T_REAL = 0, T_INTEGER = 1, T_BOOLEAN = 2 };
/* what an op returns beyond the FMI statuses: an FMI 3 doStep that asked to terminate */
enum { RC_TERMINATE = 100 };

typedef struct {
    int version;    /* 2 or 3 */
    void *instance; /* fmi2Component / fmi3Instance */
    void *get[3];   /* GetReal, GetInteger, GetBoolean (FMI 3: Float64, Int32, Boolean) */
    void *set[3];
    void *do_step;
} Component;

typedef struct {
    int kind, comp, type, n;
    const unsigned *vr; /* n value references */
    const int *slot;    /* n slots of the buffer of that type */
    void *values;       /* n values of the FMI call's C type (FMI 3 Booleans are bool) */
} Op;

typedef int (*Get2)(void *, const unsigned *, size_t, void *);
typedef int (*Get3)(void *, const unsigned *, size_t, void *, size_t);
typedef int (*Step2)(void *, double, double, int);
typedef int (*Step3)(void *, double, double, bool, bool *, bool *, bool *, double *);

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int run_op(const Component *c, const Op *op, double *reals, int32_t *ints, int *bools,
                  double t, double h) {
    const int n = op->n;
    if (op->kind == OP_STEP) {
        if (c->version == 2) return ((Step2)c->do_step)(c->instance, t, h, 1);
        bool ev = false, term = false, early = false;
        double last = t;
        const int status = ((Step3)c->do_step)(c->instance, t, h, true, &ev, &term, &early, &last);
        return status <= 1 && term ? RC_TERMINATE : status;
    }
    void *values = op->values;
    double *rv = values;
    int32_t *iv = values;
    int *bv = values;
    bool *b3 = values;
    if (op->kind == OP_WRITE) {
        for (int k = 0; k < n; k++) {
            const int s = op->slot[k];
            if (op->type == T_REAL) rv[k] = reals[s];
            else if (op->type == T_INTEGER) iv[k] = ints[s];
            else if (c->version == 3) b3[k] = bools[s] != 0;
            else bv[k] = bools[s] != 0;
        }
    }
    void *f = op->kind == OP_READ ? c->get[op->type] : c->set[op->type];
    const int status = c->version == 2 ? ((Get2)f)(c->instance, op->vr, (size_t)n, values)
                                       : ((Get3)f)(c->instance, op->vr, (size_t)n, values, (size_t)n);
    if (op->kind == OP_READ) {
        for (int k = 0; k < n; k++) {
            const int s = op->slot[k];
            if (op->type == T_REAL) reals[s] = rv[k];
            else if (op->type == T_INTEGER) ints[s] = iv[k];
            else bools[s] = c->version == 3 ? b3[k] : bv[k] != 0;
        }
    }
    return status;
}

/* Runs ops [from, to) of sample s; returns 0, or 1 + the index of the op that failed (or asked
 * to terminate), its status in *status. */
static int run_ops(const Component *comps, const Op *ops, int from, int to, double *reals,
                   int32_t *ints, int *bools, double t, double h, int64_t *ns, int *status_out) {
    int64_t before = ns ? now_ns() : 0;
    for (int j = from; j < to; j++) {
        const int status = run_op(&comps[ops[j].comp], &ops[j], reals, ints, bools, t, h);
        if (ns) {
            const int64_t after = now_ns();
            ns[j] = after - before;
            before = after;
        }
        if (status > 1) { /* fmiDiscard or worse, or a request to terminate */
            *status_out = status;
            return 1 + j;
        }
    }
    return 0;
}

/* SIGINT and SIGTERM while the cycle runs: a flag the cycle looks at after every sample, then
 * the handler that was there (Python's, which raises in the interpreter once rc_run returns).
 * Only signals that already have a handler are watched, so an ignored signal stays ignored. */
static volatile sig_atomic_t stop_requested;
static struct sigaction previous[2];
static const int watched[2] = {SIGINT, SIGTERM};

static int has_handler(const struct sigaction *a) {
    return !(a->sa_flags & SA_SIGINFO) && a->sa_handler != SIG_DFL && a->sa_handler != SIG_IGN;
}

static void on_signal(int sig) {
    stop_requested = 1;
    const struct sigaction *old = &previous[sig == SIGTERM];
    if (has_handler(old)) old->sa_handler(sig);
}

static int watch_signals(void) {
    int watching = 0;
    stop_requested = 0;
    for (int k = 0; k < 2; k++) {
        struct sigaction old, mine;
        if (sigaction(watched[k], NULL, &old) || !has_handler(&old)) continue;
        memset(&mine, 0, sizeof mine);
        mine.sa_handler = on_signal;
        mine.sa_flags = old.sa_flags;
        mine.sa_mask = old.sa_mask;
        previous[k] = old;
        if (!sigaction(watched[k], &mine, NULL)) watching |= 1 << k;
    }
    return watching;
}

static void unwatch_signals(int watching) {
    for (int k = 0; k < 2; k++)
        if (watching & (1 << k)) sigaction(watched[k], &previous[k], NULL);
}

/* Runs samples k0 .. k0 + n - 1 at t = t0 + k h. Each sample runs the ops before first_step
 * (the exchange, then the reads of the recorded signals), copies the recorded slots
 * (record_type[r], record_slot[r]) into rows[s][1 + r] with the time in rows[s][0], then runs
 * the step ops -- except in the last sample when last_step is 0. op_ns (NULL, or n * nops)
 * receives each op's nanoseconds, the clock read once between consecutive ops. After a whole
 * sample it returns early once the monotonic clock passes deadline_ns, or when SIGINT or
 * SIGTERM arrived (*stopped = 1), so that the master flushes results and honours signals.
 * Returns the number of rows written; *failed is the index of a failed op (or of a step that
 * asked to terminate), or -1, and *status what it returned. */
int rc_run(const Component *comps, const Op *ops, int nops, int first_step, double *reals,
           int32_t *ints, int *bools, int nrecord, const int *record_type, const int *record_slot,
           double t0, double h, long k0, int n, int last_step, double *rows, int64_t *op_ns,
           int64_t deadline_ns, int *failed, int *status, int *stopped) {
    *failed = -1;
    *status = 0;
    *stopped = 0;
    const int watching = watch_signals();
    int s = 0;
    while (s < n) {
        const double t = t0 + (double)(k0 + s) * h;
        int64_t *ns = op_ns ? op_ns + (size_t)s * (size_t)nops : NULL;
        int e = run_ops(comps, ops, 0, first_step, reals, ints, bools, t, h, ns, status);
        if (e) {
            *failed = e - 1;
            break;
        }
        double *row = rows + (size_t)s * (size_t)(nrecord + 1);
        row[0] = t;
        for (int r = 0; r < nrecord; r++) {
            const int slot = record_slot[r];
            row[1 + r] = record_type[r] == T_REAL      ? reals[slot]
                         : record_type[r] == T_INTEGER ? (double)ints[slot]
                                                       : (double)bools[slot];
        }
        if (s == n - 1 && !last_step) {
            s++;
            break;
        }
        e = run_ops(comps, ops, first_step, nops, reals, ints, bools, t, h, ns, status);
        s++; /* the row of sample s is there, even if its step failed */
        if (e) {
            *failed = e - 1;
            break;
        }
        if (stop_requested) {
            *stopped = 1;
            break;
        }
        if (now_ns() > deadline_ns) break;
    }
    unwatch_signals(watching);
    return s;
}

/* A table of signals as a component of the cycle (cosim.source.InputFile): its outputs are the
 * table's columns at the component's time, interpolated as FMPy does (linear for continuous
 * Reals, else held; at a repeated time, the value after it); its inputs are taken and ignored
 * (the environment of an FMU under `cosim timing`). Called through the FMI 2 signatures. */
typedef struct {
    int n_times, n_columns;
    const double *t;    /* n_times */
    const double *y;    /* n_columns rows of n_times values */
    const int *hold;    /* n_columns: 1 held, 0 linear */
    double time;
} Table;

static int close_to(double a, double b) { return fabs(a - b) <= 1e-9 * fmax(fabs(a), fabs(b)); }

static double table_value(const Table *tb, int c, double time) {
    const double *t = tb->t, *y = tb->y + (size_t)c * (size_t)tb->n_times;
    const int n = tb->n_times;
    if (n < 2) return y[0];
    int i0 = 0; /* the first index with t[i0] >= time (numpy's searchsorted, left) */
    while (i0 < n && t[i0] < time) i0++;
    if (i0 == 0) return y[0];
    if (i0 == n) return y[n - 1];
    if (tb->hold[c]) {
        int i = i0 - 1;
        while (i + 1 < n && (t[i + 1] < time || close_to(time, t[i + 1]))) i++;
        return y[i];
    }
    if (close_to(time, t[i0])) {
        while (i0 < n - 1 && close_to(t[i0], t[i0 + 1])) i0++;
        return y[i0];
    }
    return y[i0 - 1] + (y[i0] - y[i0 - 1]) * (time - t[i0 - 1]) / (t[i0] - t[i0 - 1]);
}

static int table_ok(const Table *tb, const unsigned *vr, size_t n) {
    for (size_t k = 0; k < n; k++)
        if (vr[k] >= (unsigned)tb->n_columns) return 0;
    return 1;
}

int rc_table_get_real(void *inst, const unsigned *vr, size_t n, double *v) {
    const Table *tb = inst;
    if (!table_ok(tb, vr, n)) return 3;
    for (size_t k = 0; k < n; k++) v[k] = table_value(tb, (int)vr[k], tb->time);
    return 0;
}

int rc_table_get_integer(void *inst, const unsigned *vr, size_t n, int32_t *v) {
    const Table *tb = inst;
    if (!table_ok(tb, vr, n)) return 3;
    for (size_t k = 0; k < n; k++) v[k] = (int32_t)llround(table_value(tb, (int)vr[k], tb->time));
    return 0;
}

int rc_table_get_boolean(void *inst, const unsigned *vr, size_t n, int *v) {
    const Table *tb = inst;
    if (!table_ok(tb, vr, n)) return 3;
    for (size_t k = 0; k < n; k++) v[k] = table_value(tb, (int)vr[k], tb->time) != 0.0;
    return 0;
}

int rc_table_set(void *inst, const unsigned *vr, size_t n, const void *v) {
    (void)inst, (void)vr, (void)n, (void)v;
    return 0;
}

int rc_table_do_step(void *inst, double t, double h, int no_set_prior) {
    (void)no_set_prior;
    ((Table *)inst)->time = t + h;
    return 0;
}
