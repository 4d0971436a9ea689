/* The Python runtime of the export layer.
 *
 * Finding Python. In a Python host (fmpy, libcosimpy, our orchestrator) the host's
 * interpreter is used. Otherwise the libpython already in the process (a host that loaded
 * one privately, or another of our FMUs) is used if there is one, else the one recorded at
 * build time in resources/fwmav_python.cfg, or the one of the Python named by
 * $FWMAV_PYTHON (asked with `python -I fwmav_python_runtime.py`, run without a shell).
 * Every failure is one message and NULL from fmi2Instantiate.
 *
 * One start per process. Every FMU binary has its own copy of this file's statics, so the
 * decision "start the interpreter" is taken under a lock that all binaries share: an
 * exclusive flock on the libpython file itself (a lock on the very thing being started,
 * whatever binary, version or thread asks). After dlopen, libpython is asked whether it is
 * initialised (a host may have started it privately); it is started isolated from the
 * host's PYTHON* variables (Py_IgnoreEnvironmentFlag: $PYTHONHOME=/nonexistent would end
 * the process inside Py_InitializeEx), in UTF-8 mode (file names, the resource location
 * among them, are UTF-8 whatever the host's locale), and only after checking that its
 * standard library is where the configuration says. No lock of ours is ever waited for
 * while holding the GIL.
 *
 * Lifetime. An interpreter started here is never finalised (numpy and numba cannot be
 * initialised twice in a process). The only code of ours that runs at unload is a
 * destructor that deletes this binary's pthread key: no Python, nothing that can fail.
 *
 * Threads. PyGILState_Ensure on a thread Python does not know creates a thread state and
 * Release destroys it: about 10 us a call. A thread's first call here gives it a thread
 * state that lives until the thread ends (a pthread key destructor deletes it then), so
 * each later call only takes and gives back the GIL.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <link.h>
#include <pthread.h>
#include <signal.h>
#include <spawn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>
#include <wchar.h>

#include "fwmav_export.h"

extern char **environ;

PythonApi py;

static pthread_mutex_t start_lock = PTHREAD_MUTEX_INITIALIZER; /* this binary's; no GIL held */
static int started;                                            /* py filled, Python running */
static pthread_key_t thread_key;                               /* deletes adopted thread states */
static int thread_key_made;
static pthread_key_t queue_key; /* set while this thread is in the entry queue */
static int queue_key_made;

#define PYTHON_HINT "set FWMAV_PYTHON to a Python 3 executable with numpy, scipy, numba and pythonfmu"

typedef struct {
    char executable[PATH_MAX];
    char libpython[PATH_MAX];
    char stdlib[PATH_MAX];
    char source[PATH_MAX + 64]; /* where the values came from, for messages */
} PythonConfig;

/* ---- the configuration ---------------------------------------------------------------- */

static void copy_value(char *dst, size_t n, const char *value)
{
    size_t len = strlen(value);
    while (len && (value[len - 1] == '\n' || value[len - 1] == '\r')) len--;
    if (len >= n) len = n - 1; /* a path longer than PATH_MAX cannot be opened anyway */
    memcpy(dst, value, len);
    dst[len] = 0;
}

static int parse_config(FILE *in, PythonConfig *cfg)
{
    char *line = NULL;
    size_t cap = 0;
    while (getline(&line, &cap, in) > 0) {
        if (line[0] == '#') continue;
        char *eq = strchr(line, '=');
        if (!eq) continue;
        *eq = 0;
        if (!strcmp(line, "executable")) copy_value(cfg->executable, sizeof cfg->executable, eq + 1);
        else if (!strcmp(line, "libpython")) copy_value(cfg->libpython, sizeof cfg->libpython, eq + 1);
        else if (!strcmp(line, "stdlib")) copy_value(cfg->stdlib, sizeof cfg->stdlib, eq + 1);
    }
    free(line);
    return cfg->executable[0] != 0;
}

/* `<python> -I <resources>/fwmav_python_runtime.py`, argv passed as is (no shell; -I: the
 * host's PYTHON* variables do not reach that Python either). */
