/* A minimal FMI 2.0 Co-Simulation host in C, for the tests: no Python of its own.
 *
 * It loads the FMUs named in a wiring file (written by the test from the scenario), runs
 * them with the orchestrator's Jacobi fixed-step procedure, and prints the recorded
 * variables at every communication point as CSV on stdout.
 *
 * Wiring file, one item a line:
 *   fmu <unzipdir> <modelIdentifier> <guid> <instanceName>
 *   start <fmu index> s|r <vr> <value>        (a String or Real start value)
 *   conn <src fmu> <src vr> <dst fmu> <dst vr> (Real connections)
 *   record <fmu> <vr> <column name>
 *   run <start time> <stop time> <step>
 *
 * Procedure (fwmav_cosim/master.py, Jacobi): instantiate all, setupExperiment, start
 * values, enterInitializationMode, propagate the connections once per FMU, exit
 * initialisation, propagate once more; then per step: doStep every FMU from the values of
 * the step's start, then read all outputs, then write all inputs.
 *
 * Portable: on Linux (and other POSIX systems) it dlopen()s binaries/linux64/<id>.so; built
 * for Windows (e.g. x86_64-w64-mingw32-gcc, also run under wine) it LoadLibrary()s
 * binaries/win64/<id>.dll, and <unzipdir> is a Windows path (Z:\tmp\... under wine). The
 * resource location is the file URI of <unzipdir>/resources either way (file:///tmp/x/...,
 * file:///Z:/tmp/x/...), its characters other than [A-Za-z0-9-._~/:] percent-encoded.
 */
#ifdef _WIN32
#define __USE_MINGW_ANSI_STDIO 1    /* C99 printf ("%.17g" as on Linux) with mingw-w64 */
#include <fcntl.h>
#include <io.h>
#include <windows.h>
#else
#include <dlfcn.h>
#endif
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifdef _WIN32
#define PLATFORM_FOLDER "win64"
#define LIBRARY_SUFFIX ".dll"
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
#else
#define PLATFORM_FOLDER "linux64"
#define LIBRARY_SUFFIX ".so"
typedef void *Library;
static Library library_open(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *library_symbol(Library lib, const char *sym) { return dlsym(lib, sym); }
static void library_close(Library lib) { dlclose(lib); }
static const char *library_error(void)
{
    const char *e = dlerror();
    return e ? e : "unknown error";
}
#endif

#define MAX_FMUS 8
#define MAX_ITEMS 256

typedef struct {
    Library lib;
    fmi2Component c;
    char dir[2048], id[256], guid[256], name[256];
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2DoStepTYPE *do_step;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2SetStringTYPE *set_string;
} Fmu;

static Fmu fmus[MAX_FMUS];
static int n_fmus;
static struct { int src, dst; fmi2ValueReference svr, dvr; double value; } conns[MAX_ITEMS];
static int n_conns;
static struct { int fmu; fmi2ValueReference vr; char name[128]; } recs[MAX_ITEMS];
static int n_recs;
static struct { int fmu; char type; fmi2ValueReference vr; char value[512]; } starts[MAX_ITEMS];
static int n_starts;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%s] %s (%d): ", name ? name : "", category ? category : "", (int)status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static void *need(Library lib, const char *sym)
{
    void *f = library_symbol(lib, sym);
    if (!f) {
        fprintf(stderr, "host: missing %s: %s\n", sym, library_error());
        exit(3);
    }
    return f;
}

