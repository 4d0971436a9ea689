/* The serialized FMU state's format, shared by both back ends (instance.c, the Python
 * bridge's; cmodel/c_instance.c, the C models'): a header that names the format, the model
 * and the payload, then the back end's payload. Every integer is little-endian whatever the
 * platform; a double is its IEEE 754 bits as a little-endian uint64.
 *
 *   offset  size  field
 *        0     8  magic "FWMAVST" 0x1a
 *        8     4  format version (FW_BLOB_VERSION)
 *       12     4  FMI version of the FMU (2 or 3)
 *       16     4  back end: 1 the Python bridge, 2 a C model (a portable FMU)
 *       20     4  platform: pointer bits (32, 64)
 *       24     8  payload size in bytes
 *       32     8  FNV-1a 64 of the payload
 *       40     4  length L of the instantiation token
 *       44     L  the FMU's GUID (FMI 2.0) / instantiationToken (FMI 3.0), a fresh one each
 *                 build: it names the model and the build
 *   44 + L        the payload
 *
 * fw_blob_check refuses, naming why, a blob shorter than its header, with another magic,
 * format version, FMI version, back end, platform or token, whose length is not the header
 * plus the payload size, or whose payload does not have its checksum.
 */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "fwmav_export.h"

static const unsigned char MAGIC[8] = {'F', 'W', 'M', 'A', 'V', 'S', 'T', 0x1a};
#define FIXED_HEADER 44

void fw_put(FwWriter *w, const void *data, size_t n)
{
    if (w->out && n) {
        if (w->pos + n > w->cap) w->overflow = 1;
        else memcpy(w->out + w->pos, data, n);
    }
    w->pos += n;
}

void fw_put_u32(FwWriter *w, uint32_t v)
{
    unsigned char b[4];
    for (int i = 0; i < 4; i++) b[i] = (unsigned char)(v >> (8 * i));
    fw_put(w, b, 4);
}

void fw_put_u64(FwWriter *w, uint64_t v)
{
    unsigned char b[8];
    for (int i = 0; i < 8; i++) b[i] = (unsigned char)(v >> (8 * i));
    fw_put(w, b, 8);
}

void fw_put_f64(FwWriter *w, double v)
{
    uint64_t bits;
    memcpy(&bits, &v, 8);
    fw_put_u64(w, bits);
}

int fw_take(FwReader *r, void *out, size_t n)
{
    if (r->bad || n > r->n - r->pos) {
        r->bad = 1;
        if (out && n) memset(out, 0, n);
        return 0;
    }
    if (out && n) memcpy(out, r->in + r->pos, n);
    r->pos += n;
    return 1;
}

uint32_t fw_take_u32(FwReader *r)
{
    unsigned char b[4];
    if (!fw_take(r, b, 4)) return 0;
    uint32_t v = 0;
    for (int i = 0; i < 4; i++) v |= (uint32_t)b[i] << (8 * i);
    return v;
}

uint64_t fw_take_u64(FwReader *r)
{
    unsigned char b[8];
    if (!fw_take(r, b, 8)) return 0;
    uint64_t v = 0;
    for (int i = 0; i < 8; i++) v |= (uint64_t)b[i] << (8 * i);
    return v;
}

double fw_take_f64(FwReader *r)
{
    uint64_t bits = fw_take_u64(r);
    double v;
    memcpy(&v, &bits, 8);
    return v;
}

uint64_t fw_fnv1a(const void *data, size_t n)
{
    const unsigned char *p = data;
    uint64_t h = 0xcbf29ce484222325u;
    for (size_t i = 0; i < n; i++) h = (h ^ p[i]) * 0x100000001b3u;
    return h;
}

const char *fw_serial_name(const Model *model, int which)
{
    static const char *const names[3][2] = {
        {"fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"},
        {"fmi2SerializeFMUstate", "fmi3SerializeFMUState"},
        {"fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"},
    };
    return names[which][model->fmi_version == 3];
}

size_t fw_blob_header_size(const Model *model) { return FIXED_HEADER + strlen(model->guid); }

