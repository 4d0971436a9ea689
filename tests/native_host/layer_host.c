/* layer_host.c: a C host that tests an FMU's native library the way integrators break it.
 *
 * It uses the FMI 2.0 Co-Simulation API only: it dlopens <dir>/binaries/linux64/<id>.so
 * of an extracted FMU and calls the fmi2 functions, so it tests whatever implementation is
 * behind them. It starts no Python of its own (except in mode private-python). Run by
 * tests/test_native_layer.py, which reads the value references from modelDescription.xml.
 *
 * An FMU is given on the command line as four arguments, a SPEC:
 *     DIR MODEL_IDENTIFIER GUID VR      (VR: a Real variable to read after the steps)
 *
 * Modes (stdout: one line per event; the verdict is the exit code):
 *
 *   threads DEADLINE_S SPEC SPEC
 *       Two threads, released together by a pthread barrier, each instantiate one FMU
 *       (the two SPECs may name two different FMUs, or the same one: then it is one binary
 *       instantiated twice at once, the first load in the process), then set up, enter
 *       and exit initialisation, do a few steps, read VR, free. The binaries are loaded by
 *       the main thread before the threads start. A thread still busy after DEADLINE_S
 *       seconds is a hang: its stage is printed and the program exits 124.
 *
 *   private-python SPEC
 *       The host starts Python itself, privately, as an application embedding Python
 *       does: dlopen(libpython, RTLD_NOW | RTLD_LOCAL) (the libpython= line of the FMU's
 *       resources/fwmav_python.cfg; its executable= line is the program name, so that
 *       the interpreter finds the packages the FMU needs), Py_InitializeEx(0),
 *       PyEval_SaveThread(), all through dlsym'd pointers. Then the FMU is loaded and run
 *       as in mode run.
 *
 *   run [--null-ok] [--plain-path] [--steps N] SPEC
 *       Instantiate with fmuResourceLocation = the file:// URI of DIR/resources, percent-
 *       encoded as RFC 3986 requires (--plain-path: the path DIR/resources itself, not a
 *       URI), then set up, initialise, N steps (default 5) of 1 ms, read VR, terminate,
 *       free, unload. Prints "instance: NULL" or "instance: ok", and "loglines: <count of
 *       logger calls>". --null-ok: a NULL instance is not a failure (the host goes on).
 *
 *   illegal CASE SPEC [KEY=VR ...]
 *       One illegal call on a fresh instance (cases below, see CASES). Each must return
 *       fmi2Error and log at least one line, during the call, naming the function; where
 *       the standard allows a call after the refusal (fmi2Get* in the error state), the
 *       variable the refused call would have changed must still hold the FMU's own value.
 *       KEYs: vx, psi (Real outputs), mass (a fixed Real parameter), steps_per_beat (a
 *       fixed Integer parameter), vr (the variable of a null-* case).
 *
 *   reload CYCLES [--keep-loaded] SPEC
 *       CYCLES times: dlopen, instantiate, initialise, 5 steps, terminate, free, dlclose
 *       (--keep-loaded: the binary is loaded once, only the instance comes and goes).
 *       Prints "rss cycle=<k> kB=<VmRSS>" after cycle 1 and every tenth cycle.
 *
 * Exit codes: 0 all as expected; 1 the layer answered wrongly (a FAIL line says how);
 * 2 usage or host set-up error; 3 cannot load the binary or a symbol; 5 fmi2Instantiate
 * returned NULL where an instance was expected; 124 a thread hung (mode threads). A
 * crash of the layer shows as the signal that ended the process.
 *
 * Build: cc -std=c11 -Wall -Wextra -O2 -I<fmpy>/c-code -o layer_host layer_host.c -ldl -lpthread
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "fmi2Functions.h"

#define STEP 1e-3

/* ---- one FMU binary -------------------------------------------------------------------- */

typedef struct {
    char dir[PATH_MAX], id[256], guid[256];
    fmi2ValueReference vr; /* a Real variable read after the steps */
    void *lib;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2DoStepTYPE *do_step;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2GetIntegerTYPE *get_integer;
    fmi2SetIntegerTYPE *set_integer;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2GetStringTYPE *get_string;
    fmi2SetStringTYPE *set_string;
} Fmu;

