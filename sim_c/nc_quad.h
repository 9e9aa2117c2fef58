/* The 1 kHz quadrotor flight model of ../shared/spec/vehicle.md in C11: the same state, inner-step order
 * and clipping as training/quadrotor.py, parameters from the generated header (no number typed twice).
 * Double precision by default; -DNC_SIM_FLOAT32 builds it in float.
 * Conventions: world ENU (z up), body FLU (x = net side), quaternion [w, x, y, z] body -> world, rotors
 * [FR, BL, BR, FL], commands [c, wx, wy, wz] (mass-normalised collective thrust m/s^2, body rates rad/s).
 */
#ifndef NC_QUAD_H
#define NC_QUAD_H

#include "netcatch_params.h"

#ifdef NC_SIM_FLOAT32
typedef float nc_real;
#else
typedef double nc_real;
#endif

#define NC_QUAD_HISTORY NC_DERIVED_MAX_COMMAND_DELAY_STEPS

typedef struct {
    nc_real thrust_coeff_n_per_rad_s2; /* plant k_f (the autopilot keeps the nominal one) */
    nc_real drag_coeff_n_s2_per_m2[3];
    nc_real mass_kg;
    nc_real motor_time_constant_s;
    nc_real motor_lag_decay; /* exp(-dt / tau) */
    int delay_steps;         /* command delay D in inner steps, 0..NC_QUAD_HISTORY */
    nc_real rate_gain_1_s[3]; /* the board's rate loop K_w (params.toml autopilot, or a fitted airframe's) */
} nc_quad_plant;

typedef struct {
    nc_real position_m[3];
    nc_real velocity_m_s[3];
    nc_real quaternion_wxyz[4];
    nc_real body_rate_rad_s[3];
    nc_real motor_speed_rad_s[4];
    nc_real command_history[NC_QUAD_HISTORY][4]; /* last issued commands, oldest first */
    nc_quad_plant plant;
} nc_quad_state;

/* The nominal plant with a command delay of delay_steps (returns -1 outside 0..NC_QUAD_HISTORY). */
int nc_quad_nominal_plant(int delay_steps, nc_quad_plant *plant);
/* Hover at the origin (level, yaw 0, hover motor speed), delay line full of the hover command. */
void nc_quad_hover_state(const nc_quad_plant *plant, nc_quad_state *state);
void nc_quad_clip_command(const nc_real command[4], nc_real clipped[4]);
/* Body-rate autopilot: measured rates and command -> desired motor speeds (the plant's rate gains, the nominal
 * mass, inertia and k_f: the board does not know a randomised plant). */
void nc_quad_autopilot(const nc_quad_plant *plant, const nc_real body_rate_rad_s[3], const nc_real command[4],
                       nc_real motor_des[4]);
/* One 1 ms inner step with a command issued at this step (clipped, through the delay line). */
void nc_quad_step_inner(nc_quad_state *state, const nc_real command[4]);
/* One 1 ms inner step with a command computed on board (the land mode of nc_land.h): applied at once, not
 * through the delay line, which it still enters so that the line stays what the rate loop was given. */
void nc_quad_step_inner_onboard(nc_quad_state *state, const nc_real command[4]);
/* One 1 ms inner step with desired motor speeds [FR, BL, BR, FL] from another flight controller (Betaflight's
 * mixer) in place of the rate autopilot: clipped to [0, speed_max] (a disarmed board stops its motors), the motor
 * lag, forces and integration as in every other step; the delay line is left alone. */
void nc_quad_step_inner_motors(nc_quad_state *state, const nc_real motor_des[4]);
/* One 10 ms environment step: the command issued at each of the inner steps. */
void nc_quad_step(nc_quad_state *state, const nc_real command[4]);
/* R(q) row-major. */
void nc_quad_rotation(const nc_real q[4], nc_real rot[9]);
/* The 17 kinematic values p, v, q, w, motors as doubles (bindings, trajectories). */
void nc_quad_store(const nc_quad_state *state, double out[17]);
/* The inverse: set p, v, q, w, motors from 17 doubles (plant and delay line unchanged). */
void nc_quad_load(nc_quad_state *state, const double in[17]);
/* 1 when every value of the state is finite. */
int nc_quad_finite(const nc_quad_state *state);

#endif
