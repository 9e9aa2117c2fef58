#include "nc_can.h"

#include <math.h>
#include <string.h>

#include "netcatch_can.h"
#include "netcatch_params.h"

#define NC_SIG(msg, sig) NC_CAN_##msg##_##sig##_START, NC_CAN_##msg##_##sig##_LENGTH, NC_CAN_##msg##_##sig##_SIGNED
#define NC_SCALE(msg, sig) NC_CAN_##msg##_##sig##_SCALE

/* The rule's premises, checked where the DBC and params.toml meet. */
#if NC_CAN_COUNTER_WINDOW < 1 || NC_CAN_COUNTER_WINDOW > 127
#error "CounterWindow (netcatch.dbc) must be in 1..127: ahead and behind must not overlap on an 8-bit counter"
#endif
#if NC_CAN_COUNTER_WINDOW <= NC_FIRMWARE_STALE_INPUT_PERIODS
#error "CounterWindow must exceed firmware.stale_input_periods: a gap that leaves the window must trip the failsafe"
#endif
#if NC_CAN_GS_CONTROL_COUNTER_LENGTH != NC_CAN_GS_OWN_POSITION_COUNTER_LENGTH
#error "every GS frame's COUNTER must have the same width"
#endif
#if NC_CAN_GS_CONTROL_ARM_TOKEN_LENGTH != NC_CAN_FC_STATUS_ARM_TOKEN_LENGTH || NC_CAN_FC_STATUS_ARM_TOKEN_LENGTH > 16
#error "GS_CONTROL echoes FC_STATUS's ARM_TOKEN: the same width, at most 16 bits"
#endif
#define NC_CAN_COUNTER_BITS ((unsigned)NC_CAN_GS_OWN_POSITION_COUNTER_LENGTH)
#define NC_CAN_COUNTER_MASK ((1u << NC_CAN_COUNTER_BITS) - 1u)
#define NC_CAN_TOKEN_MASK ((1u << NC_CAN_FC_STATUS_ARM_TOKEN_LENGTH) - 1u)
#define NC_CAN_REQUEST_ARM 1
#define NC_CAN_REQUEST_DISARM 2
#define NC_CAN_REQUEST_KILL 3

static uint64_t nc_can_word(const uint8_t data[8])
{
    uint64_t w = 0;
    for (int i = 7; i >= 0; i--) w = (w << 8) | data[i];
    return w;
}

int64_t nc_can_get(const uint8_t data[8], int start, int length, int is_signed)
{
    uint64_t mask = length >= 64 ? ~(uint64_t)0 : (((uint64_t)1 << length) - 1);
    uint64_t raw = (nc_can_word(data) >> start) & mask;
    if (is_signed && length < 64 && (raw >> (length - 1)) & 1u) return (int64_t)(raw | ~mask);
    return (int64_t)raw;
}

void nc_can_put(uint8_t data[8], int start, int length, int64_t raw)
{
    uint64_t mask = length >= 64 ? ~(uint64_t)0 : (((uint64_t)1 << length) - 1);
    uint64_t w = nc_can_word(data);
    w = (w & ~(mask << start)) | (((uint64_t)raw & mask) << start);
    for (int i = 0; i < 8; i++) data[i] = (uint8_t)(w >> (8 * i));
}

uint8_t nc_can_checksum(uint32_t id, const uint8_t data[8])
{
    unsigned sum = (id & 0xFFu) + ((id >> 8) & 0xFFu);
    for (int i = 0; i < 7; i++) sum += data[i];
    return (uint8_t)(~sum & 0xFFu);
}

/* Physical value -> raw, rounded half away from zero and saturated to the signal's range. */
static int64_t nc_can_raw(double value, double scale, int length, int is_signed)
{
    double r = value / scale;
    int64_t lo = is_signed ? -((int64_t)1 << (length - 1)) : 0;
    int64_t hi = is_signed ? ((int64_t)1 << (length - 1)) - 1 : ((int64_t)1 << length) - 1;
    if (!(r == r)) return 0;
    if (r <= (double)lo) return lo;
    if (r >= (double)hi) return hi;
    return (int64_t)(r < 0 ? -floor(-r + 0.5) : floor(r + 0.5));
}

