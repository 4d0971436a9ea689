/* A seeded fuzzer of the FMI 2.0 and FMI 3.0 Co-Simulation APIs of one FMU (issue 26), for
 * tests/test_fmi_fuzz.py and for longer runs by hand. No Python of its own: it dlopen()s the
 * FMU's binary from its extracted folder.
 *
 *   fuzz_fmi SPEC [--seed S] [--first K] [--sequences N] [--calls C] [--batch B]
 *                 [--call-timeout SECONDS] [--trace]
 *
 * SPEC (written by tests/test_fmi_fuzz.py from the modelDescription), one item a line:
 *   fmi 2|3
 *   dir <unzipdir>
 *   id <modelIdentifier>
 *   token <guid / instantiationToken>
 *   serialize 0|1        (canSerializeFMUstate)
 *   eventmode 0|1        (FMI 3.0 hasEventMode)
 *   earlyreturn 0|1      (FMI 3.0 mightReturnEarlyFromDoStep)
 *   resources 0|1        (the FMU needs its resources folder: a bad location is NULL)
 *   var <vr> r|i|b|s <causality> <variability> <min> <max> <start>
 *       causality: parameter calculatedParameter input output local independent
 *       variability: constant fixed tunable discrete continuous; start "-" when none
 *       (strings: min, max "-")
 *
 * Each sequence k (its PRNG seeded from S and k, so `--first k --sequences 1 --trace`
 * replays it alone) instantiates (sometimes with NULL or wrong arguments), makes up to C
 * random calls with random arguments (value references of every type, unknown ones, NULL
 * arrays, NaN, infinities, huge and negative values, steps of every length and start,
 * FMU states, serialisation, Reset, Terminate, calls after Terminate and after an error)
 * and frees the instance. An oracle follows the state machine (FMI 2.0 section 4.2.4; FMI 3.0
 * section 4.2 for Co-Simulation, with Event Mode) and the layer's documented rules
 * (docs/other-tools.md): an illegal call or a call with invalid arguments must be Error and
 * change nothing; a legal call with valid arguments must be OK or Warning (calls the model
 * itself may fail - an initialisation or step after values other than the start values -
 * may also be Error, and then the instance is in the error state); after an Error in a
 * "strict" sequence only the calls FMI allows in the error state are made; a successful
 * step leaves finite outputs; every Error of an instance comes with an Error log line.
 *
 * Sequences run in a child process per batch (fork), each call under alarm(): a crash or a
 * hang kills only the child; the parent counts it, prints the seed and the sequence, and
 * goes on with the next sequence. Output: lines "VIOLATION ..." / "CRASH ..." / "HANG ...",
 * then one "fuzz: ..." line of counts. Exit 0 if none of the three, 1 otherwise, 2 usage.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"

/* ---- the spec ------------------------------------------------------------------------- */

enum { CA_PARAMETER, CA_CALCULATED, CA_INPUT, CA_OUTPUT, CA_LOCAL, CA_INDEPENDENT };
enum { VA_CONSTANT, VA_FIXED, VA_TUNABLE, VA_DISCRETE, VA_CONTINUOUS };
enum { TY_REAL, TY_INT, TY_BOOL, TY_STRING, N_TYPES };

typedef struct {
    unsigned vr;
    int type, causality, variability;
    double min, max, start;
    int has_start;
} Var;

static struct {
    int fmi;
    char dir[4096], id[256], token[256];
    int serialize, eventmode, earlyreturn, resources;
    Var vars[512];
    int nvars;
    unsigned max_vr;
} spec;

static int index_of(const char *s, const char *const names[], int n)
{
    for (int i = 0; i < n; i++)
        if (!strcmp(s, names[i])) return i;
    return -1;
}

static double number(const char *s, double fallback)
{
    if (!strcmp(s, "-")) return fallback;
    return strtod(s, NULL);                 /* "inf", "-inf" too */
}

static int read_spec(const char *path)
{
    static const char *const caus[] = {"parameter", "calculatedParameter", "input", "output",
                                       "local", "independent"};
    static const char *const vari[] = {"constant", "fixed", "tunable", "discrete", "continuous"};
    FILE *f = fopen(path, "r");
    if (!f) return 0;
    char line[8192];
    while (fgets(line, sizeof line, f)) {
        line[strcspn(line, "\n")] = 0;
        char *value = strchr(line, ' ');
        if (!value) continue;
        *value++ = 0;
        if (!strcmp(line, "fmi")) spec.fmi = atoi(value);
        else if (!strcmp(line, "dir")) snprintf(spec.dir, sizeof spec.dir, "%s", value);
        else if (!strcmp(line, "id")) snprintf(spec.id, sizeof spec.id, "%s", value);
        else if (!strcmp(line, "token")) snprintf(spec.token, sizeof spec.token, "%s", value);
        else if (!strcmp(line, "serialize")) spec.serialize = atoi(value);
        else if (!strcmp(line, "eventmode")) spec.eventmode = atoi(value);
        else if (!strcmp(line, "earlyreturn")) spec.earlyreturn = atoi(value);
        else if (!strcmp(line, "resources")) spec.resources = atoi(value);
        else if (!strcmp(line, "var") && spec.nvars < (int)(sizeof spec.vars / sizeof spec.vars[0])) {
            char type[8], c[32], v[32], mn[64], mx[64], st[64];
            unsigned vr;
            if (sscanf(value, "%u %7s %31s %31s %63s %63s %63s", &vr, type, c, v, mn, mx, st) != 7)
                continue;
            Var *x = &spec.vars[spec.nvars++];
            x->vr = vr;
            x->type = type[0] == 'r' ? TY_REAL : type[0] == 'i' ? TY_INT : type[0] == 'b' ? TY_BOOL : TY_STRING;
            x->causality = index_of(c, caus, 6);
            x->variability = index_of(v, vari, 5);
            x->min = number(mn, x->type == TY_INT ? INT_MIN : -INFINITY);
            x->max = number(mx, x->type == TY_INT ? INT_MAX : INFINITY);
            x->has_start = strcmp(st, "-") != 0;
            x->start = x->has_start && x->type != TY_STRING ? strtod(st, NULL) : 0.0;
            if (vr > spec.max_vr) spec.max_vr = vr;
        }
    }
    fclose(f);
    return (spec.fmi == 2 || spec.fmi == 3) && spec.dir[0] && spec.id[0] && spec.nvars > 0;
}

/* ---- the PRNG (splitmix64) ------------------------------------------------------------- */

