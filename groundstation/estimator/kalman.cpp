// The estimator's filter core. Model (README.md): per axis a constant-velocity Kalman filter driven by continuous
// white-noise acceleration, corrected with the mocap position; attitude is the mocap quaternion (normalised,
// sign-continuous); body rates are finite differences of consecutive quaternions in the body frame, low-pass
// filtered.
#include "kalman.hpp"

#ifdef __FAST_MATH__
#error "the estimator must not be built with -ffast-math: its NaN/Inf checks need IEEE arithmetic"
#endif

#include <algorithm>
#include <cmath>

namespace nc_est {

namespace {

bool finite(const Eigen::Vector3d &v) { return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]); }
bool finite(const Eigen::Vector4d &v) { return finite(Eigen::Vector3d(v.head<3>())) && std::isfinite(v[3]); }

// Seconds from `earlier` to `later` (microseconds), without signed overflow for any pair of timestamps (a
// malformed-but-decodable frame can carry any int64); exact for all real clocks (|utime| < 2^53).
double seconds_between(int64_t later, int64_t earlier) {
    return (static_cast<double>(later) - static_cast<double>(earlier)) * 1e-6;
}

}  // namespace

const char *verdict_name(Verdict v) {
    switch (v) {
    case Verdict::accepted: return "accepted";
    case Verdict::tracking_invalid: return "tracking_invalid";
    case Verdict::non_finite: return "non_finite";
    case Verdict::bad_quaternion: return "bad_quaternion";
    case Verdict::non_increasing_time: return "non_increasing_time";
    case Verdict::gated: return "gated";
    }
    return "unknown";
}

Eigen::Vector4d quat_multiply(const Eigen::Vector4d &a, const Eigen::Vector4d &b) {
    return Eigen::Vector4d(a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                           a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                           a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                           a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]);
}

Eigen::Vector4d quat_conjugate(const Eigen::Vector4d &q) { return Eigen::Vector4d(q[0], -q[1], -q[2], -q[3]); }

Eigen::Vector3d quat_to_rotation_vector(const Eigen::Vector4d &q_in) {
    Eigen::Vector4d q = q_in / q_in.norm();
    if (q[0] < 0) q = -q;  // the shortest of the two rotations
    const Eigen::Vector3d v = q.tail<3>();
    const double s = v.norm();
    if (s < 1e-12) return 2.0 * v;  // first order; exact to rounding at this size
    return (2.0 * std::atan2(s, q[0]) / s) * v;
}

Eigen::Vector4d rotation_vector_to_quat(const Eigen::Vector3d &r) {
    const double angle = r.norm();
    if (angle < 1e-12) return Eigen::Vector4d(1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]).normalized();
    const Eigen::Vector3d axis = r / angle;
    const double s = std::sin(0.5 * angle);
    return Eigen::Vector4d(std::cos(0.5 * angle), s * axis[0], s * axis[1], s * axis[2]);
}

BodyFilter::BodyFilter(const Config &config) : config_(config) {
    // The settling bound: the velocity variance this filter reaches at the nominal rate (the Riccati recursion
    // from the initial prior; it converges in a few frames), times the factor squared. Relative, so that any
    // noise setting can settle.
    AxisStates x = AxisStates::Zero();
    AxisCovariances P;
    start_track(Eigen::Vector3d::Zero(), x, P);
    for (int k = 0; k < 1000; ++k) {
        propagate(1.0 / config_.nominal_rate_hz, x, P);
        correct(Eigen::Vector3d::Zero(), x, P);
    }
    settle_velocity_variance_ =
        config_.settle_velocity_std_factor * config_.settle_velocity_std_factor * P[0](1, 1);
}

