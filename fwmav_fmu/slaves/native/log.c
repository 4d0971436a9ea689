/* Logging to the host, shared by both back ends of the instance core (instance.c for the
 * Python FMUs, cmodel/c_instance.c for the portable ones): the category of a status, the
 * FMI 2.0 '#' escape, and the lines logged before an instance exists. */
#define _GNU_SOURCE
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fwmav_export.h"

enum { OK = 0, WARNING = 1, DISCARD = 2, ERROR = 3 };

char *fw_vformat(const char *fmt, va_list ap)
{
    va_list again;
    va_copy(again, ap);
    int n = vsnprintf(NULL, 0, fmt, ap);
    char *text = n >= 0 ? malloc((size_t)n + 1) : NULL;
    if (text && vsnprintf(text, (size_t)n + 1, fmt, again) != n) {
        free(text);
        text = NULL;
    }
    va_end(again);
    return text;
}

const char *fw_category_of(int status)
{
    static const char *const names[] = {"logAll", "logStatusWarning", "logStatusDiscard",
                                        "logStatusError"};
    return status >= 0 && status <= ERROR ? names[status] : "logStatusError";
}

/* FMI 2.0 section 2.1.5: '#' starts a value reference in a message; a literal one is "##". */
void fw_emit(fw_logger logger, void *env, const char *instance, int status,
             const char *category, const char *text)
{
    size_t n = strlen(text), hashes = 0;
    for (size_t i = 0; i < n; i++) hashes += text[i] == '#';
    char *escaped = hashes ? malloc(n + hashes + 1) : NULL;
    if (escaped) {
        size_t j = 0;
        for (size_t i = 0; i < n; i++) {
            escaped[j++] = text[i];
            if (text[i] == '#') escaped[j++] = '#';
        }
        escaped[j] = 0;
        text = escaped;
    }
    if (logger) logger(env, instance, status, category, "%s", text);
    else fprintf(stderr, "%s: %s\n", instance, text);
    free(escaped);
}

void fw_log_to(fw_logger logger, void *env, const char *instance, int status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *text = fw_vformat(fmt, ap);
    va_end(ap);
    fw_emit(logger, env, instance ? instance : "?", status, fw_category_of(status), text ? text : fmt);
    free(text);
}

void fw_log3_to(fw_logger3 logger, void *env, const char *instance, int status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *text = fw_vformat(fmt, ap);
    va_end(ap);
    if (logger) logger(env, status, fw_category_of(status), text ? text : fmt);
    else fprintf(stderr, "%s: %s\n", instance ? instance : "?", text ? text : fmt);
    free(text);
}

const char *fw_state_name(State s)
{
    switch (s) {
    case S_INSTANTIATED: return "instantiated";
    case S_INITIALIZATION: return "initialization mode";
    case S_STEP_COMPLETE: return "step complete";
    case S_STEP_FAILED: return "step failed";
    case S_TERMINATED: return "terminated";
    case S_ERROR: return "error";
    case S_EVENT: return "event mode";
    }
    return "?";
}

