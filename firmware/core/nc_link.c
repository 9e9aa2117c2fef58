#include "nc_link.h"

#include <string.h>

static void nc_link_drop(nc_link_parser *p, uint32_t n)
{
    memmove(p->buf, p->buf + n, p->len - n);
    p->len -= n;
}

int nc_link_parser_push(nc_link_parser *p, uint8_t byte, nc_can_frame *frame)
{
    p->buf[p->len++] = byte; /* len < NC_LINK_MAX_FRAME on entry: a full window always resolves below */
    for (;;) {
        uint32_t skip = 0;
        while (skip < p->len && p->buf[skip] != NC_LINK_SOF) skip++;
        if (skip) {
            p->bytes_skipped += skip;
            nc_link_drop(p, skip);
        }
        if (p->len < 6) return 0;
        uint8_t dlc = p->buf[5];
        if (dlc > 8) {
            p->framing_errors++;
            nc_link_drop(p, 1);
            continue;
        }
        uint32_t need = 11u + dlc;
        if (p->len < need) return 0;
        if (p->buf[need - 1] != NC_LINK_EOF) {
            p->framing_errors++;
            nc_link_drop(p, 1);
            continue;
        }
        memset(frame, 0, sizeof *frame);
        frame->id = (uint32_t)p->buf[6] | (uint32_t)p->buf[7] << 8 | (uint32_t)p->buf[8] << 16
                    | (uint32_t)p->buf[9] << 24;
        frame->dlc = dlc;
        memcpy(frame->data, p->buf + 10, dlc);
        p->frames++;
        nc_link_drop(p, need);
        return 1;
    }
}

uint32_t nc_link_encode(const nc_can_frame *f, uint32_t timestamp_ms, uint8_t out[NC_LINK_MAX_FRAME])
{
    uint8_t dlc = f->dlc > 8 ? 8 : f->dlc;
    out[0] = NC_LINK_SOF;
    for (int i = 0; i < 4; i++) out[1 + i] = (uint8_t)(timestamp_ms >> (8 * i));
    out[5] = dlc;
    for (int i = 0; i < 4; i++) out[6 + i] = (uint8_t)(f->id >> (8 * i));
    memcpy(out + 10, f->data, dlc);
    out[10 + dlc] = NC_LINK_EOF;
    return 11u + dlc;
}