/* lowbias32 (C. Wellons): a 32-bit bijection in which every input bit reaches every output bit. The golden-ratio
 * increment keeps a chain off the fixed point 0. */
static uint32_t nc_can_mix(uint32_t x)
{
    x += 0x9E3779B9u;
    x ^= x >> 16;
    x *= 0x7FEB352Du;
    x ^= x >> 15;
    x *= 0x846CA68Bu;
    x ^= x >> 16;
    return x;
}

/* A new token: never 0 (the ground's "none"), never the last one drawn (also across nc_can_rx_new_link). */
static void nc_can_new_token(nc_can_rx *rx)
{
    uint16_t previous = rx->last_token, t = 0;
    for (int i = 0; i < 4 && (t == 0 || t == previous); i++) {
        rx->token_state = nc_can_mix(rx->token_state);
        t = (uint16_t)(rx->token_state & NC_CAN_TOKEN_MASK);
    }
    if (t == 0 || t == previous) t = (uint16_t)(previous % NC_CAN_TOKEN_MASK + 1u); /* bounded; odds < 2^-40 */
    rx->arm_token = rx->last_token = t;
}

void nc_can_rx_init(nc_can_rx *rx, uint32_t seed)
{
    memset(rx, 0, sizeof *rx);
    rx->token_state = nc_can_mix(seed);
    nc_can_rx_new_link(rx);
}

void nc_can_rx_stir(nc_can_rx *rx, uint32_t entropy)
{
    rx->token_state = nc_can_mix(rx->token_state ^ entropy);
}

void nc_can_rx_new_link(nc_can_rx *rx)
{
    rx->pending_mask = 0;
    for (int i = 0; i < 6; i++) rx->last_counter[i] = rx->stale_last[i] = -1;
    rx->arm_token = 0; /* drawn at the new link's first valid frame, after its arrival time was stirred in */
}

uint32_t nc_can_dropped(const nc_can_rx *rx)
{
    return rx->bad_checksum + rx->duplicate_counter + rx->stale_counter + rx->bad_token + rx->unknown_id
           + rx->bad_length;
}

unsigned nc_can_window(unsigned bits)
{
    unsigned half = (1u << (bits - 1u)) - 1u;
    return NC_CAN_COUNTER_WINDOW < half ? (unsigned)NC_CAN_COUNTER_WINDOW : half;
}

nc_can_freshness nc_can_classify(int last, unsigned counter, unsigned bits)
{
    if (last < 0) return NC_CAN_FRESH;
    unsigned d = (counter - (unsigned)last) & ((1u << bits) - 1u);
    if (d == 0) return NC_CAN_DUPLICATE;
    return d <= nc_can_window(bits) ? NC_CAN_FRESH : NC_CAN_STALE;
}

/* The modes in which a state cannot reach the motors (an explicit list: a new mode does not resynchronise). */
static int nc_can_motors_off(const nc_fc *fc)
{
    return fc->mode == NC_FC_DISARMED || fc->mode == NC_FC_MOTORS_OFF || fc->mode == NC_FC_KILLED;
}

/* Every state frame lays out x, y, z as signed 16-bit fields at bits 0, 16, 32 and COUNTER at 48|8
 * (tests/test_can.py checks the DBC keeps that layout). */
static void nc_can_vec3(const uint8_t *d, double scale, float out[3])
{
    for (int i = 0; i < 3; i++) out[i] = (float)((double)nc_can_get(d, 16 * i, 16, 1) * scale);
}

