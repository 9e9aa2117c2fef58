#include "nc_quad.h"

#include <math.h>
#include <string.h>

#ifdef NC_SIM_FLOAT32
#define R(x) ((float)(x))
#define SQRT sqrtf
#define COS cosf
#define SIN sinf
#define FABS fabsf
#else
#define R(x) ((double)(x))
#define SQRT sqrt
#define COS cos
#define SIN sin
#define FABS fabs
#endif

/* Below this rotation angle per step the quaternion exponential uses its Taylor series (as in JAX). */
#define NC_SMALL_ANGLE_RAD 1e-4

static const nc_real nc_inertia[3] = {R(NC_VEHICLE_INERTIA_DIAG_KG_M2_0), R(NC_VEHICLE_INERTIA_DIAG_KG_M2_1),
                                      R(NC_VEHICLE_INERTIA_DIAG_KG_M2_2)};
static const nc_real nc_mixer_inverse[4][4] = {
    {R(NC_DERIVED_MIXER_INVERSE_0_0), R(NC_DERIVED_MIXER_INVERSE_0_1), R(NC_DERIVED_MIXER_INVERSE_0_2),
     R(NC_DERIVED_MIXER_INVERSE_0_3)},
    {R(NC_DERIVED_MIXER_INVERSE_1_0), R(NC_DERIVED_MIXER_INVERSE_1_1), R(NC_DERIVED_MIXER_INVERSE_1_2),
     R(NC_DERIVED_MIXER_INVERSE_1_3)},
    {R(NC_DERIVED_MIXER_INVERSE_2_0), R(NC_DERIVED_MIXER_INVERSE_2_1), R(NC_DERIVED_MIXER_INVERSE_2_2),
     R(NC_DERIVED_MIXER_INVERSE_2_3)},
    {R(NC_DERIVED_MIXER_INVERSE_3_0), R(NC_DERIVED_MIXER_INVERSE_3_1), R(NC_DERIVED_MIXER_INVERSE_3_2),
     R(NC_DERIVED_MIXER_INVERSE_3_3)},
};
static const nc_real nc_low[4] = {R(NC_ACTION_THRUST_MASS_NORMALISED_MIN_M_S2), -R(NC_ACTION_BODY_RATE_MAX_RAD_S_0),
                                  -R(NC_ACTION_BODY_RATE_MAX_RAD_S_1), -R(NC_ACTION_BODY_RATE_MAX_RAD_S_2)};
static const nc_real nc_high[4] = {R(NC_ACTION_THRUST_MASS_NORMALISED_MAX_M_S2), R(NC_ACTION_BODY_RATE_MAX_RAD_S_0),
                                   R(NC_ACTION_BODY_RATE_MAX_RAD_S_1), R(NC_ACTION_BODY_RATE_MAX_RAD_S_2)};

static nc_real nc_clip(nc_real x, nc_real lo, nc_real hi) { return x < lo ? lo : (x > hi ? hi : x); }

static void nc_cross(const nc_real a[3], const nc_real b[3], nc_real out[3])
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

int nc_quad_nominal_plant(int delay_steps, nc_quad_plant *plant)
{
    if (delay_steps < 0 || delay_steps > NC_QUAD_HISTORY) return -1;
    /* Drag and motor-lag decay from the header, as netcatch/params.py derives them (the nominal values its
     * plant_values scales for the JAX model and the ground station), rather than recomputed here. */
    plant->thrust_coeff_n_per_rad_s2 = R(NC_VEHICLE_THRUST_COEFF_N_PER_RAD_S2);
    plant->drag_coeff_n_s2_per_m2[0] = R(NC_DERIVED_DRAG_COEFF_N_S2_PER_M2_0);
    plant->drag_coeff_n_s2_per_m2[1] = R(NC_DERIVED_DRAG_COEFF_N_S2_PER_M2_1);
    plant->drag_coeff_n_s2_per_m2[2] = R(NC_DERIVED_DRAG_COEFF_N_S2_PER_M2_2);
    plant->mass_kg = R(NC_VEHICLE_MASS_KG);
    plant->motor_time_constant_s = R(NC_MOTOR_TIME_CONSTANT_S);
    plant->motor_lag_decay = R(NC_DERIVED_MOTOR_LAG_DECAY);
    plant->delay_steps = delay_steps;
    plant->rate_gain_1_s[0] = R(NC_AUTOPILOT_RATE_GAIN_1_S_0);
    plant->rate_gain_1_s[1] = R(NC_AUTOPILOT_RATE_GAIN_1_S_1);
    plant->rate_gain_1_s[2] = R(NC_AUTOPILOT_RATE_GAIN_1_S_2);
    return 0;
}

