/* FMI 2.0 Co-Simulation export layer of the fwmav-cosim FMUs.
 *
 * This library replaces the native library that pythonfmu 0.7 copies into every FMU. It
 * embeds (or joins) a Python interpreter and drives the pythonfmu slave object through
 * the Python half of the layer, fmi2_bridge.py, shipped in the FMU's resources.
 *
 * Why our own (README, "Using the FMUs in another tool"):
 *  - Lifetime. The library holds no C++ statics and no destructor: nothing of ours runs
 *    at dlclose or at process exit. An interpreter this library starts (non-Python host)
 *    is never finalised: numpy and numba cannot be re-initialised in one process, and
 *    Python code must not run from _dl_fini. In a Python host we only take the GIL.
 *  - No environment set-up in the host. libpython is not a link-time dependency: it is
 *    found at run time, in the process if a Python is already there (a Python host, or
 *    another of our FMUs), else dlopen'ed from the path recorded at build time in
 *    resources/fwmav_python.cfg (or the Python named by $FWMAV_PYTHON). Every failure to
 *    find it is one log line and a NULL from fmi2Instantiate.
 *  - Status. A Python exception in a slave call is fmi2Error with its message (the slave's
 *    own message when it names the bad variable). The layer never returns fmi2Fatal.
 *
 * The Python C API is called through function pointers resolved with dlsym (only
 * functions of the stable ABI, plus _Py_NoneStruct), so no Python header is needed and the
 * library does not depend on the Python version it was built against.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <wchar.h>

#include "fmi2Functions.h"

/* ---- the Python C API, resolved at run time ------------------------------------------ */

typedef struct _object PyObject;
typedef int PyGILState_STATE;
typedef struct _ts PyThreadState;
typedef long Py_ssize_t_; /* Py_ssize_t is ssize_t on every 64-bit platform we target */

#define PY_FILE_INPUT 257 /* Py_file_input */

#define PYAPI(X)                                                                              \
    X(int, Py_IsInitialized, (void))                                                         \
    X(void, Py_InitializeEx, (int))                                                          \
    X(void, Py_SetProgramName, (const wchar_t *))                                            \
    X(wchar_t *, Py_DecodeLocale, (const char *, size_t *))                                  \
    X(const char *, Py_GetVersion, (void))                                                   \
    X(PyThreadState *, PyEval_SaveThread, (void))                                            \
    X(PyGILState_STATE, PyGILState_Ensure, (void))                                           \
    X(void, PyGILState_Release, (PyGILState_STATE))                                          \
    X(void, Py_IncRef, (PyObject *))                                                         \
    X(void, Py_DecRef, (PyObject *))                                                         \
    X(PyObject *, Py_CompileString, (const char *, const char *, int))                       \
    X(PyObject *, PyEval_EvalCode, (PyObject *, PyObject *, PyObject *))                     \
    X(PyObject *, PyDict_New, (void))                                                        \
    X(PyObject *, PyDict_GetItemString, (PyObject *, const char *))                          \
    X(PyObject *, PyObject_GetAttrString, (PyObject *, const char *))                        \
    X(PyObject *, PyObject_CallFunction, (PyObject *, const char *, ...))                    \
    X(PyObject *, PyObject_CallMethodObjArgs, (PyObject *, PyObject *, ...))                 \
    X(PyObject *, PyObject_Str, (PyObject *))                                                \
    X(PyObject *, PyUnicode_InternFromString, (const char *))                                \
    X(PyObject *, PyUnicode_FromString, (const char *))                                      \
    X(const char *, PyUnicode_AsUTF8, (PyObject *))                                          \
    X(PyObject *, PyBytes_FromStringAndSize, (const char *, Py_ssize_t_))                    \
    X(int, PyBytes_AsStringAndSize, (PyObject *, char **, Py_ssize_t_ *))                    \
    X(PyObject *, PyFloat_FromDouble, (double))                                              \
    X(double, PyFloat_AsDouble, (PyObject *))                                                \
    X(PyObject *, PyObject_CallFunctionObjArgs, (PyObject *, ...))                           \
    X(int, PyObject_IsTrue, (PyObject *))                                                    \
    X(Py_ssize_t_, PySequence_Size, (PyObject *))                                            \
    X(PyObject *, PySequence_GetItem, (PyObject *, Py_ssize_t_))                             \
    X(void, PyErr_NormalizeException, (PyObject **, PyObject **, PyObject **))               \
    X(PyObject *, PyLong_FromLong, (long))                                                   \
    X(long, PyLong_AsLong, (PyObject *))                                                     \
    X(PyObject *, PyList_New, (Py_ssize_t_))                                                 \
    X(Py_ssize_t_, PyList_Size, (PyObject *))                                                \
    X(PyObject *, PyList_GetItem, (PyObject *, Py_ssize_t_))                                 \
    X(int, PyList_SetItem, (PyObject *, Py_ssize_t_, PyObject *))                            \
    X(int, PyList_SetSlice, (PyObject *, Py_ssize_t_, Py_ssize_t_, PyObject *))              \
    X(PyObject *, PyTuple_GetItem, (PyObject *, Py_ssize_t_))                                \
    X(PyObject *, PyErr_Occurred, (void))                                                    \
    X(void, PyErr_Fetch, (PyObject **, PyObject **, PyObject **))                            \
    X(void, PyErr_Clear, (void))

