/* One FMU instance: its state, its log, its Real value cache, and every call into the
 * Python bridge (bridge.py, loaded from the FMU's resources once per binary).
 *
 * The value cache. After every call into Python the instance keeps all its Real values
 * on the C side, so fmi2GetReal reads them without entering Python; values set with
 * fmi2SetReal are kept there too and handed to the slave before its next call (with the
 * step's own call in fmi2DoStep). Where the model description lets an output depend on an
 * input, a get after a set, without a call in between, asks the slave again: what the host
 * reads is always what the slave would answer.
 *
 * Per-binary Python state (the bridge module, the count of live instances) is touched only
 * with the GIL held. When the last instance of the binary is freed the bridge releases
 * what the FMU put into the interpreter (its modules, its sys.path entry), and the bridge
 * module is dropped: an unload and reload starts clean.
 */
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fwmav_export.h"

enum { OK = 0, WARNING = 1, DISCARD = 2, ERROR = 3 };

/* The name of a call in the instance's FMI version (messages name the call the host made). */
static const char *const API_NAMES[][2] = {
    {"fmi2Instantiate", "fmi3InstantiateCoSimulation"}, {"fmi2FreeInstance", "fmi3FreeInstance"},
    {"fmi2SetDebugLogging", "fmi3SetDebugLogging"},
    {"fmi2SetupExperiment", "fmi3EnterInitializationMode"},
    {"fmi2EnterInitializationMode", "fmi3EnterInitializationMode"},
    {"fmi2ExitInitializationMode", "fmi3ExitInitializationMode"},
    {"fmi2Terminate", "fmi3Terminate"}, {"fmi2Reset", "fmi3Reset"}, {"fmi2DoStep", "fmi3DoStep"},
    {"fmi2GetReal", "fmi3GetFloat64"}, {"fmi2SetReal", "fmi3SetFloat64"},
    {"fmi2GetInteger", "fmi3GetInt32"}, {"fmi2SetInteger", "fmi3SetInt32"},
    {"fmi2GetBoolean", "fmi3GetBoolean"}, {"fmi2SetBoolean", "fmi3SetBoolean"},
    {"fmi2GetString", "fmi3GetString"}, {"fmi2SetString", "fmi3SetString"},
    {"fmi2GetFMUstate", "fmi3GetFMUState"}, {"fmi2SetFMUstate", "fmi3SetFMUState"},
    {"fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"},
    {"fmi2SerializeFMUstate", "fmi3SerializeFMUState"},
    {"fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"},
};

static const char *api_name(int fmi_version, const char *fmi2_name)
{
    if (fmi_version != 3) return fmi2_name;
    for (size_t i = 0; i < sizeof API_NAMES / sizeof API_NAMES[0]; i++)
        if (!strcmp(API_NAMES[i][0], fmi2_name)) return API_NAMES[i][1];
    return fmi2_name;
}
#define N(fmi2_name) api_name(inst->model->fmi_version, fmi2_name)

struct Instance {
    char *name;
    char *resources;
    fw_logger logger;
    fw_logger3 logger3;   /* FMI 3.0: the host's logger (logger is then NULL) */
    Fmi3Options fmi3;     /* FMI 3.0: the host's choices at instantiation */
    void *env;
    State state;
    double time;          /* the communication point the next fmi2DoStep must start at */
    double stop_time;     /* the experiment's stop time, +inf if none (fw_stop_time) */
    const Model *model;
    double *reals;        /* by Variable.real_index */
    unsigned char *dirty; /* set by the host, not yet handed to the slave */
    size_t n_dirty;
    unsigned *dirty_vrs;  /* scratch for handing them over */
    double *dirty_values;
    int stale;            /* the slave may answer other Reals than the cache holds */
    int no_slave;         /* fmi2Reset failed: only fmi2Reset and fmi2FreeInstance help */
    PyObject *bridge;     /* bridge.Instance */
    PyObject *messages;   /* its queue of (status, category, text) */
    PyObject *strings;    /* keeps the strings of the last fmi2GetString alive */
    int in_call;          /* inside a call into Python: log lines wait in `pending` */
    struct Pending *pending;
    size_t n_pending, cap_pending;
    struct SavedState *states; /* FMU states not yet freed by the host (freed with us) */
};

/* A log line made while the GIL is held, handed to the host's logger after it is released
 * (a host logger that takes a lock of the host's must never wait for it with our GIL). */
struct Pending {
    int status;
    char *category, *text;
};

typedef struct SavedState {
    PyObject *value;
    PyObject *payload;    /* its serialized form (bytes), made by the first size query */
    double time, stop_time;
    State state;
    struct SavedState *prev, *next; /* the instance's list of live states */
} SavedState;

/* ---- logging ------------------------------------------------------------------------------ */

static void emit_inst(Instance *inst, int status, const char *category, const char *text)
{
    if (inst->logger3) inst->logger3(inst->env, status, category, text);
    else fw_emit(inst->logger, inst->env, inst->name, status, category, text);
}

/* One line of the instance's: to the logger now, or after the call if inside one. */
static void post(Instance *inst, int status, const char *category, const char *text)
{
    if (!inst->in_call) {
        emit_inst(inst, status, category, text);
        return;
    }
    if (inst->n_pending == inst->cap_pending) {
        size_t cap = inst->cap_pending ? 2 * inst->cap_pending : 8;
        struct Pending *grown = realloc(inst->pending, cap * sizeof *grown);
        if (!grown) return; /* out of memory: the line is lost, the call goes on */
        inst->pending = grown;
        inst->cap_pending = cap;
    }
    struct Pending line = {status, strdup(category), strdup(text)};
    if (!line.category || !line.text) {
        free(line.category);
        free(line.text);
        return;
    }
    inst->pending[inst->n_pending++] = line;
}

