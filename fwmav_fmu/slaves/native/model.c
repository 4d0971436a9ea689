/* The FMU's variable table, resources/fwmav_model.txt, written at packaging time from the
 * modelDescription (native/__init__.py, model_table):
 *
 *   fmi_version <2|3>                      (2 if absent: tables written before FMI 3.0)
 *   guid <the modelDescription's guid (FMI 3.0: its instantiationToken)>
 *   outputs_independent_of_inputs <1 if every output depends on no input and there are no
 *                                  locals: a set input changes nothing else the host reads>
 *   var <valueReference> <Real|Integer|Boolean|String> <causality> <variability> <name>
 *   range <valueReference> <min> <max>      (a Real's or Integer's declared range)
 *
 * Read once per binary by its first instance, released with its last, under a lock of
 * its own (pure C: never held with the GIL).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include <string.h>
#include <sys/stat.h>

#include "fwmav_export.h"

static pthread_mutex_t model_lock = PTHREAD_MUTEX_INITIALIZER;
static Model *model;
static size_t model_users;

static int lookup(const char *word, const char *const names[], int n)
{
    for (int i = 0; i < n; i++)
        if (!strcmp(word, names[i])) return i;
    return -1;
}

static const char *const TYPES[] = {"Real", "Integer", "Boolean", "String"};
static const char *const CAUSALITIES[] = {"parameter", "calculatedParameter", "input",
                                          "output", "local", "independent"};
static const char *const VARIABILITIES[] = {"constant", "fixed", "tunable", "discrete",
                                            "continuous"};

static void free_model(Model *m)
{
    if (!m) return;
    for (size_t i = 0; i < m->n_vars; i++) free(m->vars[i].name);
    free(m->vars);
    free(m->real_vrs);
    free(m->guid);
    free(m);
}

/* One "var" line into m (vars grown as needed). Returns 0 on a malformed line. */
static int add_variable(Model *m, char *rest, size_t *cap)
{
    unsigned vr;
    char type[16], causality[32], variability[16];
    int used = 0;
    if (sscanf(rest, "%u %15s %31s %15s %n", &vr, type, causality, variability, &used) != 4) return 0;
    int t = lookup(type, TYPES, 4), c = lookup(causality, CAUSALITIES, 6),
        v = lookup(variability, VARIABILITIES, 5);
    if (t < 0 || c < 0 || v < 0 || vr > 1000000) return 0;
    if (vr >= *cap) {
        size_t grown = vr + 64;
        Variable *vars = realloc(m->vars, grown * sizeof *vars);
        if (!vars) return 0;
        memset(vars + *cap, 0, (grown - *cap) * sizeof *vars);
        m->vars = vars;
        *cap = grown;
    }
    if (m->vars[vr].name) return 0; /* a value reference twice */
    char *name = rest + used;
    name[strcspn(name, "\r\n")] = 0;
    m->vars[vr] = (Variable){(VarType)t, (Causality)c, (Variability)v, -1, -INFINITY, INFINITY,
                             strdup(name)};
    if (!m->vars[vr].name) return 0;
    if (vr + 1 > m->n_vars) m->n_vars = vr + 1;
    return 1;
}

/* One "range" line (after its variable's line). */
static int set_range(Model *m, const char *rest)
{
    unsigned vr;
    char low[64], high[64];
    if (sscanf(rest, "%u %63s %63s", &vr, low, high) != 3 || vr >= m->n_vars || !m->vars[vr].name)
        return 0;
    char *end_low, *end_high;
    double a = strtod(low, &end_low), b = strtod(high, &end_high);
    if (*end_low || *end_high || !(a <= b)) return 0;
    m->vars[vr].min = a;
    m->vars[vr].max = b;
    return 1;
}

/* Why the table cannot be opened: the resources folder is gone (a host deleted the folder
 * it extracted the FMU to), the table is missing from it (the FMU was not packaged by our
 * layer), or the system's reason. */