static int parse_spec(char **argv, Fmu *f)
{
    memset(f, 0, sizeof *f);
    if (!realpath(argv[0], f->dir)) {
        fprintf(stderr, "host: %s: %s\n", argv[0], strerror(errno));
        return 0;
    }
    snprintf(f->id, sizeof f->id, "%s", argv[1]);
    snprintf(f->guid, sizeof f->guid, "%s", argv[2]);
    f->vr = (fmi2ValueReference)strtoul(argv[3], NULL, 10);
    return 1;
}

static int load_fmu(Fmu *f)
{
    char path[PATH_MAX + 300];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", f->dir, f->id);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        printf("host: cannot load %s: %s\n", path, dlerror());
        return 0;
    }
    void *sym;
#define NEED(field, name)                                                                     \
    if (!(sym = dlsym(f->lib, name))) {                                                      \
        printf("host: %s lacks %s\n", path, name);                                           \
        return 0;                                                                            \
    }                                                                                        \
    memcpy(&f->field, &sym, sizeof sym);
    NEED(instantiate, "fmi2Instantiate")
    NEED(free_instance, "fmi2FreeInstance")
    NEED(setup, "fmi2SetupExperiment")
    NEED(enter_init, "fmi2EnterInitializationMode")
    NEED(exit_init, "fmi2ExitInitializationMode")
    NEED(terminate, "fmi2Terminate")
    NEED(do_step, "fmi2DoStep")
    NEED(get_real, "fmi2GetReal")
    NEED(set_real, "fmi2SetReal")
    NEED(get_integer, "fmi2GetInteger")
    NEED(set_integer, "fmi2SetInteger")
    NEED(get_boolean, "fmi2GetBoolean")
    NEED(set_boolean, "fmi2SetBoolean")
    NEED(get_string, "fmi2GetString")
    NEED(set_string, "fmi2SetString")
#undef NEED
    return 1;
}

static void unload_fmu(Fmu *f)
{
    if (f->lib) dlclose(f->lib);
    f->lib = NULL;
}

/* "file://" + the absolute path of DIR/resources, percent-encoded as RFC 3986 requires in a
 * path: unreserved characters, sub-delims, ':', '@' and '/' as they are, every other byte as
 * %XX (so ' ' is %20, '%' is %25, while ''' and ';' stay, as a URI library leaves them). */
static void resource_uri(const char *dir, char *out, size_t n)
{
    static const char keep[] = "-._~!$&'()*+,;=:@/";
    char path[PATH_MAX + 16];
    snprintf(path, sizeof path, "%s/resources", dir);
    size_t j = (size_t)snprintf(out, n, "file://");
    for (const unsigned char *s = (const unsigned char *)path; *s && j + 4 < n; s++) {
        if ((*s >= 'a' && *s <= 'z') || (*s >= 'A' && *s <= 'Z') || (*s >= '0' && *s <= '9') ||
            strchr(keep, *s))
            out[j++] = (char)*s;
        else
            j += (size_t)snprintf(out + j, n - j, "%%%02X", *s);
    }
    out[j] = 0;
}

/* ---- the logger: every line printed and kept, so a case can ask what was logged --------- */

#define MAX_LOGS 512
static pthread_mutex_t log_lock = PTHREAD_MUTEX_INITIALIZER;
static char *logs[MAX_LOGS];
static atomic_int n_logs;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    char text[8192];
    va_list ap;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message ? message : "(null)", ap);
    va_end(ap);
    pthread_mutex_lock(&log_lock);
    int k = atomic_fetch_add(&n_logs, 1);
    if (k < MAX_LOGS) logs[k] = strdup(text);
    printf("log [%s] status=%d category=%s: %s\n", name ? name : "(null)", (int)status,
           category ? category : "(null)", text);
    pthread_mutex_unlock(&log_lock);
}

static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

/* Has a line logged since mark contained needle? */
static int logged_since(int mark, const char *needle)
{
    int found = 0;
    pthread_mutex_lock(&log_lock);
    int n = atomic_load(&n_logs);
    for (int k = mark; k < n && k < MAX_LOGS; k++)
        if (logs[k] && strstr(logs[k], needle)) found = 1;
    pthread_mutex_unlock(&log_lock);
    return found;
}

