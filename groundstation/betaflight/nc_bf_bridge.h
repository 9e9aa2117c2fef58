/* The pursuer airframe's physics in lockstep with Betaflight's SITL (C11, POSIX threads and UDP).
 *
 * A thread of its own, paced by the monotonic clock at one model step (sim.dt_inner_s) per period: each wake-up
 * advances the model (sim_c/nc_quad.c) by every step whose time has come, on Betaflight's last motor outputs in
 * place of our rate autopilot (one step when on time; more when the thread woke late: those fly on outputs
 * computed from an older gyro reading, and are counted late), sends Betaflight the state/IMU packet (UDP, 18
 * doubles) and waits for the one motor packet (4 floats, 0..1) Betaflight answers each state packet with. The
 * packets' timestamps advance 25 ms each, which keeps the SITL's clock rate at 1 (see nc_bf_bridge.c): Betaflight's
 * clock and the model's are both the monotonic clock, the one the rest of the ground station keeps. A wake-up more
 * than max_behind_s late restarts the schedule (counted: the airframe lost that time).
 *
 * Frames (tested axis by axis against Betaflight in tests/test_betaflight.py): the packet's gyro is the body
 * rate in FLU; its acceleration is the specific force in FRD (Betaflight negates it: at rest and level it reads
 * +1 g on z, as a real accelerometer does in its frame); its quaternion is ours (body FLU to world ENU), from
 * which Betaflight's roll and pitch come out right (its yaw angle, unused in rate mode, is mirrored). The motor
 * packet is Betaflight's [motor 2, 3, 4, 1] (QUADX: front right, rear left, front left, rear right); each
 * output u becomes a desired motor speed u * speed_full, where speed_full makes the rotor's full thrust
 * (motor.thrust_max_per_rotor_n): an ESC without speed control, driven by duty. */
#ifndef NC_BF_BRIDGE_H
#define NC_BF_BRIDGE_H

#define NC_BF_STATE_DOUBLES 18
#define NC_BF_MOTORS 4
#define NC_BF_LATE_BINS 7 /* step lateness: < 0.1, 0.5, 1, 2, 5, 10 ms, and beyond */

typedef struct nc_bf_bridge nc_bf_bridge;

typedef struct {
    unsigned long long steps;          /* model steps integrated */
    unsigned long long exchanges;      /* state packets sent (one per wake-up) */
    unsigned long long late_steps;     /* steps flown on outputs from an older packet: the thread woke late */
    unsigned long long late_bins[NC_BF_LATE_BINS]; /* wake-ups by lateness */
    unsigned long long missed_replies; /* no motor packet within reply_timeout_s: the previous outputs held */
    unsigned long long bad_replies;    /* a motor packet of the wrong size or with a value outside 0..1: dropped */
    unsigned long long stale_replies;  /* motor packets that came after their step had given up: dropped */
    unsigned long long resyncs;        /* schedule restarts after falling more than max_behind_s behind */
    double max_late_s;
    double reply_latency_sum_s, reply_latency_max_s; /* state packet sent -> its motor packet received */
    double sim_time_s;                 /* the model's time since the thread started */
    int flying;                        /* 1: the model steps on Betaflight's outputs; 0: held */
    int non_finite;                    /* the model state became non-finite (then held, never sent on) */
} nc_bf_bridge_stats;

/* Open the sockets (motor packets received on 127.0.0.1:motor_port, state packets sent to host:state_port) with
 * the vehicle held level at spawn [x, y, z, yaw]; plant as for nc_sim_rollout_plant (NULL: nominal). NULL on
 * failure, with the reason in err. */
nc_bf_bridge *nc_bf_bridge_open(const char *host, int state_port, int motor_port, double reply_timeout_s,
                                double max_behind_s, const double spawn[4], const double *plant, char *err,
                                int err_size);
/* Start the lockstep thread (it inherits the caller's scheduling: a real-time session gives it SCHED_FIFO). */
int nc_bf_bridge_start(nc_bf_bridge *bridge);
/* Hold the vehicle level and at rest at spawn [x, y, z, yaw] (a new episode): packets go on, motors are read
 * and ignored. -1 for a non-finite spawn. */
int nc_bf_bridge_reset(nc_bf_bridge *bridge, const double spawn[4]);
/* Hold the vehicle at a state (17 values; its body rates are what the gyro reads, for tests): -1 if one is not
 * finite. */
int nc_bf_bridge_hold_state(nc_bf_bridge *bridge, const double state[17]);
/* Hold the vehicle where it is, at rest (on the floor). */
void nc_bf_bridge_hold(nc_bf_bridge *bridge);
/* Let the vehicle fly on Betaflight's outputs from the next step. */
void nc_bf_bridge_fly(nc_bf_bridge *bridge);
/* The model's 17 values (p, v, q, w, motor speeds), Betaflight's last outputs in our rotor order [FR, BL, BR,
 * FL], and the counters, read together. */
void nc_bf_bridge_read(nc_bf_bridge *bridge, double state[17], double motor_output[NC_BF_MOTORS],
                       nc_bf_bridge_stats *stats);
/* The model's 17 values as they were at monotonic time t_s (CLOCK_MONOTONIC, seconds): the newest step at or
 * before it, from the last 64 steps. Returns 0; 1 when t_s is at or after the newest step (the newest given); -1
 * when it is before the oldest kept (the oldest given) or no step was taken yet (the current state given). */
int nc_bf_bridge_read_at(nc_bf_bridge *bridge, double t_s, double state[17]);
/* The state packet for a vehicle state (17 values) and the specific force in FLU, at time_s (for tests). */
void nc_bf_bridge_state_packet(const double state[17], const double specific_force_flu[3], double time_s,
                               double packet[NC_BF_STATE_DOUBLES]);
/* Stop the thread, close the sockets, free the bridge. */
void nc_bf_bridge_close(nc_bf_bridge *bridge);

#endif
