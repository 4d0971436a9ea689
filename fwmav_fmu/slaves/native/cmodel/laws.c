/* The controllers' laws, the speed reference and the gust in C (laws.h): faithful ports of
 * fwmav_fmu/control_law.py, sampled_lqr.py, reference.py and gusts.py. The Python model is the
 * reference; tests/test_c_laws_equivalence.py keeps the two equal to 1e-13 relative.
 *
 * The same floating-point operations in the same order as Python/numpy, except the small
 * matrix-vector products (numpy's `K @ x` goes to BLAS, which may use FMA and another order
 * of summation): here a plain row-by-column sum, a few ulps from numpy. Floating-point
 * contraction is off (the pragmas below): `a * b + c` stays two roundings, as in numpy's
 * elementwise operations.
 *
 * Python semantics where C differs: math.floor gives an integer (saturated here outside the
 * range of long long, where Python's integers keep growing), `%` on ints is a floor modulo.
 * Where Python raises on inputs C cannot refuse (math.floor of a NaN or infinite psi), the
 * behaviour is defined and documented at the function (never undefined behaviour).
 *
 * Messages (warnings to the FwLog with status 1, errors into `why`) have Python's wording,
 * with Python's formatting of numbers (format(x, 'g'), repr(float)) and of strings (repr):
 * pyformat.c's, locale-free. Nothing here depends on the C locale either: numbers are
 * checked character by character, then converted by strtod from a form without a decimal
 * point.
 *
 * What differs from Python, all at inputs Python refuses or raises on, or in messages:
 * - psi NaN, infinite or beyond +-2.9e19 rad (math.floor raises or gives a huge int):
 *   fw_half saturates, a NaN psi is never due (fw_clock_due, fw_clock_start);
 * - more than FW_MAX_BREAKPOINTS breakpoints: refused (fw_parse_profile);
 * - a profile of no breakpoint / a schedule of no node (Python raises): NaN (fw_profile_at,
 *   fw_schedule_at);
 * - 2 pi tau overflowing in a one_minus_cosine gust: NaN where math.cos raises
 *   (fw_gust_factor);
 * - float(): the Unicode spaces and digits of Unicode 14 (Python 3.11) (py_float); the
 *   repr() of strings and floats as pyformat.c says; a duration quoted as a float where
 *   Python was given an int (fw_gust_make);
 * - the one clamp warning is per controller (its `warned`), Python's per schedule object;
 * - numpy's floating-point errors (overflow, invalid), which an FMU's Python logs as warnings
 *   under diagnostics.collecting, are not reported: the values are IEEE's all the same.
 *
 * No global state, no allocation, no threads; only the C standard library.
 */
#if defined(__MINGW32__) && !defined(__USE_MINGW_ANSI_STDIO)
/* mingw-w64: the C99 printf / strtod of libmingwex (correctly rounded, two-digit exponents)
 * in place of msvcrt's */
#define __USE_MINGW_ANSI_STDIO 1
#endif

#include "laws.h"
#include "pyformat.h"

#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* No contraction of a * b + c into a fused multiply-add (numpy rounds twice): ISO C's pragma
 * for clang (and others that know it), GCC's own for GCC, whose default in its GNU modes
 * (-std=gnu11, as the packaging builds) is -ffp-contract=fast on targets with FMA. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("fp-contract=off")
#else
#pragma STDC FP_CONTRACT OFF
#endif

#define FW_PI 3.141592653589793               /* math.pi */
#define FW_HALF_TOLERANCE 1e-11               /* HalfWingbeatClock.HALF_TOLERANCE */
#define FW_CHI_HOVER (70.0 * (FW_PI / 180.0)) /* reference.CHI_HOVER = math.radians(70.0) */
#define FW_CHI_SLOPE (20.0 * (FW_PI / 180.0)) /* reference.CHI_SLOPE = math.radians(20.0) */
#define FW_NAN ((double)NAN)

/* ------------------------------------------------------------------ messages */
static void fw_warn(const FwLog *log, const char *text)
{
    if (log && log->emit)
        log->emit(log->context, 1, text);
}

/* ------------------------------------------------------------------ the characters float() sees */
/* str.isspace() of one code point (Python 3.11, Unicode 14) */
static int py_isspace(long c)
{
    return (c >= 0x09 && c <= 0x0d) || (c >= 0x1c && c <= 0x20) || c == 0x85 || c == 0xa0
        || c == 0x1680 || (c >= 0x2000 && c <= 0x200a) || c == 0x2028 || c == 0x2029
        || c == 0x202f || c == 0x205f || c == 0x3000;
}

