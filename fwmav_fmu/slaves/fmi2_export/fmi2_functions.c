/* The FMI 2.0 Co-Simulation API of the fwmav-cosim FMUs: a thin file over the core
 * (fwmav_export.h). Every function checks, in this order, the instance pointer, the
 * instance's state against the FMI 2.0 state machine (section 4.2.4; the masks below are
 * its table), then its arguments (NULL arrays, value references, causality and variability
 * of what is set, the communication point), and refuses with fmi2Error and one log line
 * that names the function and what was wrong. A refusal leaves the state as it was; a
 * failure of the model itself (an initialisation, a step, a reset) puts the instance in the
 * error state, from which only fmi2Reset, fmi2FreeInstance, the getters and the FMU-state
 * calls are allowed.
 */
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fwmav_export.h"

#define ANY_STATE (S_INSTANTIATED | S_INITIALIZATION | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)
#define MASK_fmi2SetDebugLogging ANY_STATE
#define MASK_fmi2SetupExperiment S_INSTANTIATED
#define MASK_fmi2EnterInitializationMode S_INSTANTIATED
#define MASK_fmi2ExitInitializationMode S_INITIALIZATION
#define MASK_fmi2Terminate (S_STEP_COMPLETE | S_STEP_FAILED)
#define MASK_fmi2Reset ANY_STATE
#define MASK_fmi2Get (S_INITIALIZATION | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)
#define MASK_fmi2Set (S_INSTANTIATED | S_INITIALIZATION | S_STEP_COMPLETE)
#define MASK_fmi2FMUstate ANY_STATE
#define MASK_fmi2DoStep S_STEP_COMPLETE

/* A communication point may differ from where the last step ended by this much, relative
 * to max(1 s, the time), and by at most half the step: hosts that compute t = t0 + k h
 * instead of adding steps differ by a few ulps; a repeated or skipped step by a whole one. */
#define TIME_TOLERANCE 1e-9

static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};

#define INSTANCE(c, mask, fname)                                                              \
    Instance *inst = (Instance *)(c);                                                        \
    if (!inst) return fmi2Error;                                                             \
    if (!(fw_state(inst) & (mask))) return illegal_state(inst, fname, (mask));

static fmi2Status illegal_state(Instance *inst, const char *fname, int mask)
{
    char allowed[160] = "";
    for (int bit = 1; bit <= S_ERROR; bit <<= 1)
        if (mask & bit) {
            size_t used = strlen(allowed);
            snprintf(allowed + used, sizeof allowed - used, "%s%s", used ? ", " : "", fw_state_name((State)bit));
        }
    fw_log(inst, fmi2Error, "%s: not allowed in state '%s' (allowed in: %s)", fname,
           fw_state_name(fw_state(inst)), allowed[0] ? allowed : "none");
    return fmi2Error;
}

/* NULL arrays with nvr > 0, unknown value references, a type that is not `type`. */
static int bad_references(Instance *inst, const char *fname, const fmi2ValueReference vr[],
                          size_t nvr, const void *values, VarType type)
{
    if (nvr && (!vr || !values)) {
        fw_log(inst, fmi2Error, "%s: %s is NULL with nvr = %zu", fname, vr ? "value" : "vr", nvr);
        return 1;
    }
    const Model *model = fw_model_of(inst);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= model->n_vars) {
            fw_log(inst, fmi2Error, "%s: value reference %u does not exist (this FMU has 0 .. %zu)",
                   fname, vr[i], model->n_vars - 1);
            return 1;
        }
        const Variable *v = &model->vars[vr[i]];
        if (v->type != type) {
            fw_log(inst, fmi2Error, "%s: value reference %u is %s, a %s variable, not %s", fname,
                   vr[i], v->name, TYPE_NAMES[v->type], TYPE_NAMES[type]);
            return 1;
        }
    }
    return 0;
}

/* What may be set, and when (FMI 2.0 section 4.2.4): inputs and tunable parameters up to
 * and in step mode; fixed parameters only before fmi2ExitInitializationMode; outputs,
 * locals, calculated parameters and constants never. */
