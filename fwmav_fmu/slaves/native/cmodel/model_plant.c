/* FwmavPlant: the glue of fwmav_fmu/slaves/adapters.py PlantAdapter over plant_core.c (the
 * port of fwmav_fmu/plant.py Plant). Its data: the Real slots and the vehicle's arrays
 * (params.Model.arrays() of the vehicle and table the FMU was built with, fwmav_data.c);
 * its state: the parameter vector of this run and the plant. */
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "glue.h"

extern const FwPlantModel fw_data_plant; /* fwmav_data.c */

/* the order of adapters.py: PLANT_START, PLANT_VEHICLE, aero_scale, PLANT_INPUTS, outputs */
enum { U_START, W_START, Q_START, CHI_START, X_START, Z_START, PSI_START,
       PHI_AMP, ALPHA_AMP, C_ALPHA, MASS, IYY, X_HINGE, Z_HINGE, AERO_SCALE,
       F, PHI0, ALPHA0, WIND_X, WIND_Z,
       U, W, Q, CHI, X, Z, PSI, VX, VZ, U_MEAN, W_MEAN, Q_MEAN, CHI_MEAN, VX_MEAN, VZ_MEAN,
       LOAD_X, LOAD_Z, LOAD_M, LOAD_J, N_SLOTS };
static const char *const NAMES[N_SLOTS] = {
    "u_start", "w_start", "q_start", "chi_start", "x_start", "z_start", "psi_start",
    "phi_amp", "alpha_amp", "C_alpha", "mass", "Iyy", "x_hinge", "z_hinge", "aero_scale",
    "f", "phi0", "alpha0", "wind_x", "wind_z",
    "u", "w", "q", "chi", "x", "z", "psi", "vx", "vz", "u_mean", "w_mean", "q_mean", "chi_mean",
    "vx_mean", "vz_mean", "X", "Z", "M", "J"};

typedef struct {
    int slot[N_SLOTS];
    int steps_per_beat_vr;
    FwPlantModel model; /* the vehicle's arrays; p is this run's (copied from the state) */
} PlantData;

typedef struct {
    double p[FW_NP];
    FwPlant plant;
} PlantState;

static void *load(const Model *model, char *why, size_t nwhy)
{
    PlantData *d = malloc(sizeof *d);
    if (!d) {
        snprintf(why, nwhy, "out of memory");
        return NULL;
    }
    d->model = fw_data_plant;
    d->steps_per_beat_vr = fw_var_ref(model, "steps_per_beat", T_INTEGER, why, nwhy);
    if (d->steps_per_beat_vr < 0 || !fw_resolve(model, NAMES, N_SLOTS, d->slot, why, nwhy)) {
        free(d);
        return NULL;
    }
    return d;
}

static void unload(void *data) { free(data); }

#define R(i) (s->r[d->slot[i]])

/* PlantAdapter._write_outputs */
static int write_outputs(CSlave *s, PlantData *d, PlantState *st)
{
    const FwPlant *p = &st->plant;
    for (int i = 0; i < 7; i++) R(U + i) = p->y[i];
    fw_plant_velocity(p, &R(VX), &R(VZ));
    for (int i = 0; i < 6; i++) R(U_MEAN + i) = p->means[i];
    double loads[4];
    if (!fw_plant_loads(&st->plant, &d->model, loads, &s->log)) return 0;
    for (int i = 0; i < 4; i++) R(LOAD_X + i) = loads[i];
    return 1;
}

/* PlantAdapter._read_inputs */
static void read_inputs(CSlave *s, PlantData *d, PlantState *st)
{
    for (int i = 0; i < 3; i++) st->plant.controls[i] = R(F + i);
    st->plant.wind[0] = R(WIND_X);
    st->plant.wind[1] = R(WIND_Z);
}

/* params._check_vehicle_values for the vehicle fields an FMU parameter sets (in the order of
 * params.VEHICLE_FIELDS; finite already), as Model.with_ names them ("parameters"); the
 * adapter fails with the DataFileError's text as it is */