/* Py_UNICODE_TODECIMAL: the zeros of Unicode 14's decimal digit runs (each run is 0..9) */
static int py_decimal(long c)
{
    static const long zeros[] = {
        0x30, 0x660, 0x6f0, 0x7c0, 0x966, 0x9e6, 0xa66, 0xae6, 0xb66, 0xbe6, 0xc66, 0xce6,
        0xd66, 0xde6, 0xe50, 0xed0, 0xf20, 0x1040, 0x1090, 0x17e0, 0x1810, 0x1946, 0x19d0,
        0x1a80, 0x1a90, 0x1b50, 0x1bb0, 0x1c40, 0x1c50, 0xa620, 0xa8d0, 0xa900, 0xa9d0,
        0xa9f0, 0xaa50, 0xabf0, 0xff10, 0x104a0, 0x10d30, 0x11066, 0x110f0, 0x11136,
        0x111d0, 0x112f0, 0x11450, 0x114d0, 0x11650, 0x116c0, 0x11730, 0x118e0, 0x11950,
        0x11c50, 0x11d50, 0x11da0, 0x16a60, 0x16ac0, 0x16b50, 0x1d7ce, 0x1d7d8, 0x1d7e2,
        0x1d7ec, 0x1d7f6, 0x1e140, 0x1e2f0, 0x1e950, 0x1fbf0};
    size_t i;
    for (i = 0; i < sizeof zeros / sizeof zeros[0]; i++)
        if (c >= zeros[i] && c < zeros[i] + 10)
            return (int)(c - zeros[i]);
    return -1;
}

/* ------------------------------------------------------------------ reference.py */
/* reference.chi_reference: the pitch reference (rad) at forward speed U (m/s), paper Eq. 7:
 * 70 deg - 20 deg/(m/s) U */
double fw_chi_reference(double speed)
{
    return FW_CHI_HOVER - FW_CHI_SLOPE * speed;
}

/* The character Python's float() sees for the code point at s (and where the next one starts):
 * _PyUnicode_TransformDecimalAndSpaceToASCII makes a Unicode space ' ', a Unicode decimal
 * digit its ASCII digit and any other non-ASCII character '?' (which no number contains). */
static int py_float_char(const char *s, const char *end, const char **next)
{
    size_t len;
    long c = fw_utf8_decode((const unsigned char *)s, (size_t)(end - s), &len);
    int d;
    *next = s + len;
    if (c < 0)
        return '?';
    if (c < 127)
        return (int)c;
    if (py_isspace(c))
        return ' ';
    d = py_decimal(c);
    return d >= 0 ? '0' + d : '?';
}

/* Py_ISSPACE: the ASCII spaces float() strips */
static int py_ascii_space(int c)
{
    return c == ' ' || (c >= '\t' && c <= '\r');
}

static int is_digit(int c) { return c >= '0' && c <= '9'; }

/* the next character of a number, underscores skipped (0 at the end) */
static int next_char(const char **p, const char *end)
{
    const char *q;
    int c;
    while (*p < end) {
        c = py_float_char(*p, end, &q);
        *p = q;
        if (c != '_')
            return c;
    }
    return 0;
}

#define FW_SIG_DIGITS 800  /* > 767: enough for the correct rounding of any decimal to a double */

/* one mantissa digit into buf[*n]: leading zeros dropped, beyond FW_SIG_DIGITS significant
 * ones only counted (and whether one is not 0) */
static void add_digit(char *buf, int *n, int neg, int c, long long *dropped, int *sticky)
{
    if (c == '0' && *n == neg)
        return;
    if (*n - neg < FW_SIG_DIGITS) {
        buf[(*n)++] = (char)c;
    } else {
        (*dropped)++;
        *sticky |= c != '0';
    }
}

/* float(s[0..end)) of Python (PyFloat_FromString): 1 and *x, or 0 where Python raises
 * ValueError. The accepted grammar is Python's exactly: surrounding whitespace (ASCII and
 * Unicode), underscores between digits only ('1_000'), [+-] then digits with an optional '.'
 * and exponent, or inf / infinity / nan in any case; no hex floats, no 'nan(...)' (which C's
 * strtod would take), no locale. The check is made here; the conversion is strtod's on
 * "<significant digits>e<exponent>", a form without a decimal point (locale-proof),
 * correctly rounded as Python's (the digits beyond FW_SIG_DIGITS kept as a sticky digit).
 * Differences: Unicode decimal digits and spaces are those of Unicode 14 (Python 3.11); later
 * Pythons may know a few more. */
