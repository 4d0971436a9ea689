/* The FMI 3.0 Co-Simulation API of the fwmav-cosim FMUs: the second thin file over the core
 * (fwmav_export.h), laid out like fmi2_functions.c. Every function checks the instance
 * pointer, the instance's state against the FMI 3.0 Co-Simulation state machine (section
 * 4.2; the masks below follow the Reference-FMUs' table), then its arguments (NULL arrays,
 * nValues against nValueReferences, value references and types, what may be set and when,
 * min/max, the communication point), and refuses with fmi3Error and one log line naming
 * the function and what was wrong. A refusal leaves the state as it was; a failure of the
 * model itself puts the instance in the error state.
 *
 * Events. The plant's events are its half-wingbeat crossings psi = k pi. With
 * earlyReturnAllowed its fmi3DoStep returns at the next one (earlyReturn, and
 * lastSuccessfulTime there); with eventModeUsed it also sets eventHandlingNeeded there, and
 * the host updates the controllers in Event Mode (fmi3UpdateDiscreteStates). Without
 * either, a step runs to its end as in FMI 2.0.
 *
 * Types: Float64 (the core's Real), Int32 (its Integer), Boolean and String. The FMUs have
 * no variable of the other types, clocks, structural parameters or derivatives; those
 * functions exist (a host resolves every one) and refuse, saying so.
 */
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fwmav_export.h"

#define ANY_STATE (S_INSTANTIATED | S_INITIALIZATION | S_STEP_COMPLETE | S_EVENT | S_TERMINATED | S_ERROR)
#define MASK_fmi3SetDebugLogging ANY_STATE
#define MASK_fmi3EnterInitializationMode S_INSTANTIATED
#define MASK_fmi3ExitInitializationMode S_INITIALIZATION
#define MASK_fmi3EnterEventMode S_STEP_COMPLETE
#define MASK_fmi3EnterStepMode (S_INITIALIZATION | S_EVENT)
#define MASK_fmi3UpdateDiscreteStates S_EVENT
#define MASK_fmi3Terminate (S_STEP_COMPLETE | S_EVENT)
#define MASK_fmi3Reset ANY_STATE
#define MASK_fmi3Get (S_INSTANTIATED | S_INITIALIZATION | S_EVENT | S_STEP_COMPLETE | S_TERMINATED | S_ERROR)
#define MASK_fmi3Set (S_INSTANTIATED | S_INITIALIZATION | S_EVENT | S_STEP_COMPLETE)
#define MASK_fmi3FMUState ANY_STATE
#define MASK_fmi3DoStep S_STEP_COMPLETE

/* as in fmi2_functions.c: a communication point may differ from where the last step ended
 * by this much, relative to max(1 s, the time), and by at most half the step */
#define TIME_TOLERANCE 1e-9

#define INSTANCE(c, mask, fname)                                                              \
    Instance *inst = (Instance *)(c);                                                        \
    if (!inst) return fmi3Error;                                                             \
    if (!(fw_state(inst) & (mask))) return (fmi3Status)fw_illegal_state(inst, fname, (mask));

/* nValues must be nValueReferences: every variable of these FMUs is a scalar. */
static int bad_count(Instance *inst, const char *fname, size_t nvr, size_t n_values)
{
    if (n_values == nvr) return 0;
    fw_log(inst, fmi3Error, "%s: nValues = %zu, but nValueReferences = %zu (every variable of "
           "this FMU is a scalar)", fname, n_values, nvr);
    return 1;
}

