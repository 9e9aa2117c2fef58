/* python-can's `serial` framing of CAN frames on a byte stream (a UART, or TCP on the host): 0xAA, a 4-byte
 * little-endian timestamp (ms), DLC, a 4-byte little-endian id, DLC data bytes, 0xBB. One parser and one encoder
 * for every port. */
#ifndef NC_LINK_H
#define NC_LINK_H

#include <stdint.h>

#include "nc_can.h"

#define NC_LINK_SOF 0xAAu
#define NC_LINK_EOF 0xBBu
#define NC_LINK_MAX_FRAME 19 /* 1 + 4 + 1 + 4 + 8 + 1 */

/* A sliding window of at most one frame. Bytes before a 0xAA are skipped; a header with DLC > 8 or a frame
 * without its 0xBB is a framing error, and the search resumes one byte after the 0xAA it started from (a real
 * frame inside garbage is still found). */
typedef struct {
    uint8_t buf[NC_LINK_MAX_FRAME];
    uint32_t len;
    uint32_t frames, framing_errors, bytes_skipped;
} nc_link_parser;

/* Appends one byte; returns 1 with *frame filled when it completed a frame. A zeroed parser is ready. */
int nc_link_parser_push(nc_link_parser *p, uint8_t byte, nc_can_frame *frame);
/* The frame's bytes into out; returns their count (11 + DLC). */
uint32_t nc_link_encode(const nc_can_frame *f, uint32_t timestamp_ms, uint8_t out[NC_LINK_MAX_FRAME]);

#endif
