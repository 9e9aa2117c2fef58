/* libFuzzer target: arbitrary bytes as a stream of CAN frames (id u32 LE, dlc u8, 8 data bytes) into the
 * firmware's codec and runtime, with a control step after every frame. Any crash, sanitizer report, NaN or
 * out-of-box command is a finding (abort), and so is a frame that breaks the link's rules (core/nc_can.h),
 * judged against a model of them written apart from nc_can.c:
 *   - every frame lands in exactly the counter the model expects (unknown id, length, checksum, duplicate,
 *     stale, bad token, accepted), and the baselines follow the model's;
 *   - nothing outside the window acts: the runtime (mode, faults, state) changes only on an accepted frame;
 *   - no ARM or DISARM acts without the token FC_STATUS showed before it (never 0), every accepted request
 *     draws a new non-zero token, and the runtime enters ACTIVE only on such an ARM.
 * The harness aids of nc_can_record.h let the fuzzer reach the armed runtime and replay requests.
 * Built by `make -C firmware fuzz` with clang -fsanitize=fuzzer,address,undefined. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "nc_can.h"
#include "nc_can_record.h"
#include "netcatch_can.h"
#include "netcatch_params.h"

static void nc_fuzz_check(const nc_fc_output *out)
{
    const float v[4] = {out->collective_thrust_m_s2, out->body_rate_rad_s[0], out->body_rate_rad_s[1],
                        out->body_rate_rad_s[2]};
    const double hi[4] = {NC_ACTION_THRUST_MASS_NORMALISED_MAX_M_S2, NC_ACTION_BODY_RATE_MAX_RAD_S_0,
                          NC_ACTION_BODY_RATE_MAX_RAD_S_1, NC_ACTION_BODY_RATE_MAX_RAD_S_2};
    for (int i = 0; i < 4; i++) {
        if (!isfinite(v[i]) || fabs((double)v[i]) > hi[i]) abort();
        if (!out->motors_enabled && v[i] != 0.0f) abort();
    }
    if (out->motors_enabled && v[0] < (float)NC_ACTION_THRUST_MASS_NORMALISED_MIN_M_S2) abort();
}

/* The model reads the frames by hand: the layout it assumes (tests/test_can.py checks the same DBC). */
#if NC_CAN_GS_OWN_POSITION_ID != 0x100 || NC_CAN_GS_CONTROL_ID != 0x105 || NC_CAN_GS_CONTROL_COUNTER_START != 48 \
    || NC_CAN_GS_CONTROL_REQUEST_START != 0 || NC_CAN_GS_CONTROL_REQUEST_LENGTH != 4 \
    || NC_CAN_GS_CONTROL_ARM_TOKEN_START != 4 || NC_CAN_GS_CONTROL_ARM_TOKEN_LENGTH != 12
#error "nc_link_fuzz.c's model assumes GS ids 0x100..0x105, COUNTER at byte 6, REQUEST 0|4, ARM_TOKEN 4|12"
#endif

/* The model: per GS frame id the baseline and the last stale counter (-1: none). */
typedef struct {
    int last[6], stale[6];
} nc_model;

enum { M_UNKNOWN, M_LENGTH, M_CHECKSUM, M_DUPLICATE, M_STALE, M_TOKEN, M_ACCEPTED };

static int nc_model_motors_off(nc_fc_mode mode)
{
    return mode == NC_FC_DISARMED || mode == NC_FC_MOTORS_OFF || mode == NC_FC_KILLED;
}

