/* What the models' glue files share: the Real variables a model uses, looked up by name in
 * the variable table once per instance (the modelDescription and the code agree by name,
 * not by a second list of value references). */
#ifndef FW_GLUE_H
#define FW_GLUE_H

#include <stdlib.h>

#include "cmodel.h"

/* slots[i] = the real_index of names[i]; 0 with why if one is missing */
static inline int fw_resolve(const Model *model, const char *const names[], size_t n, int slots[],
                             char *why, size_t nwhy)
{
    for (size_t i = 0; i < n; i++)
        if ((slots[i] = fw_real_slot(model, names[i], why, nwhy)) < 0) return 0;
    return 1;
}

#define FW_COUNT(array) (sizeof(array) / sizeof((array)[0]))

/* The controllers' laws (model_controller.c); fwmav_data.c names one as fw_data_law */
enum { FW_LAW_SCHEDULED, FW_LAW_TRIM, FW_LAW_SAMPLED };

#endif
