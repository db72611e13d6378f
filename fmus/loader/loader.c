/* A minimal FMI importer, compiled for each platform an FMU carries a binary for, so that the
 * binary is proved by running it (under Wine or qemu-aarch64 here) and not by listing files.
 *
 *   loader LIBRARY 2|3 TOKEN RESOURCE_URI_OR_PATH TABLE [LIBRARY 2|3 TOKEN ... TABLE ...]
 *
 * For each group of five (many FMUs in one process: Wine and qemu start once), it loads the
 * library, looks up the FMI functions, and runs one fixed co-simulation call
 * sequence: instantiate; set the TABLE's values; initialise; read the outputs; then N times
 * set the step's values, doStep and read the outputs; terminate; free. TABLE lines:
 *   step H N           H: 16 hex digits of the IEEE 754 bits of the step size
 *   set r|i|b VR X     before initialisation; X: a Real's 16 hex bits, or an integer in hex
 *   at K r|i|b VR X    the same, before the K-th doStep (K from 0)
 *   out r|i|b VR       read after initialisation and after every step
 * It prints one line per read, the Reals as their 16 hex bits so that two platforms' runs are
 * compared bit for bit, and `end` after each FMU; it exits 0, or 1 at the first failing call
 * with that call on stderr (the FMUs after it are not run). */
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#ifdef _WIN32
#define WIN32_LEAN_AND_MEAN
#include <windows.h>
typedef HMODULE Library;
static Library open_library(const char *path) { return LoadLibraryA(path); }
static void *symbol(Library lib, const char *name) { return (void *)GetProcAddress(lib, name); }
static void close_library(Library lib) { FreeLibrary(lib); }
#else
#include <dlfcn.h>
typedef void *Library;
static Library open_library(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *symbol(Library lib, const char *name) { return dlsym(lib, name); }
static void close_library(Library lib) { dlclose(lib); }
#endif

#define MAX_VARS 4096

typedef struct {
    char type; /* r, i, b */
    long at;   /* -1: before initialisation, else before that doStep */
    unsigned vr;
    uint64_t value;
} Entry;

typedef struct {
    double h;
    long n;
    Entry set[MAX_VARS], out[MAX_VARS];
    size_t n_set, n_out;
} Table;

static Library lib;

static void die(const char *what) {
    fprintf(stderr, "loader: %s\n", what);
    exit(1);
}

static void *need(const char *name) {
    void *f = symbol(lib, name);
    if (!f) {
        fprintf(stderr, "loader: %s not exported\n", name);
        exit(1);
    }
    return f;
}

static double from_bits(uint64_t u) {
    double d;
    memcpy(&d, &u, sizeof d);
    return d;
}

static uint64_t to_bits(double d) {
    uint64_t u;
    memcpy(&u, &d, sizeof u);
    return u;
}

static void read_table(const char *path, Table *t) {
    FILE *f = fopen(path, "r");
    char line[256], kind[8], type[8];
    if (!f) die("cannot open the table");
    memset(t, 0, sizeof *t);
    while (fgets(line, sizeof line, f)) {
        unsigned long long x = 0, hbits;
        unsigned vr;
        long at = -1;
        if (sscanf(line, "step %llx %ld", &hbits, &t->n) == 2) {
            t->h = from_bits(hbits);
        } else if (sscanf(line, "at %ld %7s %u %llx", &at, type, &vr, &x) == 4 ||
                   sscanf(line, "%7s %7s %u %llx", kind, type, &vr, &x) >= 3) {
            int is_set = at >= 0 || !strcmp(kind, "set");
            Entry *e = is_set ? &t->set[t->n_set++] : &t->out[t->n_out++];
            if ((!is_set && strcmp(kind, "out")) || !type[0] || !strchr("rib", type[0]) ||
                t->n_set == MAX_VARS || t->n_out == MAX_VARS)
                die("bad table line");
            e->type = type[0];
            e->at = at;
            e->vr = vr;
            e->value = x;
        }
    }
    fclose(f);
}

/* ------------------------------------------------------------------------------ FMI 2 */

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                    fmi2String category, fmi2String message, ...) {
    va_list ap;
    (void)env;
    fprintf(stderr, "[%s %d %s] ", name, (int)status, category);
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

#define OK2(call) if ((call) > fmi2Warning) die(#call)

static void print2(fmi2Component c, const Table *t, long k) {
    printf("%ld", k);
    for (size_t j = 0; j < t->n_out; j++) {
        const Entry *e = &t->out[j];
        fmi2Real r;
        fmi2Integer i;
        fmi2Boolean b;
        if (e->type == 'r') {
            OK2(((fmi2GetRealTYPE *)need("fmi2GetReal"))(c, &e->vr, 1, &r));
            printf(" %016llx", (unsigned long long)to_bits(r));
        } else if (e->type == 'i') {
            OK2(((fmi2GetIntegerTYPE *)need("fmi2GetInteger"))(c, &e->vr, 1, &i));
            printf(" %d", (int)i);
        } else {
            OK2(((fmi2GetBooleanTYPE *)need("fmi2GetBoolean"))(c, &e->vr, 1, &b));
            printf(" %d", (int)b);
        }
    }
    printf("\n");
}

static void set2(fmi2Component c, const Table *t, long at) {
    for (size_t j = 0; j < t->n_set; j++) {
        const Entry *e = &t->set[j];
        if (e->at != at) continue;
        if (e->type == 'r') {
            fmi2Real r = from_bits(e->value);
            OK2(((fmi2SetRealTYPE *)need("fmi2SetReal"))(c, &e->vr, 1, &r));
        } else if (e->type == 'i') {
            fmi2Integer i = (fmi2Integer)(int64_t)e->value;
            OK2(((fmi2SetIntegerTYPE *)need("fmi2SetInteger"))(c, &e->vr, 1, &i));
        } else {
            fmi2Boolean b = e->value != 0;
            OK2(((fmi2SetBooleanTYPE *)need("fmi2SetBoolean"))(c, &e->vr, 1, &b));
        }
    }
}

static void run2(const char *token, const char *resources, const Table *t) {
    fmi2CallbackFunctions cb = {logger2, calloc, free, NULL, NULL};
    fmi2Component c = ((fmi2InstantiateTYPE *)need("fmi2Instantiate"))(
        "loader", fmi2CoSimulation, token, resources, &cb, fmi2False, fmi2False);
    if (!c) die("fmi2Instantiate returned NULL");
    set2(c, t, -1);
    OK2(((fmi2SetupExperimentTYPE *)need("fmi2SetupExperiment"))(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    OK2(((fmi2EnterInitializationModeTYPE *)need("fmi2EnterInitializationMode"))(c));
    OK2(((fmi2ExitInitializationModeTYPE *)need("fmi2ExitInitializationMode"))(c));
    print2(c, t, 0);
    for (long k = 0; k < t->n; k++) {
        set2(c, t, k);
        OK2(((fmi2DoStepTYPE *)need("fmi2DoStep"))(c, (double)k * t->h, t->h, fmi2True));
        print2(c, t, k + 1);
    }
    OK2(((fmi2TerminateTYPE *)need("fmi2Terminate"))(c));
    ((fmi2FreeInstanceTYPE *)need("fmi2FreeInstance"))(c);
}

/* ------------------------------------------------------------------------------ FMI 3 */

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                    fmi3String message) {
    (void)env;
    fprintf(stderr, "[%d %s] %s\n", (int)status, category, message);
}

#define OK3(call) if ((call) > fmi3Warning) die(#call)

static void print3(fmi3Instance c, const Table *t, long k) {
    printf("%ld", k);
    for (size_t j = 0; j < t->n_out; j++) {
        const Entry *e = &t->out[j];
        fmi3Float64 r;
        fmi3Int32 i;
        fmi3Boolean b;
        if (e->type == 'r') {
            OK3(((fmi3GetFloat64TYPE *)need("fmi3GetFloat64"))(c, &e->vr, 1, &r, 1));
            printf(" %016llx", (unsigned long long)to_bits(r));
        } else if (e->type == 'i') {
            OK3(((fmi3GetInt32TYPE *)need("fmi3GetInt32"))(c, &e->vr, 1, &i, 1));
            printf(" %d", (int)i);
        } else {
            OK3(((fmi3GetBooleanTYPE *)need("fmi3GetBoolean"))(c, &e->vr, 1, &b, 1));
            printf(" %d", (int)b);
        }
    }
    printf("\n");
}

static void set3(fmi3Instance c, const Table *t, long at) {
    for (size_t j = 0; j < t->n_set; j++) {
        const Entry *e = &t->set[j];
        if (e->at != at) continue;
        if (e->type == 'r') {
            fmi3Float64 r = from_bits(e->value);
            OK3(((fmi3SetFloat64TYPE *)need("fmi3SetFloat64"))(c, &e->vr, 1, &r, 1));
        } else if (e->type == 'i') {
            fmi3Int32 i = (fmi3Int32)(int64_t)e->value;
            OK3(((fmi3SetInt32TYPE *)need("fmi3SetInt32"))(c, &e->vr, 1, &i, 1));
        } else {
            fmi3Boolean b = e->value != 0;
            OK3(((fmi3SetBooleanTYPE *)need("fmi3SetBoolean"))(c, &e->vr, 1, &b, 1));
        }
    }
}

static void run3(const char *token, const char *resources, const Table *t) {
    fmi3Instance c = ((fmi3InstantiateCoSimulationTYPE *)need("fmi3InstantiateCoSimulation"))(
        "loader", token, resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
        logger3, NULL);
    if (!c) die("fmi3InstantiateCoSimulation returned NULL");
    set3(c, t, -1);
    OK3(((fmi3EnterInitializationModeTYPE *)need("fmi3EnterInitializationMode"))(
        c, fmi3False, 0.0, 0.0, fmi3False, 0.0));
    OK3(((fmi3ExitInitializationModeTYPE *)need("fmi3ExitInitializationMode"))(c));
    print3(c, t, 0);
    for (long k = 0; k < t->n; k++) {
        fmi3Boolean event, terminate, early;
        fmi3Float64 last;
        set3(c, t, k);
        OK3(((fmi3DoStepTYPE *)need("fmi3DoStep"))(c, (double)k * t->h, t->h, fmi3True, &event,
                                                   &terminate, &early, &last));
        print3(c, t, k + 1);
    }
    OK3(((fmi3TerminateTYPE *)need("fmi3Terminate"))(c));
    ((fmi3FreeInstanceTYPE *)need("fmi3FreeInstance"))(c);
}

/* One FMU: its LIBRARY 2|3 TOKEN RESOURCES TABLE */
static void run_one(char **arg, Table *table) {
    read_table(arg[4], table);
    if (!(table->h > 0) || table->n < 0) die("the table has no valid step line");
    lib = open_library(arg[0]);
    if (!lib) die("cannot load the library");
    if (!strcmp(arg[1], "2")) run2(arg[2], arg[3], table);
    else if (!strcmp(arg[1], "3")) run3(arg[2], arg[3], table);
    else die("the FMI version is 2 or 3");
    close_library(lib);
}

int main(int argc, char **argv) {
    static Table table;
    if (argc < 6 || (argc - 1) % 5) die("usage: loader LIBRARY 2|3 TOKEN RESOURCES TABLE [LIBRARY ...]");
    for (int a = 1; a < argc; a += 5) {
        run_one(argv + a, &table);
        printf("end\n");
        fflush(stdout);
    }
    return 0;
}
