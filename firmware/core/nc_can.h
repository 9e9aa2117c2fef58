/* The flight computer's side of the CAN link (groundstation/can/netcatch.dbc, via the generated
 * netcatch_can.h): state frames in, control requests in, command and status frames out. Every frame is
 * checked (id, length, checksum, freshness of its rolling counter; ARM and DISARM also the arm token); a bad
 * one is counted and dropped, never acted on. A state reaches the runtime (nc_fc_input) only when all five
 * state frames of one counter value arrived.
 *
 * Freshness, per GS frame id (groundstation/README.md, "The CAN link's threat model"): d = (counter - baseline)
 * mod 256 must be in [1, NC_CAN_COUNTER_WINDOW]; d = 0 is a duplicate, anything else stale; both are counted
 * and dropped and leave the baseline alone. Resynchronisation after a gap: two stale frames in a row with
 * consecutive counters, the second taken as fresh; for GS_CONTROL always (ARM and DISARM are guarded by the
 * token, KILL only stops), for the state frames only while the motors are off (DISARMED, MOTORS_OFF, KILLED):
 * states act in ACTIVE and FAILSAFE_LAND, and a gap that leaves the window (more than W state periods) has
 * already tripped the stale-input failsafe, which ends with the motors off.
 *
 * Arm token: FC_STATUS publishes arm_token; a GS_CONTROL ARM or DISARM acts only when it echoes it (KILL needs
 * none: a stop must not wait for the reverse channel). 0 (none) until the first valid frame of a link
 * (nc_can_rx_init, nc_can_rx_new_link), then drawn there and after every request that passed the checks (arm,
 * disarm, kill, whether or not the runtime then changed mode), never 0 and never the previous one (also across a
 * new link). The generator is a 32-bit hash chain seeded by the port and stirred with each frame's arrival time
 * (nc_can_rx_stir): not secret, only unlike the tokens older logs hold. */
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
    uint32_t received, bad_checksum, duplicate_counter, stale_counter, bad_token, unknown_id, bad_length;
    uint32_t states_completed, resyncs;
    int16_t last_counter[6];  /* per GS frame (state frames and control): the baseline, -1 before the first */
    int16_t stale_last[6];    /* per GS frame: the last stale counter since the baseline moved (-1: none) */
    uint8_t pending_mask;     /* state frames of the pending counter value received so far */
    uint8_t pending_counter;
    uint8_t state_counter;    /* counter value of the last complete state (echoed in FC_STATUS INPUT_COUNTER) */
    uint16_t arm_token;       /* published in FC_STATUS ARM_TOKEN; 0: none drawn on this link yet */
    uint16_t last_token;      /* the last token drawn (a new one never repeats it) */
    uint32_t token_state;     /* the token generator's state */
    nc_fc_state pending;
} nc_can_rx;

typedef enum { NC_CAN_FRESH = 0, NC_CAN_DUPLICATE = 1, NC_CAN_STALE = 2 } nc_can_freshness;

/* seed: whatever the port has that differs between boots (the host's clock and pid; 0 is allowed). */
void nc_can_rx_init(nc_can_rx *rx, uint32_t seed);
/* Mixes entropy (the port's clock at a frame's arrival) into the token generator; the token stays. */
void nc_can_rx_stir(nc_can_rx *rx, uint32_t entropy);
/* A new byte stream (the host's next TCP connection): no half state, counter history or token carries over;
 * the counts do. */
void nc_can_rx_new_link(nc_can_rx *rx);
/* 1 when the frame was valid (and acted on), 0 when it was counted and dropped. */
int nc_can_receive(nc_can_rx *rx, nc_fc *fc, const nc_can_frame *frame);
void nc_can_command_frame(const nc_fc_output *out, uint8_t counter, nc_can_frame *frame);
void nc_can_status_frame(const nc_fc *fc, const nc_can_rx *rx, uint16_t heartbeat, uint8_t counter,
                         nc_can_frame *frame);
uint32_t nc_can_dropped(const nc_can_rx *rx);

/* The freshness rule for a counter of `bits` bits against a baseline (-1: none, fresh): the same function as
 * groundstation/can/frames.py classify. The window is min(NC_CAN_COUNTER_WINDOW, 2^(bits-1) - 1). */
nc_can_freshness nc_can_classify(int last, unsigned counter, unsigned bits);
unsigned nc_can_window(unsigned bits);

/* Little-endian (Intel) signal access, as in the DBC. */
int64_t nc_can_get(const uint8_t data[8], int start, int length, int is_signed);
void nc_can_put(uint8_t data[8], int start, int length, int64_t raw);
uint8_t nc_can_checksum(uint32_t id, const uint8_t data[8]);

#endif
