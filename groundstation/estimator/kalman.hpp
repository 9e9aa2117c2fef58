// The estimator's filter core (no LCM): one rigid body's position, velocity, attitude and body rates from
// motion-capture poses. See README.md in this folder for the model and its defaults.
#pragma once

#include <Eigen/Core>

#include <array>
#include <cstdint>

namespace nc_est {

struct Config {
    double position_noise_m = 0.0005;        // mocap position noise, 1 sigma per axis
    double acceleration_noise_m_s2 = 10.0;   // white-noise acceleration, 1 sigma over one nominal period
    double rate_filter_s = 0.01;             // body-rate low-pass time constant (0: unfiltered)
    double coast_timeout_s = 0.1;            // invalid after this long without a valid frame
    double nominal_rate_hz = 200.0;          // mocap frame rate: dropouts and the process-noise scale
    double initial_velocity_std_m_s = 10.0;  // velocity prior at (re)initialisation
    double quaternion_norm_tolerance = 0.1;  // |q| outside 1 +- this: the frame is rejected
    // Innovation gate: a frame whose squared Mahalanobis distance d2 = y^T S^-1 y (y the position innovation,
    // S = HPH^T + R + (sigma_t v)(sigma_t v)^T) exceeds gate_d2 is not fused. DEFAULTS: README.md (from the
    // innovations measured in flight).
    double gate_d2 = 200.0;
    double timestamp_jitter_s = 0.001;       // sigma_t: uncertainty of a frame's timestamp (gate only)
    int settle_frames = 10;                  // after a (re)initialisation: invalid until this many frames fused...
    double settle_velocity_std_factor = 2.0; // ...with every axis' velocity std within this factor of steady state
    int reacquire_frames = 5;                // this many consecutive gated frames that agree: re-initialise on them
};

// One body's pose from one mocap frame.
struct Frame {
    int64_t utime = 0;  // source clock, microseconds
    bool tracking_valid = false;
    Eigen::Vector3d position_m = Eigen::Vector3d::Zero();
    Eigen::Vector4d quaternion_wxyz = Eigen::Vector4d(1, 0, 0, 0);  // body -> world
};

// `gated`: a valid frame outside the innovation gate, not fused (the frames of a re-acquisition are `gated` but
// the K-th, which re-initialises the filter on them, is `accepted`).
enum class Verdict { accepted, tracking_invalid, non_finite, bad_quaternion, non_increasing_time, gated };
const char *verdict_name(Verdict v);

struct Estimate {
    int64_t utime = 0;             // time the state refers to (source clock)
    Eigen::Vector3d position_m = Eigen::Vector3d::Zero();
    Eigen::Vector3d velocity_m_s = Eigen::Vector3d::Zero();
    Eigen::Vector4d quaternion_wxyz = Eigen::Vector4d(1, 0, 0, 0);
    Eigen::Vector3d body_rate_rad_s = Eigen::Vector3d::Zero();
    Eigen::Vector3d position_variance_m2 = Eigen::Vector3d::Zero();
    Eigen::Vector3d velocity_variance_m2_s2 = Eigen::Vector3d::Zero();
    bool initialised = false;      // a valid frame has been seen since start / the last invalidation or reset
    bool settling = false;         // initialised, but not yet settled (valid is false)
    bool valid = false;            // initialised, settled and within the coasting timeout
    double innovation_d2 = 0.0;    // the last frame's squared Mahalanobis distance (fused or gated)
    double age_s = 0.0;            // time since the frame it was last corrected with
    int64_t last_mocap_utime = 0;  // that frame's utime
};

struct Counters {
    int64_t accepted = 0;
    int64_t rejected = 0;  // the sum of the four below
    int64_t rejected_tracking = 0;
    int64_t rejected_non_finite = 0;
    int64_t rejected_quaternion = 0;
    int64_t rejected_time = 0;
    int64_t dropouts = 0;        // gaps of more than 1.5 nominal periods between valid (fused or gated) frames
    int64_t frames_missed = 0;   // nominal frames missing in those gaps
    int64_t initialisations = 0; // the first valid frame, and each one after an invalidation or a declared reset
    int64_t invalidations = 0;   // coasting timeouts
    int64_t gated = 0;           // valid frames outside the innovation gate, not fused
    int64_t settle_restarts = 0; // frames outside the gate while settling: the settling restarted on them
    int64_t resets = 0;          // declared jumps (declare_reset)
    int64_t reacquisitions = 0;  // re-initialisations on reacquire_frames consecutive gated frames that agree
    int64_t settled = 0;         // (re)initialisations that reached the settled (valid) state
    double fused_d2_max = 0.0;   // the largest d2 of a fused frame (the gate's margin in this run)
};

class BodyFilter {
public:
    explicit BodyFilter(const Config &config = Config());