static uint64_t rng;
static uint64_t next64(void)
{
    uint64_t z = (rng += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}
static unsigned below(unsigned n) { return n ? (unsigned)(next64() % n) : 0; }
static double uniform(void) { return (next64() >> 11) * (1.0 / 9007199254740992.0); }
static int chance(double p) { return uniform() < p; }

/* ---- the binary ------------------------------------------------------------------------ */

static void *lib;
static void *sym(const char *name)
{
    char full[128];
    snprintf(full, sizeof full, "fmi%d%s", spec.fmi, name);
    return dlsym(lib, full);
}

/* FMI 2.0 */
static fmi2InstantiateTYPE *f2Instantiate;
static fmi2FreeInstanceTYPE *f2FreeInstance;
static fmi2SetDebugLoggingTYPE *f2SetDebugLogging;
static fmi2SetupExperimentTYPE *f2SetupExperiment;
static fmi2EnterInitializationModeTYPE *f2EnterInit;
static fmi2ExitInitializationModeTYPE *f2ExitInit;
static fmi2TerminateTYPE *f2Terminate;
static fmi2ResetTYPE *f2Reset;
static fmi2GetRealTYPE *f2GetReal;
static fmi2GetIntegerTYPE *f2GetInteger;
static fmi2GetBooleanTYPE *f2GetBoolean;
static fmi2GetStringTYPE *f2GetString;
static fmi2SetRealTYPE *f2SetReal;
static fmi2SetIntegerTYPE *f2SetInteger;
static fmi2SetBooleanTYPE *f2SetBoolean;
static fmi2SetStringTYPE *f2SetString;
static fmi2GetFMUstateTYPE *f2GetFMUstate;
static fmi2SetFMUstateTYPE *f2SetFMUstate;
static fmi2FreeFMUstateTYPE *f2FreeFMUstate;
static fmi2SerializedFMUstateSizeTYPE *f2SerializedSize;
static fmi2SerializeFMUstateTYPE *f2Serialize;
static fmi2DeSerializeFMUstateTYPE *f2DeSerialize;
static fmi2DoStepTYPE *f2DoStep;
static fmi2CancelStepTYPE *f2CancelStep;
static fmi2GetStatusTYPE *f2GetStatus;
static fmi2GetRealStatusTYPE *f2GetRealStatus;
static fmi2GetBooleanStatusTYPE *f2GetBooleanStatus;
static fmi2GetDirectionalDerivativeTYPE *f2GetDirectionalDerivative;
static fmi2SetRealInputDerivativesTYPE *f2SetRealInputDerivatives;

/* FMI 3.0 */
static fmi3InstantiateCoSimulationTYPE *f3Instantiate;
static fmi3InstantiateModelExchangeTYPE *f3InstantiateME;
static fmi3FreeInstanceTYPE *f3FreeInstance;
static fmi3SetDebugLoggingTYPE *f3SetDebugLogging;
static fmi3EnterInitializationModeTYPE *f3EnterInit;
static fmi3ExitInitializationModeTYPE *f3ExitInit;
static fmi3EnterEventModeTYPE *f3EnterEventMode;
static fmi3EnterStepModeTYPE *f3EnterStepMode;
static fmi3UpdateDiscreteStatesTYPE *f3UpdateDiscreteStates;
static fmi3TerminateTYPE *f3Terminate;
static fmi3ResetTYPE *f3Reset;
static fmi3GetFloat64TYPE *f3GetFloat64;
static fmi3GetInt32TYPE *f3GetInt32;
static fmi3GetBooleanTYPE *f3GetBoolean;
static fmi3GetStringTYPE *f3GetString;
static fmi3SetFloat64TYPE *f3SetFloat64;
static fmi3SetInt32TYPE *f3SetInt32;
static fmi3SetBooleanTYPE *f3SetBoolean;
static fmi3SetStringTYPE *f3SetString;
static fmi3GetFloat32TYPE *f3GetFloat32;
static fmi3SetUInt64TYPE *f3SetUInt64;
static fmi3GetFMUStateTYPE *f3GetFMUState;
static fmi3SetFMUStateTYPE *f3SetFMUState;
static fmi3FreeFMUStateTYPE *f3FreeFMUState;
static fmi3SerializedFMUStateSizeTYPE *f3SerializedSize;
static fmi3SerializeFMUStateTYPE *f3Serialize;
static fmi3DeserializeFMUStateTYPE *f3Deserialize;
static fmi3DoStepTYPE *f3DoStep;
static fmi3GetClockTYPE *f3GetClock;
static fmi3GetDirectionalDerivativeTYPE *f3GetDirectionalDerivative;

#define LOAD(var, name)                                                                        \
    do {                                                                                       \
        *(void **)&var = sym(name);                                                            \
        if (!var) { fprintf(stderr, "fuzz: missing symbol fmi%d%s\n", spec.fmi, name); return 0; } \
    } while (0)

static int load_library(void)
{
    char path[5000];
    snprintf(path, sizeof path, "%s/binaries/%s/%s.so", spec.dir,
             spec.fmi == 3 ? "x86_64-linux" : "linux64", spec.id);
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "fuzz: dlopen %s: %s\n", path, dlerror());
        return 0;
    }
    if (spec.fmi == 2) {
        LOAD(f2Instantiate, "Instantiate"); LOAD(f2FreeInstance, "FreeInstance");
        LOAD(f2SetDebugLogging, "SetDebugLogging"); LOAD(f2SetupExperiment, "SetupExperiment");
        LOAD(f2EnterInit, "EnterInitializationMode"); LOAD(f2ExitInit, "ExitInitializationMode");
        LOAD(f2Terminate, "Terminate"); LOAD(f2Reset, "Reset");
        LOAD(f2GetReal, "GetReal"); LOAD(f2GetInteger, "GetInteger");
        LOAD(f2GetBoolean, "GetBoolean"); LOAD(f2GetString, "GetString");
        LOAD(f2SetReal, "SetReal"); LOAD(f2SetInteger, "SetInteger");
        LOAD(f2SetBoolean, "SetBoolean"); LOAD(f2SetString, "SetString");
        LOAD(f2GetFMUstate, "GetFMUstate"); LOAD(f2SetFMUstate, "SetFMUstate");
        LOAD(f2FreeFMUstate, "FreeFMUstate"); LOAD(f2SerializedSize, "SerializedFMUstateSize");
        LOAD(f2Serialize, "SerializeFMUstate"); LOAD(f2DeSerialize, "DeSerializeFMUstate");
        LOAD(f2DoStep, "DoStep"); LOAD(f2CancelStep, "CancelStep"); LOAD(f2GetStatus, "GetStatus");
        LOAD(f2GetRealStatus, "GetRealStatus"); LOAD(f2GetBooleanStatus, "GetBooleanStatus");
        LOAD(f2GetDirectionalDerivative, "GetDirectionalDerivative");
        LOAD(f2SetRealInputDerivatives, "SetRealInputDerivatives");
    } else {
        LOAD(f3Instantiate, "InstantiateCoSimulation"); LOAD(f3InstantiateME, "InstantiateModelExchange");
        LOAD(f3FreeInstance, "FreeInstance"); LOAD(f3SetDebugLogging, "SetDebugLogging");
        LOAD(f3EnterInit, "EnterInitializationMode"); LOAD(f3ExitInit, "ExitInitializationMode");
        LOAD(f3EnterEventMode, "EnterEventMode"); LOAD(f3EnterStepMode, "EnterStepMode");
        LOAD(f3UpdateDiscreteStates, "UpdateDiscreteStates");
        LOAD(f3Terminate, "Terminate"); LOAD(f3Reset, "Reset");
        LOAD(f3GetFloat64, "GetFloat64"); LOAD(f3GetInt32, "GetInt32");
        LOAD(f3GetBoolean, "GetBoolean"); LOAD(f3GetString, "GetString");
        LOAD(f3SetFloat64, "SetFloat64"); LOAD(f3SetInt32, "SetInt32");
        LOAD(f3SetBoolean, "SetBoolean"); LOAD(f3SetString, "SetString");
        LOAD(f3GetFloat32, "GetFloat32"); LOAD(f3SetUInt64, "SetUInt64");
        LOAD(f3GetFMUState, "GetFMUState"); LOAD(f3SetFMUState, "SetFMUState");
        LOAD(f3FreeFMUState, "FreeFMUState"); LOAD(f3SerializedSize, "SerializedFMUStateSize");
        LOAD(f3Serialize, "SerializeFMUState"); LOAD(f3Deserialize, "DeserializeFMUState");
        LOAD(f3DoStep, "DoStep"); LOAD(f3GetClock, "GetClock");
        LOAD(f3GetDirectionalDerivative, "GetDirectionalDerivative");
    }
    return 1;
}

/* ---- counts, shared with the parent through a pipe ------------------------------------- */

typedef struct {
    long sequences, calls, ok, warnings, refusals, model_errors, unknown, null_instances;
    long strict_sequences, steps, violations;
    long done;        /* index of the last sequence finished + 1 */
} Counts;

static Counts counts;
static int trace, progress_fd = -1;
static unsigned call_timeout = 120;
static uint64_t base_seed;
static long cur_seq, cur_call;
static int max_calls = 40;

/* ---- the logger ------------------------------------------------------------------------ */

static int errors_logged;
static char last_log[600];

static void note_log(int status, const char *message)
{
    if (status >= 3) errors_logged++;
    snprintf(last_log, sizeof last_log, "%s", message ? message : "(NULL)");
    if (trace) printf("    log[%d] %s\n", status, last_log);
}

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                    fmi2String category, fmi2String message, ...)
{
    (void)env, (void)name, (void)category;
    char text[600] = "(NULL)";
    if (message) {
        va_list ap;
        va_start(ap, message);
        vsnprintf(text, sizeof text, message, ap);
        va_end(ap);
    }
    note_log((int)status, text);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                    fmi3String message)
{
    (void)env, (void)category;
    note_log((int)status, message);
}

/* ---- the oracle's model of an instance ------------------------------------------------- */

enum { ST_INSTANTIATED, ST_INIT, ST_STEP, ST_STEP_FAILED, ST_EVENT, ST_TERMINATED, ST_ERROR,
       ST_UNKNOWN };
static const char *const STATE_NAMES[] = {"instantiated", "initializationMode", "stepMode",
                                          "stepFailed", "eventMode", "terminated", "error",
                                          "unknown"};

typedef struct {
    void *ptr;
    int state;
    double time, stop;
    int perturbed;
} Saved;