static int nc_model_frame(nc_model *m, const nc_can_frame *f, nc_fc_mode mode, unsigned token_before)
{
    if (f->id < 0x100u || f->id > 0x105u) return M_UNKNOWN;
    if (f->dlc != 8) return M_LENGTH;
    unsigned sum = (f->id & 0xFFu) + ((f->id >> 8) & 0xFFu);
    for (int i = 0; i < 7; i++) sum += f->data[i];
    if (f->data[7] != (uint8_t)~sum) return M_CHECKSUM;
    int k = (int)(f->id - 0x100u), c = f->data[6];
    if (m->last[k] == c) return M_DUPLICATE;
    int ahead = (c - m->last[k] + 256) % 256;
    if (m->last[k] >= 0 && !(ahead >= 1 && ahead <= NC_CAN_COUNTER_WINDOW)) {
        int may = f->id == 0x105u || nc_model_motors_off(mode);
        if (!(may && m->stale[k] >= 0 && (c - m->stale[k] + 256) % 256 == 1)) {
            m->stale[k] = c;
            return M_STALE;
        }
    }
    m->last[k] = c;
    m->stale[k] = -1;
    unsigned request = f->data[0] & 0x0Fu, echoed = (unsigned)(f->data[0] >> 4) | (unsigned)f->data[1] << 4;
    if (f->id == 0x105u && (request == 1 || request == 2) && (token_before == 0 || echoed != token_before))
        return M_TOKEN;
    return M_ACCEPTED;
}

static void nc_fuzz_rules(const nc_model *m, int expected, const nc_can_frame *f, const nc_can_rx *b,
                          const nc_can_rx *a, const nc_fc *fb, const nc_fc *fa)
{
    const uint32_t *counts[7][2] = {
        {&b->unknown_id, &a->unknown_id}, {&b->bad_length, &a->bad_length},
        {&b->bad_checksum, &a->bad_checksum}, {&b->duplicate_counter, &a->duplicate_counter},
        {&b->stale_counter, &a->stale_counter}, {&b->bad_token, &a->bad_token}, {&b->received, &a->received}};
    for (int i = 0; i < 7; i++)
        if (*counts[i][1] - *counts[i][0] != (uint32_t)(i == expected)) abort();
    for (int k = 0; k < 6; k++)
        if (a->last_counter[k] != m->last[k]) abort();
    int accepted = expected == M_ACCEPTED;
    int changed = fa->mode != fb->mode || fa->faults != fb->faults || fa->have_input != fb->have_input
                  || memcmp(&fa->state, &fb->state, sizeof fa->state) != 0;
    if (changed && !accepted) abort(); /* a dropped frame acted */
    unsigned request = f->data[0] & 0x0Fu, echoed = (unsigned)(f->data[0] >> 4) | (unsigned)f->data[1] << 4;
    int is_request = accepted && f->id == NC_CAN_GS_CONTROL_ID && request >= 1 && request <= 3;
    if (is_request && (request == 1 || request == 2) && (echoed != b->arm_token || b->arm_token == 0)) abort();
    if (is_request && (a->arm_token == b->arm_token || a->arm_token == 0)) abort(); /* the token must move on */
    if (!is_request && a->arm_token != b->arm_token && b->arm_token != 0) abort(); /* only requests move it */
    if (fa->mode == NC_FC_ACTIVE && fb->mode != NC_FC_ACTIVE && !(is_request && request == 1)) abort();
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    /* A fresh runtime per input, copied from one initialised once (the boot self-test costs more than an input). */
    static nc_fc pristine, fc, fc_before;
    static nc_can_rx rx, rx_before;
    static int ready;
    if (!ready) {
        nc_fc_init(&pristine);
        ready = 1;
    }
    fc = pristine;
    nc_can_rx_init(&rx, 0);
    nc_model m;
    for (int k = 0; k < 6; k++) m.last[k] = m.stale[k] = -1;
    uint16_t previous_token = 0; /* the token before the current one: what a replayed request carries */
    for (size_t pos = 0; pos + 13 <= size; pos += 13) {
        nc_can_frame f;
        nc_can_record_frame(data + pos, rx.arm_token, previous_token, &f);
        nc_can_rx_stir(&rx, (uint32_t)pos); /* as a port stirs in arrival times; reproducible here */
        rx_before = rx;
        fc_before = fc;
        int expected = nc_model_frame(&m, &f, fc.mode, rx.arm_token);
        nc_can_receive(&rx, &fc, &f);
        nc_fuzz_rules(&m, expected, &f, &rx_before, &rx, &fc_before, &fc);
        if (rx.arm_token != rx_before.arm_token) previous_token = rx_before.arm_token;
        nc_fc_output out = nc_fc_step(&fc);
        nc_fuzz_check(&out);
    }
    return 0;
}
