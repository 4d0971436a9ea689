/* The plant in C: a port of fwmav_fmu/kinematics.py, aero.py, dynamics.py and plant.py
 * (the Python model is the reference; tests/test_c_plant_equivalence.py keeps the two equal
 * to 1e-13 relative, and docs/model.md names each function's Python counterpart).
 * Knows nothing of FMI. No global state, no allocation: everything lives in the caller's
 * structs, which hold no pointers (an FMU state is a plain copy of FwPlant).
 */
#ifndef FW_PLANT_CORE_H
#define FW_PLANT_CORE_H

#include <stddef.h>

/* params.py: the parameter vector's layout (P_MASS .. P_AEROSCALE) */
enum { FW_P_MASS, FW_P_IYY, FW_P_SPAN, FW_P_XH, FW_P_ZH, FW_P_RHO, FW_P_G, FW_P_BETA,
       FW_P_PHIAMP, FW_P_ALPHAAMP, FW_P_CALPHA, FW_P_AEROSCALE, FW_NP };

#define FW_N_STATE 13          /* dynamics.N_STATE */
#define FW_MAX_NODES 64        /* blade elements (params.Model.n_nodes) */
#define FW_MAX_TABLE 1024      /* rows of the K(J) table */
#define FW_CROSSING_COLUMNS 8  /* dynamics.N_CROSSING_COLUMNS: t, psi, the six integrals */
#define FW_GRID_TOLERANCE 1e-9 /* dynamics.GRID_TOLERANCE */

/* params.Model.arrays(): (p, r_nodes, chord_w, chord2_w, J_table, K_table) */
typedef struct {
    double p[FW_NP];
    int n_nodes;
    double r[FW_MAX_NODES], chord_w[FW_MAX_NODES], chord2_w[FW_MAX_NODES];
    int n_table;
    double J[FW_MAX_TABLE];
    double K[FW_MAX_TABLE][6];
} FwPlantModel;

/* Where the plant's warnings and errors go (diagnostics.warn, FwmavError): status 1 is a
 * warning, 3 an error. May be NULL (the text is dropped). */
typedef struct {
    void (*emit)(void *context, int status, const char *text);
    void *context;
} FwLog;

/* plant.Plant's state: every attribute that Plant.get_state returns, and nothing else. */
typedef struct {
    int steps_per_beat;
    double tip_speed_per_hz;   /* 4 phi_amp R */
    double J_low, J_high;      /* the table's J range */
    double controls[3];        /* f, phi0, alpha0 */
    double wind[2];            /* wind_x, wind_z */
    double y[FW_N_STATE];
    double time, start_time;
    double history[3][FW_CROSSING_COLUMNS]; /* the last (at most 3) crossing rows, oldest first */
    int n_history;
    double means[6];           /* u, w, q, chi, vx, vz */
    double loads[4];           /* X, Z, M, J */
    int loads_valid;
    int clamp_warned;
    int has_anchor;            /* Plant._anchor is not None */
    double anchor_y[FW_N_STATE], anchor_t, anchor_inputs[5], anchor_y_left[FW_N_STATE], anchor_t_left;
    long long crossings_flown;
} FwPlant;

/* ---- kinematics.py, aero.py, dynamics.py (the numba kernels) ------------------------------- */
double fw_stroke_angle(double psi, double phi0, double phi_amp);
double fw_stroke_rate(double psi, double f, double phi_amp);
double fw_feathering_angle(double psi, double alpha0, double alpha_amp, double c_alpha);
double fw_advance_ratio(double vx, double wind_x, double f, double phi_amp, double span);
/* interpolate_k: K[6] at J; returns `clamped` */
int fw_interpolate_k(double J, const FwPlantModel *m, double K[6]);
/* force_coefficients_sc: out = C_L, C_D, C_M from sin a, cos a (paper Eq. 2) */
void fw_force_coefficients_sc(double sa, double ca, const double K[6], double out[3]);
/* wing_loads: out = X, Z, M, J */
void fw_wing_loads(double u, double w, double q, double chi, double psi, double f, double phi0,
                   double alpha0, double wind_x, double wind_z, const FwPlantModel *m,
                   double out[4]);
void fw_rhs(const double y[FW_N_STATE], double f, double phi0, double alpha0, double wind_x,
            double wind_z, const FwPlantModel *m, double dy[FW_N_STATE]);
void fw_rk4_step(double y[FW_N_STATE], double h, double f, double phi0, double alpha0,
                 double wind_x, double wind_z, const FwPlantModel *m);
/* dynamics.advance: integrate y in place from t to t_end. Every crossing row is handed to
 * `crossing(context, row)` in order (may be NULL); returns the number of crossings. The loads
 * at the final state go into loads[4]. Memory does not depend on t_end - t.
 * Where the Python kernel cannot go on (it raises or loops forever) it returns instead
 * FW_ADVANCE_BAD_PHASE (steps_per_beat < 2, or a phase psi / psi_end that is not finite or
 * beyond 2^62 grid steps; y untouched) or FW_ADVANCE_STALLED (the phase grid stalls: the
 * rounding of k h_grid exceeds GRID_TOLERANCE far from psi = 0; y as far as it got). */
#define FW_ADVANCE_BAD_PHASE (-1)
#define FW_ADVANCE_STALLED (-2)
long long fw_advance(double y[FW_N_STATE], double t, double t_end, double f, double phi0,
                     double alpha0, double wind_x, double wind_z, int steps_per_beat,
                     const FwPlantModel *m,
                     void (*crossing)(void *context, const double row[FW_CROSSING_COLUMNS]),
                     void *context, double loads[4]);
/* dynamics.global_velocity */
void fw_global_velocity(double u, double w, double chi, double *vx, double *vz);

/* ---- plant.py: Plant ------------------------------------------------------------------------ */
/* Plant.__init__ (steps_per_beat checked: returns 0 after an error on `log`) then
 * Plant.reset with the default state; controls (25, 0, pi/2), wind 0. */
int fw_plant_init(FwPlant *s, const FwPlantModel *m, int steps_per_beat, const FwLog *log);
/* Plant.reset(state7, time) */
void fw_plant_reset(FwPlant *s, const double state7[7], double time);
/* Plant.advance(t_end); 0 after an error on `log` (the FwmavError's text) */
int fw_plant_advance(FwPlant *s, const FwPlantModel *m, double t_end, const FwLog *log);
/* Plant.advance_to_crossing(t_end): *reached is the time reached */
int fw_plant_advance_to_crossing(FwPlant *s, const FwPlantModel *m, double t_end,
                                 double *reached, const FwLog *log);
/* Plant.half_wingbeats() */
long long fw_plant_half_wingbeats(const FwPlant *s);
/* Plant.velocity() */
void fw_plant_velocity(const FwPlant *s, double *vx, double *vz);
/* Plant.loads(): X, Z, M, J (the clamp warning on `log` once); 0 after an error */
int fw_plant_loads(FwPlant *s, const FwPlantModel *m, double out[4], const FwLog *log);

#endif