static int ask_python(const char *python, const char *resources, PythonConfig *cfg, char *why,
                      size_t nwhy)
{
    char script[PATH_MAX + 64];
    if (snprintf(script, sizeof script, "%s/fwmav_python_runtime.py", resources) >= (int)sizeof script) {
        snprintf(why, nwhy, "the resource path is too long");
        return 0;
    }
    int fds[2];
    if (pipe2(fds, O_CLOEXEC) != 0) {
        snprintf(why, nwhy, "%s: cannot make a pipe: %s", cfg->source, strerror(errno));
        return 0;
    }
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, fds[1], 1);
    posix_spawn_file_actions_adddup2(&actions, fds[1], 2);
    char *argv[] = {(char *)python, "-I", script, NULL};
    pid_t pid;
    int rc = posix_spawnp(&pid, python, &actions, NULL, argv, environ); /* PATH if no '/' */
    posix_spawn_file_actions_destroy(&actions);
    close(fds[1]);
    int ok = 0;
    if (rc == 0) {
        FILE *in = fdopen(fds[0], "r");
        if (in) {
            ok = parse_config(in, cfg);
            fclose(in);
        } else {
            close(fds[0]);
        }
        int status;
        while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {}
    } else {
        close(fds[0]);
    }
    if (!ok)
        snprintf(why, nwhy, "%s: could not run it to ask where its libpython is (%s); %s",
                 cfg->source, rc ? strerror(rc) : "no answer", PYTHON_HINT);
    return ok;
}

/* The recorded Python, or the one $FWMAV_PYTHON names. */
static int read_python_config(const char *resources, PythonConfig *cfg, char *why, size_t nwhy)
{
    const char *override = getenv("FWMAV_PYTHON");
    if (override && *override) {
        snprintf(cfg->source, sizeof cfg->source, "$FWMAV_PYTHON = %.*s", PATH_MAX, override);
        return ask_python(override, resources, cfg, why, nwhy);
    }
    char path[PATH_MAX + 32];
    snprintf(path, sizeof path, "%.*s/fwmav_python.cfg", PATH_MAX, resources);
    snprintf(cfg->source, sizeof cfg->source, "recorded at build time in %.*s", PATH_MAX, path);
    FILE *in = fopen(path, "r");
    int ok = in && parse_config(in, cfg);
    if (in) fclose(in);
    if (!ok) snprintf(why, nwhy, "%s is missing or incomplete (%s)", path, PYTHON_HINT);
    return ok;
}

/* ---- resolving the API ------------------------------------------------------------------ */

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
    py.None = (PyObject *)dlsym(lib, "_Py_NoneStruct");
    PyObject **keyboard_interrupt = (PyObject **)dlsym(lib, "PyExc_KeyboardInterrupt");
    if (!py.None || !keyboard_interrupt) {
        snprintf(why, nwhy, "the Python runtime lacks %s",
                 py.None ? "PyExc_KeyboardInterrupt" : "_Py_NoneStruct");
        return 0;
    }
    py.KeyboardInterrupt = *keyboard_interrupt;
    return 1;
}

/* What starting an interpreter needs besides (legacy start API: Py_SetProgramName and
 * Py_IgnoreEnvironmentFlag are deprecated since 3.11; PEP 741's PyInitConfig would replace
 * them on 3.14+, which the FMUs are not built for yet). */
static int resolve_start_api(void *lib, char *why, size_t nwhy)
{
    void *sym;
    PYSTART(RESOLVE)
#undef RESOLVE
    return 1;
}

/* The path of a libpython already mapped into the process (loaded privately, RTLD_LOCAL,
 * by the host or by another library), or "". */
static int find_mapped(struct dl_phdr_info *info, size_t size, void *data)
{
    (void)size;
    const char *name = info->dlpi_name ? info->dlpi_name : "";
    const char *base = strrchr(name, '/');
    base = base ? base + 1 : name;
    if (!strncmp(base, "libpython3", 10)) {
        snprintf((char *)data, PATH_MAX, "%s", name);
        return 1;
    }
    return 0;
}

/* ---- starting the interpreter ------------------------------------------------------------ */

