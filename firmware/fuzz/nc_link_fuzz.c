/* libFuzzer target: arbitrary bytes as a stream of CAN frames (id u32 LE, dlc u8, 8 data bytes) into the
 * firmware's codec and runtime, with a control step after every frame. Any crash, sanitizer report, NaN or
 * out-of-box command is a finding (abort). Built by `make -C firmware fuzz` with clang -fsanitize=fuzzer,
 * address,undefined. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "nc_can.h"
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

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    /* A fresh runtime per input, copied from one initialised once (the boot self-test costs more than an input). */
    static nc_fc pristine, fc;
    static nc_can_rx rx;
    static int ready;
    if (!ready) {
        nc_fc_init(&pristine);
        ready = 1;
    }
    fc = pristine;
    nc_can_rx_init(&rx);
    for (size_t pos = 0; pos + 13 <= size; pos += 13) {
        nc_can_frame f;
        f.id = (uint32_t)data[pos] | (uint32_t)data[pos + 1] << 8 | (uint32_t)data[pos + 2] << 16
               | (uint32_t)data[pos + 3] << 24;
        f.dlc = data[pos + 4];
        memcpy(f.data, data + pos + 5, 8);
        nc_can_receive(&rx, &fc, &f);
        nc_fc_output out = nc_fc_step(&fc);
        nc_fuzz_check(&out);
    }
    return 0;
}
