/* A minimal FMI 3.0 Co-Simulation host in C, for the tests and the bench: no Python of its
 * own. It loads the FMUs named in a wiring file (written from a scenario), flies them with
 * the orchestrator's FMI 3.0 procedure and prints the recorded variables at every
 * communication point as CSV on stdout; on stderr a summary line with the number of
 * communication points and the wall time of the stepping loop.
 *
 * Wiring file, one item a line:
 *   fmu <unzipdir> <modelIdentifier> <instantiationToken> <instanceName>
 *   start <fmu index> r|i|b|s <vr> <value>     (Float64, Int32, Boolean or String)
 *   conn <src fmu> <src vr> <dst fmu> <dst vr> (Float64 connections)
 *   record <fmu> <vr> <column name>            (Float64)
 *   mode events|fixed                          (default events)
 *   plant <fmu index>                          (the FMU with the events; default 0)
 *   run <start time> <stop time> <step>
 * The FMUs are listed in Gauss-Seidel order (controller, plant, others): a "transfer" of an
 * FMU passes its outputs on to the inputs they are connected to.
 *
 * mode events (fwmav_cosim/stepping.py, StepPolicy._early_return_step): instantiate with
 * eventModeUsed and earlyReturnAllowed; after initialisation settle the discrete states and
 * enter Step Mode. Per step from t: if the last step ended at an event, every FMU enters
 * Event Mode, updates its discrete states and returns to Step Mode, then every FMU
 * transfers; the plant steps to at most min(t + step, stop) and may
 * return early at its crossing; the others step to where it got; every FMU transfers; a row.
 *
 * mode fixed: neither Event Mode nor early return; per fixed step every FMU steps and then
 * transfers, in order (the orchestrator's Gauss-Seidel fixed stepping).
 *
 * Exit codes: 0 done; 2 usage or wiring file; 3 a binary or symbol missing; 4 an FMI call
 * returned fmi3Error or worse; 5 fmi3InstantiateCoSimulation returned NULL; 6 the FMU asked
 * to terminate, made no progress or returned early where it may not.
 *
 * Portable: on Linux it dlopen()s binaries/x86_64-linux/<id>.so; built for Windows (e.g.
 * x86_64-w64-mingw32-gcc, also run under wine) it LoadLibrary()s
 * binaries/x86_64-windows/<id>.dll, <unzipdir> being a Windows path (Z:\tmp\... under
 * wine); the resource path is the native path of <unzipdir>/resources/ either way.
 */
#ifdef _WIN32
#define __USE_MINGW_ANSI_STDIO 1    /* C99 printf ("%.17g" as on Linux) with mingw-w64 */
#include <fcntl.h>
#include <io.h>
#include <windows.h>
#else
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <time.h>
#endif
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

#ifdef _WIN32
#define PLATFORM_FOLDER "x86_64-windows"
#define LIBRARY_SUFFIX ".dll"
#define SEPARATOR "\\"
typedef HMODULE Library;
static Library library_open(const char *path) { return LoadLibraryA(path); }
static void *library_symbol(Library lib, const char *sym)
{
    FARPROC f = GetProcAddress(lib, sym);
    void *p;
    memcpy(&p, &f, sizeof p);                 /* a function pointer, as dlsym returns it */
    return p;
}
static void library_close(Library lib) { FreeLibrary(lib); }
static const char *library_error(void)
{
    static char text[512];
    DWORD code = GetLastError();
    int n = snprintf(text, sizeof text, "error %lu: ", (unsigned long)code);
    if (!FormatMessageA(FORMAT_MESSAGE_FROM_SYSTEM | FORMAT_MESSAGE_IGNORE_INSERTS, NULL, code,
                        0, text + n, (DWORD)(sizeof text - n), NULL))
        text[n - 2] = 0;
    text[strcspn(text, "\r\n")] = 0;
    return text;
}
static double wall_seconds(void)
{
    LARGE_INTEGER now, frequency;
    QueryPerformanceCounter(&now);
    QueryPerformanceFrequency(&frequency);
    return (double)now.QuadPart / (double)frequency.QuadPart;
}
#else
#define PLATFORM_FOLDER "x86_64-linux"
#define LIBRARY_SUFFIX ".so"
#define SEPARATOR "/"
typedef void *Library;
static Library library_open(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *library_symbol(Library lib, const char *sym) { return dlsym(lib, sym); }
static void library_close(Library lib) { dlclose(lib); }
static const char *library_error(void)
{
    const char *e = dlerror();
    return e ? e : "unknown error";
}
static double wall_seconds(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)now.tv_sec + 1e-9 * (double)now.tv_nsec;
}
#endif