/* ---- instance life ----------------------------------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)requiredIntermediateVariables, (void)intermediateUpdate;
    /* fmi3LogMessageCallback and fw_logger3 differ only in int vs fmi3Status (an int-sized enum) */
    Fmi3Options options = {eventModeUsed, earlyReturnAllowed,
                           (fw_logger3)(void (*)(void))logMessage};
    void *env = instanceEnvironment;
    const char *name = instanceName && *instanceName ? instanceName : "?";
    const char *fname = "fmi3InstantiateCoSimulation";
    char why[4400];
    if (!instanceName || !*instanceName) {
        fw_log3_to(options.logger, env, name, fmi3Error, "%s: instanceName is empty or NULL", fname);
        return NULL;
    }
    if (nRequiredIntermediateVariables) {
        fw_log3_to(options.logger, env, name, fmi3Error, "%s: nRequiredIntermediateVariables = %zu: "
                   "this FMU provides no intermediate update (providesIntermediateUpdate is false)",
                   fname, nRequiredIntermediateVariables);
        return NULL;
    }
    if (!resourcePath && fw_needs_resources()) {
        fw_log3_to(options.logger, env, name, fmi3Error, "%s: resourcePath is NULL (the FMU "
                   "needs its resources folder)", fname);
        return NULL;
    }
    char *resources = fw_needs_resources() ? fw_resources_path(resourcePath, why, sizeof why)
                                           : fw_no_resources(why, sizeof why);
    if (!resources) {
        fw_log3_to(options.logger, env, name, fmi3Error, "%s: %s", fname, why);
        return NULL;
    }
    const Model *model = fw_model_acquire(resources, why, sizeof why);
    Instance *inst = NULL;
    if (!model) {
        fw_log3_to(options.logger, env, name, fmi3Error, "%s: %s", fname, why);
    } else if (model->fmi_version != 3) {
        fw_log3_to(options.logger, env, name, fmi3Error, "%s: this is an FMI %d.0 FMU (its "
                   "modelDescription's fmiVersion): instantiate it with the FMI %d.0 API", fname,
                   model->fmi_version, model->fmi_version);
    } else if (!instantiationToken || strcmp(instantiationToken, model->guid) != 0) {
        fw_log3_to(options.logger, env, name, fmi3Error, "%s: instantiationToken %s is not this "
                   "FMU's %s (is the modelDescription.xml from another build?)", fname,
                   instantiationToken ? instantiationToken : "(NULL)", model->guid);
    } else {
        inst = fw_instantiate(name, resources, model, NULL, env, visible, loggingOn, &options);
    }
    if (!inst && model) fw_model_release();
    free(resources);
    return inst;
}

static fmi3Instance not_an_interface(fmi3String instanceName, fmi3InstanceEnvironment env,
                                     fmi3LogMessageCallback logMessage, const char *what)
{
    fw_log3_to((fw_logger3)(void (*)(void))logMessage, env, instanceName, fmi3Error,
               "%s: this FMU supports Co-Simulation only", what);
    return NULL;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    return not_an_interface(instanceName, instanceEnvironment, logMessage,
                            "fmi3InstantiateModelExchange");
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName,
                                               fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    return not_an_interface(instanceName, instanceEnvironment, logMessage,
                            "fmi3InstantiateScheduledExecution");
}