void BodyFilter::propagate(double dt, AxisStates &x, AxisCovariances &P) const {
    if (dt <= 0) return;
    // Constant velocity; continuous white-noise acceleration of spectral density q = sigma_a^2 * T (T the nominal
    // frame period), so that at the nominal rate the velocity gains sigma_a * T of noise per frame (the textbook
    // discrete white-noise-acceleration model) and the noise scales consistently over irregular or long steps.
    const double T = 1.0 / config_.nominal_rate_hz;
    const double q = config_.acceleration_noise_m_s2 * config_.acceleration_noise_m_s2 * T;
    Eigen::Matrix2d F;
    F << 1.0, dt, 0.0, 1.0;
    Eigen::Matrix2d Q;
    Q << q * dt * dt * dt / 3.0, q * dt * dt / 2.0, q * dt * dt / 2.0, q * dt;
    for (int axis = 0; axis < 3; ++axis) {
        x.col(axis) = F * x.col(axis);
        P[axis] = F * P[axis] * F.transpose() + Q;
        P[axis] = 0.5 * (P[axis] + P[axis].transpose());
    }
}

// At the frame's position, velocity 0 with the velocity prior.
void BodyFilter::start_track(const Eigen::Vector3d &z, AxisStates &x, AxisCovariances &P) const {
    x.row(0) = z.transpose();
    x.row(1).setZero();
    const double r = config_.position_noise_m * config_.position_noise_m;
    const double v0 = config_.initial_velocity_std_m_s * config_.initial_velocity_std_m_s;
    for (auto &Pa : P) Pa << r, 0.0, 0.0, v0;
}

// y^T S^-1 y for the position innovation y = z - Hx, S = HPH^T + R + u u^T: the filter's innovation covariance
// (diagonal: P is block-diagonal per axis, R = r I) plus the timestamp uncertainty's share, u = sigma_t v (a frame
// stamped sigma_t off is off by sigma_t v along the velocity; README.md: in flight that, not the position noise,
// makes the largest innovations). Sherman-Morrison for the rank-one term: exact, no 3x3 solve.
double BodyFilter::innovation_d2(const AxisStates &x, const AxisCovariances &P, const Eigen::Vector3d &z) const {
    const double r = config_.position_noise_m * config_.position_noise_m;
    double d2 = 0.0, yu = 0.0, uu = 0.0;
    for (int axis = 0; axis < 3; ++axis) {
        const double s = P[axis](0, 0) + r;
        const double y = z[axis] - x(0, axis);
        const double u = config_.timestamp_jitter_s * x(1, axis);
        d2 += y * y / s;
        yu += y * u / s;
        uu += u * u / s;
    }
    return d2 - yu * yu / (1.0 + uu);
}

// Each axis corrected with its coordinate (H = [1 0]; the Joseph form keeps P symmetric positive definite).
void BodyFilter::correct(const Eigen::Vector3d &z, AxisStates &x, AxisCovariances &P) const {
    const double r = config_.position_noise_m * config_.position_noise_m;
    for (int axis = 0; axis < 3; ++axis) {
        Eigen::Matrix2d &Pa = P[axis];
        const double S = Pa(0, 0) + r;
        const Eigen::Vector2d K = Pa.col(0) / S;
        x.col(axis) += K * (z[axis] - x(0, axis));
        Eigen::Matrix2d IKH = Eigen::Matrix2d::Identity();
        IKH.col(0) -= K;
        Pa = IKH * Pa * IKH.transpose() + r * K * K.transpose();
        Pa = 0.5 * (Pa + Pa.transpose());
    }
}

void BodyFilter::start_settling() {
    settling_ = true;
    settle_count_ = 1;  // the initialising frame
    cand_frames_ = 0;
}

void BodyFilter::initialise(const Frame &frame, const Eigen::Vector4d &q) {
    start_track(frame.position_m, x_, P_);
    q_ = q[0] < 0 ? Eigen::Vector4d(-q) : q;
    rate_.setZero();
    have_rate_ = false;
    initialised_ = true;
    have_state_ = true;
    reset_pending_ = false;
    last_utime_ = frame.utime;
    start_settling();
}

void BodyFilter::declare_reset() {
    ++counters_.resets;
    initialised_ = false;  // invalid at once; the next usable frame re-initialises, wherever it is
    settling_ = false;
    reset_pending_ = true;
    cand_frames_ = 0;
}