    // Validates a frame and, if it is usable and inside the innovation gate, corrects the filter with it. A
    // rejected or gated frame changes nothing but the counters (and the re-acquisition candidate). After an
    // invalidation, a declared reset (or a gap longer than the coasting timeout) the next usable frame
    // re-initialises the filter, whatever its timestamp and position (a restarted source recovers). After any
    // (re)initialisation the estimate is invalid until settled.
    Verdict update(const Frame &frame);

    // A jump declared by the supervisor (NC_EPISODE): invalid at once; the next usable frame re-initialises.
    void declare_reset();

    // The state predicted to `utime` (source clock) without changing the filter. Past the coasting timeout the
    // estimate is invalid and holds the state predicted at the timeout. Call `check` to latch the invalidation.
    Estimate predict(int64_t utime) const;

    // Latches the invalid state if `utime` is past the coasting timeout; returns whether still valid.
    bool check(int64_t utime);

    // The state at the last accepted frame.
    Estimate current() const;

    const Counters &counters() const { return counters_; }
    const Config &config() const { return config_; }
    bool initialised() const { return initialised_; }
    bool settling() const { return initialised_ && settling_; }
    int settle_count() const { return settle_count_; }
    bool reset_pending() const { return reset_pending_; }  // declared, no frame since
    bool has_state() const { return have_state_; }
    int64_t last_utime() const { return last_utime_; }

private:
    // Per axis (x, y, z: independent, the noise is isotropic) a two-state filter: position and velocity.
    using AxisStates = Eigen::Matrix<double, 2, 3>;           // column = axis, rows = [p; v]
    using AxisCovariances = std::array<Eigen::Matrix2d, 3>;   // one 2x2 covariance per axis
    void initialise(const Frame &frame, const Eigen::Vector4d &q);
    void start_track(const Eigen::Vector3d &z, AxisStates &x, AxisCovariances &P) const;
    void propagate(double dt, AxisStates &x, AxisCovariances &P) const;
    double innovation_d2(const AxisStates &x, const AxisCovariances &P, const Eigen::Vector3d &z) const;
    void correct(const Eigen::Vector3d &z, AxisStates &x, AxisCovariances &P) const;
    bool reacquire(const Frame &frame, const Eigen::Vector4d &q);
    void start_settling();
    Estimate make_estimate(int64_t utime, double dt, bool valid) const;

    Config config_;
    Counters counters_;
    bool initialised_ = false;  // tracking: a valid frame since start / the last invalidation
    bool have_state_ = false;   // some frame was ever accepted (an invalid estimate holds its state)
    bool settling_ = false;     // (re)initialised, not yet settled
    bool reset_pending_ = false;
    int settle_count_ = 0;      // frames fused since the (re)initialisation, the initialising one included
    double settle_velocity_variance_ = 0.0;  // the settling bound, from the steady state at the nominal rate
    int64_t last_utime_ = 0;    // the last fused frame
    int64_t last_seen_utime_ = 0;  // the last valid frame, fused or gated (frame order, dropouts)
    double last_d2_ = 0.0;
    // Re-acquisition: a second track started on the first gated frame and fed the consecutive gated frames that
    // agree with it (the same gate); cand_frames_ = 0 when there is none.
    AxisStates cand_x_ = AxisStates::Zero();
    AxisCovariances cand_P_ = {Eigen::Matrix2d::Identity(), Eigen::Matrix2d::Identity(), Eigen::Matrix2d::Identity()};
    int64_t cand_utime_ = 0;
    int cand_frames_ = 0;
    AxisStates x_ = AxisStates::Zero();
    AxisCovariances P_ = {Eigen::Matrix2d::Identity(), Eigen::Matrix2d::Identity(), Eigen::Matrix2d::Identity()};
    Eigen::Vector4d q_ = Eigen::Vector4d(1, 0, 0, 0);  // wxyz, normalised, sign-continuous
    Eigen::Vector3d rate_ = Eigen::Vector3d::Zero();   // body frame, low-pass filtered
    bool have_rate_ = false;
};

// Quaternion helpers (wxyz, Hamilton, body -> world), exposed for the tests.
Eigen::Vector4d quat_multiply(const Eigen::Vector4d &a, const Eigen::Vector4d &b);
Eigen::Vector4d quat_conjugate(const Eigen::Vector4d &q);
Eigen::Vector3d quat_to_rotation_vector(const Eigen::Vector4d &q);  // shortest rotation, |result| <= pi
Eigen::Vector4d rotation_vector_to_quat(const Eigen::Vector3d &r);

}  // namespace nc_est
