/* Python's repr() and format() of floats and strings, in C, for the C model's messages
 * (plant_core.c, laws.c, the glue and c_instance.c word them as the Python they port).
 *
 * Nothing depends on the C locale: printf is asked only for the decimal digits and the
 * exponent of %e (whatever decimal point the locale gives it is skipped), a number is read
 * back by strtod from a form without a decimal point, the rest is laid out here as CPython's
 * pystrtod.c does. No global state, no allocation.
 *
 * The writers into a plain buffer (fw_py_*) return `out`, so they can be an argument of a
 * printf ("%s"); the FwText writers (fw_text_*) append to a message being built. A text that
 * does not fit is truncated at a whole piece (never in the middle of a UTF-8 character) and
 * always NUL-terminated; nothing is written after a truncation.
 */
#ifndef FW_PYFORMAT_H
#define FW_PYFORMAT_H

#include <stddef.h>

/* room for any repr(float) or format(x, '.<p>g') (p <= 17) and its NUL */
#define FW_PY_DOUBLE_SIZE 32
/* room for repr() of n bytes of UTF-8 and its NUL (at most 4 characters a byte, the quotes) */
#define FW_PY_REPR_STR_SIZE(n) (4 * (size_t)(n) + 3)

/* repr(x) (f"{x!r}"): the shortest digits that read back to x, '1.5', '1e+16', 'nan' */
const char *fw_py_repr_double(double x, char *out, size_t n);
/* format(x, '.<precision>g') (f"{x:g}" is precision 6): precision 0 is read as 1 (Python's
 * rule), above 17 as 17 */
const char *fw_py_format_g(double x, int precision, char *out, size_t n);
/* repr(s) of the NUL-terminated UTF-8 text s (NULL: Python's None, 'None' unquoted) */
const char *fw_py_repr_str(const char *s, char *out, size_t n);

/* A message being written into the caller's buffer (see above). */
typedef struct {
    char *buf;
    size_t cap, len;
    int full;
} FwText;

void fw_text_init(FwText *t, char *buf, size_t cap);
void fw_text_mem(FwText *t, const char *s, size_t n);   /* n bytes of s, as they are */
void fw_text_str(FwText *t, const char *s);
void fw_text_repr_double(FwText *t, double x);
void fw_text_format_g(FwText *t, double x, int precision);
void fw_text_repr_str(FwText *t, const char *s, size_t n);  /* repr() of s[0..n) */

/* The code point at s[0..n) (n >= 1) and its length in *len; -1 (length 1) for a byte that
 * does not start a valid UTF-8 sequence (overlong, surrogate, beyond U+10FFFF, truncated). */
long fw_utf8_decode(const unsigned char *s, size_t n, size_t *len);

#endif