// A gated frame: feeds the re-acquisition candidate (started on the first of the consecutive gated frames,
// restarted on one that disagrees with it). After reacquire_frames that agree, the candidate becomes the filter
// (its state fused from those frames) and it settles as after any initialisation. Returns whether it did.
bool BodyFilter::reacquire(const Frame &frame, const Eigen::Vector4d &q) {
    bool agrees = false;
    if (cand_frames_ > 0 && frame.utime > cand_utime_) {
        AxisStates x = cand_x_;
        AxisCovariances P = cand_P_;
        propagate(seconds_between(frame.utime, cand_utime_), x, P);
        if (innovation_d2(x, P, frame.position_m) <= config_.gate_d2) {
            correct(frame.position_m, x, P);
            cand_x_ = x;
            cand_P_ = P;
            ++cand_frames_;
            agrees = true;
        }
    }
    if (!agrees) {
        start_track(frame.position_m, cand_x_, cand_P_);
        cand_frames_ = 1;
    }
    cand_utime_ = frame.utime;
    if (cand_frames_ < config_.reacquire_frames) return false;
    x_ = cand_x_;
    P_ = cand_P_;
    q_ = q[0] < 0 ? Eigen::Vector4d(-q) : q;
    rate_.setZero();
    have_rate_ = false;
    last_utime_ = frame.utime;
    ++counters_.reacquisitions;
    start_settling();
    return true;
}

Verdict BodyFilter::update(const Frame &frame) {
    Verdict verdict = Verdict::accepted;
    const double norm = finite(frame.quaternion_wxyz) ? frame.quaternion_wxyz.norm() : 0.0;
    if (!frame.tracking_valid) {
        verdict = Verdict::tracking_invalid;
    } else if (!finite(frame.position_m) || !finite(frame.quaternion_wxyz)) {
        verdict = Verdict::non_finite;
    } else if (!(std::fabs(norm - 1.0) <= config_.quaternion_norm_tolerance)) {
        verdict = Verdict::bad_quaternion;
    } else if (initialised_ && frame.utime <= last_seen_utime_) {  // after the last frame, gated ones included
        verdict = Verdict::non_increasing_time;
    }
    switch (verdict) {
    case Verdict::accepted: break;
    case Verdict::tracking_invalid: ++counters_.rejected_tracking; ++counters_.rejected; return verdict;
    case Verdict::non_finite: ++counters_.rejected_non_finite; ++counters_.rejected; return verdict;
    case Verdict::bad_quaternion: ++counters_.rejected_quaternion; ++counters_.rejected; return verdict;
    case Verdict::non_increasing_time: ++counters_.rejected_time; ++counters_.rejected; return verdict;
    case Verdict::gated: break;  // not a validation verdict
    }

    Eigen::Vector4d q = frame.quaternion_wxyz / norm;
    const double T = 1.0 / config_.nominal_rate_hz;
    // Dropouts are gaps between valid frames: a gated frame is a frame the mocap delivered.
    if (have_state_ && frame.utime > last_seen_utime_) {
        const double gap = seconds_between(frame.utime, last_seen_utime_);
        if (gap > 1.5 * T) {
            ++counters_.dropouts;
            counters_.frames_missed += std::max<int64_t>(0, std::llround(gap / T) - 1);
        }
    }
    last_seen_utime_ = frame.utime;
    const double dt = have_state_ && frame.utime > last_utime_ ? seconds_between(frame.utime, last_utime_) : 0.0;
    if (initialised_ && dt > config_.coast_timeout_s) {  // nobody asked in between: it went invalid all the same
        initialised_ = false;
        ++counters_.invalidations;
    }
    if (!initialised_) {
        initialise(frame, q);
        ++counters_.initialisations;
        ++counters_.accepted;
        last_d2_ = 0.0;
        return Verdict::accepted;
    }

    // Position / velocity: predict to the frame; fuse it only inside the gate.
    AxisStates x = x_;
    AxisCovariances P = P_;
    propagate(dt, x, P);
    const double d2 = innovation_d2(x, P, frame.position_m);
    last_d2_ = d2;
    if (!(d2 <= config_.gate_d2)) {  // NaN-safe: a non-finite distance is outside
        if (settling_) {
            // Invalid anyway: the track disagrees with the newest frame (a frame from before a declared jump, a
            // glitch), so settling restarts on it rather than waiting for reacquire_frames.
            ++counters_.settle_restarts;
            initialise(frame, q);
            ++counters_.accepted;
            return Verdict::accepted;
        }
        ++counters_.gated;
        if (!reacquire(frame, q)) return Verdict::gated;
        ++counters_.accepted;
        return Verdict::accepted;
    }
    cand_frames_ = 0;  // the gated frames were not consecutive
    x_ = x;
    P_ = P;
    correct(frame.position_m, x_, P_);
    counters_.fused_d2_max = std::max(counters_.fused_d2_max, d2);
    ++counters_.accepted;

    // Attitude: sign-continuous with the previous one. Rates: q_prev^-1 * q_now is the rotation over dt in the
    // body frame.
    if (q.dot(q_) < 0) q = -q;
    const Eigen::Vector3d raw = quat_to_rotation_vector(quat_multiply(quat_conjugate(q_), q)) / dt;
    if (!have_rate_) {
        rate_ = raw;
        have_rate_ = true;
    } else {
        const double alpha = config_.rate_filter_s > 0 ? 1.0 - std::exp(-dt / config_.rate_filter_s) : 1.0;
        rate_ += alpha * (raw - rate_);
    }
    q_ = q;
    last_utime_ = frame.utime;
    if (settling_) {
        ++settle_count_;
        bool converged = true;
        for (const auto &Pa : P_) converged = converged && Pa(1, 1) <= settle_velocity_variance_;
        if (settle_count_ >= config_.settle_frames && converged) {
            settling_ = false;
            ++counters_.settled;
        }
    }
    return verdict;
}

