/* CRC-32 (IEEE 802.3, reflected, as zlib.crc32) and the float ulp distance: shared by both kernels. */
#include <string.h>

#include "nc_policy.h"

uint32_t nc_crc32(uint32_t crc, const void *data, size_t size)
{
    const uint8_t *p = (const uint8_t *)data;
    crc = ~crc;
    for (size_t i = 0; i < size; i++) {
        crc ^= p[i];
        for (int bit = 0; bit < 8; bit++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

uint32_t nc_crc32_blobs(const nc_blob *blobs, size_t count)
{
    uint32_t crc = 0;
    for (size_t i = 0; i < count; i++) crc = nc_crc32(crc, blobs[i].data, blobs[i].size);
    return crc;
}

/* Distance in units in the last place between two finite floats (ordered integer images). */
uint32_t nc_float_ulp_distance(float a, float b)
{
    int32_t ia, ib;
    memcpy(&ia, &a, sizeof ia);
    memcpy(&ib, &b, sizeof ib);
    int64_t oa = ia < 0 ? (int64_t)INT32_MIN - ia : ia;
    int64_t ob = ib < 0 ? (int64_t)INT32_MIN - ib : ib;
    int64_t d = oa > ob ? oa - ob : ob - oa;
    return d > (int64_t)UINT32_MAX ? UINT32_MAX : (uint32_t)d;
}
