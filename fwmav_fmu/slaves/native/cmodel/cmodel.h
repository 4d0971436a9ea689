/* The C back end of the export layer: what a C model implements and what it is given.
 *
 * The FMI API files (fmi2_functions.c, fmi3_functions.c) and their checks (checks.c) are the
 * same for both back ends; they call the instance core of fwmav_export.h. For the Python
 * FMUs that core is instance.c (the Python bridge); for the portable FMUs it is
 * c_instance.c, over one C model of this binary: the callbacks below (after the
 * Reference-FMUs' layout: the model knows nothing of FMI's states, logging or memory).
 *
 * A portable FMU's sources are these shared files, the model's glue (model_<kind>.c), the
 * physics it needs (plant_core.c, laws.c: ports of the Python model, kept equal to it by
 * tests/test_c_*_equivalence.py), pyformat.c (Python's repr / format for the messages) and
 * fwmav_data.c, generated at packaging from the Python
 * FMU of the same model: the variable table and start values (from its modelDescription)
 * and the model's data (K(J) table, quadrature, schedule), as exact hexadecimal literals.
 */
#ifndef FW_CMODEL_H
#define FW_CMODEL_H

#include <stddef.h>

#include "fwmav_export.h"
#include "plant_core.h"
#include "pyformat.h"

/* What a model's callbacks see of their instance. */
typedef struct {
    double *r;              /* the instance's Real values, by Variable.real_index */
    int *ints;              /* Integer and Boolean values, by value reference */
    char **strings;         /* String values, by value reference */
    const Model *model;     /* the variable table */
    const void *data;       /* the model's constant data (its `load`) */
    void *state;            /* the model's state: state_size bytes, no pointers */
    double time;            /* the instance's time: the step's start, or the event's time */
    double experiment_start;
    int started;            /* a step has been made since the initialisation */
    int stop_at_events;     /* FMI 3.0 early return: a step may end at the model's event */
    double event_end;       /* set by a step that stopped early (else left NaN) */
    int event_passed;       /* set by a step that reached or passed an event */
    /* Two logs, as the Python slaves word two kinds of message (fwmav_fmu/slaves/core.py):
     * `log` for the physics (what plant_core.c and laws.c report: the counterpart of an
     * exception or a diagnostics warning), logged with what the instance was doing:
     * "<instance>: initialisation failed: <text>", "<instance>: t = 0.5 s: <text>" and
     * "<instance>: warning: initialisation: <text>", "... warning: t = 0.5 s: <text>";
     * `check_log` for the glue's own checks (fw_slave_log, fw_require_finite: the
     * counterparts of SlaveCore.fail, require_finite and warn), logged as they are:
     * "<instance>: <text>", "<instance>: warning: <text>". A physics error the Python
     * adapter catches and fails with (an FwmavError of Plant()) goes to check_log. */
    FwLog log;              /* the physics' warnings (1) and errors (3) */
    FwLog check_log;        /* the glue's own: what fw_slave_log writes to */
} CSlave;

typedef struct {
    const char *identifier;
    size_t state_size;
    /* the model's constant data from fwmav_data.c and the variable table (the slots of the
     * variables it uses, looked up by name); NULL and why if the table lacks one */
    void *(*load)(const Model *model, char *why, size_t nwhy);
    void (*unload)(void *data);
    /* fmi2ExitInitializationMode: the model's state from its parameters and inputs, and
     * its outputs; 0 after an error on the log */
    int (*initialize)(CSlave *s);
    /* one step from t to t + h (or to its event, with stop_at_events); 0 after an error */
    int (*step)(CSlave *s, double t, double h);
    /* FMI 3.0 Event Mode at s->time (NULL: nothing to do); 0 after an error */
    int (*event)(CSlave *s);
} CModelCallbacks;

/* The model of this binary (model_<kind>.c). */
extern const CModelCallbacks fw_c_model;

/* ---- fwmav_data.c (generated) ----------------------------------------------------------- */
extern const Model fw_data_model;           /* the variable table */
extern const double fw_data_start_reals[];  /* by real_index */
extern const int fw_data_start_ints[];      /* by value reference (0 where not an Integer) */
extern const char *const fw_data_start_strings[]; /* by value reference (NULL where not a String) */

/* ---- helpers for the models (c_instance.c) ----------------------------------------------- */

/* The real_index of the Real variable `name`, or -1 with why. */
int fw_real_slot(const Model *model, const char *name, char *why, size_t nwhy);
/* The value reference of the Integer or String variable `name`, or -1 with why. */
int fw_var_ref(const Model *model, const char *name, VarType type, char *why, size_t nwhy);
/* 1 if every listed Real is finite, else 0 after "<name> = <repr(value)>: must be a finite
 * number" on check_log (SlaveCore.require_finite) */
int fw_require_finite(CSlave *s, const int slots[], size_t n);
/* Log one line of the glue's own on check_log (printf format; numbers and strings quoted as
 * Python quotes them through pyformat.h, not with %g). */
void fw_slave_log(CSlave *s, int status, const char *fmt, ...) FW_PRINTF(3, 4);

#endif