static int py_float(const char *s, const char *end, double *x)
{
    const char *p, *q, *first = NULL, *stop = NULL;
    char buf[FW_SIG_DIGITS + 40];
    int prev = 0, c, neg = 0, any = 0, sticky = 0, n = 0;
    long long frac = 0, dropped = 0, e = 0;

    /* the underscores (_Py_string_to_number_with_underscores) and the ends without spaces */
    for (p = s; p < end; p = q) {
        c = py_float_char(p, end, &q);
        if (c == '?')
            return 0;
        if (c == '_') {
            if (!is_digit(prev))
                return 0;
        } else if (prev == '_' && !is_digit(c)) {
            return 0;
        }
        prev = c;
        if (!py_ascii_space(c)) {
            if (!first)
                first = p;
            stop = q;
        }
    }
    if (prev == '_' || !first)
        return 0;

    p = first;
    c = next_char(&p, stop);
    if (c == '+' || c == '-') {
        neg = c == '-';
        c = next_char(&p, stop);
    }
    if (c == 'i' || c == 'I' || c == 'n' || c == 'N') {   /* _Py_parse_inf_or_nan */
        char word[10];
        int k = 0;
        while (c && k < 9) {
            word[k++] = (char)(c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c);
            c = next_char(&p, stop);
        }
        word[k] = '\0';
        if (c)
            return 0;
        if (!strcmp(word, "inf") || !strcmp(word, "infinity")) {
            *x = neg ? -HUGE_VAL : HUGE_VAL;
            return 1;
        }
        if (!strcmp(word, "nan")) {
            *x = FW_NAN;
            return 1;
        }
        return 0;
    }
    /* _Py_dg_strtod's decimal: digits [. digits] [e [+-] digits], one digit at least */
    if (neg)
        buf[n++] = '-';
    while (is_digit(c)) {
        any = 1;
        add_digit(buf, &n, neg, c, &dropped, &sticky);
        c = next_char(&p, stop);
    }
    if (c == '.') {
        c = next_char(&p, stop);
        while (is_digit(c)) {
            any = 1;
            frac++;
            add_digit(buf, &n, neg, c, &dropped, &sticky);
            c = next_char(&p, stop);
        }
    }
    if (!any)
        return 0;
    if (c == 'e' || c == 'E') {
        int eneg = 0;
        c = next_char(&p, stop);
        if (c == '+' || c == '-') {
            eneg = c == '-';
            c = next_char(&p, stop);
        }
        if (!is_digit(c))
            return 0;
        while (is_digit(c)) {
            if (e < 1000000000LL)
                e = 10 * e + (c - '0');
            c = next_char(&p, stop);
        }
        if (eneg)
            e = -e;
    }
    if (c)
        return 0;
    if (n == neg) {   /* no significant digit: a zero of that sign */
        *x = neg ? -0.0 : 0.0;
        return 1;
    }
    if (sticky)
        buf[n++] = '1';
    e = e - frac + dropped - sticky;
    if (e > 100000)   /* far beyond any double: inf or 0 all the same */
        e = 100000;
    if (e < -100000)
        e = -100000;
    snprintf(buf + n, sizeof buf - (size_t)n, "e%lld", e);
    *x = strtod(buf, NULL);
    return 1;
}

/* str.strip() of s[*a..*b): Unicode whitespace off both ends */
static void py_strip(const char **a, const char **b)
{
    size_t len;
    while (*a < *b) {
        long c = fw_utf8_decode((const unsigned char *)*a, (size_t)(*b - *a), &len);
        if (c < 0 || !py_isspace(c))
            break;
        *a += len;
    }
    while (*b > *a) {
        const char *q = *b - 1;
        long c;
        while (q > *a && *b - q < 4 && ((unsigned char)*q & 0xc0) == 0x80)
            q--;
        c = fw_utf8_decode((const unsigned char *)q, (size_t)(*b - q), &len);
        if (c < 0 || len != (size_t)(*b - q) || !py_isspace(c))
            break;
        *b = q;
    }
}