/* The file URI of the folder dir + "/resources" (a POSIX or a Windows absolute path). */
static void resource_uri(char *out, size_t size, const char *dir)
{
    static const char keep[] = "-._~/:";
    size_t j = (size_t)snprintf(out, size, dir[0] == '/' ? "file://" : "file:///");
    char path[2200];
    snprintf(path, sizeof path, "%s/resources", dir);
    for (const char *s = path; *s && j + 4 < size; s++) {
        unsigned char c = (unsigned char)*s;
        if (c == '\\') c = '/';
        if ((c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') ||
            (c && strchr(keep, c)))
            out[j++] = (char)c;
        else
            j += (size_t)snprintf(out + j, size - j, "%%%02X", c);
    }
    out[j] = 0;
}

static void check(fmi2Status s, const char *what, Fmu *f)
{
    if (s > fmi2Warning) {
        fprintf(stderr, "host: %s of %s returned status %d\n", what, f->name, (int)s);
        exit(4);
    }
}

static void propagate(void)
{
    for (int i = 0; i < n_conns; i++)
        check(fmus[conns[i].src].get_real(fmus[conns[i].src].c, &conns[i].svr, 1, &conns[i].value),
              "fmi2GetReal", &fmus[conns[i].src]);
    for (int i = 0; i < n_conns; i++)
        check(fmus[conns[i].dst].set_real(fmus[conns[i].dst].c, &conns[i].dvr, 1, &conns[i].value),
              "fmi2SetReal", &fmus[conns[i].dst]);
}

static void record(double t)
{
    printf("%.17g", t);
    for (int i = 0; i < n_recs; i++) {
        double v;
        check(fmus[recs[i].fmu].get_real(fmus[recs[i].fmu].c, &recs[i].vr, 1, &v), "fmi2GetReal",
              &fmus[recs[i].fmu]);
        printf(",%.17g", v);
    }
    printf("\n");
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s WIRING_FILE\n", argv[0]);
        return 2;
    }
#ifdef _WIN32
    _setmode(_fileno(stdout), _O_BINARY);     /* "\n" rows, as on Linux */
#endif
    FILE *in = fopen(argv[1], "r");
    if (!in) {
        perror(argv[1]);
        return 2;
    }
    char line[4096];
    double t0 = 0, t_stop = 0, step = 0;
    while (fgets(line, sizeof line, in)) {
        line[strcspn(line, "\n")] = 0;
        if (!strncmp(line, "fmu ", 4)) {
            Fmu *f = &fmus[n_fmus++];
            sscanf(line + 4, "%2047s %255s %255s %255s", f->dir, f->id, f->guid, f->name);
        } else if (!strncmp(line, "start ", 6)) {
            int n = 0;
            sscanf(line + 6, "%d %c %u %n", &starts[n_starts].fmu, &starts[n_starts].type,
                   &starts[n_starts].vr, &n);
            snprintf(starts[n_starts].value, sizeof starts[0].value, "%s", line + 6 + n);
            n_starts++;
        } else if (!strncmp(line, "conn ", 5)) {
            sscanf(line + 5, "%d %u %d %u", &conns[n_conns].src, &conns[n_conns].svr,
                   &conns[n_conns].dst, &conns[n_conns].dvr);
            n_conns++;
        } else if (!strncmp(line, "record ", 7)) {
            sscanf(line + 7, "%d %u %127s", &recs[n_recs].fmu, &recs[n_recs].vr, recs[n_recs].name);
            n_recs++;
        } else if (!strncmp(line, "run ", 4)) {
            sscanf(line + 4, "%lf %lf %lf", &t0, &t_stop, &step);
        }
    }
    fclose(in);

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    for (int i = 0; i < n_fmus; i++) {
        Fmu *f = &fmus[i];
        char path[4096], uri[4200];
        snprintf(path, sizeof path, "%s/binaries/" PLATFORM_FOLDER "/%s" LIBRARY_SUFFIX, f->dir,
                 f->id);
#ifdef _WIN32
        for (char *p = path; *p; p++)
            if (*p == '/') *p = '\\';
#endif
        f->lib = library_open(path);
        if (!f->lib) {
            fprintf(stderr, "host: cannot load %s: %s\n", path, library_error());
            return 3;
        }
        f->instantiate = need(f->lib, "fmi2Instantiate");
        f->free_instance = need(f->lib, "fmi2FreeInstance");
        f->setup = need(f->lib, "fmi2SetupExperiment");
        f->enter_init = need(f->lib, "fmi2EnterInitializationMode");
        f->exit_init = need(f->lib, "fmi2ExitInitializationMode");
        f->terminate = need(f->lib, "fmi2Terminate");
        f->do_step = need(f->lib, "fmi2DoStep");
        f->get_real = need(f->lib, "fmi2GetReal");
        f->set_real = need(f->lib, "fmi2SetReal");
        f->set_string = need(f->lib, "fmi2SetString");
        resource_uri(uri, sizeof uri, f->dir);
        f->c = f->instantiate(f->name, fmi2CoSimulation, f->guid, uri, &callbacks, fmi2False, fmi2False);
        if (!f->c) {
            fprintf(stderr, "host: fmi2Instantiate of %s returned NULL\n", f->name);
            return 5;
        }
        check(f->setup(f->c, fmi2False, 0.0, t0, fmi2True, t_stop), "fmi2SetupExperiment", f);
    }
    for (int i = 0; i < n_starts; i++) {
        Fmu *f = &fmus[starts[i].fmu];
        if (starts[i].type == 's') {
            fmi2String s = starts[i].value;
            check(f->set_string(f->c, &starts[i].vr, 1, &s), "fmi2SetString", f);
        } else {
            double v = strtod(starts[i].value, NULL);
            check(f->set_real(f->c, &starts[i].vr, 1, &v), "fmi2SetReal", f);
        }
    }
    for (int i = 0; i < n_fmus; i++) check(fmus[i].enter_init(fmus[i].c), "fmi2EnterInitializationMode", &fmus[i]);
    for (int pass = 0; pass < n_fmus; pass++) propagate();
    for (int i = 0; i < n_fmus; i++) check(fmus[i].exit_init(fmus[i].c), "fmi2ExitInitializationMode", &fmus[i]);
    propagate();

    printf("time");
    for (int i = 0; i < n_recs; i++) printf(",%s", recs[i].name);
    printf("\n");
    record(t0);
    long n_steps = (long)(((t_stop - t0) / step) + 0.5);
    double t = t0;
    for (long k = 1; k <= n_steps; k++) {
        double t_next = k == n_steps ? t_stop : t0 + k * step;
        for (int i = 0; i < n_fmus; i++) check(fmus[i].do_step(fmus[i].c, t, t_next - t, fmi2True), "fmi2DoStep", &fmus[i]);
        propagate();
        t = t_next;
        record(t);
    }
    for (int i = 0; i < n_fmus; i++) {
        check(fmus[i].terminate(fmus[i].c), "fmi2Terminate", &fmus[i]);
        fmus[i].free_instance(fmus[i].c);
        library_close(fmus[i].lib);
    }
    return 0;
}