#define MAX_FMUS 8
#define MAX_ITEMS 256
#define MAX_UPDATES 100     /* fmi3UpdateDiscreteStates rounds before giving up */
#define STOP_MARGIN 1e-9    /* a step ending this close to the stop time ends at it (event_margin) */

typedef struct {
    Library lib;
    fmi3Instance c;
    char dir[2048], id[256], token[256], name[256];
    fmi3InstantiateCoSimulationTYPE *instantiate;
    fmi3FreeInstanceTYPE *free_instance;
    fmi3EnterInitializationModeTYPE *enter_init;
    fmi3ExitInitializationModeTYPE *exit_init;
    fmi3EnterEventModeTYPE *enter_event;
    fmi3UpdateDiscreteStatesTYPE *update_discrete;
    fmi3EnterStepModeTYPE *enter_step;
    fmi3TerminateTYPE *terminate;
    fmi3DoStepTYPE *do_step;
    fmi3GetFloat64TYPE *get_float64;
    fmi3SetFloat64TYPE *set_float64;
    fmi3SetInt32TYPE *set_int32;
    fmi3SetBooleanTYPE *set_boolean;
    fmi3SetStringTYPE *set_string;
} Fmu;

static Fmu fmus[MAX_FMUS];
static int n_fmus;
static struct { int src, dst; fmi3ValueReference svr, dvr; } conns[MAX_ITEMS];
static int n_conns;
static struct { int fmu; fmi3ValueReference vr; char name[128]; } recs[MAX_ITEMS];
static int n_recs;
static struct { int fmu; char type; fmi3ValueReference vr; char value[512]; } starts[MAX_ITEMS];
static int n_starts;

static void fail(const char *fmt, const char *what, int code)
{
    fprintf(stderr, "fmi3_host: ");
    fprintf(stderr, fmt, what);
    fputc('\n', stderr);
    exit(code);
}

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message)
{
    fprintf(stderr, "[%s] %s (%d): %s\n", env ? ((Fmu *)env)->name : "",
            category ? category : "", (int)status, message ? message : "");
}

static void *need(Library lib, const char *sym)
{
    void *f = library_symbol(lib, sym);
    if (!f) fail("missing symbol %s", sym, 3);
    return f;
}

static void check(fmi3Status s, const char *what, const Fmu *f)
{
    if (s > fmi3Warning) {
        fprintf(stderr, "fmi3_host: %s of %s returned status %d\n", what, f->name, (int)s);
        exit(4);
    }
}

/* Pass FMU i's outputs on to the inputs connected to them. */
static void transfer(int i)
{
    for (int k = 0; k < n_conns; k++) {
        if (conns[k].src != i) continue;
        Fmu *src = &fmus[conns[k].src], *dst = &fmus[conns[k].dst];
        double v;
        check(src->get_float64(src->c, &conns[k].svr, 1, &v, 1), "fmi3GetFloat64", src);
        check(dst->set_float64(dst->c, &conns[k].dvr, 1, &v, 1), "fmi3SetFloat64", dst);
    }
}

static void transfer_all(void)
{
    for (int i = 0; i < n_fmus; i++) transfer(i);
}