static int stdlib_present(const PythonConfig *cfg)
{
    if (!cfg->stdlib[0]) return 1; /* an older configuration: nothing to check */
    char path[PATH_MAX + 32];
    snprintf(path, sizeof path, "%.*s/encodings/__init__.py", PATH_MAX, cfg->stdlib);
    return access(path, R_OK) == 0;
}

/* Start the interpreter unless it runs (libpython loaded and resolved), holding the
 * process-wide lock on the libpython file (or the executable that has it) meanwhile. */
/* The host's disposition of SIGINT from before the layer started the interpreter, kept on
 * sys for every binary of the process (fw_pass_interrupt); absent in a Python host. It and
 * the capsule's name live as long as the process, as the entry queue does. GIL held. */
#define HOST_SIGINT_CAPSULE "fwmav_cosim.host_sigint.v1"
#define HOST_SIGINT_ATTRIBUTE "_fwmav_cosim_host_sigint_v1"

static void note_host_sigint(struct sigaction *host_sigint)
{
    char *name = host_sigint ? strdup(HOST_SIGINT_CAPSULE) : NULL;
    PyObject *capsule = name ? py.PyCapsule_New(host_sigint, name, NULL) : NULL;
    if (capsule) {
        py.PySys_SetObject(HOST_SIGINT_ATTRIBUTE, capsule);
        py.Py_DecRef(capsule);
    }
    py.PyErr_Clear();
}

static int initialize(void *lib, const char *libpath, const char *resources, PythonConfig *cfg,
                      int have_config, char *why, size_t nwhy)
{
    int fd = open(libpath, O_RDONLY | O_CLOEXEC);
    if (fd >= 0)
        while (flock(fd, LOCK_EX) != 0 && errno == EINTR) {}
    int ok = 1;
    if (!py.Py_IsInitialized()) { /* nobody started it while we waited */
        if (!have_config) have_config = read_python_config(resources, cfg, why, nwhy);
        ok = have_config;
        if (ok && access(cfg->executable, X_OK) != 0) {
            snprintf(why, nwhy, "the Python executable %s (%s) does not exist; %s",
                     cfg->executable, cfg->source, PYTHON_HINT);
            ok = 0;
        }
        if (ok && !stdlib_present(cfg)) {
            snprintf(why, nwhy, "the standard library of %s (%s) is not in %s; %s",
                     cfg->executable, cfg->source, cfg->stdlib, PYTHON_HINT);
            ok = 0;
        }
        int *ignore_environment = (int *)dlsym(lib, "Py_IgnoreEnvironmentFlag");
        if (ok && !ignore_environment && (getenv("PYTHONHOME") || getenv("PYTHONPATH"))) {
            snprintf(why, nwhy, "this Python cannot be started apart from the host's "
                     "PYTHONHOME / PYTHONPATH: unset them for the host");
            ok = 0;
        }
        ok = ok && resolve_start_api(lib, why, nwhy);
        if (ok) {
            if (ignore_environment) *ignore_environment = 1; /* the host's PYTHON* are not ours */
            /* UTF-8 mode (PEP 540) whatever the host's locale: file names, the resource
             * location among them, are UTF-8 (under LANG=C the file-system encoding would
             * be ASCII and a folder named 'ü' could not be opened). The legacy start API
             * reads the flag (PEP 587's compat configuration); PEP 741's PyInitConfig
             * ("utf8_mode") would set it on 3.14+. */
            int *utf8_mode = (int *)dlsym(lib, "Py_UTF8Mode");
            if (utf8_mode) *utf8_mode = 1;
            /* The program name makes the interpreter find its prefix and, for a venv, the
             * venv's site-packages (pyvenv.cfg beside it), as that executable would.
             * Py_SetProgramName copies it. */
            wchar_t *program = py.Py_DecodeLocale(cfg->executable, NULL);
            if (program) {
                py.Py_SetProgramName(program);
                py.PyMem_RawFree(program);
            }
            struct sigaction *host_sigint = calloc(1, sizeof *host_sigint);
            if (host_sigint) sigaction(SIGINT, NULL, host_sigint);
            py.Py_InitializeEx(0); /* 0: leave the host's signal handlers alone */
            if (py.Py_IsInitialized()) {
                note_host_sigint(host_sigint);
                py.PyEval_SaveThread(); /* release the GIL: every call takes it */
            } else {
                snprintf(why, nwhy, "Python %s (%s) failed to start", cfg->executable, cfg->source);
                ok = 0;
            }
        }
    }
    if (fd >= 0) {
        flock(fd, LOCK_UN);
        close(fd);
    }
    return ok;
}

