#include "nc_sil.h"

#include <string.h>

#include "nc_control.h"
#include "nc_task.h"

#ifdef NC_SIL_WITH_FIRMWARE
#include "nc_fc.h"
#endif

#ifdef NC_SIL_WITH_EVADER
void nc_evader_command(const float obs[24], float command[4]);
#endif

int nc_sil_has_evader(void)
{
#ifdef NC_SIL_WITH_EVADER
    return 1;
#else
    return 0;
#endif
}

int nc_sil_has_firmware(void)
{
#ifdef NC_SIL_WITH_FIRMWARE
    return 1;
#else
    return 0;
#endif
}

const char *nc_sil_policy_fingerprint(void)
{
#ifdef NC_SIL_WITH_FIRMWARE
    return nc_policy_fingerprint();
#else
    return "";
#endif
}

#ifdef NC_SIL_WITH_FIRMWARE
static void nc_sil_fc_state(const nc_task *t, nc_fc_state *s)
{
    for (int i = 0; i < 3; i++) {
        s->position_m[i] = (float)t->pursuer.position_m[i];
        s->velocity_m_s[i] = (float)t->pursuer.velocity_m_s[i];
        s->opponent_position_m[i] = (float)t->evader.position_m[i];
        s->opponent_velocity_m_s[i] = (float)t->evader.velocity_m_s[i];
    }
    for (int i = 0; i < 4; i++) s->quaternion_wxyz[i] = (float)t->pursuer.quaternion_wxyz[i];
}
#endif

int nc_sil_episode(int large, int pursuer_kind, int evader_kind, const double *spawn, int delay_steps,
                   double *trajectory, int *steps)
{
    if (evader_kind != NC_HEURISTIC_HOVER && evader_kind != NC_HEURISTIC_APF
        && !(evader_kind == NC_SIL_EXPORTED_EVADER && nc_sil_has_evader()))
        return -1;
    if (pursuer_kind != NC_HEURISTIC_PP && pursuer_kind != NC_HEURISTIC_FRPN
        && !(pursuer_kind == NC_SIL_FIRMWARE && nc_sil_has_firmware()))
        return -1;
    double sp[2][4];
    memcpy(sp, spawn, sizeof sp);
    static nc_task task;
    if (nc_task_reset(&task, large, (const double(*)[4])sp, delay_steps) != 0) return -1;
    const nc_real evader_spawn[4] = {(nc_real)sp[1][0], (nc_real)sp[1][1], (nc_real)sp[1][2], (nc_real)sp[1][3]};
#ifdef NC_SIL_WITH_FIRMWARE
    static nc_fc fc;
    nc_fc_init(&fc);
#endif
    if (trajectory) {
        memset(trajectory, 0, sizeof(double) * NC_SIL_TRAJECTORY_COLUMNS);
        nc_quad_store(&task.pursuer, trajectory);
        nc_quad_store(&task.evader, trajectory + 17);
    }
    int reason = 0;
    while (reason == 0) {
        nc_real obs_p[24], obs_e[24], cmd_p[4], cmd_e[4];
        nc_observe(large, &task.evader, &task.pursuer, obs_e);
        if (evader_kind == NC_SIL_EXPORTED_EVADER) {
#ifdef NC_SIL_WITH_EVADER
            float obs_f[24], cmd_f[4];
            for (int i = 0; i < 24; i++) obs_f[i] = (float)obs_e[i];
            nc_evader_command(obs_f, cmd_f);
            for (int i = 0; i < 4; i++) cmd_e[i] = cmd_f[i];
#endif
        } else {
            nc_heuristic_command((nc_heuristic)evader_kind, large, obs_e, evader_spawn, cmd_e);
        }
        if (pursuer_kind == NC_SIL_FIRMWARE) {
#ifdef NC_SIL_WITH_FIRMWARE
            nc_fc_state s;
            nc_sil_fc_state(&task, &s);
            nc_fc_input(&fc, &s);
            if (task.step_count == 0) nc_fc_arm(&fc);
            nc_fc_output out = nc_fc_step(&fc);
            cmd_p[0] = out.collective_thrust_m_s2;
            for (int i = 0; i < 3; i++) cmd_p[1 + i] = out.body_rate_rad_s[i];
#endif
        } else {
            nc_observe(large, &task.pursuer, &task.evader, obs_p);
            nc_heuristic_command((nc_heuristic)pursuer_kind, large, obs_p, evader_spawn, cmd_p);
        }
        if (trajectory) {
            double *row = trajectory + (long)task.step_count * NC_SIL_TRAJECTORY_COLUMNS;
            for (int i = 0; i < 4; i++) {
                row[34 + i] = (double)cmd_p[i];
                row[38 + i] = (double)cmd_e[i];
            }
        }
        reason = nc_task_step(&task, cmd_p, cmd_e);
        if (trajectory) {
            double *row = trajectory + (long)task.step_count * NC_SIL_TRAJECTORY_COLUMNS;
            memset(row, 0, sizeof(double) * NC_SIL_TRAJECTORY_COLUMNS);
            nc_quad_store(&task.pursuer, row);
            nc_quad_store(&task.evader, row + 17);
        }
    }
    if (steps) *steps = task.step_count;
    return reason;
}