void fmi3FreeInstance(fmi3Instance instance)
{
    Instance *inst = (Instance *)instance;
    if (!inst) return;
    fw_free(inst);
    fw_model_release();
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    INSTANCE(instance, MASK_fmi3SetDebugLogging, "fmi3SetDebugLogging")
    if (nCategories && !categories) {
        fw_log(inst, fmi3Error, "fmi3SetDebugLogging: categories is NULL with nCategories = %zu", nCategories);
        return fmi3Error;
    }
    return (fmi3Status)fw_set_debug_logging(inst, loggingOn, nCategories, categories);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    INSTANCE(instance, MASK_fmi3EnterInitializationMode, "fmi3EnterInitializationMode")
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        fw_log(inst, fmi3Error, "fmi3EnterInitializationMode: startTime = %g, stopTime = %g: need "
               "a finite start and a stop time not before it", startTime, stopTime);
        return fmi3Error;
    }
    int status = fw_setup_experiment(inst, toleranceDefined, tolerance, startTime,
                                     stopTimeDefined, stopTime);
    if (status >= fmi3Error) return (fmi3Status)status;
    int entered = fw_enter_initialization(inst);
    return (fmi3Status)(entered > status ? entered : status);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    INSTANCE(instance, MASK_fmi3ExitInitializationMode, "fmi3ExitInitializationMode")
    return (fmi3Status)fw_exit_initialization(inst);
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    INSTANCE(instance, MASK_fmi3EnterEventMode, "fmi3EnterEventMode")
    if (!fw_event_mode_used(inst)) {
        fw_log(inst, fmi3Error, "fmi3EnterEventMode: the instance was made with eventModeUsed = "
               "false (FMI 3.0 section 4.2.1: Event Mode only if the importer asked for it)");
        return fmi3Error;
    }
    fw_enter_mode(inst, S_EVENT);
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    INSTANCE(instance, MASK_fmi3EnterStepMode, "fmi3EnterStepMode")
    if (fw_state(inst) == S_INITIALIZATION) {
        fw_log(inst, fmi3Error, "fmi3EnterStepMode: call fmi3ExitInitializationMode first");
        return fmi3Error;
    }
    fw_enter_mode(inst, S_STEP_COMPLETE);
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    INSTANCE(instance, MASK_fmi3UpdateDiscreteStates, "fmi3UpdateDiscreteStates")
    fmi3Boolean *flags[] = {discreteStatesNeedUpdate, terminateSimulation,
                            nominalsOfContinuousStatesChanged, valuesOfContinuousStatesChanged,
                            nextEventTimeDefined};
    for (size_t i = 0; i < sizeof flags / sizeof flags[0]; i++)
        if (flags[i]) *flags[i] = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    /* one update settles the discrete states: the law acts once per crossing */
    return (fmi3Status)fw_update_discrete_states(inst);
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    INSTANCE(instance, MASK_fmi3Terminate, "fmi3Terminate")
    return (fmi3Status)fw_terminate(inst);
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    INSTANCE(instance, MASK_fmi3Reset, "fmi3Reset")
    return (fmi3Status)fw_reset(inst);
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    INSTANCE(instance, MASK_fmi3DoStep, "fmi3DoStep")
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        fw_log(inst, fmi3Error, "fmi3DoStep: %s is NULL (the FMU reports through it)",
               !eventHandlingNeeded ? "eventHandlingNeeded" : !terminateSimulation
               ? "terminateSimulation" : !earlyReturn ? "earlyReturn" : "lastSuccessfulTime");
        return fmi3Error;
    }
    double t = currentCommunicationPoint, h = communicationStepSize, now = fw_time(inst);
    *eventHandlingNeeded = *terminateSimulation = *earlyReturn = fmi3False;
    *lastSuccessfulTime = now;
    if (!(h > 0) || !isfinite(h)) {
        fw_log(inst, fmi3Error, "fmi3DoStep: communicationStepSize = %g s: must be > 0 and finite", h);
        return fmi3Error;
    }
    double tolerance = fmin(TIME_TOLERANCE * fmax(1.0, fabs(now)), 0.5 * h);
    if (!(fabs(t - now) <= tolerance)) {
        fw_log(inst, fmi3Error, "fmi3DoStep: currentCommunicationPoint = %.17g s, but the instance "
               "is at %.17g s: each step starts where the last one ended (to within %g s)", t, now,
               tolerance);
        return fmi3Error;
    }
    if (fw_past_stop_time(inst, "fmi3DoStep", t, h)) return fmi3Error;
    /* the slave steps from where it is (the host's t may differ by the tolerance), so an
     * early return is measured from there too */
    int event = 0;
    double reached = t + h;
    int status = fw_do_step3(inst, now, t + h - now, &event, &reached);
    if (status >= fmi3Error) return (fmi3Status)status;
    *earlyReturn = reached < t + h;
    *lastSuccessfulTime = reached;
    *eventHandlingNeeded = event && fw_event_mode_used(inst);
    return (fmi3Status)status;
}