#define DECLARE(ret, name, args) ret(*name) args;
static struct {
    PYAPI(DECLARE)
    PyObject *None;
    int (*IsFinalizing)(void); /* _Py_IsFinalizing (3.11, 3.12) or Py_IsFinalizing (3.13+) */
} py;
#undef DECLARE

/* ---- per-process state (one copy per FMU binary) ------------------------------------- */

static pthread_mutex_t runtime_lock = PTHREAD_MUTEX_INITIALIZER;
static int runtime_ready = 0;    /* py is filled and an interpreter is running */
static PyObject *bridge_module;  /* fmi2_bridge.py, loaded once per binary */

/* the bridge's methods, by interned name */
#define METHODS(X)                                                                            \
    X(Instance) X(free) X(set_debug_logging) X(setup_experiment) X(enter_initialization_mode) \
    X(exit_initialization_mode) X(terminate) X(reset) X(get_integer) X(get_boolean)           \
    X(get_string) X(set_integer) X(set_boolean) X(set_string) X(get_state) X(set_state)      \
    X(report) X(drain_slave)
#define DECLARE_NAME(name) PyObject *name;
static struct { METHODS(DECLARE_NAME) } method;
#undef DECLARE_NAME

typedef struct {
    char *name;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    PyObject *bridge;   /* fmi2_bridge.Instance */
    PyObject *messages; /* its list of (status, category, text), drained after each call */
    PyObject *strings;  /* keeps the strings of the last fmi2GetString alive */
    /* the hot path (fmi2DoStep, fmi2GetReal, fmi2SetReal) calls the slave's own methods,
     * bound once per slave object (see bind_slave); the bridge reports their exceptions */
    PyObject *do_step, *get_real, *set_real, *log_queue;
} Instance;

static void log_plain(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status,
                      const char *fmt, ...)
{
    char text[2048];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    if (cb && cb->logger)
        cb->logger(cb->componentEnvironment, name, status,
                   status >= fmi2Error ? "logStatusError" : "logAll", "%s", text);
    else
        fprintf(stderr, "%s: %s\n", name, text);
}

/* ---- finding and starting Python ----------------------------------------------------- */

typedef struct {
    char executable[4096];
    char libpython[4096];
    char version[32];
    char source[4200]; /* where the three came from, for messages */
} PythonConfig;

static void strip(char *s)
{
    size_t n = strlen(s);
    while (n && (s[n - 1] == '\n' || s[n - 1] == '\r' || s[n - 1] == ' ')) s[--n] = 0;
}

static int parse_config(FILE *in, PythonConfig *cfg)
{
    char line[4200];
    while (fgets(line, sizeof line, in)) {
        strip(line);
        char *eq = strchr(line, '=');
        if (!eq || line[0] == '#') continue;
        *eq = 0;
        const char *key = line, *value = eq + 1;
        if (!strcmp(key, "executable")) snprintf(cfg->executable, sizeof cfg->executable, "%s", value);
        else if (!strcmp(key, "libpython")) snprintf(cfg->libpython, sizeof cfg->libpython, "%s", value);
        else if (!strcmp(key, "version")) snprintf(cfg->version, sizeof cfg->version, "%s", value);
    }
    return cfg->executable[0] != 0;
}

