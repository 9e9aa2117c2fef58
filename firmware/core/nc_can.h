/* The flight computer's side of the CAN link (groundstation/can/netcatch.dbc, via the generated
 * netcatch_can.h): state frames in, control requests in, command and status frames out. Every frame is
 * checked (id, length, checksum, rolling counter); a bad one is counted and dropped, never acted on.
 * A state reaches the runtime (nc_fc_input) only when all five state frames of one counter value arrived. */
#ifndef NC_CAN_H
#define NC_CAN_H

#include <stdint.h>

#include "nc_fc.h"

typedef struct {
    uint32_t id;
    uint8_t dlc;
    uint8_t data[8];
} nc_can_frame;

typedef struct {
    uint32_t received, bad_checksum, stale_counter, unknown_id, bad_length, states_completed;
    int16_t last_counter[6];  /* per GS frame (state frames and control), -1 before the first */
    uint8_t pending_mask;     /* state frames of the pending counter value received so far */
    uint8_t pending_counter;
    uint8_t state_counter;    /* counter value of the last complete state (echoed in FC_STATUS INPUT_COUNTER) */
    nc_fc_state pending;
} nc_can_rx;

void nc_can_rx_init(nc_can_rx *rx);
/* 1 when the frame was valid (and acted on), 0 when it was counted and dropped. */
int nc_can_receive(nc_can_rx *rx, nc_fc *fc, const nc_can_frame *frame);
void nc_can_command_frame(const nc_fc_output *out, uint8_t counter, nc_can_frame *frame);
void nc_can_status_frame(const nc_fc *fc, const nc_can_rx *rx, uint16_t heartbeat, uint8_t counter,
                         nc_can_frame *frame);
uint32_t nc_can_dropped(const nc_can_rx *rx);

/* Little-endian (Intel) signal access, as in the DBC. */
int64_t nc_can_get(const uint8_t data[8], int start, int length, int is_signed);
void nc_can_put(uint8_t data[8], int start, int length, int64_t raw);
uint8_t nc_can_checksum(uint32_t id, const uint8_t data[8]);

#endif
