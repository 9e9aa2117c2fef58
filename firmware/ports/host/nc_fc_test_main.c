/* Host tests of the flight-computer runtime (built plain and under ASan/UBSan by the Makefile):
 *   nc_fc_test                    failsafe state machine checks; prints one line per check, exit 0 if all pass
 *   nc_fc_test observe IN OUT     states (16 float32: p, v, q, opponent p, opponent v) -> 24 observations
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "nc_fc.h"
#include "netcatch_params.h"

static int failures;

#define CHECK(cond)                                                                  \
    do {                                                                             \
        if (!(cond)) {                                                               \
            printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond);                   \
            failures++;                                                              \
        }                                                                            \
    } while (0)

static nc_fc_state nc_test_state(void)
{
    nc_fc_state s = {{0.5f, -1.0f, 2.0f}, {1.0f, 0.0f, -0.5f}, {1.0f, 0.0f, 0.0f, 0.0f},
                     {2.0f, 1.0f, 2.5f}, {0.0f, 1.0f, 0.0f}};
    return s;
}

static int nc_output_safe(nc_fc_output out)
{
    const float v[4] = {out.collective_thrust_m_s2, out.body_rate_rad_s[0], out.body_rate_rad_s[1],
                        out.body_rate_rad_s[2]};
    const double lo[4] = {NC_ACTION_THRUST_MASS_NORMALISED_MIN_M_S2, -NC_ACTION_BODY_RATE_MAX_RAD_S_0,
                          -NC_ACTION_BODY_RATE_MAX_RAD_S_1, -NC_ACTION_BODY_RATE_MAX_RAD_S_2};
    const double hi[4] = {NC_ACTION_THRUST_MASS_NORMALISED_MAX_M_S2, NC_ACTION_BODY_RATE_MAX_RAD_S_0,
                          NC_ACTION_BODY_RATE_MAX_RAD_S_1, NC_ACTION_BODY_RATE_MAX_RAD_S_2};
    for (int i = 0; i < 4; i++) {
        if (!isfinite(v[i])) return 0;
        if (out.motors_enabled && (v[i] < lo[i] || v[i] > hi[i])) return 0;
        if (!out.motors_enabled && v[i] != 0.0f) return 0;
    }
    return 1;
}

static void nc_active(nc_fc *fc)
{
    nc_fc_state s = nc_test_state();
    nc_fc_init(fc);
    CHECK(fc->selftest_ok);
    CHECK(nc_fc_input(fc, &s));
    CHECK(nc_fc_arm(fc));
    CHECK(fc->mode == NC_FC_ACTIVE);
}

static void test_active_flies_policy(void)
{
    nc_fc fc;
    nc_active(&fc);
    nc_fc_output out = nc_fc_step(&fc);
    CHECK(out.motors_enabled && nc_output_safe(out));
    CHECK(fc.mode == NC_FC_ACTIVE);
}

static void test_bad_values_fail_safe(void)
{
    const float bad[] = {NAN, INFINITY, -INFINITY, 1e30f, -1e30f};
    for (size_t b = 0; b < sizeof bad / sizeof bad[0]; b++) {
        for (int field = 0; field < 16; field++) {
            nc_fc fc;
            nc_active(&fc);
            nc_fc_state s = nc_test_state();
            ((float *)&s)[field] = bad[b];
            CHECK(!nc_fc_input(&fc, &s));
            nc_fc_output out = nc_fc_step(&fc);
            CHECK(fc.mode == NC_FC_FAILSAFE_LAND);
            CHECK(fc.faults & (NC_FC_FAULT_NON_FINITE_INPUT | NC_FC_FAULT_OUT_OF_RANGE_INPUT));
            CHECK(nc_output_safe(out) && out.motors_enabled);
            CHECK(out.collective_thrust_m_s2 == (float)NC_SIM_GRAVITY_M_S2);
        }
    }
}

static void test_stale_input_then_motors_off_and_rearm(void)
{
    nc_fc fc;
    nc_active(&fc);
    nc_fc_state s = nc_test_state();
    uint32_t steps = 0;
    while (fc.mode == NC_FC_ACTIVE && steps < 100) {
        nc_fc_step(&fc);
        steps++;
    }
    CHECK(steps == NC_FIRMWARE_STALE_INPUT_PERIODS); /* failsafe on the last period of the stale window */
    CHECK(fc.faults & NC_FC_FAULT_STALE_INPUT);
    uint32_t hover_steps = 0;
    while (fc.mode == NC_FC_FAILSAFE_LAND && hover_steps < 100000) {
        CHECK(nc_fc_step(&fc).motors_enabled);
        hover_steps++;
    }
    /* Motors off only after the touchdown expected from the last height (s: z, vz), at the slowest true sink. */
    const double sink = NC_FLIGHT_CONTROLLER_DESCENT_SPEED_M_S - fabs(NC_FLIGHT_CONTROLLER_CLIMB_RATE_ESTIMATE_ERROR_M_S);
    const double vz = s.velocity_m_s[2] > 0.0f ? s.velocity_m_s[2] : 0.0;
    const double fall_s = (s.position_m[2] + vz * vz / (2.0 * NC_FLIGHT_CONTROLLER_LAND_BRAKE_ACCEL_MAX_M_S2)) / sink;
    CHECK((double)(hover_steps + 1) * NC_FIRMWARE_CONTROL_PERIOD_S >= fall_s + NC_FIRMWARE_FAILSAFE_TOUCHDOWN_MARGIN_S);
    CHECK((double)hover_steps * NC_FIRMWARE_CONTROL_PERIOD_S
          < fall_s + NC_FIRMWARE_FAILSAFE_TOUCHDOWN_MARGIN_S + 2 * NC_FIRMWARE_CONTROL_PERIOD_S);
    CHECK(fc.mode == NC_FC_MOTORS_OFF && !nc_fc_step(&fc).motors_enabled);
    /* Fresh input alone does not recover: only an explicit arm. */
    CHECK(nc_fc_input(&fc, &s));
    CHECK(!nc_fc_step(&fc).motors_enabled && fc.mode == NC_FC_MOTORS_OFF);
    CHECK(nc_fc_input(&fc, &s) && nc_fc_arm(&fc));
    CHECK(nc_fc_step(&fc).motors_enabled && fc.mode == NC_FC_ACTIVE && fc.faults == 0);
}

