/* The instance core of the portable FMUs: fwmav_export.h's instance functions over the C
 * model of this binary (cmodel.h), in place of instance.c's Python bridge. The API files
 * and their checks are the same; what differs is only where the values live and who steps.
 *
 * An instance holds every value of its variables (Reals by real_index, Integers and
 * Booleans and Strings by value reference), starting from the generated start values
 * (fwmav_data.c), and the model's state: a block of state_size bytes with no pointers, so
 * that an FMU state is a plain copy. Nothing is process-wide: the variable table and the
 * model's data are constants of the binary (fw_model_acquire hands out the generated table;
 * a model's `load` builds its data per instance). Any number of instances on any threads.
 *
 * Messages read as the Python slaves' (fwmav_fmu/slaves/core.py), from two logs (cmodel.h):
 * the glue's own checks as SlaveCore.fail / warn word them ("<instance>: <text>",
 * "<instance>: warning: <text>"); the physics' errors as SlaveCore words an exception,
 * prefixed with the phase ("<instance>: initialisation failed: <text>", "<instance>: t = 0.5
 * s: <text>"), and their warnings as it relays them ("<instance>: warning: initialisation:
 * <text>", "... warning: t = 0.5 s: <text>", "... warning: event at t = 0.5 s: <text>");
 * times as Python's f"{t:g}", values as its repr (pyformat.c). At an event the Python slave
 * has no physics error to word (it would be an exception out of update_discrete_states, and
 * none of the C models reports one there): it is prefixed "event at t = ... s: " here.
 */
#define _GNU_SOURCE
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cmodel.h"

enum { OK = 0, WARNING = 1, DISCARD = 2, ERROR = 3 };

typedef struct SavedState {
    double time, experiment_start, stop_time;
    State state;
    int started;
    double *reals;
    int *ints;
    char **strings;
    void *model_state;
    struct SavedState *prev, *next; /* the instance's list of live states */
} SavedState;

struct Instance {
    char *name;
    fw_logger logger;
    fw_logger3 logger3;   /* FMI 3.0: the host's logger (logger is then NULL) */
    Fmi3Options fmi3;
    void *env;
    int logging_on;
    State state;
    double time;          /* the communication point the next step must start at */
    double stop_time;     /* the experiment's stop time, +inf if none (fw_stop_time) */
    const Model *model;
    int time_slot;        /* FMI 3.0's independent variable `time`, or -1 */
    CSlave slave;         /* what the model sees: the values below, its data and state */
    /* what the model is doing, before the physics' messages (the Python slaves' words):
     * for an error ("initialisation failed: ", "t = 0.5 s: ") and for a warning
     * ("initialisation: ", "t = 0.5 s: "); empty outside a call into the model */
    char error_where[64], warning_where[64];
    SavedState *states;   /* FMU states not yet freed by the host (freed with us) */
};

/* ---- the variable table: generated into this binary (fwmav_data.c) ------------------------- */

const Model *fw_model_acquire(const char *resources, char *why, size_t nwhy)
{
    (void)resources, (void)why, (void)nwhy;
    return &fw_data_model;
}

void fw_model_release(void) {}

int fw_needs_resources(void) { return 0; } /* the model's data is compiled in */

/* ---- logging ------------------------------------------------------------------------------- */

static void emit_inst(Instance *inst, int status, const char *text)
{
    if (status < WARNING && !inst->logging_on) return;
    if (inst->logger3) inst->logger3(inst->env, status, fw_category_of(status), text);
    else fw_emit(inst->logger, inst->env, inst->name, status, fw_category_of(status), text);
}

void fw_log(Instance *inst, int status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *text = fw_vformat(fmt, ap);
    va_end(ap);
    emit_inst(inst, status, text ? text : fmt);
    free(text);
}

/* CSlave.log: the physics' lines, with the phase (core.py: exit_initialization_mode and
 * do_step word an exception so, _relay a warning) */
static void physics_line(void *context, int status, const char *text)
{
    Instance *inst = context;
    if (status >= ERROR) fw_log(inst, ERROR, "%s: %s%s", inst->name, inst->error_where, text);
    else fw_log(inst, status, "%s: warning: %s%s", inst->name, inst->warning_where, text);
}