static void thread_ends(void *state);
static void queue_abandoned(void *queue);

static int start_locked(const char *resources, char *why, size_t nwhy)
{
    PythonConfig *cfg = calloc(1, sizeof *cfg);
    char *libpath = calloc(1, PATH_MAX);
    if (!cfg || !libpath) {
        free(cfg);
        free(libpath);
        snprintf(why, nwhy, "out of memory");
        return 0;
    }
    int ok = 0, have_config = 0;
    void *lib = NULL;
    void *visible = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    Dl_info info;
    if (visible) { /* a Python host, or a libpython another FMU loaded */
        lib = RTLD_DEFAULT;
        if (dladdr(visible, &info) && info.dli_fname) snprintf(libpath, PATH_MAX, "%s", info.dli_fname);
    } else {
        dl_iterate_phdr(find_mapped, libpath);
        if (!libpath[0]) {
            if (!(have_config = read_python_config(resources, cfg, why, nwhy))) goto done;
            if (!cfg->libpython[0]) {
                snprintf(why, nwhy, "the Python %s (%s) has no shared libpython, which a host "
                         "that is not Python needs; set FWMAV_PYTHON to a Python 3 built with "
                         "--enable-shared (with numpy, scipy, numba and pythonfmu)",
                         cfg->executable, cfg->source);
                goto done;
            }
            if (access(cfg->executable, X_OK) != 0) {
                snprintf(why, nwhy, "the Python executable %s (%s) does not exist; %s",
                         cfg->executable, cfg->source, PYTHON_HINT);
                goto done;
            }
            snprintf(libpath, PATH_MAX, "%s", cfg->libpython);
        }
        /* global, so that extension modules (numpy's) find the API */
        lib = dlopen(libpath, RTLD_NOW | RTLD_GLOBAL);
        if (!lib) {
            snprintf(why, nwhy, "cannot load libpython %s (%s): %s; %s", libpath,
                     have_config ? cfg->source : "already in the process", dlerror(), PYTHON_HINT);
            goto done;
        }
    }
    if (!resolve_api(lib, why, nwhy)) goto done;
    /* libpython may be in the process and started already (a host's private one). Asked
     * under the lock even then: CPython says "initialised" before it has imported site,
     * while the binary that starts it still holds the lock. */
    ok = initialize(lib, libpath, resources, cfg, have_config, why, nwhy);
    if (ok && !thread_key_made) thread_key_made = pthread_key_create(&thread_key, thread_ends) == 0;
    if (ok && !queue_key_made) queue_key_made = pthread_key_create(&queue_key, queue_abandoned) == 0;
done:
    free(cfg);
    free(libpath);
    return ok;
}

int fw_python_start(const char *resources, char *why, size_t nwhy)
{
    pthread_mutex_lock(&start_lock);
    int ok = started || (started = start_locked(resources, why, nwhy));
    pthread_mutex_unlock(&start_lock);
    return ok;
}

/* ---- thread states ---------------------------------------------------------------------- */

static __thread int thread_seen; /* this binary has given this thread a thread state if needed */

/* A thread we gave a thread state is ending: delete it (unless Python is shutting down). */
static void thread_ends(void *state)
{
    if (!state || !py.Py_IsInitialized()) return;
    py.PyEval_RestoreThread((PyThreadState *)state);
    py.PyThreadState_Clear((PyThreadState *)state);
    py.PyEval_SaveThread();
    py.PyThreadState_Delete((PyThreadState *)state); /* needs no GIL once cleared */
}

