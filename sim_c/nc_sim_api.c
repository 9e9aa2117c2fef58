#include "nc_sim_api.h"

#include <math.h>
#include <stddef.h>

#include "nc_quad.h"

int nc_sim_is_float32(void)
{
#ifdef NC_SIM_FLOAT32
    return 1;
#else
    return 0;
#endif
}

const char *nc_sim_params_fingerprint(void) { return NC_PARAMS_FINGERPRINT; }

int nc_sim_rollout(const double *init, int delay_steps, const double *commands, int n, int inner_steps, double *out)
{
    return nc_sim_rollout_plant(init, delay_steps, NULL, commands, n, inner_steps, out);
}

int nc_sim_rollout_plant(const double *init, int delay_steps, const double *given, const double *commands, int n,
                         int inner_steps, double *out)
{
    if (inner_steps < 1) return -1;
    nc_quad_plant plant;
    if (nc_quad_nominal_plant(delay_steps < 0 ? NC_DERIVED_COMMAND_DELAY_STEPS : delay_steps, &plant) != 0) return -1;
    if (given) {
        if (!(given[4] > 0.0 && given[5] > 0.0)) return -1;
        plant.thrust_coeff_n_per_rad_s2 = (nc_real)given[0];
        for (int i = 0; i < 3; i++) plant.drag_coeff_n_s2_per_m2[i] = (nc_real)given[1 + i];
        plant.mass_kg = (nc_real)given[4];
        plant.motor_time_constant_s = (nc_real)given[5];
        plant.motor_lag_decay = (nc_real)exp(-NC_SIM_DT_INNER_S / given[5]);
    }
    nc_quad_state s;
    nc_quad_hover_state(&plant, &s);
    nc_real *groups[5] = {s.position_m, s.velocity_m_s, s.quaternion_wxyz, s.body_rate_rad_s, s.motor_speed_rad_s};
    const int sizes[5] = {3, 3, 4, 3, 4};
    int k = 0;
    for (int g = 0; g < 5; g++)
        for (int i = 0; i < sizes[g]; i++) groups[g][i] = (nc_real)init[k++];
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
