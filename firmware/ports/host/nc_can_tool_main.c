/* Host tool for the CAN codec tests:
 *   nc_can_tool receive FRAMES      frames (id u32 LE, dlc u8, 8 data bytes) into a fresh runtime; prints the
 *                                   counters and the last state accepted
 *   nc_can_tool command T WX WY WZ MOTORS COUNTER   prints the FC_COMMAND frame's 8 bytes in hex
 *   nc_can_tool status MODE FAULTS SELFTEST HEARTBEAT DROPPED INPUT_COUNTER COUNTER   the FC_STATUS frame's
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "nc_can.h"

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
        nc_can_rx_init(&rx);
        unsigned char rec[13];
        while (fread(rec, 1, sizeof rec, fin) == sizeof rec) {
            nc_can_frame f;
            f.id = (uint32_t)rec[0] | (uint32_t)rec[1] << 8 | (uint32_t)rec[2] << 16 | (uint32_t)rec[3] << 24;
            f.dlc = rec[4];
            memcpy(f.data, rec + 5, 8);
            nc_can_receive(&rx, &fc, &f);
        }
        fclose(fin);
        printf("received %u bad_checksum %u stale_counter %u unknown_id %u bad_length %u states %u mode %d\n",
               (unsigned)rx.received, (unsigned)rx.bad_checksum, (unsigned)rx.stale_counter, (unsigned)rx.unknown_id,
               (unsigned)rx.bad_length, (unsigned)rx.states_completed, (int)fc.mode);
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
    if (argc == 9 && strcmp(argv[1], "status") == 0) {
        static nc_fc fc;
        static nc_can_rx rx;
        nc_fc_init(&fc);
        nc_can_rx_init(&rx);
        fc.mode = (nc_fc_mode)atoi(argv[2]);
        fc.faults = (uint32_t)atoi(argv[3]);
        fc.selftest_ok = (uint8_t)atoi(argv[4]);
        rx.bad_checksum = (uint32_t)atoi(argv[6]);
        rx.state_counter = (uint8_t)atoi(argv[7]);
        nc_can_frame f;
        nc_can_status_frame(&fc, &rx, (uint16_t)atoi(argv[5]), (uint8_t)atoi(argv[8]), &f);
        for (int i = 0; i < 8; i++) printf("%02x", f.data[i]);
        printf("\n");
        return 0;
    }
    fprintf(stderr, "usage: %s receive FRAMES | command T WX WY WZ MOTORS COUNTER | "
            "status MODE FAULTS SELFTEST HEARTBEAT DROPPED INPUT_COUNTER COUNTER\n", argv[0]);
    return 2;
}
