/* The airframe's own flight controller in its failsafe land mode (the board under the rate loop: Betaflight on
 * the paper's quad), entered when the flight computer reports FAILSAFE_LAND or its commands stop (RX loss):
 * angle mode (the body-rate setpoint levels the vehicle, as Betaflight's angle-mode failsafe does, yaw rate 0)
 * and a sink rate held on the board's own climb-rate estimate. The board flies on its own estimates, not on the
 * truth: its attitude estimate is tilted by flight_controller.attitude_estimate_error_rad and its climb rate reads
 * flight_controller.climb_rate_estimate_error_m_s slower a sink than the truth. Onboard: no command delay. */
#ifndef NC_LAND_H
#define NC_LAND_H

#include "nc_quad.h"

/* The land-mode command [c, wx, wy, wz] the board computes from the state (every 1 ms inner step). */
void nc_land_command(const nc_quad_state *state, nc_real command[4]);
/* One 1 ms inner step in land mode: the board's command applied at once (it also enters the delay line, so
 * that the line holds what the rate loop flew). */
void nc_land_step_inner(nc_quad_state *state);

#endif
