/* The plant in C: a faithful port of fwmav_fmu/kinematics.py, aero.py, dynamics.py (the
 * numba kernels) and plant.py (class Plant). Each function names its Python counterpart;
 * the floating-point operations are those of the Python code, in the same order, so the two
 * agree to the last bit (tests/test_c_plant_equivalence.py). See plant_core.h.
 *
 * Where Python and C differ in their semantics the Python ones are kept: math.floor gives an
 * integer (floor() then long long), // and % on integers are floor division and floor
 * modulo, float(int) rounds to nearest. Messages are those of the Python exceptions and
 * warnings; the numbers in them are formatted as Python's repr() and format(x, 'g') do
 * (pyformat.c: locale-free).
 *
 * No fused multiply-add: it would change the last bits (Python rounds each product). gcc
 * contracts a*b+c in its default GNU modes wherever the target has FMA (-march=native,
 * aarch64), clang within an expression by default: the pragmas below turn that off, as
 * -std=c11 (-ffp-contract=off) does on the command line.
 */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#elif defined(_MSC_VER)
#pragma fp_contract(off)
#endif
#include "plant_core.h"
#include "pyformat.h"

#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

#define FW_PI 3.141592653589793 /* math.pi */
#define I_PSI 6                 /* dynamics.I_PSI */
#define I_INTEGRALS 7           /* dynamics.I_INTEGRALS */
/* math.floor's integer must fit a long long with margin (2^62); beyond, and for nan and
 * inf, Python's integer grid has no meaning any more (Python raises or loops forever) */
#define FW_FLOOR_LIMIT 4611686018427387904.0

/* ---- helpers: Python semantics ------------------------------------------------------------ */

/* math.floor(x) as an integer; 0 if x is not finite or too large for the grid */
static int floor_ll(double x, long long *k)
{
    if (!(fabs(x) < FW_FLOOR_LIMIT))
        return 0;
    *k = (long long)floor(x);
    return 1;
}

/* Python's a // b and a % b on integers (b > 0 here) */
static long long floor_div(long long a, long long b)
{
    long long q = a / b;
    if (a % b != 0 && ((a < 0) != (b < 0)))
        q -= 1;
    return q;
}

static long long floor_mod(long long a, long long b)
{
    long long r = a % b;
    if (r != 0 && ((r < 0) != (b < 0)))
        r += b;
    return r;
}

static int min_int(int a, int b) { return a < b ? a : b; }

static void emit(const FwLog *log, int status, const char *text)
{
    if (log && log->emit)
        log->emit(log->context, status, text);
}

/* ---- kinematics.py ------------------------------------------------------------------------ */

/* kinematics.stroke_angle: phi = phi0 - phi_amp sin(psi), paper Eq. 1 */
double fw_stroke_angle(double psi, double phi0, double phi_amp)
{
    return phi0 - phi_amp * sin(psi);
}

/* kinematics.stroke_rate: d phi/dt at constant f */
double fw_stroke_rate(double psi, double f, double phi_amp)
{
    return -phi_amp * cos(psi) * 2.0 * FW_PI * f;
}

/* kinematics.feathering_angle: alpha0 - alpha_amp/tanh(C) tanh(C cos psi), paper Eq. 1 */
double fw_feathering_angle(double psi, double alpha0, double alpha_amp, double c_alpha)
{
    return alpha0 - alpha_amp / tanh(c_alpha) * tanh(c_alpha * cos(psi));
}

/* ---- aero.py ------------------------------------------------------------------------------ */

/* aero.advance_ratio: J = |vx - wind_x| / (4 phi_amp R f), paper Eq. 3 */
double fw_advance_ratio(double vx, double wind_x, double f, double phi_amp, double span)
{
    return fabs(vx - wind_x) / (4.0 * phi_amp * span * f);
}