static void breakpoint_error(FwText *w, const char *a, const char *b, const char *what)
{
    fw_text_str(w, "breakpoint ");
    fw_text_repr_str(w, a, (size_t)(b - a));
    fw_text_str(w, what);
}

/* one pass of parse_profile over text; out NULL: check only */
static int parse_pass(const char *text, FwProfile *out, FwText *w)
{
    const char *p = text, *end = text + strlen(text);
    long long count = 0;
    double last = 0.0;
    int any = 0;
    for (;;) {
        const char *comma = memchr(p, ',', (size_t)(end - p));
        const char *a = p, *b = comma ? comma : end;
        py_strip(&a, &b);
        if (a < b) {
            const char *colon = memchr(a, ':', (size_t)(b - a));
            double t, v;
            any = 1;
            if (!colon || memchr(colon + 1, ':', (size_t)(b - colon - 1))) {
                breakpoint_error(w, a, b, ": expected 'time:value'");
                return 0;
            }
            if (!py_float(a, colon, &t) || !py_float(colon + 1, b, &v)) {
                breakpoint_error(w, a, b, ": time and value must be numbers");
                return 0;
            }
            if (!(isfinite(t) && isfinite(v))) {
                breakpoint_error(w, a, b, ": must be finite");
                return 0;
            }
            if (count > 0 && t <= last) {
                breakpoint_error(w, a, b, ": time ");
                fw_text_format_g(w, t, 6);
                fw_text_str(w, " not after ");
                fw_text_format_g(w, last, 6);
                return 0;
            }
            if (out && count < FW_MAX_BREAKPOINTS) {
                out->times[count] = t;
                out->values[count] = v;
            }
            count++;
            last = t;
        }
        if (!comma)
            break;
        p = comma + 1;
    }
    if (!any) {
        fw_text_str(w, "empty profile: expected 'time:value, time:value, ...'");
        return 0;
    }
    if (count > FW_MAX_BREAKPOINTS) {
        char buf[160];
        snprintf(buf, sizeof buf, "profile of %lld breakpoints: at most %d are allowed", count,
                 FW_MAX_BREAKPOINTS);
        fw_text_str(w, buf);
        return 0;
    }
    if (out)
        out->n = (int)count;
    return 1;
}

/* reference.parse_profile: 'time:value, ...' (s, m/s), times strictly increasing, values
 * finite. 1, or 0 with ProfileError's text in why (then *out is unchanged). out NULL: only
 * the check. text NULL is parsed as Python's str(None), 'None'. One difference: more than
 * FW_MAX_BREAKPOINTS breakpoints are refused (Python has no limit). */
int fw_parse_profile(const char *text, FwProfile *out, char *why, size_t nwhy)
{
    FwText w;
    fw_text_init(&w, why, nwhy);
    if (!text)
        text = "None";
    if (!parse_pass(text, NULL, &w))
        return 0;
    if (out)
        parse_pass(text, out, &w);
    return 1;
}

/* Profile.at: np.interp(t, times, values) (numpy's arr_interp): held values outside, the
 * value itself at a breakpoint and at the last one, else slope * (t - x_j) + y_j with the
 * fallbacks on NaN; NaN t gives NaN except with a single breakpoint (its value). A profile
 * of no breakpoint (np.interp raises) gives NaN. */
double fw_profile_at(const FwProfile *p, double t)
{
    const double *x, *y;
    double slope, r;
    int n, lo, hi, j;
    if (!p || p->n < 1)
        return FW_NAN;
    n = p->n > FW_MAX_BREAKPOINTS ? FW_MAX_BREAKPOINTS : p->n;
    x = p->times;
    y = p->values;
    if (n == 1)
        return y[0];   /* (t < x0) ? left : (t > x0) ? right : y0, all y0 */
    if (isnan(t))
        return t;
    if (t > x[n - 1])
        return y[n - 1];
    if (t < x[0])
        return y[0];
    /* binary_search_with_guess: the last j with x[j] <= t */
    lo = 0;
    hi = n;
    while (lo < hi) {
        int mid = lo + (hi - lo) / 2;
        if (t < x[mid])
            hi = mid;
        else
            lo = mid + 1;
    }
    j = lo - 1;
    if (j == n - 1)
        return y[j];
    if (x[j] == t)
        return y[j];   /* avoid a non-finite interpolation */
    slope = (y[j + 1] - y[j]) / (x[j + 1] - x[j]);
    r = slope * (t - x[j]) + y[j];
    if (isnan(r)) {    /* NaN one way: try the other */
        r = slope * (t - x[j + 1]) + y[j + 1];
        if (isnan(r) && y[j] == y[j + 1])
            r = y[j];
    }
    return r;
}