/* The entry queue. Hosts with thread pools (libcosim, ecos) call FMUs from several threads
 * at once; all but one then wait for the GIL, and each hand-over of the GIL to a sleeping
 * thread on another core costs a futex wake-up (tens of us on a VM, more than a step of the
 * reference FMU). So our calls first queue on a lock of their own, spinning a little before
 * they sleep: the thread that finishes a call hands over to one that is still spinning
 * (ecos in parallel mode: 2.5-2.8 s without the queue, 1.7-1.8 s with it, bench/hosts.py). The lock is one for the whole process, shared by every binary through a
 * capsule on the sys module (looked up with the GIL held, never freed). A thread that
 * already holds the GIL (a host calling with it) does not queue, so no thread ever waits
 * for the queue while holding the GIL. (A thread that waits for the queue while holding a
 * Python-level lock that the slave of the thread in the queue needs would deadlock: a host
 * calling an FMU from inside a module's import, while another FMU's slave imports that
 * module. No host we know does that.) */
typedef struct {
    pthread_mutex_t lock;
    pthread_t owner; /* the thread in the queue (atomic; 0: none) */
    int depth;       /* its calls inside the queue: a signal handler, a finaliser or the
                        host's logger may call an FMU from inside a call of that thread */
} EntryQueue;

#define ENTRY_CAPSULE "fwmav_cosim.entry_queue.v2"
#define ENTRY_ATTRIBUTE "_fwmav_cosim_entry_queue_v2"
#define SPIN_NS 200000 /* 0.2 ms: longer than most steps of our FMUs */

static EntryQueue *entry_queue; /* this binary's pointer to the process's queue */
static int entry_resolved;      /* looked up (with the GIL held) */

static void resolve_entry_queue(void)
{
    entry_resolved = 1;
    PyObject *capsule = py.PySys_GetObject(ENTRY_ATTRIBUTE); /* borrowed */
    void *pointer = capsule ? py.PyCapsule_GetPointer(capsule, ENTRY_CAPSULE) : NULL;
    py.PyErr_Clear();
    if (!pointer) {
        EntryQueue *queue = calloc(1, sizeof *queue);
        if (!queue || pthread_mutex_init(&queue->lock, NULL) != 0) {
            free(queue);
            return;
        }
        /* the capsule's name in memory that outlives this binary: a binary loaded later
         * compares its own name with it after this one may be unloaded (a string constant
         * of ours would then be unmapped: a SIGSEGV in PyCapsule_GetPointer). Like the
         * queue, it lives as long as the process. */
        char *name = strdup(ENTRY_CAPSULE);
        capsule = name ? py.PyCapsule_New(queue, name, NULL) : NULL;
        if (!capsule || py.PySys_SetObject(ENTRY_ATTRIBUTE, capsule) != 0) {
            py.PyErr_Clear();
            if (capsule) py.Py_DecRef(capsule);
            free(name);
            return; /* not shared: this binary goes without a queue */
        }
        py.Py_DecRef(capsule);
        pointer = queue;
    }
    __atomic_store_n(&entry_queue, (EntryQueue *)pointer, __ATOMIC_RELEASE);
}

static long long now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static void lock_spinning(pthread_mutex_t *lock)
{
    if (pthread_mutex_trylock(lock) == 0) return;
    long long until = now_ns() + SPIN_NS;
    for (unsigned i = 1;; i++) {
#if defined(__x86_64__) || defined(__i386__)
        __builtin_ia32_pause();
#endif
        if ((i & 63) == 0) {
            if (pthread_mutex_trylock(lock) == 0) return;
            if (now_ns() > until) break;
        }
    }
    pthread_mutex_lock(lock);
}

static void enter_queue(EntryQueue *q)
{
    pthread_t self = pthread_self();
    if (__atomic_load_n(&q->owner, __ATOMIC_ACQUIRE) == self) { /* a call inside a call */
        q->depth++;
        return;
    }
    lock_spinning(&q->lock);
    __atomic_store_n(&q->owner, self, __ATOMIC_RELEASE);
    q->depth = 1;
    if (queue_key_made) pthread_setspecific(queue_key, q);
}

static void leave_queue(EntryQueue *q)
{
    if (--q->depth > 0) return;
    if (queue_key_made) pthread_setspecific(queue_key, NULL);
    __atomic_store_n(&q->owner, (pthread_t)0, __ATOMIC_RELEASE);
    pthread_mutex_unlock(&q->lock);
}

