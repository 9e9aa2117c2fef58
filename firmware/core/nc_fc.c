#include "nc_fc.h"

#include <math.h>
#include <string.h>

#include "nc_model.h"
#include "netcatch_params.h"

/* The exported kernel carries its own sizes (an export folder compiles alone): they must be the contract's. */
#if NC_OBS_SIZE != NC_CONTRACT_OBS_SIZE || NC_CMD_SIZE != NC_CONTRACT_CMD_SIZE
#error "the policy export's observation or command size is not netcatch/contracts.py's"
#endif

#if NC_MODEL_ARENA_LARGE
#define NC_FC_ARENA(key) NC_ARENA_LARGE_##key
#else
#define NC_FC_ARENA(key) NC_ARENA_SMALL_##key
#endif

/* Parameters as float32 constants, exactly as JAX rounds a Python float against a float32 array. */
static const float nc_kp = (float)NC_FC_ARENA(POSITION_SCALE_M);
static const float nc_kv = (float)NC_FC_ARENA(VELOCITY_SCALE_M_S);
static const float nc_half_xy = (float)(0.5 * NC_FC_ARENA(SIZE_XY_M));
static const float nc_height = (float)NC_FC_ARENA(HEIGHT_M);
static const float nc_clip = (float)NC_TASK_OBSERVATION_CLIP;

static int nc_finite(float x) { return x == x && x - x == 0.0f; } /* false for NaN and +-Inf */