/* aero.interpolate_k: the six K columns at J, linear, clamped to the table's J range */
int fw_interpolate_k(double J, const FwPlantModel *m, double K[6])
{
    const int n = m->n_table < FW_MAX_TABLE ? m->n_table : FW_MAX_TABLE;
    int i, j, clamped, c;
    double s;
    if (n < 1) { /* (no table: Python cannot get here) */
        for (c = 0; c < 6; c++)
            K[c] = NAN;
        return 0;
    }
    if (n == 1 || J <= m->J[0]) {
        i = 0;
        s = 0.0;
        clamped = J < m->J[0];
    } else if (J >= m->J[n - 1]) {
        i = n - 2;
        s = 1.0;
        clamped = J > m->J[n - 1];
    } else {
        i = 0;
        while (m->J[i + 1] < J)
            i += 1;
        s = (J - m->J[i]) / (m->J[i + 1] - m->J[i]);
        clamped = 0;
    }
    j = min_int(i + 1, n - 1);
    for (c = 0; c < 6; c++)
        K[c] = (1 - s) * m->K[i][c] + s * m->K[j][c];
    return clamped;
}

/* aero.force_coefficients_sc: C_L, C_D, C_M from sin a and cos a, paper Eq. 2 */
void fw_force_coefficients_sc(double sa, double ca, const double K[6], double out[3])
{
    out[0] = K[0] * sa * ca * ca + K[1] * sa * sa * ca;
    out[1] = K[2] * sa * sa * ca + K[3] * sa * sa * sa;
    out[2] = K[4] * sa * sa * ca + K[5] * sa * sa;
}

/* aero.wing_loads: X, Z, M of both wings about the CoM (body axes) and J; blade elements
 * with the quasi-steady coefficients of paper Eqs. 2-3 */
void fw_wing_loads(double u, double w, double q, double chi, double psi, double f, double phi0,
                   double alpha0, double wind_x, double wind_z, const FwPlantModel *m,
                   double out[4])
{
    const double *p = m->p;
    const int n_nodes = m->n_nodes < FW_MAX_NODES ? m->n_nodes : FW_MAX_NODES;
    double beta = p[FW_P_BETA];
    double phi_amp = p[FW_P_PHIAMP];
    double phi = fw_stroke_angle(psi, phi0, phi_amp);
    double phidot = fw_stroke_rate(psi, f, phi_amp);
    double alpha = fw_feathering_angle(psi, alpha0, p[FW_P_ALPHAAMP], p[FW_P_CALPHA]);
    double cb = cos(beta), sb = sin(beta);
    double cp = cos(phi), sp = sin(phi);
    double ca = cos(alpha), sa = sin(alpha);
    /* unit vectors (x, y, z) in body axes */
    double es_x = -sp * cb, es_y = cp, es_z = -sp * sb;   /* e_span */
    double ep_x = -cp * cb, ep_y = -sp, ep_z = -cp * sb;  /* e_phi */
    double n_sp_x = -sb, n_sp_z = cb;                     /* n_sp (y = 0) */
    double ch_x = -ca * ep_x - sa * n_sp_x;               /* c_hat */
    double ch_y = -ca * ep_y;
    double ch_z = -ca * ep_z - sa * n_sp_z;
    double nn_x = es_y * ch_z - es_z * ch_y;              /* n = e_span x c_hat */
    double nn_y = es_z * ch_x - es_x * ch_z;
    double nn_z = es_x * ch_y - es_y * ch_x;
    /* wind in body axes; advance ratio from the global forward speed through the air */
    double cc = cos(chi), sc = sin(chi);
    double wb_x = wind_x * cc - wind_z * sc;
    double wb_z = wind_x * sc + wind_z * cc;
    double vx = u * cc + w * sc;
    double J = fw_advance_ratio(vx, wind_x, f, phi_amp, p[FW_P_SPAN]);
    double Kt[6], K[6];
    double scale = p[FW_P_AEROSCALE];
    double half_rho = 0.5 * p[FW_P_RHO];
    double xh = p[FW_P_XH], zh = p[FW_P_ZH];
    double fx = 0.0, fz = 0.0, my = 0.0;
    int i, c;
    fw_interpolate_k(J, m, Kt);
    for (c = 0; c < 6; c++)
        K[c] = Kt[c] * scale;
    for (i = 0; i < n_nodes; i++) {
        double r = m->r[i];
        double px = xh + r * es_x;
        double pz = zh + r * es_z;
        /* element velocity through the air: (u,0,w) + (0,q,0) x p + r phidot e_phi - wind */
        double vx_e = u + q * pz + r * phidot * ep_x - wb_x;
        double vy_e = r * phidot * ep_y;
        double vz_e = w - q * px + r * phidot * ep_z - wb_z;
        double v_c = vx_e * ch_x + vy_e * ch_y + vz_e * ch_z; /* chordwise */
        double v_n = vx_e * nn_x + vy_e * nn_y + vz_e * nn_z; /* normal to the chord plane */
        double speed2 = v_c * v_c + v_n * v_n;
        double speed, coef[3], side, g, f_c, f_n, dfx, dfz;
        if (speed2 == 0.0)
            continue;
        speed = sqrt(speed2);
        /* angle of attack folded to [0, pi/2]: sin a = |v_n|/U, cos a = |v_c|/U (Eq. 2) */
        fw_force_coefficients_sc(fabs(v_n) / speed, fabs(v_c) / speed, K, coef);
        side = v_n * v_c > 0.0 ? 1.0 : -1.0;
        /* per unit span 1/2 rho U^2 c C along v_hat = (v_c, v_n)/U and
         * lift_hat = side (v_n, -v_c)/U in the (c_hat, n) basis */
        g = half_rho * speed * m->chord_w[i];
        f_c = g * (coef[0] * side * v_n - coef[1] * v_c);
        f_n = g * (-coef[0] * side * v_c - coef[1] * v_n);
        dfx = f_c * ch_x + f_n * nn_x;
        dfz = f_c * ch_z + f_n * nn_z;
        fx += dfx;
        fz += dfz;
        /* pitching moment about the CoM: (p x F)_y = pz Fx - px Fz */
        my += pz * dfx - px * dfz;
        /* feathering moment about the span axis, positive raising the local angle of attack */
        if (coef[2] != 0.0)
            my += -side * half_rho * speed2 * m->chord2_w[i] * coef[2] * es_y;
    }
    out[0] = 2.0 * fx;
    out[1] = 2.0 * fz;
    out[2] = 2.0 * my;
    out[3] = J;
}

