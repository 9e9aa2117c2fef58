/* Flat C API of the simulator for bindings (ctypes): arrays of doubles whatever the build's precision. */
#ifndef NC_SIM_API_H
#define NC_SIM_API_H

#define NC_SIM_STATE_SIZE 17 /* p(3) v(3) q(4) w(3) motors(4) */

/* 1 when built with -DNC_SIM_FLOAT32. */
int nc_sim_is_float32(void);
const char *nc_sim_params_fingerprint(void);
/* init: 17 values (p, v, q, w, motors); commands: n x 4, each issued for inner_steps 1 ms steps (10: one
 * per 10 ms environment step, 1: one per inner step); out: (n + 1) x 17, the initial state then the state
 * after every command. delay_steps < 0: the parameter file's delay.
 * Returns 0, -1 for a delay outside the delay line, -2 when the state became non-finite (rows from
 * then on are NaN: reported, never silently propagated). */
int nc_sim_rollout(const double *init, int delay_steps, const double *commands, int n, int inner_steps, double *out);
/* The same with a given plant: [k_f, drag_x, drag_y, drag_z, mass, motor time constant] (NULL: nominal). */
int nc_sim_rollout_plant(const double *init, int delay_steps, const double *plant, const double *commands, int n,
                         int inner_steps, double *out);

#endif