int nc_can_receive(nc_can_rx *rx, nc_fc *fc, const nc_can_frame *f)
{
    /* GS frames are 0x100..0x105; compare unsigned first (any 32-bit id can arrive: found by the fuzzer). */
    if (f->id < NC_CAN_GS_OWN_POSITION_ID || f->id > NC_CAN_GS_CONTROL_ID) {
        rx->unknown_id++;
        return 0;
    }
    int index = (int)(f->id - NC_CAN_GS_OWN_POSITION_ID);
    if (f->dlc != 8) {
        rx->bad_length++;
        return 0;
    }
    if (f->data[7] != nc_can_checksum(f->id, f->data)) {
        rx->bad_checksum++;
        return 0;
    }
    uint8_t counter = (uint8_t)nc_can_get(f->data, NC_SIG(GS_OWN_POSITION, COUNTER));
    nc_can_freshness fresh = nc_can_classify(rx->last_counter[index], counter, NC_CAN_COUNTER_BITS);
    if (fresh == NC_CAN_DUPLICATE) {
        rx->duplicate_counter++;
        return 0;
    }
    if (fresh == NC_CAN_STALE) {
        /* Resynchronise on two stale frames in a row with consecutive counters (a sender that ran on during a
         * gap); one late or replayed frame never moves the baseline. States only while they cannot reach the
         * motors; GS_CONTROL always, so that a kill gets through after any gap. */
        int may = f->id == NC_CAN_GS_CONTROL_ID || nc_can_motors_off(fc);
        int16_t last_stale = rx->stale_last[index];
        int follows = last_stale >= 0 && ((counter - (unsigned)last_stale) & NC_CAN_COUNTER_MASK) == 1u;
        if (!may || !follows) {
            rx->stale_counter++;
            rx->stale_last[index] = counter;
            return 0;
        }
        rx->resyncs++;
    }
    rx->stale_last[index] = -1;
    rx->last_counter[index] = counter;
    uint16_t published = rx->arm_token; /* what FC_STATUS has shown: the only token a request can echo */
    if (published == 0) nc_can_new_token(rx); /* the link's first valid frame */
    const uint8_t *d = f->data;
    if (f->id == NC_CAN_GS_CONTROL_ID) {
        int64_t request = nc_can_get(d, NC_SIG(GS_CONTROL, REQUEST));
        uint16_t token = (uint16_t)nc_can_get(d, NC_SIG(GS_CONTROL, ARM_TOKEN));
        int needs_token = request == NC_CAN_REQUEST_ARM || request == NC_CAN_REQUEST_DISARM;
        if (needs_token && (published == 0 || token != published)) {
            rx->bad_token++; /* not the token FC_STATUS shows: a replayed, repeated or blind request */
            return 0;
        }
        rx->received++;
        if (request == NC_CAN_REQUEST_ARM) nc_fc_arm(fc);
        if (request == NC_CAN_REQUEST_DISARM) nc_fc_disarm(fc);
        if (request == NC_CAN_REQUEST_KILL) nc_fc_kill(fc);
        /* Every request that got this far voids the token, even one the runtime refused (an arm without a fresh
         * state): otherwise that very frame, replayed later, could act. */
        if (request >= NC_CAN_REQUEST_ARM && request <= NC_CAN_REQUEST_KILL) nc_can_new_token(rx);
        return 1;
    }
    rx->received++;
    if (rx->pending_mask && counter != rx->pending_counter) rx->pending_mask = 0; /* a frame set was lost */
    rx->pending_counter = counter;
    nc_fc_state *s = &rx->pending;
    if (f->id == NC_CAN_GS_OWN_POSITION_ID) nc_can_vec3(d, NC_SCALE(GS_OWN_POSITION, PX), s->position_m);
    if (f->id == NC_CAN_GS_OWN_VELOCITY_ID) nc_can_vec3(d, NC_SCALE(GS_OWN_VELOCITY, VX), s->velocity_m_s);
    if (f->id == NC_CAN_GS_OPPONENT_POSITION_ID)
        nc_can_vec3(d, NC_SCALE(GS_OPPONENT_POSITION, PX), s->opponent_position_m);
    if (f->id == NC_CAN_GS_OPPONENT_VELOCITY_ID)
        nc_can_vec3(d, NC_SCALE(GS_OPPONENT_VELOCITY, VX), s->opponent_velocity_m_s);
    if (f->id == NC_CAN_GS_OWN_ATTITUDE_ID) {
        float q[3];
        nc_can_vec3(d, NC_SCALE(GS_OWN_ATTITUDE, QX), q);
        float w2 = 1.0f - (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
        s->quaternion_wxyz[0] = sqrtf(w2 > 0.0f ? w2 : 0.0f);
        for (int i = 0; i < 3; i++) s->quaternion_wxyz[1 + i] = q[i];
    }
    rx->pending_mask |= (uint8_t)(1u << index);
    if (rx->pending_mask == 0x1Fu) {
        rx->pending_mask = 0;
        rx->states_completed++;
        rx->state_counter = counter;
        nc_fc_input(fc, s);
    }
    return 1;
}

void nc_can_command_frame(const nc_fc_output *out, uint8_t counter, nc_can_frame *f)
{
    memset(f, 0, sizeof *f);
    f->id = NC_CAN_FC_COMMAND_ID;
    f->dlc = 8;
    nc_can_put(f->data, NC_CAN_FC_COMMAND_THRUST_START, NC_CAN_FC_COMMAND_THRUST_LENGTH,
               nc_can_raw(out->collective_thrust_m_s2, NC_SCALE(FC_COMMAND, THRUST), NC_CAN_FC_COMMAND_THRUST_LENGTH,
                          NC_CAN_FC_COMMAND_THRUST_SIGNED));
    const int starts[3] = {NC_CAN_FC_COMMAND_WX_START, NC_CAN_FC_COMMAND_WY_START, NC_CAN_FC_COMMAND_WZ_START};
    for (int i = 0; i < 3; i++)
        nc_can_put(f->data, starts[i], NC_CAN_FC_COMMAND_WX_LENGTH,
                   nc_can_raw(out->body_rate_rad_s[i], NC_SCALE(FC_COMMAND, WX), NC_CAN_FC_COMMAND_WX_LENGTH, 1));
    nc_can_put(f->data, NC_CAN_FC_COMMAND_MOTORS_ENABLED_START, 1, out->motors_enabled ? 1 : 0);
    nc_can_put(f->data, NC_CAN_FC_COMMAND_COUNTER_START, NC_CAN_FC_COMMAND_COUNTER_LENGTH, counter);
    f->data[7] = nc_can_checksum(f->id, f->data);
}

void nc_can_status_frame(const nc_fc *fc, const nc_can_rx *rx, uint16_t heartbeat, uint8_t counter, nc_can_frame *f)
{
    memset(f, 0, sizeof *f);
    f->id = NC_CAN_FC_STATUS_ID;
    f->dlc = 8;
    uint32_t dropped = nc_can_dropped(rx);
    nc_can_put(f->data, NC_CAN_FC_STATUS_MODE_START, NC_CAN_FC_STATUS_MODE_LENGTH, fc->mode);
    nc_can_put(f->data, NC_CAN_FC_STATUS_ARM_TOKEN_START, NC_CAN_FC_STATUS_ARM_TOKEN_LENGTH, rx->arm_token);
    nc_can_put(f->data, NC_CAN_FC_STATUS_FAULTS_START, NC_CAN_FC_STATUS_FAULTS_LENGTH, fc->faults & 0xFFu);
    nc_can_put(f->data, NC_CAN_FC_STATUS_SELFTEST_OK_START, 1, fc->selftest_ok ? 1 : 0);
    nc_can_put(f->data, NC_CAN_FC_STATUS_INPUT_COUNTER_START, NC_CAN_FC_STATUS_INPUT_COUNTER_LENGTH,
               rx->state_counter & 0x7Fu);
    nc_can_put(f->data, NC_CAN_FC_STATUS_HEARTBEAT_START, NC_CAN_FC_STATUS_HEARTBEAT_LENGTH, heartbeat);
    nc_can_put(f->data, NC_CAN_FC_STATUS_RX_DROPPED_START, NC_CAN_FC_STATUS_RX_DROPPED_LENGTH,
               dropped > 255 ? 255 : dropped);
    nc_can_put(f->data, NC_CAN_FC_STATUS_COUNTER_START, NC_CAN_FC_STATUS_COUNTER_LENGTH, counter);
    f->data[7] = nc_can_checksum(f->id, f->data);
}
