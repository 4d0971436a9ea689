/* call_cost.c: what one fmi2GetReal / fmi2SetReal call costs, from the thread that started
 * Python and from another thread. A measurement, not a test: it prints figures, it judges
 * nothing (tests/test_native_layer.py only checks that it runs and that its output parses).
 *
 * FMI 2.0 API only: the FMU's binary is dlopen'ed from an extracted FMU, so whatever
 * implementation is behind it is measured. The host has no Python: the first
 * fmi2Instantiate, on the main thread, is where the FMU starts it ("the starting thread").
 *
 * Usage:
 *   call_cost DIR MODEL_IDENTIFIER GUID --get VR,VR,... --set VR,VR,... [--calls N] [--repeats R]
 *
 * --get: the value references read with one fmi2GetReal (for the plant: its 19 Real
 * outputs); --set: those written with one fmi2SetReal (the plant's 5 inputs; they are set to
 * the values they have after one step, so the model stays where it is). N calls (default
 * 200000) are timed R times (default 5) in a row on each thread, after 1000 untimed calls;
 * the figure is the median of the R runs, in ns per call. The instance is initialised and has
 * done one 1 ms step from t = 0 before the timing.
 *
 * Output, one line per figure (and comment lines starting with '#'):
 *   cost function=fmi2GetReal nvr=19 thread=starting median_ns=1523.4 runs_ns=1500.1,1523.4,...
 *   cost function=fmi2GetReal nvr=19 thread=other median_ns=...
 *   cost function=fmi2SetReal nvr=5 thread=starting median_ns=...
 *   cost function=fmi2SetReal nvr=5 thread=other median_ns=...
 * Parse with: dict(kv.split("=", 1) for kv in line.split()[1:]) for lines starting "cost ".
 * Exit 0, or 1 if a call did not return fmi2OK (the figures are then not printed), 2 usage,
 * 3 cannot load, 5 fmi2Instantiate returned NULL.
 *
 * Build: cc -std=c11 -Wall -Wextra -O2 -I<fmpy>/c-code -o call_cost call_cost.c -ldl -lpthread
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

#define MAX_VR 256
#define MAX_REPEATS 64
#define WARM_UP 1000

static fmi2GetRealTYPE *get_real;
static fmi2SetRealTYPE *set_real;
static fmi2Component instance;
static fmi2ValueReference get_vr[MAX_VR], set_vr[MAX_VR];
static size_t n_get, n_set;
static fmi2Real get_values[MAX_VR], set_values[MAX_VR];
static long calls = 200000;
static int repeats = 5;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    va_list ap;
    va_start(ap, message);
    printf("# log [%s] status=%d category=%s: ", name ? name : "", (int)status, category ? category : "");
    vprintf(message, ap);
    printf("\n");
    va_end(ap);
}

static size_t parse_list(const char *text, fmi2ValueReference *out)
{
    size_t n = 0;
    char *end;
    for (const char *s = text; *s && n < MAX_VR; s = *end ? end + 1 : end) {
        out[n++] = (fmi2ValueReference)strtoul(s, &end, 10);
        if (end == s) return 0;
    }
    return n;
}

static double now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e9 + t.tv_nsec;
}

typedef struct {
    int set;             /* 0: fmi2GetReal of get_vr, 1: fmi2SetReal of set_vr */
    double runs[MAX_REPEATS];
    int failed;
} Job;

/* WARM_UP untimed calls, then `repeats` timed runs of `calls` calls, on the calling thread */
static void *measure(void *arg)
{
    Job *job = arg;
    for (int r = -1; r < repeats && !job->failed; r++) {
        long n = r < 0 ? WARM_UP : calls;
        double t0 = now_ns();
        for (long i = 0; i < n; i++) {
            fmi2Status s = job->set ? set_real(instance, set_vr, n_set, set_values)
                                    : get_real(instance, get_vr, n_get, get_values);
            if (s != fmi2OK) {
                printf("# %s returned %d\n", job->set ? "fmi2SetReal" : "fmi2GetReal", (int)s);
                job->failed = 1;
                break;
            }
        }
        if (r >= 0) job->runs[r] = (now_ns() - t0) / (double)n;
    }
    return NULL;
}