/* ---- dynamics.py -------------------------------------------------------------------------- */

/* dynamics.global_velocity: vx, vz (vz positive down) from u, w and the pitch chi */
void fw_global_velocity(double u, double w, double chi, double *vx, double *vz)
{
    double c = cos(chi), s = sin(chi);
    *vx = u * c + w * s;
    *vz = -u * s + w * c;
}

/* dynamics.rhs: dy/dt of the 13-state vector, paper Eq. 4 */
void fw_rhs(const double y[FW_N_STATE], double f, double phi0, double alpha0, double wind_x,
            double wind_z, const FwPlantModel *m, double dy[FW_N_STATE])
{
    double u = y[0], w = y[1], q = y[2], chi = y[3];
    double loads[4];
    double mass, g, c, s, vx, vz;
    fw_wing_loads(u, w, q, chi, y[I_PSI], f, phi0, alpha0, wind_x, wind_z, m, loads);
    mass = m->p[FW_P_MASS];
    g = m->p[FW_P_G];
    c = cos(chi);
    s = sin(chi);
    vx = u * c + w * s;
    vz = -u * s + w * c;
    dy[0] = loads[0] / mass - g * s - q * w; /* X - m g sin chi = m (du/dt + q w) */
    dy[1] = loads[1] / mass + g * c + q * u; /* Z + m g cos chi = m (dw/dt - q u) */
    dy[2] = loads[2] / m->p[FW_P_IYY];       /* M = Iyy dq/dt */
    dy[3] = q;
    dy[4] = vx;
    dy[5] = vz;
    dy[6] = 2.0 * FW_PI * f;
    dy[7] = u;
    dy[8] = w;
    dy[9] = q;
    dy[10] = chi;
    dy[11] = vx;
    dy[12] = vz;
}

