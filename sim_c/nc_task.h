/* The pursuit-evasion task of interception.md (as training/task.py): swept net catch, crashes, contact and
 * done reasons, for one pursuer and one evader. */
#ifndef NC_TASK_H
#define NC_TASK_H

#include "nc_quad.h"

/* Done reasons NC_RUNNING ... NC_TIMEOUT: netcatch_params.h (through nc_quad.h), from netcatch/contracts.py. */

typedef struct {
    nc_quad_state pursuer, evader;
    int step_count;
    int large_arena;
    int contact;              /* bodies closer than two body radii after the last step */
    nc_real net_distance_m;   /* closest evader-to-net distance over the last step */
} nc_task;

/* Both drones level at rest with hover motor speeds at [x, y, z, yaw] spawns, nominal plants. */
int nc_task_reset(nc_task *task, int large_arena, const double spawn[2][4], int delay_steps);
/* Advance 10 ms with both commands; returns the done reason (NC_RUNNING while the episode goes on). */
int nc_task_step(nc_task *task, const nc_real pursuer_command[4], const nc_real evader_command[4]);
/* The outcome of the move from the given previous states to task->pursuer / task->evader (swept net catch,
 * crashes, contact, timeout at step_count): what nc_task_step returns after moving both drones. */
int nc_task_judge(nc_task *task, const nc_quad_state *pursuer_before, const nc_quad_state *evader_before);
/* Distance from a point in the pursuer body frame to the net disc (centre [R, 0, 0], normal body x). */
nc_real nc_point_to_net_distance(const nc_real q[3], nc_real net_radius_m);

#endif
