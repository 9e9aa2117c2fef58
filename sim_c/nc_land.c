#include "nc_land.h"

#include <math.h>

#ifdef NC_SIM_FLOAT32
#define SQRT sqrtf
#define ATAN2 atan2f
#define COS cosf
#define SIN sinf
#else
#define SQRT sqrt
#define ATAN2 atan2
#define COS cos
#define SIN sin
#endif

static nc_real nc_land_clip(nc_real x, nc_real lo, nc_real hi) { return x < lo ? lo : (x > hi ? hi : x); }

void nc_land_command(const nc_quad_state *s, nc_real command[4])
{
    /* The board's attitude estimate: the truth rotated by the estimate error about body x (a fixed axis: the
     * error is a bias, not noise, which is the worse case for levelling). */
    const nc_real half = (nc_real)(0.5 * NC_FLIGHT_CONTROLLER_ATTITUDE_ESTIMATE_ERROR_RAD);
    const nc_real ew = COS(half), ex = SIN(half);
    const nc_real *q = s->quaternion_wxyz;
    const nc_real est[4] = {q[0] * ew - q[1] * ex, q[0] * ex + q[1] * ew, q[2] * ew + q[3] * ex,
                            q[3] * ew - q[2] * ex};
    nc_real rot[9];
    nc_quad_rotation(est, rot);
    /* World up in the body frame (third row of R); the rotation that brings body z onto it is about
     * e3 x up = (-up_y, up_x, 0), by the tilt angle. */
    const nc_real up[3] = {rot[6], rot[7], rot[8]};
    const nc_real sin_tilt = SQRT(up[0] * up[0] + up[1] * up[1]);
    const nc_real tilt = ATAN2(sin_tilt, up[2]);
    nc_real rate[2] = {0, 0};
    if (sin_tilt > (nc_real)1e-9) {
        const nc_real k = (nc_real)NC_FLIGHT_CONTROLLER_LEVEL_GAIN_1_S * tilt / sin_tilt;
        rate[0] = -k * up[1];
        rate[1] = k * up[0];
    }
    const nc_real rate_max = (nc_real)NC_FLIGHT_CONTROLLER_LEVEL_RATE_MAX_RAD_S;
    const nc_real norm = SQRT(rate[0] * rate[0] + rate[1] * rate[1]);
    if (norm > rate_max) { /* the same direction, limited length */
        rate[0] *= rate_max / norm;
        rate[1] *= rate_max / norm;
    }
    const nc_real climb_estimate = s->velocity_m_s[2] + (nc_real)NC_FLIGHT_CONTROLLER_CLIMB_RATE_ESTIMATE_ERROR_M_S;
    const nc_real accel = nc_land_clip((nc_real)NC_FLIGHT_CONTROLLER_CLIMB_RATE_GAIN_1_S
                                           * (-(nc_real)NC_FLIGHT_CONTROLLER_DESCENT_SPEED_M_S - climb_estimate),
                                       -(nc_real)NC_FLIGHT_CONTROLLER_LAND_SINK_ACCEL_MAX_M_S2,
                                       (nc_real)NC_FLIGHT_CONTROLLER_LAND_BRAKE_ACCEL_MAX_M_S2);
    /* Thrust along the body z axis, its vertical share cos(tilt). Tilted beyond 60 degrees most of a braking
     * thrust would push sideways: level first at weight-level thrust (about 0.2 s), then brake. */
    command[0] = up[2] >= (nc_real)0.5 ? ((nc_real)NC_SIM_GRAVITY_M_S2 + accel) / up[2]
                                       : (nc_real)NC_SIM_GRAVITY_M_S2;
    command[1] = rate[0];
    command[2] = rate[1];
    command[3] = 0;
}

void nc_land_step_inner(nc_quad_state *s)
{
    nc_real command[4];
    nc_land_command(s, command);
    nc_quad_step_inner_onboard(s, command);
}