static void test_kill_is_latched(void)
{
    nc_fc fc;
    nc_active(&fc);
    nc_fc_kill(&fc);
    nc_fc_output out = nc_fc_step(&fc);
    CHECK(!out.motors_enabled && nc_output_safe(out));
    nc_fc_state s = nc_test_state();
    CHECK(nc_fc_input(&fc, &s));
    CHECK(!nc_fc_arm(&fc));
    nc_fc_disarm(&fc);
    CHECK(fc.mode == NC_FC_KILLED && !nc_fc_step(&fc).motors_enabled);
}

static void test_arm_needs_fresh_state(void)
{
    nc_fc fc;
    nc_fc_init(&fc);
    CHECK(!nc_fc_arm(&fc)); /* no state yet */
    nc_fc_state s = nc_test_state();
    CHECK(nc_fc_input(&fc, &s));
    for (int i = 0; i < NC_FIRMWARE_STALE_INPUT_PERIODS; i++) nc_fc_step(&fc);
    CHECK(!nc_fc_arm(&fc)); /* stale by now */
    CHECK(nc_fc_input(&fc, &s) && nc_fc_arm(&fc));
}

static int observe_file(const char *in_path, const char *out_path)
{
    FILE *fin = fopen(in_path, "rb"), *fout = fopen(out_path, "wb");
    if (!fin || !fout) {
        fprintf(stderr, "nc_fc_test: cannot open %s or %s\n", in_path, out_path);
        return 1;
    }
    nc_fc_state s;
    float obs[NC_OBS_SIZE];
    while (fread(&s, sizeof s, 1, fin) == 1) {
        nc_fc_observe(&s, obs);
        fwrite(obs, sizeof obs, 1, fout);
    }
    fclose(fin);
    return fclose(fout) != 0;
}

/* In FAILSAFE_LAND a fresh state steers the motors-off time: one high up postpones it, one on the ground (low and
 * slow) turns the motors off at once; one low but still moving does not. */
static void test_failsafe_land_follows_fresh_states(void)
{
    nc_fc fc;
    nc_active(&fc);
    nc_fc_state s = nc_test_state();
    CHECK(nc_fc_input(&fc, &((nc_fc_state){{0, 0, NAN}, {0, 0, 0}, {1, 0, 0, 0}, {0, 0, 0}, {0, 0, 0}})) == 0);
    CHECK(fc.mode == NC_FC_FAILSAFE_LAND);
    uint32_t limit_low = fc.failsafe_limit_periods;
    s.position_m[2] = 4.0f;
    CHECK(nc_fc_input(&fc, &s) && fc.mode == NC_FC_FAILSAFE_LAND && fc.failsafe_limit_periods > limit_low);
    s.position_m[2] = 0.02f;
    CHECK(nc_fc_input(&fc, &s) && fc.mode == NC_FC_FAILSAFE_LAND); /* 0.5 m/s down: not landed yet */
    s.velocity_m_s[0] = s.velocity_m_s[1] = 0.0f;
    s.velocity_m_s[2] = -0.05f;
    CHECK(nc_fc_input(&fc, &s) && fc.mode == NC_FC_MOTORS_OFF && !nc_fc_step(&fc).motors_enabled);
}

int main(int argc, char **argv)
{
    if (argc == 4 && strcmp(argv[1], "observe") == 0) return observe_file(argv[2], argv[3]);
    test_active_flies_policy();
    test_bad_values_fail_safe();
    test_stale_input_then_motors_off_and_rearm();
    test_kill_is_latched();
    test_arm_needs_fresh_state();
    test_failsafe_land_follows_fresh_states();
    printf("nc_fc_test: %s (%d failures)\n", failures ? "FAILED" : "ok", failures);
    return failures != 0;
}