#define MAX_SAVED 4
static struct {
    void *c;
    int state;
    double time, stop;        /* stop: +inf if none */
    int perturbed;            /* a value other than a start value was set */
    int event_mode_used, early_return;
    int has_logger;           /* the instance logs to our logger (else to stderr) */
    int strict, std_error;    /* strict sequence; an Error was answered (the standard's error state) */
    Saved saved[MAX_SAVED];
    int nsaved;
    void *freed[8];           /* FMU states freed (pointers that must not be accepted) */
    int nfreed;
} I;

/* what a call is expected to answer */
enum { EXPECT_ERROR, EXPECT_OK, MAY_FAIL, ANY_STATUS };
static const char *const EXPECT_NAMES[] = {"Error", "OK", "OK or Error (model)", "any"};

static void violation(const char *fname, const char *fmt, ...)
{
    char what[800];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(what, sizeof what, fmt, ap);
    va_end(ap);
    counts.violations++;
    printf("VIOLATION seed=%llu seq=%ld call=%ld %s (state %s, t=%.17g): %s; last log: %s\n",
           (unsigned long long)base_seed, cur_seq, cur_call, fname, STATE_NAMES[I.state], I.time,
           what, last_log);
    fflush(stdout);
}

/* Judge a status; returns 1 if the call succeeded (OK or Warning). A refusal changes
 * nothing (the caller keeps the state); a model failure is the error state. */
static int judge(const char *fname, int status, int expect)
{
    counts.calls++;
    if (trace) printf("  %s -> %d (expected %s)\n", fname, status, EXPECT_NAMES[expect]);
    int success = status == 0 || status == 1;
    if (status == 0) counts.ok++;
    if (status == 1) counts.warnings++;
    if (status < 0 || status > 3) {            /* Discard 2 is judged by the callers that allow it */
        if (!(status == 2 && expect != EXPECT_ERROR))
            violation(fname, "status %d (the FMUs answer OK, Warning or Error)", status);
    }
    switch (expect) {
    case EXPECT_ERROR:
        if (status != 3) violation(fname, "status %d, expected Error (illegal call or bad argument)", status);
        else counts.refusals++;
        break;
    case EXPECT_OK:
        if (!success) violation(fname, "status %d, expected OK or Warning (a legal call with valid arguments)", status);
        break;
    case MAY_FAIL:
        if (status == 3) counts.model_errors++;
        break;
    default:
        if (status == 3) counts.unknown++;
        break;
    }
    if (status == 3 && I.c && I.has_logger && errors_logged == 0)
        violation(fname, "Error without an Error log line");
    if (status >= 3) I.std_error = 1;
    return success;
}

static void before_call(void)
{
    errors_logged = 0;
    last_log[0] = 0;
    cur_call++;
    alarm(call_timeout);
}

#define CALL(expr) (before_call(), (int)(expr))

/* ---- values ---------------------------------------------------------------------------- */

static const Var *random_var(int type, int want_settable_hint)
{
    const Var *pool[512];
    int n = 0;
    for (int i = 0; i < spec.nvars; i++)
        if (spec.vars[i].type == type &&
            (!want_settable_hint || spec.vars[i].causality == CA_INPUT ||
             spec.vars[i].causality == CA_PARAMETER))
            pool[n++] = &spec.vars[i];
    if (!n)
        for (int i = 0; i < spec.nvars; i++)
            if (spec.vars[i].type == type) pool[n++] = &spec.vars[i];
    return n ? pool[below(n)] : NULL;
}

static const Var *var_of(unsigned vr)
{
    for (int i = 0; i < spec.nvars; i++)
        if (spec.vars[i].vr == vr) return &spec.vars[i];
    return NULL;
}

/* A value reference: mostly one of the type (settable ones for a setter), else any variable,
 * else one that does not exist. */
static unsigned random_vr(int type, int setter)
{
    unsigned r = below(100);
    const Var *v;
    if (r < 70 && (v = random_var(type, setter && chance(0.8)))) return v->vr;
    if (r < 88) return spec.vars[below(spec.nvars)].vr;
    switch (below(4)) {
    case 0: return spec.max_vr + 1;
    case 1: return UINT_MAX;
    case 2: return spec.max_vr + 1 + below(1000);
    default: return (unsigned)INT_MAX + 7u;
    }
}

static int settable_now(const Var *v)
{
    if (v->variability == VA_CONSTANT) return 0;
    if (v->causality != CA_INPUT && v->causality != CA_PARAMETER) return 0;
    if (v->causality == CA_PARAMETER && v->variability == VA_FIXED &&
        I.state != ST_INSTANTIATED && I.state != ST_INIT)
        return 0;
    return 1;
}

static double random_real(const Var *v, int *valid)
{
    double lo = v ? v->min : -INFINITY, hi = v ? v->max : INFINITY;
    double start = v && v->has_start ? v->start : 0.0, x;
    switch (below(16)) {
    case 0: x = NAN; break;
    case 1: x = chance(0.5) ? INFINITY : -INFINITY; break;
    case 2: x = chance(0.5) ? 1e300 : -1e300; break;
    case 3: x = -fabs(start) - 1.0 - 10 * uniform(); break;
    case 4: x = isfinite(lo) ? lo : start; break;
    case 5: x = isfinite(hi) ? hi : start; break;
    case 6: x = isfinite(lo) ? lo - fmax(1e-6, 1e-6 * fabs(lo)) : -DBL_MAX; break;
    case 7: x = isfinite(hi) ? hi + fmax(1e-6, 1e-6 * fabs(hi)) : DBL_MAX; break;
    case 8: x = 0.0; break;
    case 9: case 10:
        x = isfinite(lo) && isfinite(hi) ? lo + (hi - lo) * uniform()
                                         : start * (1 + 0.05 * (2 * uniform() - 1));
        break;
    default: x = start; break;
    }
    *valid = isfinite(x) && x >= lo && x <= hi;
    return x;
}

static int random_int(const Var *v, int *valid)
{
    double lo = v ? v->min : INT_MIN, hi = v ? v->max : INT_MAX;
    int start = v && v->has_start ? (int)v->start : 0, x;
    switch (below(8)) {
    case 0: x = INT_MIN; break;
    case 1: x = INT_MAX; break;
    case 2: x = -1 - (int)below(100); break;
    case 3: x = isfinite(lo) && lo > INT_MIN ? (int)lo - 1 : INT_MIN; break;
    case 4: x = isfinite(hi) && hi < INT_MAX ? (int)hi + 1 : INT_MAX; break;
    case 5: x = (int)fmax(lo, fmin(hi, start + (int)below(3))); break;
    default: x = start; break;
    }
    *valid = x >= lo && x <= hi;
    return x;
}

static const char *random_string(int *odd)
{
    static char longer[5000];
    if (!longer[0]) { memset(longer, 'x', sizeof longer - 1); longer[sizeof longer - 1] = 0; }
    *odd = 1;
    switch (below(6)) {
    case 0: return "";
    case 1: return "\xff\xfe not UTF-8";
    case 2: return longer;
    case 3: return "%s%n## 'quote' \"dq\" ;$(id)";
    case 4: return NULL;
    default: *odd = 0; return NULL;          /* the caller keeps the current value */
    }
}

/* ---- the state machine: which call is allowed in which state ---------------------------- */

enum { A_SETUP, A_ENTER_INIT, A_EXIT_INIT, A_ENTER_EVENT, A_ENTER_STEP, A_UPDATE, A_STEP,
       A_TERMINATE, A_RESET, A_GET, A_SET, A_GET_STATE, A_SET_STATE, A_FREE_STATE, A_SERIALIZE,
       A_DEBUG, A_UNSUPPORTED, A_NULL_INSTANCE, A_CHECK_OUTPUTS, N_ACTIONS };

static int allowed(int action, int state)
{
    int v3 = spec.fmi == 3;
    if (state == ST_UNKNOWN) return -1;
    switch (action) {
    case A_SETUP: return !v3 && state == ST_INSTANTIATED;
    case A_ENTER_INIT: return state == ST_INSTANTIATED;
    case A_EXIT_INIT: return state == ST_INIT;
    case A_ENTER_EVENT: return v3 && state == ST_STEP;            /* and eventModeUsed */
    case A_ENTER_STEP: return v3 && state == ST_EVENT;
    case A_UPDATE: return v3 && state == ST_EVENT;
    case A_STEP: return state == ST_STEP;
    case A_TERMINATE: return v3 ? (state == ST_STEP || state == ST_EVENT)
                                : (state == ST_STEP || state == ST_STEP_FAILED);
    case A_RESET: case A_GET_STATE: case A_SET_STATE: case A_FREE_STATE: case A_DEBUG:
    case A_SERIALIZE:
        return 1;
    case A_GET: /* FMI 3.0: Instantiated too (the Reference FMUs' table, the layer's) */
        return state != ST_INSTANTIATED || v3;
    case A_SET: return state == ST_INSTANTIATED || state == ST_INIT || state == ST_STEP ||
                       state == ST_EVENT;
    default: return 1;
    }
}