static float nc_clamp(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

uint32_t nc_fc_check_state(const nc_fc_state *s)
{
    const float *values = (const float *)s;
    for (size_t i = 0; i < sizeof *s / sizeof(float); i++)
        if (!nc_finite(values[i])) return NC_FC_FAULT_NON_FINITE_INPUT;
    const float pos_limit = (float)NC_FIRMWARE_POSITION_LIMIT_M, vel_limit = (float)NC_FIRMWARE_VELOCITY_LIMIT_M_S;
    float p2 = 0.0f, v2 = 0.0f, op2 = 0.0f, ov2 = 0.0f, q2 = 0.0f;
    for (int i = 0; i < 3; i++) {
        p2 += s->position_m[i] * s->position_m[i];
        v2 += s->velocity_m_s[i] * s->velocity_m_s[i];
        op2 += s->opponent_position_m[i] * s->opponent_position_m[i];
        ov2 += s->opponent_velocity_m_s[i] * s->opponent_velocity_m_s[i];
    }
    for (int i = 0; i < 4; i++) q2 += s->quaternion_wxyz[i] * s->quaternion_wxyz[i];
    const float tol = (float)NC_FIRMWARE_QUATERNION_NORM_TOLERANCE;
    /* |q|^2 within [(1 - tol)^2, (1 + tol)^2] <=> | |q| - 1 | <= tol */
    if (p2 > pos_limit * pos_limit || op2 > pos_limit * pos_limit || v2 > vel_limit * vel_limit
        || ov2 > vel_limit * vel_limit || q2 < (1.0f - tol) * (1.0f - tol) || q2 > (1.0f + tol) * (1.0f + tol))
        return NC_FC_FAULT_OUT_OF_RANGE_INPUT;
    return 0;
}

void nc_fc_observe(const nc_fc_state *s, float obs[NC_OBS_SIZE])
{
    const float w = s->quaternion_wxyz[0], x = s->quaternion_wxyz[1], y = s->quaternion_wxyz[2],
                z = s->quaternion_wxyz[3];
    /* R(q) as XLA:CPU evaluates quadrotor.quat_to_rotmat: each a*b + c*d contracted to fmaf(a, b, c*d)
     * (measured: bit-identical on every test state). */
    const float rot[9] = {
        1 - 2 * fmaf(y, y, z * z), 2 * fmaf(x, y, -(w * z)),  2 * fmaf(x, z, w * y),
        2 * fmaf(x, y, w * z),     1 - 2 * fmaf(x, x, z * z), 2 * fmaf(y, z, -(w * x)),
        2 * fmaf(x, z, -(w * y)),  2 * fmaf(y, z, w * x),     1 - 2 * fmaf(x, x, y * y),
    };
    const float *p = s->position_m;
    for (int i = 0; i < 3; i++) obs[i] = s->velocity_m_s[i] / nc_kv;
    for (int i = 0; i < 9; i++) obs[3 + i] = rot[i];
    for (int i = 0; i < 3; i++) obs[12 + i] = (s->opponent_position_m[i] - p[i]) / nc_kp;
    for (int i = 0; i < 3; i++) obs[15 + i] = (s->opponent_velocity_m_s[i] - s->velocity_m_s[i]) / nc_kv;
    const float walls[6] = {nc_half_xy - p[0], p[0] + nc_half_xy, nc_half_xy - p[1], p[1] + nc_half_xy,
                            nc_height - p[2], p[2]};
    for (int i = 0; i < 6; i++) obs[18 + i] = walls[i] / nc_kp;
    for (int i = 0; i < NC_OBS_SIZE; i++) obs[i] = nc_clamp(obs[i], -nc_clip, nc_clip);
}

static nc_fc_output nc_fc_motors_off(void)
{
    nc_fc_output out = {0.0f, {0.0f, 0.0f, 0.0f}, 0};
    return out;
}

static nc_fc_output nc_fc_hover(void)
{
    nc_fc_output out = {(float)NC_SIM_GRAVITY_M_S2, {0.0f, 0.0f, 0.0f}, 1};
    return out;
}

/* Control periods from now until the motors may go off, from the last known state: the height the vehicle still
 * climbs while the board brakes an ascent, sunk at the slowest true rate the board can have, plus the margin. */
static uint32_t nc_fc_landing_periods(const nc_fc_state *s)
{
    const double sink = NC_FLIGHT_CONTROLLER_DESCENT_SPEED_M_S - fabs(NC_FLIGHT_CONTROLLER_CLIMB_RATE_ESTIMATE_ERROR_M_S);
    double z = s->position_m[2] > 0.0f ? s->position_m[2] : 0.0;
    double vz = s->velocity_m_s[2] > 0.0f ? s->velocity_m_s[2] : 0.0;
    z += vz * vz / (2.0 * NC_FLIGHT_CONTROLLER_LAND_BRAKE_ACCEL_MAX_M_S2);
    double seconds = z / sink + NC_FIRMWARE_FAILSAFE_TOUCHDOWN_MARGIN_S;
    return (uint32_t)(seconds / NC_FIRMWARE_CONTROL_PERIOD_S) + 1u;
}

static int nc_fc_landed(const nc_fc_state *s)
{
    float v2 = 0.0f;
    for (int i = 0; i < 3; i++) v2 += s->velocity_m_s[i] * s->velocity_m_s[i];
    const float speed = (float)NC_FIRMWARE_LANDED_SPEED_M_S;
    return s->position_m[2] < (float)NC_FIRMWARE_LANDED_HEIGHT_M && v2 < speed * speed;
}

static void nc_fc_fault(nc_fc *fc, uint32_t fault)
{
    fc->faults |= fault;
    if (fc->mode == NC_FC_ACTIVE) {
        fc->mode = NC_FC_FAILSAFE_LAND;
        fc->failsafe_periods = 0;
        fc->failsafe_limit_periods = nc_fc_landing_periods(&fc->state);
    }
}

void nc_fc_init(nc_fc *fc)
{
    memset(fc, 0, sizeof *fc);
    fc->mode = NC_FC_DISARMED;
    fc->selftest_ok = nc_policy_selftest(NC_POLICY_SELFTEST_MAX_ULP, &fc->selftest_worst) == NC_SELFTEST_OK;
    if (!fc->selftest_ok) fc->faults |= NC_FC_FAULT_SELFTEST;
    if (strcmp(NC_MODEL_PARAMS_FINGERPRINT, NC_PARAMS_FINGERPRINT) != 0) {
        fc->selftest_ok = 0;
        fc->faults |= NC_FC_FAULT_PARAMS_MISMATCH;
    }
    fc->output = nc_fc_motors_off();
}

int nc_fc_input(nc_fc *fc, const nc_fc_state *state)
{
    uint32_t fault = nc_fc_check_state(state);
    if (fault) {
        nc_fc_fault(fc, fault);
        return 0;
    }
    fc->state = *state;
    fc->have_input = 1;
    fc->periods_since_input = 0;
    if (fc->mode == NC_FC_FAILSAFE_LAND) { /* a fresh view of the landing: down already, or a new estimate */
        if (nc_fc_landed(state)) fc->mode = NC_FC_MOTORS_OFF;
        else fc->failsafe_limit_periods = fc->failsafe_periods + nc_fc_landing_periods(state);
    }
    return 1;
}

int nc_fc_arm(nc_fc *fc)
{
    if (fc->mode == NC_FC_KILLED || !fc->selftest_ok || !fc->have_input
        || fc->periods_since_input >= NC_FIRMWARE_STALE_INPUT_PERIODS)
        return 0;
    fc->mode = NC_FC_ACTIVE;
    fc->faults = 0;
    return 1;
}

void nc_fc_disarm(nc_fc *fc)
{
    if (fc->mode != NC_FC_KILLED) fc->mode = NC_FC_DISARMED;
}

void nc_fc_kill(nc_fc *fc)
{
    fc->mode = NC_FC_KILLED;
    fc->faults |= NC_FC_FAULT_KILL;
    fc->output = nc_fc_motors_off();
}

nc_fc_output nc_fc_step(nc_fc *fc)
{
    fc->period++;
    if (fc->periods_since_input < UINT32_MAX) fc->periods_since_input++;
    if (fc->mode == NC_FC_ACTIVE && fc->periods_since_input >= NC_FIRMWARE_STALE_INPUT_PERIODS)
        nc_fc_fault(fc, NC_FC_FAULT_STALE_INPUT);
    nc_fc_output out;
    switch (fc->mode) {
    case NC_FC_ACTIVE: {
        float command[NC_CMD_SIZE];
        nc_fc_observe(&fc->state, fc->obs);
        nc_policy_command(fc->obs, command);
        out.collective_thrust_m_s2 = command[0];
        for (int i = 0; i < 3; i++) out.body_rate_rad_s[i] = command[1 + i];
        out.motors_enabled = 1;
        /* The kernels clip into the box; a non-finite command still cannot pass (defence in depth). */
        int finite = 1;
        for (int i = 0; i < NC_CMD_SIZE; i++) finite &= nc_finite(command[i]);
        if (!finite) {
            nc_fc_fault(fc, NC_FC_FAULT_NON_FINITE_INPUT);
            out = nc_fc_hover();
        }
        break;
    }
    case NC_FC_FAILSAFE_LAND:
        out = nc_fc_hover(); /* the board's land mode flies; this is for a board that ignores the request */
        if (++fc->failsafe_periods >= fc->failsafe_limit_periods) fc->mode = NC_FC_MOTORS_OFF;
        break;
    default: /* DISARMED, MOTORS_OFF, KILLED */
        out = nc_fc_motors_off();
        break;
    }
    fc->output = out;
    return out;
}