/* ---- values -------------------------------------------------------------------------------- */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Get, "fmi3GetFloat64")
    if (bad_count(inst, "fmi3GetFloat64", nvr, nValues) ||
        fw_bad_references(inst, "fmi3GetFloat64", vr, nvr, values, T_REAL))
        return fmi3Error;
    return nvr ? (fmi3Status)fw_get_reals(inst, vr, nvr, values) : fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Set, "fmi3SetFloat64")
    if (bad_count(inst, "fmi3SetFloat64", nvr, nValues) ||
        fw_bad_references(inst, "fmi3SetFloat64", vr, nvr, values, T_REAL) ||
        fw_not_settable(inst, "fmi3SetFloat64", vr, nvr) ||
        fw_out_of_range(inst, "fmi3SetFloat64", vr, nvr, values, NULL))
        return fmi3Error;
    fw_set_reals(inst, vr, nvr, values);
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Int32 values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Get, "fmi3GetInt32")
    if (bad_count(inst, "fmi3GetInt32", nvr, nValues) ||
        fw_bad_references(inst, "fmi3GetInt32", vr, nvr, values, T_INTEGER))
        return fmi3Error;
    return nvr ? (fmi3Status)fw_get_ints(inst, T_INTEGER, vr, nvr, (int *)values) : fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Int32 values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Set, "fmi3SetInt32")
    if (bad_count(inst, "fmi3SetInt32", nvr, nValues) ||
        fw_bad_references(inst, "fmi3SetInt32", vr, nvr, values, T_INTEGER) ||
        fw_not_settable(inst, "fmi3SetInt32", vr, nvr) ||
        fw_out_of_range(inst, "fmi3SetInt32", vr, nvr, NULL, (const int *)values))
        return fmi3Error;
    return nvr ? (fmi3Status)fw_set_ints(inst, T_INTEGER, vr, nvr, (const int *)values) : fmi3OK;
}

/* fmi3Boolean is a C bool; the core moves Booleans as int */
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Boolean values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Get, "fmi3GetBoolean")
    if (bad_count(inst, "fmi3GetBoolean", nvr, nValues) ||
        fw_bad_references(inst, "fmi3GetBoolean", vr, nvr, values, T_BOOLEAN))
        return fmi3Error;
    if (!nvr) return fmi3OK;
    int *ints = calloc(nvr, sizeof *ints);
    if (!ints) {
        fw_log(inst, fmi3Error, "fmi3GetBoolean: out of memory");
        return fmi3Error;
    }
    int status = fw_get_ints(inst, T_BOOLEAN, vr, nvr, ints);
    for (size_t i = 0; status < fmi3Error && i < nvr; i++) values[i] = ints[i] != 0;
    free(ints);
    return (fmi3Status)status;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Boolean values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Set, "fmi3SetBoolean")
    if (bad_count(inst, "fmi3SetBoolean", nvr, nValues) ||
        fw_bad_references(inst, "fmi3SetBoolean", vr, nvr, values, T_BOOLEAN) ||
        fw_not_settable(inst, "fmi3SetBoolean", vr, nvr))
        return fmi3Error;
    if (!nvr) return fmi3OK;
    int *ints = calloc(nvr, sizeof *ints);
    if (!ints) {
        fw_log(inst, fmi3Error, "fmi3SetBoolean: out of memory");
        return fmi3Error;
    }
    for (size_t i = 0; i < nvr; i++) ints[i] = values[i] ? 1 : 0;
    int status = fw_set_ints(inst, T_BOOLEAN, vr, nvr, ints);
    free(ints);
    return (fmi3Status)status;
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         fmi3String values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Get, "fmi3GetString")
    if (bad_count(inst, "fmi3GetString", nvr, nValues) ||
        fw_bad_references(inst, "fmi3GetString", vr, nvr, values, T_STRING))
        return fmi3Error;
    return nvr ? (fmi3Status)fw_get_strings(inst, vr, nvr, values) : fmi3OK;
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const fmi3String values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Set, "fmi3SetString")
    if (bad_count(inst, "fmi3SetString", nvr, nValues) ||
        fw_bad_references(inst, "fmi3SetString", vr, nvr, values, T_STRING) ||
        fw_not_settable(inst, "fmi3SetString", vr, nvr))
        return fmi3Error;
    for (size_t i = 0; i < nvr; i++)
        if (!values[i]) {
            fw_log(inst, fmi3Error, "fmi3SetString: values[%zu] is NULL", i);
            return fmi3Error;
        }
    return nvr ? (fmi3Status)fw_set_strings(inst, vr, nvr, values) : fmi3OK;
}