static int not_settable(Instance *inst, const char *fname, const fmi2ValueReference vr[], size_t nvr)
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
            why = "is a fixed parameter: set it before fmi2ExitInitializationMode";
        if (why) {
            fw_log(inst, fmi2Error, "%s: %s (value reference %u) %s", fname, v->name, vr[i], why);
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

/* Values outside the modelDescription's min/max (FMI 2.0 section 2.2.7). */
static int out_of_range(Instance *inst, const char *fname, const fmi2ValueReference vr[],
                        size_t nvr, const double values[], const int ints[])
{
    const Model *model = fw_model_of(inst);
    for (size_t i = 0; i < nvr; i++) {
        const Variable *v = &model->vars[vr[i]];
        double x = values ? values[i] : (double)ints[i];
        if (x < v->min || x > v->max) {
            char a[32], b[32], c[32];
            fw_log(inst, fmi2Error, "%s: %s = %s is outside its range [%s, %s] (the "
                   "modelDescription's min and max)", fname, v->name, shortest(x, a),
                   shortest(v->min, b), shortest(v->max, c));
            return 1;
        }
    }
    return 0;
}

/* ---- instance life ----------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

static int hex(char c)
{
    return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* fmuResourceLocation -> a folder: "file:///a%20b/resources/", "file://localhost/...",
 * "file:/..." are URIs (percent-decoded); "/a b/resources" is a plain path (as it is).
 * Returns a malloc'ed path, or NULL with a message. */
static char *resources_path(const char *location, char *why, size_t nwhy)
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
    if (s[0] != '/') {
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

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    /* fmi2CallbackLogger and fw_logger differ only in int vs fmi2Status (an int-sized enum) */
    fw_logger logger = functions ? (fw_logger)(void (*)(void))functions->logger : NULL;
    void *env = functions ? functions->componentEnvironment : NULL;
    const char *name = instanceName && *instanceName ? instanceName : "?";
    char why[4400];
    if (!instanceName || !*instanceName) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: instanceName is empty or NULL");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: fmuType %d is not fmi2CoSimulation: "
                  "this FMU supports Co-Simulation only", (int)fmuType);
        return NULL;
    }
    if (!fmuResourceLocation) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: fmuResourceLocation is NULL");
        return NULL;
    }
    char *resources = resources_path(fmuResourceLocation, why, sizeof why);
    if (!resources) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: %s", why);
        return NULL;
    }
    const Model *model = fw_model_acquire(resources, why, sizeof why);
    Instance *inst = NULL;
    if (!model) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: %s", why);
    } else if (!fmuGUID || strcmp(fmuGUID, model->guid) != 0) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: fmuGUID %s is not this FMU's "
                  "guid %s (is the modelDescription.xml from another build?)",
                  fmuGUID ? fmuGUID : "(NULL)", model->guid);
    } else {
        inst = fw_instantiate(name, resources, model, logger, env, visible, loggingOn);
    }
    if (!inst && model) fw_model_release();
    free(resources);
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    if (!inst) return;
    fw_free(inst);
    fw_model_release();
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    INSTANCE(c, MASK_fmi2SetDebugLogging, "fmi2SetDebugLogging")
    if (nCategories && !categories) {
        fw_log(inst, fmi2Error, "fmi2SetDebugLogging: categories is NULL with nCategories = %zu", nCategories);
        return fmi2Error;
    }
    return (fmi2Status)fw_set_debug_logging(inst, loggingOn, nCategories, categories);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    INSTANCE(c, MASK_fmi2SetupExperiment, "fmi2SetupExperiment")
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        fw_log(inst, fmi2Error, "fmi2SetupExperiment: startTime = %g, stopTime = %g: need a finite "
               "start and a stop time not before it", startTime, stopTime);
        return fmi2Error;
    }
    return (fmi2Status)fw_setup_experiment(inst, toleranceDefined, tolerance, startTime,
                                           stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    INSTANCE(c, MASK_fmi2EnterInitializationMode, "fmi2EnterInitializationMode")
    return (fmi2Status)fw_enter_initialization(inst);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    INSTANCE(c, MASK_fmi2ExitInitializationMode, "fmi2ExitInitializationMode")
    return (fmi2Status)fw_exit_initialization(inst);
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    INSTANCE(c, MASK_fmi2Terminate, "fmi2Terminate")
    return (fmi2Status)fw_terminate(inst);
}

fmi2Status fmi2Reset(fmi2Component c)
{
    INSTANCE(c, MASK_fmi2Reset, "fmi2Reset")
    return (fmi2Status)fw_reset(inst);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    INSTANCE(c, MASK_fmi2DoStep, "fmi2DoStep")
    double t = currentCommunicationPoint, h = communicationStepSize, now = fw_time(inst);
    if (!(h > 0) || !isfinite(h)) {
        fw_log(inst, fmi2Error, "fmi2DoStep: communicationStepSize = %g s: must be > 0 and finite", h);
        return fmi2Error;
    }
    double tolerance = fmin(TIME_TOLERANCE * fmax(1.0, fabs(now)), 0.5 * h);
    if (!(fabs(t - now) <= tolerance)) {
        fw_log(inst, fmi2Error, "fmi2DoStep: currentCommunicationPoint = %.17g s, but the instance "
               "is at %.17g s: each step starts where the last one ended (to within %g s)", t, now,
               tolerance);
        return fmi2Error;
    }
    return (fmi2Status)fw_do_step(inst, t, h);
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    INSTANCE(c, 0, "fmi2CancelStep") /* fmi2DoStep is synchronous: never a step to cancel */
    return fmi2Error;
}