/* ------------------------------------------------------------------ control_law.py: the clock */
/* HalfWingbeatClock._half: floor(psi / pi + HALF_TOLERANCE), the number of multiples of pi
 * passed. Python's integer has no bound; here it saturates at LLONG_MIN / LLONG_MAX (|psi| >
 * 2.9e19 rad); NaN (math.floor raises) gives LLONG_MAX. */
static long long fw_half(double psi)
{
    double h = floor(psi / FW_PI + FW_HALF_TOLERANCE);
    if (isnan(h) || h >= 9223372036854775808.0)
        return LLONG_MAX;
    if (h < -9223372036854775808.0)
        return LLONG_MIN;
    return (long long)h;
}

/* HalfWingbeatClock._start_clock. A NaN psi (Python raises) leaves the clock never due until
 * the next start. */
void fw_clock_start(FwClock *c, double time, double psi)
{
    if (!c)
        return;
    c->psi_start = psi;
    c->last_half = fw_half(psi);
    c->last_time = time;
    c->updates = 0;
}

/* HalfWingbeatClock._due: the controller acts (Eq. 17) once each time psi passes a multiple
 * of pi, from the first full wingbeat mean on; 1 and *dt (the time since the previous
 * crossing) if it acts at `time`. A NaN psi (Python raises) is not due and changes nothing. */
int fw_clock_due(FwClock *c, double time, double psi, double *dt)
{
    long long half;
    double d;
    if (!c || isnan(psi))
        return 0;
    half = fw_half(psi);
    if (half <= c->last_half)
        return 0;
    d = time - c->last_time;
    c->last_half = half;
    c->last_time = time;
    if (psi - c->psi_start < 2.0 * FW_PI - 1e-9)
        return 0;   /* no full wingbeat mean yet: hold the trim */
    if (dt)
        *dt = d;
    return 1;
}

/* ------------------------------------------------------------------ the schedules */
/* bisect.bisect_right(s[0..n), x) */
static int bisect_right(const double *s, int n, double x)
{
    int lo = 0, hi = n;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (x < s[mid])
            hi = mid;
        else
            lo = mid + 1;
    }
    return lo;
}

/* GainSchedule.at / _weights (row_size FW_GAIN_ROW) and SampledSchedule.at (FW_SAMPLED_ROW):
 * the row linearly interpolated at reference speed `speed`, clamped to the nearest end
 * outside the node speeds (a NaN speed: the last node), with one warning (*warned: the
 * schedule's _warned, which lives in the controller's state here; NULL warned: every time).
 * GainSchedule takes row i as it is where t == 0, SampledSchedule always interpolates
 * ((1 - 0) a + 0 b), as the Python does. A schedule of no node (which Python refuses when it
 * is made) gives NaN rows. */
void fw_schedule_at(const FwSchedule *s, double speed, double *row, int *warned, const FwLog *log)
{
    int n, size, i, k;
    const double *sp;
    double t;
    if (!s || !row)
        return;
    size = s->row_size < 0 ? 0 : s->row_size > FW_SAMPLED_ROW ? FW_SAMPLED_ROW : s->row_size;
    n = s->n > FW_MAX_POINTS ? FW_MAX_POINTS : s->n;
    if (n < 1) {
        for (k = 0; k < size; k++)
            row[k] = FW_NAN;
        return;
    }
    sp = s->speeds;
    if (!(sp[0] <= speed && speed <= sp[n - 1])) {
        if (!warned || !*warned) {
            char msg[1200];
            FwText w;
            size_t m = 0;
            while (m < sizeof s->source && s->source[m])
                m++;
            fw_text_init(&w, msg, sizeof msg);
            fw_text_str(&w, "reference speed vx_ref = ");
            fw_text_format_g(&w, speed, 6);
            fw_text_str(&w, " m/s outside the schedule [");
            fw_text_format_g(&w, sp[0], 6);
            fw_text_str(&w, ", ");
            fw_text_format_g(&w, sp[n - 1], 6);
            fw_text_str(&w, "] m/s (");
            fw_text_mem(&w, s->source, m);
            fw_text_str(&w, "); trims and gains clamped to the nearest end");
            fw_warn(log, msg);
            if (warned)
                *warned = 1;
        }
        i = speed < sp[0] ? 0 : n - 1;
        memcpy(row, s->rows[i], (size_t)size * sizeof(double));
        return;
    }
    if (n == 1) {
        memcpy(row, s->rows[0], (size_t)size * sizeof(double));
        return;
    }
    i = bisect_right(sp, n, speed) - 1;
    if (i > n - 2)
        i = n - 2;
    t = (speed - sp[i]) / (sp[i + 1] - sp[i]);
    if (s->row_size == FW_GAIN_ROW && t == 0.0) {
        memcpy(row, s->rows[i], (size_t)size * sizeof(double));
        return;
    }
    for (k = 0; k < size; k++)
        row[k] = (1.0 - t) * s->rows[i][k] + t * s->rows[i + 1][k];
}

