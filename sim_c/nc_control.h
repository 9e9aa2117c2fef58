/* The SE(3) controller (vehicle.md section 7) and the four heuristic baselines (interception.md section 6)
 * in C, on the same inputs as training/se3.py and training/policies.py: the 24-value observation. */
#ifndef NC_CONTROL_H
#define NC_CONTROL_H

#include "nc_quad.h"

typedef enum { NC_SE3_POSITION = 0, NC_SE3_VELOCITY = 1, NC_SE3_ACCELERATION = 2 } nc_se3_mode;

typedef struct {
    nc_real position_m[3], velocity_m_s[3], accel_m_s2[3];
    nc_real yaw_rad, yaw_rate_rad_s;
} nc_se3_reference;

/* [c, wx, wy, wz], clipped into the action box. rot is R row-major. */
void nc_se3_command(const nc_real position_m[3], const nc_real velocity_m_s[3], const nc_real rot[9],
                    const nc_se3_reference *ref, nc_se3_mode mode, nc_real command[4]);

typedef enum { NC_HEURISTIC_PP = 0, NC_HEURISTIC_FRPN = 1, NC_HEURISTIC_HOVER = 2, NC_HEURISTIC_APF = 3 } nc_heuristic;

/* A heuristic's command from its observation (arena scales of the given arena); spawn = [x, y, z, yaw]
 * (the Hover evader's hold point; unused by the others). */
void nc_heuristic_command(nc_heuristic kind, int large_arena, const nc_real obs[24], const nc_real spawn[4],
                          nc_real command[4]);
/* The observation of drone `self` against `other`, as training/task.py observe. */
void nc_observe(int large_arena, const nc_quad_state *self, const nc_quad_state *other, nc_real obs[24]);

#endif
