#include "nc_task.h"

#include <math.h>

#ifdef NC_SIM_FLOAT32
#define SQRT sqrtf
#define COS cosf
#define SIN sinf
#define FABS fabsf
#else
#define SQRT sqrt
#define COS cos
#define SIN sin
#define FABS fabs
#endif

#define NC_SWEPT_ITERATIONS 32 /* golden-section steps, as training/task.py */

static nc_real nc_net_radius(int large) { return large ? NC_ARENA_LARGE_NET_RADIUS_M : NC_ARENA_SMALL_NET_RADIUS_M; }

nc_real nc_point_to_net_distance(const nc_real q[3], nc_real r)
{
    nc_real h = q[0] - r, rho = SQRT(q[1] * q[1] + q[2] * q[2]);
    nc_real outside = rho - r > 0 ? rho - r : 0;
    return SQRT(outside * outside + h * h);
}

/* R_P^T (p_E - p_P) */
static void nc_evader_in_pursuer_frame(const nc_quad_state *p, const nc_quad_state *e, nc_real out[3])
{
    nc_real rot[9], d[3];
    nc_quad_rotation(p->quaternion_wxyz, rot);
    for (int i = 0; i < 3; i++) d[i] = e->position_m[i] - p->position_m[i];
    for (int i = 0; i < 3; i++) out[i] = rot[0 * 3 + i] * d[0] + rot[1 * 3 + i] * d[1] + rot[2 * 3 + i] * d[2];
}

static nc_real nc_segment_distance(const nc_real a[3], const nc_real b[3], nc_real s, nc_real r)
{
    nc_real q[3] = {a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), a[2] + s * (b[2] - a[2])};
    return nc_point_to_net_distance(q, r);
}

static nc_real nc_swept_net_distance(const nc_real a[3], const nc_real b[3], nc_real r)
{
    const nc_real golden = (nc_real)0.6180339887498949;
    nc_real lo = 0, hi = 1;
    for (int i = 0; i < NC_SWEPT_ITERATIONS; i++) {
        nc_real x = hi - golden * (hi - lo), y = lo + golden * (hi - lo);
        if (nc_segment_distance(a, b, x, r) < nc_segment_distance(a, b, y, r))
            hi = y;
        else
            lo = x;
    }
    nc_real best = nc_segment_distance(a, b, (nc_real)0.5 * (lo + hi), r);
    nc_real d0 = nc_segment_distance(a, b, 0, r), d1 = nc_segment_distance(a, b, 1, r);
    if (d0 < best) best = d0;
    if (d1 < best) best = d1;
    return best;
}

static int nc_crashed(int large, const nc_quad_state *s)
{
    const nc_real half = (nc_real)(0.5 * (large ? NC_ARENA_LARGE_SIZE_XY_M : NC_ARENA_SMALL_SIZE_XY_M));
    const nc_real height = large ? NC_ARENA_LARGE_HEIGHT_M : NC_ARENA_SMALL_HEIGHT_M;
    const nc_real r = large ? NC_ARENA_LARGE_BODY_RADIUS_M : NC_ARENA_SMALL_BODY_RADIUS_M;
    const nc_real *p = s->position_m;
    int outside = FABS(p[0]) > half - r || FABS(p[1]) > half - r || p[2] < r || p[2] > height - r;
    return outside || !nc_quad_finite(s);
}

int nc_task_reset(nc_task *task, int large, const double spawn[2][4], int delay_steps)
{
    nc_quad_plant plant;
    if (nc_quad_nominal_plant(delay_steps < 0 ? NC_DERIVED_COMMAND_DELAY_STEPS : delay_steps, &plant) != 0) return -1;
    nc_quad_state *drones[2] = {&task->pursuer, &task->evader};
    for (int i = 0; i < 2; i++) {
        nc_quad_hover_state(&plant, drones[i]);
        for (int k = 0; k < 3; k++) drones[i]->position_m[k] = (nc_real)spawn[i][k];
        nc_real half = (nc_real)(0.5 * spawn[i][3]);
        drones[i]->quaternion_wxyz[0] = COS(half);
        drones[i]->quaternion_wxyz[3] = SIN(half);
    }
    task->step_count = 0;
    task->large_arena = large;
    task->contact = 0;
    task->net_distance_m = 0;
    return 0;
}

int nc_task_step(nc_task *task, const nc_real pursuer_command[4], const nc_real evader_command[4])
{
    const nc_quad_state pursuer_before = task->pursuer, evader_before = task->evader;
    nc_quad_step(&task->pursuer, pursuer_command);
    nc_quad_step(&task->evader, evader_command);
    task->step_count++;
    return nc_task_judge(task, &pursuer_before, &evader_before);
}

int nc_task_judge(nc_task *task, const nc_quad_state *pursuer_before, const nc_quad_state *evader_before)
{
    nc_real before[3], after[3];
    nc_evader_in_pursuer_frame(pursuer_before, evader_before, before);
    nc_evader_in_pursuer_frame(&task->pursuer, &task->evader, after);
    const int large = task->large_arena;
    task->net_distance_m = nc_swept_net_distance(before, after, nc_net_radius(large));
    int catch_ = task->net_distance_m <= (nc_real)NC_TASK_CAPTURE_DISTANCE_M;
    int crash_p = nc_crashed(large, &task->pursuer), crash_e = nc_crashed(large, &task->evader);
    nc_real gap[3];
    for (int i = 0; i < 3; i++) gap[i] = task->pursuer.position_m[i] - task->evader.position_m[i];
    nc_real body_r = large ? NC_ARENA_LARGE_BODY_RADIUS_M : NC_ARENA_SMALL_BODY_RADIUS_M;
    task->contact = SQRT(gap[0] * gap[0] + gap[1] * gap[1] + gap[2] * gap[2]) < 2 * body_r;
    if (catch_) return NC_CATCH;
    if (crash_p && crash_e) return NC_DOUBLE_CRASH;
    if (crash_p) return NC_PURSUER_CRASH;
    if (crash_e) return NC_EVADER_CRASH;
    if (task->step_count >= NC_DERIVED_EPISODE_STEPS) return NC_TIMEOUT;
    return NC_RUNNING;
}
