/* Python's repr() and format() of floats and strings (pyformat.h): the one implementation the
 * C model's messages use, locale-free.
 *
 * What differs from Python, in the messages only:
 * - repr() of a float: Python takes, among the shortest strings that read back, the nearest
 *   to x; this takes the correctly rounded one of the shortest length that reads back: the
 *   same digits but maybe in a halfway case at a power of two (not met in practice);
 * - repr() of a str: a byte that is not valid UTF-8 (which a Python str cannot hold) is
 *   written \xNN; unassigned code points are written as they are (Python escapes them).
 */
#if defined(__MINGW32__) && !defined(__USE_MINGW_ANSI_STDIO)
/* mingw-w64: the C99 printf / strtod of libmingwex (correctly rounded, two-digit exponents)
 * in place of msvcrt's */
#define __USE_MINGW_ANSI_STDIO 1
#endif

#include "pyformat.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------ bounded text */
void fw_text_init(FwText *t, char *buf, size_t cap)
{
    t->buf = buf;
    t->cap = buf ? cap : 0;
    t->len = 0;
    t->full = 0;
    if (t->cap)
        buf[0] = '\0';
}

void fw_text_mem(FwText *t, const char *s, size_t n)
{
    if (t->full)
        return;
    if (t->len + n + 1 > t->cap) {
        t->full = 1;
        return;
    }
    memcpy(t->buf + t->len, s, n);
    t->len += n;
    t->buf[t->len] = '\0';
}

void fw_text_str(FwText *t, const char *s) { fw_text_mem(t, s, strlen(s)); }

static const char HEX[] = "0123456789abcdef";

/* a backslash, the letter and `width` lowercase hex digits of c (\xNN, \uNNNN, \UNNNNNNNN) */
static void text_escape(FwText *t, char letter, unsigned long c, int width)
{
    char buf[12];
    int i;
    buf[0] = '\\';
    buf[1] = letter;
    for (i = 0; i < width; i++)
        buf[2 + i] = HEX[(c >> (4 * (width - 1 - i))) & 0xf];
    fw_text_mem(t, buf, (size_t)(2 + width));
}

/* ------------------------------------------------------------------ Python's number formats */
/* The decimal digits of finite x rounded to prec (1..17) significant ones, as printf's %e
 * gives them: digits (NUL-terminated, trailing zeros dropped), sign, the exponent of the
 * first digit. Whatever decimal point the C locale gives printf is skipped: only the digits
 * and the exponent are read. */
static void fw_digits(double x, int prec, char digits[24], int *neg, int *exp10)
{
    char buf[80];
    const char *p = buf;
    int nd = 0, e = 0, eneg = 0;
    snprintf(buf, sizeof buf, "%.*e", prec - 1, x);
    *neg = 0;
    if (*p == '-') {
        *neg = 1;
        p++;
    }
    while (*p && *p != 'e' && *p != 'E') {
        if (*p >= '0' && *p <= '9' && nd < 23)
            digits[nd++] = *p;
        p++;
    }
    digits[nd] = '\0';
    if (*p) {
        p++;
        if (*p == '-' || *p == '+')
            eneg = *p++ == '-';
        while (*p >= '0' && *p <= '9')
            e = 10 * e + (*p++ - '0');
    }
    *exp10 = eneg ? -e : e;
    while (nd > 1 && digits[nd - 1] == '0')     /* drop trailing zeros */
        digits[--nd] = '\0';
}

/* the decimal digits of the non-negative e into buf (no NUL), their count */
static int int_digits(int e, char *buf)
{
    char rev[12];
    int n = 0, i;
    do {
        rev[n++] = (char)('0' + e % 10);
        e /= 10;
    } while (e && n < (int)sizeof rev);
    for (i = 0; i < n; i++)
        buf[i] = rev[n - 1 - i];
    return n;
}

/* the digits of fw_digits back to a double: strtod of "[-]<digits>e<exp>", a form without a
 * decimal point (locale-proof) */
