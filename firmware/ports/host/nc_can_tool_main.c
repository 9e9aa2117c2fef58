/* Host tool for the CAN codec tests:
 *   nc_can_tool receive FRAMES      frames (id u32 LE, dlc u8, 8 data bytes) into a fresh runtime; prints the
 *                                   counters, mode and arm token, then the last state accepted. The dlc byte's
 *                                   harness aids of fuzz/nc_link_fuzz.c: on GS_CONTROL bit 7 writes in the
 *                                   current arm token, bit 5 the one before it (a replayed request); bits 7, 6,
 *                                   5 a valid checksum; dlc = the low five bits (the tests cannot know tokens)
 *   nc_can_tool command T WX WY WZ MOTORS COUNTER   prints the FC_COMMAND frame's 8 bytes in hex
 *   nc_can_tool status MODE FAULTS SELFTEST HEARTBEAT DROPPED INPUT_COUNTER COUNTER TOKEN   the FC_STATUS frame's
 *   nc_can_tool classify BITS       the freshness rule: one line per baseline (-1, 0 .. 2^BITS - 1), one letter
 *                                   per counter (f fresh, d duplicate, s stale)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../../fuzz/nc_can_record.h"
#include "nc_can.h"
#include "netcatch_can.h"

int main(int argc, char **argv)
{
    if (argc == 3 && strcmp(argv[1], "receive") == 0) {
        FILE *fin = fopen(argv[2], "rb");
        if (!fin) {
            fprintf(stderr, "nc_can_tool: cannot open %s\n", argv[2]);
            return 1;
        }
        static nc_fc fc;
        static nc_can_rx rx;
        nc_fc_init(&fc);
        nc_can_rx_init(&rx, 0); /* seeded alike every run: the tests compare runs */
        unsigned char rec[13];
        uint16_t previous_token = 0;
        while (fread(rec, 1, sizeof rec, fin) == sizeof rec) {
            nc_can_frame f;
            nc_can_record_frame(rec, rx.arm_token, previous_token, &f);
            uint16_t token = rx.arm_token;
            nc_can_receive(&rx, &fc, &f);
            if (rx.arm_token != token) previous_token = token;
        }
        fclose(fin);
        printf("received %u bad_checksum %u duplicate_counter %u stale_counter %u bad_token %u unknown_id %u "
               "bad_length %u resyncs %u states %u mode %d token %u\n",
               (unsigned)rx.received, (unsigned)rx.bad_checksum, (unsigned)rx.duplicate_counter,
               (unsigned)rx.stale_counter, (unsigned)rx.bad_token, (unsigned)rx.unknown_id, (unsigned)rx.bad_length,
               (unsigned)rx.resyncs, (unsigned)rx.states_completed, (int)fc.mode, (unsigned)rx.arm_token);
        const float *v = (const float *)&fc.state;
        printf("state");
        for (size_t i = 0; i < sizeof fc.state / sizeof(float); i++) printf(" %.9g", (double)v[i]);
        printf("\n");
        return 0;
    }
    if (argc == 8 && strcmp(argv[1], "command") == 0) {
        nc_fc_output out = {(float)atof(argv[2]), {(float)atof(argv[3]), (float)atof(argv[4]), (float)atof(argv[5])},
                            (uint8_t)atoi(argv[6])};
        nc_can_frame f;
        nc_can_command_frame(&out, (uint8_t)atoi(argv[7]), &f);
        for (int i = 0; i < 8; i++) printf("%02x", f.data[i]);
        printf("\n");
        return 0;
    }
    if (argc == 10 && strcmp(argv[1], "status") == 0) {
        static nc_fc fc;
        static nc_can_rx rx;
        nc_fc_init(&fc);
        nc_can_rx_init(&rx, 0);
        fc.mode = (nc_fc_mode)atoi(argv[2]);
        fc.faults = (uint32_t)atoi(argv[3]);
        fc.selftest_ok = (uint8_t)atoi(argv[4]);
        rx.bad_checksum = (uint32_t)atoi(argv[6]);
        rx.state_counter = (uint8_t)atoi(argv[7]);
        rx.arm_token = (uint16_t)atoi(argv[9]);
        nc_can_frame f;
        nc_can_status_frame(&fc, &rx, (uint16_t)atoi(argv[5]), (uint8_t)atoi(argv[8]), &f);
        for (int i = 0; i < 8; i++) printf("%02x", f.data[i]);
        printf("\n");
        return 0;
    }
    if (argc == 3 && strcmp(argv[1], "classify") == 0) {
        int bits = atoi(argv[2]);
        if (bits < 1 || bits > 8) {
            fprintf(stderr, "nc_can_tool: classify BITS: 1..8, not '%s'\n", argv[2]);
            return 2;
        }
        for (int last = -1; last < (1 << bits); last++) {
            for (unsigned c = 0; c < (1u << bits); c++) putchar("fds"[nc_can_classify(last, c, (unsigned)bits)]);
            putchar('\n');
        }
        return 0;
    }
    fprintf(stderr, "usage: %s receive FRAMES | command T WX WY WZ MOTORS COUNTER | "
            "status MODE FAULTS SELFTEST HEARTBEAT DROPPED INPUT_COUNTER COUNTER TOKEN | classify BITS\n", argv[0]);
    return 2;
}