void fw_blob_write_header(FwWriter *w, const Model *model, int backend, const void *payload,
                          size_t payload_size)
{
    size_t token = strlen(model->guid);
    fw_put(w, MAGIC, sizeof MAGIC);
    fw_put_u32(w, FW_BLOB_VERSION);
    fw_put_u32(w, (uint32_t)model->fmi_version);
    fw_put_u32(w, (uint32_t)backend);
    fw_put_u32(w, (uint32_t)(8 * sizeof(void *)));
    fw_put_u64(w, payload_size);
    fw_put_u64(w, payload ? fw_fnv1a(payload, payload_size) : 0);
    fw_put_u32(w, (uint32_t)token);
    fw_put(w, model->guid, token);
}

/* The checksum field's offset (a back end that writes its payload after the header fills
 * it in afterwards: fw_blob_seal). */
void fw_blob_seal(unsigned char *blob, size_t header_size, size_t payload_size)
{
    uint64_t h = fw_fnv1a(blob + header_size, payload_size);
    for (int i = 0; i < 8; i++) blob[32 + i] = (unsigned char)(h >> (8 * i));
}

static const char *backend_name(uint32_t b)
{
    return b == FW_BACKEND_PYTHON ? "a Python FMU's" : b == FW_BACKEND_C ? "a portable (C) FMU's" : "an unknown";
}

int fw_blob_check(const Model *model, int backend, const unsigned char *blob, size_t n,
                  const unsigned char **payload, size_t *payload_size, char *why, size_t nwhy)
{
    FwReader r = {blob, 0, n, 0};
    if (n < FIXED_HEADER) {
        snprintf(why, nwhy, "the blob is %zu bytes, shorter than the %d-byte header of a "
                 "serialized fwmav-cosim FMU state (truncated?)", n, FIXED_HEADER);
        return 0;
    }
    unsigned char magic[8];
    fw_take(&r, magic, 8);
    if (memcmp(magic, MAGIC, 8) != 0) {
        snprintf(why, nwhy, "not a serialized fwmav-cosim FMU state (its first 8 bytes are not "
                 "the magic \"FWMAVST\\x1a\")");
        return 0;
    }
    uint32_t version = fw_take_u32(&r), fmi = fw_take_u32(&r), kind = fw_take_u32(&r),
             bits = fw_take_u32(&r);
    uint64_t size = fw_take_u64(&r), sum = fw_take_u64(&r);
    uint32_t token = fw_take_u32(&r);
    if (version != FW_BLOB_VERSION) {
        snprintf(why, nwhy, "the blob has format version %u, this FMU reads version %d only",
                 (unsigned)version, FW_BLOB_VERSION);
        return 0;
    }
    if (fmi != (uint32_t)model->fmi_version || kind != (uint32_t)backend) {
        snprintf(why, nwhy, "the blob is %s FMI %u.0 state, this is %s FMI %d.0 FMU",
                 backend_name(kind), (unsigned)fmi, backend_name((uint32_t)backend),
                 model->fmi_version);
        return 0;
    }
    if (bits != 8 * sizeof(void *)) {
        snprintf(why, nwhy, "the blob was made on a %u-bit platform, this is a %u-bit one",
                 (unsigned)bits, (unsigned)(8 * sizeof(void *)));
        return 0;
    }
    size_t own = strlen(model->guid);
    if (token > n - FIXED_HEADER) {
        snprintf(why, nwhy, "the blob is %zu bytes, shorter than its own header (truncated?)", n);
        return 0;
    }
    const char *theirs = (const char *)blob + FIXED_HEADER;
    if (token != own || memcmp(theirs, model->guid, own) != 0) {
        int shown = token > 64 ? 64 : (int)token;
        snprintf(why, nwhy, "the blob is a state of another model or build (its token "
                 "\"%.*s\", this FMU's \"%s\")", shown, theirs, model->guid);
        return 0;
    }
    size_t header = FIXED_HEADER + own;
    if (size != (uint64_t)(n - header)) {
        snprintf(why, nwhy, "the blob is %zu bytes, its header says %llu (a header of %zu and "
                 "a payload of %llu): truncated or padded", n,
                 (unsigned long long)(header + size), header, (unsigned long long)size);
        return 0;
    }
    if (fw_fnv1a(blob + header, (size_t)size) != sum) {
        snprintf(why, nwhy, "the blob's payload does not match its checksum (corrupted)");
        return 0;
    }
    *payload = blob + header;
    *payload_size = (size_t)size;
    return 1;
}
