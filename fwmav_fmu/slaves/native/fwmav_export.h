/* The core of the FMUs' export layer, shared by the FMI API file(s).
 *
 * Layout (after the Modelica Reference-FMUs: thin API files over one core):
 *   python_runtime.c  the Python C API resolved at run time; one interpreter start per
 *                     process, whatever binary or thread asks first; one Python thread
 *                     state per host thread
 *   model.c           the FMU's variable table (resources/fwmav_model.txt), read once per
 *                     binary: value references, types, causality, variability, the GUID
 *   instance.c        one instance: its state machine, its log, its value cache, and the
 *                     calls into the Python bridge (bridge.py)
 *   checks.c          the argument checks both API files make
 *   serial.c          the serialized FMU state's format (both back ends)
 *   log.c             logging to the host, shared with the C back end (cmodel/c_instance.c,
 *                     the portable FMUs' instance core over a C model instead of Python)
 *   fmi2_functions.c  the FMI 2.0 Co-Simulation API: argument and state checks, then the core
 *   fmi3_functions.c  the FMI 3.0 Co-Simulation API (early return, Event Mode), the same way
 */
#ifndef FWMAV_EXPORT_H
#define FWMAV_EXPORT_H

#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

/* printf-style checks of the log functions (mingw-w64 with __USE_MINGW_ANSI_STDIO formats
 * as C99 says, which its default "printf" attribute does not know) */
#if defined(__MINGW32__)
#define FW_PRINTF(fmt, args) __attribute__((format(gnu_printf, fmt, args)))
#elif defined(__GNUC__)
#define FW_PRINTF(fmt, args) __attribute__((format(printf, fmt, args)))
#else
#define FW_PRINTF(fmt, args)
#endif

/* ---- the Python C API (stable ABI only), resolved with dlsym ------------------------- */

typedef struct _object PyObject;
typedef int PyGILState_STATE;
typedef struct _ts PyThreadState;
typedef long Py_ssize_t_; /* Py_ssize_t is ssize_t on every 64-bit platform we target */

#define PY_FILE_INPUT 257 /* Py_file_input */

/* needed only to start an interpreter (resolved then: a Python host may lack them) */
#define PYSTART(X)                                                                            \
    X(void, Py_InitializeEx, (int))                                                          \
    X(void, Py_SetProgramName, (const wchar_t *))                                            \
    X(wchar_t *, Py_DecodeLocale, (const char *, size_t *))                                  \
    X(void, PyMem_RawFree, (void *))

#define PYAPI(X)                                                                              \
    X(int, Py_IsInitialized, (void))                                                         \
    X(PyThreadState *, PyEval_SaveThread, (void))                                            \
    X(void, PyEval_RestoreThread, (PyThreadState *))                                         \
    X(PyGILState_STATE, PyGILState_Ensure, (void))                                           \
    X(void, PyGILState_Release, (PyGILState_STATE))                                          \
    X(PyThreadState *, PyGILState_GetThisThreadState, (void))                                \
    X(void, PyThreadState_Clear, (PyThreadState *))                                          \
    X(void, PyThreadState_Delete, (PyThreadState *))                                         \
    X(void, Py_IncRef, (PyObject *))                                                         \
    X(void, Py_DecRef, (PyObject *))                                                         \
    X(PyObject *, Py_CompileString, (const char *, const char *, int))                       \
    X(PyObject *, PyEval_EvalCode, (PyObject *, PyObject *, PyObject *))                     \
    X(PyObject *, PyDict_New, (void))                                                        \
    X(PyObject *, PyDict_GetItemString, (PyObject *, const char *))                          \
    X(void, PyDict_Clear, (PyObject *))                                                      \
    X(PyObject *, PyModule_GetDict, (PyObject *))                                            \
    X(PyObject *, PyObject_GetAttrString, (PyObject *, const char *))                        \
    X(PyObject *, PyObject_CallMethodObjArgs, (PyObject *, PyObject *, ...))                 \
    X(PyObject *, PyObject_CallFunctionObjArgs, (PyObject *, ...))                           \
    X(PyObject *, PyObject_Str, (PyObject *))                                                \
    X(PyObject *, PyUnicode_InternFromString, (const char *))                                \
    X(PyObject *, PyUnicode_FromString, (const char *))                                      \
    X(PyObject *, PyUnicode_DecodeUTF8, (const char *, Py_ssize_t_, const char *))           \
    X(const char *, PyUnicode_AsUTF8, (PyObject *))                                          \
    X(PyObject *, PyBytes_FromStringAndSize, (const char *, Py_ssize_t_))                    \
    X(int, PyBytes_AsStringAndSize, (PyObject *, char **, Py_ssize_t_ *))                    \
    X(PyObject *, PyFloat_FromDouble, (double))                                              \
    X(PyObject *, PyLong_FromLong, (long))                                                   \
    X(long, PyLong_AsLong, (PyObject *))                                                     \
    X(PyObject *, PyList_New, (Py_ssize_t_))                                                 \
    X(Py_ssize_t_, PyList_Size, (PyObject *))                                                \
    X(PyObject *, PyList_GetItem, (PyObject *, Py_ssize_t_))                                 \
    X(int, PyList_SetItem, (PyObject *, Py_ssize_t_, PyObject *))                            \
    X(int, PyList_SetSlice, (PyObject *, Py_ssize_t_, Py_ssize_t_, PyObject *))              \
    X(PyObject *, PyTuple_GetItem, (PyObject *, Py_ssize_t_))                                \
    X(PyObject *, PyErr_Occurred, (void))                                                    \
    X(int, PyGILState_Check, (void))                                                         \
    X(PyObject *, PySys_GetObject, (const char *))                                           \
    X(int, PySys_SetObject, (const char *, PyObject *))                                      \
    X(PyObject *, PyCapsule_New, (void *, const char *, void (*)(PyObject *)))               \
    X(void *, PyCapsule_GetPointer, (PyObject *, const char *))                              \
    X(void, PyErr_Fetch, (PyObject **, PyObject **, PyObject **))                            \
    X(void, PyErr_SetInterrupt, (void))                                                      \
    X(int, PyErr_GivenExceptionMatches, (PyObject *, PyObject *))                            \
    X(void, PyErr_Clear, (void))