/* numpy's A @ x for a small row-major A (rows x cols): a plain sum per row */
static void mat_vec(const double *A, int rows, int cols, const double *x, double *y)
{
    int r, k;
    for (r = 0; r < rows; r++) {
        double sum = A[r * cols] * x[0];
        for (k = 1; k < cols; k++)
            sum += A[r * cols + k] * x[k];
        y[r] = sum;
    }
}

/* ------------------------------------------------------------------ ScheduledController */
/* GainSchedule._table row layout */
#define G_CONTROLS 0
#define G_MEAN 3
#define G_K 7
#define G_KI 19

/* ScheduledController.reset: start at `time` with phase psi; controls = the trim at vx_ref,
 * S = 0. `feedback` is set by the caller and `warned` (the schedule's _warned, which Python's
 * reset leaves) is not touched: zero the struct before its first reset. */
void fw_scheduled_reset(FwScheduled *c, const FwSchedule *s, double time, double psi,
                        double vx_ref, const FwLog *log)
{
    double row[FW_SAMPLED_ROW];
    int k;
    if (!c || !s)
        return;
    fw_schedule_at(s, vx_ref, row, &c->warned, log);
    for (k = 0; k < 3; k++) {
        c->controls[k] = row[G_CONTROLS + k];
        c->integral_term[k] = 0.0;
    }
    fw_clock_start(&c->clock, time, psi);
}

/* ScheduledController.step: paper Eq. 17 with half-wingbeat updates,
 *     u_k = u_trim(U_ref) - K(U_ref) (x_k - x_trim(U_ref)) - S_k,
 *     S_k = S_(k-1) + K_I(U_ref) dt_k e_k,  e = (vx - U_ref, vz, chi - chi_ref(U_ref)),
 * means = (u, w, q, chi, vx, vz) over the last wingbeat; feedback 0 (TrimController) holds
 * the scheduled trim. 1 if the controls were updated. */
int fw_scheduled_step(FwScheduled *c, const FwSchedule *s, double time, double psi,
                      const double means[6], double vx_ref, const FwLog *log)
{
    double row[FW_SAMPLED_ROW], dt = 0.0, de[3], dx[4], kdx[3], ki[3];
    int k;
    if (!c || !s || !means)
        return 0;
    if (!fw_clock_due(&c->clock, time, psi, &dt))
        return 0;
    fw_schedule_at(s, vx_ref, row, &c->warned, log);
    if (!c->feedback) {
        for (k = 0; k < 3; k++)
            c->controls[k] = row[G_CONTROLS + k];
        return 1;
    }
    de[0] = dt * (means[4] - vx_ref);
    de[1] = dt * means[5];
    de[2] = dt * (means[3] - fw_chi_reference(vx_ref));
    mat_vec(row + G_KI, 3, 3, de, ki);
    for (k = 0; k < 4; k++)
        dx[k] = means[k] - row[G_MEAN + k];
    mat_vec(row + G_K, 3, 4, dx, kdx);
    for (k = 0; k < 3; k++) {
        c->integral_term[k] = c->integral_term[k] + ki[k];
        c->controls[k] = row[G_CONTROLS + k] - kdx[k] - c->integral_term[k];
    }
    c->clock.updates++;
    return 1;
}