static double fw_from_digits(int neg, const char *digits, int exp10)
{
    char buf[64];
    size_t nd = strlen(digits), n = 0;
    int e = exp10 - ((int)nd - 1);
    if (neg)
        buf[n++] = '-';
    memcpy(buf + n, digits, nd);
    n += nd;
    buf[n++] = 'e';
    if (e < 0) {
        buf[n++] = '-';
        e = -e;
    }
    n += (size_t)int_digits(e, buf + n);
    buf[n] = '\0';
    return strtod(buf, NULL);
}

/* Python's layout of digits with the decimal exponent decpt (value 0.d1d2... x 10^decpt),
 * as pystrtod.c's format_float_short: exponential (at least two exponent digits) when
 * decpt <= -4 or decpt > exp_above, ".0" after an integer if add_dot_0. */
static void fw_layout(FwText *t, int neg, const char *d, int decpt, int exp_above, int add_dot_0)
{
    int nd = (int)strlen(d), i;
    if (neg)
        fw_text_str(t, "-");
    if (decpt <= -4 || decpt > exp_above) {
        int e = decpt - 1, n = 2;
        char buf[16];
        fw_text_mem(t, d, 1);
        if (nd > 1) {
            fw_text_str(t, ".");
            fw_text_str(t, d + 1);
        }
        buf[0] = 'e';
        buf[1] = e < 0 ? '-' : '+';
        if (e < 0)
            e = -e;
        if (e < 10)
            buf[n++] = '0';
        n += int_digits(e, buf + n);
        fw_text_mem(t, buf, (size_t)n);
    } else if (decpt <= 0) {
        fw_text_str(t, "0.");
        for (i = 0; i < -decpt; i++)
            fw_text_str(t, "0");
        fw_text_str(t, d);
    } else if (decpt < nd) {
        fw_text_mem(t, d, (size_t)decpt);
        fw_text_str(t, ".");
        fw_text_str(t, d + decpt);
    } else {
        fw_text_str(t, d);
        for (i = 0; i < decpt - nd; i++)
            fw_text_str(t, "0");
        if (add_dot_0)
            fw_text_str(t, ".0");
    }
}

/* nan and inf as Python writes them (it drops the sign of a NaN); 0 for a finite x */
static int non_finite(FwText *t, double x)
{
    if (isnan(x)) {
        fw_text_str(t, "nan");
        return 1;
    }
    if (isinf(x)) {
        fw_text_str(t, x > 0 ? "inf" : "-inf");
        return 1;
    }
    return 0;
}

/* format(x, '.<precision>g'): precision significant digits, trailing zeros dropped,
 * exponential below 1e-4 and from 10^precision on */
void fw_text_format_g(FwText *t, double x, int precision)
{
    char d[24];
    int neg, e;
    if (non_finite(t, x))
        return;
    precision = precision < 1 ? 1 : precision > 17 ? 17 : precision;
    fw_digits(x, precision, d, &neg, &e);
    fw_layout(t, neg, d, e + 1, precision, 0);
}

/* repr(x): the shortest digits that read back to x (exponential below 1e-4 and from 1e16 on) */
void fw_text_repr_double(FwText *t, double x)
{
    char d[24];
    int neg = 0, e = 0, prec;
    if (non_finite(t, x))
        return;
    for (prec = 1; prec <= 17; prec++) {
        fw_digits(x, prec, d, &neg, &e);
        if (fw_from_digits(neg, d, e) == x)
            break;
    }
    fw_layout(t, neg, d, e + 1, 16, 1);
}

/* ------------------------------------------------------------------ Python's str, in UTF-8 */
long fw_utf8_decode(const unsigned char *s, size_t n, size_t *len)
{
    long cp;
    size_t k, need;
    *len = 1;
    if (s[0] < 0x80)
        return s[0];
    if (s[0] >= 0xc2 && s[0] <= 0xdf) {
        need = 1;
        cp = s[0] & 0x1f;
    } else if (s[0] >= 0xe0 && s[0] <= 0xef) {
        need = 2;
        cp = s[0] & 0x0f;
    } else if (s[0] >= 0xf0 && s[0] <= 0xf4) {
        need = 3;
        cp = s[0] & 0x07;
    } else {
        return -1;
    }
    if (n < need + 1)
        return -1;
    for (k = 1; k <= need; k++) {
        if ((s[k] & 0xc0) != 0x80)
            return -1;
        cp = (cp << 6) | (s[k] & 0x3f);
    }
    if ((need == 2 && cp < 0x800) || (need == 3 && (cp < 0x10000 || cp > 0x10ffff))
        || (cp >= 0xd800 && cp <= 0xdfff))
        return -1;
    *len = need + 1;
    return cp;
}

