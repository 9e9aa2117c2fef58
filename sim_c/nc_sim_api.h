/* Flat C API of the simulator for bindings (ctypes): arrays of doubles whatever the build's precision. */
#ifndef NC_SIM_API_H
#define NC_SIM_API_H

#define NC_SIM_STATE_SIZE 17 /* p(3) v(3) q(4) w(3) motors(4) */
/* An airframe: [k_f, drag_x, drag_y, drag_z, mass, motor time constant tau, motor-lag decay exp(-dt / tau),
 * rate gain K_w x3 (its board's rate loop)]. The decay comes with tau (netcatch/params.py plant_values), so that
 * the simulator uses the caller's number rather than computing its own. */
#define NC_SIM_PLANT_SIZE 10

/* 1 when built with -DNC_SIM_FLOAT32. */
int nc_sim_is_float32(void);
const char *nc_sim_params_fingerprint(void);
/* init: 17 values (p, v, q, w, motors); commands: n x 4, each issued for inner_steps 1 ms steps (10: one
 * per 10 ms environment step, 1: one per inner step); out: (n + 1) x 17, the initial state then the state
 * after every command. delay_steps < 0: the parameter file's delay.
 * Returns 0, -1 for a delay outside the delay line, -2 when the state became non-finite (rows from
 * then on are NaN: reported, never silently propagated). */
int nc_sim_rollout(const double *init, int delay_steps, const double *commands, int n, int inner_steps, double *out);
/* The nominal airframe's NC_SIM_PLANT_SIZE values. */
void nc_sim_nominal_plant(double out[NC_SIM_PLANT_SIZE]);
/* The same with a given plant of NC_SIM_PLANT_SIZE values (NULL: nominal; -1 for one not finite, not positive
 * where it must be, or with a decay outside (0, 1)). */
int nc_sim_rollout_plant(const double *init, int delay_steps, const double *plant, const double *commands, int n,
                         int inner_steps, double *out);

/* A vehicle for real-time loops (the ground station's airframe and evader): caller-owned memory of
 * nc_sim_vehicle_bytes() bytes. reset: hover, level at spawn [x, y, z, yaw], delay line full of hover, plant as
 * for nc_sim_rollout_plant (-1 on a bad delay or plant). step: inner_steps 1 ms steps with `command` issued at
 * each; out = the 17 values after; -2 once the state is non-finite. */
int nc_sim_vehicle_bytes(void);
int nc_sim_vehicle_reset(void *vehicle, const double spawn[4], int delay_steps, const double *plant);
int nc_sim_vehicle_step(void *vehicle, const double command[4], int inner_steps, double out[NC_SIM_STATE_SIZE]);
/* Set the 17 values (p, v, q, w, motors) of a vehicle; plant and delay line unchanged; -1 when one is not finite. */
int nc_sim_vehicle_load(void *vehicle, const double state[NC_SIM_STATE_SIZE]);
/* inner_steps 1 ms steps in the board's failsafe land mode (nc_land.h: level, sink at the land-mode rate); out and
 * the return value as for nc_sim_vehicle_step. */
int nc_sim_vehicle_step_land(void *vehicle, int inner_steps, double out[NC_SIM_STATE_SIZE]);
/* The board's failsafe land-mode command (nc_land.h) for a state of 17 values: [c, wx, wy, wz] (for a board that
 * has no such mode of its own, e.g. Betaflight: the ground station flies it over the radio). */
void nc_sim_land_command(const double state[NC_SIM_STATE_SIZE], double command[4]);
/* The task's outcome (nc_task.h reasons) of a move from before (pursuer 17 then evader 17 values) to after, with
 * step_count steps taken (timeout at the episode length); the swept net distance in *net_distance_m. */
int nc_sim_judge(int large_arena, const double *before, const double *after, int step_count, double *net_distance_m);

#endif