/* ------------------------------------------------------------------ SampledLQRController */
/* SampledSchedule._table row layout (sampled_lqr.BLOCKS), [p]: the parity p's block */
#define S_CONTROLS 0
#define S_MEAN 3
#define S_K(p) (9 + 21 * (p))      /* 2 x 3 x 7 */
#define S_RM(p) (51 + 24 * (p))    /* 2 x 4 x 6 */
#define S_RA(p) (99 + 12 * (p))    /* 2 x 4 x 3 */
#define S_RB(p) (123 + 12 * (p))   /* 2 x 4 x 3 */
#define S_SM(p) (147 + 18 * (p))   /* 2 x 3 x 6 */
#define S_SA(p) (183 + 9 * (p))    /* 2 x 3 x 3 */
#define S_SB(p) (201 + 9 * (p))    /* 2 x 3 x 3 */

/* SampledLQRController.reset: controls = the trim at vx_ref, s = 0, memory = the trim twice.
 * `warned` is left as Python's reset leaves the schedule's _warned: zero the struct first. */
void fw_sampled_reset(FwSampled *c, const FwSchedule *s, double time, double psi,
                      double vx_ref, const FwLog *log)
{
    double row[FW_SAMPLED_ROW];
    int k;
    if (!c || !s)
        return;
    fw_schedule_at(s, vx_ref, row, &c->warned, log);
    for (k = 0; k < 3; k++) {
        c->controls[k] = row[S_CONTROLS + k];
        c->integral_term[k] = 0.0;
        c->memory[0][k] = c->controls[k];
        c->memory[1][k] = c->controls[k];
    }
    fw_clock_start(&c->clock, time, psi);
}

/* SampledLQRController.step: the sampled-data LQR, once every half wingbeat,
 *     dx_k = Rm_p dm_k + Ra_p dc_(k-2) + Rb_p dc_(k-1)                    (S5)
 *     zeta_k = s_k + 1/2 (Sm_p dm_k + Sa_p dc_(k-2) + Sb_p dc_(k-1)),
 *     s_k = s_(k-1) + dt_k e_k                                          (S6)
 *     c_k = c_trim - K_p (dx_k, zeta_k)                                  (S7)
 * p: the parity of the half wingbeat that just ended for S5-S6, of the one starting for S7
 * (Python's `(half - 1) % 2` and `half % 2`, floor modulo). 1 if the controls were updated. */
int fw_sampled_step(FwSampled *c, const FwSchedule *s, double time, double psi,
                    const double means[6], double vx_ref, const FwLog *log)
{
    double row[FW_SAMPLED_ROW], dt = 0.0, error[3], dm[6], dc_old[3], dc_last[3];
    double a[4], b[4], d[4], dx[4], dI[3], z[7], kz[3];
    long long parity;
    int ended, starting, k;
    if (!c || !s || !means)
        return 0;
    if (!fw_clock_due(&c->clock, time, psi, &dt))
        return 0;
    parity = c->clock.last_half % 2;   /* the half wingbeat that starts now */
    if (parity < 0)
        parity += 2;
    starting = (int)parity;
    ended = 1 - starting;
    fw_schedule_at(s, vx_ref, row, &c->warned, log);
    error[0] = means[4] - vx_ref;
    error[1] = means[5];
    error[2] = means[3] - fw_chi_reference(vx_ref);
    for (k = 0; k < 6; k++)
        dm[k] = means[k] - row[S_MEAN + k];
    for (k = 0; k < 3; k++) {
        dc_old[k] = c->memory[0][k] - row[S_CONTROLS + k];
        dc_last[k] = c->memory[1][k] - row[S_CONTROLS + k];
    }
    mat_vec(row + S_RM(ended), 4, 6, dm, a);                               /* S5 */
    mat_vec(row + S_RA(ended), 4, 3, dc_old, b);
    mat_vec(row + S_RB(ended), 4, 3, dc_last, d);
    for (k = 0; k < 4; k++)
        dx[k] = a[k] + b[k] + d[k];
    for (k = 0; k < 3; k++)                                                /* S6 */
        c->integral_term[k] = c->integral_term[k] + dt * error[k];
    mat_vec(row + S_SM(ended), 3, 6, dm, a);
    mat_vec(row + S_SA(ended), 3, 3, dc_old, b);
    mat_vec(row + S_SB(ended), 3, 3, dc_last, d);
    for (k = 0; k < 3; k++)
        dI[k] = a[k] + b[k] + d[k];
    for (k = 0; k < 4; k++)
        z[k] = dx[k];
    for (k = 0; k < 3; k++)
        z[4 + k] = c->integral_term[k] + 0.5 * dI[k];
    mat_vec(row + S_K(starting), 3, 7, z, kz);                             /* S7 */
    for (k = 0; k < 3; k++) {
        c->controls[k] = row[S_CONTROLS + k] - kz[k];
        c->memory[0][k] = c->memory[1][k];
        c->memory[1][k] = c->controls[k];
    }
    c->clock.updates++;
    return 1;
}