static int check_vehicle(CSlave *s, PlantData *d)
{
    static const int positive[] = {MASS, IYY, PHI_AMP, C_ALPHA};
    char v[FW_PY_DOUBLE_SIZE];
    for (size_t i = 0; i < FW_COUNT(positive); i++)
        if (!(R(positive[i]) > 0)) {
            fw_slave_log(s, 3, "parameters: field '%s' = %s: must be > 0", NAMES[positive[i]],
                         fw_py_repr_double(R(positive[i]), v, sizeof v));
            return 0;
        }
    if (!(R(PHI_AMP) < M_PI / 2)) {
        fw_slave_log(s, 3, "parameters: field 'phi_amp' = %s: must be in (0, pi/2) rad",
                     fw_py_repr_double(R(PHI_AMP), v, sizeof v));
        return 0;
    }
    return 1;
}

/* PlantAdapter.initialize */
static int initialize(CSlave *s)
{
    PlantData *d = (PlantData *)s->data;
    PlantState *st = s->state;
    static const int finite[] = {U_START, W_START, Q_START, CHI_START, X_START, Z_START, PSI_START,
                                 PHI_AMP, ALPHA_AMP, C_ALPHA, MASS, IYY, X_HINGE, Z_HINGE,
                                 AERO_SCALE, F, PHI0, ALPHA0, WIND_X, WIND_Z};
    int slots[FW_COUNT(finite)];
    char v[FW_PY_DOUBLE_SIZE];
    for (size_t i = 0; i < FW_COUNT(finite); i++) slots[i] = d->slot[finite[i]];
    if (!fw_require_finite(s, slots, FW_COUNT(finite))) return 0;
    int steps = s->ints[d->steps_per_beat_vr];
    if (steps < 2 || steps % 2) {
        fw_slave_log(s, 3, "steps_per_beat = %d: must be an even integer >= 2", steps);
        return 0;
    }
    if (!(R(AERO_SCALE) > 0)) {
        fw_slave_log(s, 3, "aero_scale = %s: must be > 0",
                     fw_py_repr_double(R(AERO_SCALE), v, sizeof v));
        return 0;
    }
    if (!check_vehicle(s, d)) return 0;
    /* params.Model.arrays() of model.with_(vehicle parameters), aero_scale */
    memcpy(st->p, fw_data_plant.p, sizeof st->p);
    st->p[FW_P_MASS] = R(MASS);
    st->p[FW_P_IYY] = R(IYY);
    st->p[FW_P_XH] = R(X_HINGE);
    st->p[FW_P_ZH] = R(Z_HINGE);
    st->p[FW_P_PHIAMP] = R(PHI_AMP);
    st->p[FW_P_ALPHAAMP] = R(ALPHA_AMP);
    st->p[FW_P_CALPHA] = R(C_ALPHA);
    st->p[FW_P_AEROSCALE] = R(AERO_SCALE);
    memcpy(d->model.p, st->p, sizeof st->p);
    /* Plant(model, steps_per_beat): its FwmavError is the adapter's to fail with, as it is */
    if (!fw_plant_init(&st->plant, &d->model, steps, &s->check_log)) return 0;
    double start[7];
    for (int i = 0; i < 7; i++) start[i] = R(U_START + i);
    fw_plant_reset(&st->plant, start, 0.0);
    if (!(R(F) > 0)) {
        fw_slave_log(s, 3, "f = %s Hz: the stroke frequency must be > 0",
                     fw_py_repr_double(R(F), v, sizeof v));
        return 0;
    }
    read_inputs(s, d, st);
    return write_outputs(s, d, st);
}

/* PlantAdapter.advance: to t + h, or to the next crossing when the host allows early return */
static int step(CSlave *s, double t, double h)
{
    PlantData *d = (PlantData *)s->data;
    PlantState *st = s->state;
    memcpy(d->model.p, st->p, sizeof st->p); /* this run's parameters (an FMU state may bring others) */
    if (!s->started) {
        st->plant.time = st->plant.start_time = t;
        s->started = 1;
    }
    read_inputs(s, d, st);
    long long half_before = fw_plant_half_wingbeats(&st->plant);
    if (s->stop_at_events) {
        double end;
        if (!fw_plant_advance_to_crossing(&st->plant, &d->model, t + h, &end, &s->log)) return 0;
        if (end < t + h) s->event_end = end;
    } else if (!fw_plant_advance(&st->plant, &d->model, t + h, &s->log)) {
        return 0;
    }
    s->event_passed = fw_plant_half_wingbeats(&st->plant) > half_before;
    return write_outputs(s, d, st);
}

const CModelCallbacks fw_c_model = {"FwmavPlant", sizeof(PlantState), load, unload, initialize,
                                    step, NULL};
