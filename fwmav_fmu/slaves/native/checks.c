/* The argument checks both FMI API files make (fmi2_functions.c, fmi3_functions.c): value
 * references and their types, what may be set and when, ranges, the state machine's
 * refusals, the resource location. Each refusal is one log line naming the function and
 * what was wrong (FMI 2.0 and 3.0 share the status numbers: 3 is Error). */
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fwmav_export.h"

enum { ERROR_STATUS = 3 };

static const char *const TYPE_NAMES[2][4] = {{"Real", "Integer", "Boolean", "String"},
                                            {"Float64", "Int32", "Boolean", "String"}};

/* FMI 3.0 calls the state after a step Step Mode. */
static const char *state_name(State s, int fmi3)
{
    return fmi3 && s == S_STEP_COMPLETE ? "step mode" : fw_state_name(s);
}

int fw_illegal_state(Instance *inst, const char *fname, int mask)
{
    char allowed[200] = "";
    int v3 = fw_model_of(inst)->fmi_version == 3;
    for (int bit = 1; bit <= S_EVENT; bit <<= 1)
        if (mask & bit) {
            size_t used = strlen(allowed);
            snprintf(allowed + used, sizeof allowed - used, "%s%s", used ? ", " : "",
                     state_name((State)bit, v3));
        }
    fw_log(inst, ERROR_STATUS, "%s: not allowed in state '%s' (allowed in: %s)", fname,
           state_name(fw_state(inst), v3), allowed[0] ? allowed : "none");
    return ERROR_STATUS;
}

/* The arguments' names in the caller's version: vr, nvr, value (FMI 2.0) or
 * valueReferences, nValueReferences, values (FMI 3.0). */
static const char *const ARRAY_NAMES[2][3] = {{"vr", "nvr", "value"},
                                              {"valueReferences", "nValueReferences", "values"}};

/* NULL arrays with nvr > 0, unknown value references, a type that is not `type`. */
int fw_bad_references(Instance *inst, const char *fname, const unsigned vr[],
                          size_t nvr, const void *values, VarType type)
{
    const Model *model = fw_model_of(inst);
    if (nvr && (!vr || !values)) {
        const char *const *names = ARRAY_NAMES[model->fmi_version == 3];
        fw_log(inst, ERROR_STATUS, "%s: %s is NULL with %s = %zu", fname, names[vr ? 2 : 0],
               names[1], nvr);
        return 1;
    }
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= model->n_vars) {
            fw_log(inst, ERROR_STATUS, "%s: value reference %u does not exist (this FMU has 0 .. %zu)",
                   fname, vr[i], model->n_vars - 1);
            return 1;
        }
        const Variable *v = &model->vars[vr[i]];
        if (v->type != type) {
            int v3 = model->fmi_version == 3;
            fw_log(inst, ERROR_STATUS, "%s: value reference %u is %s, of type %s, not %s", fname,
                   vr[i], v->name, TYPE_NAMES[v3][v->type], TYPE_NAMES[v3][type]);
            return 1;
        }
    }
    return 0;
}

/* What may be set, and when (FMI 2.0 section 4.2.4, FMI 3.0 section 2.3.3): inputs and tunable parameters up to
 * and in step mode; fixed parameters only before fmi2ExitInitializationMode; outputs,
 * locals, calculated parameters and constants never. */
int fw_not_settable(Instance *inst, const char *fname, const unsigned vr[], size_t nvr)
{
    const Model *model = fw_model_of(inst);
    State state = fw_state(inst);
    for (size_t i = 0; i < nvr; i++) {
        const Variable *v = &model->vars[vr[i]];
        const char *why = NULL;
        if (v->variability == V_CONSTANT) why = "is a constant";
        else if (v->causality == C_OUTPUT) why = "is an output: the FMU computes it";
        else if (v->causality == C_CALCULATED) why = "is a calculated parameter: the FMU computes it";
        else if (v->causality == C_LOCAL || v->causality == C_INDEPENDENT) why = "is not an input or a parameter";
        else if (v->causality == C_PARAMETER && v->variability == V_FIXED &&
                 !(state & (S_INSTANTIATED | S_INITIALIZATION)))
            why = model->fmi_version == 3
                      ? "is a fixed parameter: set it before fmi3ExitInitializationMode"
                      : "is a fixed parameter: set it before fmi2ExitInitializationMode";
        if (why) {
            fw_log(inst, ERROR_STATUS, "%s: %s (value reference %u) %s", fname, v->name, vr[i], why);
            return 1;
        }
    }
    return 0;
}

/* The shortest decimal that reads back as x, without an exponent where %g would not need
 * one for its integer digits (10, not 1e+01). */
static const char *shortest(double x, char buf[32])
{
    int digits = 1;
    for (; digits < 17; digits++) {
        snprintf(buf, 32, "%.*g", digits, x);
        if (strtod(buf, NULL) == x) break;
    }
    if (isfinite(x) && fabs(x) >= 1 && fabs(x) < 1e15)
        digits = (int)fmax(digits, floor(log10(fabs(x))) + 1);
    snprintf(buf, 32, "%.*g", digits, x);
    return buf;
}

