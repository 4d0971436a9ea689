/* reload_host.c: the C host of bench/reload_memory.py. It measures the memory an FMU's
 * binary keeps per load / instantiate / free / unload cycle. No Python of its own.
 *
 *   reload_host 2|3 keep|reload WARMUP CYCLES DIR MODEL_IDENTIFIER GUID_OR_TOKEN
 *
 * A cycle: instantiate, set up (FMI 2.0: fmi2SetupExperiment), enter and exit
 * initialisation, 10 steps of 1 ms, terminate, free.
 *   keep:   the binary is loaded once and one instance of it stays alive (initialised,
 *           stepped) the whole time; each cycle creates and frees a second instance.
 *   reload: each cycle dlopens the binary and dlcloses it after freeing its only instance
 *           (the FMU's last instance goes, so the layer releases what it put into Python).
 * After WARMUP cycles, one line per cycle: "rss <cycle> <VmRSS kB> <malloc in use kB>"
 * (mallinfo2: uordblks + hblkhd, all arenas). $RELOAD_TRIM=1: malloc_trim(0) before each
 * reading (what is left is not free memory glibc keeps). $RELOAD_GC=1 (Python FMUs): a
 * reading every 10 cycles only, and before each, gc.collect() in the FMU's interpreter, and a line "objects <cycle> <count>
 * <blocks>" (len(gc.get_objects()), sys.getallocatedblocks()); $RELOAD_PYSTATS=1: also
 * sys._debugmallocstats() (on stderr) after the warm-up and at the end. Exit 0, or 1 with a message.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <malloc.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"

#define STEP 1e-3
#define STEPS 10

static int version, trim;
static char dir[PATH_MAX], id[256], token[256], library[PATH_MAX + 300];
static char uri[3 * PATH_MAX + 16], resource_path[PATH_MAX + 16];

static struct {
    void *lib;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2DoStepTYPE *do_step;
} f2;

static struct {
    void *lib;
    fmi3InstantiateCoSimulationTYPE *instantiate;
    fmi3FreeInstanceTYPE *free_instance;
    fmi3EnterInitializationModeTYPE *enter_init;
    fmi3ExitInitializationModeTYPE *exit_init;
    fmi3TerminateTYPE *terminate;
    fmi3DoStepTYPE *do_step;
} f3;

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vprintf(fmt, ap);
    va_end(ap);
    printf("\n");
    exit(1);
}

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                    fmi2String category, fmi2String message, ...)
{
    (void)env, (void)name, (void)category;
    if (status >= fmi2Warning) fprintf(stderr, "log %d: %s\n", (int)status, message);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                    fmi3String message)
{
    (void)env, (void)category;
    if (status >= fmi3Warning) fprintf(stderr, "log %d: %s\n", (int)status, message);
}

static fmi2CallbackFunctions callbacks = {logger2, calloc, free, NULL, NULL};

#define NEED(lib, field, name)                                                                \
    do {                                                                                     \
        void *sym = dlsym(lib, name);                                                        \
        if (!sym) die("host: %s lacks %s", library, name);                                   \
        memcpy(&(field), &sym, sizeof sym);                                                  \
    } while (0)

static void load(void)
{
    void *lib = dlopen(library, RTLD_NOW | RTLD_LOCAL);
    if (!lib) die("host: cannot load %s: %s", library, dlerror());
    if (version == 2) {
        f2.lib = lib;
        NEED(lib, f2.instantiate, "fmi2Instantiate");
        NEED(lib, f2.free_instance, "fmi2FreeInstance");
        NEED(lib, f2.setup, "fmi2SetupExperiment");
        NEED(lib, f2.enter_init, "fmi2EnterInitializationMode");
        NEED(lib, f2.exit_init, "fmi2ExitInitializationMode");
        NEED(lib, f2.terminate, "fmi2Terminate");
        NEED(lib, f2.do_step, "fmi2DoStep");
    } else {
        f3.lib = lib;
        NEED(lib, f3.instantiate, "fmi3InstantiateCoSimulation");
        NEED(lib, f3.free_instance, "fmi3FreeInstance");
        NEED(lib, f3.enter_init, "fmi3EnterInitializationMode");
        NEED(lib, f3.exit_init, "fmi3ExitInitializationMode");
        NEED(lib, f3.terminate, "fmi3Terminate");
        NEED(lib, f3.do_step, "fmi3DoStep");
    }
}

static void unload(void)
{
    if (dlclose(version == 2 ? f2.lib : f3.lib) != 0) die("host: dlclose: %s", dlerror());
}

static void check(int status, const char *call)
{
    if (status > 1) die("host: %s returned %d", call, status);
}

/* Instantiate and initialise; NULL fails the run. */
static void *start(const char *name)
{
    void *c;
    if (version == 2) {
        c = f2.instantiate(name, fmi2CoSimulation, token, uri, &callbacks, fmi2False, fmi2False);
        if (!c) die("host: fmi2Instantiate returned NULL");
        check(f2.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment");
        check(f2.enter_init(c), "fmi2EnterInitializationMode");
        check(f2.exit_init(c), "fmi2ExitInitializationMode");
    } else {
        c = f3.instantiate(name, token, resource_path, fmi3False, fmi3False, fmi3False, fmi3False,
                           NULL, 0, NULL, logger3, NULL);
        if (!c) die("host: fmi3InstantiateCoSimulation returned NULL");
        check(f3.enter_init(c, fmi3False, 0.0, 0.0, fmi3False, 0.0), "fmi3EnterInitializationMode");
        check(f3.exit_init(c), "fmi3ExitInitializationMode");
    }
    return c;
}

static void steps(void *c, double *t)
{
    for (int i = 0; i < STEPS; i++, *t += STEP) {
        if (version == 2) {
            check(f2.do_step(c, *t, STEP, fmi2True), "fmi2DoStep");
        } else {
            fmi3Boolean event, terminate, early;
            fmi3Float64 reached;
            check(f3.do_step(c, *t, STEP, fmi3True, &event, &terminate, &early, &reached), "fmi3DoStep");
        }
    }
}

static void finish(void *c)
{
    if (version == 2) {
        check(f2.terminate(c), "fmi2Terminate");
        f2.free_instance(c);
    } else {
        check(f3.terminate(c), "fmi3Terminate");
        f3.free_instance(c);
    }
}

/* Python code run in the interpreter the FMU's layer runs (its libpython is global). */
static void python_run(const char *code)
{
    int (*ensure)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    void (*release)(int) = (void (*)(int))dlsym(RTLD_DEFAULT, "PyGILState_Release");
    int (*run)(const char *) = (int (*)(const char *))dlsym(RTLD_DEFAULT, "PyRun_SimpleString");
    if (!ensure || !release || !run) return;
    fflush(stdout);
    int state = ensure();
    run(code);
    release(state);
}

static void python_gc(int cycle)
{
    char code[300];
    snprintf(code, sizeof code, "import gc, os, sys\ngc.collect()\n"
             "os.write(1, b'objects %d %%d %%d\\n' %% (len(gc.get_objects()), sys.getallocatedblocks()))\n",
             cycle);
    python_run(code);
}

/* $RELOAD_TRACE=1: the Python allocations made after the warm-up and still alive at the
 * end, by traceback (tracemalloc in the FMU's interpreter), on stdout. */
static const char TRACE_START[] = "import tracemalloc\ntracemalloc.start(12)\n";
static const char TRACE_END[] =
    "import gc, os, tracemalloc\ngc.collect()\n"
    "for st in tracemalloc.take_snapshot().statistics('traceback')[:12]:\n"
    "    where = ' <- '.join(f'{os.path.basename(f.filename)}:{f.lineno}' for f in reversed(st.traceback))\n"
    "    os.write(1, f'trace {st.size} {st.count} {where}\\n'.encode())\n";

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

int main(int argc, char **argv)
{
    if (argc != 8) die("usage: reload_host 2|3 keep|reload WARMUP CYCLES DIR ID TOKEN");
    version = atoi(argv[1]);
    int keep = !strcmp(argv[2], "keep");
    int warmup = atoi(argv[3]), cycles = atoi(argv[4]);
    if (!realpath(argv[5], dir)) die("host: %s: no such folder", argv[5]);
    snprintf(id, sizeof id, "%s", argv[6]);
    snprintf(token, sizeof token, "%s", argv[7]);
    trim = getenv("RELOAD_TRIM") && !strcmp(getenv("RELOAD_TRIM"), "1");
    int collect = getenv("RELOAD_GC") && !strcmp(getenv("RELOAD_GC"), "1");
    int trace = getenv("RELOAD_TRACE") && !strcmp(getenv("RELOAD_TRACE"), "1");
    int pystats = getenv("RELOAD_PYSTATS") && !strcmp(getenv("RELOAD_PYSTATS"), "1");
    snprintf(library, sizeof library, "%s/binaries/%s/%s.so", dir,
             version == 2 ? "linux64" : "x86_64-linux", id);
    snprintf(uri, sizeof uri, "file://%s/resources", dir); /* the bench's folders need no escapes */
    snprintf(resource_path, sizeof resource_path, "%s/resources/", dir);

    void *keeper = NULL;
    double keeper_t = 0.0;
    if (keep) {
        load();
        keeper = start("keeper");
        steps(keeper, &keeper_t);
    }
    for (int k = 1; k <= warmup + cycles; k++) {
        if (!keep) load();
        void *c = start("cycle");
        double t = 0.0;
        steps(c, &t);
        finish(c);
        if (!keep) unload();
        if (trace && k == warmup) python_run(TRACE_START);
        if (pystats && k == warmup) python_run("import sys\nsys._debugmallocstats()\n");
        if (k > warmup && (!collect || (k - warmup) % 10 == 0)) { /* gc: every 10 cycles */
            if (collect) python_gc(k - warmup);
            if (trim) malloc_trim(0);
            struct mallinfo2 m = mallinfo2();
            printf("rss %d %ld %zu\n", k - warmup, rss_kb(), (m.uordblks + m.hblkhd) / 1024);
        }
    }
    if (trace) python_run(TRACE_END);
    if (pystats) python_run("import sys\nsys._debugmallocstats()\n");
    if (keep) {
        steps(keeper, &keeper_t);
        finish(keeper);
        unload();
    }
    fflush(stdout);
    return 0;
}