/* CSlave.check_log: the glue's own lines, as they are (core.py: fail, warn) */
static void check_line(void *context, int status, const char *text)
{
    Instance *inst = context;
    if (status >= ERROR) fw_log(inst, ERROR, "%s: %s", inst->name, text);
    else fw_log(inst, status, "%s: warning: %s", inst->name, text);
}

/* The phase before the physics' messages: for an error, for a warning */
static void set_phase(Instance *inst, const char *error_where, const char *warning_where)
{
    snprintf(inst->error_where, sizeof inst->error_where, "%s", error_where);
    snprintf(inst->warning_where, sizeof inst->warning_where, "%s", warning_where);
}

/* "<head>t = <t:g> s: " for both (core.py: f"t = {t:g} s: ", f"event at t = {t:g} s: ") */
static void set_time_phase(Instance *inst, const char *head, double t)
{
    char g[FW_PY_DOUBLE_SIZE], where[64];
    snprintf(where, sizeof where, "%st = %s s: ", head, fw_py_format_g(t, 6, g, sizeof g));
    set_phase(inst, where, where);
}

static void clear_phase(Instance *inst) { inst->error_where[0] = inst->warning_where[0] = 0; }

void fw_slave_log(CSlave *s, int status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *text = fw_vformat(fmt, ap);
    va_end(ap);
    if (s->check_log.emit) s->check_log.emit(s->check_log.context, status, text ? text : fmt);
    free(text);
}

State fw_state(const Instance *inst) { return inst->state; }
const Model *fw_model_of(const Instance *inst) { return inst->model; }
double fw_time(const Instance *inst) { return inst->time; }
double fw_stop_time(const Instance *inst) { return inst->stop_time; }

/* ---- helpers for the models ---------------------------------------------------------------- */

static int find(const Model *model, const char *name, VarType type)
{
    for (size_t vr = 0; vr < model->n_vars; vr++)
        if (model->vars[vr].type == type && !strcmp(model->vars[vr].name, name)) return (int)vr;
    return -1;
}

int fw_real_slot(const Model *model, const char *name, char *why, size_t nwhy)
{
    int vr = find(model, name, T_REAL);
    if (vr < 0) snprintf(why, nwhy, "the variable table has no Real '%s'", name);
    return vr < 0 ? -1 : model->vars[vr].real_index;
}

int fw_var_ref(const Model *model, const char *name, VarType type, char *why, size_t nwhy)
{
    int vr = find(model, name, type);
    if (vr < 0) snprintf(why, nwhy, "the variable table has no %s '%s'",
                         type == T_STRING ? "String" : "Integer", name);
    return vr;
}

static const char *real_name(const Model *model, int slot)
{
    return model->vars[model->real_vrs[slot]].name;
}

int fw_require_finite(CSlave *s, const int slots[], size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!isfinite(s->r[slots[i]])) {
            char v[FW_PY_DOUBLE_SIZE];
            fw_slave_log(s, ERROR, "%s = %s: must be a finite number",
                         real_name(s->model, slots[i]),
                         fw_py_repr_double(s->r[slots[i]], v, sizeof v));
            return 0;
        }
    return 1;
}

/* core.py check_outputs: the host must never receive NaN or inf (SlaveCore.fail's words) */
static int check_outputs(Instance *inst)
{
    const Model *m = inst->model;
    for (size_t i = 0; i < m->n_reals; i++) {
        const Variable *v = &m->vars[m->real_vrs[i]];
        if (v->causality == C_OUTPUT && !isfinite(inst->slave.r[i])) {
            char value[FW_PY_DOUBLE_SIZE];
            fw_slave_log(&inst->slave, ERROR, "output %s = %s is not finite: an input or "
                         "parameter is out of the range the model can compute", v->name,
                         fw_py_repr_double(inst->slave.r[i], value, sizeof value));
            return 0;
        }
    }
    return 1;
}