int nc_sil_evader_command(int large, int evader_kind, const double evader[17], const double pursuer[17],
                          const double spawn[4], double command[4])
{
    if (evader_kind != NC_HEURISTIC_HOVER && evader_kind != NC_HEURISTIC_APF
        && !(evader_kind == NC_SIL_EXPORTED_EVADER && nc_sil_has_evader()))
        return -1;
    nc_quad_plant plant;
    nc_quad_nominal_plant(NC_DERIVED_COMMAND_DELAY_STEPS, &plant);
    nc_quad_state self, other;
    nc_quad_hover_state(&plant, &self);
    nc_quad_hover_state(&plant, &other);
    nc_quad_load(&self, evader);
    nc_quad_load(&other, pursuer);
    nc_real obs[24], cmd[4];
    nc_observe(large, &self, &other, obs);
    if (evader_kind == NC_SIL_EXPORTED_EVADER) {
#ifdef NC_SIL_WITH_EVADER
        float obs_f[24], cmd_f[4];
        for (int i = 0; i < 24; i++) obs_f[i] = (float)obs[i];
        nc_evader_command(obs_f, cmd_f);
        for (int i = 0; i < 4; i++) cmd[i] = cmd_f[i];
#endif
    } else {
        const nc_real sp[4] = {(nc_real)spawn[0], (nc_real)spawn[1], (nc_real)spawn[2], (nc_real)spawn[3]};
        nc_heuristic_command((nc_heuristic)evader_kind, large, obs, sp, cmd);
    }
    for (int i = 0; i < 4; i++) command[i] = (double)cmd[i];
    return 0;
}

int nc_sil_replay_step(int reset, const double state[16], double command[4], int *motors_enabled)
{
#ifdef NC_SIL_WITH_FIRMWARE
    static nc_fc fc;
    if (reset) nc_fc_init(&fc);
    nc_fc_state s;
    for (int i = 0; i < 3; i++) {
        s.position_m[i] = (float)state[i];
        s.velocity_m_s[i] = (float)state[3 + i];
        s.opponent_position_m[i] = (float)state[10 + i];
        s.opponent_velocity_m_s[i] = (float)state[13 + i];
    }
    for (int i = 0; i < 4; i++) s.quaternion_wxyz[i] = (float)state[6 + i];
    nc_fc_input(&fc, &s);
    if (fc.mode != NC_FC_ACTIVE) nc_fc_arm(&fc);
    nc_fc_output out = nc_fc_step(&fc);
    command[0] = out.collective_thrust_m_s2;
    for (int i = 0; i < 3; i++) command[1 + i] = out.body_rate_rad_s[i];
    *motors_enabled = out.motors_enabled;
    return (int)fc.mode;
#else
    (void)reset, (void)state, (void)command, (void)motors_enabled;
    return -1;
#endif
}