/* ---- values -------------------------------------------------------------------------------- */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    INSTANCE(c, MASK_fmi2Get, "fmi2GetReal")
    if (bad_references(inst, "fmi2GetReal", vr, nvr, value, T_REAL)) return fmi2Error;
    return nvr ? (fmi2Status)fw_get_reals(inst, vr, nvr, value) : fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    INSTANCE(c, MASK_fmi2Set, "fmi2SetReal")
    if (bad_references(inst, "fmi2SetReal", vr, nvr, value, T_REAL) ||
        not_settable(inst, "fmi2SetReal", vr, nvr) ||
        out_of_range(inst, "fmi2SetReal", vr, nvr, value, NULL))
        return fmi2Error;
    fw_set_reals(inst, vr, nvr, value);
    return fmi2OK;
}

#define GET_SET_INTS(Name, TYPE)                                                              \
    fmi2Status fmi2Get##Name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,     \
                             fmi2##Name value[])                                             \
    {                                                                                        \
        INSTANCE(c, MASK_fmi2Get, "fmi2Get" #Name)                                           \
        if (bad_references(inst, "fmi2Get" #Name, vr, nvr, value, TYPE)) return fmi2Error;   \
        return nvr ? (fmi2Status)fw_get_ints(inst, TYPE, vr, nvr, value) : fmi2OK;           \
    }                                                                                        \
    fmi2Status fmi2Set##Name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,     \
                             const fmi2##Name value[])                                       \
    {                                                                                        \
        INSTANCE(c, MASK_fmi2Set, "fmi2Set" #Name)                                           \
        if (bad_references(inst, "fmi2Set" #Name, vr, nvr, value, TYPE) ||                   \
            not_settable(inst, "fmi2Set" #Name, vr, nvr) ||                                  \
            (TYPE == T_INTEGER && out_of_range(inst, "fmi2Set" #Name, vr, nvr, NULL, value)))  \
            return fmi2Error;                                                                \
        return nvr ? (fmi2Status)fw_set_ints(inst, TYPE, vr, nvr, value) : fmi2OK;           \
    }
GET_SET_INTS(Integer, T_INTEGER)
GET_SET_INTS(Boolean, T_BOOLEAN)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    INSTANCE(c, MASK_fmi2Get, "fmi2GetString")
    if (bad_references(inst, "fmi2GetString", vr, nvr, value, T_STRING)) return fmi2Error;
    return nvr ? (fmi2Status)fw_get_strings(inst, vr, nvr, value) : fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    INSTANCE(c, MASK_fmi2Set, "fmi2SetString")
    if (bad_references(inst, "fmi2SetString", vr, nvr, value, T_STRING) ||
        not_settable(inst, "fmi2SetString", vr, nvr))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        if (!value[i]) {
            fw_log(inst, fmi2Error, "fmi2SetString: value[%zu] is NULL", i);
            return fmi2Error;
        }
    return nvr ? (fmi2Status)fw_set_strings(inst, vr, nvr, value) : fmi2OK;
}

/* ---- FMU states ------------------------------------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c, MASK_fmi2FMUstate, "fmi2GetFMUstate")
    if (!FMUstate) {
        fw_log(inst, fmi2Error, "fmi2GetFMUstate: FMUstate is NULL");
        return fmi2Error;
    }
    return (fmi2Status)fw_get_state(inst, FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    INSTANCE(c, MASK_fmi2FMUstate, "fmi2SetFMUstate")
    if (!FMUstate) {
        fw_log(inst, fmi2Error, "fmi2SetFMUstate: FMUstate is NULL");
        return fmi2Error;
    }
    return (fmi2Status)fw_set_state(inst, FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c, MASK_fmi2FMUstate, "fmi2FreeFMUstate")
    if (FMUstate && *FMUstate) {
        fw_free_state(inst, *FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

/* ---- what a synchronous, non-serialising Co-Simulation FMU does not offer ------------- */

static fmi2Status unsupported(fmi2Component c, const char *what)
{
    if (c) fw_log((Instance *)c, fmi2Error, "%s is not supported by this FMU", what);
    return fmi2Error;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size)
{
    (void)s, (void)size;
    return unsupported(c, "fmi2SerializedFMUstateSize (canSerializeFMUstate is false)");
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
{
    (void)s, (void)b, (void)n;
    return unsupported(c, "fmi2SerializeFMUstate (canSerializeFMUstate is false)");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
{
    (void)s, (void)b, (void)n;
    return unsupported(c, "fmi2DeSerializeFMUstate (canSerializeFMUstate is false)");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real du[], fmi2Real dz[])
{
    (void)u, (void)nu, (void)z, (void)nz, (void)du, (void)dz;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

#define STATUS_QUERY(type, ctype)                                                             \
    fmi2Status fmi2Get##type##Status(fmi2Component c, const fmi2StatusKind s, ctype *value)  \
    {                                                                                        \
        (void)s, (void)value;                                                                \
        return unsupported(c, "fmi2Get" #type "Status (fmi2DoStep is synchronous)");         \
    }
STATUS_QUERY(, fmi2Status)
STATUS_QUERY(Real, fmi2Real)
STATUS_QUERY(Integer, fmi2Integer)
STATUS_QUERY(Boolean, fmi2Boolean)
STATUS_QUERY(String, fmi2String)
