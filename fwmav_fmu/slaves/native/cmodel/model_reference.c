/* SpeedReference: the glue of fwmav_fmu/slaves/adapters.py ReferenceAdapter over laws.c's
 * profile (the port of reference.py parse_profile and Profile.at). */
#define _GNU_SOURCE
#include <stdio.h>
#include <string.h>

#include "glue.h"
#include "laws.h"

typedef struct {
    int vx_ref;
    int profile_vr;
} ReferenceData;

static void *load(const Model *model, char *why, size_t nwhy)
{
    ReferenceData *d = malloc(sizeof *d);
    if (!d) {
        snprintf(why, nwhy, "out of memory");
        return NULL;
    }
    d->profile_vr = fw_var_ref(model, "profile", T_STRING, why, nwhy);
    d->vx_ref = fw_real_slot(model, "vx_ref", why, nwhy);
    if (d->profile_vr < 0 || d->vx_ref < 0) {
        free(d);
        return NULL;
    }
    return d;
}

static void unload(void *data) { free(data); }

/* ReferenceAdapter.initialize: f"profile = {profile!r}: {ProfileError}" if refused (the
 * message's room, for the profile's repr twice at most, taken only then) */
static int initialize(CSlave *s)
{
    const ReferenceData *d = s->data;
    FwProfile *profile = s->state;
    const char *text = s->strings[d->profile_vr] ? s->strings[d->profile_vr] : "";
    if (!fw_parse_profile(text, profile, NULL, 0)) {
        size_t n = FW_PY_REPR_STR_SIZE(strlen(text)), nwhy = n + 256;
        char *quoted = malloc(n + nwhy);
        if (!quoted) {
            fw_slave_log(s, 3, "profile: out of memory for the message");
            return 0;
        }
        char *why = quoted + n;
        fw_parse_profile(text, NULL, why, nwhy);
        fw_slave_log(s, 3, "profile = %s: %s", fw_py_repr_str(text, quoted, n), why);
        free(quoted);
        return 0;
    }
    s->r[d->vx_ref] = fw_profile_at(profile, 0.0);
    return 1;
}

/* ReferenceAdapter.advance: the profile at the step's end */
static int step(CSlave *s, double t, double h)
{
    const ReferenceData *d = s->data;
    const FwProfile *profile = s->state;
    if (!s->started) {
        s->r[d->vx_ref] = fw_profile_at(profile, t);
        s->started = 1;
    }
    s->r[d->vx_ref] = fw_profile_at(profile, t + h);
    return 1;
}

const CModelCallbacks fw_c_model = {"SpeedReference", sizeof(FwProfile), load, unload,
                                    initialize, step, NULL};
