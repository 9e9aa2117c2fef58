/* The flight-computer runtime around the policy: observation building (exactly as training/task.py
 * observe), the 100 Hz control step, and the failsafe state machine. No I/O: the ports feed it states and
 * commands (arm, disarm, kill) and send its outputs on. No heap; one nc_fc object holds everything.
 *
 * Modes: DISARMED (motors off) -> arm -> ACTIVE (policy flies) -> on a fault FAILSAFE_LAND -> MOTORS_OFF. In
 * FAILSAFE_LAND the runtime asks the airframe's board for its land mode (the mode is what the ground relays to
 * the vehicle; on a real quad an AUX channel into the flight controller): the board levels itself on its own
 * attitude estimate and sinks at its land-mode rate (sim_c/nc_land.h). The runtime keeps thrust g and zero rates
 * in its command, for a board that ignores the request, and turns the motors off once a fresh state shows the
 * vehicle down, or failsafe_touchdown_margin_s after the touchdown expected from the last known height and
 * vertical speed at the board's slowest true sink (descent speed less its climb-rate error): never in the air.
 * Leaving a failsafe needs an explicit arm with a fresh, valid state. KILLED (motors off) is latched until the
 * runtime is initialised again (a reboot). A self-test failure at init keeps the runtime disarmed and refuses to
 * arm. No output is ever NaN or outside the box.
 */
#ifndef NC_FC_H
#define NC_FC_H

#include <stdint.h>

#include "nc_policy.h"
#include "netcatch_params.h" /* nc_fc_mode: netcatch/contracts.py FC_MODES */

/* Fault flags (nc_fc.faults, latched until the next successful arm). */
#define NC_FC_FAULT_STALE_INPUT 0x01u
#define NC_FC_FAULT_NON_FINITE_INPUT 0x02u
#define NC_FC_FAULT_OUT_OF_RANGE_INPUT 0x04u
#define NC_FC_FAULT_SELFTEST 0x08u
#define NC_FC_FAULT_KILL 0x10u
#define NC_FC_FAULT_PARAMS_MISMATCH 0x20u

/* The estimate the runtime flies on: its own state and the opponent's, world frame. */
typedef struct {
    float position_m[3];
    float velocity_m_s[3];
    float quaternion_wxyz[4];
    float opponent_position_m[3];
    float opponent_velocity_m_s[3];
} nc_fc_state;

typedef struct {
    float collective_thrust_m_s2;
    float body_rate_rad_s[3];
    uint8_t motors_enabled;
} nc_fc_output;

typedef struct {
    nc_fc_mode mode;
    uint32_t faults;
    uint32_t period;                  /* control steps since init */
    uint32_t periods_since_input;     /* control steps since the last fresh state */
    uint32_t failsafe_periods;        /* control steps spent in FAILSAFE_LAND */
    uint32_t failsafe_limit_periods;  /* FAILSAFE_LAND turns the motors off after this many steps */
    uint8_t have_input;
    uint8_t selftest_ok;
    uint32_t selftest_worst;          /* ulp (float) or mismatches (int8) of the boot self-test */
    nc_fc_state state;                /* latest accepted state */
    float obs[NC_OBS_SIZE];           /* last observation given to the policy */
    nc_fc_output output;              /* last output */
} nc_fc;

void nc_fc_init(nc_fc *fc);
/* A fresh state estimate (e.g. decoded from the link). Non-finite or out-of-range states are refused and
 * raise a fault (failsafe when ACTIVE). Returns 1 when accepted. */
int nc_fc_input(nc_fc *fc, const nc_fc_state *state);
/* Returns 1 when the runtime is now ACTIVE. */
int nc_fc_arm(nc_fc *fc);
void nc_fc_disarm(nc_fc *fc);
void nc_fc_kill(nc_fc *fc);
/* One control period: the command to apply now. */
nc_fc_output nc_fc_step(nc_fc *fc);

/* The pursuer's 24 observations of a state, as training/task.py observe (own velocity / k_v, R(q) row-major,
 * relative position / k_p, relative velocity / k_v, wall distances / k_p, clipped). */
void nc_fc_observe(const nc_fc_state *state, float obs[NC_OBS_SIZE]);
/* 0 when the state is finite and in range, else the fault flag it raises. */
uint32_t nc_fc_check_state(const nc_fc_state *state);

#endif