/* The lines made during the call, to the logger (GIL released). */
static void emit_pending(Instance *inst)
{
    for (size_t i = 0; i < inst->n_pending; i++) {
        struct Pending *line = &inst->pending[i];
        emit_inst(inst, line->status, line->category, line->text);
        free(line->category);
        free(line->text);
    }
    inst->n_pending = 0;
}

void fw_log(Instance *inst, int status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *text = NULL;
    if (vasprintf(&text, fmt, ap) < 0) text = NULL;
    va_end(ap);
    post(inst, status, fw_category_of(status), text ? text : fmt);
    free(text);
}

State fw_state(const Instance *inst) { return inst->state; }
const Model *fw_model_of(const Instance *inst) { return inst->model; }
double fw_time(const Instance *inst) { return inst->time; }
double fw_stop_time(const Instance *inst) { return inst->stop_time; }

/* ---- the bridge module (per binary, GIL held) --------------------------------------------- */

#define METHODS(X)                                                                            \
    X(Instance) X(release) X(discard) X(free) X(set_debug_logging) X(setup_experiment)     \
    X(enter_initialization_mode) X(exit_initialization_mode) X(terminate) X(reset) X(step)   \
    X(get_reals) X(set_reals) X(get_integer) X(get_boolean) X(get_string) X(set_integer)     \
    X(set_boolean) X(set_string) X(get_state) X(set_state) X(update_discrete_states)          \
    X(serialize_state) X(deserialize_state)
#define DECLARE_NAME(name) PyObject *name;
static struct { METHODS(DECLARE_NAME) } method;
#undef DECLARE_NAME

static PyObject *bridge_module;
static size_t live_instances; /* instances of this binary, and instances being made */

/* A path from the host (UTF-8 bytes: an FMI 2.0 URI is percent-decoded to them, an FMI 3.0
 * resourcePath is UTF-8) as Python text, whatever the host's locale: decoded as UTF-8,
 * a byte that is not UTF-8 kept as a lone surrogate (surrogateescape), as an interpreter in
 * UTF-8 mode decodes file names. Never through the locale (PyUnicode_DecodeFSDefault would
 * give '\udcc3\udcbc' for 'ü' under LANG=C). The Python side (BOOT, bridge.fs_path) turns
 * it into the running interpreter's file-system text, the same text in UTF-8 mode. */
static PyObject *path_text(const char *path)
{
    return py.PyUnicode_DecodeUTF8(path, (Py_ssize_t_)strlen(path), "surrogateescape");
}

static const char BOOT[] =
    "def load(path, name):\n"
    "    import importlib.util, os\n"
    "    path = os.fsdecode(path.encode('utf-8', 'surrogateescape'))\n"
    "    spec = importlib.util.spec_from_file_location(name, path)\n"
    "    module = importlib.util.module_from_spec(spec)\n"
    "    spec.loader.exec_module(module)\n"
    "    return module\n";

/* fwmav_bridge.py of this FMU, loaded under a name of this binary's own (two FMUs'
 * bridges never collide) and kept out of sys.modules. No lock: loading may give up the GIL,
 * so two threads may both load it; the second copy is dropped. */
static PyObject *load_bridge(const char *resources, char *why, size_t nwhy)
{
    if (bridge_module) return bridge_module;
    char *path = NULL, name[64];
    if (asprintf(&path, "%s/fwmav_bridge.py", resources) < 0) {
        snprintf(why, nwhy, "out of memory");
        return NULL;
    }
    snprintf(name, sizeof name, "fwmav_bridge_%lx", (unsigned long)(size_t)&bridge_module);
    PyObject *globals = py.PyDict_New();
    PyObject *code = globals ? py.Py_CompileString(BOOT, "<fwmav-fmi2-boot>", PY_FILE_INPUT) : NULL;
    PyObject *done = code ? py.PyEval_EvalCode(code, globals, globals) : NULL;
    PyObject *load = done ? py.PyDict_GetItemString(globals, "load") : NULL; /* borrowed */
    PyObject *args[2] = {path_text(path), py.PyUnicode_FromString(name)};
    PyObject *module = load && args[0] && args[1]
                           ? py.PyObject_CallFunctionObjArgs(load, args[0], args[1], NULL) : NULL;
    if (!module) {
        char text[1500];
        fw_fetch_error(text, sizeof text);
        snprintf(why, nwhy, "cannot load %s: %s", path, text);
    }
    for (int i = 0; i < 2; i++)
        if (args[i]) py.Py_DecRef(args[i]);
    if (done) py.Py_DecRef(done);
    if (code) py.Py_DecRef(code);
    if (globals) {
        py.PyDict_Clear(globals); /* load's globals hold load: a cycle, left to the gc else */
        py.Py_DecRef(globals);
    }
    free(path);
    if (!module) return NULL;
    if (bridge_module) { /* another thread loaded it meanwhile */
        py.Py_DecRef(module);
        return bridge_module;
    }
#define INTERN(name) if (!method.name) method.name = py.PyUnicode_InternFromString(#name);
    METHODS(INTERN)
#undef INTERN
#define CHECK(name) || !method.name
    if (0 METHODS(CHECK)) {
#undef CHECK
        py.Py_DecRef(module);
        snprintf(why, nwhy, "out of memory");
        return NULL;
    }
    bridge_module = module;
    return module;
}

/* The last instance is gone: the bridge takes the FMU's modules and sys.path entry out of
 * the interpreter, and the module goes. GIL held.
 *
 * Its objects are taken apart first (bridge.discard, then its namespace cleared): each
 * function of the module holds the module's dict, which holds the functions, and each
 * class holds its methods; such cycles wait for the gc's full collection once they have
 * lived long enough to be in its oldest generation, which a host's interpreter may not
 * run for thousands of unloads (the bridge's code, about 1.5 kB a reload, kept until
 * then). Nothing refers to the bridge's objects once its last instance is freed (the
 * instances and their FMU states are gone), so they go at once, by reference counting;
 * only its three class objects are left to the gc. */