/* Event Mode (from Initialization Mode or Step Mode): update until settled, to Step Mode. */
static void settle_discrete_states(Fmu *f)
{
    fmi3Boolean again = fmi3True, terminate = fmi3False, nominals, values, next_defined;
    fmi3Float64 next_time;
    for (int k = 0; again; k++) {
        if (k == MAX_UPDATES) fail("%s: discrete states did not settle", f->name, 6);
        check(f->update_discrete(f->c, &again, &terminate, &nominals, &values, &next_defined,
                                 &next_time), "fmi3UpdateDiscreteStates", f);
        if (terminate) fail("%s asked to terminate in fmi3UpdateDiscreteStates", f->name, 6);
    }
    check(f->enter_step(f->c), "fmi3EnterStepMode", f);
}

/* fmi3DoStep over [t, t + h]; returns the time reached, sets *event. */
static double do_step(Fmu *f, double t, double h, fmi3Boolean *event)
{
    fmi3Boolean terminate = fmi3False, early = fmi3False;
    fmi3Float64 last = t;
    check(f->do_step(f->c, t, h, fmi3True, event, &terminate, &early, &last), "fmi3DoStep", f);
    if (terminate) fail("%s asked to terminate in fmi3DoStep", f->name, 6);
    return early ? last : t + h;
}

static void record(double t)
{
    printf("%.17g", t);
    for (int i = 0; i < n_recs; i++) {
        Fmu *f = &fmus[recs[i].fmu];
        double v;
        check(f->get_float64(f->c, &recs[i].vr, 1, &v, 1), "fmi3GetFloat64", f);
        printf(",%.17g", v);
    }
    printf("\n");
}

static void set_start(int i)
{
    Fmu *f = &fmus[starts[i].fmu];
    const fmi3ValueReference *vr = &starts[i].vr;
    const char *text = starts[i].value;
    switch (starts[i].type) {
    case 's': {
        fmi3String s = text;
        check(f->set_string(f->c, vr, 1, &s, 1), "fmi3SetString", f);
        break;
    }
    case 'i': {
        fmi3Int32 v = (fmi3Int32)strtol(text, NULL, 10);
        check(f->set_int32(f->c, vr, 1, &v, 1), "fmi3SetInt32", f);
        break;
    }
    case 'b': {
        fmi3Boolean v = !strcmp(text, "1") || !strcmp(text, "true") || !strcmp(text, "True");
        check(f->set_boolean(f->c, vr, 1, &v, 1), "fmi3SetBoolean", f);
        break;
    }
    case 'r': {
        fmi3Float64 v = strtod(text, NULL);
        check(f->set_float64(f->c, vr, 1, &v, 1), "fmi3SetFloat64", f);
        break;
    }
    default:
        fail("start value of unknown type '%s'", (char[]){starts[i].type, 0}, 2);
    }
}

static void load(Fmu *f, int events)
{
    char path[4200], resources[2100];
    snprintf(path, sizeof path, "%s/binaries/" PLATFORM_FOLDER "/%s" LIBRARY_SUFFIX, f->dir, f->id);
#ifdef _WIN32
    for (char *p = path; *p; p++)
        if (*p == '/') *p = '\\';
#endif
    f->lib = library_open(path);
    if (!f->lib) {
        char why[4800];
        snprintf(why, sizeof why, "%s: %s", path, library_error());
        fail("cannot load %s", why, 3);
    }
    f->instantiate = need(f->lib, "fmi3InstantiateCoSimulation");
    f->free_instance = need(f->lib, "fmi3FreeInstance");
    f->enter_init = need(f->lib, "fmi3EnterInitializationMode");
    f->exit_init = need(f->lib, "fmi3ExitInitializationMode");
    f->enter_event = need(f->lib, "fmi3EnterEventMode");
    f->update_discrete = need(f->lib, "fmi3UpdateDiscreteStates");
    f->enter_step = need(f->lib, "fmi3EnterStepMode");
    f->terminate = need(f->lib, "fmi3Terminate");
    f->do_step = need(f->lib, "fmi3DoStep");
    f->get_float64 = need(f->lib, "fmi3GetFloat64");
    f->set_float64 = need(f->lib, "fmi3SetFloat64");
    f->set_int32 = need(f->lib, "fmi3SetInt32");
    f->set_boolean = need(f->lib, "fmi3SetBoolean");
    f->set_string = need(f->lib, "fmi3SetString");
    snprintf(resources, sizeof resources, "%s" SEPARATOR "resources" SEPARATOR, f->dir);
    f->c = f->instantiate(f->name, f->token, resources, fmi3False, fmi3False, events, events,
                          NULL, 0, f, logger, NULL);
    if (!f->c) fail("fmi3InstantiateCoSimulation of %s returned NULL", f->name, 5);
}