Estimate BodyFilter::make_estimate(int64_t utime, double dt, bool valid) const {
    Estimate e;
    e.utime = utime;
    e.initialised = initialised_;
    e.settling = initialised_ && settling_;
    e.valid = valid && !settling_;
    e.innovation_d2 = last_d2_;
    e.last_mocap_utime = last_utime_;
    e.age_s = dt;
    if (!have_state_) return e;
    AxisStates x = x_;
    AxisCovariances P = P_;
    const double horizon = std::min(dt, config_.coast_timeout_s);  // invalid estimates hold the timeout's state
    propagate(horizon, x, P);
    e.position_m = x.row(0).transpose();
    e.velocity_m_s = x.row(1).transpose();
    for (int axis = 0; axis < 3; ++axis) {
        e.position_variance_m2[axis] = P[axis](0, 0);
        e.velocity_variance_m2_s2[axis] = P[axis](1, 1);
    }
    Eigen::Vector4d q = q_;
    if (horizon > 0) q = quat_multiply(q_, rotation_vector_to_quat(rate_ * horizon)).normalized();
    if (q.dot(q_) < 0) q = -q;
    e.quaternion_wxyz = q;
    e.body_rate_rad_s = rate_;
    return e;
}

Estimate BodyFilter::predict(int64_t utime) const {
    const double dt = std::max(0.0, seconds_between(utime, last_utime_));
    const bool valid = initialised_ && dt <= config_.coast_timeout_s;
    return make_estimate(std::max(utime, last_utime_), dt, valid);
}

bool BodyFilter::check(int64_t utime) {
    if (initialised_ && seconds_between(utime, last_utime_) > config_.coast_timeout_s) {
        initialised_ = false;
        ++counters_.invalidations;
    }
    return initialised_ && !settling_;
}

Estimate BodyFilter::current() const { return make_estimate(last_utime_, 0.0, initialised_); }

}  // namespace nc_est