#define FW_DECLARE(ret, name, args) ret(*name) args;
typedef struct {
    PYAPI(FW_DECLARE)
    PYSTART(FW_DECLARE)
    PyObject *None;
    PyObject *KeyboardInterrupt; /* PyExc_KeyboardInterrupt */
} PythonApi;
#undef FW_DECLARE

extern PythonApi py; /* filled by fw_python_start */

/* Make an interpreter available to this binary: the process's own if it has one, else
 * the Python recorded in resources/fwmav_python.cfg (or named by $FWMAV_PYTHON), started
 * once for the whole process. Never called with the GIL held. Returns 0 with a message. */
int fw_python_start(const char *resources, char *why, size_t nwhy);

/* Take / give back the GIL; the first call on a thread Python does not know gives that
 * thread one thread state for its lifetime (not one per call). */
typedef struct {
    PyGILState_STATE state;
    void *queue; /* the process-wide entry queue this call went through (python_runtime.c) */
} Gil;
Gil fw_gil_take(void);
void fw_gil_give(Gil);

/* The text of the pending Python exception (cleared); 1 if it is a KeyboardInterrupt: the
 * host's Ctrl-C, which the bridge lets through, is noted for fw_pass_interrupt. GIL held. */
int fw_fetch_error(char *out, size_t n);

/* Clear the pending Python exception, if any, noting a KeyboardInterrupt. GIL held. */
void fw_clear_error(void);

/* At the end of a call, once its log lines have reached the host: a KeyboardInterrupt the
 * call met is handed back to the host. Not earlier: a Python host's logger callback would
 * get it, and ctypes drops an exception raised there. A Python host gets it again
 * (PyErr_SetInterrupt: its main thread raises it at its next bytecode). A host whose
 * interpreter the layer started (a C host) gets the SIGINT as it would without our FMUs:
 * its own disposition of SIGINT from before the start (which a library imported into the
 * interpreter may have replaced with Python's handler) is restored and the signal raised,
 * so the default ends the process, an ignored one is ignored, the host's handler runs;
 * re-arming Python's flag there would only cut the next FMU's call short, and the next. */
void fw_pass_interrupt(void);

/* ---- the variable table -------------------------------------------------------------- */

typedef enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING } VarType;
typedef enum { C_PARAMETER, C_CALCULATED, C_INPUT, C_OUTPUT, C_LOCAL, C_INDEPENDENT } Causality;
typedef enum { V_CONSTANT, V_FIXED, V_TUNABLE, V_DISCRETE, V_CONTINUOUS } Variability;

typedef struct {
    VarType type;
    Causality causality;
    Variability variability;
    int real_index; /* position in the Real value cache, -1 for other types */
    double min, max; /* the modelDescription's range (-inf, inf if none) */
    char *name;
} Variable;

typedef struct {
    int fmi_version;     /* 2 or 3: the API that may instantiate this FMU */
    char *guid;          /* FMI 3.0: the instantiation token */
    int set_changes_others; /* a set input may change outputs (not "independent" in the table) */
    size_t n_vars;       /* value references are 0 .. n_vars - 1 */
    Variable *vars;
    size_t n_reals;      /* Real variables, in value-reference order */
    unsigned *real_vrs;
} Model;