/* The types this FMU has no variable of: an empty call is fine, any value reference is of
 * another type (or does not exist), said as for the types it has. */
static fmi3Status no_variable_of(Instance *inst, const char *fname, const char *type,
                                 const fmi3ValueReference vr[], size_t nvr, const void *values,
                                 size_t nValues)
{
    if (bad_count(inst, fname, nvr, nValues)) return fmi3Error;
    if (!nvr) return fmi3OK;
    if (!vr || !values) {
        fw_log(inst, fmi3Error, "%s: %s is NULL with nValueReferences = %zu", fname,
               vr ? "values" : "valueReferences", nvr);
        return fmi3Error;
    }
    const Model *model = fw_model_of(inst);
    if (vr[0] >= model->n_vars)
        fw_log(inst, fmi3Error, "%s: value reference %u does not exist (this FMU has 0 .. %zu)",
               fname, vr[0], model->n_vars - 1);
    else
        fw_log(inst, fmi3Error, "%s: value reference %u is %s, not a %s variable (this FMU has "
               "no %s variables)", fname, vr[0], model->vars[vr[0]].name, type, type);
    return fmi3Error;
}

#define NO_VARIABLES_OF(Type)                                                                 \
    fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                             fmi3##Type values[], size_t nValues)                            \
    {                                                                                        \
        INSTANCE(instance, MASK_fmi3Get, "fmi3Get" #Type)                                    \
        return no_variable_of(inst, "fmi3Get" #Type, #Type, vr, nvr, values, nValues);       \
    }                                                                                        \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                             const fmi3##Type values[], size_t nValues)                      \
    {                                                                                        \
        INSTANCE(instance, MASK_fmi3Set, "fmi3Set" #Type)                                    \
        return no_variable_of(inst, "fmi3Set" #Type, #Type, vr, nvr, values, nValues);       \
    }
NO_VARIABLES_OF(Float32)
NO_VARIABLES_OF(Int8)
NO_VARIABLES_OF(UInt8)
NO_VARIABLES_OF(Int16)
NO_VARIABLES_OF(UInt16)
NO_VARIABLES_OF(UInt32)
NO_VARIABLES_OF(Int64)
NO_VARIABLES_OF(UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Get, "fmi3GetBinary")
    (void)valueSizes;
    return no_variable_of(inst, "fmi3GetBinary", "Binary", vr, nvr, values, nValues);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    INSTANCE(instance, MASK_fmi3Set, "fmi3SetBinary")
    (void)valueSizes;
    return no_variable_of(inst, "fmi3SetBinary", "Binary", vr, nvr, values, nValues);
}

/* ---- FMU states ------------------------------------------------------------------------- */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    INSTANCE(instance, MASK_fmi3FMUState, "fmi3GetFMUState")
    if (!FMUState) {
        fw_log(inst, fmi3Error, "fmi3GetFMUState: FMUState is NULL");
        return fmi3Error;
    }
    if (*FMUState && !fw_state_is_mine(inst, *FMUState)) {
        fw_log(inst, fmi3Error, "fmi3GetFMUState: *FMUState is not an FMU state of this instance "
               "(one its fmi3GetFMUState made and fmi3FreeFMUState has not freed): pass NULL for a new one");
        return fmi3Error;
    }
    return (fmi3Status)fw_get_state(inst, FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    INSTANCE(instance, MASK_fmi3FMUState, "fmi3SetFMUState")
    if (!FMUState) {
        fw_log(inst, fmi3Error, "fmi3SetFMUState: FMUState is NULL");
        return fmi3Error;
    }
    if (!fw_state_is_mine(inst, FMUState)) {
        fw_log(inst, fmi3Error, "fmi3SetFMUState: not an FMU state of this instance (one its "
               "fmi3GetFMUState made and fmi3FreeFMUState has not freed; a state of another instance "
               "is refused)");
        return fmi3Error;
    }
    return (fmi3Status)fw_set_state(inst, FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    INSTANCE(instance, MASK_fmi3FMUState, "fmi3FreeFMUState")
    if (FMUState && fw_state_is_mine(inst, FMUState)) {
        /* the state itself where its address belongs (fmusim 0.0.39's FMIUtil.c does): no
         * host variable can lie inside a state of ours, so it is unambiguous; freed, the
         * host's own pointer left as it was (docs/fmus.md) */
        fw_log(inst, fmi3OK, "fmi3FreeFMUState: was passed an FMU state itself, not the address of "
               "one (as fmusim 0.0.39 does): freed that state");
        fw_free_state(inst, (void *)FMUState);
        return fmi3OK;
    }
    if (FMUState && *FMUState) {
        if (!fw_state_is_mine(inst, *FMUState)) {
            fw_log(inst, fmi3Error, "fmi3FreeFMUState: not an FMU state of this instance (free "
                   "it through the instance that made it); nothing freed");
            return fmi3Error;
        }
        fw_free_state(inst, *FMUState);
        *FMUState = NULL;
    }
    return fmi3OK;
}

/* ---- serialized FMU states (serial.c: the format; the back end: the payload) ----------- */

static int foreign_state(Instance *inst, const char *fname, const void *state)
{
    if (state && fw_state_is_mine(inst, state)) return 0;
    fw_log(inst, fmi3Error, "%s: FMUState is %s", fname, state ? "not an FMU state of this "
           "instance (one its fmi3GetFMUState or fmi3DeserializeFMUState made and "
           "fmi3FreeFMUState has not freed)" : "NULL");
    return 1;
}

/* ---- what this Co-Simulation FMU does not offer ------------------------------------------ */

static fmi3Status unsupported(fmi3Instance instance, const char *what)
{
    if (instance) fw_log((Instance *)instance, fmi3Error, "%s is not supported by this FMU", what);
    return fmi3Error;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    INSTANCE(instance, MASK_fmi3FMUState, "fmi3SerializedFMUStateSize")
    if (foreign_state(inst, "fmi3SerializedFMUStateSize", FMUState)) return fmi3Error;
    if (!size) {
        fw_log(inst, fmi3Error, "fmi3SerializedFMUStateSize: size is NULL");
        return fmi3Error;
    }
    return (fmi3Status)fw_serialized_size(inst, FMUState, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size)
{
    INSTANCE(instance, MASK_fmi3FMUState, "fmi3SerializeFMUState")
    if (foreign_state(inst, "fmi3SerializeFMUState", FMUState)) return fmi3Error;
    if (!serializedState) {
        fw_log(inst, fmi3Error, "fmi3SerializeFMUState: serializedState is NULL");
        return fmi3Error;
    }
    return (fmi3Status)fw_serialize_state(inst, FMUState, (unsigned char *)serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState)
{
    INSTANCE(instance, MASK_fmi3FMUState, "fmi3DeserializeFMUState")
    if (!serializedState || !FMUState) {
        fw_log(inst, fmi3Error, "fmi3DeserializeFMUState: %s is NULL",
               serializedState ? "FMUState" : "serializedState");
        return fmi3Error;
    }
    if (*FMUState && !fw_state_is_mine(inst, *FMUState)) {
        fw_log(inst, fmi3Error, "fmi3DeserializeFMUState: *FMUState is not an FMU state of this "
               "instance: pass NULL for a new one");
        return fmi3Error;
    }
    return (fmi3Status)fw_deserialize_state(inst, (const unsigned char *)serializedState, size,
                                            FMUState);
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[])
{
    (void)vr, (void)nvr, (void)values;
    return unsupported(instance, "fmi3GetClock (the FMU has no clocks)");
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[])
{
    (void)vr, (void)nvr, (void)values;
    return unsupported(instance, "fmi3SetClock (the FMU has no clocks)");
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr,
                                               size_t *n)
{
    (void)vr, (void)n;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies (see the modelDescription's "
                                 "ModelStructure)");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t n)
{
    (void)dependent, (void)elementIndicesOfDependent, (void)independents;
    (void)elementIndicesOfIndependents, (void)dependencyKinds, (void)n;
    return unsupported(instance, "fmi3GetVariableDependencies (see the modelDescription's "
                                 "ModelStructure)");
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference u[],
                                        size_t nu, const fmi3ValueReference k[], size_t nk,
                                        const fmi3Float64 seed[], size_t ns,
                                        fmi3Float64 sensitivity[], size_t nsens)
{
    (void)u, (void)nu, (void)k, (void)nk, (void)seed, (void)ns, (void)sensitivity, (void)nsens;
    return unsupported(instance, "fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference u[],
                                    size_t nu, const fmi3ValueReference k[], size_t nk,
                                    const fmi3Float64 seed[], size_t ns,
                                    fmi3Float64 sensitivity[], size_t nsens)
{
    (void)u, (void)nu, (void)k, (void)nk, (void)seed, (void)ns, (void)sensitivity, (void)nsens;
    return unsupported(instance, "fmi3GetAdjointDerivative");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EnterConfigurationMode (the FMU has no structural parameters)");
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3ExitConfigurationMode (the FMU has no structural parameters)");
}

/* the clock queries take arrays this FMU never reads */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#define NO_CLOCK_QUERY(Name, ...)                                                             \
    fmi3Status fmi3##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,  \
                          __VA_ARGS__)                                                       \
    {                                                                                        \
        (void)vr, (void)nvr;                                                                 \
        return unsupported(instance, "fmi3" #Name " (the FMU has no clocks)");              \
    }
NO_CLOCK_QUERY(GetIntervalDecimal, fmi3Float64 intervals[], fmi3IntervalQualifier q[])
NO_CLOCK_QUERY(GetIntervalFraction, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
               fmi3IntervalQualifier q[])
NO_CLOCK_QUERY(GetShiftDecimal, fmi3Float64 shifts[])
NO_CLOCK_QUERY(GetShiftFraction, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
NO_CLOCK_QUERY(SetIntervalDecimal, const fmi3Float64 intervals[])
NO_CLOCK_QUERY(SetIntervalFraction, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
NO_CLOCK_QUERY(SetShiftDecimal, const fmi3Float64 shifts[])
NO_CLOCK_QUERY(SetShiftFraction, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
#pragma GCC diagnostic pop

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EvaluateDiscreteStates (Model Exchange / Scheduled Execution)");
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clock,
                                      fmi3Float64 activationTime)
{
    (void)clock, (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition (Scheduled Execution)");
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[],
                                    size_t nvr, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    (void)vr, (void)nvr, (void)orders, (void)values, (void)nValues;
    return unsupported(instance, "fmi3GetOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

/* Model Exchange */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EnterContinuousTimeMode (Model Exchange)");
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePrior,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminate)
{
    (void)noSetFMUStatePrior, (void)enterEventMode, (void)terminate;
    return unsupported(instance, "fmi3CompletedIntegratorStep (Model Exchange)");
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    return unsupported(instance, "fmi3SetTime (Model Exchange)");
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t n)
{
    (void)x, (void)n;
    return unsupported(instance, "fmi3SetContinuousStates (Model Exchange)");
}
#define ME_ARRAY(Name)                                                                        \
    fmi3Status fmi3##Name(fmi3Instance instance, fmi3Float64 values[], size_t n)             \
    {                                                                                        \
        (void)values, (void)n;                                                               \
        return unsupported(instance, "fmi3" #Name " (Model Exchange)");                      \
    }
ME_ARRAY(GetContinuousStateDerivatives)
ME_ARRAY(GetEventIndicators)
ME_ARRAY(GetContinuousStates)
ME_ARRAY(GetNominalsOfContinuousStates)
#define ME_COUNT(Name)                                                                        \
    fmi3Status fmi3##Name(fmi3Instance instance, size_t *n)                                  \
    {                                                                                        \
        (void)n;                                                                             \
        return unsupported(instance, "fmi3" #Name " (Model Exchange)");                      \
    }
ME_COUNT(GetNumberOfEventIndicators)
ME_COUNT(GetNumberOfContinuousStates)