static void release_bridge(const char *resources)
{
    PyObject *module = bridge_module;
    bridge_module = NULL;
    if (!module) return;
    PyObject *where = path_text(resources);
    PyObject *r = where ? py.PyObject_CallMethodObjArgs(module, method.release, where, NULL) : NULL;
    if (r) py.Py_DecRef(r);
    if (where) py.Py_DecRef(where);
    fw_clear_error();
    r = py.PyObject_CallMethodObjArgs(module, method.discard, NULL);
    if (r) py.Py_DecRef(r);
    fw_clear_error();
    PyObject *namespace = py.PyModule_GetDict(module); /* borrowed */
    if (namespace) py.PyDict_Clear(namespace);
    py.PyErr_Clear();
    py.Py_DecRef(module);
}

/* ---- talking to the bridge (GIL held) -------------------------------------------------------- */

/* Hand the bridge's queued messages to the host's logger. */
static void drain(Instance *inst)
{
    Py_ssize_t_ n = inst->messages ? py.PyList_Size(inst->messages) : 0;
    for (Py_ssize_t_ i = 0; i < n; i++) {
        PyObject *item = py.PyList_GetItem(inst->messages, i);
        PyObject *status = item ? py.PyTuple_GetItem(item, 0) : NULL;
        PyObject *category = item ? py.PyTuple_GetItem(item, 1) : NULL;
        PyObject *text = item ? py.PyTuple_GetItem(item, 2) : NULL;
        const char *cat = category ? py.PyUnicode_AsUTF8(category) : NULL;
        const char *msg = text ? py.PyUnicode_AsUTF8(text) : NULL;
        long level = status ? py.PyLong_AsLong(status) : ERROR;
        if (level < OK || level > ERROR) level = ERROR;
        if (cat && msg) post(inst, (int)level, cat, msg);
        py.PyErr_Clear();
    }
    if (n > 0) py.PyList_SetSlice(inst->messages, 0, n, NULL);
    py.PyErr_Clear();
}

/* A bridge method returned NULL: an exception escaped the bridge itself. */
static int internal_error(Instance *inst, const char *where)
{
    char text[1500];
    int interrupt = fw_fetch_error(text, sizeof text);
    drain(inst);
    fw_log(inst, ERROR,
           interrupt ? "%s: interrupted: %s" : "%s: internal error in the FMU's Python bridge: %s",
           where, text);
    return ERROR;
}

/* The int status a bridge method returned (steals result). */
static int status_of(Instance *inst, PyObject *result, const char *where)
{
    if (!result) return internal_error(inst, where);
    long status = py.PyLong_AsLong(result);
    py.Py_DecRef(result);
    if (status == -1 && py.PyErr_Occurred()) return internal_error(inst, where);
    drain(inst);
    if (status < OK || status > ERROR) {
        fw_log(inst, ERROR, "%s: the bridge answered status %ld, which is not an FMI status", where, status);
        return ERROR;
    }
    return (int)status;
}

static PyObject *bytes_of(const void *data, size_t size)
{
    return py.PyBytes_FromStringAndSize((const char *)data, (Py_ssize_t_)size);
}

static int max_status(int a, int b) { return a > b ? a : b; }

/* The values the host set, as (value references, values) bytes; NULLs when none. */
static int dirty_bytes(Instance *inst, PyObject **vrs, PyObject **values)
{
    *vrs = *values = NULL;
    if (!inst->n_dirty) return 1;
    size_t n = 0;
    for (size_t i = 0; i < inst->model->n_reals; i++)
        if (inst->dirty[i]) {
            inst->dirty_vrs[n] = inst->model->real_vrs[i];
            inst->dirty_values[n++] = inst->reals[i];
            inst->dirty[i] = 0;
        }
    inst->n_dirty = 0;
    *vrs = bytes_of(inst->dirty_vrs, n * sizeof *inst->dirty_vrs);
    *values = bytes_of(inst->dirty_values, n * sizeof *inst->dirty_values);
    return *vrs && *values;
}

static void release2(PyObject *a, PyObject *b)
{
    if (a) py.Py_DecRef(a);
    if (b) py.Py_DecRef(b);
}

/* Hand the values the host set to the slave. */
static int flush(Instance *inst)
{
    if (!inst->n_dirty) return OK;
    PyObject *vrs, *values;
    int status = dirty_bytes(inst, &vrs, &values)
                     ? status_of(inst, py.PyObject_CallMethodObjArgs(inst->bridge, method.set_reals,
                                                                     vrs, values, NULL), N("fmi2SetReal"))
                     : internal_error(inst, N("fmi2SetReal"));
    release2(vrs, values);
    return status;
}

/* Copy the bytes of all Reals (the bridge's answer) into the cache, and `n_tail` doubles
 * after them into `tail` (an FMI 3.0 step's time reached and event flag); steals result. */
static int take_reals_and(Instance *inst, PyObject *result, const char *where, double *tail,
                          size_t n_tail)
{
    if (!result) return internal_error(inst, where);
    int status = OK;
    char *data;
    Py_ssize_t_ size;
    if (result == py.None) {
        status = ERROR; /* the bridge has queued why */
    } else if (py.PyBytes_AsStringAndSize(result, &data, &size) != 0 ||
               (size_t)size != (inst->model->n_reals + n_tail) * sizeof(double)) {
        py.Py_DecRef(result);
        return internal_error(inst, where);
    } else {
        memcpy(inst->reals, data, inst->model->n_reals * sizeof(double));
        if (n_tail) memcpy(tail, data + inst->model->n_reals * sizeof(double), n_tail * sizeof(double));
        inst->stale = 0;
    }
    py.Py_DecRef(result);
    drain(inst);
    return status;
}