/* the calls FMI allows after an Error (FMI 2.0 section 2.1.3 / 4.2.4, FMI 3.0 section 4.2) */
static int allowed_after_error(int action)
{
    return action == A_RESET || action == A_GET || action == A_GET_STATE ||
           action == A_SET_STATE || action == A_FREE_STATE || action == A_DEBUG ||
           action == A_SERIALIZE || action == A_CHECK_OUTPUTS;
}

/* ---- the calls ------------------------------------------------------------------------- */

static void enter(int state) { I.state = state; }

static void model_failed(int ok, int success_state)
{
    I.state = ok ? success_state : ST_ERROR;
}

static void do_setup(void)
{
    int legal = allowed(spec.fmi == 2 ? A_SETUP : A_ENTER_INIT, I.state);
    int expect = legal ? EXPECT_OK : EXPECT_ERROR;
    double start = 0.0, stop = 0.0, tol = 1e-6;
    int stop_defined = chance(0.4), tol_defined = chance(0.5);
    switch (below(10)) {
    case 0: start = NAN; expect = EXPECT_ERROR; break;
    case 1: start = chance(0.5) ? INFINITY : -INFINITY; expect = EXPECT_ERROR; break;
    case 2: start = 0.5 + below(4); break;
    case 3: start = -1.0 - below(3); if (legal) expect = ANY_STATUS; break;
    default: start = 0.0; break;
    }
    if (stop_defined) {
        switch (below(6)) {
        case 0: stop = start - 1.0; if (isfinite(start)) expect = EXPECT_ERROR; break;
        case 1: stop = NAN; expect = EXPECT_ERROR; break;
        case 2: stop = start; break;
        default: stop = start + 0.005 + 0.05 * uniform(); break;
        }
    }
    if (tol_defined && chance(0.3)) {
        tol = chance(0.5) ? NAN : -1.0;
        if (legal && expect == EXPECT_OK) expect = ANY_STATUS;
    }
    if (!legal) expect = EXPECT_ERROR;
    int status;
    if (spec.fmi == 2) {
        status = CALL(f2SetupExperiment(I.c, tol_defined, tol, start, stop_defined, stop));
    } else {
        status = CALL(f3EnterInit(I.c, tol_defined, tol, start, stop_defined, stop));
    }
    int ok = judge(spec.fmi == 2 ? "fmi2SetupExperiment" : "fmi3EnterInitializationMode", status, expect);
    if (ok && legal) {
        I.time = start;
        I.stop = stop_defined ? stop : INFINITY;
        if (spec.fmi == 3) enter(ST_INIT);
    } else if (status == 3 && legal && expect == ANY_STATUS) {
        enter(ST_UNKNOWN);
    }
}

static void do_enter_init(void)
{
    if (spec.fmi == 3) { do_setup(); return; }
    int legal = allowed(A_ENTER_INIT, I.state);
    int status = CALL(f2EnterInit(I.c));
    if (judge("fmi2EnterInitializationMode", status, legal ? EXPECT_OK : EXPECT_ERROR) && legal)
        enter(ST_INIT);
    else if (legal)
        enter(ST_ERROR);
}

static void do_exit_init(void)
{
    int legal = allowed(A_EXIT_INIT, I.state);
    int expect = !legal ? EXPECT_ERROR : I.perturbed ? MAY_FAIL : EXPECT_OK;
    int status = spec.fmi == 2 ? CALL(f2ExitInit(I.c)) : CALL(f3ExitInit(I.c));
    int ok = judge(spec.fmi == 2 ? "fmi2ExitInitializationMode" : "fmi3ExitInitializationMode",
                   status, expect);
    if (legal) model_failed(ok, spec.fmi == 3 && I.event_mode_used ? ST_EVENT : ST_STEP);
}

static void do_enter_event(void)
{
    if (spec.fmi != 3) return;
    int legal = allowed(A_ENTER_EVENT, I.state) && I.event_mode_used;
    int status = CALL(f3EnterEventMode(I.c));
    if (judge("fmi3EnterEventMode", status, legal ? EXPECT_OK : EXPECT_ERROR) && legal)
        enter(ST_EVENT);
}

static void do_enter_step(void)
{
    if (spec.fmi != 3) return;
    int legal = allowed(A_ENTER_STEP, I.state);
    int status = CALL(f3EnterStepMode(I.c));
    if (judge("fmi3EnterStepMode", status, legal ? EXPECT_OK : EXPECT_ERROR) && legal)
        enter(ST_STEP);
}

static void do_update(void)
{
    if (spec.fmi != 3) return;
    int legal = allowed(A_UPDATE, I.state);
    fmi3Boolean a = 1, b = 1, c = 1, d = 1, e = 1;
    fmi3Float64 t = -1;
    int nulls = chance(0.2);
    int status = CALL(f3UpdateDiscreteStates(I.c, nulls ? NULL : &a, nulls ? NULL : &b, &c, &d, &e,
                                             nulls ? NULL : &t));
    int ok = judge("fmi3UpdateDiscreteStates", status,
                   !legal ? EXPECT_ERROR : I.perturbed ? MAY_FAIL : EXPECT_OK);
    if (legal) model_failed(ok, ST_EVENT);
    if (ok && !nulls && b) violation("fmi3UpdateDiscreteStates", "terminateSimulation set");
}

static void check_outputs(const char *after)
{
    if (I.state == ST_UNKNOWN || I.state == ST_INSTANTIATED || I.state == ST_ERROR) return;
    unsigned vrs[512];
    double values[512];
    size_t n = 0;
    for (int i = 0; i < spec.nvars; i++)
        if (spec.vars[i].type == TY_REAL && spec.vars[i].causality == CA_OUTPUT) vrs[n++] = spec.vars[i].vr;
    if (!n) return;
    int status = spec.fmi == 2 ? CALL(f2GetReal(I.c, vrs, n, values))
                               : CALL(f3GetFloat64(I.c, vrs, n, values, n));
    if (!judge(spec.fmi == 2 ? "fmi2GetReal(outputs)" : "fmi3GetFloat64(outputs)", status, EXPECT_OK))
        return;
    for (size_t i = 0; i < n; i++)
        if (!isfinite(values[i])) {
            violation("outputs", "after %s output vr %u = %g is not finite", after, vrs[i], values[i]);
            break;
        }
}

static void do_step(void)
{
    int legal = allowed(A_STEP, I.state);
    double now = I.time, t = now, h = 1e-4 + 0.012 * uniform() * uniform();
    int valid = 1;
    if (isfinite(I.stop) && now + h > I.stop) h = I.stop - now;
    if (isfinite(I.stop) && !(h > 1e-9)) {
        h = 1e-3;                           /* at the stop time: any step is past it */
        valid = 0;
    }
    switch (below(14)) {
    case 0: h = 0.0; valid = 0; break;
    case 1: h = -h; valid = 0; break;
    case 2: h = NAN; valid = 0; break;
    case 3: h = INFINITY; valid = 0; break;
    case 4: t = now + 1.0 + h; valid = 0; if (chance(0.5)) h = 1e12; break;    /* ahead */
    case 5: t = now - 0.5 - h; valid = 0; break;                                /* back */
    case 6: t = NAN; valid = 0; break;
    case 7: t = -INFINITY; valid = 0; break;
    case 8:
        if (isfinite(I.stop)) {             /* past the stop time */
            h = I.stop - now + 1e-3 * fmax(1.0, fabs(I.stop)) + (chance(0.3) ? 1e12 : 0.0);
            valid = 0;
        }
        break;
    default: break;
    }
    int expect = !legal || !valid ? EXPECT_ERROR : I.perturbed ? MAY_FAIL : EXPECT_OK;
    int status, ok;
    if (spec.fmi == 2) {
        status = CALL(f2DoStep(I.c, t, h, chance(0.5)));
        if (status == 2 && legal && valid) { /* Discard: step failed */
            judge("fmi2DoStep", status, expect);
            enter(ST_STEP_FAILED);
            return;
        }
        ok = judge("fmi2DoStep", status, expect);
        if (legal && valid) {
            model_failed(ok, ST_STEP);
            if (ok) I.time = t + h;
        }
    } else {
        fmi3Boolean ev = 7, term = 7, early = 7;
        fmi3Float64 last = NAN;
        int null_out = valid && legal && chance(0.05);
        status = CALL(f3DoStep(I.c, t, h, chance(0.5), null_out ? NULL : &ev, &term, &early, &last));
        if (null_out) expect = EXPECT_ERROR;
        ok = judge("fmi3DoStep", status, expect);
        if (legal && valid && !null_out) {
            model_failed(ok, ST_STEP);
            if (ok) {
                if (early && !I.early_return)
                    violation("fmi3DoStep", "earlyReturn without earlyReturnAllowed");
                if (early ? !(last > t && last < t + h) : last != t + h)
                    violation("fmi3DoStep", "earlyReturn %d, lastSuccessfulTime %.17g for a step "
                              "(%.17g, %.17g]", early, last, t, t + h);
                if (ev && !I.event_mode_used)
                    violation("fmi3DoStep", "eventHandlingNeeded without eventModeUsed");
                if (term) violation("fmi3DoStep", "terminateSimulation set");
                I.time = last;
            }
        }
    }
    if (ok && legal && valid) {
        counts.steps++;
        check_outputs("a step");
    }
}