/* ---- values of a fresh instance, and copies of them (FMU states) ----------------------------- */

static void free_strings(char **strings, size_t n)
{
    if (!strings) return;
    for (size_t i = 0; i < n; i++) free(strings[i]);
    free(strings);
}

/* A copy of `from` (n entries, NULLs kept), or NULL if out of memory. */
static char **copy_strings(const char *const *from, size_t n)
{
    char **to = calloc(n ? n : 1, sizeof *to);
    for (size_t i = 0; to && i < n; i++)
        if (from[i] && !(to[i] = strdup(from[i]))) {
            free_strings(to, n);
            return NULL;
        }
    return to;
}

/* The start values and a zero model state (as fmi2Instantiate / fmi2Reset leave them). */
static int start_values(Instance *inst)
{
    const Model *m = inst->model;
    CSlave *s = &inst->slave;
    char **strings = copy_strings(fw_data_start_strings, m->n_vars);
    if (!strings) return 0;
    free_strings(s->strings, m->n_vars);
    s->strings = strings;
    memcpy(s->r, fw_data_start_reals, m->n_reals * sizeof *s->r);
    memcpy(s->ints, fw_data_start_ints, m->n_vars * sizeof *s->ints);
    memset(s->state, 0, fw_c_model.state_size);
    s->time = s->experiment_start = 0.0;
    s->started = 0;
    inst->time = 0.0;
    inst->stop_time = INFINITY;
    return 1;
}

static void free_saved(SavedState *saved, size_t n_vars)
{
    free(saved->reals);
    free(saved->ints);
    free_strings(saved->strings, n_vars);
    free(saved->model_state);
    free(saved);
}

static void free_memory(Instance *inst)
{
    const Model *m = inst->model;
    while (inst->states) {
        SavedState *saved = inst->states;
        inst->states = saved->next;
        free_saved(saved, m->n_vars);
    }
    if (inst->slave.data && fw_c_model.unload) fw_c_model.unload((void *)inst->slave.data);
    free(inst->slave.r);
    free(inst->slave.ints);
    free_strings(inst->slave.strings, m->n_vars);
    free(inst->slave.state);
    free(inst->name);
    free(inst);
}

/* ---- life ---------------------------------------------------------------------------------- */

Instance *fw_instantiate(const char *name, const char *resources, const Model *model,
                         fw_logger logger, void *env, int visible, int logging_on,
                         const Fmi3Options *fmi3)
{
    (void)resources, (void)visible;
    Instance *inst = calloc(1, sizeof *inst);
    if (inst) {
        inst->name = strdup(name);
        inst->logger = fmi3 ? NULL : logger;
        inst->logger3 = fmi3 ? fmi3->logger : NULL;
        inst->fmi3 = fmi3 ? *fmi3 : (Fmi3Options){0, 0, NULL};
        inst->env = env;
        inst->logging_on = logging_on;
        inst->state = S_INSTANTIATED;
        inst->model = model;
        inst->slave.model = model;
        inst->slave.r = calloc(model->n_reals ? model->n_reals : 1, sizeof(double));
        inst->slave.ints = calloc(model->n_vars ? model->n_vars : 1, sizeof(int));
        inst->slave.state = calloc(1, fw_c_model.state_size ? fw_c_model.state_size : 1);
        inst->slave.stop_at_events = inst->fmi3.early_return_allowed;
        inst->slave.log = (FwLog){physics_line, inst};
        inst->slave.check_log = (FwLog){check_line, inst};
        if (!inst->name || !inst->slave.r || !inst->slave.ints || !inst->slave.state ||
            !start_values(inst)) {
            free_memory(inst);
            inst = NULL;
        }
    }
    if (!inst) {
        if (fmi3) fw_log3_to(fmi3->logger, env, name, ERROR, "out of memory");
        else fw_log_to(logger, env, name, ERROR, "out of memory");
        return NULL;
    }
    char why[512] = "";
    inst->time_slot = model->fmi_version == 3 ? fw_real_slot(model, "time", why, sizeof why) : -1;
    inst->slave.data = fw_c_model.load(model, why, sizeof why);
    if (!inst->slave.data) {
        fw_log(inst, ERROR, "%s: %s: cannot set up the model %s: %s",
               fmi3 ? "fmi3InstantiateCoSimulation" : "fmi2Instantiate", name,
               fw_c_model.identifier, why);
        free_memory(inst);
        return NULL;
    }
    return inst;
}