/* ------------------------------------------------------------------ gusts.py */
/* Gust(shape, amplitude_x, amplitude_z, start_time, duration): 1, or 0 with GustError's text
 * in why (then *g is unchanged; g NULL: only the check). shape NULL reads as Python's None.
 * Python's message quotes an int duration as an int ('-1'); a C double is quoted as a float
 * ('-1.0'), as Python quotes a float. */
int fw_gust_make(FwGust *g, const char *shape, double amplitude_x, double amplitude_z,
                 double start_time, double duration, char *why, size_t nwhy)
{
    static const char *const names[4] = {"amplitude_x", "amplitude_z", "start_time", "duration"};
    const double values[4] = {amplitude_x, amplitude_z, start_time, duration};
    FwText w;
    int kind, k;
    fw_text_init(&w, why, nwhy);
    if (shape && !strcmp(shape, "none")) {
        kind = FW_GUST_NONE;
    } else if (shape && !strcmp(shape, "step")) {
        kind = FW_GUST_STEP;
    } else if (shape && !strcmp(shape, "one_minus_cosine")) {
        kind = FW_GUST_ONE_MINUS_COSINE;
    } else {
        fw_text_str(&w, "shape = ");
        if (shape)
            fw_text_repr_str(&w, shape, strlen(shape));
        else
            fw_text_str(&w, "None");
        fw_text_str(&w, ": must be one of 'none', 'step', 'one_minus_cosine'");
        return 0;
    }
    for (k = 0; k < 4; k++) {
        if (!isfinite(values[k])) {
            fw_text_str(&w, names[k]);
            fw_text_str(&w, " = ");
            fw_text_repr_double(&w, values[k]);
            fw_text_str(&w, ": must be a finite number");
            return 0;
        }
    }
    if (kind == FW_GUST_STEP && duration < 0) {
        fw_text_str(&w, "duration = ");
        fw_text_repr_double(&w, duration);
        fw_text_str(&w, " s: for a 'step' gust it must be >= 0 (0: held for ever)");
        return 0;
    }
    if (kind == FW_GUST_ONE_MINUS_COSINE && !(duration > 0)) {
        fw_text_str(&w, "duration = ");
        fw_text_repr_double(&w, duration);
        fw_text_str(&w, " s: for a 'one_minus_cosine' gust it must be > 0 (the full gust length)");
        return 0;
    }
    if (g) {
        g->shape = kind;
        g->amplitude[0] = amplitude_x;
        g->amplitude[1] = amplitude_z;
        g->start_time = start_time;
        g->duration = duration;
    }
    return 1;
}

/* Gust.factor: the gust's shape at time t, in [0, 1]: step: 1 from start_time on (for
 * `duration` s, or for ever if 0); one_minus_cosine: 1/2 (1 - cos(2 pi tau / duration)) for
 * 0 <= tau <= duration; 0 otherwise (and for a shape that is none of these). One difference:
 * where 2 pi tau overflows (duration and tau beyond 2.8e307 s) Python's math.cos(inf) raises
 * ValueError; C's cos gives NaN. */
double fw_gust_factor(const FwGust *g, double t)
{
    double tau;
    if (!g)
        return 0.0;
    tau = t - g->start_time;
    if (g->shape == FW_GUST_NONE || tau < 0.0)
        return 0.0;
    if (g->shape == FW_GUST_STEP)
        return (g->duration == 0.0 || tau < g->duration) ? 1.0 : 0.0;
    if (g->shape != FW_GUST_ONE_MINUS_COSINE || tau > g->duration)
        return 0.0;
    return 0.5 * (1.0 - cos(2.0 * FW_PI * tau / g->duration));
}

/* Gust.wind: (wind_x, wind_z) at time t, m/s, global frame (Z down) */
void fw_gust_wind(const FwGust *g, double t, double *wind_x, double *wind_z)
{
    double k = fw_gust_factor(g, t);
    double ax = g ? g->amplitude[0] : 0.0, az = g ? g->amplitude[1] : 0.0;
    if (wind_x)
        *wind_x = ax * k;
    if (wind_z)
        *wind_z = az * k;
}
