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
};

// One body's pose from one mocap frame.
struct Frame {
    int64_t utime = 0;  // source clock, microseconds
    bool tracking_valid = false;
    Eigen::Vector3d position_m = Eigen::Vector3d::Zero();
    Eigen::Vector4d quaternion_wxyz = Eigen::Vector4d(1, 0, 0, 0);  // body -> world
};

enum class Verdict { accepted, tracking_invalid, non_finite, bad_quaternion, non_increasing_time };
const char *verdict_name(Verdict v);

struct Estimate {
    int64_t utime = 0;             // time the state refers to (source clock)
    Eigen::Vector3d position_m = Eigen::Vector3d::Zero();
    Eigen::Vector3d velocity_m_s = Eigen::Vector3d::Zero();
    Eigen::Vector4d quaternion_wxyz = Eigen::Vector4d(1, 0, 0, 0);
    Eigen::Vector3d body_rate_rad_s = Eigen::Vector3d::Zero();
    Eigen::Vector3d position_variance_m2 = Eigen::Vector3d::Zero();
    Eigen::Vector3d velocity_variance_m2_s2 = Eigen::Vector3d::Zero();
    bool initialised = false;      // a valid frame has been seen since start / the last invalidation
    bool valid = false;            // initialised and within the coasting timeout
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
    int64_t dropouts = 0;        // gaps of more than 1.5 nominal periods between accepted frames
    int64_t frames_missed = 0;   // nominal frames missing in those gaps
    int64_t initialisations = 0; // the first valid frame, and each one after an invalidation
    int64_t invalidations = 0;   // coasting timeouts
};

class BodyFilter {
public:
    explicit BodyFilter(const Config &config = Config());

    // Validates a frame and, if it is usable, corrects the filter with it. A rejected frame changes nothing but
    // the counters. After an invalidation (or a gap longer than the coasting timeout) the next usable frame
    // re-initialises the filter, whatever its timestamp (a restarted source recovers).
    Verdict update(const Frame &frame);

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
    bool has_state() const { return have_state_; }
    int64_t last_utime() const { return last_utime_; }

private:
    void initialise(const Frame &frame, const Eigen::Vector4d &q);
    // Per axis (x, y, z: independent, the noise is isotropic) a two-state filter: position and velocity.
    using AxisStates = Eigen::Matrix<double, 2, 3>;           // column = axis, rows = [p; v]
    using AxisCovariances = std::array<Eigen::Matrix2d, 3>;   // one 2x2 covariance per axis
    void propagate(double dt, AxisStates &x, AxisCovariances &P) const;
    Estimate make_estimate(int64_t utime, double dt, bool valid) const;

    Config config_;
    Counters counters_;
    bool initialised_ = false;  // tracking: a valid frame since start / the last invalidation
    bool have_state_ = false;   // some frame was ever accepted (an invalid estimate holds its state)
    int64_t last_utime_ = 0;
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