/* ---- legal sequences ------------------------------------------------------------------ */

static fmi2Component instantiate(Fmu *f, const char *name, const char *location)
{
    char uri[3 * PATH_MAX + 32];
    if (!location) {
        resource_uri(f->dir, uri, sizeof uri);
        location = uri;
    }
    return f->instantiate(name, fmi2CoSimulation, f->guid, location, &callbacks, fmi2False,
                          fmi2False);
}

static int ok(fmi2Status s, const char *what)
{
    if (s == fmi2OK || s == fmi2Warning) return 1;
    printf("host: %s returned status %d\n", what, (int)s);
    return 0;
}

/* setup, initialisation, steps from t = 0, read f->vr */
static int fly(Fmu *f, fmi2Component c, int steps, double *value)
{
    if (!ok(f->setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment") ||
        !ok(f->enter_init(c), "fmi2EnterInitializationMode") ||
        !ok(f->exit_init(c), "fmi2ExitInitializationMode"))
        return 0;
    for (int k = 0; k < steps; k++)
        if (!ok(f->do_step(c, k * STEP, STEP, fmi2True), "fmi2DoStep")) return 0;
    return ok(f->get_real(c, &f->vr, 1, value), "fmi2GetReal");
}

/* ---- mode threads ----------------------------------------------------------------------- */

typedef struct {
    Fmu *fmu;
    int index;
    _Atomic(const char *) stage;
    int result; /* 0 ok, else an exit code */
    double value;
} Worker;

static pthread_barrier_t barrier;

static void *worker_main(void *arg)
{
    Worker *w = arg;
    char name[32];
    snprintf(name, sizeof name, "thread%d", w->index);
    atomic_store(&w->stage, "waiting at the barrier");
    pthread_barrier_wait(&barrier);
    atomic_store(&w->stage, "fmi2Instantiate");
    fmi2Component c = instantiate(w->fmu, name, NULL);
    if (!c) {
        printf("host: %s: fmi2Instantiate returned NULL\n", name);
        w->result = 5;
        atomic_store(&w->stage, "done");
        return NULL;
    }
    atomic_store(&w->stage, "setup, initialisation, steps, fmi2GetReal");
    w->result = fly(w->fmu, c, 5, &w->value) ? 0 : 1;
    atomic_store(&w->stage, "fmi2Terminate");
    if (w->result == 0 && !ok(w->fmu->terminate(c), "fmi2Terminate")) w->result = 1;
    atomic_store(&w->stage, "fmi2FreeInstance");
    w->fmu->free_instance(c);
    atomic_store(&w->stage, "done");
    return NULL;
}

static int mode_threads(int argc, char **argv)
{
    if (argc != 9) return 2;
    int deadline = atoi(argv[0]);
    Fmu fmus[2];
    Worker workers[2];
    pthread_t threads[2];
    for (int i = 0; i < 2; i++) {
        if (!parse_spec(argv + 1 + 4 * i, &fmus[i])) return 2;
        if (!load_fmu(&fmus[i])) return 3;
    }
    printf("host: %s\n", fmus[0].lib == fmus[1].lib ? "one binary, two instances at once"
                                                    : "two binaries, one instance each, at once");
    pthread_barrier_init(&barrier, NULL, 2);
    for (int i = 0; i < 2; i++) {
        workers[i] = (Worker){.fmu = &fmus[i], .index = i + 1};
        atomic_store(&workers[i].stage, "starting");
        if (pthread_create(&threads[i], NULL, worker_main, &workers[i])) return 2;
    }
    struct timespec until;
    clock_gettime(CLOCK_REALTIME, &until);
    until.tv_sec += deadline;
    int code = 0;
    for (int i = 0; i < 2; i++) {
        if (pthread_timedjoin_np(threads[i], NULL, &until) == ETIMEDOUT) {
            for (int j = 0; j < 2; j++)
                printf("HANG: after %d s, thread%d is in %s\n", deadline, j + 1,
                       atomic_load(&workers[j].stage));
            fflush(stdout);
            _exit(124);
        }
        if (workers[i].result) code = workers[i].result;
        else printf("host: thread%d read %.17g\n", i + 1, workers[i].value);
    }
    for (int i = 0; i < 2; i++) unload_fmu(&fmus[i]);
    printf("host: %s\n", code ? "FAIL" : "both threads done");
    return code;
}

/* ---- mode run ------------------------------------------------------------------------- */

static int run_once(Fmu *f, const char *location, int null_ok, int steps)
{
    if (!load_fmu(f)) return 3;
    char uri[3 * PATH_MAX + 32];
    if (!location) {
        resource_uri(f->dir, uri, sizeof uri);
        location = uri;
    }
    printf("location: %s\n", location);
    fmi2Component c = instantiate(f, "instance", location);
    printf("instance: %s\nloglines: %d\n", c ? "ok" : "NULL", atomic_load(&n_logs));
    if (!c) {
        unload_fmu(f);
        printf("host: %s\n", null_ok ? "goes on without the FMU" : "FAIL: no instance");
        return null_ok ? 0 : 5;
    }
    double value;
    int good = fly(f, c, steps, &value) && ok(f->terminate(c), "fmi2Terminate");
    if (good) printf("value: %.17g\n", value);
    f->free_instance(c);
    unload_fmu(f);
    printf("host: %s\n", good ? "done" : "FAIL");
    return good ? 0 : 1;
}

static int mode_run(int argc, char **argv)
{
    int null_ok = 0, plain = 0, steps = 5;
    for (; argc > 0 && !strncmp(argv[0], "--", 2); argc--, argv++) {
        if (!strcmp(argv[0], "--null-ok")) {
            null_ok = 1;
        } else if (!strcmp(argv[0], "--plain-path")) {
            plain = 1;
        } else if (!strcmp(argv[0], "--steps") && argc > 1) {
            steps = atoi(argv[1]);
            argc--, argv++;
        } else {
            return 2;
        }
    }
    Fmu f;
    if (argc != 4 || !parse_spec(argv, &f)) return 2;
    char path[PATH_MAX + 16];
    snprintf(path, sizeof path, "%s/resources", f.dir);
    return run_once(&f, plain ? path : NULL, null_ok, steps);
}

/* ---- mode private-python ---------------------------------------------------------------- */

static int config_value(const char *dir, const char *key, char *out, size_t n)
{
    char path[PATH_MAX + 64], line[PATH_MAX + 64];
    snprintf(path, sizeof path, "%s/resources/fwmav_python.cfg", dir);
    FILE *in = fopen(path, "r");
    if (!in) return 0;
    size_t k = strlen(key);
    int found = 0;
    while (!found && fgets(line, sizeof line, in)) {
        line[strcspn(line, "\r\n")] = 0;
        if (!strncmp(line, key, k) && line[k] == '=') found = snprintf(out, n, "%s", line + k + 1) > 0;
    }
    fclose(in);
    return found;
}

static int mode_private_python(int argc, char **argv)
{
    Fmu f;
    if (argc != 4 || !parse_spec(argv, &f)) return 2;
    char libpython[PATH_MAX], executable[PATH_MAX];
    if (!config_value(f.dir, "libpython", libpython, sizeof libpython) ||
        !config_value(f.dir, "executable", executable, sizeof executable)) {
        printf("host: no libpython= or executable= in %s/resources/fwmav_python.cfg\n", f.dir);
        return 2;
    }
    void *py = dlopen(libpython, RTLD_NOW | RTLD_LOCAL);
    if (!py) {
        printf("host: cannot load %s: %s\n", libpython, dlerror());
        return 2;
    }
    wchar_t *(*decode)(const char *, size_t *);
    void (*set_program_name)(const wchar_t *);
    void (*initialize)(int);
    int (*is_initialized)(void);
    void *(*save_thread)(void);
    void *sym;
#define PYSYM(var, name)                                                                      \
    if (!(sym = dlsym(py, name))) {                                                          \
        printf("host: %s lacks %s\n", libpython, name);                                      \
        return 2;                                                                            \
    }                                                                                        \
    memcpy(&var, &sym, sizeof sym);
    PYSYM(decode, "Py_DecodeLocale")
    PYSYM(set_program_name, "Py_SetProgramName")
    PYSYM(initialize, "Py_InitializeEx")
    PYSYM(is_initialized, "Py_IsInitialized")
    PYSYM(save_thread, "PyEval_SaveThread")
#undef PYSYM
    set_program_name(decode(executable, NULL)); /* kept for the interpreter's lifetime */
    initialize(0);
    if (!is_initialized()) {
        printf("host: Py_InitializeEx failed\n");
        return 2;
    }
    save_thread(); /* the host releases the GIL, as an embedding application does */
    printf("host: started %s privately (RTLD_LOCAL), program name %s, GIL released\n",
           libpython, executable);
    return run_once(&f, NULL, 0, 5);
}

/* ---- mode reload ------------------------------------------------------------------------ */

static long rss_kb(void)
{
    FILE *in = fopen("/proc/self/status", "r");
    char line[256];
    long kb = -1;
    while (in && fgets(line, sizeof line, in))
        if (!strncmp(line, "VmRSS:", 6)) kb = strtol(line + 6, NULL, 10);
    if (in) fclose(in);
    return kb;
}

static int mode_reload(int argc, char **argv)
{
    if (argc < 5) return 2;
    int cycles = atoi(argv[0]), keep = 0;
    argc--, argv++;
    if (!strcmp(argv[0], "--keep-loaded")) keep = 1, argc--, argv++;
    Fmu f;
    if (argc != 4 || !parse_spec(argv, &f)) return 2;
    if (keep && !load_fmu(&f)) return 3;
    for (int k = 1; k <= cycles; k++) {
        if (!keep && !load_fmu(&f)) return 3;
        fmi2Component c = instantiate(&f, "instance", NULL);
        if (!c) {
            printf("host: cycle %d: fmi2Instantiate returned NULL\n", k);
            return 5;
        }
        double value;
        if (!fly(&f, c, 5, &value) || !ok(f.terminate(c), "fmi2Terminate")) return 1;
        f.free_instance(c);
        if (!keep) unload_fmu(&f);
        if (k == 1 || k % 10 == 0) {
            printf("rss cycle=%d kB=%ld\n", k, rss_kb());
            fflush(stdout);
        }
    }
    if (keep) unload_fmu(&f);
    printf("host: %d cycles done\n", cycles);
    return 0;
}

/* ---- mode illegal ----------------------------------------------------------------------- */

/* value references given as KEY=VR */
static struct { const char *key; long vr; } keys[] = {
    {"vx", -1}, {"psi", -1}, {"mass", -1}, {"steps_per_beat", -1}, {"vr", -1}};

static fmi2ValueReference key_vr(const char *key)
{
    for (size_t i = 0; i < sizeof keys / sizeof *keys; i++)
        if (!strcmp(keys[i].key, key)) {
            if (keys[i].vr < 0) {
                printf("host: this case needs %s=<value reference>\n", key);
                exit(2);
            }
            return (fmi2ValueReference)keys[i].vr;
        }
    exit(2);
}

/* How far a fresh instance is taken before the illegal call */
enum { INSTANTIATED, SET_UP, INIT_MODE, STEPPED, TERMINATED };

static fmi2Component fresh(Fmu *f, int upto)
{
    fmi2Component c = instantiate(f, "instance", NULL);
    if (!c) {
        printf("host: fmi2Instantiate returned NULL\n");
        exit(5);
    }
    int good = 1;
    if (upto >= SET_UP) good = ok(f->setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment");
    if (good && upto >= INIT_MODE) good = ok(f->enter_init(c), "fmi2EnterInitializationMode");
    if (good && upto >= STEPPED)
        good = ok(f->exit_init(c), "fmi2ExitInitializationMode") &&
               ok(f->do_step(c, 0.0, STEP, fmi2True), "fmi2DoStep");
    if (good && upto >= TERMINATED) good = ok(f->terminate(c), "fmi2Terminate");
    if (!good) {
        printf("host: SETUP FAILED: a legal call before the case's call was refused\n");
        exit(2);
    }
    printf("host: fresh instance prepared, the case's call follows\n");
    return c;
}

static int failures;

static void expect_refused(const char *function, fmi2Status s, int mark)
{
    printf("call: %s returned %d\n", function, (int)s);
    if (s != fmi2Error) {
        printf("FAIL: %s returned %d, expected fmi2Error (3)\n", function, (int)s);
        failures++;
    }
    if (!logged_since(mark, function)) {
        printf("FAIL: no log line during the call names %s\n", function);
        failures++;
    }
}

static void expect_same(const char *what, double before, double after)
{
    printf("watch: %s before %.17g, after %.17g\n", what, before, after);
    if (before != after) {
        printf("FAIL: %s changed from %.17g to %.17g although the call was to be refused\n",
               what, before, after);
        failures++;
    }
}

static double get_real(Fmu *f, fmi2Component c, fmi2ValueReference vr)
{
    double v = 0;
    if (!ok(f->get_real(c, &vr, 1, &v), "fmi2GetReal")) {
        printf("FAIL: fmi2GetReal (allowed after the refusal) did not work\n");
        failures++;
    }
    return v;
}

static void instantiate_refused(Fmu *f, fmi2Type type, const char *guid)
{
    char uri[3 * PATH_MAX + 32];
    resource_uri(f->dir, uri, sizeof uri);
    int mark = atomic_load(&n_logs);
    fmi2Component c = f->instantiate("instance", type, guid, uri, &callbacks, fmi2False, fmi2False);
    printf("call: fmi2Instantiate returned %s\n", c ? "an instance" : "NULL");
    if (c) {
        printf("FAIL: fmi2Instantiate returned an instance, expected NULL\n");
        failures++;
        f->free_instance(c);
    }
    if (!logged_since(mark, "fmi2Instantiate")) {
        printf("FAIL: no log line during the call names fmi2Instantiate\n");
        failures++;
    }
}

/* null-<get|set>-<type>-<vr|value>: a NULL array with nvr = 1, in initialization mode
 * (where every such call with proper arrays is legal: the NULL is the only fault) */
static int null_case(Fmu *f, const char *name)
{
    char dir[8], type[16], which[8];
    if (sscanf(name, "null-%3[a-z]-%15[a-z]-%7[a-z]", dir, type, which) != 3) return 0;
    int get = !strcmp(dir, "get"), null_vr = !strcmp(which, "vr");
    fmi2ValueReference vr = key_vr("vr");
    const fmi2ValueReference *refs = null_vr ? NULL : &vr;
    fmi2Real real = 1.0;
    fmi2Integer integer = 64;
    fmi2Boolean boolean = fmi2True;
    fmi2String string = "0:0, 1:0";
    char function[32];
    fmi2Component c = fresh(f, INIT_MODE);
    int mark = atomic_load(&n_logs);
    fmi2Status s;
    if (!strcmp(type, "real")) {
        snprintf(function, sizeof function, "fmi2%sReal", get ? "Get" : "Set");
        fmi2Real *v = null_vr ? &real : NULL;
        s = get ? f->get_real(c, refs, 1, v) : f->set_real(c, refs, 1, v);
    } else if (!strcmp(type, "integer")) {
        snprintf(function, sizeof function, "fmi2%sInteger", get ? "Get" : "Set");
        fmi2Integer *v = null_vr ? &integer : NULL;
        s = get ? f->get_integer(c, refs, 1, v) : f->set_integer(c, refs, 1, v);
    } else if (!strcmp(type, "boolean")) {
        snprintf(function, sizeof function, "fmi2%sBoolean", get ? "Get" : "Set");
        fmi2Boolean *v = null_vr ? &boolean : NULL;
        s = get ? f->get_boolean(c, refs, 1, v) : f->set_boolean(c, refs, 1, v);
    } else if (!strcmp(type, "string")) {
        snprintf(function, sizeof function, "fmi2%sString", get ? "Get" : "Set");
        fmi2String *v = null_vr ? &string : NULL;
        s = get ? f->get_string(c, refs, 1, v) : f->set_string(c, refs, 1, v);
    } else {
        return 0;
    }
    expect_refused(function, s, mark);
    f->free_instance(c);
    return 1;
}

static const char *CASES[] = {
    "legal-control: a legal sequence, every call fmi2OK (checks the host, not a refusal)",
    "exit-init-without-enter: fmi2ExitInitializationMode after fmi2SetupExperiment only",
    "enter-init-in-step-mode: fmi2EnterInitializationMode after a step",
    "setup-in-step-mode: fmi2SetupExperiment after a step",
    "step-after-terminate: fmi2DoStep after fmi2Terminate (psi must not move)",
    "set-real-output: fmi2SetReal of the output vx (vx must keep the FMU's value)",
    "set-fixed-real-in-step-mode: fmi2SetReal mass = 1e300 after a step (mass unchanged)",
    "set-fixed-integer-in-step-mode: fmi2SetInteger steps_per_beat = 3 after a step",
    "step-repeating-t0: fmi2DoStep from t = 0 again after a step from 0 to 1 ms",
    "step-jumping-ahead: fmi2DoStep from t = 10 s when the instance is at 1 ms",
    "step-before-init: fmi2DoStep on an instance only instantiated (no AttributeError text)",
    "null-{get,set}-{real,integer,boolean,string}-{vr,value}: a NULL array, nvr = 1",
    "wrong-guid: fmi2Instantiate with another GUID (NULL)",
    "model-exchange: fmi2Instantiate with fmuType fmi2ModelExchange (NULL)",
};

static int mode_illegal(int argc, char **argv)
{
    if (argc < 5) return 2;
    const char *name = argv[0];
    Fmu f;
    if (!parse_spec(argv + 1, &f)) return 2;
    for (int i = 5; i < argc; i++) {
        char *eq = strchr(argv[i], '=');
        size_t k = 0;
        for (; eq && k < sizeof keys / sizeof *keys; k++)
            if (strlen(keys[k].key) == (size_t)(eq - argv[i]) && !strncmp(keys[k].key, argv[i], eq - argv[i]))
                break;
        if (!eq || k == sizeof keys / sizeof *keys) {
            printf("host: unknown argument %s\n", argv[i]);
            return 2;
        }
        keys[k].vr = strtol(eq + 1, NULL, 10);
    }
    if (!load_fmu(&f)) return 3;
    printf("case: %s\n", name);
    fmi2Component c = NULL;
    int mark;
    if (!strcmp(name, "legal-control")) {
        c = fresh(&f, STEPPED);
        fmi2ValueReference vx = key_vr("vx");
        double v;
        if (!ok(f.do_step(c, STEP, STEP, fmi2True), "fmi2DoStep") ||
            !ok(f.get_real(c, &vx, 1, &v), "fmi2GetReal") || !ok(f.terminate(c), "fmi2Terminate")) {
            printf("FAIL: a legal call was refused\n");
            failures++;
        }
    } else if (!strcmp(name, "exit-init-without-enter")) {
        c = fresh(&f, SET_UP);
        mark = atomic_load(&n_logs);
        expect_refused("fmi2ExitInitializationMode", f.exit_init(c), mark);
    } else if (!strcmp(name, "enter-init-in-step-mode")) {
        c = fresh(&f, STEPPED);
        mark = atomic_load(&n_logs);
        expect_refused("fmi2EnterInitializationMode", f.enter_init(c), mark);
    } else if (!strcmp(name, "setup-in-step-mode")) {
        c = fresh(&f, STEPPED);
        mark = atomic_load(&n_logs);
        expect_refused("fmi2SetupExperiment", f.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), mark);
    } else if (!strcmp(name, "step-after-terminate")) {
        c = fresh(&f, TERMINATED);
        double before = get_real(&f, c, key_vr("psi"));
        mark = atomic_load(&n_logs);
        expect_refused("fmi2DoStep", f.do_step(c, STEP, STEP, fmi2True), mark);
        expect_same("psi", before, get_real(&f, c, key_vr("psi")));
    } else if (!strcmp(name, "set-real-output")) {
        c = fresh(&f, STEPPED);
        fmi2ValueReference vx = key_vr("vx");
        double before = get_real(&f, c, vx), host_value = 12345.678;
        mark = atomic_load(&n_logs);
        expect_refused("fmi2SetReal", f.set_real(c, &vx, 1, &host_value), mark);
        expect_same("vx", before, get_real(&f, c, vx));
    } else if (!strcmp(name, "set-fixed-real-in-step-mode")) {
        c = fresh(&f, STEPPED);
        fmi2ValueReference mass = key_vr("mass");
        double before = get_real(&f, c, mass), huge = 1e300;
        mark = atomic_load(&n_logs);
        expect_refused("fmi2SetReal", f.set_real(c, &mass, 1, &huge), mark);
        expect_same("mass", before, get_real(&f, c, mass));
    } else if (!strcmp(name, "set-fixed-integer-in-step-mode")) {
        c = fresh(&f, STEPPED);
        fmi2ValueReference spb = key_vr("steps_per_beat");
        fmi2Integer before = 0, after = 0, three = 3;
        if (!ok(f.get_integer(c, &spb, 1, &before), "fmi2GetInteger")) failures++;
        mark = atomic_load(&n_logs);
        expect_refused("fmi2SetInteger", f.set_integer(c, &spb, 1, &three), mark);
        if (!ok(f.get_integer(c, &spb, 1, &after), "fmi2GetInteger")) failures++;
        expect_same("steps_per_beat", before, after);
    } else if (!strcmp(name, "step-repeating-t0") || !strcmp(name, "step-jumping-ahead")) {
        c = fresh(&f, STEPPED);
        double before = get_real(&f, c, key_vr("psi"));
        double t = !strcmp(name, "step-repeating-t0") ? 0.0 : 10.0;
        mark = atomic_load(&n_logs);
        expect_refused("fmi2DoStep", f.do_step(c, t, STEP, fmi2True), mark);
        expect_same("psi", before, get_real(&f, c, key_vr("psi")));
    } else if (!strcmp(name, "step-before-init")) {
        c = fresh(&f, INSTANTIATED);
        mark = atomic_load(&n_logs);
        expect_refused("fmi2DoStep", f.do_step(c, 0.0, STEP, fmi2True), mark);
        if (logged_since(mark, "object has no attribute")) {
            printf("FAIL: the message is a Python AttributeError, not the FMI state\n");
            failures++;
        }
    } else if (!strcmp(name, "wrong-guid")) {
        instantiate_refused(&f, fmi2CoSimulation, "{00000000-0000-0000-0000-000000000000}");
    } else if (!strcmp(name, "model-exchange")) {
        instantiate_refused(&f, fmi2ModelExchange, f.guid);
    } else if (!null_case(&f, name)) {
        printf("host: unknown case %s; the cases:\n", name);
        for (size_t i = 0; i < sizeof CASES / sizeof *CASES; i++) printf("  %s\n", CASES[i]);
        return 2;
    }
    if (c) f.free_instance(c); /* legal in every state */
    unload_fmu(&f);
    printf("host: %s\n", failures ? "FAIL" : "PASS");
    return failures ? 1 : 0;
}

/* ---- main ----------------------------------------------------------------------------- */

int main(int argc, char **argv)
{
    setvbuf(stdout, NULL, _IOLBF, 0);
    const char *mode = argc >= 2 ? argv[1] : "";
    int code = -1;
    if (!strcmp(mode, "threads")) code = mode_threads(argc - 2, argv + 2);
    else if (!strcmp(mode, "private-python")) code = mode_private_python(argc - 2, argv + 2);
    else if (!strcmp(mode, "run")) code = mode_run(argc - 2, argv + 2);
    else if (!strcmp(mode, "illegal")) code = mode_illegal(argc - 2, argv + 2);
    else if (!strcmp(mode, "reload")) code = mode_reload(argc - 2, argv + 2);
    if (code == -1 || code == 2)
        fprintf(stderr, "usage: %s threads DEADLINE_S SPEC SPEC | private-python SPEC |\n"
                        "       run [--null-ok] [--plain-path] [--steps N] SPEC |\n"
                        "       illegal CASE SPEC [KEY=VR ...] | reload CYCLES [--keep-loaded] SPEC\n"
                        "  SPEC = DIR MODEL_IDENTIFIER GUID VR (see the header of layer_host.c)\n",
                argv[0]);
    fflush(stdout);
    return code == -1 ? 2 : code;
}