static void read_wiring(const char *file, double *t0, double *t_stop, double *step, int *events,
                        int *plant)
{
    FILE *in = fopen(file, "r");
    if (!in) fail("cannot open the wiring file %s", file, 2);
    char line[4096];
    int have_run = 0;
    while (fgets(line, sizeof line, in)) {
        line[strcspn(line, "\n")] = 0;
        int ok = 1;
        if (!strncmp(line, "fmu ", 4)) {
            if (n_fmus == MAX_FMUS) fail("too many FMUs (at most %s)", "MAX_FMUS = 8", 2);
            Fmu *f = &fmus[n_fmus++];
            ok = sscanf(line + 4, "%2047s %255s %255s %255s", f->dir, f->id, f->token, f->name) == 4;
        } else if (!strncmp(line, "start ", 6)) {
            int n = 0;
            ok = n_starts < MAX_ITEMS &&
                 sscanf(line + 6, "%d %c %u %n", &starts[n_starts].fmu, &starts[n_starts].type,
                        &starts[n_starts].vr, &n) == 3 && starts[n_starts].fmu < n_fmus;
            if (ok) snprintf(starts[n_starts++].value, sizeof starts[0].value, "%s", line + 6 + n);
        } else if (!strncmp(line, "conn ", 5)) {
            ok = n_conns < MAX_ITEMS &&
                 sscanf(line + 5, "%d %u %d %u", &conns[n_conns].src, &conns[n_conns].svr,
                        &conns[n_conns].dst, &conns[n_conns].dvr) == 4;
            n_conns++;
        } else if (!strncmp(line, "record ", 7)) {
            ok = n_recs < MAX_ITEMS && sscanf(line + 7, "%d %u %127s", &recs[n_recs].fmu,
                                              &recs[n_recs].vr, recs[n_recs].name) == 3;
            n_recs++;
        } else if (!strncmp(line, "mode ", 5)) {
            ok = !strcmp(line + 5, "events") || !strcmp(line + 5, "fixed");
            *events = !strcmp(line + 5, "events");
        } else if (!strncmp(line, "plant ", 6)) {
            ok = sscanf(line + 6, "%d", plant) == 1;
        } else if (!strncmp(line, "run ", 4)) {
            ok = have_run = sscanf(line + 4, "%lf %lf %lf", t0, t_stop, step) == 3 &&
                            *t_stop > *t0 && *step > 0;
        } else {
            ok = line[0] == 0 || line[0] == '#';
        }
        if (!ok) fail("bad wiring line: %s", line, 2);
    }
    fclose(in);
    if (!n_fmus || !have_run) fail("%s: needs fmu lines and a run line", file, 2);
    if (*plant < 0 || *plant >= n_fmus) fail("%s: the plant line names an FMU not listed", file, 2);
    for (int k = 0; k < n_conns; k++)
        if (conns[k].src >= n_fmus || conns[k].dst >= n_fmus || conns[k].src < 0 || conns[k].dst < 0)
            fail("%s: a conn line names an FMU that is not listed", file, 2);
    for (int k = 0; k < n_recs; k++)
        if (recs[k].fmu >= n_fmus || recs[k].fmu < 0)
            fail("%s: a record line names an FMU that is not listed", file, 2);
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s WIRING_FILE\n", argv[0]);
        return 2;
    }
    double t0 = 0, t_stop = 0, step = 0;
    int events = 1, plant_index = 0;