/* The recorded Python, or the one $FWMAV_PYTHON names (asked with python_runtime.py). */
static int read_python_config(const char *resources, PythonConfig *cfg, char *why, size_t nwhy)
{
    memset(cfg, 0, sizeof *cfg);
    const char *override = getenv("FWMAV_PYTHON");
    char path[4200];
    if (override && *override) {
        char command[8800];
        snprintf(command, sizeof command, "'%s' -I '%s/fwmav_python_runtime.py' 2>&1", override,
                 resources);
        snprintf(cfg->source, sizeof cfg->source, "$FWMAV_PYTHON = %s", override);
        FILE *pipe = popen(command, "r");
        int ok = pipe && parse_config(pipe, cfg);
        if (pipe) pclose(pipe);
        if (!ok) {
            snprintf(why, nwhy, "%s: could not run it to ask where its libpython is (set "
                     "FWMAV_PYTHON to a Python 3 executable)", cfg->source);
            return 0;
        }
        return 1;
    }
    snprintf(path, sizeof path, "%s/fwmav_python.cfg", resources);
    snprintf(cfg->source, sizeof cfg->source, "recorded at build time in %s", path);
    FILE *in = fopen(path, "r");
    int ok = in && parse_config(in, cfg);
    if (in) fclose(in);
    if (!ok) {
        snprintf(why, nwhy, "%s is missing or incomplete (set FWMAV_PYTHON to a Python 3 "
                 "executable with numpy, scipy, numba and pythonfmu)", path);
        return 0;
    }
    return 1;
}