static int take_reals(Instance *inst, PyObject *result, const char *where)
{
    return take_reals_and(inst, result, where, NULL, 0);
}

/* Ask the slave for all its Reals. */
static int refresh(Instance *inst, const char *where)
{
    if (inst->no_slave || !inst->model->n_reals) {
        inst->stale = 0;
        return OK;
    }
    return take_reals(inst, py.PyObject_CallMethodObjArgs(inst->bridge, method.get_reals, NULL), where);
}

/* bridge.<name>(a, b, c) (NULL ends the arguments): the set values handed over first, the
 * cache refreshed after. */
static int call(Instance *inst, PyObject *name, PyObject *a, PyObject *b, PyObject *c,
                const char *where)
{
    int status = flush(inst);
    if (status < ERROR)
        status = max_status(status, status_of(inst, py.PyObject_CallMethodObjArgs(inst->bridge, name, a, b, c, NULL), where));
    return max_status(status, refresh(inst, where));
}

/* Run the statements with the GIL (and the entry queue) held; log lines made meanwhile
 * reach the host after both are released. */
#define WITH_GIL_OR(inst, where, on_shutdown, ...)                                           \
    do {                                                                                     \
        if (!py.Py_IsInitialized()) {                                                        \
            on_shutdown;                                                                     \
        }                                                                                    \
        (inst)->in_call++;                                                                   \
        Gil gil_ = fw_gil_take();                                                            \
        __VA_ARGS__;                                                                         \
        fw_clear_error();                                                                    \
        fw_gil_give(gil_);                                                                   \
        (inst)->in_call--;                                                                   \
        emit_pending(inst);                                                                  \
        fw_pass_interrupt();                                                                 \
    } while (0)
#define WITH_GIL(inst, where, ...)                                                           \
    WITH_GIL_OR(inst, where, fw_log(inst, ERROR, "%s: the host's Python is shutting down", where); \
                return ERROR, __VA_ARGS__)

static int refuse_without_slave(Instance *inst, const char *where)
{
    fw_log(inst, ERROR, "%s: the instance has no slave since its reset failed: reset it "
           "again or free it", where);
    return ERROR;
}

/* ---- life ---------------------------------------------------------------------------------- */

static void free_memory(Instance *inst)
{
    emit_pending(inst);
    free(inst->pending);
    free(inst->name);
    free(inst->resources);
    free(inst->reals);
    free(inst->dirty);
    free(inst->dirty_vrs);
    free(inst->dirty_values);
    free(inst);
}

/* Make the bridge instance (and the slave) for inst. GIL held. */
static int create_slave(Instance *inst, const char *resources, int visible, int logging_on)
{
    char why[2048];
    live_instances++; /* first: a last free meanwhile must not release what this loads */
    PyObject *module = load_bridge(resources, why, sizeof why);
    if (!module) {
        fw_log(inst, ERROR, "%s", why);
        if (--live_instances == 0) release_bridge(resources);
        return 0;
    }
    /* Instance(...) raises nothing: on failure it queues the reason and sets .failed */
    const Model *model = inst->model;
    PyObject *args[7] = {path_text(resources), py.PyUnicode_FromString(inst->name),
                         py.PyLong_FromLong(visible), py.PyLong_FromLong(logging_on),
                         bytes_of(model->real_vrs, model->n_reals * sizeof(unsigned)),
                         py.PyLong_FromLong(model->fmi_version),
                         py.PyLong_FromLong(inst->fmi3.early_return_allowed)};
    int made = 1;
    for (int i = 0; i < 7; i++) made = made && args[i];
    inst->bridge = made ? py.PyObject_CallMethodObjArgs(module, method.Instance, args[0], args[1],
                                                        args[2], args[3], args[4], args[5],
                                                        args[6], NULL)
                        : NULL;
    for (int i = 0; i < 7; i++)
        if (args[i]) py.Py_DecRef(args[i]);
    inst->messages = inst->bridge ? py.PyObject_GetAttrString(inst->bridge, "messages") : NULL;
    PyObject *failed = inst->messages ? py.PyObject_GetAttrString(inst->bridge, "failed") : NULL;
    int ok = failed && py.PyLong_AsLong(failed) == 0;
    if (failed) py.Py_DecRef(failed);
    if (!inst->messages) {
        fw_fetch_error(why, sizeof why);
        fw_log(inst, ERROR, "cannot create the slave: %s", why);
    } else {
        drain(inst);
    }
    ok = ok && refresh(inst, N("fmi2Instantiate")) == OK;
    if (!ok) {
        release2(inst->messages, inst->bridge);
        if (--live_instances == 0) release_bridge(resources);
    }
    return ok;
}

Instance *fw_instantiate(const char *name, const char *resources, const Model *model,
                         fw_logger logger, void *env, int visible, int logging_on,
                         const Fmi3Options *fmi3)
{
    char why[2048];
    if (!fw_python_start(resources, why, sizeof why)) {
        if (fmi3) fw_log3_to(fmi3->logger, env, name, ERROR, "cannot start the FMU's Python: %s", why);
        else fw_log_to(logger, env, name, ERROR, "cannot start the FMU's Python: %s", why);
        return NULL;
    }
    size_t n = model->n_reals ? model->n_reals : 1;
    Instance *inst = calloc(1, sizeof *inst);
    if (inst) {
        *inst = (Instance){.name = strdup(name), .resources = strdup(resources),
                           .logger = fmi3 ? NULL : logger, .logger3 = fmi3 ? fmi3->logger : NULL,
                           .fmi3 = fmi3 ? *fmi3 : (Fmi3Options){0, 0, NULL},
                           .env = env, .state = S_INSTANTIATED, .model = model,
                           .stop_time = INFINITY,
                           .reals = calloc(n, sizeof(double)), .dirty = calloc(n, 1),
                           .dirty_vrs = calloc(n, sizeof(unsigned)),
                           .dirty_values = calloc(n, sizeof(double))};
        if (!inst->name || !inst->resources || !inst->reals || !inst->dirty || !inst->dirty_vrs ||
            !inst->dirty_values) {
            free_memory(inst);
            inst = NULL;
        }
    }
    if (!inst) {
        if (fmi3) fw_log3_to(fmi3->logger, env, name, ERROR, "out of memory");
        else fw_log_to(logger, env, name, ERROR, "out of memory");
        return NULL;
    }
    int ok = 0;
    WITH_GIL_OR(inst, N("fmi2Instantiate"),
                fw_log(inst, ERROR, "%s: the host's Python is shutting down", N("fmi2Instantiate"));
                free_memory(inst); return NULL,
                { ok = create_slave(inst, resources, visible, logging_on); });
    if (!ok) {
        free_memory(inst);
        return NULL;
    }
    return inst;
}