static void do_terminate(void)
{
    int legal = allowed(A_TERMINATE, I.state);
    int status = spec.fmi == 2 ? CALL(f2Terminate(I.c)) : CALL(f3Terminate(I.c));
    int ok = judge(spec.fmi == 2 ? "fmi2Terminate" : "fmi3Terminate", status,
                   legal ? EXPECT_OK : EXPECT_ERROR);
    if (legal) model_failed(ok, ST_TERMINATED);
}

static void do_reset(void)
{
    int status = spec.fmi == 2 ? CALL(f2Reset(I.c)) : CALL(f3Reset(I.c));
    int ok = judge(spec.fmi == 2 ? "fmi2Reset" : "fmi3Reset", status, EXPECT_OK);
    model_failed(ok, ST_INSTANTIATED);
    if (ok) {
        I.time = 0.0;
        I.stop = INFINITY;
        I.perturbed = 0;
        I.std_error = 0;
    }
}

static void do_debug(void)
{
    const char *cats[] = {"logAll", "logStatusError", "no such category", NULL};
    size_t n = below(4);
    int null_array = n && chance(0.2);
    int status = spec.fmi == 2 ? CALL(f2SetDebugLogging(I.c, chance(0.5), n, null_array ? NULL : cats))
                               : CALL(f3SetDebugLogging(I.c, chance(0.5), n, null_array ? NULL : cats));
    /* an unknown category, or a NULL category in the array: the layer's answer is not checked */
    judge(spec.fmi == 2 ? "fmi2SetDebugLogging" : "fmi3SetDebugLogging", status,
          null_array ? EXPECT_ERROR : n >= 3 ? ANY_STATUS : EXPECT_OK);
}

/* A getter or setter of a random type with random value references and values. */
static void do_get_set(int set)
{
    int type = (int)below(N_TYPES);
    size_t n = below(4);
    unsigned vrs[4];
    double reals[4];
    int ints[4];
    fmi2Boolean bools2[4];
    fmi3Boolean bools3[4];
    const char *strings[4];
    int legal = allowed(set ? A_SET : A_GET, I.state);
    int valid = 1, perturbs = 0, odd = 0;
    for (size_t i = 0; i < n; i++) {
        vrs[i] = random_vr(type, set);
        const Var *v = var_of(vrs[i]);
        if (!v || v->type != type) valid = 0;
        else if (set && !settable_now(v)) valid = 0;
        int ok_value = 1;
        reals[i] = random_real(v && v->type == TY_REAL ? v : NULL, &ok_value);
        if (set && type == TY_REAL && !ok_value) valid = 0;
        if (type == TY_REAL && v && reals[i] != v->start) perturbs = 1;
        ints[i] = random_int(v && v->type == TY_INT ? v : NULL, &ok_value);
        if (set && type == TY_INT && !ok_value) valid = 0;
        if (type == TY_INT && v && ints[i] != (int)v->start) perturbs = 1;
        bools2[i] = chance(0.1) ? 2 : (fmi2Boolean)below(2);
        bools3[i] = below(2);
        if (type == TY_BOOL && bools2[i] == 2 && spec.fmi == 2) odd = 1;
        int odd_string = 0;
        strings[i] = random_string(&odd_string);
        if (type == TY_STRING && set) {
            if (odd_string && !strings[i]) valid = 0;            /* a NULL element */
            else if (odd_string) odd = 1;
            if (!strings[i] && !odd_string) strings[i] = "";     /* replaced below */
            perturbs = 1;
        }
    }
    /* a NULL array with n > 0, or (FMI 3.0) nValues != n */
    int null_vr = n && chance(0.05), null_values = n && chance(0.05);
    size_t n_values = n;
    if (spec.fmi == 3 && chance(0.05)) { n_values = n + 1; valid = 0; }
    if (null_vr || null_values) valid = 0;
    int expect = !legal || !valid ? EXPECT_ERROR : odd ? ANY_STATUS : EXPECT_OK;
    if (!set && legal && valid && I.std_error) expect = ANY_STATUS;  /* values after an error */
    if (!set && legal && valid && I.state == ST_ERROR) expect = ANY_STATUS;
    const unsigned *V = null_vr ? NULL : vrs;
    static const char *const NAMES[2][2][N_TYPES] = {
        {{"fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString"},
         {"fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString"}},
        {{"fmi3GetFloat64", "fmi3GetInt32", "fmi3GetBoolean", "fmi3GetString"},
         {"fmi3SetFloat64", "fmi3SetInt32", "fmi3SetBoolean", "fmi3SetString"}}};
    const char *fname = NAMES[spec.fmi == 3][set][type];
    int status = 0;
    if (spec.fmi == 2) {
        switch (type * 2 + set) {
        case 0: status = CALL(f2GetReal(I.c, V, n, null_values ? NULL : reals)); break;
        case 1: status = CALL(f2SetReal(I.c, V, n, null_values ? NULL : reals)); break;
        case 2: status = CALL(f2GetInteger(I.c, V, n, null_values ? NULL : ints)); break;
        case 3: status = CALL(f2SetInteger(I.c, V, n, null_values ? NULL : ints)); break;
        case 4: status = CALL(f2GetBoolean(I.c, V, n, null_values ? NULL : bools2)); break;
        case 5: status = CALL(f2SetBoolean(I.c, V, n, null_values ? NULL : bools2)); break;
        case 6: status = CALL(f2GetString(I.c, V, n, null_values ? NULL : strings)); break;
        default: status = CALL(f2SetString(I.c, V, n, null_values ? NULL : strings)); break;
        }
    } else {
        switch (type * 2 + set) {
        case 0: status = CALL(f3GetFloat64(I.c, V, n, null_values ? NULL : reals, n_values)); break;
        case 1: status = CALL(f3SetFloat64(I.c, V, n, null_values ? NULL : reals, n_values)); break;
        case 2: status = CALL(f3GetInt32(I.c, V, n, null_values ? NULL : ints, n_values)); break;
        case 3: status = CALL(f3SetInt32(I.c, V, n, null_values ? NULL : ints, n_values)); break;
        case 4: status = CALL(f3GetBoolean(I.c, V, n, null_values ? NULL : bools3, n_values)); break;
        case 5: status = CALL(f3SetBoolean(I.c, V, n, null_values ? NULL : bools3, n_values)); break;
        case 6: status = CALL(f3GetString(I.c, V, n, null_values ? NULL : strings, n_values)); break;
        default: status = CALL(f3SetString(I.c, V, n, null_values ? NULL : strings, n_values)); break;
        }
    }
    int ok = judge(fname, status, expect);
    if (ok && set && n && valid) I.perturbed |= perturbs;
    if (ok && !set && valid && type == TY_STRING)
        for (size_t i = 0; i < n; i++)
            if (!strings[i]) violation(fname, "a NULL string for vr %u", vrs[i]);
    if (status == 3 && expect == ANY_STATUS && !I.std_error) enter(ST_UNKNOWN);
    if (status == 3 && expect == ANY_STATUS && set) enter(ST_UNKNOWN);
}

/* ---- FMU states ------------------------------------------------------------------------ */

static Saved *saved_of(void *p)
{
    for (int i = 0; i < I.nsaved; i++)
        if (I.saved[i].ptr == p) return &I.saved[i];
    return NULL;
}

static void forget_saved(void *p)
{
    for (int i = 0; i < I.nsaved; i++)
        if (I.saved[i].ptr == p) {
            I.saved[i] = I.saved[--I.nsaved];
            break;
        }
    if (I.nfreed < 8) I.freed[I.nfreed++] = p;
    else I.freed[below(8)] = p;
}

