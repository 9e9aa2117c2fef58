#include "nc_sim_api.h"

#include <math.h>
#include <stddef.h>

#include "nc_land.h"
#include "nc_quad.h"
#include "nc_task.h"

int nc_sim_is_float32(void)
{
#ifdef NC_SIM_FLOAT32
    return 1;
#else
    return 0;
#endif
}

const char *nc_sim_params_fingerprint(void) { return NC_PARAMS_FINGERPRINT; }

static int nc_sim_plant(int delay_steps, const double *given, nc_quad_plant *plant);

int nc_sim_rollout(const double *init, int delay_steps, const double *commands, int n, int inner_steps, double *out)
{
    return nc_sim_rollout_plant(init, delay_steps, NULL, commands, n, inner_steps, out);
}

int nc_sim_rollout_plant(const double *init, int delay_steps, const double *given, const double *commands, int n,
                         int inner_steps, double *out)
{
    if (inner_steps < 1) return -1;
    nc_quad_plant plant;
    if (nc_sim_plant(delay_steps, given, &plant) != 0) return -1;
    nc_quad_state s;
    nc_quad_hover_state(&plant, &s);
    nc_quad_load(&s, init);
    nc_quad_store(&s, out);
    int status = 0;
    for (int t = 0; t < n; t++) {
        double *row = out + (long)(t + 1) * NC_SIM_STATE_SIZE;
        if (status) {
            for (int i = 0; i < NC_SIM_STATE_SIZE; i++) row[i] = NAN;
            continue;
        }
        nc_real command[4];
        for (int i = 0; i < 4; i++) command[i] = (nc_real)commands[(long)t * 4 + i];
        for (int step = 0; step < inner_steps; step++) nc_quad_step_inner(&s, command);
        nc_quad_store(&s, row);
        if (!nc_quad_finite(&s)) status = -2;
    }
    return status;
}

void nc_sim_nominal_plant(double out[NC_SIM_PLANT_SIZE])
{
    nc_quad_plant plant;
    nc_quad_nominal_plant(0, &plant);
    out[0] = (double)plant.thrust_coeff_n_per_rad_s2;
    for (int i = 0; i < 3; i++) out[1 + i] = (double)plant.drag_coeff_n_s2_per_m2[i];
    out[4] = (double)plant.mass_kg;
    out[5] = (double)plant.motor_time_constant_s;
    out[6] = (double)plant.motor_lag_decay;
    for (int i = 0; i < 3; i++) out[7 + i] = (double)plant.rate_gain_1_s[i];
}

/* The plant of `given` (NC_SIM_PLANT_SIZE values, NULL: nominal) with delay_steps. */
static int nc_sim_plant(int delay_steps, const double *given, nc_quad_plant *plant)
{
    if (nc_quad_nominal_plant(delay_steps < 0 ? NC_DERIVED_COMMAND_DELAY_STEPS : delay_steps, plant) != 0) return -1;
    if (!given) return 0;
    for (int i = 0; i < NC_SIM_PLANT_SIZE; i++)
        if (!isfinite(given[i])) return -1;
    if (!(given[4] > 0.0 && given[5] > 0.0 && given[6] > 0.0 && given[6] < 1.0 && given[7] > 0.0 && given[8] > 0.0
          && given[9] > 0.0))
        return -1;
    plant->thrust_coeff_n_per_rad_s2 = (nc_real)given[0];
    for (int i = 0; i < 3; i++) plant->drag_coeff_n_s2_per_m2[i] = (nc_real)given[1 + i];
    plant->mass_kg = (nc_real)given[4];
    plant->motor_time_constant_s = (nc_real)given[5];
    plant->motor_lag_decay = (nc_real)given[6];
    for (int i = 0; i < 3; i++) plant->rate_gain_1_s[i] = (nc_real)given[7 + i];
    return 0;
}

int nc_sim_vehicle_bytes(void) { return (int)sizeof(nc_quad_state); }

int nc_sim_vehicle_reset(void *vehicle, const double spawn[4], int delay_steps, const double *plant)
{
    nc_quad_state *s = vehicle;
    nc_quad_plant p;
    if (nc_sim_plant(delay_steps, plant, &p) != 0) return -1;
    nc_quad_hover_state(&p, s);
    for (int i = 0; i < 3; i++) s->position_m[i] = (nc_real)spawn[i];
    s->quaternion_wxyz[0] = (nc_real)cos(0.5 * spawn[3]);
    s->quaternion_wxyz[3] = (nc_real)sin(0.5 * spawn[3]);
    return 0;
}

int nc_sim_vehicle_step(void *vehicle, const double command[4], int inner_steps, double out[NC_SIM_STATE_SIZE])
{
    nc_quad_state *s = vehicle;
    nc_real c[4];
    for (int i = 0; i < 4; i++) c[i] = (nc_real)command[i];
    for (int step = 0; step < inner_steps; step++) nc_quad_step_inner(s, c);
    nc_quad_store(s, out);
    return nc_quad_finite(s) ? 0 : -2;
}

int nc_sim_vehicle_load(void *vehicle, const double state[NC_SIM_STATE_SIZE])
{
    for (int i = 0; i < NC_SIM_STATE_SIZE; i++)
        if (!isfinite(state[i])) return -1;
    nc_quad_load(vehicle, state);
    return 0;
}

int nc_sim_vehicle_step_land(void *vehicle, int inner_steps, double out[NC_SIM_STATE_SIZE])
{
    nc_quad_state *s = vehicle;
    for (int step = 0; step < inner_steps; step++) nc_land_step_inner(s);
    nc_quad_store(s, out);
    return nc_quad_finite(s) ? 0 : -2;
}

void nc_sim_land_command(const double state[NC_SIM_STATE_SIZE], double command[4])
{
    nc_quad_state s;
    nc_quad_plant plant;
    nc_quad_nominal_plant(0, &plant);
    nc_quad_hover_state(&plant, &s);
    nc_quad_load(&s, state);
    nc_real c[4];
    nc_land_command(&s, c);
    for (int i = 0; i < 4; i++) command[i] = (double)c[i];
}

int nc_sim_judge(int large_arena, const double *before, const double *after, int step_count, double *net_distance_m)
{
    static nc_task task;
    nc_quad_state pursuer_before, evader_before;
    nc_quad_plant plant;
    nc_quad_nominal_plant(NC_DERIVED_COMMAND_DELAY_STEPS, &plant);
    nc_quad_state *states[4] = {&pursuer_before, &evader_before, &task.pursuer, &task.evader};
    for (int i = 0; i < 4; i++) {
        nc_quad_hover_state(&plant, states[i]);
        nc_quad_load(states[i], (i < 2 ? before : after) + (i % 2) * NC_SIM_STATE_SIZE);
    }
    task.large_arena = large_arena;
    task.step_count = step_count;
    int reason = nc_task_judge(&task, &pursuer_before, &evader_before);
    if (net_distance_m) *net_distance_m = (double)task.net_distance_m;
    return reason;
}