void fw_free(Instance *inst) { free_memory(inst); }

/* ---- calls ---------------------------------------------------------------------------------- */

int fw_set_debug_logging(Instance *inst, int on, size_t n, const char *const categories[])
{
    (void)n, (void)categories; /* the C models log warnings and errors only: always shown */
    inst->logging_on = on;
    return OK;
}

int fw_setup_experiment(Instance *inst, int tolerance_defined, double tolerance, double start,
                        int stop_defined, double stop)
{
    (void)tolerance_defined, (void)tolerance;
    inst->time = inst->slave.time = inst->slave.experiment_start = start;
    inst->stop_time = stop_defined ? stop : INFINITY;
    if (inst->time_slot >= 0) inst->slave.r[inst->time_slot] = start;
    return OK;
}

int fw_enter_initialization(Instance *inst)
{
    inst->state = S_INITIALIZATION;
    return OK;
}

int fw_exit_initialization(Instance *inst)
{
    set_phase(inst, "initialisation failed: ", "initialisation: ");
    inst->slave.time = inst->time;
    int ok = fw_c_model.initialize(&inst->slave) && check_outputs(inst);
    clear_phase(inst);
    /* FMI 3.0: into Event Mode if the host uses it, else Step Mode */
    inst->state = !ok ? S_ERROR : inst->fmi3.event_mode_used ? S_EVENT : S_STEP_COMPLETE;
    return ok ? OK : ERROR;
}

int fw_update_discrete_states(Instance *inst)
{
    if (!fw_c_model.event) return OK;
    set_time_phase(inst, "event at ", inst->time);
    inst->slave.time = inst->time;
    int ok = fw_c_model.event(&inst->slave) && check_outputs(inst);
    clear_phase(inst);
    if (!ok) inst->state = S_ERROR;
    return ok ? OK : ERROR;
}

void fw_enter_mode(Instance *inst, State mode) { inst->state = mode; }
int fw_event_mode_used(const Instance *inst) { return inst->fmi3.event_mode_used; }

int fw_terminate(Instance *inst)
{
    inst->state = S_TERMINATED;
    return OK;
}

int fw_reset(Instance *inst)
{
    if (!start_values(inst)) {
        fw_log(inst, ERROR, "%s: out of memory", inst->model->fmi_version == 3 ? "fmi3Reset" : "fmi2Reset");
        inst->state = S_ERROR;
        return ERROR;
    }
    if (inst->time_slot >= 0) inst->slave.r[inst->time_slot] = 0.0;
    inst->state = S_INSTANTIATED;
    return OK;
}

/* The model's step from t; *reached is where it ended (t + h, or its event). */
static int step(Instance *inst, double t, double h, double *reached, int *event)
{
    CSlave *s = &inst->slave;
    set_time_phase(inst, "", t);
    s->time = t;
    s->event_end = NAN;
    s->event_passed = 0;
    int ok = fw_c_model.step(s, t, h) && check_outputs(inst);
    clear_phase(inst);
    if (!ok) {
        inst->state = S_ERROR;
        return ERROR;
    }
    *reached = isnan(s->event_end) ? t + h : s->event_end;
    *event = s->event_passed;
    s->time = inst->time = *reached;
    if (inst->time_slot >= 0) s->r[inst->time_slot] = *reached;
    return OK;
}

int fw_do_step(Instance *inst, double t, double h)
{
    double reached;
    int event;
    return step(inst, t, h, &reached, &event);
}