static void record(void *p)
{
    Saved *s = saved_of(p);
    if (!s) {
        if (I.nsaved == MAX_SAVED) return;       /* never: the caller keeps room */
        s = &I.saved[I.nsaved++];
        s->ptr = p;
        for (int i = 0; i < I.nfreed; i++)       /* a new state at a freed state's address */
            if (I.freed[i] == p) I.freed[i] = I.freed[--I.nfreed];
    }
    s->state = I.state;
    s->time = I.time;
    s->stop = I.stop;
    s->perturbed = I.perturbed;
}

/* a pointer that is not a state of this instance: made up, a freed one or a local */
static void *foreign_state(void)
{
    static char local[64];
    if (I.nfreed && chance(0.5)) {
        void *p = I.freed[below(I.nfreed)];
        if (!saved_of(p)) return p;
    }
    return chance(0.5) ? (void *)local : (void *)(uintptr_t)0x1000;
}

static int get_state(void **p) { return spec.fmi == 2 ? CALL(f2GetFMUstate(I.c, p)) : CALL(f3GetFMUState(I.c, p)); }
static int set_state(void *p) { return spec.fmi == 2 ? CALL(f2SetFMUstate(I.c, p)) : CALL(f3SetFMUState(I.c, p)); }
static int free_state(void **p) { return spec.fmi == 2 ? CALL(f2FreeFMUstate(I.c, p)) : CALL(f3FreeFMUState(I.c, p)); }
#define SNAME(x) (spec.fmi == 2 ? "fmi2" x "FMUstate" : "fmi3" x "FMUState")

static void do_get_state(void)
{
    if (I.state == ST_UNKNOWN) return;
    unsigned r = below(10);
    if (r == 0) {                                        /* NULL */
        judge(SNAME("Get"), get_state(NULL), EXPECT_ERROR);
    } else if (r == 1) {                                 /* *state not one of ours */
        void *p = foreign_state();
        judge(SNAME("Get"), get_state(&p), EXPECT_ERROR);
    } else if (r <= 3 && I.nsaved) {                     /* overwrite a state */
        Saved *s = &I.saved[below(I.nsaved)];
        void *p = s->ptr;
        int ok = judge(SNAME("Get"), get_state(&p), I.std_error ? ANY_STATUS : EXPECT_OK);
        if (ok && p != s->ptr) violation(SNAME("Get"), "an overwritten state moved");
        if (ok) record(s->ptr);
    } else if (I.nsaved < MAX_SAVED) {
        void *p = NULL;
        int ok = judge(SNAME("Get"), get_state(&p), I.std_error ? ANY_STATUS : EXPECT_OK);
        if (ok && !p) violation(SNAME("Get"), "OK but no state");
        if (ok && p) record(p);
    }
}

static void do_set_state(void)
{
    if (I.state == ST_UNKNOWN) return;
    if (!I.nsaved || chance(0.2)) {
        void *p = chance(0.3) ? NULL : foreign_state();
        judge(SNAME("Set"), set_state(p), EXPECT_ERROR);
        return;
    }
    Saved s = I.saved[below(I.nsaved)];
    int ok = judge(SNAME("Set"), set_state(s.ptr), EXPECT_OK);
    if (ok) {
        I.state = s.state;
        I.time = s.time;
        I.stop = s.stop;
        I.perturbed = s.perturbed;
        I.std_error = s.state == ST_ERROR;
    } else {
        I.state = ST_ERROR;
    }
}

static void do_free_state(void)
{
    if (I.state == ST_UNKNOWN) return;
    unsigned r = below(6);
    if (r == 0) {                                        /* NULL, and a pointer to NULL */
        judge(SNAME("Free"), free_state(NULL), EXPECT_OK);
        void *p = NULL;
        judge(SNAME("Free"), free_state(&p), EXPECT_OK);
    } else if (r == 1 || !I.nsaved) {
        void *p = foreign_state(), *was = p;
        judge(SNAME("Free"), free_state(&p), EXPECT_ERROR);
        if (p != was) violation(SNAME("Free"), "a refused free changed the pointer");
    } else {
        void *p = I.saved[below(I.nsaved)].ptr, *was = p;
        if (judge(SNAME("Free"), free_state(&p), EXPECT_OK)) {
            if (p) violation(SNAME("Free"), "the freed pointer was not set to NULL");
            forget_saved(was);
        }
    }
}

static void do_serialize(void)
{
    if (I.state == ST_UNKNOWN) return;
    const char *nsize = spec.fmi == 2 ? "fmi2SerializedFMUstateSize" : "fmi3SerializedFMUStateSize";
    const char *nser = spec.fmi == 2 ? "fmi2SerializeFMUstate" : "fmi3SerializeFMUState";
    const char *ndes = spec.fmi == 2 ? "fmi2DeSerializeFMUstate" : "fmi3DeserializeFMUState";
    size_t size = 0;
    if (!spec.serialize || !I.nsaved) {
        /* not offered (canSerializeFMUstate false), or no state: never OK */
        void *p = I.nsaved && !chance(0.3) ? I.saved[0].ptr : foreign_state();
        int status = spec.fmi == 2 ? CALL(f2SerializedSize(I.c, p, &size))
                                   : CALL(f3SerializedSize(I.c, p, &size));
        judge(nsize, status, EXPECT_ERROR);
        unsigned char buf[64] = {0};
        void *out = NULL;
        status = spec.fmi == 2 ? CALL(f2DeSerialize(I.c, (const fmi2Byte *)buf, sizeof buf, &out))
                               : CALL(f3Deserialize(I.c, buf, sizeof buf, &out));
        judge(ndes, status, EXPECT_ERROR);
        return;
    }
    Saved s = I.saved[below(I.nsaved)];
    int null_size = chance(0.1);
    int status = spec.fmi == 2 ? CALL(f2SerializedSize(I.c, s.ptr, null_size ? NULL : &size))
                               : CALL(f3SerializedSize(I.c, s.ptr, null_size ? NULL : &size));
    if (!judge(nsize, status, null_size ? EXPECT_ERROR : I.std_error ? ANY_STATUS : EXPECT_OK) ||
        null_size)
        return;
    if (size == 0 || size > (1u << 28)) {
        violation(nsize, "size %zu", size);
        return;
    }
    unsigned char *buf = malloc(size + 16);
    if (!buf) return;
    unsigned r = below(8);
    if (r == 0) {                                        /* a buffer too small */
        status = spec.fmi == 2 ? CALL(f2Serialize(I.c, s.ptr, (fmi2Byte *)buf, size - 1))
                               : CALL(f3Serialize(I.c, s.ptr, buf, size - 1));
        judge(nser, status, EXPECT_ERROR);
        free(buf);
        return;
    }
    status = spec.fmi == 2 ? CALL(f2Serialize(I.c, s.ptr, (fmi2Byte *)buf, size))
                           : CALL(f3Serialize(I.c, s.ptr, buf, size));
    if (!judge(nser, status, I.std_error ? ANY_STATUS : EXPECT_OK)) { free(buf); return; }
    size_t n = size;
    int expect = I.std_error ? ANY_STATUS : EXPECT_OK;
    if (r == 1) { n = size / 2; expect = EXPECT_ERROR; }                       /* truncated */
    else if (r == 2) { for (size_t i = 0; i < size; i++) buf[i] = (unsigned char)next64(); expect = EXPECT_ERROR; }
    else if (r == 3) { n = 0; expect = EXPECT_ERROR; }
    void *out = NULL;
    /* always a new state: FMI says nothing of deserialising into an existing one */
    if (I.nsaved == MAX_SAVED) { free(buf); return; }
    status = spec.fmi == 2 ? CALL(f2DeSerialize(I.c, (const fmi2Byte *)buf, n, &out))
                           : CALL(f3Deserialize(I.c, buf, n, &out));
    free(buf);
    if (judge(ndes, status, expect) && expect != EXPECT_ERROR) {
        if (!out) { violation(ndes, "OK but no state"); return; }
        Saved *d = saved_of(out);
        if (!d) { record(out); d = saved_of(out); }
        if (d) { Saved keep = s; keep.ptr = out; *d = keep; }
    }
}