/* dynamics._rk4_step: one classical RK4 step of length h, y in place */
void fw_rk4_step(double y[FW_N_STATE], double h, double f, double phi0, double alpha0,
                 double wind_x, double wind_z, const FwPlantModel *m)
{
    double k1[FW_N_STATE], k2[FW_N_STATE], k3[FW_N_STATE], k4[FW_N_STATE], tmp[FW_N_STATE];
    int i;
    fw_rhs(y, f, phi0, alpha0, wind_x, wind_z, m, k1);
    for (i = 0; i < FW_N_STATE; i++)
        tmp[i] = y[i] + 0.5 * h * k1[i];
    fw_rhs(tmp, f, phi0, alpha0, wind_x, wind_z, m, k2);
    for (i = 0; i < FW_N_STATE; i++)
        tmp[i] = y[i] + 0.5 * h * k2[i];
    fw_rhs(tmp, f, phi0, alpha0, wind_x, wind_z, m, k3);
    for (i = 0; i < FW_N_STATE; i++)
        tmp[i] = y[i] + h * k3[i];
    fw_rhs(tmp, f, phi0, alpha0, wind_x, wind_z, m, k4);
    for (i = 0; i < FW_N_STATE; i++)
        y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* dynamics.advance: RK4 on the phase grid (steps_per_beat steps a wingbeat, anchored at
 * psi = 0), the last step shortened to end at t_end; each crossing of a multiple of pi
 * handed to `crossing`. Returns the number of crossings, or where Python cannot go on
 * FW_ADVANCE_BAD_PHASE (steps_per_beat < 2: numba's ZeroDivisionError; a phase that is
 * not finite or too large for the integer grid: numba loops forever) or FW_ADVANCE_STALLED
 * (the grid stalls: beyond a few million grid steps of phase, the rounding of k h_grid
 * can exceed GRID_TOLERANCE and bring psi back below grid point k, where numba repeats the
 * same empty step forever). */
long long fw_advance(double y[FW_N_STATE], double t, double t_end, double f, double phi0,
                     double alpha0, double wind_x, double wind_z, int steps_per_beat,
                     const FwPlantModel *m,
                     void (*crossing)(void *context, const double row[FW_CROSSING_COLUMNS]),
                     void *context, double loads[4])
{
    double omega, h_grid, psi_start, psi_end;
    long long half, n_cross = 0, k = 0, k_previous = 0;
    int first = 1, i;
    if (steps_per_beat < 2)
        return FW_ADVANCE_BAD_PHASE;
    omega = 2.0 * FW_PI * f;
    h_grid = 2.0 * FW_PI / steps_per_beat;
    half = steps_per_beat / 2;
    psi_start = y[I_PSI];
    psi_end = psi_start + omega * (t_end - t);
    if (!(fabs(psi_end / h_grid) < FW_FLOOR_LIMIT))
        return FW_ADVANCE_BAD_PHASE;
    for (;;) {
        double psi = y[I_PSI], target, h, t_now;
        int last, on_grid;
        if (!floor_ll(psi / h_grid + FW_GRID_TOLERANCE, &k))
            return FW_ADVANCE_BAD_PHASE;
        k += 1;
        if (!first && k <= k_previous)
            return FW_ADVANCE_STALLED; /* the same step again, forever */
        first = 0;
        k_previous = k;
        target = (double)k * h_grid;
        last = target >= psi_end;
        if (last)
            target = psi_end;
        h = (target - psi) / omega;
        if (h > 0.0)
            fw_rk4_step(y, h, f, phi0, alpha0, wind_x, wind_z, m);
        y[I_PSI] = target;
        t_now = last ? t_end : t + (target - psi_start) / omega;
        on_grid = !last || fabs(psi_end - (double)k * h_grid) <= FW_GRID_TOLERANCE * h_grid;
        if (last && on_grid)
            /* an end this close to grid point k is on it: psi is k h_grid exactly, so whoever
             * reads psi (a controller's half-wingbeat clock) sees the crossing counted here */
            y[I_PSI] = (double)k * h_grid;
        if (on_grid && floor_mod(k, half) == 0) {
            double row[FW_CROSSING_COLUMNS];
            row[0] = t_now;
            row[1] = target;
            for (i = 0; i < 6; i++)
                row[2 + i] = y[I_INTEGRALS + i];
            if (crossing)
                crossing(context, row);
            n_cross += 1;
        }
        if (last) {
            fw_wing_loads(y[0], y[1], y[2], y[3], y[I_PSI], f, phi0, alpha0, wind_x, wind_z,
                          m, loads);
            return n_cross;
        }
    }
}

/* ---- plant.py: Plant ---------------------------------------------------------------------- */

/* Plant.reset: start from (u, w, q, chi, x, z, psi) at `time` */
void fw_plant_reset(FwPlant *s, const double state7[7], double time)
{
    int i;
    for (i = 0; i < FW_N_STATE; i++)
        s->y[i] = i < 7 ? state7[i] : 0.0;
    s->time = time;
    s->start_time = s->time;
    memset(s->history, 0, sizeof s->history);
    s->n_history = 0;
    s->means[0] = s->y[0];
    s->means[1] = s->y[1];
    s->means[2] = s->y[2];
    s->means[3] = s->y[3];
    fw_global_velocity(s->y[0], s->y[1], s->y[3], &s->means[4], &s->means[5]);
    s->clamp_warned = 0;
    s->loads_valid = 0;
    s->has_anchor = 0;
    s->crossings_flown = 0;
}

/* Plant.__init__: steps_per_beat checked, the table's J range, the tip speed per Hz,
 * controls (25, 0, pi/2), no wind, then reset to (0, 0, 0, 70 deg, 0, 0, 0) at 0 */
int fw_plant_init(FwPlant *s, const FwPlantModel *m, int steps_per_beat, const FwLog *log)
{
    double start[7] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    char text[512];
    memset(s, 0, sizeof *s);
    if (steps_per_beat < 2 || floor_mod(steps_per_beat, 2)) {
        snprintf(text, sizeof text, "steps_per_beat = %d: must be an even integer >= 2",
                 steps_per_beat);
        emit(log, 3, text);
        return 0;
    }
    /* (C only: the arrays' sizes; params.Model guarantees them in Python) */
    if (m->n_nodes < 1 || m->n_nodes > FW_MAX_NODES || m->n_table < 1
        || m->n_table > FW_MAX_TABLE) {
        snprintf(text, sizeof text,
                 "the plant model has %d blade elements and %d table rows: 1 to %d and 1 to "
                 "%d are supported", m->n_nodes, m->n_table, FW_MAX_NODES, FW_MAX_TABLE);
        emit(log, 3, text);
        return 0;
    }
    s->J_low = m->J[0];
    s->J_high = m->J[m->n_table - 1];
    /* J's denominator is the mean tip speed 4 phi_amp R f (Eq. 3): per Hz of f here */
    s->tip_speed_per_hz = 4.0 * m->p[FW_P_PHIAMP] * m->p[FW_P_SPAN];
    s->steps_per_beat = steps_per_beat;
    s->controls[0] = 25.0;
    s->controls[1] = 0.0;
    s->controls[2] = FW_PI / 2;
    s->wind[0] = 0.0;
    s->wind[1] = 0.0;
    start[3] = 70.0 * (FW_PI / 180.0); /* math.radians(70.0) */
    fw_plant_reset(s, start, 0.0);
    return 1;
}

/* Plant._explain_bad_inputs: 0 after an error; 1 if no input is at fault (Python returns) */
static int explain_bad_inputs(const FwPlant *s, const FwPlantModel *m, double f, double phi0,
                              double alpha0, double wind_x, double wind_z, const FwLog *log)
{
    static const char *const names[4] = {"phi0", "alpha0", "wind_x", "wind_z"};
    const double values[4] = {phi0, alpha0, wind_x, wind_z};
    char text[768], a[FW_PY_DOUBLE_SIZE], b[FW_PY_DOUBLE_SIZE], c[FW_PY_DOUBLE_SIZE];
    int i;
    if (!(f > 0 && isfinite(f))) {
        fw_py_repr_double(f, a, sizeof a);
        snprintf(text, sizeof text, "f = %s Hz: the stroke frequency must be finite and > 0", a);
        emit(log, 3, text);
        return 0;
    }
    if (!(f * s->tip_speed_per_hz > 0)) {
        fw_py_repr_double(m->p[FW_P_PHIAMP], a, sizeof a);
        fw_py_repr_double(f, b, sizeof b);
        fw_py_repr_double(m->p[FW_P_SPAN], c, sizeof c);
        snprintf(text, sizeof text,
                 "phi_amp = %s rad, f = %s Hz: the mean tip speed 4 phi_amp R f (R = %s m) "
                 "underflows to 0, so the advance ratio J is undefined; phi_amp and f must be "
                 "larger", a, b, c);
        emit(log, 3, text);
        return 0;
    }
    for (i = 0; i < 4; i++)
        if (!isfinite(values[i])) {
            fw_py_repr_double(values[i], a, sizeof a);
            snprintf(text, sizeof text, "%s = %s: must be finite", names[i], a);
            emit(log, 3, text);
            return 0;
        }
    return 1;
}

/* the input check at the top of Plant.advance and Plant.advance_to_crossing */
static int check_inputs(const FwPlant *s, const FwPlantModel *m, const FwLog *log)
{
    double f = s->controls[0], phi0 = s->controls[1], alpha0 = s->controls[2];
    double wind_x = s->wind[0], wind_z = s->wind[1];
    if (!(f * s->tip_speed_per_hz > 0 && isfinite(f + phi0 + alpha0 + wind_x + wind_z)))
        return explain_bad_inputs(s, m, f, phi0, alpha0, wind_x, wind_z, log);
    return 1;
}

/* (C only) where Python's math.floor raises (ValueError, OverflowError) on a phase that is
 * not finite, or the integer grid has no room: an error */
static void phase_error(const FwPlant *s, double psi_end, const FwLog *log)
{
    char text[512], a[FW_PY_DOUBLE_SIZE], b[FW_PY_DOUBLE_SIZE], t[FW_PY_DOUBLE_SIZE];
    fw_py_repr_double(s->y[I_PSI], a, sizeof a);
    fw_py_repr_double(psi_end, b, sizeof b);
    fw_py_format_g(s->time, 6, t, sizeof t);
    snprintf(text, sizeof text,
             "the wing phase cannot be integrated: psi = %s rad at t = %s s, to psi = %s rad "
             "(it must be finite)", a, t, b);
    emit(log, 3, text);
}

/* dynamics.advance's crossing rows into the history (the last 3 kept), as Plant._integrate
 * does with (history + rows)[-3:]; all of them counted */
static void plant_crossing(void *context, const double row[FW_CROSSING_COLUMNS])
{
    FwPlant *s = (FwPlant *)context;
    if (s->n_history == 3) {
        memmove(s->history[0], s->history[1], 2 * sizeof s->history[0]);
        s->n_history = 2;
    }
    memcpy(s->history[s->n_history], row, sizeof s->history[0]);
    s->n_history += 1;
    s->crossings_flown += 1;
}

/* Plant._update_means: the means over the last wingbeat (rows k-2 and k), or since the start */
static void update_means(FwPlant *s)
{
    int i;
    if (s->n_history >= 3) {
        const double *old = s->history[s->n_history - 3], *new_ = s->history[s->n_history - 1];
        for (i = 0; i < 6; i++)
            s->means[i] = (new_[2 + i] - old[2 + i]) / (new_[0] - old[0]);
    } else {
        const double *new_ = s->history[s->n_history - 1];
        if (new_[0] > s->start_time)
            for (i = 0; i < 6; i++)
                s->means[i] = new_[2 + i] / (new_[0] - s->start_time);
    }
}

/* Plant._running_means: the means since the start, before the first crossing */
static void running_means(FwPlant *s)
{
    int i;
    if (s->time > s->start_time)
        for (i = 0; i < 6; i++)
            s->means[i] = s->y[I_INTEGRALS + i] / (s->time - s->start_time);
}

/* Plant._integrate: dynamics.advance to t_end, the crossings into the history, the means;
 * an error if the state became non-finite */
static int plant_integrate(FwPlant *s, const FwPlantModel *m, double t_end, double f,
                           double phi0, double alpha0, double wind_x, double wind_z,
                           const FwLog *log)
{
    double dt = t_end - s->time;
    long long n;
    if (dt <= 0)
        return 1;
    n = fw_advance(s->y, s->time, t_end, f, phi0, alpha0, wind_x, wind_z, s->steps_per_beat,
                   m, plant_crossing, s, s->loads);
    if (n == FW_ADVANCE_STALLED) {
        char text[512], a[FW_PY_DOUBLE_SIZE], t[FW_PY_DOUBLE_SIZE];
        fw_py_repr_double(s->y[I_PSI], a, sizeof a);
        fw_py_format_g(s->time, 6, t, sizeof t);
        snprintf(text, sizeof text,
                 "the RK4 phase grid stalls at psi = %s rad (a step from t = %s s): so far "
                 "from psi = 0 the rounding of the grid points exceeds the grid tolerance with "
                 "steps_per_beat = %d (fewer steps a wingbeat, or a reset of psi, help)", a, t,
                 s->steps_per_beat);
        emit(log, 3, text);
        return 0;
    }
    if (n < 0) {
        phase_error(s, s->y[I_PSI] + 2.0 * FW_PI * f * dt, log);
        return 0;
    }
    s->loads_valid = 1;
    s->time = t_end;
    if (n)
        update_means(s);
    else if (!s->n_history)
        running_means(s);
    if (!isfinite(s->y[0] + s->y[1] + s->y[2] + s->y[3])) {
        char text[512], t[FW_PY_DOUBLE_SIZE], v[4][FW_PY_DOUBLE_SIZE];
        int i;
        fw_py_format_g(s->time, 6, t, sizeof t);
        for (i = 0; i < 4; i++)
            fw_py_repr_double(s->y[i], v[i], sizeof v[i]);
        snprintf(text, sizeof text,
                 "the state became non-finite at t = %s s (u, w, q, chi = [%s, %s, %s, %s])", t,
                 v[0], v[1], v[2], v[3]);
        emit(log, 3, text);
        return 0;
    }
    return 1;
}

/* Plant._rebase: back to the kept grid point if the inputs and the state are as the last
 * call left them (the state compared bit for bit, as Python compares its bytes) */
static void rebase(FwPlant *s, const double inputs[5])
{
    if (s->has_anchor) {
        int i, same = 1;
        for (i = 0; i < 5; i++)
            same = same && inputs[i] == s->anchor_inputs[i];
        if (same && s->time == s->anchor_t_left
            && memcmp(s->y, s->anchor_y_left, sizeof s->y) == 0) {
            memcpy(s->y, s->anchor_y, sizeof s->y);
            s->time = s->anchor_t;
        }
        s->has_anchor = 0;
    }
}

/* Plant.advance: to t_end at the held controls and wind, the RK4 grid anchored in phase (a
 * t_end between grid points is reached from the grid point before it, which is kept) */
int fw_plant_advance(FwPlant *s, const FwPlantModel *m, double t_end, const FwLog *log)
{
    double f = s->controls[0], phi0 = s->controls[1], alpha0 = s->controls[2];
    double wind_x = s->wind[0], wind_z = s->wind[1];
    double inputs[5], omega, h_grid, psi, psi_end, psi_grid, y_grid[FW_N_STATE], t_grid;
    long long k;
    if (!check_inputs(s, m, log))
        return 0;
    if (t_end - s->time <= 0)
        return 1;
    inputs[0] = f;
    inputs[1] = phi0;
    inputs[2] = alpha0;
    inputs[3] = wind_x;
    inputs[4] = wind_z;
    rebase(s, inputs);
    omega = 2.0 * FW_PI * f;
    h_grid = 2.0 * FW_PI / s->steps_per_beat;
    psi = s->y[I_PSI];
    psi_end = psi + omega * (t_end - s->time);
    if (!floor_ll(psi_end / h_grid + FW_GRID_TOLERANCE, &k)) {
        phase_error(s, psi_end, log);
        return 0;
    }
    psi_grid = (double)k * h_grid;
    if (psi_end - psi_grid <= FW_GRID_TOLERANCE * h_grid) /* ends on a grid point */
        return plant_integrate(s, m, t_end, f, phi0, alpha0, wind_x, wind_z, log);
    if (psi_grid > psi + FW_GRID_TOLERANCE * h_grid)
        if (!plant_integrate(s, m, s->time + (psi_grid - psi) / omega, f, phi0, alpha0,
                             wind_x, wind_z, log))
            return 0;
    memcpy(y_grid, s->y, sizeof y_grid);
    t_grid = s->time;
    if (!plant_integrate(s, m, t_end, f, phi0, alpha0, wind_x, wind_z, log))
        return 0;
    memcpy(s->anchor_y, y_grid, sizeof y_grid);
    s->anchor_t = t_grid;
    memcpy(s->anchor_inputs, inputs, sizeof inputs);
    memcpy(s->anchor_y_left, s->y, sizeof s->y);
    s->anchor_t_left = s->time;
    s->has_anchor = 1;
    return 1;
}

/* Plant.advance_to_crossing: to t_end, or to the next half-wingbeat crossing before it (the
 * first double time at which dynamics.advance reaches k pi) */
int fw_plant_advance_to_crossing(FwPlant *s, const FwPlantModel *m, double t_end,
                                 double *reached, const FwLog *log)
{
    double inputs[5], omega, psi, time, h_grid, target, t_cross;
    long long half, k;
    int i, ok;
    if (reached)
        *reached = s->time;
    if (!check_inputs(s, m, log))
        return 0;
    if (t_end - s->time <= 0)
        return 1;
    inputs[0] = s->controls[0];
    inputs[1] = s->controls[1];
    inputs[2] = s->controls[2];
    inputs[3] = s->wind[0];
    inputs[4] = s->wind[1];
    rebase(s, inputs);
    omega = 2.0 * FW_PI * s->controls[0];
    psi = s->y[I_PSI];
    time = s->time;
    /* the next multiple of pi as the grid point dynamics.advance lands on (k pi is grid
     * point k steps_per_beat / 2, computed as the integrator computes it) */
    h_grid = 2.0 * FW_PI / s->steps_per_beat;
    half = s->steps_per_beat / 2;
    if (!floor_ll(psi / h_grid + FW_GRID_TOLERANCE, &k)) {
        if (reached)
            *reached = s->time; /* (the rebase may have moved it) */
        phase_error(s, psi, log);
        return 0;
    }
    target = (double)((floor_div(k, half) + 1) * half) * h_grid;
    t_cross = time + (target - psi) / omega;
    for (i = 0; i < 8; i++) { /* the first double at which advance reaches k pi */
        if (psi + omega * (t_cross - time) >= target)
            break;
        t_cross = nextafter(t_cross, HUGE_VAL);
    }
    ok = fw_plant_advance(s, m, t_cross >= t_end ? t_end : t_cross, log);
    if (reached)
        *reached = s->time;
    return ok;
}

/* Plant.half_wingbeats: the crossings of psi = k pi flown since the reset */
long long fw_plant_half_wingbeats(const FwPlant *s)
{
    return s->crossings_flown;
}

/* Plant.velocity */
void fw_plant_velocity(const FwPlant *s, double *vx, double *vz)
{
    fw_global_velocity(s->y[0], s->y[1], s->y[3], vx, vz);
}

/* Plant.loads: X, Z, M, J at the current state (those of the end of the last advance; at the
 * start, computed with the current inputs); the clamp warning once */
int fw_plant_loads(FwPlant *s, const FwPlantModel *m, double out[4], const FwLog *log)
{
    int i;
    if (!s->loads_valid) {
        double f = s->controls[0], phi0 = s->controls[1], alpha0 = s->controls[2];
        if (!(f * s->tip_speed_per_hz > 0 && isfinite(f + phi0 + alpha0)))
            if (!explain_bad_inputs(s, m, f, phi0, alpha0, s->wind[0], s->wind[1], log))
                return 0;
        fw_wing_loads(s->y[0], s->y[1], s->y[2], s->y[3], s->y[I_PSI], f, phi0, alpha0,
                      s->wind[0], s->wind[1], m, s->loads);
        s->loads_valid = 1;
    }
    for (i = 0; i < 4; i++)
        out[i] = s->loads[i];
    if (!s->clamp_warned && !(s->J_low <= out[3] && out[3] <= s->J_high)) {
        char text[512], j[FW_PY_DOUBLE_SIZE], lo[FW_PY_DOUBLE_SIZE], hi[FW_PY_DOUBLE_SIZE];
        fw_py_format_g(out[3], 3, j, sizeof j);
        fw_py_format_g(s->J_low, 6, lo, sizeof lo);
        fw_py_format_g(s->J_high, 6, hi, sizeof hi);
        snprintf(text, sizeof text,
                 "advance ratio J = %s outside the coefficient table's range [%s, %s]: "
                 "coefficients clamped", j, lo, hi);
        emit(log, 1, text);
        s->clamp_warned = 1;
    }
    return 1;
}