void fw_free(Instance *inst)
{
    /* In a Python host that is shutting down, the objects go with the interpreter. */
    WITH_GIL_OR(inst, N("fmi2FreeInstance"), free_memory(inst); return, {
        while (inst->states) { /* states the host did not free */
            SavedState *saved = inst->states;
            inst->states = saved->next;
            release2(saved->value, saved->payload);
            free(saved);
        }
        PyObject *r = py.PyObject_CallMethodObjArgs(inst->bridge, method.free, NULL);
        if (r) py.Py_DecRef(r);
        else fw_clear_error(); /* a KeyboardInterrupt is handed back, not cleared by drain */
        drain(inst);
        if (inst->strings) py.Py_DecRef(inst->strings);
        release2(inst->messages, inst->bridge);
        if (--live_instances == 0) release_bridge(inst->resources);
    });
    free_memory(inst);
}

/* ---- calls ----------------------------------------------------------------------------------- */

int fw_set_debug_logging(Instance *inst, int on, size_t n, const char *const categories[])
{
    int status = OK;
    WITH_GIL(inst, N("fmi2SetDebugLogging"), {
        PyObject *list = py.PyList_New((Py_ssize_t_)n);
        for (size_t i = 0; list && i < n; i++) {
            PyObject *s = py.PyUnicode_FromString(categories[i] ? categories[i] : "");
            if (!s || py.PyList_SetItem(list, (Py_ssize_t_)i, s) != 0) {
                py.Py_DecRef(list);
                list = NULL;
            }
        }
        PyObject *flag = py.PyLong_FromLong(on);
        status = list && flag ? status_of(inst, py.PyObject_CallMethodObjArgs(inst->bridge,
                                          method.set_debug_logging, flag, list, NULL), N("fmi2SetDebugLogging"))
                              : internal_error(inst, N("fmi2SetDebugLogging"));
        release2(list, flag);
    });
    return status;
}

int fw_setup_experiment(Instance *inst, int tolerance_defined, double tolerance, double start,
                        int stop_defined, double stop)
{
    int status = ERROR;
    WITH_GIL(inst, N("fmi2SetupExperiment"), {
        PyObject *tol = tolerance_defined ? py.PyFloat_FromDouble(tolerance) : (py.Py_IncRef(py.None), py.None);
        PyObject *end = stop_defined ? py.PyFloat_FromDouble(stop) : (py.Py_IncRef(py.None), py.None);
        PyObject *begin = py.PyFloat_FromDouble(start);
        status = tol && end && begin ? call(inst, method.setup_experiment, begin, end, tol, N("fmi2SetupExperiment"))
                                     : internal_error(inst, N("fmi2SetupExperiment"));
        release2(tol, end);
        release2(begin, NULL);
    });
    if (status < ERROR) {
        inst->time = start;
        inst->stop_time = stop_defined ? stop : INFINITY;
    } else {
        inst->state = S_ERROR;
    }
    return status;
}

/* A call without arguments that moves the state machine to `next` (or error). */
static int transition(Instance *inst, PyObject **name, State next, const char *where)
{
    int status = ERROR;
    WITH_GIL(inst, where, { status = call(inst, *name, NULL, NULL, NULL, where); });
    inst->state = status < ERROR ? next : S_ERROR;
    return status;
}

int fw_enter_initialization(Instance *inst)
{
    return transition(inst, &method.enter_initialization_mode, S_INITIALIZATION,
                      N("fmi2EnterInitializationMode"));
}

int fw_exit_initialization(Instance *inst)
{
    /* FMI 3.0: into Event Mode if the host uses it, else Step Mode */
    return transition(inst, &method.exit_initialization_mode,
                      inst->fmi3.event_mode_used ? S_EVENT : S_STEP_COMPLETE,
                      N("fmi2ExitInitializationMode"));
}

int fw_update_discrete_states(Instance *inst)
{
    if (inst->no_slave) return refuse_without_slave(inst, "fmi3UpdateDiscreteStates");
    int status = ERROR;
    WITH_GIL(inst, "fmi3UpdateDiscreteStates", {
        /* the values set since the last call first; the update answers all Reals */
        status = flush(inst);
        if (status < ERROR)
            status = max_status(status, take_reals(inst, py.PyObject_CallMethodObjArgs(
                                        inst->bridge, method.update_discrete_states, NULL),
                                    "fmi3UpdateDiscreteStates"));
    });
    if (status >= ERROR) inst->state = S_ERROR;
    return status;
}

void fw_enter_mode(Instance *inst, State mode) { inst->state = mode; }
int fw_event_mode_used(const Instance *inst) { return inst->fmi3.event_mode_used; }

int fw_terminate(Instance *inst)
{
    if (!py.Py_IsInitialized()) { /* a Python host's objects being torn down at its exit */
        fw_log(inst, WARNING, "%s: the host's Python is shutting down: the slave's terminate "
               "is not run", N("fmi2Terminate"));
        inst->state = S_TERMINATED;
        return WARNING;
    }
    return transition(inst, &method.terminate, S_TERMINATED, N("fmi2Terminate"));
}