/* functions this FMU does not offer, and calls of types it has no variable of */
static void do_unsupported(void)
{
    int status;
    unsigned vr = spec.vars[0].vr;
    double x = 0, dx = 1;
    if (spec.fmi == 2) {
        switch (below(5)) {
        case 0: status = CALL(f2CancelStep(I.c)); judge("fmi2CancelStep", status, EXPECT_ERROR); break;
        case 1: { fmi2Status s; status = CALL(f2GetStatus(I.c, fmi2DoStepStatus, &s));
                  judge("fmi2GetStatus", status, EXPECT_ERROR); break; }
        case 2: status = CALL(f2GetRealStatus(I.c, fmi2LastSuccessfulTime, &x));
                judge("fmi2GetRealStatus", status, EXPECT_ERROR); break;
        case 3: status = CALL(f2GetDirectionalDerivative(I.c, &vr, 1, &vr, 1, &dx, &x));
                judge("fmi2GetDirectionalDerivative", status, EXPECT_ERROR); break;
        default: { fmi2Integer order = 1;
                   status = CALL(f2SetRealInputDerivatives(I.c, &vr, 1, &order, &dx));
                   judge("fmi2SetRealInputDerivatives", status, EXPECT_ERROR); break; }
        }
    } else {
        float f = 0;
        uint64_t u = 5;
        fmi3Clock clock = 0;
        switch (below(4)) {
        case 0: status = CALL(f3GetFloat32(I.c, &vr, 1, &f, 1));
                judge("fmi3GetFloat32", status, allowed(A_GET, I.state) ? EXPECT_ERROR : EXPECT_ERROR); break;
        case 1: status = CALL(f3SetUInt64(I.c, &vr, 1, &u, 1)); judge("fmi3SetUInt64", status, EXPECT_ERROR); break;
        case 2: status = CALL(f3GetClock(I.c, &vr, 1, &clock)); judge("fmi3GetClock", status, EXPECT_ERROR); break;
        default: status = CALL(f3GetDirectionalDerivative(I.c, &vr, 1, &vr, 1, &dx, 1, &x, 1));
                 judge("fmi3GetDirectionalDerivative", status, EXPECT_ERROR); break;
        }
    }
}

/* a function called with a NULL instance: Error (or nothing, for a void function) */
static void do_null_instance(void)
{
    void *saved = I.c;
    I.c = NULL;
    double x[1];
    unsigned vr = spec.vars[0].vr;
    int status;
    const char *fname;
    switch (below(5)) {
    case 0: fname = "DoStep(NULL)";
        if (spec.fmi == 2) status = CALL(f2DoStep(NULL, 0, 1e-3, 0));
        else { fmi3Boolean a, b, c; fmi3Float64 t; status = CALL(f3DoStep(NULL, 0, 1e-3, 0, &a, &b, &c, &t)); }
        break;
    case 1: fname = "GetReal(NULL)";
        status = spec.fmi == 2 ? CALL(f2GetReal(NULL, &vr, 1, x)) : CALL(f3GetFloat64(NULL, &vr, 1, x, 1));
        break;
    case 2: fname = "Reset(NULL)"; status = spec.fmi == 2 ? CALL(f2Reset(NULL)) : CALL(f3Reset(NULL)); break;
    case 3: fname = "Terminate(NULL)";
        status = spec.fmi == 2 ? CALL(f2Terminate(NULL)) : CALL(f3Terminate(NULL));
        break;
    default: fname = "FreeInstance(NULL)";
        if (spec.fmi == 2) f2FreeInstance(NULL); else f3FreeInstance(NULL);
        counts.calls++;                   /* a void function: only its survival is checked */
        I.c = saved;
        return;
    }
    judge(fname, status, EXPECT_ERROR);
    I.c = saved;
}

/* ---- instantiation --------------------------------------------------------------------- */

static char resource_uri[9000], resource_path[9000];

