/* The Sampler's cycle in C: the port-order schedule that cosim/master.py plans, compiled into
 * one call per run of samples. Each op is one FMI call on one component with an array of
 * value references, as the Python loop makes them, without the interpreter in between. */
#define _GNU_SOURCE /* RUSAGE_THREAD, PR_SET_TIMERSLACK */
#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <time.h>

/* OP_SET: a write of the op's own values (a scenario command's), not of buffer slots */
enum { OP_READ = 0, OP_WRITE = 1, OP_STEP = 2, OP_SET = 3 };
enum { T_REAL = 0, T_INTEGER = 1, T_BOOLEAN = 2 };
/* what an op returns beyond the FMI statuses: an FMI 3 doStep that asked to terminate */
enum { RC_TERMINATE = 100 };

typedef struct {
    int version;    /* 2 or 3 */
    void *instance; /* fmi2Component / fmi3Instance */
    void *get[3];   /* GetReal, GetInteger, GetBoolean (FMI 3: Float64, Int32, Boolean) */
    void *set[3];
    void *do_step;
    bool *early;  /* FMI 3: where doStep writes earlyReturn and lastSuccessfulTime (the */
    double *last; /* component's own, which tell when a terminate request ends the run); or NULL */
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
        const int status = ((Step3)c->do_step)(c->instance, t, h, true, &ev, &term, c->early ? c->early : &early,
                                                c->last ? c->last : &last);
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
static volatile sig_atomic_t stop_requested; /* set by a handler in whichever thread the signal lands on */

static int stopping(void) { return __atomic_load_n(&stop_requested, __ATOMIC_ACQUIRE); }
static struct sigaction previous[2];
static const int watched[2] = {SIGINT, SIGTERM};

static int has_handler(const struct sigaction *a) {
    return !(a->sa_flags & SA_SIGINFO) && a->sa_handler != SIG_DFL && a->sa_handler != SIG_IGN;
}

static void on_signal(int sig) {
    __atomic_store_n(&stop_requested, 1, __ATOMIC_RELEASE);
    const struct sigaction *old = &previous[sig == SIGTERM];
    if (has_handler(old)) old->sa_handler(sig);
}

static int watch_signals(void) {
    int watching = 0;
    __atomic_store_n(&stop_requested, 0, __ATOMIC_RELEASE);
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

/* Pacing: sample k starts at the absolute deadline origin + (k - first) period on
 * CLOCK_MONOTONIC (the schedule never slips: a late sample does not move the later ones). The
 * wait sleeps with clock_nanosleep(TIMER_ABSTIME) to spin_ns before the deadline, then spins
 * on the clock (spin_ns learnt from the wake-ups, learn_spin, unless spin_max_ns is 0). A
 * sample whose wait begins after its deadline is an overrun (no wait: it
 * starts at once). Each sample's lateness (its start minus its deadline) goes into a bounded
 * histogram laid out as cosim.core.measures.Distribution's (linear bins below limit_ns, bins
 * growth wide above it), whose arrays the caller owns. The clocks, the sleep and the counts of
 * page faults and context switches are functions (NULL: the real ones), so that tests feed them. */
enum { CAUSE_PYTHON = 1, CAUSE_WORK = 2, CAUSE_FAULTS = 4, CAUSE_WAKE = 8, CAUSE_PREEMPTED = 16,
       CAUSE_STALLED = 32, CAUSE_RING = 64 };

typedef struct {
    int64_t period_ns, spin_ns;
    int64_t (*clock)(void);            /* NULL: CLOCK_MONOTONIC */
    void (*sleep_until)(int64_t);      /* NULL: clock_nanosleep(TIMER_ABSTIME) */
    int64_t (*faults)(void);           /* NULL: this thread's page faults (getrusage) */
    double resolution_ns, limit_ns, growth;
    int nlinear, nlog;
    int64_t *linear, *log;
    /* what it found */
    long first;                        /* the sample the schedule starts at, -1: not yet */
    int64_t origin_ns, first_start_ns, last_start_ns, work_end_ns, faults_at_start;
    int64_t samples, overruns, max_late_ns;
    long worst_sample;                 /* the latest start, its causes (CAUSE_*), */
    int worst_cause;
    int64_t worst_faults, worst_work_ns; /* the page faults and the work of the period before it */
    int entered;                       /* the Python side ran since the last sample */
    int64_t worked, work_total_ns, work_max_ns; /* the samples' own work: start to their step's end */
    int64_t spin_max_ns;               /* > 0: spin_ns is learnt, at most this; 0: spin_ns fixed */
    double wake_q_ns;                  /* the learnt quantile of the wake-ups' lateness */
    int64_t (*switches)(void);         /* NULL: this thread's involuntary context switches */
    int64_t switches_at_start, worst_switches;
    int64_t (*cpu_clock)(void);        /* NULL: this thread's CPU time, ns */
    int64_t cpu_at_start, work_cpu_ns, worst_work_cpu_ns; /* the last sample's work on the CPU */
    int64_t python_overruns;           /* overruns whose wait began just after the Python side ran */
    int64_t ring_waits;                /* samples whose row waited for room in the ring (the sink) */
    int ring_waited;                   /* the last sample's did */
} Pacer;

static int64_t pace_clock(const Pacer *p) { return p->clock ? p->clock() : now_ns(); }

/* This thread's page faults and involuntary context switches (another thread took its CPU),
 * from one getrusage where neither is fed by a test. */
static void thread_usage(const Pacer *p, int64_t *faults, int64_t *switches) {
    struct rusage u;
    if ((!p->faults || !p->switches) && getrusage(RUSAGE_THREAD, &u)) memset(&u, 0, sizeof u);
    *faults = p->faults ? p->faults() : (int64_t)(u.ru_minflt + u.ru_majflt);
    *switches = p->switches ? p->switches() : (int64_t)u.ru_nivcsw;
}

static void sleep_until(const Pacer *p, int64_t t) {
    if (p->sleep_until) {
        p->sleep_until(t);
        return;
    }
    struct timespec ts = {(time_t)(t / 1000000000), (long)(t % 1000000000)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR && !stopping()) {
    }
}

static void pace_count(Pacer *p, int64_t late) {
    const double x = late > 0 ? (double)late : 0.0;
    if (x < p->limit_ns) {
        const int b = (int)(x / p->resolution_ns);
        p->linear[b < p->nlinear ? b : p->nlinear - 1]++;
    } else {
        const int b = (int)(log(x / p->limit_ns) / log(p->growth));
        p->log[b < p->nlog ? b : p->nlog - 1]++;
    }
}

static int64_t thread_cpu_ns(const Pacer *p) {
    if (p->cpu_clock) return p->cpu_clock();
    struct timespec ts;
    return clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts) ? 0 : (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* Why sample k started `late` after its deadline: the Python side ran before it, the previous
 * sample's own work ended after the deadline, page faults in the period, another thread on the
 * CPU (involuntary switches), or a late wake-up from a wait that began in time (the scheduler,
 * the hypervisor's steal). Work past the deadline whose thread ran for less than half of it,
 * with no other thread on the CPU, lost its CPU to the hypervisor (the thread's CPU time leaves
 * steal out where the kernel accounts it). */
static int pace_cause(const Pacer *p, int64_t deadline, int64_t began, int64_t faults, int64_t switches) {
    int cause = 0;
    const int64_t work = p->work_end_ns - p->last_start_ns;
    if (p->samples && p->work_end_ns > deadline) {
        cause |= CAUSE_WORK;
        if (!switches && 2 * p->work_cpu_ns < work) cause |= CAUSE_STALLED;
    } else if (p->entered && began > deadline) {
        cause |= CAUSE_PYTHON;
    }
    if (p->ring_waited) cause |= CAUSE_RING;
    if (faults) cause |= CAUSE_FAULTS;
    if (switches) cause |= CAUSE_PREEMPTED;
    if (began <= deadline) cause |= CAUSE_WAKE;
    return cause;
}

static void pace_account(Pacer *p, long k, int64_t deadline, int64_t began, int64_t start) {
    const int64_t late = start - deadline;
    int64_t faults_now, switches_now;
    thread_usage(p, &faults_now, &switches_now);
    const int64_t faults = p->samples ? faults_now - p->faults_at_start : 0;
    const int64_t switches = p->samples ? switches_now - p->switches_at_start : 0;
    pace_count(p, late);
    if (!p->samples || late > p->max_late_ns) {
        p->max_late_ns = late;
        p->worst_sample = k;
        p->worst_cause = p->samples ? pace_cause(p, deadline, began, faults, switches) : 0;
        p->worst_faults = faults;
        p->worst_switches = switches;
        p->worst_work_cpu_ns = p->samples ? p->work_cpu_ns : 0;
        p->worst_work_ns = p->samples ? p->work_end_ns - p->last_start_ns : 0;
    }
    if (!p->samples) p->first_start_ns = start;
    p->last_start_ns = start;
    p->cpu_at_start = thread_cpu_ns(p);
    p->faults_at_start = faults_now;
    p->switches_at_start = switches_now;
    p->samples++;
    p->entered = 0;
    p->ring_waited = 0;
}

/* The spin from the wake-ups: how late a sleep returns is the host's (a virtual CPU woken from
 * idle: tens of us, at times hundreds), so the spin follows the WAKE_SHARE quantile of that
 * lateness, tracked in the log domain (up WAKE_RATE where a wake-up is later than the estimate,
 * down WAKE_SHARE / (1 - WAKE_SHARE) of that where not: it settles where WAKE_SHARE of them
 * are later; scale-free, so it learns as fast at 10 us as at 1 ms). Capped at spin_max_ns: a
 * real-time thread that spins its whole period meets Linux's throttling. */
#define WAKE_SHARE 0.005
#define WAKE_RATE 0.05
#define WAKE_FLOOR_NS 1000.0
static void learn_spin(Pacer *p, int64_t late) {
    if (p->spin_max_ns <= 0) return;
    const double q = fmax(p->wake_q_ns, WAKE_FLOOR_NS);
    p->wake_q_ns = (double)late > q ? q * (1 + WAKE_RATE) : q * (1 - WAKE_RATE * WAKE_SHARE / (1 - WAKE_SHARE));
    p->spin_ns = (int64_t)fmin(p->wake_q_ns, (double)p->spin_max_ns);
}

/* Waits for sample k's deadline (the first sample waited for sets the origin). */
void rc_pace_wait(Pacer *p, long k) {
    const int64_t began = pace_clock(p);
    if (p->first < 0) {
        p->first = k;
        p->origin_ns = began;
    }
    const int64_t deadline = p->origin_ns + (int64_t)(k - p->first) * p->period_ns;
    if (began > deadline) {
        p->overruns++;
        p->python_overruns += p->entered;
    } else {
        if (deadline - began > p->spin_ns) {
            const int64_t target = deadline - p->spin_ns;
            sleep_until(p, target);
            learn_spin(p, pace_clock(p) - target);
        }
        while (pace_clock(p) < deadline && !stopping()) { /* a signal ends the wait */
        }
    }
    pace_account(p, k, deadline, began, pace_clock(p));
}

/* The end of a sample's work (its step ops), for the next sample's cause. */
void rc_pace_worked(Pacer *p) {
    p->work_end_ns = pace_clock(p);
    p->work_cpu_ns = thread_cpu_ns(p) - p->cpu_at_start;
    const int64_t work = p->work_end_ns - p->last_start_ns;
    p->worked++;
    p->work_total_ns += work;
    if (work > p->work_max_ns) p->work_max_ns = work;
}

static void record_row(double *row, double t, int nrecord, const int *record_type,
                       const int *record_slot, const double *reals, const int32_t *ints,
                       const int *bools) {
    row[0] = t;
    for (int r = 0; r < nrecord; r++) {
        const int slot = record_slot[r];
        row[1 + r] = record_type[r] == T_REAL      ? reals[slot]
                     : record_type[r] == T_INTEGER ? (double)ints[slot]
                                                   : (double)bools[slot];
    }
}

/* The rows of a paced run, between the cycle's thread and the drainer (the main thread, which
 * hands them to the results sink): row i is rows[i % capacity]. The cycle publishes `written`
 * after each row (release), the drainer `handed` once the sink has them (release); each reads
 * the other's with acquire, so a row is complete before it is handed and the sink is done with
 * a row before it is written over. A full ring is never written over: the cycle waits for room
 * (ring_waits counts the samples that did, their lateness says the sink's), nothing computed
 * is lost. `pause`, set by the drainer, ends the run after the current sample (a console
 * command runs there). */
typedef struct {
    double *rows;
    int64_t capacity;
    int64_t written, handed;
    int pause;
} Ring;

int64_t rc_ring_written(const Ring *r) { return __atomic_load_n(&r->written, __ATOMIC_ACQUIRE); }
void rc_ring_hand(Ring *r, int64_t handed) { __atomic_store_n(&r->handed, handed, __ATOMIC_RELEASE); }
void rc_ring_pause(Ring *r, int pause) { __atomic_store_n(&r->pause, pause, __ATOMIC_RELEASE); }

/* Where the next row goes: at once if the ring has room, else after waiting for the drainer
 * (in steps of RING_WAIT_NS, or a signal: then written over is still nothing, the row waits). */
#define RING_WAIT_NS 20000
static double *ring_row(Ring *r, Pacer *pacer, int width) {
    const int64_t w = r->written; /* only this thread writes it */
    if (w - __atomic_load_n(&r->handed, __ATOMIC_ACQUIRE) >= r->capacity) {
        if (pacer) {
            pacer->ring_waits++;
            pacer->ring_waited = 1;
        }
        const struct timespec ts = {0, RING_WAIT_NS};
        while (w - __atomic_load_n(&r->handed, __ATOMIC_ACQUIRE) >= r->capacity) nanosleep(&ts, NULL);
    }
    return r->rows + (size_t)(w % r->capacity) * (size_t)width;
}

/* A scenario's commands compiled: each a set of constant values (OP_SET ops, in the order the
 * scenario gives them), due at the start of its sample (sample[i], non-decreasing) before the
 * exchange, where the Python loop runs it; `next` is the first not yet run (the caller's, kept
 * across calls), so a command costs its FMI calls and no return to Python. */
typedef struct {
    const Op *ops;
    const long *sample;
    int n, next;
} Commands;

/* The commands due at sample k; 0, or 1 + nops + the index of the one that failed. */
static int run_commands(const Component *comps, Commands *c, long k, int nops, double t, double h,
                        int *status) {
    for (; c->next < c->n && c->sample[c->next] <= k; c->next++) {
        const int s = run_op(&comps[c->ops[c->next].comp], &c->ops[c->next], NULL, NULL, NULL, t, h);
        if (s > 1) {
            *status = s;
            return 1 + nops + c->next++;
        }
    }
    return 0;
}

/* One sample: its wait if paced, the exchange and the reads of the recorded signals, its row,
 * then its step ops (unless `step` is 0). Returns 0 (its row written), or as run_ops, with
 * *row_written saying whether its row is there. */
static int run_sample(const Component *comps, const Op *ops, int nops, int first_step, double *reals,
                      int32_t *ints, int *bools, int nrecord, const int *record_type, const int *record_slot,
                      double t, double h, long k, double *row, Ring *ring, int step, int64_t *ns,
                      Pacer *pacer, Commands *commands, int *status, int *row_written) {
    *row_written = 0;
    if (pacer) rc_pace_wait(pacer, k);
    int e = commands ? run_commands(comps, commands, k, nops, t, h, status) : 0;
    if (e) return e;
    e = run_ops(comps, ops, 0, first_step, reals, ints, bools, t, h, ns, status);
    if (e) return e;
    if (ring) row = ring_row(ring, pacer, nrecord + 1);
    record_row(row, t, nrecord, record_type, record_slot, reals, ints, bools);
    if (ring) __atomic_store_n(&ring->written, ring->written + 1, __ATOMIC_RELEASE);
    *row_written = 1;
    if (!step) return 0;
    e = run_ops(comps, ops, first_step, nops, reals, ints, bools, t, h, ns, status);
    if (pacer) rc_pace_worked(pacer);
    return e;
}

/* Runs samples k0 .. k0 + n - 1 at t = t0 + k h. Each sample waits for its deadline if pacer
 * is not NULL, runs the ops before first_step (the exchange, then the reads of the recorded
 * signals), copies the recorded slots (record_type[r], record_slot[r]) into a row, the time
 * first -- rows[s] or, with a ring, its next row -- then runs the step ops, except in the
 * last sample when last_step is 0. op_ns (NULL, or n * nops) receives each op's nanoseconds,
 * the clock read once between consecutive ops. After a whole sample it returns early once the
 * monotonic clock passes deadline_ns, when SIGINT or SIGTERM arrived (*stopped = 1), or when
 * the ring's pause is set (*stopped = 2). The commands (NULL: none) due at a sample run at its
 * start. Returns the number of rows written; *failed is the index of a failed op (or of a
 * step that asked to terminate; nops + i: command i), or -1, and *status what it returned. */
int rc_run(const Component *comps, const Op *ops, int nops, int first_step, double *reals,
           int32_t *ints, int *bools, int nrecord, const int *record_type, const int *record_slot,
           double t0, double h, long k0, int n, int last_step, double *rows, int64_t *op_ns,
           int64_t deadline_ns, Pacer *pacer, Ring *ring, Commands *commands, int *failed, int *status,
           int *stopped) {
    *failed = -1;
    *status = 0;
    *stopped = 0;
    const int watching = watch_signals();
    /* a paced run wakes when asked, not up to 50 us later (the default timer slack) */
    const int slack = pacer && !pacer->sleep_until ? prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0) : -1;
    if (slack > 1) prctl(PR_SET_TIMERSLACK, 1UL, 0, 0, 0);
    if (pacer) pacer->entered = 1;
    int s = 0;
    while (s < n) {
        const double t = t0 + (double)(k0 + s) * h;
        int64_t *ns = op_ns ? op_ns + (size_t)s * (size_t)nops : NULL;
        int row_written;
        const int e = run_sample(comps, ops, nops, first_step, reals, ints, bools, nrecord, record_type,
                                 record_slot, t, h, k0 + s, ring ? NULL : rows + (size_t)s * (size_t)(nrecord + 1), ring,
                                 s < n - 1 || last_step, ns, pacer, commands, status, &row_written);
        s += row_written; /* the row of sample s is there, even if its step failed */
        if (e) {
            *failed = e - 1;
            break;
        }
        if (stopping()) {
            *stopped = 1;
            break;
        }
        if (ring && __atomic_load_n(&ring->pause, __ATOMIC_ACQUIRE)) {
            *stopped = 2;
            break;
        }
        if (now_ns() > deadline_ns) break;
    }
    if (slack > 1) prctl(PR_SET_TIMERSLACK, (unsigned long)slack, 0, 0, 0);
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