/* NaN and infinities, then values outside the modelDescription's min/max (FMI 2.0 section
 * 2.2.7, FMI 3.0 section 2.4.7.5). NaN compares false with both bounds, so it is tested on
 * its own: no parameter or input of these models takes a non-finite value. A refusal sets
 * nothing and leaves the instance's state as it was (the layer's rule for a refused call). */
int fw_out_of_range(Instance *inst, const char *fname, const unsigned vr[],
                        size_t nvr, const double values[], const int ints[])
{
    const Model *model = fw_model_of(inst);
    for (size_t i = 0; i < nvr; i++) {
        const Variable *v = &model->vars[vr[i]];
        double x = values ? values[i] : (double)ints[i];
        if (!isfinite(x)) {
            char a[32];
            fw_log(inst, ERROR_STATUS, "%s: %s = %s: must be a finite number (value reference "
                   "%u; NaN and infinities are refused)", fname, v->name, shortest(x, a), vr[i]);
            return 1;
        }
        if (x < v->min || x > v->max) {
            char a[32], b[32], c[32];
            fw_log(inst, ERROR_STATUS, "%s: %s = %s is outside its range [%s, %s] (the "
                   "modelDescription's min and max)", fname, v->name, shortest(x, a),
                   shortest(v->min, b), shortest(v->max, c));
            return 1;
        }
    }
    return 0;
}

/* FMI 2.0 section 2.1.6 (fmi2SetupExperiment): with stopTimeDefined, "if the environment
 * tries to compute past stopTime the FMU has to return fmi2Error": a step with
 * currentCommunicationPoint + communicationStepSize > stopTime is refused (FMI 3.0 section
 * 2.3.2, fmi3EnterInitializationMode's stopTime, the same with fmi3Error). Rounding
 * allowance: an end up to STOP_TOLERANCE * max(1 s, |stopTime|) past it is taken (a host
 * that sums its steps lands a few ulps off). */
#define STOP_TOLERANCE 1e-12

int fw_past_stop_time(Instance *inst, const char *fname, double t, double h)
{
    double stop = fw_stop_time(inst);
    if (!(t + h > stop + STOP_TOLERANCE * fmax(1.0, fabs(stop)))) return 0;
    fw_log(inst, ERROR_STATUS, "%s: currentCommunicationPoint + communicationStepSize = %.17g s "
           "is past the stop time %.17g s defined in %s (stopTimeDefined; allowed: %g of it "
           "for rounding)", fname, t + h, stop,
           fw_model_of(inst)->fmi_version == 3 ? "fmi3EnterInitializationMode" : "fmi2SetupExperiment",
           STOP_TOLERANCE * fmax(1.0, fabs(stop)));
    return 1;
}

static int hex(char c)
{
    return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* fmuResourceLocation -> a folder: "file:///a%20b/resources/", "file://localhost/...",
 * "file:/..." are URIs (percent-decoded); "/a b/resources" is a plain path (as it is).
 * Returns a malloc'ed path, or NULL with a message. */
/* C:\... , C:/... or \\server\share (a Windows host's resource folder; FMI 3.0 hands over
 * a native path) */
static int absolute_windows_path(const char *s)
{
#ifdef _WIN32
    int drive = ((s[0] >= 'A' && s[0] <= 'Z') || (s[0] >= 'a' && s[0] <= 'z')) && s[1] == ':' &&
                (s[2] == '\\' || s[2] == '/');
    return drive || (s[0] == '\\' && s[1] == '\\');
#else
    (void)s;
    return 0;
#endif
}

char *fw_resources_path(const char *location, char *why, size_t nwhy)
{
    const char *s = location;
    int uri = !strncmp(s, "file:", 5);
    if (!strncmp(s, "file://", 7)) {
        s += 7;
        if (!strncmp(s, "localhost/", 10)) {
            s += 9;
        } else if (*s != '/') {
            snprintf(why, nwhy, "fmuResourceLocation %s is on another host: only local files "
                     "are supported", location);
            return NULL;
        }
    } else if (uri) {
        s += 5;
    }
#ifdef _WIN32
    if (uri && s[0] == '/' && absolute_windows_path(s + 1)) s++; /* file:///C:/x is C:/x (RFC 8089) */
#endif
    if (s[0] != '/' && !absolute_windows_path(s)) {
        snprintf(why, nwhy, "fmuResourceLocation '%s' is neither an absolute file URI nor an "
                 "absolute path", location);
        return NULL;
    }
    char *out = malloc(strlen(s) + 1);
    if (!out) {
        snprintf(why, nwhy, "out of memory");
        return NULL;
    }
    size_t j = 0;
    for (; *s; s++) {
        if (uri && s[0] == '%') {
            int hi = hex(s[1]), lo = hi >= 0 ? hex(s[2]) : -1;
            if (lo < 0 || (hi == 0 && lo == 0)) {
                snprintf(why, nwhy, "fmuResourceLocation %s: '%%' is not followed by two hex "
                         "digits of a character other than NUL", location);
                free(out);
                return NULL;
            }
            out[j++] = (char)(hi * 16 + lo);
            s += 2;
        } else {
            out[j++] = *s;
        }
    }
    out[j] = 0;
    while (j > 1 && out[j - 1] == '/') out[--j] = 0;
    return out;
}

char *fw_no_resources(char *why, size_t nwhy)
{
    char *none = calloc(1, 1);
    if (!none) snprintf(why, nwhy, "out of memory");
    return none;
}