static void make_locations(void)
{
    /* FMI 2.0: a file URI, percent-encoded; FMI 3.0: the native path with a trailing slash */
    char *o = resource_uri;
    o += sprintf(o, "file://");
    for (const char *s = spec.dir; *s && o < resource_uri + sizeof resource_uri - 20; s++) {
        unsigned char c = (unsigned char)*s;
        if ((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
            strchr("/-._~", c))
            *o++ = (char)c;
        else
            o += sprintf(o, "%%%02X", c);
    }
    sprintf(o, "/resources");
    snprintf(resource_path, sizeof resource_path, "%s/resources/", spec.dir);
}

/* Returns 1 with I.c set, or 0 (the sequence has no instance). */
static int instantiate(void)
{
    static fmi2CallbackFunctions callbacks = {logger2, calloc, free, NULL, NULL};
    const char *name = "fuzz", *token = spec.token;
    const char *loc = spec.fmi == 2 ? resource_uri : resource_path;
    int expect_null = 0, unknown = 0, kind = 0;
    fmi2CallbackFunctions *cb = &callbacks;
    unsigned r = below(40);
    switch (r) {
    case 0: name = NULL; expect_null = 1; break;
    case 1: name = ""; expect_null = 1; break;
    case 2: token = "{00000000-0000-0000-0000-000000000000}"; expect_null = 1; break;
    case 3: token = NULL; expect_null = 1; break;
    /* a resource location the FMU cannot use: NULL if it needs its resources (the Python
     * FMUs), any answer if not (the portable ones) */
    case 4: loc = NULL; expect_null = spec.resources; unknown = 1; break;
    case 5: loc = "relative/resources"; expect_null = spec.resources; unknown = 1; break;
    case 6: loc = spec.fmi == 2 ? "file://otherhost/tmp/resources" : "/nonexistent/resources/";
            expect_null = spec.resources; unknown = 1; break;
    case 7: loc = spec.fmi == 2 ? "file:///tmp/%zz/resources" : "/tmp/";
            expect_null = spec.resources; unknown = 1; break;
    case 8: kind = 1; expect_null = 1; break;            /* Model Exchange */
    case 9: kind = 2; expect_null = 1; break;            /* FMI 3.0: required intermediate variables */
    case 10: cb = NULL; unknown = 1; break;              /* FMI 2.0: no callbacks (the layer copes) */
    default: break;
    }
    I.event_mode_used = spec.fmi == 3 && spec.eventmode && chance(0.5);
    I.early_return = spec.fmi == 3 && chance(0.5);
    if (kind == 2 && spec.fmi == 2) kind = 0, expect_null = 0;
    int has_logger = spec.fmi == 2 ? cb != NULL : !chance(0.05);
    void *c;
    const char *fname = spec.fmi == 2 ? "fmi2Instantiate" : "fmi3InstantiateCoSimulation";
    before_call();
    alarm(call_timeout * 2);                             /* the first one may start Python */
    if (spec.fmi == 2) {
        c = f2Instantiate(name, kind == 1 ? fmi2ModelExchange : fmi2CoSimulation, token, loc, cb,
                          chance(0.5), chance(0.3));
    } else if (kind == 1) {
        fname = "fmi3InstantiateModelExchange";
        c = f3InstantiateME(name, token, loc, 0, 0, NULL, logger3);
    } else {
        fmi3ValueReference req[1] = {spec.vars[0].vr};
        c = f3Instantiate(name, token, loc, chance(0.5), chance(0.3), I.event_mode_used,
                          I.early_return, req, kind == 2 ? 1 : 0, NULL,
                          has_logger ? logger3 : NULL, NULL);
    }
    counts.calls++;
    if (trace) printf("  %s -> %p (expected %s)\n", fname, c, expect_null ? "NULL" : unknown ? "any" : "an instance");
    if (expect_null && c) {
        violation(fname, "an instance for bad arguments (case %u)", r);
        if (spec.fmi == 2) f2FreeInstance(c); else f3FreeInstance(c);
        return 0;
    }
    if (!c) {
        counts.null_instances++;
        if (!expect_null && !unknown) violation(fname, "NULL for valid arguments");
        return 0;
    }
    I.c = c;
    I.has_logger = has_logger;
    return 1;
}

/* ---- a sequence ------------------------------------------------------------------------ */

static int pick_action(void)
{
    /* weights: the state machine's moves often, the rest enough to be seen */
    static const int W[N_ACTIONS] = {
        [A_SETUP] = 4, [A_ENTER_INIT] = 6, [A_EXIT_INIT] = 6, [A_ENTER_EVENT] = 3,
        [A_ENTER_STEP] = 4, [A_UPDATE] = 3, [A_STEP] = 14, [A_TERMINATE] = 2, [A_RESET] = 2,
        [A_GET] = 8, [A_SET] = 8, [A_GET_STATE] = 3, [A_SET_STATE] = 3, [A_FREE_STATE] = 2,
        [A_SERIALIZE] = 2, [A_DEBUG] = 1, [A_UNSUPPORTED] = 2, [A_NULL_INSTANCE] = 1,
        [A_CHECK_OUTPUTS] = 2};
    int total = 0;
    for (int a = 0; a < N_ACTIONS; a++) total += W[a];
    /* half the time the state machine's next move, so sequences get deep into stepping */
    if (chance(0.45) && !(I.strict && I.std_error)) {
        switch (I.state) {
        case ST_INSTANTIATED: return spec.fmi == 2 && chance(0.5) ? A_SETUP : A_ENTER_INIT;
        case ST_INIT: return chance(0.7) ? A_EXIT_INIT : A_SET;
        case ST_EVENT: return chance(0.6) ? A_ENTER_STEP : A_UPDATE;
        case ST_STEP: return chance(0.85) ? A_STEP : A_GET;
        default: break;
        }
    }
    for (int tries = 0; tries < 50; tries++) {
        int x = (int)below((unsigned)total), a = 0;
        while (x >= W[a]) x -= W[a++];
        /* lean towards legal moves, so sequences get deep into stepping */
        if (allowed(a, I.state) == 0 && chance(0.6)) continue;
        if (I.strict && I.std_error && !allowed_after_error(a)) continue;
        if (I.state == ST_UNKNOWN && a != A_RESET) continue;
        return a;
    }
    return A_RESET;
}

static void run_sequence(long k)
{
    cur_seq = k;
    cur_call = 0;
    rng = base_seed * 0x100000001B3ull ^ (uint64_t)k * 0x9E3779B97F4A7C15ull;
    next64();
    memset(&I, 0, sizeof I);
    I.stop = INFINITY;
    I.strict = chance(0.5);
    counts.sequences++;
    counts.strict_sequences += I.strict;
    if (trace) printf("sequence %ld (%s)\n", k, I.strict ? "strict" : "lenient");
    if (!instantiate()) return;
    int ncalls = 1 + (int)below((unsigned)max_calls);
    for (int i = 0; i < ncalls; i++) {
        int a = pick_action();
        if (trace) printf(" [%s t=%.6g%s] action %d\n", STATE_NAMES[I.state], I.time,
                          I.std_error ? " after-error" : "", a);
        switch (a) {
        case A_SETUP: if (spec.fmi == 2) do_setup(); else do_enter_init(); break;
        case A_ENTER_INIT: do_enter_init(); break;
        case A_EXIT_INIT: do_exit_init(); break;
        case A_ENTER_EVENT: do_enter_event(); break;
        case A_ENTER_STEP: do_enter_step(); break;
        case A_UPDATE: do_update(); break;
        case A_STEP: do_step(); break;
        case A_TERMINATE: do_terminate(); break;
        case A_RESET: do_reset(); break;
        case A_GET: do_get_set(0); break;
        case A_SET: do_get_set(1); break;
        case A_GET_STATE: do_get_state(); break;
        case A_SET_STATE: do_set_state(); break;
        case A_FREE_STATE: do_free_state(); break;
        case A_SERIALIZE: do_serialize(); break;
        case A_DEBUG: do_debug(); break;
        case A_UNSUPPORTED: do_unsupported(); break;
        case A_NULL_INSTANCE: do_null_instance(); break;
        default: check_outputs("a check"); break;
        }
    }
    /* free in any state; the states it made go with it (half the time freed first) */
    if (chance(0.5))
        while (I.nsaved) {
            void *p = I.saved[0].ptr;
            judge(SNAME("Free"), free_state(&p), EXPECT_OK);
            forget_saved(I.saved[0].ptr);
        }
    before_call();
    if (spec.fmi == 2) f2FreeInstance(I.c); else f3FreeInstance(I.c);
    counts.calls++;
    I.c = NULL;
}

/* ---- batches in children --------------------------------------------------------------- */

static void run_child(long first, long end, int fd)
{
    progress_fd = fd;
    memset(&counts, 0, sizeof counts);
    before_call();
    alarm(call_timeout * 2);
    if (!load_library()) _exit(3);
    make_locations();
    for (long k = first; k < end; k++) {
        run_sequence(k);
        counts.done = k + 1;
        if (write(fd, &counts, sizeof counts) != (ssize_t)sizeof counts) _exit(4);
    }
    alarm(0);
    fflush(stdout);
    _exit(0);
}

static void add(Counts *total, const Counts *c)
{
    total->sequences += c->sequences; total->calls += c->calls; total->ok += c->ok;
    total->warnings += c->warnings; total->refusals += c->refusals;
    total->model_errors += c->model_errors; total->unknown += c->unknown;
    total->null_instances += c->null_instances; total->strict_sequences += c->strict_sequences;
    total->steps += c->steps; total->violations += c->violations;
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        fprintf(stderr, "usage: fuzz_fmi SPEC [--seed S] [--first K] [--sequences N] [--calls C] "
                        "[--batch B] [--call-timeout S] [--trace]\n");
        return 2;
    }
    long first = 0, nseq = 100, batch = 0;
    base_seed = 1;
    for (int i = 2; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : "0";
        if (!strcmp(a, "--trace")) { trace = 1; continue; }
        if (!strcmp(a, "--seed")) base_seed = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--first")) first = atol(v);
        else if (!strcmp(a, "--sequences")) nseq = atol(v);
        else if (!strcmp(a, "--calls")) max_calls = atoi(v);
        else if (!strcmp(a, "--batch")) batch = atol(v);
        else if (!strcmp(a, "--call-timeout")) call_timeout = (unsigned)atoi(v);
        else { fprintf(stderr, "fuzz: unknown option %s\n", a); return 2; }
        i++;
    }
    if (!read_spec(argv[1])) {
        fprintf(stderr, "fuzz: cannot read the spec %s\n", argv[1]);
        return 2;
    }
    if (max_calls < 1) max_calls = 1;
    setvbuf(stdout, NULL, _IOLBF, 0);
    Counts total = {0};
    long crashes = 0, hangs = 0, end = first + nseq;
    for (long k = first; k < end;) {
        long stop = batch > 0 && k + batch < end ? k + batch : end;
        int fds[2];
        if (pipe(fds)) { perror("pipe"); return 2; }
        fflush(stdout);
        pid_t pid = fork();
        if (pid < 0) { perror("fork"); return 2; }
        if (pid == 0) {
            close(fds[0]);
            run_child(k, stop, fds[1]);
        }
        close(fds[1]);
        Counts last = {0}, c;
        last.done = k;
        ssize_t got;
        while ((got = read(fds[0], &c, sizeof c)) == (ssize_t)sizeof c) last = c;
        close(fds[0]);
        int wstatus = 0;
        while (waitpid(pid, &wstatus, 0) < 0 && errno == EINTR) {}
        add(&total, &last);
        if (WIFEXITED(wstatus) && WEXITSTATUS(wstatus) == 0) {
            k = stop;
            continue;
        }
        long at = last.done;                 /* the sequence that did not finish */
        if (WIFSIGNALED(wstatus) && WTERMSIG(wstatus) == SIGALRM) {
            hangs++;
            printf("HANG seed=%llu seq=%ld: a call took more than %u s (replay: --seed %llu "
                   "--first %ld --sequences 1 --trace)\n", (unsigned long long)base_seed, at,
                   call_timeout, (unsigned long long)base_seed, at);
        } else if (WIFSIGNALED(wstatus)) {
            crashes++;
            printf("CRASH seed=%llu seq=%ld: signal %d (%s) (replay: --seed %llu --first %ld "
                   "--sequences 1 --trace)\n", (unsigned long long)base_seed, at,
                   WTERMSIG(wstatus), strsignal(WTERMSIG(wstatus)), (unsigned long long)base_seed, at);
        } else {
            crashes++;
            printf("CRASH seed=%llu seq=%ld: exit %d (replay: --seed %llu --first %ld "
                   "--sequences 1 --trace)\n", (unsigned long long)base_seed, at,
                   WEXITSTATUS(wstatus), (unsigned long long)base_seed, at);
            if (WEXITSTATUS(wstatus) == 3 && at == k) { total.sequences += end - k; break; }
        }
        total.sequences++;                   /* the sequence that crashed counts */
        k = at + 1;
    }
    printf("fuzz: fmi=%d model=%s seed=%llu sequences=%ld strict=%ld calls=%ld ok=%ld "
           "warnings=%ld refusals=%ld model_errors=%ld unknown=%ld null_instances=%ld steps=%ld "
           "violations=%ld crashes=%ld hangs=%ld\n", spec.fmi, spec.id,
           (unsigned long long)base_seed, total.sequences, total.strict_sequences, total.calls,
           total.ok, total.warnings, total.refusals, total.model_errors, total.unknown,
           total.null_instances, total.steps, total.violations, crashes, hangs);
    return total.violations || crashes || hangs ? 1 : 0;
}