/* This binary's model, read from <resources>/fwmav_model.txt by the first instance and
 * released with the last (fw_model_release). NULL with a message on failure. */
const Model *fw_model_acquire(const char *resources, char *why, size_t nwhy);
void fw_model_release(void);

/* ---- instances ------------------------------------------------------------------------ */

/* The instance states of FMI 2.0 Co-Simulation (section 4.2.4), and FMI 3.0's Event Mode,
 * as bits for the masks. */
typedef enum {
    S_INSTANTIATED = 1 << 0,
    S_INITIALIZATION = 1 << 1,
    S_STEP_COMPLETE = 1 << 2,
    S_STEP_FAILED = 1 << 3,
    S_TERMINATED = 1 << 4,
    S_ERROR = 1 << 5,
    S_EVENT = 1 << 6, /* FMI 3.0 Event Mode (S_STEP_COMPLETE is FMI 3.0's Step Mode) */
} State;

typedef struct Instance Instance;

typedef void (*fw_logger)(void *env, const char *instance, int status, const char *category,
                          const char *message, ...);

/* FMI 3.0's logger (fmi3LogMessageCallback): no instance name, no '#' convention. */
typedef void (*fw_logger3)(void *env, int status, const char *category, const char *message);

/* What an FMI 3.0 host chose at fmi3InstantiateCoSimulation. */
typedef struct {
    int event_mode_used;      /* the plant asks for Event Mode at its crossings */
    int early_return_allowed; /* the plant's steps stop at its crossings */
    fw_logger3 logger;
} Fmi3Options;

/* Log one line through the host's logger ('#' doubled, FMI 2.0 section 2.1.5), or to
 * stderr when the host gave none. */
void fw_log_to(fw_logger logger, void *env, const char *instance, int status,
               const char *fmt, ...) FW_PRINTF(5, 6);
void fw_log(Instance *inst, int status, const char *fmt, ...) FW_PRINTF(3, 4);

/* log.c, shared by both back ends: a status's log category; one line to an FMI 2.0 logger
 * ('#' doubled) or stderr; printf into a malloc'ed string (NULL if out of memory). */
const char *fw_category_of(int status);
void fw_emit(fw_logger logger, void *env, const char *instance, int status,
             const char *category, const char *text);
char *fw_vformat(const char *fmt, va_list ap);

const char *fw_state_name(State s);
State fw_state(const Instance *inst);
const Model *fw_model_of(const Instance *inst);
double fw_time(const Instance *inst);
/* The stop time of fmi2SetupExperiment / fmi3EnterInitializationMode, or +inf when none
 * was defined (and after a reset); part of an FMU state. */
double fw_stop_time(const Instance *inst);

/* Create an instance (Python started, bridge loaded, slave built); NULL after a log line.
 * An FMI 3.0 instance has `fmi3` (and logs through its logger), an FMI 2.0 one NULL. */
Instance *fw_instantiate(const char *name, const char *resources, const Model *model,
                         fw_logger logger, void *env, int visible, int logging_on,
                         const Fmi3Options *fmi3);
/* Log one line before an instance exists, to an FMI 3.0 host's logger (or stderr). */
void fw_log3_to(fw_logger3 logger, void *env, const char *instance, int status,
                const char *fmt, ...) FW_PRINTF(5, 6);
void fw_free(Instance *inst);

/* Calls into the slave. Each returns an FMI status (0 OK ... 3 error) and moves the state
 * machine as FMI 2.0 says; the API file has checked the state and the arguments. */
int fw_set_debug_logging(Instance *inst, int on, size_t n, const char *const categories[]);
int fw_setup_experiment(Instance *inst, int tolerance_defined, double tolerance, double start,
                        int stop_defined, double stop);
int fw_enter_initialization(Instance *inst);
int fw_exit_initialization(Instance *inst);
int fw_terminate(Instance *inst);
int fw_reset(Instance *inst);
int fw_do_step(Instance *inst, double t, double h);
/* FMI 3.0: a step that may stop early at an event of the slave (early return allowed);
 * *reached is the time the step reached, *event whether it reached an event. */
int fw_do_step3(Instance *inst, double t, double h, int *event, double *reached);
/* FMI 3.0 Event Mode: the slave's discrete states at an event; the modes themselves. */
int fw_update_discrete_states(Instance *inst);
void fw_enter_mode(Instance *inst, State mode);
int fw_event_mode_used(const Instance *inst);

/* Reals come from the instance's cache (refreshed after every call into Python); set
 * values are handed to the slave before its next call. */