/* str.isprintable() of a code point >= 0x80: false for the assigned code points of categories
 * Cc, Cf, Cs, Co, Zs, Zl, Zp (Unicode 14); unassigned ones (Cn, also not printable in Python)
 * are taken as printable here */
static int py_printable(long c)
{
    static const long ranges[][2] = {
        {0x80, 0xa0}, {0xad, 0xad}, {0x600, 0x605}, {0x61c, 0x61c}, {0x6dd, 0x6dd},
        {0x70f, 0x70f}, {0x890, 0x891}, {0x8e2, 0x8e2}, {0x1680, 0x1680}, {0x180e, 0x180e},
        {0x2000, 0x200f}, {0x2028, 0x202f}, {0x205f, 0x2064}, {0x2066, 0x206f},
        {0x3000, 0x3000}, {0xd800, 0xf8ff}, {0xfeff, 0xfeff}, {0xfff9, 0xfffb},
        {0x110bd, 0x110bd}, {0x110cd, 0x110cd}, {0x13430, 0x13438}, {0x1bca0, 0x1bca3},
        {0x1d173, 0x1d17a}, {0xe0001, 0xe0001}, {0xe0020, 0xe007f}, {0xf0000, 0xffffd},
        {0x100000, 0x10fffd}};
    size_t i;
    for (i = 0; i < sizeof ranges / sizeof ranges[0]; i++)
        if (c >= ranges[i][0] && c <= ranges[i][1])
            return 0;
    return 1;
}

/* repr(s) of the UTF-8 text s[0..n): quotes, escapes and non-printable characters as Python
 * writes them (unicode_repr) */
void fw_text_repr_str(FwText *t, const char *s, size_t n)
{
    const unsigned char *u = (const unsigned char *)s;
    int has1 = memchr(s, '\'', n) != NULL, has2 = memchr(s, '"', n) != NULL;
    char q = (has1 && !has2) ? '"' : '\'';
    size_t i = 0, len;
    fw_text_mem(t, &q, 1);
    while (i < n) {
        long c = fw_utf8_decode(u + i, n - i, &len);
        if (c < 0) {
            text_escape(t, 'x', u[i], 2);
        } else if (c == q || c == '\\') {
            char buf[2] = {'\\', (char)c};
            fw_text_mem(t, buf, 2);
        } else if (c == '\t') {
            fw_text_str(t, "\\t");
        } else if (c == '\n') {
            fw_text_str(t, "\\n");
        } else if (c == '\r') {
            fw_text_str(t, "\\r");
        } else if (c < ' ' || c == 0x7f) {
            text_escape(t, 'x', (unsigned long)c, 2);
        } else if (c < 0x7f || py_printable(c)) {
            fw_text_mem(t, s + i, len);
        } else if (c <= 0xff) {
            text_escape(t, 'x', (unsigned long)c, 2);
        } else if (c <= 0xffff) {
            text_escape(t, 'u', (unsigned long)c, 4);
        } else {
            text_escape(t, 'U', (unsigned long)c, 8);
        }
        i += len;
    }
    fw_text_mem(t, &q, 1);
}

/* ------------------------------------------------------------------ into a plain buffer */
const char *fw_py_repr_double(double x, char *out, size_t n)
{
    FwText t;
    fw_text_init(&t, out, n);
    fw_text_repr_double(&t, x);
    return out;
}

const char *fw_py_format_g(double x, int precision, char *out, size_t n)
{
    FwText t;
    fw_text_init(&t, out, n);
    fw_text_format_g(&t, x, precision);
    return out;
}

const char *fw_py_repr_str(const char *s, char *out, size_t n)
{
    FwText t;
    fw_text_init(&t, out, n);
    if (s)
        fw_text_repr_str(&t, s, strlen(s));
    else
        fw_text_str(&t, "None");
    return out;
}