static int by_value(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static int report(Job *job, const char *thread)
{
    if (job->failed) return 0;
    double sorted[MAX_REPEATS];
    memcpy(sorted, job->runs, sizeof(double) * (size_t)repeats);
    qsort(sorted, (size_t)repeats, sizeof(double), by_value);
    double median = repeats % 2 ? sorted[repeats / 2]
                                : 0.5 * (sorted[repeats / 2 - 1] + sorted[repeats / 2]);
    printf("cost function=%s nvr=%zu thread=%s median_ns=%.1f runs_ns=", job->set ? "fmi2SetReal" : "fmi2GetReal",
           job->set ? n_set : n_get, thread, median);
    for (int r = 0; r < repeats; r++) printf("%s%.1f", r ? "," : "", job->runs[r]);
    printf("\n");
    return 1;
}

int main(int argc, char **argv)
{
    setvbuf(stdout, NULL, _IOLBF, 0);
    const char *usage = "usage: call_cost DIR MODEL_IDENTIFIER GUID --get VR,... --set VR,... "
                        "[--calls N] [--repeats R]\n";
    if (argc < 4) {
        fputs(usage, stderr);
        return 2;
    }
    for (int i = 4; i + 1 < argc; i += 2) {
        if (!strcmp(argv[i], "--get")) n_get = parse_list(argv[i + 1], get_vr);
        else if (!strcmp(argv[i], "--set")) n_set = parse_list(argv[i + 1], set_vr);
        else if (!strcmp(argv[i], "--calls")) calls = atol(argv[i + 1]);
        else if (!strcmp(argv[i], "--repeats")) repeats = atoi(argv[i + 1]);
        else n_get = 0;
    }
    if (!n_get || !n_set || calls < 1 || repeats < 1 || repeats > MAX_REPEATS) {
        fputs(usage, stderr);
        return 2;
    }
    char dir[PATH_MAX], path[PATH_MAX + 300], uri[PATH_MAX + 32];
    if (!realpath(argv[1], dir)) {
        perror(argv[1]);
        return 2;
    }
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, argv[2]);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        printf("# cannot load %s: %s\n", path, dlerror());
        return 3;
    }
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
    void *sym;
#define NEED(var, name)                                                                       \
    if (!(sym = dlsym(lib, name))) {                                                         \
        printf("# %s lacks %s\n", path, name);                                               \
        return 3;                                                                            \
    }                                                                                        \
    memcpy(&var, &sym, sizeof sym);
    NEED(instantiate, "fmi2Instantiate")
    NEED(setup, "fmi2SetupExperiment")
    NEED(enter_init, "fmi2EnterInitializationMode")
    NEED(exit_init, "fmi2ExitInitializationMode")
    NEED(do_step, "fmi2DoStep")
    NEED(terminate, "fmi2Terminate")
    NEED(free_instance, "fmi2FreeInstance")
    NEED(get_real, "fmi2GetReal")
    NEED(set_real, "fmi2SetReal")
#undef NEED
    /* the test's paths need no percent-encoding; see layer_host.c for one that does */
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    instance = instantiate("instance", fmi2CoSimulation, argv[3], uri, &callbacks, fmi2False, fmi2False);
    if (!instance) {
        printf("# fmi2Instantiate returned NULL\n");
        return 5;
    }
    if (setup(instance, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK || enter_init(instance) != fmi2OK ||
        exit_init(instance) != fmi2OK || do_step(instance, 0.0, 1e-3, fmi2True) != fmi2OK ||
        get_real(instance, set_vr, n_set, set_values) != fmi2OK) {
        printf("# the instance could not be initialised and stepped\n");
        return 1;
    }
    printf("# call_cost: %s, %ld calls x %d runs per figure, median ns per call\n", argv[2], calls, repeats);
    Job jobs[4] = {{.set = 0}, {.set = 0}, {.set = 1}, {.set = 1}};
    int good = 1;
    for (int j = 0; j < 4; j += 2) {
        measure(&jobs[j]); /* the main thread, which started Python */
        pthread_t other;
        if (pthread_create(&other, NULL, measure, &jobs[j + 1]) || pthread_join(other, NULL)) return 2;
        good = report(&jobs[j], "starting") && report(&jobs[j + 1], "other") && good;
    }
    terminate(instance);
    free_instance(instance);
    dlclose(lib);
    return good ? 0 : 1;
}
