/* The 13-byte frame records of the libFuzzer target and of ports/host/nc_can_tool (id u32 LE, dlc u8, 8 data
 * bytes) with their harness aids (groundstation/can/frames.py FUZZ_*): in the dlc byte, bit 7 on a GS_CONTROL
 * frame writes in the current arm token, bit 5 the one before it (a replayed request), and any of bits 7, 6, 5 a
 * valid checksum; the dlc is then the low five bits. */
#ifndef NC_CAN_RECORD_H
#define NC_CAN_RECORD_H

#include <stdint.h>
#include <string.h>

#include "nc_can.h"
#include "netcatch_can.h"

static inline void nc_can_record_frame(const uint8_t rec[13], uint16_t token, uint16_t previous_token,
                                       nc_can_frame *f)
{
    f->id = (uint32_t)rec[0] | (uint32_t)rec[1] << 8 | (uint32_t)rec[2] << 16 | (uint32_t)rec[3] << 24;
    f->dlc = rec[4];
    memcpy(f->data, rec + 5, 8);
    if ((f->dlc & 0xA0u) && f->id == NC_CAN_GS_CONTROL_ID)
        nc_can_put(f->data, NC_CAN_GS_CONTROL_ARM_TOKEN_START, NC_CAN_GS_CONTROL_ARM_TOKEN_LENGTH,
                   (f->dlc & 0x80u) ? token : previous_token);
    if (f->dlc & 0xE0u) {
        f->data[7] = nc_can_checksum(f->id, f->data);
        f->dlc &= 0x1Fu;
    }
}

#endif
