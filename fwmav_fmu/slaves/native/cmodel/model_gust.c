/* GustWind: the glue of fwmav_fmu/slaves/adapters.py GustAdapter over laws.c's gust (the
 * port of gusts.py Gust). */
#define _GNU_SOURCE
#include <stdio.h>
#include <string.h>

#include "glue.h"
#include "laws.h"

/* adapters.GUST_PARAMETERS, then the outputs */
enum { AMPLITUDE_X, AMPLITUDE_Z, START_TIME, DURATION, WIND_X, WIND_Z, N_SLOTS };
static const char *const NAMES[N_SLOTS] = {"amplitude_x", "amplitude_z", "start_time",
                                           "duration", "wind_x", "wind_z"};

typedef struct {
    int slot[N_SLOTS];
    int shape_vr;
} GustData;

static void *load(const Model *model, char *why, size_t nwhy)
{
    GustData *d = malloc(sizeof *d);
    if (!d) {
        snprintf(why, nwhy, "out of memory");
        return NULL;
    }
    d->shape_vr = fw_var_ref(model, "shape", T_STRING, why, nwhy);
    if (d->shape_vr < 0 || !fw_resolve(model, NAMES, N_SLOTS, d->slot, why, nwhy)) {
        free(d);
        return NULL;
    }
    return d;
}

static void unload(void *data) { free(data); }

#define R(i) (s->r[d->slot[i]])

/* GustAdapter.initialize: the gust at the experiment's start */
static int initialize(CSlave *s)
{
    const GustData *d = s->data;
    FwGust *gust = s->state;
    if (!fw_require_finite(s, d->slot, 4)) return 0;
    const char *shape = s->strings[d->shape_vr] ? s->strings[d->shape_vr] : "";
    if (!fw_gust_make(gust, shape, R(AMPLITUDE_X), R(AMPLITUDE_Z), R(START_TIME), R(DURATION),
                      NULL, 0)) {
        /* the GustError's text as it is, with room for the shape's repr (taken only then) */
        size_t nwhy = FW_PY_REPR_STR_SIZE(strlen(shape)) + 256;
        char *why = malloc(nwhy);
        if (!why) {
            fw_slave_log(s, 3, "shape: out of memory for the message");
            return 0;
        }
        fw_gust_make(NULL, shape, R(AMPLITUDE_X), R(AMPLITUDE_Z), R(START_TIME), R(DURATION),
                     why, nwhy);
        fw_slave_log(s, 3, "%s", why);
        free(why);
        return 0;
    }
    fw_gust_wind(gust, s->experiment_start, &R(WIND_X), &R(WIND_Z));
    return 1;
}

/* GustAdapter.advance: the gust at the step's end time */
static int step(CSlave *s, double t, double h)
{
    const GustData *d = s->data;
    s->started = 1;
    fw_gust_wind(s->state, t + h, &R(WIND_X), &R(WIND_Z));
    return 1;
}

const CModelCallbacks fw_c_model = {"GustWind", sizeof(FwGust), load, unload, initialize, step,
                                    NULL};