int fw_reset(Instance *inst)
{
    int status = ERROR;
    memset(inst->dirty, 0, inst->model->n_reals); /* what was set belongs to the old run */
    inst->n_dirty = 0;
    WITH_GIL(inst, N("fmi2Reset"), {
        status = status_of(inst, py.PyObject_CallMethodObjArgs(inst->bridge, method.reset, NULL), N("fmi2Reset"));
        inst->no_slave = status >= ERROR;
        status = max_status(status, refresh(inst, N("fmi2Reset")));
    });
    inst->time = 0.0;
    inst->stop_time = INFINITY;
    inst->state = status < ERROR ? S_INSTANTIATED : S_ERROR;
    return status;
}

/* The step, with the FMI 3.0 tail (time reached, event flag) when `tail` is given. */
static int step(Instance *inst, double t, double h, double *tail)
{
    if (inst->no_slave) return refuse_without_slave(inst, N("fmi2DoStep"));
    int status = ERROR;
    WITH_GIL(inst, N("fmi2DoStep"), {
        PyObject *vrs, *values;
        if (!dirty_bytes(inst, &vrs, &values)) {
            status = internal_error(inst, N("fmi2DoStep"));
        } else {
            PyObject *start = py.PyFloat_FromDouble(t), *size = py.PyFloat_FromDouble(h);
            /* step(t, h, set value references or None, set values or None): all Reals after
             * the step as bytes (FMI 3.0: and the tail), or None */
            status = start && size
                         ? take_reals_and(inst, py.PyObject_CallMethodObjArgs(inst->bridge, method.step, start,
                                                                              size, vrs ? vrs : py.None,
                                                                              values ? values : py.None, NULL),
                                          N("fmi2DoStep"), tail, tail ? 2 : 0)
                         : internal_error(inst, N("fmi2DoStep"));
            release2(start, size);
            /* refused (an output not finite, the physics failed): the values as the slave
             * has them, for the host's debugging in the error state, as a portable FMU's */
            if (status >= ERROR) refresh(inst, N("fmi2DoStep"));
        }
        release2(vrs, values);
    });
    return status;
}

int fw_do_step(Instance *inst, double t, double h)
{
    int status = step(inst, t, h, NULL);
    if (status < ERROR) inst->time = t + h;
    else inst->state = S_ERROR;
    return status;
}

int fw_do_step3(Instance *inst, double t, double h, int *event, double *reached)
{
    double tail[2] = {t + h, 0.0};
    int status = step(inst, t, h, tail);
    *event = 0;
    *reached = t + h;
    if (status >= ERROR) {
        inst->state = S_ERROR;
        return status;
    }
    /* the slave may stop only inside the step, and only when the host allows it */
    if (tail[0] != t + h) {
        if (!inst->fmi3.early_return_allowed || !(tail[0] > t && tail[0] < t + h)) {
            fw_log(inst, ERROR, "fmi3DoStep: the slave stopped at %.17g s, outside the step "
                   "(%.17g, %.17g] or without earlyReturnAllowed", tail[0], t, t + h);
            inst->state = S_ERROR;
            return ERROR;
        }
        *reached = tail[0];
    }
    *event = tail[1] != 0.0;
    inst->time = *reached;
    return status;
}

int fw_get_reals(Instance *inst, const unsigned vr[], size_t n, double out[])
{
    if (inst->no_slave) return refuse_without_slave(inst, N("fmi2GetReal"));
    if (inst->stale) {
        int status = ERROR;
        WITH_GIL(inst, N("fmi2GetReal"), {
            status = flush(inst);
            status = max_status(status, refresh(inst, N("fmi2GetReal"))); /* after the flush */
        });
        if (status >= ERROR) return status;
    }
    for (size_t i = 0; i < n; i++) out[i] = inst->reals[inst->model->vars[vr[i]].real_index];
    return OK;
}

void fw_set_reals(Instance *inst, const unsigned vr[], size_t n, const double values[])
{
    for (size_t i = 0; i < n; i++) {
        int k = inst->model->vars[vr[i]].real_index;
        inst->reals[k] = values[i];
        if (!inst->dirty[k]) {
            inst->dirty[k] = 1;
            inst->n_dirty++;
        }
    }
    /* In step mode the slave answers the set values back, and the rest changes only if the
     * model description lets an output depend on an input; before (initial unknowns depend on
     * parameters) the slave is asked again. */
    if (inst->model->set_changes_others || inst->state != S_STEP_COMPLETE) inst->stale = 1;
}

static PyObject **int_getter(VarType type) { return type == T_INTEGER ? &method.get_integer : &method.get_boolean; }
static PyObject **int_setter(VarType type) { return type == T_INTEGER ? &method.set_integer : &method.set_boolean; }

int fw_get_ints(Instance *inst, VarType type, const unsigned vr[], size_t n, int out[])
{
    const char *where = type == T_INTEGER ? N("fmi2GetInteger") : N("fmi2GetBoolean");
    if (inst->no_slave) return refuse_without_slave(inst, where);
    int status = ERROR;
    WITH_GIL(inst, where, {
        status = flush(inst);
        PyObject *refs = status < ERROR ? bytes_of(vr, n * sizeof *vr) : NULL;
        PyObject *result = refs ? py.PyObject_CallMethodObjArgs(inst->bridge, *int_getter(type), refs, NULL) : NULL;
        char *data;
        Py_ssize_t_ size;
        if (status >= ERROR) {
        } else if (!result) {
            status = internal_error(inst, where);
        } else if (result == py.None) {
            status = ERROR;
            drain(inst);
        } else if (py.PyBytes_AsStringAndSize(result, &data, &size) != 0 || (size_t)size != n * sizeof(int)) {
            status = internal_error(inst, where);
        } else {
            memcpy(out, data, n * sizeof(int));
            drain(inst);
        }
        release2(refs, result);
    });
    return status;
}

