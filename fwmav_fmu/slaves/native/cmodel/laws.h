/* The controllers' laws, the speed reference and the gust in C: ports of
 * fwmav_fmu/control_law.py (HalfWingbeatClock, GainSchedule, ScheduledController),
 * fwmav_fmu/sampled_lqr.py (SampledSchedule, SampledLQRController), fwmav_fmu/reference.py
 * (chi_reference, parse_profile, Profile.at) and fwmav_fmu/gusts.py (Gust). The Python model
 * is the reference; tests/test_c_laws_equivalence.py keeps the two equal to 1e-13 relative.
 * Knows nothing of FMI. No global state, no allocation; the state structs hold no pointers
 * (an FMU state is a plain copy), the schedules are constant data beside them.
 */
#ifndef FW_LAWS_H
#define FW_LAWS_H

#include "plant_core.h" /* FwLog */

#define FW_MAX_POINTS 256      /* schedule nodes */
#define FW_GAIN_ROW 28         /* GainSchedule._table row: controls 3, mean 4, K 12, K_I 9 */
#define FW_SAMPLED_ROW 219     /* SampledSchedule._table row: sampled_lqr.BLOCKS flattened */
#define FW_MAX_BREAKPOINTS 4096

/* reference.chi_reference */
double fw_chi_reference(double speed);

/* HalfWingbeatClock: psi_start, last_half, last_time, updates */
typedef struct {
    double psi_start;
    long long last_half;
    double last_time;
    long long updates;
} FwClock;
void fw_clock_start(FwClock *c, double time, double psi);      /* _start_clock */
/* _due: 1 and *dt if the controller acts at `time`, else 0 */
int fw_clock_due(FwClock *c, double time, double psi, double *dt);

/* A schedule: node speeds (strictly increasing) and one row per node, interpolated as
 * GainSchedule.at / SampledSchedule.at do (clamped outside, with one warning; the flag that
 * says it was given lives in the controller's state). `source` names it in the warning. */
typedef struct {
    int n;
    int row_size;              /* FW_GAIN_ROW or FW_SAMPLED_ROW */
    double speeds[FW_MAX_POINTS];
    double rows[FW_MAX_POINTS][FW_SAMPLED_ROW];
    char source[512];
} FwSchedule;
/* the row at `speed` into row[row_size]; *warned set (and the warning logged) when first clamped */
void fw_schedule_at(const FwSchedule *s, double speed, double *row, int *warned, const FwLog *log);

/* ScheduledController (feedback 0: TrimController; FixedGainController is this law over a
 * schedule restricted to the hover node, made when the schedule is written) */
typedef struct {
    FwClock clock;
    int feedback;
    int warned;                /* GainSchedule._warned */
    double controls[3];
    double integral_term[3];
} FwScheduled;
void fw_scheduled_reset(FwScheduled *c, const FwSchedule *s, double time, double psi,
                        double vx_ref, const FwLog *log);
/* step(time, psi, means[6], vx_ref): 1 if the controls were updated */
int fw_scheduled_step(FwScheduled *c, const FwSchedule *s, double time, double psi,
                      const double means[6], double vx_ref, const FwLog *log);

/* SampledLQRController */
typedef struct {
    FwClock clock;
    int warned;
    double controls[3];
    double integral_term[3];
    double memory[2][3];       /* the last two issued commands, newest last */
} FwSampled;
void fw_sampled_reset(FwSampled *c, const FwSchedule *s, double time, double psi,
                      double vx_ref, const FwLog *log);
int fw_sampled_step(FwSampled *c, const FwSchedule *s, double time, double psi,
                    const double means[6], double vx_ref, const FwLog *log);

/* reference.parse_profile / Profile.at */
typedef struct {
    int n;
    double times[FW_MAX_BREAKPOINTS], values[FW_MAX_BREAKPOINTS];
} FwProfile;
/* 1, or 0 with ProfileError's text in why */
int fw_parse_profile(const char *text, FwProfile *out, char *why, size_t nwhy);
double fw_profile_at(const FwProfile *p, double t);   /* np.interp */

/* gusts.Gust */
enum { FW_GUST_NONE, FW_GUST_STEP, FW_GUST_ONE_MINUS_COSINE };
typedef struct {
    int shape;
    double amplitude[2], start_time, duration;
} FwGust;
/* Gust(shape, ...): 1, or 0 with GustError's text in why */
int fw_gust_make(FwGust *g, const char *shape, double amplitude_x, double amplitude_z,
                 double start_time, double duration, char *why, size_t nwhy);
double fw_gust_factor(const FwGust *g, double t);
void fw_gust_wind(const FwGust *g, double t, double *wind_x, double *wind_z);

#endif