#ifdef _WIN32
    _setmode(_fileno(stdout), _O_BINARY);     /* "\n" rows, as on Linux */
#endif
    read_wiring(argv[1], &t0, &t_stop, &step, &events, &plant_index);

    for (int i = 0; i < n_fmus; i++) load(&fmus[i], events);
    for (int i = 0; i < n_starts; i++) set_start(i);
    for (int i = 0; i < n_fmus; i++)
        check(fmus[i].enter_init(fmus[i].c, fmi3False, 0.0, t0, fmi3True, t_stop),
              "fmi3EnterInitializationMode", &fmus[i]);
    for (int pass = 0; pass < n_fmus; pass++) transfer_all();
    for (int i = 0; i < n_fmus; i++) {
        check(fmus[i].exit_init(fmus[i].c), "fmi3ExitInitializationMode", &fmus[i]);
        if (events) settle_discrete_states(&fmus[i]);   /* it is in Event Mode now */
    }
    transfer_all();

    printf("time");
    for (int i = 0; i < n_recs; i++) printf(",%s", recs[i].name);
    printf("\n");
    record(t0);

    double w0 = wall_seconds();
    long points = 1;
    double t = t0;
    if (events) {
        Fmu *plant = &fmus[plant_index];
        fmi3Boolean pending = fmi3False;
        while (t < t_stop) {
            if (pending) {
                for (int i = 0; i < n_fmus; i++) {
                    check(fmus[i].enter_event(fmus[i].c), "fmi3EnterEventMode", &fmus[i]);
                    settle_discrete_states(&fmus[i]);
                }
                transfer_all();
            }
            double end = t + step < t_stop ? t + step : t_stop;
            if (t_stop - end < STOP_MARGIN) end = t_stop;
            double reached = do_step(plant, t, end - t, &pending);
            if (!(reached > t)) fail("%s made no progress in fmi3DoStep", plant->name, 6);
            for (int i = 0; i < n_fmus; i++) {
                fmi3Boolean ignored;
                /* only the plant's events set the communication points */
                if (&fmus[i] != plant && do_step(&fmus[i], t, reached - t, &ignored) < reached)
                    fail("%s returned early: only the plant line's FMU may", fmus[i].name, 6);
            }
            transfer_all();
            t = reached;
            record(t);
            points++;
        }
    } else {
        long n_steps = (long)((t_stop - t0) / step + 0.5);
        if (n_steps < 1) n_steps = 1;
        if (t0 + n_steps * step < t_stop - 1e-9 * step) n_steps++;
        for (long k = 1; k <= n_steps; k++) {
            double t_next = k == n_steps || t0 + k * step > t_stop ? t_stop : t0 + k * step;
            for (int i = 0; i < n_fmus; i++) {
                fmi3Boolean ignored;
                do_step(&fmus[i], t, t_next - t, &ignored);
                transfer(i);
            }
            t = t_next;
            record(t);
            points++;
        }
    }
    double w1 = wall_seconds();
    fflush(stdout);
    fprintf(stderr, "fmi3_host: mode=%s communication_points=%ld loop_wall_s=%.6f\n",
            events ? "events" : "fixed", points,
            w1 - w0);

    for (int i = 0; i < n_fmus; i++) {
        check(fmus[i].terminate(fmus[i].c), "fmi3Terminate", &fmus[i]);
        fmus[i].free_instance(fmus[i].c);
        library_close(fmus[i].lib);
    }
    return 0;
}