static int resolve_api(void *lib, char *why, size_t nwhy)
{
    void *sym;
#define RESOLVE(ret, name, args)                                                              \
    if (!(sym = dlsym(lib, #name))) {                                                        \
        snprintf(why, nwhy, "the Python runtime lacks %s", #name);                           \
        return 0;                                                                            \
    }                                                                                        \
    memcpy(&py.name, &sym, sizeof sym);
    PYAPI(RESOLVE)
#undef RESOLVE
    py.None = (PyObject *)dlsym(lib, "_Py_NoneStruct");
    if (!py.None) {
        snprintf(why, nwhy, "the Python runtime lacks _Py_NoneStruct");
        return 0;
    }
    sym = dlsym(lib, "Py_IsFinalizing");
    if (!sym) sym = dlsym(lib, "_Py_IsFinalizing");
    memcpy(&py.IsFinalizing, &sym, sizeof sym);
    return 1;
}

/* Make an interpreter available: the process's own if it has one, else start the
 * recorded one. Returns 0 with a message in why on failure. Called under runtime_lock. */
static int start_runtime(const char *resources, char *why, size_t nwhy)
{
    if (runtime_ready) return 1;
    PythonConfig cfg;
    int have_config = read_python_config(resources, &cfg, why, nwhy);
    int (*already)(void) = NULL;
    void *sym = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    memcpy(&already, &sym, sizeof sym);
    void *lib = RTLD_DEFAULT;
    if (!(already && already())) {
        if (!have_config) return 0;
        /* Py_InitializeEx aborts the process if it cannot find the standard library: make
         * sure the interpreter it is told about is there */
        if (access(cfg.executable, X_OK) != 0) {
            snprintf(why, nwhy, "the Python executable %s (%s) does not exist; set "
                     "FWMAV_PYTHON to a Python 3 executable with numpy, scipy, numba and "
                     "pythonfmu", cfg.executable, cfg.source);
            return 0;
        }
        if (!already) { /* no libpython in the process yet: load the recorded one */
            if (!cfg.libpython[0]) {
                snprintf(why, nwhy, "the Python %s (%s) has no shared libpython, which a host "
                         "that is not Python needs; set FWMAV_PYTHON to a Python 3 built with "
                         "--enable-shared (with numpy, scipy, numba and pythonfmu)",
                         cfg.executable, cfg.source);
                return 0;
            }
            lib = dlopen(cfg.libpython, RTLD_NOW | RTLD_GLOBAL);
            if (!lib) {
                snprintf(why, nwhy, "cannot load libpython %s (%s): %s; set FWMAV_PYTHON to "
                         "a Python 3 executable with numpy, scipy, numba and pythonfmu",
                         cfg.libpython, cfg.source, dlerror());
                return 0;
            }
        }
        if (!resolve_api(lib, why, nwhy)) return 0;
        /* The program name makes the interpreter find its prefix and, for a venv, the
         * venv's site-packages (pyvenv.cfg next to it), as that executable would. */
        wchar_t *program = py.Py_DecodeLocale(cfg.executable, NULL);
        if (program) py.Py_SetProgramName(program); /* must outlive the interpreter */
        py.Py_InitializeEx(0);                       /* 0: leave the host's signals alone */
        if (!py.Py_IsInitialized()) {
            snprintf(why, nwhy, "Python %s (%s) failed to start", cfg.executable, cfg.source);
            return 0;
        }
        py.PyEval_SaveThread(); /* release the GIL: every call below takes it */
    } else if (!resolve_api(lib, why, nwhy)) {
        return 0;
    }
    runtime_ready = 1;
    return 1;
}

/* ---- calling into the bridge --------------------------------------------------------- */

/* Text of the pending Python exception (cleared), for a log line. */
static void fetch_error(char *out, size_t n)
{
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&type, &value, &tb);
    PyObject *text = value ? py.PyObject_Str(value) : NULL;
    const char *s = text ? py.PyUnicode_AsUTF8(text) : NULL;
    snprintf(out, n, "%s", s ? s : "unknown Python error");
    py.PyErr_Clear();
    if (text) py.Py_DecRef(text);
    if (type) py.Py_DecRef(type);
    if (value) py.Py_DecRef(value);
    if (tb) py.Py_DecRef(tb);
}

/* Forward the bridge's queued messages to the host's logger. GIL held. */
static void drain(Instance *inst)
{
    Py_ssize_t_ n = py.PyList_Size(inst->messages);
    for (Py_ssize_t_ i = 0; i < n; i++) {
        PyObject *item = py.PyList_GetItem(inst->messages, i);
        PyObject *status = item ? py.PyTuple_GetItem(item, 0) : NULL;
        PyObject *category = item ? py.PyTuple_GetItem(item, 1) : NULL;
        PyObject *text = item ? py.PyTuple_GetItem(item, 2) : NULL;
        const char *cat = category ? py.PyUnicode_AsUTF8(category) : NULL;
        const char *msg = text ? py.PyUnicode_AsUTF8(text) : NULL;
        long level = status ? py.PyLong_AsLong(status) : fmi2Error;
        if (inst->logger && cat && msg) inst->logger(inst->env, inst->name, (fmi2Status)level, cat, "%s", msg);
        py.PyErr_Clear();
    }
    if (n > 0) py.PyList_SetSlice(inst->messages, 0, n, NULL);
    py.PyErr_Clear();
}

/* A bridge method returned NULL: an exception escaped the bridge itself. GIL held. */
static fmi2Status internal_error(Instance *inst, const char *where)
{
    char text[2048];
    fetch_error(text, sizeof text);
    drain(inst);
    if (inst->logger)
        inst->logger(inst->env, inst->name, fmi2Error, "logStatusError",
                     "%s: internal error in the FMU's Python bridge: %s", where, text);
    return fmi2Error;
}

/* Result of a bridge method that returns an int status; steals result. GIL held. */
static fmi2Status status_of(Instance *inst, PyObject *result, const char *where)
{
    if (!result) return internal_error(inst, where);
    long status = py.PyLong_AsLong(result);
    py.Py_DecRef(result);
    if (status == -1 && py.PyErr_Occurred()) return internal_error(inst, where);
    drain(inst);
    return (fmi2Status)status;
}

/* bridge.<name>(args...): a new reference, or NULL with a Python exception set */
#define CALL(inst, name, ...) py.PyObject_CallMethodObjArgs((inst)->bridge, method.name, ##__VA_ARGS__, NULL)

/* ---- the hot path: the slave's own methods, called directly ------------------------- */

static void unbind_slave(Instance *inst)
{
    PyObject **bound[] = {&inst->do_step, &inst->get_real, &inst->set_real, &inst->log_queue};
    for (size_t i = 0; i < sizeof bound / sizeof *bound; i++) {
        if (*bound[i]) py.Py_DecRef(*bound[i]);
        *bound[i] = NULL;
    }
}

/* Bind the slave's do_step, get_real, set_real and log_queue (after fmi2Instantiate and
 * fmi2Reset, which makes a new slave). GIL held. */
static void bind_slave(Instance *inst)
{
    unbind_slave(inst);
    PyObject *slave = py.PyObject_GetAttrString(inst->bridge, "slave");
    if (slave && slave != py.None) {
        inst->do_step = py.PyObject_GetAttrString(slave, "do_step");
        inst->get_real = py.PyObject_GetAttrString(slave, "get_real");
        inst->set_real = py.PyObject_GetAttrString(slave, "set_real");
        inst->log_queue = py.PyObject_GetAttrString(slave, "log_queue");
    }
    if (slave) py.Py_DecRef(slave);
    if (!inst->do_step || !inst->get_real || !inst->set_real || !inst->log_queue) unbind_slave(inst);
    py.PyErr_Clear();
}

/* The slave raised in a hot-path call: the bridge logs it. GIL held. */
static fmi2Status slave_error(Instance *inst, const char *where)
{
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&type, &value, &tb);
    py.PyErr_NormalizeException(&type, &value, &tb);
    PyObject *name = py.PyUnicode_FromString(where);
    PyObject *r = py.PyObject_CallMethodObjArgs(inst->bridge, method.report, name,
                                                value ? value : py.None, tb ? tb : py.None, NULL);
    py.Py_DecRef(name);
    if (type) py.Py_DecRef(type);
    if (value) py.Py_DecRef(value);
    if (tb) py.Py_DecRef(tb);
    if (!r) return internal_error(inst, where);
    py.Py_DecRef(r);
    drain(inst);
    return fmi2Error;
}

/* After a hot-path call: the slave's queued log messages, if any, to the host. GIL held. */
static void after_slave_call(Instance *inst)
{
    if (py.PyList_Size(inst->log_queue) > 0) {
        PyObject *r = py.PyObject_CallMethodObjArgs(inst->bridge, method.drain_slave, NULL);
        if (r) py.Py_DecRef(r);
        drain(inst);
    }
}

static fmi2Status no_slave(Instance *inst, const char *where)
{
    if (inst->logger)
        inst->logger(inst->env, inst->name, fmi2Error, "logStatusError",
                     "%s: the instance has no slave (a failed fmi2Reset): free it", where);
    return fmi2Error;
}

static PyObject *reference_list(const fmi2ValueReference vr[], size_t nvr)
{
    PyObject *list = py.PyList_New((Py_ssize_t_)nvr);
    for (size_t i = 0; i < nvr; i++) py.PyList_SetItem(list, (Py_ssize_t_)i, py.PyLong_FromLong((long)vr[i]));
    return list;
}

#define ENTER(c)                                                                              \
    Instance *inst = (Instance *)(c);                                                        \
    if (!inst) return fmi2Error;                                                             \
    PyGILState_STATE gil = py.PyGILState_Ensure();                                           \
    fmi2Status status;
#define LEAVE                                                                                 \
    py.PyGILState_Release(gil);                                                              \
    return status;

static PyObject *bytes_of(const void *data, size_t size)
{
    return py.PyBytes_FromStringAndSize((const char *)data, (Py_ssize_t_)size);
}

/* ---- FMI 2.0 functions --------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

/* "file:///a%20b/resources/" -> "/a b/resources" */
static void resources_path(const char *uri, char *out, size_t n)
{
    const char *s = uri ? uri : "";
    if (!strncmp(s, "file://", 7)) {
        s += 7;
        if (!strncmp(s, "localhost/", 10)) s += 9;
    } else if (!strncmp(s, "file:", 5)) {
        s += 5;
    }
    size_t j = 0;
    for (; *s && j + 1 < n; s++) {
        if (s[0] == '%' && s[1] && s[2]) {
            char hex[3] = {s[1], s[2], 0};
            out[j++] = (char)strtol(hex, NULL, 16);
            s += 2;
        } else {
            out[j++] = *s;
        }
    }
    out[j] = 0;
    while (j > 1 && out[j - 1] == '/') out[--j] = 0;
}

static const char BOOT[] =
    "def load(path, name):\n"
    "    import importlib.util\n"
    "    spec = importlib.util.spec_from_file_location(name, path)\n"
    "    module = importlib.util.module_from_spec(spec)\n"
    "    spec.loader.exec_module(module)\n"
    "    return module\n";

/* Load fwmav_fmi2_bridge.py from this FMU's resources, once per binary. GIL held. */
static int load_bridge(const char *resources, char *why, size_t nwhy)
{
    if (bridge_module) return 1;
    char path[4200], name[64];
    snprintf(path, sizeof path, "%s/fwmav_fmi2_bridge.py", resources);
    /* a module name of this binary's own: two FMUs' bridges never collide */
    snprintf(name, sizeof name, "fwmav_fmi2_bridge_%lx", (unsigned long)(size_t)&bridge_module);
    PyObject *globals = py.PyDict_New();
    PyObject *code = py.Py_CompileString(BOOT, "<fwmav-fmi2-boot>", PY_FILE_INPUT);
    PyObject *done = code ? py.PyEval_EvalCode(code, globals, globals) : NULL;
    PyObject *load = done ? py.PyDict_GetItemString(globals, "load") : NULL; /* borrowed */
    PyObject *module = load ? py.PyObject_CallFunction(load, "ss", path, name) : NULL;
    if (!module) {
        char text[1800];
        fetch_error(text, sizeof text);
        snprintf(why, nwhy, "cannot load %s: %s", path, text);
    }
    if (done) py.Py_DecRef(done);
    if (code) py.Py_DecRef(code);
    py.Py_DecRef(globals);
    if (!module) return 0;
#define INTERN(name) method.name = py.PyUnicode_InternFromString(#name);
    METHODS(INTERN)
#undef INTERN
    bridge_module = module;
    return 1;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    const char *name = instanceName ? instanceName : "?";
    char resources[4200], why[4400];
    if (fmuType != fmi2CoSimulation) {
        log_plain(functions, name, fmi2Error, "this FMU supports Co-Simulation only");
        return NULL;
    }
    resources_path(fmuResourceLocation, resources, sizeof resources);
    pthread_mutex_lock(&runtime_lock);
    int ok = start_runtime(resources, why, sizeof why);
    pthread_mutex_unlock(&runtime_lock);
    if (!ok) {
        log_plain(functions, name, fmi2Error, "cannot start the FMU's Python: %s", why);
        return NULL;
    }
    if (py.IsFinalizing && py.IsFinalizing()) {
        log_plain(functions, name, fmi2Error, "the host's Python is shutting down");
        return NULL;
    }
    PyGILState_STATE gil = py.PyGILState_Ensure();
    pthread_mutex_lock(&runtime_lock);
    ok = load_bridge(resources, why, sizeof why);
    pthread_mutex_unlock(&runtime_lock);
    if (!ok) {
        log_plain(functions, name, fmi2Error, "%s", why);
        py.PyGILState_Release(gil);
        return NULL;
    }
    Instance *inst = (Instance *)calloc(1, sizeof *inst);
    inst->name = strdup(name);
    if (functions) {
        inst->logger = functions->logger;
        inst->env = functions->componentEnvironment;
    }
    /* Instance(...) raises nothing: on failure it queues the reason and sets .failed */
    PyObject *args[5] = {py.PyUnicode_FromString(resources), py.PyUnicode_FromString(name),
                         py.PyUnicode_FromString(fmuGUID ? fmuGUID : ""),
                         py.PyLong_FromLong(visible), py.PyLong_FromLong(loggingOn)};
    inst->bridge = py.PyObject_CallMethodObjArgs(bridge_module, method.Instance, args[0], args[1],
                                                 args[2], args[3], args[4], NULL);
    for (int i = 0; i < 5; i++) py.Py_DecRef(args[i]);
    inst->messages = inst->bridge ? py.PyObject_GetAttrString(inst->bridge, "messages") : NULL;
    PyObject *failed = inst->messages ? py.PyObject_GetAttrString(inst->bridge, "failed") : NULL;
    long is_failed = failed ? py.PyLong_AsLong(failed) : 1;
    if (failed) py.Py_DecRef(failed);
    if (!inst->messages) {
        fetch_error(why, sizeof why);
        log_plain(functions, name, fmi2Error, "cannot create the slave: %s", why);
    } else {
        drain(inst);
        bind_slave(inst);
    }
    if (is_failed) {
        if (inst->messages) py.Py_DecRef(inst->messages);
        if (inst->bridge) py.Py_DecRef(inst->bridge);
        free(inst->name);
        free(inst);
        inst = NULL;
    }
    py.PyErr_Clear();
    py.PyGILState_Release(gil);
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    if (!inst) return;
    /* In a Python host that is shutting down, the objects go with the interpreter. */
    if (!(py.IsFinalizing && py.IsFinalizing())) {
        PyGILState_STATE gil = py.PyGILState_Ensure();
        PyObject *r = CALL(inst, free);
        if (r) py.Py_DecRef(r);
        drain(inst);
        unbind_slave(inst);
        if (inst->strings) py.Py_DecRef(inst->strings);
        py.Py_DecRef(inst->messages);
        py.Py_DecRef(inst->bridge);
        py.PyErr_Clear();
        py.PyGILState_Release(gil);
    }
    free(inst->name);
    free(inst);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    ENTER(c)
    PyObject *list = py.PyList_New((Py_ssize_t_)nCategories);
    for (size_t i = 0; i < nCategories; i++)
        py.PyList_SetItem(list, (Py_ssize_t_)i,
                          py.PyUnicode_FromString(categories && categories[i] ? categories[i] : ""));
    PyObject *on = py.PyLong_FromLong(loggingOn);
    status = status_of(inst, CALL(inst, set_debug_logging, on, list), "fmi2SetDebugLogging");
    py.Py_DecRef(on);
    py.Py_DecRef(list);
    LEAVE
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    ENTER(c)
    PyObject *tol = toleranceDefined ? py.PyFloat_FromDouble(tolerance) : (py.Py_IncRef(py.None), py.None);
    PyObject *stop = stopTimeDefined ? py.PyFloat_FromDouble(stopTime) : (py.Py_IncRef(py.None), py.None);
    PyObject *start = py.PyFloat_FromDouble(startTime);
    status = status_of(inst, CALL(inst, setup_experiment, start, stop, tol), "fmi2SetupExperiment");
    py.Py_DecRef(tol);
    py.Py_DecRef(stop);
    py.Py_DecRef(start);
    LEAVE
}

#define NO_ARGUMENT_CALL(fmi_name, bridge_name)                                               \
    fmi2Status fmi_name(fmi2Component c)                                                     \
    {                                                                                        \
        ENTER(c)                                                                             \
        status = status_of(inst, CALL(inst, bridge_name), #fmi_name);                        \
        LEAVE                                                                                \
    }
NO_ARGUMENT_CALL(fmi2EnterInitializationMode, enter_initialization_mode)
NO_ARGUMENT_CALL(fmi2ExitInitializationMode, exit_initialization_mode)
NO_ARGUMENT_CALL(fmi2Terminate, terminate)

fmi2Status fmi2Reset(fmi2Component c)
{
    ENTER(c)
    status = status_of(inst, CALL(inst, reset), "fmi2Reset"); /* a new slave object */
    bind_slave(inst);
    LEAVE
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    ENTER(c)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst->do_step) {
        status = no_slave(inst, "fmi2DoStep");
        LEAVE
    }
    PyObject *t = py.PyFloat_FromDouble(currentCommunicationPoint);
    PyObject *h = py.PyFloat_FromDouble(communicationStepSize);
    PyObject *done = py.PyObject_CallFunctionObjArgs(inst->do_step, t, h, NULL);
    py.Py_DecRef(t);
    py.Py_DecRef(h);
    if (!done) {
        status = slave_error(inst, "fmi2DoStep");
    } else {
        /* a slave's do_step returns True (done) or False (failed, reason logged) */
        int ok = done == py.None || py.PyObject_IsTrue(done) == 1;
        py.Py_DecRef(done);
        py.PyErr_Clear();
        after_slave_call(inst);
        status = ok ? fmi2OK : fmi2Error;
    }
    LEAVE
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    if (nvr == 0) return c ? fmi2OK : fmi2Error;
    ENTER(c)
    if (!inst->get_real) {
        status = no_slave(inst, "fmi2GetReal");
        LEAVE
    }
    PyObject *refs = reference_list(vr, nvr);
    PyObject *result = py.PyObject_CallFunctionObjArgs(inst->get_real, refs, NULL);
    py.Py_DecRef(refs);
    if (!result) {
        status = slave_error(inst, "fmi2GetReal");
        LEAVE
    }
    status = fmi2OK;
    if (py.PySequence_Size(result) != (Py_ssize_t_)nvr) {
        py.PyErr_Clear();
        if (inst->logger)
            inst->logger(inst->env, inst->name, fmi2Error, "logStatusError",
                         "fmi2GetReal: the slave's get_real did not return %zu values", nvr);
        status = fmi2Error;
    }
    for (size_t i = 0; i < nvr && status == fmi2OK; i++) {
        PyObject *item = py.PySequence_GetItem(result, (Py_ssize_t_)i);
        double v = item ? py.PyFloat_AsDouble(item) : -1.0;
        if (item) py.Py_DecRef(item);
        if (v == -1.0 && py.PyErr_Occurred()) status = slave_error(inst, "fmi2GetReal");
        else value[i] = v;
    }
    py.Py_DecRef(result);
    if (status == fmi2OK) after_slave_call(inst);
    LEAVE
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    if (nvr == 0) return c ? fmi2OK : fmi2Error;
    ENTER(c)
    if (!inst->set_real) {
        status = no_slave(inst, "fmi2SetReal");
        LEAVE
    }
    PyObject *refs = reference_list(vr, nvr);
    PyObject *values = py.PyList_New((Py_ssize_t_)nvr);
    for (size_t i = 0; i < nvr; i++) py.PyList_SetItem(values, (Py_ssize_t_)i, py.PyFloat_FromDouble(value[i]));
    PyObject *result = py.PyObject_CallFunctionObjArgs(inst->set_real, refs, values, NULL);
    py.Py_DecRef(refs);
    py.Py_DecRef(values);
    if (!result) {
        status = slave_error(inst, "fmi2SetReal");
    } else {
        py.Py_DecRef(result);
        after_slave_call(inst);
        status = fmi2OK;
    }
    LEAVE
}

/* get_<type>(value references as bytes): the values packed as bytes, or None after the
 * bridge queued the reason */
static fmi2Status get_values(Instance *inst, PyObject *name, const fmi2ValueReference vr[],
                             size_t nvr, void *out, size_t width, const char *where)
{
    PyObject *refs = bytes_of(vr, nvr * sizeof *vr);
    PyObject *result = py.PyObject_CallMethodObjArgs(inst->bridge, name, refs, NULL);
    py.Py_DecRef(refs);
    char *data;
    Py_ssize_t_ size;
    fmi2Status status;
    if (!result) {
        status = internal_error(inst, where);
    } else if (result == py.None) {
        status = fmi2Error;
        drain(inst);
    } else if (py.PyBytes_AsStringAndSize(result, &data, &size) != 0 || (size_t)size != nvr * width) {
        status = internal_error(inst, where);
    } else {
        memcpy(out, data, nvr * width);
        status = fmi2OK;
        drain(inst);
    }
    if (result) py.Py_DecRef(result);
    return status;
}

/* set_<type>(value references as bytes, values as bytes or a list): an int status */
static fmi2Status set_values(Instance *inst, PyObject *name, const fmi2ValueReference vr[],
                             size_t nvr, PyObject *values, const char *where)
{
    PyObject *refs = bytes_of(vr, nvr * sizeof *vr);
    fmi2Status status = status_of(inst, py.PyObject_CallMethodObjArgs(inst->bridge, name, refs, values, NULL), where);
    py.Py_DecRef(refs);
    py.Py_DecRef(values);
    return status;
}

#define GET_SET(type, ctype, getter, setter)                                                  \
    fmi2Status fmi2Get##type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,     \
                             ctype value[])                                                  \
    {                                                                                        \
        if (nvr == 0) return c ? fmi2OK : fmi2Error;                                         \
        ENTER(c)                                                                             \
        status = get_values(inst, method.getter, vr, nvr, value, sizeof(ctype), "fmi2Get" #type); \
        LEAVE                                                                                \
    }                                                                                        \
    fmi2Status fmi2Set##type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,     \
                             const ctype value[])                                            \
    {                                                                                        \
        if (nvr == 0) return c ? fmi2OK : fmi2Error;                                         \
        ENTER(c)                                                                             \
        status = set_values(inst, method.setter, vr, nvr, bytes_of(value, nvr * sizeof(ctype)), \
                            "fmi2Set" #type);                                                \
        LEAVE                                                                                \
    }
GET_SET(Integer, fmi2Integer, get_integer, set_integer)
GET_SET(Boolean, fmi2Boolean, get_boolean, set_boolean)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    if (nvr == 0) return c ? fmi2OK : fmi2Error;
    ENTER(c)
    PyObject *refs = bytes_of(vr, nvr * sizeof *vr);
    PyObject *result = CALL(inst, get_string, refs); /* a list of str, or None */
    py.Py_DecRef(refs);
    if (!result) {
        status = internal_error(inst, "fmi2GetString");
    } else if (result == py.None) {
        py.Py_DecRef(result);
        status = fmi2Error;
        drain(inst);
    } else {
        status = fmi2OK;
        for (size_t i = 0; i < nvr && status == fmi2OK; i++) {
            PyObject *item = py.PyList_GetItem(result, (Py_ssize_t_)i);
            const char *s = item ? py.PyUnicode_AsUTF8(item) : NULL;
            if (s) value[i] = s;
            else status = internal_error(inst, "fmi2GetString");
        }
        if (inst->strings) py.Py_DecRef(inst->strings);
        inst->strings = result; /* the UTF-8 buffers live as long as the list */
        if (status == fmi2OK) drain(inst);
    }
    LEAVE
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    if (nvr == 0) return c ? fmi2OK : fmi2Error;
    ENTER(c)
    PyObject *list = py.PyList_New((Py_ssize_t_)nvr);
    for (size_t i = 0; i < nvr; i++)
        py.PyList_SetItem(list, (Py_ssize_t_)i, py.PyUnicode_FromString(value[i] ? value[i] : ""));
    status = set_values(inst, method.set_string, vr, nvr, list, "fmi2SetString");
    LEAVE
}