void nc_quad_hover_state(const nc_quad_plant *plant, nc_quad_state *s)
{
    memset(s, 0, sizeof *s);
    s->quaternion_wxyz[0] = R(1.0);
    for (int i = 0; i < 4; i++) s->motor_speed_rad_s[i] = R(NC_DERIVED_HOVER_MOTOR_SPEED_RAD_S);
    for (int k = 0; k < NC_QUAD_HISTORY; k++) s->command_history[k][0] = R(NC_SIM_GRAVITY_M_S2);
    s->plant = *plant;
}

void nc_quad_clip_command(const nc_real command[4], nc_real clipped[4])
{
    for (int i = 0; i < 4; i++) clipped[i] = nc_clip(command[i], nc_low[i], nc_high[i]);
}

void nc_quad_rotation(const nc_real q[4], nc_real rot[9])
{
    const nc_real w = q[0], x = q[1], y = q[2], z = q[3];
    rot[0] = 1 - 2 * (y * y + z * z);
    rot[1] = 2 * (x * y - w * z);
    rot[2] = 2 * (x * z + w * y);
    rot[3] = 2 * (x * y + w * z);
    rot[4] = 1 - 2 * (x * x + z * z);
    rot[5] = 2 * (y * z - w * x);
    rot[6] = 2 * (x * z - w * y);
    rot[7] = 2 * (y * z + w * x);
    rot[8] = 1 - 2 * (x * x + y * y);
}

void nc_quad_autopilot(const nc_quad_plant *plant, const nc_real w[3], const nc_real command[4], nc_real motor_des[4])
{
    nc_real iw[3] = {nc_inertia[0] * w[0], nc_inertia[1] * w[1], nc_inertia[2] * w[2]}, gyro[3];
    nc_cross(w, iw, gyro);
    nc_real wrench[4] = {R(NC_VEHICLE_MASS_KG) * command[0], 0, 0, 0};
    for (int i = 0; i < 3; i++) wrench[1 + i] = nc_inertia[i] * plant->rate_gain_1_s[i] * (command[1 + i] - w[i]) + gyro[i];
    for (int r = 0; r < 4; r++) {
        nc_real thrust = 0;
        for (int j = 0; j < 4; j++) thrust += nc_mixer_inverse[r][j] * wrench[j];
        thrust = nc_clip(thrust, R(NC_DERIVED_THRUST_MIN_PER_ROTOR_N), R(NC_MOTOR_THRUST_MAX_PER_ROTOR_N));
        motor_des[r] = nc_clip(SQRT(thrust / R(NC_VEHICLE_THRUST_COEFF_N_PER_RAD_S2)), R(NC_MOTOR_SPEED_MIN_RAD_S),
                               R(NC_MOTOR_SPEED_MAX_RAD_S));
    }
}