/* A thread ended inside a call (CPython ends a thread that wants the GIL while a Python
 * host shuts down): the queue must not stay taken by a thread that is gone. */
static void queue_abandoned(void *queue)
{
    EntryQueue *q = queue;
    if (q && __atomic_load_n(&q->owner, __ATOMIC_ACQUIRE) == pthread_self()) {
        q->depth = 1;
        leave_queue(q);
    }
}

Gil fw_gil_take(void)
{
    if (!thread_seen) {
        thread_seen = 1;
        if (!py.PyGILState_GetThisThreadState()) {
            /* Ensure creates the thread's state with a count of one; keeping that count
             * keeps the state after Release */
            py.PyGILState_Ensure();
            PyThreadState *state = py.PyGILState_GetThisThreadState();
            py.PyEval_SaveThread();
            if (thread_key_made) pthread_setspecific(thread_key, state);
        }
    }
    Gil gil = {0, NULL};
    EntryQueue *queue = __atomic_load_n(&entry_queue, __ATOMIC_ACQUIRE);
    if (queue && !py.PyGILState_Check()) {
        enter_queue(queue);
        gil.queue = queue;
    }
    gil.state = py.PyGILState_Ensure();
    if (!entry_resolved) resolve_entry_queue();
    return gil;
}

void fw_gil_give(Gil gil)
{
    py.PyGILState_Release(gil.state);
    if (gil.queue) leave_queue(gil.queue);
}

__attribute__((destructor)) static void unloaded(void)
{
    /* the keys' destructors are code of this binary: no thread may call them once we are
     * gone (a thread this binary gave a thread state keeps it: a small leak per thread) */
    if (thread_key_made) pthread_key_delete(thread_key);
    if (queue_key_made) pthread_key_delete(queue_key);
}

/* ---- errors ----------------------------------------------------------------------------- */

/* A KeyboardInterrupt met by this thread's call, for fw_pass_interrupt, and the host's
 * SIGINT disposition if the layer started the interpreter (else NULL). */
static __thread int interrupt_pending;
static __thread const struct sigaction *interrupt_host_sigint;

static int is_interrupt(PyObject *type)
{
    if (!type || !py.PyErr_GivenExceptionMatches(type, py.KeyboardInterrupt)) return 0;
    PyObject *capsule = py.PySys_GetObject(HOST_SIGINT_ATTRIBUTE); /* borrowed */
    interrupt_host_sigint = capsule ? py.PyCapsule_GetPointer(capsule, HOST_SIGINT_CAPSULE)
                                    : NULL;
    py.PyErr_Clear();
    return 1;
}

int fw_fetch_error(char *out, size_t n)
{
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&type, &value, &tb);
    int interrupt = is_interrupt(type);
    py.PyErr_Clear();
    PyObject *text = value && !interrupt ? py.PyObject_Str(value) : NULL;
    const char *s = text ? py.PyUnicode_AsUTF8(text) : NULL;
    if (interrupt) {
        interrupt_pending = 1;
        snprintf(out, n, "KeyboardInterrupt (the host's Ctrl-C), passed on to the host");
    } else {
        snprintf(out, n, "%s", s ? s : "unknown Python error");
    }
    py.PyErr_Clear();
    if (text) py.Py_DecRef(text);
    if (type) py.Py_DecRef(type);
    if (value) py.Py_DecRef(value);
    if (tb) py.Py_DecRef(tb);
    return interrupt;
}

void fw_clear_error(void)
{
    if (!py.PyErr_Occurred()) return;
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&type, &value, &tb);
    if (is_interrupt(type)) interrupt_pending = 1;
    py.PyErr_Clear();
    if (type) py.Py_DecRef(type);
    if (value) py.Py_DecRef(value);
    if (tb) py.Py_DecRef(tb);
}

void fw_pass_interrupt(void)
{
    if (!interrupt_pending) return;
    interrupt_pending = 0;
    if (!interrupt_host_sigint) {
        py.PyErr_SetInterrupt(); /* a Python host: as if SIGINT came again; needs no GIL */
        return;
    }
    sigaction(SIGINT, interrupt_host_sigint, NULL); /* a C host: its own Ctrl-C */
    raise(SIGINT);
}