int fw_get_reals(Instance *inst, const unsigned vr[], size_t n, double out[]);
void fw_set_reals(Instance *inst, const unsigned vr[], size_t n, const double values[]);
/* Integers and Booleans as int32, through Python. */
int fw_get_ints(Instance *inst, VarType type, const unsigned vr[], size_t n, int out[]);
int fw_set_ints(Instance *inst, VarType type, const unsigned vr[], size_t n, const int values[]);
int fw_get_strings(Instance *inst, const unsigned vr[], size_t n, const char *out[]);
int fw_set_strings(Instance *inst, const unsigned vr[], size_t n, const char *const values[]);

/* FMU states: the slave's state with the instance's time and state machine state. */
int fw_get_state(Instance *inst, void **state);
int fw_set_state(Instance *inst, void *state);
void fw_free_state(Instance *inst, void *state);
/* 1 if `state` is one of the instance's live FMU states (made by its get and not freed):
 * pointers are compared, never followed, so a state of another instance or a freed one is
 * refused before it is touched. */
int fw_state_is_mine(const Instance *inst, const void *state);

/* Serialized FMU states (serial.c: the format, shared by both back ends). The API file has
 * checked the instance's state, the pointers and that `state` is one of the instance's. */
int fw_serialized_size(Instance *inst, void *state, size_t *size);
int fw_serialize_state(Instance *inst, void *state, unsigned char out[], size_t n);
/* A new FMU state of the instance (or *state overwritten, if it is one of its) from a blob
 * fw_blob_check accepts; refused with Error and one log line naming why. */
int fw_deserialize_state(Instance *inst, const unsigned char blob[], size_t n, void **state);

#define FW_BLOB_VERSION 1
enum { FW_BACKEND_PYTHON = 1, FW_BACKEND_C = 2 };
enum { FW_SERIAL_SIZE, FW_SERIAL_WRITE, FW_SERIAL_READ }; /* fw_serial_name */
/* A writer that only counts while out is NULL; a reader that turns bad past its end. */
typedef struct {
    unsigned char *out;
    size_t pos, cap;
    int overflow;
} FwWriter;
typedef struct {
    const unsigned char *in;
    size_t pos, n;
    int bad;
} FwReader;
void fw_put(FwWriter *w, const void *data, size_t n);
void fw_put_u32(FwWriter *w, uint32_t v);
void fw_put_u64(FwWriter *w, uint64_t v);
void fw_put_f64(FwWriter *w, double v);
int fw_take(FwReader *r, void *out, size_t n);
uint32_t fw_take_u32(FwReader *r);
uint64_t fw_take_u64(FwReader *r);
double fw_take_f64(FwReader *r);
uint64_t fw_fnv1a(const void *data, size_t n);
const char *fw_serial_name(const Model *model, int which);
size_t fw_blob_header_size(const Model *model);
/* The header; its checksum from `payload` (or 0 if NULL: fw_blob_seal fills it in later). */
void fw_blob_write_header(FwWriter *w, const Model *model, int backend, const void *payload,
                          size_t payload_size);
void fw_blob_seal(unsigned char *blob, size_t header_size, size_t payload_size);
/* 1 and the payload if `blob` is a state of this model, back end and build; else 0 and why. */
int fw_blob_check(const Model *model, int backend, const unsigned char *blob, size_t n,
                  const unsigned char **payload, size_t *payload_size, char *why, size_t nwhy);

/* ---- the argument checks of both API files (checks.c); each logs why and returns 1 ------ */

/* The call is not allowed in the instance's state: logs the allowed ones, returns Error. */
int fw_illegal_state(Instance *inst, const char *fname, int mask);
/* NULL arrays with nvr > 0, unknown value references, a type that is not `type`. */
int fw_bad_references(Instance *inst, const char *fname, const unsigned vr[], size_t nvr,
                      const void *values, VarType type);
/* Outputs, locals, constants, calculated parameters; fixed parameters after initialisation. */
int fw_not_settable(Instance *inst, const char *fname, const unsigned vr[], size_t nvr);
/* NaN or an infinity, and values outside the modelDescription's min/max (doubles, or ints
 * when values is NULL). */
int fw_out_of_range(Instance *inst, const char *fname, const unsigned vr[], size_t nvr,
                    const double values[], const int ints[]);
/* A step whose end t + h is past the defined stop time (fw_stop_time). */
int fw_past_stop_time(Instance *inst, const char *fname, double t, double h);
/* A resource location (file URI or absolute path) -> a malloc'ed folder, or NULL and why. */
char *fw_resources_path(const char *location, char *why, size_t nwhy);
/* What an instance core that reads no file takes instead: an empty malloc'ed folder name. */
char *fw_no_resources(char *why, size_t nwhy);
/* 1 if the instance core reads the FMU's resources (the Python bridge: instance.c), 0 if
 * not (the C models: cmodel/c_instance.c), so that a host may pass any resource location,
 * or NULL, to a portable FMU. */
int fw_needs_resources(void);

#endif