/* q * Exp(rotvec), renormalised (as training/quadrotor.py _quat_multiply_exp). */
static void nc_quat_multiply_exp(nc_real q[4], const nc_real rv[3])
{
    nc_real theta_sq = rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2];
    int small = theta_sq < R(NC_SMALL_ANGLE_RAD * NC_SMALL_ANGLE_RAD);
    nc_real theta = SQRT(small ? R(1.0) : theta_sq);
    nc_real half = R(0.5) * theta;
    nc_real dw = small ? R(1.0) - theta_sq / R(8.0) : COS(half);
    nc_real s = small ? R(0.5) - theta_sq / R(48.0) : SIN(half) / theta;
    nc_real dx = rv[0] * s, dy = rv[1] * s, dz = rv[2] * s;
    nc_real w = q[0], x = q[1], y = q[2], z = q[3];
    nc_real out[4] = {w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
                      w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw};
    nc_real inv_norm = R(1.0) / SQRT(out[0] * out[0] + out[1] * out[1] + out[2] * out[2] + out[3] * out[3]);
    for (int i = 0; i < 4; i++) q[i] = out[i] * inv_norm;
}

/* One 1 ms physics step towards desired motor speeds; all right-hand sides from the step's start. The motor
 * speeds stay within [speed_min, speed_max] (the rate autopilot's idle, or 0 where the board may stop them). */
static void nc_quad_dynamics(nc_quad_state *s, const nc_real motor_des[4], nc_real speed_min)
{
    const nc_quad_plant *plant = &s->plant;
    const nc_real dt = R(NC_SIM_DT_INNER_S), arm = R(NC_VEHICLE_ARM_LENGTH_M), kappa = R(NC_VEHICLE_YAW_MOMENT_COEFF_M);
    const nc_real *w = s->body_rate_rad_s, *motor = s->motor_speed_rad_s, *vel = s->velocity_m_s;
    nc_real f[4], motor_accel[4];
    nc_real inv_tau = R(1.0) / plant->motor_time_constant_s;
    for (int i = 0; i < 4; i++) {
        f[i] = plant->thrust_coeff_n_per_rad_s2 * motor[i] * motor[i];
        motor_accel[i] = (motor_des[i] - motor[i]) * inv_tau;
    }
    /* (pair) - (pair), as in JAX: equal rotor speeds give exactly zero torque. */
    nc_real torque[3] = {
        arm * ((f[1] + f[3]) - (f[0] + f[2])),
        arm * ((f[1] + f[2]) - (f[0] + f[3])),
        kappa * ((f[2] + f[3]) - (f[0] + f[1]))
            + R(NC_VEHICLE_ROTOR_INERTIA_KG_M2) * ((motor_accel[2] + motor_accel[3]) - (motor_accel[0] + motor_accel[1])),
    };
    nc_real rot[9];
    nc_quad_rotation(s->quaternion_wxyz, rot);
    nc_real vb[3], drag[3];
    for (int i = 0; i < 3; i++) {
        vb[i] = rot[0 * 3 + i] * vel[0] + rot[1 * 3 + i] * vel[1] + rot[2 * 3 + i] * vel[2]; /* R^T v */
        drag[i] = -plant->drag_coeff_n_s2_per_m2[i] * vb[i] * FABS(vb[i]);
    }
    nc_real force_body[3] = {drag[0], drag[1], drag[2] + (f[0] + f[1] + f[2] + f[3])};
    nc_real inv_mass = R(1.0) / plant->mass_kg, accel[3];
    for (int i = 0; i < 3; i++)
        accel[i] = (rot[i * 3 + 0] * force_body[0] + rot[i * 3 + 1] * force_body[1] + rot[i * 3 + 2] * force_body[2])
                   * inv_mass;
    accel[2] = accel[2] - R(NC_SIM_GRAVITY_M_S2);
    nc_real iw[3] = {nc_inertia[0] * w[0], nc_inertia[1] * w[1], nc_inertia[2] * w[2]}, gyro[3], rate_dot[3];
    nc_cross(w, iw, gyro);
    for (int i = 0; i < 3; i++) rate_dot[i] = (torque[i] - gyro[i]) / nc_inertia[i];

    nc_real rotvec[3] = {dt * w[0], dt * w[1], dt * w[2]};
    for (int i = 0; i < 3; i++) {
        s->position_m[i] = s->position_m[i] + dt * vel[i];
        s->velocity_m_s[i] = vel[i] + dt * accel[i];
    }
    nc_quat_multiply_exp(s->quaternion_wxyz, rotvec);
    for (int i = 0; i < 3; i++) s->body_rate_rad_s[i] = w[i] + dt * rate_dot[i];
    for (int i = 0; i < 4; i++)
        s->motor_speed_rad_s[i] = nc_clip(motor_des[i] + (motor[i] - motor_des[i]) * plant->motor_lag_decay,
                                          speed_min, R(NC_MOTOR_SPEED_MAX_RAD_S));
}