int fw_do_step3(Instance *inst, double t, double h, int *event, double *reached)
{
    *event = 0;
    *reached = t + h;
    int status = step(inst, t, h, reached, event);
    if (status < ERROR && *reached != t + h &&
        (!inst->fmi3.early_return_allowed || !(*reached > t && *reached < t + h))) {
        fw_log(inst, ERROR, "fmi3DoStep: the model stopped at %.17g s, outside the step "
               "(%.17g, %.17g] or without earlyReturnAllowed", *reached, t, t + h);
        inst->state = S_ERROR;
        return ERROR;
    }
    return status;
}

int fw_get_reals(Instance *inst, const unsigned vr[], size_t n, double out[])
{
    for (size_t i = 0; i < n; i++) out[i] = inst->slave.r[inst->model->vars[vr[i]].real_index];
    return OK;
}

void fw_set_reals(Instance *inst, const unsigned vr[], size_t n, const double values[])
{
    for (size_t i = 0; i < n; i++) inst->slave.r[inst->model->vars[vr[i]].real_index] = values[i];
}

int fw_get_ints(Instance *inst, VarType type, const unsigned vr[], size_t n, int out[])
{
    (void)type;
    for (size_t i = 0; i < n; i++) out[i] = inst->slave.ints[vr[i]];
    return OK;
}

int fw_set_ints(Instance *inst, VarType type, const unsigned vr[], size_t n, const int values[])
{
    for (size_t i = 0; i < n; i++) inst->slave.ints[vr[i]] = type == T_BOOLEAN ? values[i] != 0 : values[i];
    return OK;
}

int fw_get_strings(Instance *inst, const unsigned vr[], size_t n, const char *out[])
{
    for (size_t i = 0; i < n; i++) out[i] = inst->slave.strings[vr[i]] ? inst->slave.strings[vr[i]] : "";
    return OK;
}

int fw_set_strings(Instance *inst, const unsigned vr[], size_t n, const char *const values[])
{
    for (size_t i = 0; i < n; i++) {
        char *copy = strdup(values[i] ? values[i] : "");
        if (!copy) {
            fw_log(inst, ERROR, "%s: out of memory", inst->model->fmi_version == 3 ? "fmi3SetString" : "fmi2SetString");
            return ERROR;
        }
        free(inst->slave.strings[vr[i]]);
        inst->slave.strings[vr[i]] = copy;
    }
    return OK;
}

/* ---- FMU states: a copy of every value and of the model's state ----------------------------- */

int fw_get_state(Instance *inst, void **state)
{
    const Model *m = inst->model;
    const CSlave *s = &inst->slave;
    SavedState *saved = *state ? (SavedState *)*state : calloc(1, sizeof *saved);
    double *reals = malloc((m->n_reals ? m->n_reals : 1) * sizeof *reals);
    int *ints = malloc((m->n_vars ? m->n_vars : 1) * sizeof *ints);
    char **strings = copy_strings((const char *const *)s->strings, m->n_vars);
    void *model_state = malloc(fw_c_model.state_size ? fw_c_model.state_size : 1);
    if (!saved || !reals || !ints || !strings || !model_state) {
        free(reals);
        free(ints);
        free_strings(strings, m->n_vars);
        free(model_state);
        if (saved != *state) free(saved);
        fw_log(inst, ERROR, "%s: out of memory", m->fmi_version == 3 ? "fmi3GetFMUState" : "fmi2GetFMUstate");
        return ERROR;
    }
    memcpy(reals, s->r, m->n_reals * sizeof *reals);
    memcpy(ints, s->ints, m->n_vars * sizeof *ints);
    memcpy(model_state, s->state, fw_c_model.state_size);
    free(saved->reals);
    free(saved->ints);
    free_strings(saved->strings, m->n_vars);
    free(saved->model_state);
    saved->reals = reals;
    saved->ints = ints;
    saved->strings = strings;
    saved->model_state = model_state;
    saved->time = inst->time;
    saved->experiment_start = s->experiment_start;
    saved->stop_time = inst->stop_time;
    saved->started = s->started;
    saved->state = inst->state;
    if (saved != *state) { /* a new one: the instance frees it if the host does not */
        saved->next = inst->states;
        if (inst->states) inst->states->prev = saved;
        inst->states = saved;
    }
    *state = saved;
    return OK;
}

