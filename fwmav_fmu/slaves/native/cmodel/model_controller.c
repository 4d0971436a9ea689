/* The controllers FwmavController, TrimController, FixedGainController and FwmavSampledLQR:
 * the glue of fwmav_fmu/slaves/adapters.py ControllerAdapter (with ScheduledLaw, TrimLaw,
 * FixedGainLaw, SampledLaw) over laws.c (the port of control_law.py and sampled_lqr.py).
 * Which law, and its schedule, come from fwmav_data.c (the FixedGainController's schedule is
 * written restricted to the hover gains, GainSchedule.restricted_to(0.0)). */
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "glue.h"
#include "laws.h"

extern const int fw_data_law;
extern const int fw_data_schedule_n, fw_data_schedule_row_size;
extern const double fw_data_schedule_speeds[], fw_data_schedule_rows[];
extern const char fw_data_schedule_source[];

/* CONTROLLER_INPUTS (interface.py), then the outputs */
enum { VX_REF, U_MEAN, W_MEAN, Q_MEAN, CHI_MEAN, VX_MEAN, VZ_MEAN, PSI, N_INPUTS = PSI + 1,
       F = N_INPUTS, PHI0, ALPHA0, CHI_REF, N_SLOTS };
static const char *const NAMES[N_SLOTS] = {"vx_ref", "u_mean", "w_mean", "q_mean", "chi_mean",
                                           "vx_mean", "vz_mean", "psi", "f", "phi0", "alpha0",
                                           "chi_ref"};

typedef struct {
    int slot[N_SLOTS];
    FwSchedule schedule;
} ControllerData;

typedef union {
    FwScheduled scheduled;
    FwSampled sampled;
} ControllerState;

static void *load(const Model *model, char *why, size_t nwhy)
{
    int n = fw_data_schedule_n, size = fw_data_schedule_row_size;
    if (n < 1 || n > FW_MAX_POINTS || size < 1 || size > FW_SAMPLED_ROW) {
        snprintf(why, nwhy, "the schedule has %d points of %d values (1..%d points of at most %d)",
                 n, size, FW_MAX_POINTS, FW_SAMPLED_ROW);
        return NULL;
    }
    ControllerData *d = calloc(1, sizeof *d);
    if (!d) {
        snprintf(why, nwhy, "out of memory");
        return NULL;
    }
    if (!fw_resolve(model, NAMES, N_SLOTS, d->slot, why, nwhy)) {
        free(d);
        return NULL;
    }
    FwSchedule *s = &d->schedule;
    s->n = n;
    s->row_size = size;
    for (int i = 0; i < n; i++) {
        s->speeds[i] = fw_data_schedule_speeds[i];
        memcpy(s->rows[i], fw_data_schedule_rows + (size_t)i * size, (size_t)size * sizeof(double));
    }
    snprintf(s->source, sizeof s->source, "%s", fw_data_schedule_source);
    return d;
}

static void unload(void *data) { free(data); }

#define R(i) (s->r[d->slot[i]])

static void means_of(const CSlave *s, const ControllerData *d, double means[6])
{
    for (int i = 0; i < 6; i++) means[i] = R(U_MEAN + i);
}

static const FwClock *clock_of(const ControllerState *c)
{
    return fw_data_law == FW_LAW_SAMPLED ? &c->sampled.clock : &c->scheduled.clock;
}

static const double *controls_of(const ControllerState *c)
{
    return fw_data_law == FW_LAW_SAMPLED ? c->sampled.controls : c->scheduled.controls;
}

/* controller.reset(time, psi, vx_ref) */
static void reset(CSlave *s, ControllerData *d, ControllerState *c, double time)
{
    if (fw_data_law == FW_LAW_SAMPLED)
        fw_sampled_reset(&c->sampled, &d->schedule, time, R(PSI), R(VX_REF), &s->log);
    else
        fw_scheduled_reset(&c->scheduled, &d->schedule, time, R(PSI), R(VX_REF), &s->log);
}

static void write_controls(CSlave *s, ControllerData *d, const ControllerState *c)
{
    const double *u = controls_of(c);
    R(F) = u[0];
    R(PHI0) = u[1];
    R(ALPHA0) = u[2];
}

/* ControllerAdapter._act */
static void act(CSlave *s, ControllerData *d, ControllerState *c, double t)
{
    long long sampled = clock_of(c)->last_half;
    double means[6];
    means_of(s, d, means);
    if (fw_data_law == FW_LAW_SAMPLED)
        fw_sampled_step(&c->sampled, &d->schedule, t, R(PSI), means, R(VX_REF), &s->log);
    else
        fw_scheduled_step(&c->scheduled, &d->schedule, t, R(PSI), means, R(VX_REF), &s->log);
    write_controls(s, d, c);
    /* renewed at the half-wingbeat sampling instants and held between, like the commands */
    if (clock_of(c)->last_half != sampled) R(CHI_REF) = fw_chi_reference(R(VX_REF));
}

static int inputs_finite(CSlave *s, const ControllerData *d)
{
    return fw_require_finite(s, d->slot, N_INPUTS);
}

/* ControllerAdapter.initialize */
static int initialize(CSlave *s)
{
    ControllerData *d = (ControllerData *)s->data;
    ControllerState *c = s->state;
    if (!inputs_finite(s, d)) return 0;
    if (fw_data_law != FW_LAW_SAMPLED) c->scheduled.feedback = fw_data_law == FW_LAW_SCHEDULED;
    reset(s, d, c, 0.0);
    write_controls(s, d, c);
    R(CHI_REF) = fw_chi_reference(R(VX_REF));
    return 1;
}

/* ControllerAdapter.advance */
static int step(CSlave *s, double t, double h)
{
    (void)h;
    ControllerData *d = (ControllerData *)s->data;
    ControllerState *c = s->state;
    if (!inputs_finite(s, d)) return 0;
    if (!s->started) {
        reset(s, d, c, t);
        s->started = 1;
    }
    act(s, d, c, t);
    return 1;
}

/* ControllerAdapter.on_event: at the plant's crossing (FMI 3.0 Event Mode), on the inputs of now */
static int event(CSlave *s)
{
    ControllerData *d = (ControllerData *)s->data;
    if (!inputs_finite(s, d)) return 0;
    if (s->started) act(s, d, s->state, s->time);
    return 1;
}

const CModelCallbacks fw_c_model = {"controller", sizeof(ControllerState), load, unload,
                                    initialize, step, event};