/* The rate autopilot's step with the applied (delayed) command. */
static void nc_quad_physics(nc_quad_state *s, const nc_real command[4])
{
    nc_real motor_des[4];
    nc_quad_autopilot(&s->plant, s->body_rate_rad_s, command, motor_des);
    nc_quad_dynamics(s, motor_des, R(NC_MOTOR_SPEED_MIN_RAD_S));
}

void nc_quad_step_inner_motors(nc_quad_state *s, const nc_real motor_des[4])
{
    nc_real clipped[4];
    for (int i = 0; i < 4; i++) clipped[i] = nc_clip(motor_des[i], R(0.0), R(NC_MOTOR_SPEED_MAX_RAD_S));
    nc_quad_dynamics(s, clipped, R(0.0));
}

/* Push an issued command into the delay line; the applied one was issued D inner steps earlier. */
static void nc_quad_delay(nc_quad_state *s, const nc_real issued[4], nc_real applied[4])
{
    memmove(s->command_history[0], s->command_history[1], sizeof s->command_history[0] * (NC_QUAD_HISTORY - 1));
    memcpy(s->command_history[NC_QUAD_HISTORY - 1], issued, sizeof s->command_history[0]);
    memcpy(applied, s->command_history[NC_QUAD_HISTORY - 1 - s->plant.delay_steps], sizeof s->command_history[0]);
}

void nc_quad_step_inner(nc_quad_state *s, const nc_real command[4])
{
    nc_real clipped[4], applied[4];
    nc_quad_clip_command(command, clipped);
    nc_quad_delay(s, clipped, applied);
    nc_quad_physics(s, applied);
}

void nc_quad_step_inner_onboard(nc_quad_state *s, const nc_real command[4])
{
    nc_real clipped[4], delayed[4];
    nc_quad_clip_command(command, clipped);
    nc_quad_delay(s, clipped, delayed);
    nc_quad_physics(s, clipped);
}

void nc_quad_step(nc_quad_state *s, const nc_real command[4])
{
    for (int k = 0; k < NC_SIM_INNER_STEPS_PER_ENV_STEP; k++) nc_quad_step_inner(s, command);
}

void nc_quad_store(const nc_quad_state *s, double out[17])
{
    const nc_real *groups[5] = {s->position_m, s->velocity_m_s, s->quaternion_wxyz, s->body_rate_rad_s,
                                s->motor_speed_rad_s};
    const int sizes[5] = {3, 3, 4, 3, 4};
    int k = 0;
    for (int g = 0; g < 5; g++)
        for (int i = 0; i < sizes[g]; i++) out[k++] = (double)groups[g][i];
}

void nc_quad_load(nc_quad_state *s, const double in[17])
{
    nc_real *groups[5] = {s->position_m, s->velocity_m_s, s->quaternion_wxyz, s->body_rate_rad_s, s->motor_speed_rad_s};
    const int sizes[5] = {3, 3, 4, 3, 4};
    int k = 0;
    for (int g = 0; g < 5; g++)
        for (int i = 0; i < sizes[g]; i++) groups[g][i] = (nc_real)in[k++];
}

int nc_quad_finite(const nc_quad_state *s)
{
    double values[17];
    nc_quad_store(s, values);
    for (int i = 0; i < 17; i++)
        if (!isfinite(values[i])) return 0;
    return 1;
}