int fw_set_state(Instance *inst, void *state)
{
    const Model *m = inst->model;
    const SavedState *saved = state;
    CSlave *s = &inst->slave;
    char **strings = copy_strings((const char *const *)saved->strings, m->n_vars);
    if (!strings) {
        fw_log(inst, ERROR, "%s: out of memory", m->fmi_version == 3 ? "fmi3SetFMUState" : "fmi2SetFMUstate");
        return ERROR;
    }
    free_strings(s->strings, m->n_vars);
    s->strings = strings;
    memcpy(s->r, saved->reals, m->n_reals * sizeof *s->r);
    memcpy(s->ints, saved->ints, m->n_vars * sizeof *s->ints);
    memcpy(s->state, saved->model_state, fw_c_model.state_size);
    s->started = saved->started;
    s->experiment_start = saved->experiment_start;
    inst->stop_time = saved->stop_time;
    s->time = inst->time = saved->time;
    inst->state = saved->state;
    return OK;
}

int fw_state_is_mine(const Instance *inst, const void *state)
{
    for (const SavedState *saved = inst->states; saved; saved = saved->next)
        if (saved == state) return 1;
    return 0;
}

void fw_free_state(Instance *inst, void *state)
{
    SavedState *saved = state;
    if (saved->prev) saved->prev->next = saved->next;
    else if (inst->states == saved) inst->states = saved->next;
    if (saved->next) saved->next->prev = saved->prev;
    free_saved(saved, inst->model->n_vars);
}

/* ---- serialized FMU states: the saved copy, field by field (serial.c: the header) ----------- *
 * payload: u32 state_size, n_reals, n_vars (the shape, checked again); f64 time,
 * experiment_start, stop_time; u32 the instance state, started; n_reals f64; n_vars int32;
 * n_vars strings (u32 length, 0xffffffff for none, then the bytes); the model's state block
 * (state_size bytes, no pointers: the same binary reads it). */

#define NO_STRING 0xffffffffu
#define KNOWN_STATES (S_INSTANTIATED | S_INITIALIZATION | S_STEP_COMPLETE | S_STEP_FAILED | \
                      S_TERMINATED | S_ERROR | S_EVENT)

static void write_payload(FwWriter *w, const Model *m, const SavedState *saved)
{
    fw_put_u32(w, (uint32_t)fw_c_model.state_size);
    fw_put_u32(w, (uint32_t)m->n_reals);
    fw_put_u32(w, (uint32_t)m->n_vars);
    fw_put_f64(w, saved->time);
    fw_put_f64(w, saved->experiment_start);
    fw_put_f64(w, saved->stop_time);
    fw_put_u32(w, (uint32_t)saved->state);
    fw_put_u32(w, (uint32_t)saved->started);
    for (size_t i = 0; i < m->n_reals; i++) fw_put_f64(w, saved->reals[i]);
    for (size_t i = 0; i < m->n_vars; i++) fw_put_u32(w, (uint32_t)saved->ints[i]);
    for (size_t i = 0; i < m->n_vars; i++) {
        const char *text = saved->strings[i];
        size_t len = text ? strlen(text) : 0;
        fw_put_u32(w, text ? (uint32_t)len : NO_STRING);
        fw_put(w, text, len);
    }
    fw_put(w, saved->model_state, fw_c_model.state_size);
}

static size_t blob_size(const Model *m, const SavedState *saved)
{
    FwWriter count = {0};
    write_payload(&count, m, saved);
    return fw_blob_header_size(m) + count.pos;
}

int fw_serialized_size(Instance *inst, void *state, size_t *size)
{
    *size = blob_size(inst->model, state);
    return OK;
}

int fw_serialize_state(Instance *inst, void *state, unsigned char out[], size_t n)
{
    const Model *m = inst->model;
    size_t need = blob_size(m, state), header = fw_blob_header_size(m);
    if (n < need) {
        fw_log(inst, ERROR, "%s: size = %zu: the state needs %zu bytes (%s)",
               fw_serial_name(m, FW_SERIAL_WRITE), n, need, fw_serial_name(m, FW_SERIAL_SIZE));
        return ERROR;
    }
    FwWriter w = {out, 0, n, 0};
    fw_blob_write_header(&w, m, FW_BACKEND_C, NULL, need - header);
    write_payload(&w, m, state);
    fw_blob_seal(out, header, need - header);
    if (n > need) memset(out + need, 0, n - need);
    return OK;
}