int fw_set_ints(Instance *inst, VarType type, const unsigned vr[], size_t n, const int values[])
{
    const char *where = type == T_INTEGER ? N("fmi2SetInteger") : N("fmi2SetBoolean");
    if (inst->no_slave) return refuse_without_slave(inst, where);
    int status = ERROR;
    WITH_GIL(inst, where, {
        PyObject *refs = bytes_of(vr, n * sizeof *vr), *packed = bytes_of(values, n * sizeof(int));
        status = refs && packed ? call(inst, *int_setter(type), refs, packed, NULL, where)
                                : internal_error(inst, where);
        release2(refs, packed);
    });
    return status;
}

int fw_get_strings(Instance *inst, const unsigned vr[], size_t n, const char *out[])
{
    if (inst->no_slave) return refuse_without_slave(inst, N("fmi2GetString"));
    int status = ERROR;
    WITH_GIL(inst, N("fmi2GetString"), {
        status = flush(inst);
        PyObject *refs = status < ERROR ? bytes_of(vr, n * sizeof *vr) : NULL;
        PyObject *result = refs ? py.PyObject_CallMethodObjArgs(inst->bridge, method.get_string, refs, NULL) : NULL;
        if (status >= ERROR) {
        } else if (!result) {
            status = internal_error(inst, N("fmi2GetString"));
        } else if (result == py.None) {
            status = ERROR;
            drain(inst);
        } else if (py.PyList_Size(result) != (Py_ssize_t_)n) {
            status = internal_error(inst, N("fmi2GetString"));
        } else {
            for (size_t i = 0; i < n && status < ERROR; i++) {
                PyObject *item = py.PyList_GetItem(result, (Py_ssize_t_)i);
                const char *s = item ? py.PyUnicode_AsUTF8(item) : NULL;
                if (s) out[i] = s;
                else status = internal_error(inst, N("fmi2GetString"));
            }
            if (status < ERROR) {
                if (inst->strings) py.Py_DecRef(inst->strings);
                inst->strings = result; /* the UTF-8 buffers live as long as the list */
                result = NULL;
                drain(inst);
            }
        }
        release2(refs, result);
    });
    return status;
}

int fw_set_strings(Instance *inst, const unsigned vr[], size_t n, const char *const values[])
{
    if (inst->no_slave) return refuse_without_slave(inst, N("fmi2SetString"));
    int status = ERROR;
    WITH_GIL(inst, N("fmi2SetString"), {
        PyObject *refs = bytes_of(vr, n * sizeof *vr), *list = py.PyList_New((Py_ssize_t_)n);
        for (size_t i = 0; list && i < n; i++) {
            PyObject *s = py.PyUnicode_FromString(values[i]);
            if (!s || py.PyList_SetItem(list, (Py_ssize_t_)i, s) != 0) {
                py.Py_DecRef(list);
                list = NULL;
            }
        }
        status = refs && list ? call(inst, method.set_string, refs, list, NULL, N("fmi2SetString"))
                              : internal_error(inst, N("fmi2SetString"));
        release2(refs, list);
    });
    return status;
}

int fw_get_state(Instance *inst, void **state)
{
    if (inst->no_slave) return refuse_without_slave(inst, N("fmi2GetFMUstate"));
    SavedState *saved = *state ? (SavedState *)*state : calloc(1, sizeof *saved);
    if (!saved) {
        fw_log(inst, ERROR, "%s: out of memory", N("fmi2GetFMUstate"));
        return ERROR;
    }
    int status = ERROR;
    if (py.Py_IsInitialized()) { /* else refused below by WITH_GIL, after freeing saved */
        WITH_GIL(inst, N("fmi2GetFMUstate"), {
            status = flush(inst);
            PyObject *value = status < ERROR ? py.PyObject_CallMethodObjArgs(inst->bridge, method.get_state, NULL) : NULL;
            if (status >= ERROR) {
            } else if (!value) {
                status = internal_error(inst, N("fmi2GetFMUstate"));
            } else if (value == py.None) {
                py.Py_DecRef(value);
                status = ERROR;
                drain(inst);
            } else {
                /* the host asked to overwrite it */
                release2(saved->value, saved->payload);
                saved->value = value;
                saved->payload = NULL;
                drain(inst);
            }
        });
    } else {
        fw_log(inst, ERROR, "%s: the host's Python is shutting down", N("fmi2GetFMUstate"));
    }
    if (status < ERROR) {
        saved->time = inst->time;
        saved->stop_time = inst->stop_time;
        saved->state = inst->state;
        if (saved != *state) { /* a new one: the instance frees it if the host does not */
            saved->next = inst->states;
            if (inst->states) inst->states->prev = saved;
            inst->states = saved;
        }
        *state = saved;
    } else if (saved != *state) {
        free(saved);
    }
    return status;
}

int fw_set_state(Instance *inst, void *state)
{
    if (inst->no_slave) return refuse_without_slave(inst, N("fmi2SetFMUstate"));
    SavedState *saved = state;
    int status = ERROR;
    memset(inst->dirty, 0, inst->model->n_reals); /* the state replaces what was set */
    inst->n_dirty = 0;
    WITH_GIL(inst, N("fmi2SetFMUstate"), {
        status = call(inst, method.set_state, saved->value, NULL, NULL, N("fmi2SetFMUstate"));
    });
    if (status < ERROR) {
        inst->time = saved->time;
        inst->stop_time = saved->stop_time;
        inst->state = saved->state;
    } else {
        inst->state = S_ERROR;
    }
    return status;
}

