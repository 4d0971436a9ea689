/* serial_host.c: a C host that serializes an FMU state to a file and reads it back in
 * another process (FMI 2.0). Run by tests/test_serialized_state.py.
 *
 *   serial_host save DIR MODEL_IDENTIFIER GUID VR FILE M
 *       instantiate, initialise, 12 steps of 1 ms, fmi2GetFMUstate, fmi2SerializedFMUstateSize,
 *       fmi2SerializeFMUstate into FILE, then M more steps, printing "value <VR's %.17g>" after
 *       each.
 *   serial_host load DIR MODEL_IDENTIFIER GUID VR FILE M
 *       a fresh instance, initialised, fmi2DeSerializeFMUstate of FILE, fmi2SetFMUstate, M
 *       steps from t = 12 ms, printing the same lines. A refused blob: "refused" and the log
 *       line, then the instance must still step (exit 4).
 *
 * Exit codes: 0 done; 1 a call failed; 2 usage or file error; 3 cannot load; 4 the blob was
 * refused and the instance still stepped afterwards.
 *
 * Build: cc -std=c11 -Wall -Wextra -O2 -I<fmpy>/c-code -o serial_host serial_host.c -ldl
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define N_BEFORE 12
#define H 1e-3

static int log_lines;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env, (void)category;
    log_lines++;
    va_list ap;
    va_start(ap, message);
    printf("log %s %d ", name, (int)status);
    vprintf(message, ap);
    printf("\n");
    va_end(ap);
}

#define SYM(name) name##TYPE *name = (name##TYPE *)dlsym(lib, #name); \
    if (!name) { fprintf(stderr, "no symbol %s\n", #name); return 3; }

int main(int argc, char **argv)
{
    if (argc != 8) {
        fprintf(stderr, "usage: serial_host save|load DIR ID GUID VR FILE M\n");
        return 2;
    }
    int save = !strcmp(argv[1], "save");
    const char *dir = argv[2], *id = argv[3], *guid = argv[4], *file = argv[6];
    fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[5], NULL, 10);
    int m = atoi(argv[7]);
    char path[4096], uri[4200];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, id);
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 3;
    }
    SYM(fmi2Instantiate) SYM(fmi2SetupExperiment) SYM(fmi2EnterInitializationMode)
    SYM(fmi2ExitInitializationMode) SYM(fmi2DoStep) SYM(fmi2GetReal) SYM(fmi2GetFMUstate)
    SYM(fmi2SetFMUstate) SYM(fmi2FreeFMUstate) SYM(fmi2SerializedFMUstateSize)
    SYM(fmi2SerializeFMUstate) SYM(fmi2DeSerializeFMUstate) SYM(fmi2Terminate) SYM(fmi2FreeInstance)
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate(save ? "saver" : "loader", fmi2CoSimulation, guid, uri,
                                      &callbacks, fmi2False, fmi2False);
    if (!c) return 1;
    if (fmi2SetupExperiment(c, fmi2False, 0, 0.0, fmi2False, 0) != fmi2OK ||
        fmi2EnterInitializationMode(c) != fmi2OK || fmi2ExitInitializationMode(c) != fmi2OK)
        return 1;
    double t = 0.0;
    fmi2FMUstate state = NULL;
    if (save) {
        for (int k = 0; k < N_BEFORE; k++, t += H)
            if (fmi2DoStep(c, t, H, fmi2True) != fmi2OK) return 1;
        size_t size = 0;
        if (fmi2GetFMUstate(c, &state) != fmi2OK || fmi2SerializedFMUstateSize(c, state, &size) != fmi2OK)
            return 1;
        fmi2Byte *blob = malloc(size);
        if (!blob || fmi2SerializeFMUstate(c, state, blob, size) != fmi2OK) return 1;
        FILE *f = fopen(file, "wb");
        if (!f || fwrite(blob, 1, size, f) != size || fclose(f) != 0) return 2;
        free(blob);
        printf("saved %zu bytes\n", size);
    } else {
        FILE *f = fopen(file, "rb");
        if (!f) return 2;
        fseek(f, 0, SEEK_END);
        long size = ftell(f);
        fseek(f, 0, SEEK_SET);
        fmi2Byte *blob = malloc(size ? (size_t)size : 1);
        if (!blob || fread(blob, 1, (size_t)size, f) != (size_t)size) return 2;
        fclose(f);
        int before = log_lines;
        if (fmi2DeSerializeFMUstate(c, blob, (size_t)size, &state) != fmi2OK) {
            printf("refused with %d log line(s)\n", log_lines - before);
            if (log_lines - before != 1 || state) return 1;
            return fmi2DoStep(c, 0.0, H, fmi2True) == fmi2OK ? 4 : 1;
        }
        free(blob);
        if (fmi2SetFMUstate(c, state) != fmi2OK) return 1;
        t = N_BEFORE * H;
    }
    /* the same time arithmetic as the saver's loop: t is the sum of N_BEFORE steps */
    if (!save) {
        t = 0.0;
        for (int k = 0; k < N_BEFORE; k++) t += H;
    }
    for (int k = 0; k < m; k++, t += H) {
        double value;
        if (fmi2DoStep(c, t, H, fmi2True) != fmi2OK || fmi2GetReal(c, &vr, 1, &value) != fmi2OK)
            return 1;
        printf("value %.17g\n", value);
    }
    fmi2FreeFMUstate(c, &state);
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    dlclose(lib);
    return 0;
}
