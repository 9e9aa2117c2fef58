/* Software in the loop: whole episodes of the firmware policy runtime (firmware/core/nc_fc.c, the exported
 * model) as the pursuer against a heuristic evader, or heuristics against each other, on the C model. */
#ifndef NC_SIL_H
#define NC_SIL_H

#define NC_SIL_FIRMWARE (-1) /* pursuer kind: the firmware policy; heuristics are nc_heuristic values */
#define NC_SIL_EXPORTED_EVADER (-2) /* evader kind: the exported evader built into the library */
/* per step: pursuer p v q w motors (17), the evader's (17), then the commands issued from this state on:
 * pursuer [c, wx, wy, wz], evader (zeros on the last row) */
#define NC_SIL_TRAJECTORY_COLUMNS 42

/* 1 when this library was built with a firmware policy (make sil MODEL_DIR=...). */
int nc_sil_has_firmware(void);
int nc_sil_has_evader(void);
const char *nc_sil_policy_fingerprint(void);
/* One episode from spawns [x, y, z, yaw] x 2 (pursuer, evader). Returns the done reason (nc_task.h) or -1
 * for a bad argument; *steps = environment steps taken. trajectory (optional, (NC_DERIVED_EPISODE_STEPS + 1)
 * x 42 doubles) receives the initial state and the state after each step. */
int nc_sil_episode(int large_arena, int pursuer_kind, int evader_kind, const double *spawn, int delay_steps,
                   double *trajectory, int *steps);

/* The evader's command for one 10 ms step (the ground station's evader process): its observation of the
 * evader and pursuer states (17 values each, p v q w motors) and a heuristic (hover, apf: spawn needed by hover)
 * or the built-in exported evader. Returns 0, or -1 for an evader kind this library lacks. */
int nc_sil_evader_command(int large_arena, int evader_kind, const double evader[17], const double pursuer[17],
                          const double spawn[4], double command[4]);
/* Replay (netcatch gs replay): the firmware runtime built into this library given one logged state (position,
 * velocity, quaternion wxyz, opponent position, opponent velocity), armed when it is not active, stepped once.
 * reset: a fresh runtime first. Returns the runtime's mode after the step, -1 without a firmware policy. */
int nc_sil_replay_step(int reset, const double state[16], double command[4], int *motors_enabled);

#endif