int fw_needs_resources(void) { return 1; } /* the bridge and the slave live there */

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
    if ((saved->value || saved->payload) && py.Py_IsInitialized()) {
        Gil gil = fw_gil_take();
        release2(saved->value, saved->payload);
        fw_gil_give(gil);
    }
    free(saved);
}

/* ---- serialized FMU states (serial.c: the header) -------------------------------------------
 * payload: f64 time, f64 stop time, u32 the instance state (the C side's part of a state),
 * then the bridge's bytes (bridge.py, Instance.serialize_state: the slave's state, pickled
 * after a header of its own that names the fwmav_fmu build and the slave class). */

#define C_PART 20 /* two doubles and a uint32 */
#define KNOWN_STATES (S_INSTANTIATED | S_INITIALIZATION | S_STEP_COMPLETE | S_STEP_FAILED | \
                      S_TERMINATED | S_ERROR | S_EVENT)

/* The bridge's bytes of saved (made once, kept with it). GIL held. */
static int bridge_payload(Instance *inst, SavedState *saved, const char *where, char **data,
                          Py_ssize_t_ *n)
{
    if (!saved->payload) {
        PyObject *bytes = py.PyObject_CallMethodObjArgs(inst->bridge, method.serialize_state,
                                                        saved->value, NULL);
        if (!bytes) return internal_error(inst, where);
        drain(inst);
        if (bytes == py.None) {
            py.Py_DecRef(bytes);
            return ERROR;
        }
        saved->payload = bytes;
    }
    if (py.PyBytes_AsStringAndSize(saved->payload, data, n) != 0) return internal_error(inst, where);
    return OK;
}

int fw_serialized_size(Instance *inst, void *state, size_t *size)
{
    const char *where = fw_serial_name(inst->model, FW_SERIAL_SIZE);
    int status = ERROR;
    WITH_GIL(inst, where, {
        char *data;
        Py_ssize_t_ n;
        status = bridge_payload(inst, state, where, &data, &n);
        if (status < ERROR) *size = fw_blob_header_size(inst->model) + C_PART + (size_t)n;
    });
    return status;
}

int fw_serialize_state(Instance *inst, void *state, unsigned char out[], size_t n)
{
    const Model *m = inst->model;
    const char *where = fw_serial_name(m, FW_SERIAL_WRITE);
    SavedState *saved = state;
    int status = ERROR;
    WITH_GIL(inst, where, {
        char *data;
        Py_ssize_t_ size;
        status = bridge_payload(inst, saved, where, &data, &size);
        size_t header = fw_blob_header_size(m), need = header + C_PART + (size_t)size;
        if (status < ERROR && n < need) {
            fw_log(inst, ERROR, "%s: size = %zu: the state needs %zu bytes (%s)", where, n, need,
                   fw_serial_name(m, FW_SERIAL_SIZE));
            status = ERROR;
        }
        if (status < ERROR) {
            FwWriter w = {out, 0, n, 0};
            fw_blob_write_header(&w, m, FW_BACKEND_PYTHON, NULL, need - header);
            fw_put_f64(&w, saved->time);
            fw_put_f64(&w, saved->stop_time);
            fw_put_u32(&w, (uint32_t)saved->state);
            fw_put(&w, data, (size_t)size);
            fw_blob_seal(out, header, need - header);
            if (n > need) memset(out + need, 0, n - need);
        }
    });
    return status;
}

int fw_deserialize_state(Instance *inst, const unsigned char blob[], size_t n, void **state)
{
    const Model *m = inst->model;
    const char *where = fw_serial_name(m, FW_SERIAL_READ);
    char why[512];
    const unsigned char *payload;
    size_t payload_size;
    if (!fw_blob_check(m, FW_BACKEND_PYTHON, blob, n, &payload, &payload_size, why, sizeof why)) {
        fw_log(inst, ERROR, "%s: refused: %s", where, why);
        return ERROR;
    }
    FwReader r = {payload, 0, payload_size, 0};
    double time = fw_take_f64(&r), stop_time = fw_take_f64(&r);
    uint32_t mode = fw_take_u32(&r);
    if (r.bad || !mode || (mode & (mode - 1)) || (mode & ~(uint32_t)KNOWN_STATES) ||
        (m->fmi_version != 3 && mode == S_EVENT)) {
        fw_log(inst, ERROR, "%s: refused: %s", where, r.bad ? "its payload is shorter than its "
               "fields" : "its instance state is not one of FMI's");
        return ERROR;
    }
    SavedState *saved = *state ? (SavedState *)*state : calloc(1, sizeof *saved);
    if (!saved) {
        fw_log(inst, ERROR, "%s: out of memory", where);
        return ERROR;
    }
    int status = ERROR;
    WITH_GIL_OR(inst, where, fw_log(inst, ERROR, "%s: the host's Python is shutting down", where);
                if (saved != *state) free(saved); return ERROR, {
        PyObject *bytes = bytes_of(payload + C_PART, payload_size - C_PART);
        PyObject *value = bytes ? py.PyObject_CallMethodObjArgs(inst->bridge, method.deserialize_state,
                                                                 bytes, NULL) : NULL;
        if (!value) {
            status = internal_error(inst, where);
        } else if (value == py.None) { /* refused: the bridge said why */
            py.Py_DecRef(value);
            drain(inst);
        } else {
            drain(inst);
            release2(saved->value, saved->payload);
            saved->value = value;
            saved->payload = bytes;
            bytes = NULL;
            status = OK;
        }
        if (bytes) py.Py_DecRef(bytes);
    });
    if (status < ERROR) {
        saved->time = time;
        saved->stop_time = stop_time;
        saved->state = (State)mode;
        if (saved != *state) {
            saved->next = inst->states;
            if (inst->states) inst->states->prev = saved;
            inst->states = saved;
        }
        *state = saved;
    } else if (saved != *state) {
        free(saved);
    }
    return status;
}