static const char *read_payload(FwReader *r, const Model *m, SavedState *saved)
{
    if (fw_take_u32(r) != fw_c_model.state_size || fw_take_u32(r) != m->n_reals ||
        fw_take_u32(r) != m->n_vars)
        return "its model state has another shape than this FMU's";
    saved->time = fw_take_f64(r);
    saved->experiment_start = fw_take_f64(r);
    saved->stop_time = fw_take_f64(r);
    uint32_t state = fw_take_u32(r);
    saved->started = fw_take_u32(r) != 0;
    if (!state || (state & (state - 1)) || (state & ~(uint32_t)KNOWN_STATES) ||
        (m->fmi_version != 3 && state == S_EVENT))
        return "its instance state is not one of FMI's";
    saved->state = (State)state;
    saved->reals = malloc((m->n_reals ? m->n_reals : 1) * sizeof *saved->reals);
    saved->ints = malloc((m->n_vars ? m->n_vars : 1) * sizeof *saved->ints);
    saved->strings = calloc(m->n_vars ? m->n_vars : 1, sizeof *saved->strings);
    saved->model_state = malloc(fw_c_model.state_size ? fw_c_model.state_size : 1);
    if (!saved->reals || !saved->ints || !saved->strings || !saved->model_state) return "out of memory";
    for (size_t i = 0; i < m->n_reals; i++) saved->reals[i] = fw_take_f64(r);
    for (size_t i = 0; i < m->n_vars; i++) saved->ints[i] = (int)fw_take_u32(r);
    for (size_t i = 0; i < m->n_vars && !r->bad; i++) {
        uint32_t len = fw_take_u32(r);
        if (len == NO_STRING) continue;
        if (len > r->n - r->pos) return "its payload ends inside a string";
        if (!(saved->strings[i] = malloc((size_t)len + 1))) return "out of memory";
        fw_take(r, saved->strings[i], len);
        saved->strings[i][len] = 0;
        if (strlen(saved->strings[i]) != len) return "a string of it holds a NUL byte";
    }
    fw_take(r, saved->model_state, fw_c_model.state_size);
    if (r->bad) return "its payload is shorter than its fields";
    if (r->pos != r->n) return "its payload is longer than its fields";
    return NULL;
}

int fw_deserialize_state(Instance *inst, const unsigned char blob[], size_t n, void **state)
{
    const Model *m = inst->model;
    const char *fname = fw_serial_name(m, FW_SERIAL_READ);
    char why[512];
    const unsigned char *payload;
    size_t payload_size;
    if (!fw_blob_check(m, FW_BACKEND_C, blob, n, &payload, &payload_size, why, sizeof why)) {
        fw_log(inst, ERROR, "%s: refused: %s", fname, why);
        return ERROR;
    }
    SavedState *saved = calloc(1, sizeof *saved);
    FwReader r = {payload, 0, payload_size, 0};
    const char *bad = saved ? read_payload(&r, m, saved) : "out of memory";
    if (bad) {
        fw_log(inst, ERROR, "%s: refused: %s", fname, bad);
        if (saved) free_saved(saved, m->n_vars);
        return ERROR;
    }
    SavedState *old = *state;
    if (old) { /* the host asked to overwrite one of ours: keep its place in the list */
        saved->prev = old->prev;
        saved->next = old->next;
        if (old->prev) old->prev->next = saved;
        else inst->states = saved;
        if (old->next) old->next->prev = saved;
        old->prev = old->next = NULL;
        free_saved(old, m->n_vars);
    } else {
        saved->next = inst->states;
        if (inst->states) inst->states->prev = saved;
        inst->states = saved;
    }
    *state = saved;
    return OK;
}
