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

#define INSTANCE(c, mask, fname)                                                              \
    Instance *inst = (Instance *)(c);                                                        \
    if (!inst) return fmi2Error;                                                             \
    if (!(fw_state(inst) & (mask))) return fw_illegal_state(inst, fname, (mask));

/* ---- instance life ----------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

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
    if (!fmuResourceLocation && fw_needs_resources()) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: fmuResourceLocation is NULL");
        return NULL;
    }
    char *resources = fw_needs_resources() ? fw_resources_path(fmuResourceLocation, why, sizeof why)
                                           : fw_no_resources(why, sizeof why);
    if (!resources) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: %s", why);
        return NULL;
    }
    const Model *model = fw_model_acquire(resources, why, sizeof why);
    Instance *inst = NULL;
    if (!model) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: %s", why);
    } else if (model->fmi_version != 2) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: this is an FMI %d.0 FMU (its "
                  "modelDescription's fmiVersion): instantiate it with the FMI %d.0 API",
                  model->fmi_version, model->fmi_version);
    } else if (!fmuGUID || strcmp(fmuGUID, model->guid) != 0) {
        fw_log_to(logger, env, name, fmi2Error, "fmi2Instantiate: fmuGUID %s is not this FMU's "
                  "guid %s (is the modelDescription.xml from another build?)",
                  fmuGUID ? fmuGUID : "(NULL)", model->guid);
    } else {
        inst = fw_instantiate(name, resources, model, logger, env, visible, loggingOn, NULL);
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
    if (fw_past_stop_time(inst, "fmi2DoStep", t, h)) return fmi2Error;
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
    if (fw_bad_references(inst, "fmi2GetReal", vr, nvr, value, T_REAL)) return fmi2Error;
    return nvr ? (fmi2Status)fw_get_reals(inst, vr, nvr, value) : fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    INSTANCE(c, MASK_fmi2Set, "fmi2SetReal")
    if (fw_bad_references(inst, "fmi2SetReal", vr, nvr, value, T_REAL) ||
        fw_not_settable(inst, "fmi2SetReal", vr, nvr) ||
        fw_out_of_range(inst, "fmi2SetReal", vr, nvr, value, NULL))
        return fmi2Error;
    fw_set_reals(inst, vr, nvr, value);
    return fmi2OK;
}

#define GET_SET_INTS(Name, TYPE)                                                              \
    fmi2Status fmi2Get##Name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,     \
                             fmi2##Name value[])                                             \
    {                                                                                        \
        INSTANCE(c, MASK_fmi2Get, "fmi2Get" #Name)                                           \
        if (fw_bad_references(inst, "fmi2Get" #Name, vr, nvr, value, TYPE)) return fmi2Error;   \
        return nvr ? (fmi2Status)fw_get_ints(inst, TYPE, vr, nvr, value) : fmi2OK;           \
    }                                                                                        \
    fmi2Status fmi2Set##Name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,     \
                             const fmi2##Name value[])                                       \
    {                                                                                        \
        INSTANCE(c, MASK_fmi2Set, "fmi2Set" #Name)                                           \
        if (fw_bad_references(inst, "fmi2Set" #Name, vr, nvr, value, TYPE) ||                   \
            fw_not_settable(inst, "fmi2Set" #Name, vr, nvr) ||                                  \
            (TYPE == T_INTEGER && fw_out_of_range(inst, "fmi2Set" #Name, vr, nvr, NULL, value)))  \
            return fmi2Error;                                                                \
        return nvr ? (fmi2Status)fw_set_ints(inst, TYPE, vr, nvr, value) : fmi2OK;           \
    }
GET_SET_INTS(Integer, T_INTEGER)
GET_SET_INTS(Boolean, T_BOOLEAN)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    INSTANCE(c, MASK_fmi2Get, "fmi2GetString")
    if (fw_bad_references(inst, "fmi2GetString", vr, nvr, value, T_STRING)) return fmi2Error;
    return nvr ? (fmi2Status)fw_get_strings(inst, vr, nvr, value) : fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    INSTANCE(c, MASK_fmi2Set, "fmi2SetString")
    if (fw_bad_references(inst, "fmi2SetString", vr, nvr, value, T_STRING) ||
        fw_not_settable(inst, "fmi2SetString", vr, nvr))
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
    if (*FMUstate && !fw_state_is_mine(inst, *FMUstate)) {
        fw_log(inst, fmi2Error, "fmi2GetFMUstate: *FMUstate is not an FMU state of this instance "
               "(one its fmi2GetFMUstate made and fmi2FreeFMUstate has not freed): pass NULL for a new one");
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
    if (!fw_state_is_mine(inst, FMUstate)) {
        fw_log(inst, fmi2Error, "fmi2SetFMUstate: not an FMU state of this instance (one its "
               "fmi2GetFMUstate made and fmi2FreeFMUstate has not freed; a state of another instance "
               "is refused)");
        return fmi2Error;
    }
    return (fmi2Status)fw_set_state(inst, FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c, MASK_fmi2FMUstate, "fmi2FreeFMUstate")
    if (FMUstate && fw_state_is_mine(inst, FMUstate)) {
        /* the state itself where its address belongs (fmusim 0.0.39's FMIUtil.c does): no
         * host variable can lie inside a state of ours, so it is unambiguous; freed, the
         * host's own pointer left as it was (docs/fmus.md) */
        fw_log(inst, fmi2OK, "fmi2FreeFMUstate: was passed an FMU state itself, not the address of "
               "one (as fmusim 0.0.39 does): freed that state");
        fw_free_state(inst, (void *)FMUstate);
        return fmi2OK;
    }
    if (FMUstate && *FMUstate) {
        if (!fw_state_is_mine(inst, *FMUstate)) {
            fw_log(inst, fmi2Error, "fmi2FreeFMUstate: not an FMU state of this instance (free "
                   "it through the instance that made it); nothing freed");
            return fmi2Error;
        }
        fw_free_state(inst, *FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

/* ---- serialized FMU states (serial.c: the format; the back end: the payload) ----------- */

static int foreign_state(Instance *inst, const char *fname, const void *state)
{
    if (state && fw_state_is_mine(inst, state)) return 0;
    fw_log(inst, fmi2Error, "%s: FMUstate is %s", fname, state ? "not an FMU state of this "
           "instance (one its fmi2GetFMUstate or fmi2DeSerializeFMUstate made and "
           "fmi2FreeFMUstate has not freed)" : "NULL");
    return 1;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    INSTANCE(c, MASK_fmi2FMUstate, "fmi2SerializedFMUstateSize")
    if (foreign_state(inst, "fmi2SerializedFMUstateSize", FMUstate)) return fmi2Error;
    if (!size) {
        fw_log(inst, fmi2Error, "fmi2SerializedFMUstateSize: size is NULL");
        return fmi2Error;
    }
    return (fmi2Status)fw_serialized_size(inst, FMUstate, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    INSTANCE(c, MASK_fmi2FMUstate, "fmi2SerializeFMUstate")
    if (foreign_state(inst, "fmi2SerializeFMUstate", FMUstate)) return fmi2Error;
    if (!serializedState) {
        fw_log(inst, fmi2Error, "fmi2SerializeFMUstate: serializedState is NULL");
        return fmi2Error;
    }
    return (fmi2Status)fw_serialize_state(inst, FMUstate, (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    INSTANCE(c, MASK_fmi2FMUstate, "fmi2DeSerializeFMUstate")
    if (!serializedState || !FMUstate) {
        fw_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: %s is NULL",
               serializedState ? "FMUstate" : "serializedState");
        return fmi2Error;
    }
    if (*FMUstate && !fw_state_is_mine(inst, *FMUstate)) {
        fw_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: *FMUstate is not an FMU state of this "
               "instance: pass NULL for a new one");
        return fmi2Error;
    }
    return (fmi2Status)fw_deserialize_state(inst, (const unsigned char *)serializedState, size,
                                            FMUstate);
}

/* ---- what a synchronous Co-Simulation FMU does not offer ---------------------------------- */

static fmi2Status unsupported(fmi2Component c, const char *what)
{
    if (c) fw_log((Instance *)c, fmi2Error, "%s is not supported by this FMU", what);
    return fmi2Error;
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