/* FMU states are Python objects, owned through the fmi2FMUstate pointer. */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    if (!FMUstate) return fmi2Error;
    ENTER(c)
    PyObject *state = CALL(inst, get_state);
    if (!state) {
        status = internal_error(inst, "fmi2GetFMUstate");
    } else if (state == py.None) {
        py.Py_DecRef(state);
        status = fmi2Error;
        drain(inst);
    } else {
        if (*FMUstate) py.Py_DecRef((PyObject *)*FMUstate); /* the host asked to overwrite it */
        *FMUstate = state;
        status = fmi2OK;
        drain(inst);
    }
    LEAVE
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    if (!FMUstate) return fmi2Error;
    ENTER(c)
    status = status_of(inst, CALL(inst, set_state, (PyObject *)FMUstate), "fmi2SetFMUstate");
    LEAVE
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    if (!FMUstate || !*FMUstate) return fmi2OK;
    ENTER(c)
    py.Py_DecRef((PyObject *)*FMUstate);
    *FMUstate = NULL;
    status = fmi2OK;
    LEAVE
}

/* ---- what a synchronous, non-serialising Co-Simulation FMU does not offer ------------ */

static fmi2Status unsupported(fmi2Component c, const char *what)
{
    Instance *inst = (Instance *)c;
    if (inst && inst->logger)
        inst->logger(inst->env, inst->name, fmi2Error, "logStatusError",
                     "%s is not supported by this FMU", what);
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
fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }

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