static void explain_missing(const char *resources, const char *path, int err, char *why,
                            size_t nwhy)
{
    struct stat st;
    if (stat(resources, &st) != 0 || !S_ISDIR(st.st_mode))
        snprintf(why, nwhy, "the FMU's resources folder %s %s (the folder the FMU was "
                 "extracted to was deleted or moved since: extract the FMU again)", resources,
                 stat(resources, &st) != 0 ? "does not exist" : "is not a folder");
    else if (err == ENOENT)
        snprintf(why, nwhy, "%s: no such file (the FMU was not packaged by fwmav-cosim's "
                 "export layer: repackage it)", path);
    else
        snprintf(why, nwhy, "%s: cannot open it: %s", path, strerror(err));
}

static Model *read_model(const char *resources, const char *path, char *why, size_t nwhy)
{
    FILE *in = fopen(path, "r");
    if (!in) {
        explain_missing(resources, path, errno, why, nwhy);
        return NULL;
    }
    Model *m = calloc(1, sizeof *m);
    if (m) {
        m->set_changes_others = 1; /* unless the table says otherwise */
        m->fmi_version = 2;
    }
    char *line = NULL;
    size_t cap = 0, vars_cap = 0, number = 0, bad_line = 0;
    int ok = m != NULL;
    while (ok && getline(&line, &cap, in) > 0) {
        number++;
        if (!strncmp(line, "guid ", 5)) {
            line[strcspn(line, "\r\n")] = 0;
            free(m->guid);
            ok = (m->guid = strdup(line + 5)) != NULL;
        } else if (!strncmp(line, "fmi_version ", 12)) {
            m->fmi_version = atoi(line + 12);
            ok = m->fmi_version == 2 || m->fmi_version == 3;
            if (!ok) bad_line = number;
        } else if (!strncmp(line, "outputs_independent_of_inputs ", 30)) {
            m->set_changes_others = atoi(line + 30) != 1;
        } else if (!strncmp(line, "var ", 4)) {
            ok = add_variable(m, line + 4, &vars_cap);
            if (!ok) bad_line = number;
        } else if (!strncmp(line, "range ", 6)) {
            ok = set_range(m, line + 6);
            if (!ok) bad_line = number;
        }
    }
    free(line);
    fclose(in);
    if (ok && m->guid) {
        for (size_t vr = 0; vr < m->n_vars && ok; vr++) ok = m->vars[vr].name != NULL;
    }
    if (ok && m->guid) {
        m->real_vrs = calloc(m->n_vars ? m->n_vars : 1, sizeof *m->real_vrs);
        ok = m->real_vrs != NULL;
        for (size_t vr = 0; ok && vr < m->n_vars; vr++)
            if (m->vars[vr].type == T_REAL) {
                m->vars[vr].real_index = (int)m->n_reals;
                m->real_vrs[m->n_reals++] = (unsigned)vr;
            }
    }
    if (!ok || !m->guid) {
        if (!m) snprintf(why, nwhy, "out of memory");
        else if (bad_line) snprintf(why, nwhy, "%s: line %zu is not a variable of the table", path, bad_line);
        else snprintf(why, nwhy, "%s: no guid, or value references with gaps", path);
        free_model(m);
        return NULL;
    }
    return m;
}

const Model *fw_model_acquire(const char *resources, char *why, size_t nwhy)
{
    pthread_mutex_lock(&model_lock);
    if (!model) {
        char *path = NULL;
        if (asprintf(&path, "%s/fwmav_model.txt", resources) < 0) path = NULL;
        model = path ? read_model(resources, path, why, nwhy) : NULL;
        if (!path) snprintf(why, nwhy, "out of memory");
        free(path);
    }
    if (model) model_users++;
    const Model *m = model;
    pthread_mutex_unlock(&model_lock);
    return m;
}

void fw_model_release(void)
{
    pthread_mutex_lock(&model_lock);
    if (model_users && --model_users == 0) {
        free_model(model);
        model = NULL;
    }
    pthread_mutex_unlock(&model_lock);
}
