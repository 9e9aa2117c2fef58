// Unit tests of the filter core (kalman.hpp), run plain and under ASan/UBSan by tests/test_estimator.py.
// Prints one "measured ..." line per quantity and "FAIL ..." per failed check; exits 1 if any check failed.
#include "kalman.hpp"
#include "mocap_decode.hpp"
#include "nclcm/heartbeat_t.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <vector>

using nc_est::BodyFilter;
using nc_est::Config;
using nc_est::Estimate;
using nc_est::Frame;
using nc_est::Verdict;

namespace {

int failures = 0;
int checks = 0;

void check(bool ok, const std::string &what) {
    ++checks;
    if (!ok) {
        ++failures;
        std::printf("FAIL %s\n", what.c_str());
    }
}

constexpr int64_t kT0 = 1'700'000'000'000'000;  // a CLOCK_REALTIME-like start, microseconds
constexpr int64_t kPeriodUs = 5000;              // 200 Hz

struct Truth {
    Eigen::Vector3d p, v, a;
};

// A smooth figure-eight: 2 m x 1 m, peak accelerations 2.9 m/s^2 (x) and 5.8 m/s^2 (y), a slow bob in z.
Truth figure_eight(double t) {
    const double w = 1.2;
    Truth s;
    s.p << 2.0 * std::sin(w * t), 1.0 * std::sin(2 * w * t), 1.5 + 0.3 * std::sin(1.5 * t);
    s.v << 2.0 * w * std::cos(w * t), 2.0 * w * std::cos(2 * w * t), 0.45 * std::cos(1.5 * t);
    s.a << -2.0 * w * w * std::sin(w * t), -4.0 * w * w * std::sin(2 * w * t), -0.675 * std::sin(1.5 * t);
    return s;
}

Frame frame_at(int64_t utime, const Eigen::Vector3d &p, const Eigen::Vector4d &q = Eigen::Vector4d(1, 0, 0, 0)) {
    Frame f;
    f.utime = utime;
    f.tracking_valid = true;
    for (int i = 0; i < 3; ++i) f.position_m[i] = static_cast<float>(p[i]);  // mocap positions are float32
    for (int i = 0; i < 4; ++i) f.quaternion_wxyz[i] = static_cast<float>(q[i]);
    return f;
}

double seconds(int64_t utime) { return static_cast<double>(utime - kT0) * 1e-6; }

bool same_state(const Estimate &a, const Estimate &b) {
    return a.position_m == b.position_m && a.velocity_m_s == b.velocity_m_s && a.quaternion_wxyz == b.quaternion_wxyz &&
           a.body_rate_rad_s == b.body_rate_rad_s && a.position_variance_m2 == b.position_variance_m2 &&
           a.velocity_variance_m2_s2 == b.velocity_variance_m2_s2 && a.last_mocap_utime == b.last_mocap_utime &&
           a.valid == b.valid;
}

// (a) Tracking a figure-eight at 200 Hz with 0.5 mm noise: bounded position and velocity error after convergence,
// and better than the raw measurements.
void test_tracking() {
    BodyFilter f;
    std::mt19937_64 rng(12345);
    std::normal_distribution<double> noise(0.0, 0.0005);
    double sum_p = 0, sum_v = 0, sum_meas = 0, max_p = 0, nees = 0;
    int n = 0;
    const int frames = 2400;  // 12 s
    for (int k = 0; k < frames; ++k) {
        const int64_t utime = kT0 + k * kPeriodUs;
        const Truth s = figure_eight(seconds(utime));
        const Eigen::Vector3d z = s.p + Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
        check(f.update(frame_at(utime, z)) == Verdict::accepted, "figure-eight frame accepted");
        const Estimate e = f.current();
        if (seconds(utime) < 0.5) continue;  // convergence
        const Eigen::Vector3d ep = e.position_m - s.p;
        sum_p += ep.squaredNorm();
        sum_v += (e.velocity_m_s - s.v).squaredNorm();
        sum_meas += (z.cast<float>().cast<double>() - s.p).squaredNorm();
        max_p = std::max(max_p, ep.norm());
        for (int i = 0; i < 3; ++i) nees += ep[i] * ep[i] / e.position_variance_m2[i];
        ++n;
    }
    const double rms_p = std::sqrt(sum_p / n), rms_v = std::sqrt(sum_v / n), rms_meas = std::sqrt(sum_meas / n);
    nees /= 3.0 * n;
    const Estimate e = f.current();
    std::printf("measured figure_eight position_rms_mm=%.3f position_max_mm=%.3f velocity_rms_m_s=%.4f "
                "measurement_rms_mm=%.3f position_nees=%.2f position_std_mm=%.3f velocity_std_m_s=%.4f\n",
                1e3 * rms_p, 1e3 * max_p, rms_v, 1e3 * rms_meas, nees, 1e3 * std::sqrt(e.position_variance_m2[0]),
                std::sqrt(e.velocity_variance_m2_s2[0]));
    // Bounds (3-D RMS after 0.5 s): position < 1.5 mm and below the raw measurement error (0.87 mm), velocity
    // < 0.1 m/s (a finite difference of the measurements gives ~0.25 m/s, a filter without velocity ~2.5 m/s).
    check(rms_p < 1.5e-3, "figure-eight position RMS < 1.5 mm");
    check(rms_p < rms_meas, "figure-eight filtered position beats the raw measurements");
    check(max_p < 5e-3, "figure-eight position error never above 5 mm");
    check(rms_v < 0.1, "figure-eight velocity RMS < 0.1 m/s");
    // The covariance is consistent with the errors (normalised error squared near 1, not over-confident).
    check(nees > 0.2 && nees < 3.0, "figure-eight position NEES within [0.2, 3]");
    for (int i = 0; i < 3; ++i) {
        check(e.position_variance_m2[i] > 0 && e.position_variance_m2[i] < 0.0005 * 0.0005,
              "position variance positive and below the measurement variance");
        check(e.velocity_variance_m2_s2[i] > 0 && e.velocity_variance_m2_s2[i] < 0.01, "velocity variance bounded");
    }
    const nc_est::Counters &c = f.counters();
    check(c.accepted == frames && c.rejected == 0 && c.dropouts == 0 && c.initialisations == 1,
          "figure-eight counters");
}

// Body rates: a constant body-frame rate (q(t) = q0 * exp(w t)) is recovered, also when the mocap flips the
// quaternion's sign frame to frame; the published attitude stays sign-continuous and normalised.
void test_body_rates() {
    const Eigen::Vector3d w(0.8, -1.5, 2.5);  // rad/s, body frame
    const Eigen::Vector4d q0 = nc_est::rotation_vector_to_quat(Eigen::Vector3d(0.3, -1.1, 2.0));
    for (int flip = 0; flip < 2; ++flip) {
        Config cfg;
        BodyFilter f(cfg);
        double max_err = 0, max_err_world = 0, max_norm_err = 0;
        bool continuous = true;
        Eigen::Vector4d prev(0, 0, 0, 0);
        for (int k = 0; k < 400; ++k) {
            const double t = k * 0.005;
            Eigen::Vector4d q = nc_est::quat_multiply(q0, nc_est::rotation_vector_to_quat(w * t));
            if (flip && (k % 3 == 1)) q = -q;
            check(f.update(frame_at(kT0 + k * kPeriodUs, Eigen::Vector3d(0, 0, 1), q)) == Verdict::accepted,
                  "rotation frame accepted");
            const Estimate e = f.current();
            if (k > 0 && e.quaternion_wxyz.dot(prev) <= 0) continuous = false;
            prev = e.quaternion_wxyz;
            max_norm_err = std::max(max_norm_err, std::fabs(e.quaternion_wxyz.norm() - 1.0));
            if (t < 0.1) continue;  // ten time constants of the rate filter
            max_err = std::max(max_err, (e.body_rate_rad_s - w).norm());
            // The same rate expressed in the world frame differs: the check that the result is the body frame.
            const Eigen::Vector4d qn = e.quaternion_wxyz;
            const Eigen::Vector4d w_world = nc_est::quat_multiply(
                nc_est::quat_multiply(qn, Eigen::Vector4d(0, w[0], w[1], w[2])), nc_est::quat_conjugate(qn));
            max_err_world = std::max(max_err_world, (e.body_rate_rad_s - w_world.tail<3>()).norm());
        }
        std::printf("measured body_rate%s max_error_rad_s=%.2e (world-frame rate differs by >= %.2f) "
                    "quaternion_norm_error=%.1e\n",
                    flip ? "_sign_flips" : "", max_err, max_err_world, max_norm_err);
        check(max_err < 1e-3, "constant body rate recovered within 1e-3 rad/s");
        check(continuous, "attitude sign-continuous");
        check(max_norm_err < 1e-12, "attitude normalised");
    }
    // The first attitude is put in the w >= 0 hemisphere.
    BodyFilter f;
    f.update(frame_at(kT0, Eigen::Vector3d(0, 0, 1), Eigen::Vector4d(-0.5, -0.5, 0.5, -0.5)));
    check(f.current().quaternion_wxyz[0] > 0, "first attitude has w >= 0");
    // With 0.002 rad of attitude noise (the simulated mocap's default) the filtered rates stay usable.
    std::mt19937_64 rng(7);
    std::normal_distribution<double> noise(0.0, 0.002);
    BodyFilter g;
    double sum = 0;
    int n = 0;
    for (int k = 0; k < 2000; ++k) {
        const double t = k * 0.005;
        const Eigen::Vector4d q = nc_est::quat_multiply(
            nc_est::quat_multiply(q0, nc_est::rotation_vector_to_quat(w * t)),
            nc_est::rotation_vector_to_quat(Eigen::Vector3d(noise(rng), noise(rng), noise(rng))));
        g.update(frame_at(kT0 + k * kPeriodUs, Eigen::Vector3d(0, 0, 1), q));
        if (t < 0.1) continue;
        sum += (g.current().body_rate_rad_s - w).squaredNorm();
        ++n;
    }
    const double rms = std::sqrt(sum / n);
    std::printf("measured body_rate_with_0.002rad_noise rms_error_rad_s=%.3f (unfiltered ~%.2f)\n", rms,
                std::sqrt(3.0 * 2.0) * 0.002 / 0.005);
    check(rms < 0.5 * std::sqrt(6.0) * 0.002 / 0.005, "rate low-pass halves the finite-difference noise at least");
}

// Feeds the figure-eight until `until` (s), returns the filter.
void feed(BodyFilter &f, int k_begin, int k_end, std::mt19937_64 &rng) {
    std::normal_distribution<double> noise(0.0, 0.0005);
    for (int k = k_begin; k < k_end; ++k) {
        const int64_t utime = kT0 + k * kPeriodUs;
        const Truth s = figure_eight(seconds(utime));
        f.update(frame_at(utime, s.p + Eigen::Vector3d(noise(rng), noise(rng), noise(rng))));
    }
}

// A 50 ms dropout is coasted through: valid throughout, the prediction stays close, one dropout of 9 frames.
void test_short_dropout() {
    BodyFilter f;
    std::mt19937_64 rng(99);
    feed(f, 0, 201, rng);  // last frame at 1.000 s
    const int64_t last = kT0 + 200 * kPeriodUs;
    bool always_valid = true, variance_grows = true;
    double max_err = 0, prev_var = 0;
    for (int64_t us = 1000; us < 50000; us += 1000) {  // ask every 1 ms during the gap
        always_valid = always_valid && f.check(last + us);
        const Estimate e = f.predict(last + us);
        always_valid = always_valid && e.valid;
        max_err = std::max(max_err, (e.position_m - figure_eight(seconds(last + us)).p).norm());
        variance_grows = variance_grows && e.position_variance_m2[0] > prev_var;
        prev_var = e.position_variance_m2[0];
    }
    feed(f, 210, 400, rng);  // next frame at 1.050 s
    const nc_est::Counters &c = f.counters();
    std::printf("measured coast_50ms max_prediction_error_mm=%.3f dropouts=%lld frames_missed=%lld\n", 1e3 * max_err,
                static_cast<long long>(c.dropouts), static_cast<long long>(c.frames_missed));
    check(always_valid, "valid through a 50 ms dropout");
    check(variance_grows, "position variance grows while coasting");
    check(max_err < 0.02, "coasting prediction within 2 cm over 50 ms");
    check(c.dropouts == 1 && c.frames_missed == 9, "one dropout of 9 frames counted");
    check(c.initialisations == 1 && c.invalidations == 0, "no re-initialisation after a short dropout");
    check(f.current().valid && f.current().last_mocap_utime == kT0 + 399 * kPeriodUs, "tracking after the dropout");
}

// A 250 ms dropout: valid up to the 0.1 s timeout, invalid after it and stays so (holding the timeout's state);
// invalid-tracking frames inside the gap do not keep it alive; the next valid frame re-initialises it.
void test_long_dropout() {
    BodyFilter f;
    std::mt19937_64 rng(5);
    feed(f, 0, 201, rng);
    const int64_t last = kT0 + 200 * kPeriodUs;
    bool valid_before = true, invalid_after = true;
    int64_t first_invalid_us = -1;
    const Estimate at_timeout = f.predict(last + 100000);
    for (int64_t us = 1000; us < 250000; us += 1000) {
        if (us % 5000 == 0) {  // the mocap keeps sending frames, but without the body tracked
            Frame lost = frame_at(last + us, Eigen::Vector3d(0, 0, 0));
            lost.tracking_valid = false;
            check(f.update(lost) == Verdict::tracking_invalid, "tracking-lost frame rejected");
        }
        const bool still = f.check(last + us);
        const Estimate e = f.predict(last + us);
        if (!e.valid && first_invalid_us < 0) first_invalid_us = us;
        if (us <= 100000) {
            valid_before = valid_before && still && e.valid;
        } else {
            invalid_after = invalid_after && !still && !e.valid;
            check((e.position_m - at_timeout.position_m).norm() < 1e-9,
                  "an invalid estimate holds the state at the timeout");
        }
    }
    const nc_est::Counters before = f.counters();
    check(before.invalidations == 1, "one invalidation");
    const int64_t back = last + 250000;
    const Truth s = figure_eight(seconds(back));
    check(f.update(frame_at(back, s.p)) == Verdict::accepted, "fresh frame accepted");
    const Estimate e = f.current();
    const nc_est::Counters &c = f.counters();
    std::printf("measured coast_250ms invalid_after_s=%.3f dropouts=%lld frames_missed=%lld rejected=%lld "
                "initialisations=%lld\n",
                1e-6 * static_cast<double>(first_invalid_us), static_cast<long long>(c.dropouts),
                static_cast<long long>(c.frames_missed), static_cast<long long>(c.rejected),
                static_cast<long long>(c.initialisations));
    check(valid_before, "valid until the 0.1 s timeout");
    check(invalid_after, "invalid after the timeout, and stays invalid");
    check(!e.valid && e.initialised && e.settling && c.initialisations == 2,
          "a fresh frame re-initialises, invalid while it settles");
    check((e.position_m - s.p).norm() < 1e-6 && e.velocity_m_s.norm() == 0.0, "re-initialised at the fresh frame");
    check(c.dropouts == 1 && c.frames_missed == 49, "one dropout of 49 frames counted");
    check(c.rejected == 49 && c.rejected_tracking == 49, "tracking-lost frames counted");
    const int settle = f.config().settle_frames;
    feed(f, 251, 250 + settle - 1, rng);
    check(!f.current().valid && f.current().settling, "still settling one frame before settle_frames");
    feed(f, 250 + settle - 1, 250 + settle, rng);
    check(f.current().valid && !f.current().settling, "valid after settle_frames frames");
    feed(f, 250 + settle, 400, rng);
    check(f.current().valid && (f.current().position_m - figure_eight(seconds(kT0 + 399 * kPeriodUs)).p).norm() < 5e-3,
          "tracks again after re-initialisation");
    // A restarted source (timestamps back in time) is accepted once the filter is invalid.
    check(!f.check(kT0 + 399 * kPeriodUs + 200000), "invalid after a second timeout");
    check(f.update(frame_at(kT0, Eigen::Vector3d(1, 2, 3))) == Verdict::accepted, "restarted source accepted");
    for (int k = 1; k < settle; ++k) f.update(frame_at(kT0 + k * kPeriodUs, Eigen::Vector3d(1, 2, 3)));
    check(f.current().valid, "valid after the restart has settled");
}

// Bad frames are rejected and counted, and never change the filter.
void test_rejections() {
    BodyFilter f;
    std::mt19937_64 rng(3);
    feed(f, 0, 100, rng);
    const Estimate before = f.current();
    const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
    const int64_t next = kT0 + 100 * kPeriodUs;
    std::vector<std::pair<Frame, Verdict>> bad;
    Frame lost = frame_at(next, Eigen::Vector3d(0, 0, 1));
    lost.tracking_valid = false;
    bad.emplace_back(lost, Verdict::tracking_invalid);
    bad.emplace_back(frame_at(next, Eigen::Vector3d(nan, 0, 1)), Verdict::non_finite);
    bad.emplace_back(frame_at(next, Eigen::Vector3d(0, inf, 1)), Verdict::non_finite);
    bad.emplace_back(frame_at(next, Eigen::Vector3d(0, 0, 1), Eigen::Vector4d(nan, 0, 0, 0)), Verdict::non_finite);
    bad.emplace_back(frame_at(next, Eigen::Vector3d(0, 0, 1), Eigen::Vector4d(0, 0, -inf, 0)), Verdict::non_finite);
    bad.emplace_back(frame_at(next, Eigen::Vector3d(0, 0, 1), Eigen::Vector4d(0, 0, 0, 0)), Verdict::bad_quaternion);
    bad.emplace_back(frame_at(next, Eigen::Vector3d(0, 0, 1), Eigen::Vector4d(0.5, 0, 0, 0)), Verdict::bad_quaternion);
    bad.emplace_back(frame_at(next - kPeriodUs, Eigen::Vector3d(0, 0, 1)), Verdict::non_increasing_time);  // repeat
    bad.emplace_back(frame_at(next - 50 * kPeriodUs, Eigen::Vector3d(0, 0, 1)), Verdict::non_increasing_time);
    for (const auto &[frame, verdict] : bad) {
        const Verdict got = f.update(frame);
        check(got == verdict, std::string("expected ") + nc_est::verdict_name(verdict) + ", got " +
                                  nc_est::verdict_name(got));
        check(same_state(f.current(), before), std::string("state unchanged by a ") + nc_est::verdict_name(verdict) +
                                                   " frame");
    }
    const nc_est::Counters &c = f.counters();
    std::printf("measured rejections rejected=%lld tracking=%lld non_finite=%lld quaternion=%lld time=%lld\n",
                static_cast<long long>(c.rejected), static_cast<long long>(c.rejected_tracking),
                static_cast<long long>(c.rejected_non_finite), static_cast<long long>(c.rejected_quaternion),
                static_cast<long long>(c.rejected_time));
    check(c.rejected == 9 && c.rejected_tracking == 1 && c.rejected_non_finite == 4 && c.rejected_quaternion == 2 &&
              c.rejected_time == 2, "rejections counted by reason");
    check(c.accepted == 100, "rejected frames not counted as accepted");
    // Rejections do not count as dropouts by themselves; the gap they leave does.
    feed(f, 100, 120, rng);
    check(f.counters().dropouts == 0 && f.current().valid, "tracking continues after the rejections");
    // A filter that never saw a valid frame publishes nothing valid.
    BodyFilter g;
    g.update(lost);
    check(!g.predict(next).valid && !g.has_state() && g.counters().rejected == 1, "no state from rejected frames");
}

// NC_MOCAP decoding: a good message gives the body's frame; truncations, random bytes, a wrong fingerprint and
// absurd body counts are malformed (and, under ASan/UBSan, touch no memory they should not).
void test_decode() {
    nclcm::mocap_frame_t m;
    m.utime = kT0;
    m.seq = 3;
    m.frame_number = 42;
    m.latency_s = 0.003;
    m.num_bodies = 2;
    m.body_id = {7, 1};
    m.position_m = {{0.5f, 0.25f, 1.0f}, {1.5f, -2.0f, 0.75f}};
    m.quaternion_wxyz = {{1, 0, 0, 0}, {0.5f, 0.5f, -0.5f, 0.5f}};
    m.tracking_valid = {1, 1};
    std::vector<uint8_t> good(static_cast<std::size_t>(m.getEncodedSize()));
    check(m.encode(good.data(), 0, static_cast<int>(good.size())) == static_cast<int>(good.size()), "encode");
    nclcm::mocap_frame_t scratch;
    Frame f;
    check(nc_est::decode_mocap(good.data(), good.size(), 1, scratch, f) == nc_est::Decoded::ok, "decode body 1");
    check(f.utime == kT0 && f.tracking_valid && f.position_m == Eigen::Vector3d(1.5, -2.0, 0.75) &&
              f.quaternion_wxyz == Eigen::Vector4d(0.5, 0.5, -0.5, 0.5), "decoded body 1 fields");
    check(nc_est::decode_mocap(good.data(), good.size(), 9, scratch, f) == nc_est::Decoded::body_absent,
          "absent body reported");
    int malformed = 0, cases = 0;
    for (std::size_t n = 0; n < good.size(); ++n) {  // every truncation, in an exactly sized buffer
        std::vector<uint8_t> cut(good.begin(), good.begin() + static_cast<std::ptrdiff_t>(n));
        ++cases;
        malformed += nc_est::decode_mocap(cut.data(), cut.size(), 1, scratch, f) == nc_est::Decoded::malformed;
    }
    nclcm::heartbeat_t hb;
    hb.utime = kT0;
    hb.seq = 1;
    hb.process = "mocap";
    hb.pid = 1;
    hb.health = 0;
    hb.detail = "ok";
    hb.messages_dropped = 0;
    std::vector<uint8_t> other(static_cast<std::size_t>(hb.getEncodedSize()));
    hb.encode(other.data(), 0, static_cast<int>(other.size()));
    ++cases;
    malformed += nc_est::decode_mocap(other.data(), other.size(), 1, scratch, f) == nc_est::Decoded::malformed;
    for (const uint32_t count : {0xFFFFFFFFu, 0x80000000u, 0x40000000u, 3u}) {  // -1, INT_MIN, 2^30, one too many
        std::vector<uint8_t> bad = good;
        for (int i = 0; i < 4; ++i) bad[nc_est::kMocapHeaderBytes - 4 + static_cast<std::size_t>(i)] =
                                        static_cast<uint8_t>(count >> (24 - 8 * i));
        ++cases;
        malformed += nc_est::decode_mocap(bad.data(), bad.size(), 1, scratch, f) == nc_est::Decoded::malformed;
    }
    std::mt19937_64 rng(11);
    int random_ok = 0;
    for (int i = 0; i < 20000; ++i) {  // random bytes, half of them behind a valid fingerprint
        std::vector<uint8_t> junk(rng() % 300);
        for (auto &byte : junk) byte = static_cast<uint8_t>(rng());
        if (i % 2 && junk.size() >= 8) std::copy(good.begin(), good.begin() + 8, junk.begin());
        random_ok += nc_est::decode_mocap(junk.data(), junk.size(), 1, scratch, f) != nc_est::Decoded::malformed;
    }
    std::printf("measured decode malformed=%d/%d random_not_malformed=%d/20000\n", malformed, cases, random_ok);
    check(malformed == cases, "truncated, wrong-fingerprint and bad-count messages are malformed");
    check(nc_est::decode_mocap(good.data(), good.size(), 1, scratch, f) == nc_est::Decoded::ok,
          "a good message still decodes after the bad ones");
}

// Any int64 timestamp is handled without overflow (UBSan checks it): the extremes, and jumps between them.
void test_extreme_timestamps() {
    BodyFilter f;
    const int64_t lo = std::numeric_limits<int64_t>::min(), hi = std::numeric_limits<int64_t>::max();
    check(f.update(frame_at(lo, Eigen::Vector3d(0, 0, 1))) == Verdict::accepted, "frame at INT64_MIN accepted");
    check(!f.predict(hi).valid && f.predict(lo).initialised, "prediction across the whole int64 range");
    check(!f.check(hi), "invalid at INT64_MAX");
    check(f.update(frame_at(hi, Eigen::Vector3d(1, 0, 1))) == Verdict::accepted, "frame at INT64_MAX re-initialises");
    check(f.update(frame_at(hi, Eigen::Vector3d(1, 0, 1))) == Verdict::non_increasing_time, "nothing after INT64_MAX");
    check(f.update(frame_at(0, Eigen::Vector3d(1, 0, 1))) == Verdict::non_increasing_time, "no jump back while valid");
    const Estimate e = f.predict(lo);
    check(e.initialised && e.position_m.allFinite() && e.velocity_m_s.allFinite() &&
              e.position_variance_m2.allFinite(), "finite state after the extremes");
    std::printf("measured extreme_timestamps accepted=%lld rejected=%lld initialisations=%lld\n",
                static_cast<long long>(f.counters().accepted), static_cast<long long>(f.counters().rejected),
                static_cast<long long>(f.counters().initialisations));
}

// The figure-eight's peak speed (|v| <= 2 * 1.2 * sqrt(1 + 1) + 0.45), for the velocity bounds below.
constexpr double kFigureEightMaxSpeed = 3.85;
// Published speeds may exceed the truth's by this much (noise, lag: 0.07 m/s RMS on the figure-eight, 0.17 in a
// hard turn); a jump fused as a measurement gives hundreds of m/s.
constexpr double kSpeedMargin = 0.5;

Frame noisy(int64_t utime, const Eigen::Vector3d &p, std::mt19937_64 &rng) {
    std::normal_distribution<double> noise(0.0, 0.0005);
    return frame_at(utime, p + Eigen::Vector3d(noise(rng), noise(rng), noise(rng)));
}

// A declared jump (NC_EPISODE: the vehicle put at its next spawn between two frames): invalid at once, re-initialised
// at the first frame after the jump with velocity 0, invalid while it settles (settle_frames frames), then valid and
// tracking; no published speed above the truth's plus the margin, valid or not. Also the race of the live session
// (one frame captured before the jump arrives after the declaration): the jump frame restarts the settling. The
// same jump through the filter without the gate and the reset (the old behaviour) spikes to hundreds of m/s.
void test_declared_reset() {
    const Eigen::Vector3d spawn(-1.0, 1.5, 1.0);  // 2.8 m from where the figure-eight is at the jump
    for (int stale = 0; stale < 2; ++stale) {
        BodyFilter f;
        std::mt19937_64 rng(21 + stale);
        feed(f, 0, 401, rng);  // to 2.0 s
        const int64_t t_jump = kT0 + 400 * kPeriodUs;
        f.declare_reset();
        const bool invalid_at_once = !f.predict(t_jump + 1000).valid && !f.check(t_jump + 1000) && f.reset_pending();
        double max_speed = 0, max_speed_valid = 0;
        int first_valid = -1, settle_frames_seen = 0;
        bool settling_flag = true;
        int k = 401;
        if (stale) {  // the frame captured just before the jump, delivered after the declaration
            const Truth s = figure_eight(seconds(kT0 + k * kPeriodUs));
            check(f.update(noisy(kT0 + k * kPeriodUs, s.p, rng)) == Verdict::accepted, "stale frame initialises");
            max_speed = std::max(max_speed, f.current().velocity_m_s.norm());
            ++k;
        }
        const int k_spawn = k;
        for (; k < k_spawn + 200; ++k) {  // held at the spawn (the supervisor's settle time) for 1 s
            const int64_t utime = kT0 + k * kPeriodUs;
            check(f.update(noisy(utime, spawn, rng)) == Verdict::accepted, "frame at the spawn accepted");
            const Estimate e = f.current();
            max_speed = std::max(max_speed, e.velocity_m_s.norm());
            const Estimate mid = f.predict(utime + kPeriodUs / 2);  // what a coasting publication would say
            max_speed = std::max(max_speed, mid.velocity_m_s.norm());
            if (e.valid) max_speed_valid = std::max(max_speed_valid, e.velocity_m_s.norm());
            if (e.valid && first_valid < 0) first_valid = k - k_spawn;
            if (!e.valid) {
                ++settle_frames_seen;
                settling_flag = settling_flag && e.settling;
            }
        }
        const Estimate e = f.current();
        const nc_est::Counters &c = f.counters();
        std::printf("measured declared_reset%s jump_m=%.2f max_speed_m_s=%.3f max_valid_speed_m_s=%.3f "
                    "invalid_frames=%d first_valid_frame=%d settle_restarts=%lld resets=%lld gated=%lld\n",
                    stale ? "_stale_frame" : "", (spawn - figure_eight(seconds(t_jump)).p).norm(), max_speed,
                    max_speed_valid, settle_frames_seen, first_valid, static_cast<long long>(c.settle_restarts),
                    static_cast<long long>(c.resets), static_cast<long long>(c.gated));
        check(invalid_at_once, "invalid as soon as the reset is declared");
        check(max_speed < kSpeedMargin, "no velocity spike after a declared jump (held at the spawn: truth 0)");
        check(settling_flag, "invalid frames after the reset are flagged settling");
        check(first_valid == f.config().settle_frames - 1, "valid from the settle_frames-th frame at the spawn");
        check(settle_frames_seen == f.config().settle_frames - 1, "invalid for the settling frames only");
        check(c.resets == 1 && c.gated == 0 && c.reacquisitions == 0, "one reset, nothing gated");
        check(c.settle_restarts == stale, "a stale frame before the jump restarts the settling once");
        check(e.valid && (e.position_m - spawn).norm() < 2e-3 && e.velocity_m_s.norm() < kSpeedMargin,
              "tracking at the spawn");
    }
    // The old behaviour: no gate, no reset. The filter fuses the jump as a measurement.
    Config open;
    open.gate_d2 = std::numeric_limits<double>::infinity();
    BodyFilter g(open);
    std::mt19937_64 rng(21);
    feed(g, 0, 401, rng);
    double max_speed = 0;
    for (int k = 401; k < 420; ++k) {
        g.update(noisy(kT0 + k * kPeriodUs, spawn, rng));
        if (g.current().valid) max_speed = std::max(max_speed, g.current().velocity_m_s.norm());
    }
    std::printf("measured declared_reset_without_gate_or_reset max_valid_speed_m_s=%.1f\n", max_speed);
    check(max_speed > 100.0, "without the gate and the reset the jump gives a velocity spike (the bug)");
}

// An undeclared jump of 2 m (a swapped rigid body, a real jump nobody declared) mid-flight: the frames after it are
// gated (the estimate coasts on the old track, valid within the coasting timeout, never moving towards the jump),
// the reacquire_frames-th consecutive one re-initialises the filter on them, invalid while it settles, then it
// tracks the new track. Never a velocity above the truth's plus the margin.
void test_undeclared_jump() {
    BodyFilter f;
    const Config &cfg = f.config();
    std::mt19937_64 rng(31);
    feed(f, 0, 401, rng);
    const Eigen::Vector3d offset(2.0, 0.0, 0.0);
    std::vector<Verdict> verdicts;
    double max_speed = 0, max_coast_error = 0;
    int invalid_frames = 0, first_valid = -1;
    bool coasting_valid = true;
    for (int k = 401; k < 600; ++k) {
        const int64_t utime = kT0 + k * kPeriodUs;
        const Truth s = figure_eight(seconds(utime));
        const Verdict v = f.update(noisy(utime, s.p + offset, rng));
        verdicts.push_back(v);
        const Estimate e = v == Verdict::accepted ? f.current() : f.predict(utime);
        max_speed = std::max(max_speed, e.velocity_m_s.norm());
        if (v == Verdict::gated) {
            coasting_valid = coasting_valid && e.valid;
            max_coast_error = std::max(max_coast_error, (e.position_m - s.p).norm());  // still the old track
        } else if (!e.valid) {
            ++invalid_frames;
            check(e.settling, "re-acquired estimate flagged settling");
        } else if (first_valid < 0) {
            first_valid = k - 401;
        }
    }
    const int K = cfg.reacquire_frames;
    int gated_verdicts = 0;
    for (int i = 0; i < K - 1; ++i) gated_verdicts += verdicts[static_cast<std::size_t>(i)] == Verdict::gated;
    const nc_est::Counters &c = f.counters();
    const Estimate e = f.current();
    const Truth s = figure_eight(seconds(kT0 + 599 * kPeriodUs));
    std::printf("measured undeclared_jump gated=%lld reacquisitions=%lld invalid_frames=%d first_valid_frame=%d "
                "max_speed_m_s=%.3f max_coast_error_mm=%.3f final_position_error_mm=%.3f\n",
                static_cast<long long>(c.gated), static_cast<long long>(c.reacquisitions), invalid_frames, first_valid,
                max_speed, 1e3 * max_coast_error, 1e3 * (e.position_m - s.p - offset).norm());
    check(gated_verdicts == K - 1 && verdicts[static_cast<std::size_t>(K - 1)] == Verdict::accepted,
          "K-1 frames gated, the K-th re-acquires");
    check(c.gated == K && c.reacquisitions == 1 && c.initialisations == 1, "counted: K gated, one re-acquisition");
    check(coasting_valid && max_coast_error < 5e-3, "while gated: coasting on the old track, valid");
    check(invalid_frames == cfg.settle_frames - 1 && first_valid == K - 1 + cfg.settle_frames - 1,
          "invalid while it settles after the re-acquisition, then valid");
    check(max_speed < kFigureEightMaxSpeed + kSpeedMargin, "no velocity spike through an undeclared jump");
    check(e.valid && (e.position_m - s.p - offset).norm() < 3e-3 && (e.velocity_m_s - s.v).norm() < 0.3,
          "tracks the new position after the re-acquisition");
}

// A single glitch frame (5 cm, and 1 m) is gated and changes nothing: the estimate and every later one are
// bit-identical to those of a filter that never saw the frame. A burst of K-1 frames that agree (a brief swap), and
// K frames that do not agree with each other (scattered glitches), do not re-acquire.
void test_outliers() {
    for (const double size : {0.05, 1.0}) {
        BodyFilter f, ref;
        std::mt19937_64 rng(41), rng_ref(41);
        feed(f, 0, 401, rng);
        feed(ref, 0, 401, rng_ref);
        const int64_t glitch = kT0 + 401 * kPeriodUs;
        const Estimate before = f.current();
        const Verdict v = f.update(frame_at(glitch, figure_eight(seconds(glitch)).p + Eigen::Vector3d(0, size, 0)));
        const double d2 = f.predict(glitch).innovation_d2;
        check(v == Verdict::gated, "glitch frame gated");
        check(same_state(f.current(), before), "a gated frame leaves the estimate as it was");
        std::normal_distribution<double> noise(0.0, 0.0005);
        (void)noise(rng), (void)noise(rng), (void)noise(rng);  // the glitch frame's draws: keep the streams equal
        (void)noise(rng_ref), (void)noise(rng_ref), (void)noise(rng_ref);
        bool identical = true;
        for (int k = 402; k < 600; ++k) {
            const int64_t utime = kT0 + k * kPeriodUs;
            const Truth s = figure_eight(seconds(utime));
            const Eigen::Vector3d n(noise(rng), noise(rng), noise(rng));
            (void)noise(rng_ref), (void)noise(rng_ref), (void)noise(rng_ref);
            f.update(frame_at(utime, s.p + n));
            ref.update(frame_at(utime, s.p + n));
            identical = identical && same_state(f.current(), ref.current());
        }
        std::printf("measured glitch_%gm d2=%.3g gated=%lld identical_after=%d\n", size, d2,
                    static_cast<long long>(f.counters().gated), identical ? 1 : 0);
        check(identical, "the estimates after a gated glitch are those of a filter that never saw it");
        check(f.counters().gated == 1 && f.counters().reacquisitions == 0 && f.counters().dropouts == 0,
              "one gated frame, no re-acquisition, no dropout");
    }
    const int K = Config().reacquire_frames;
    {  // a brief swap: K-1 frames 1 m away that agree with each other
        BodyFilter f;
        std::mt19937_64 rng(43);
        feed(f, 0, 401, rng);
        for (int k = 401; k < 401 + K - 1; ++k) {
            const int64_t utime = kT0 + k * kPeriodUs;
            check(f.update(noisy(utime, figure_eight(seconds(utime)).p + Eigen::Vector3d(1, 0, 0), rng)) ==
                      Verdict::gated, "brief swap gated");
        }
        feed(f, 401 + K - 1, 600, rng);
        const Estimate e = f.current();
        check(f.counters().gated == K - 1 && f.counters().reacquisitions == 0 && e.valid &&
                  (e.position_m - figure_eight(seconds(e.utime)).p).norm() < 3e-3,
              "a swap shorter than K frames is ridden through");
    }
    {  // 3K scattered glitches (each 0.5-1.5 m off in a random direction): they never agree, no re-acquisition
        BodyFilter f;
        std::mt19937_64 rng(47);
        std::uniform_real_distribution<double> u(-1.0, 1.0);
        feed(f, 0, 401, rng);
        int gated = 0;
        for (int k = 401; k < 401 + 3 * K; ++k) {
            const int64_t utime = kT0 + k * kPeriodUs;
            const Eigen::Vector3d dir = Eigen::Vector3d(u(rng), u(rng), u(rng)).normalized();
            gated += f.update(frame_at(utime, figure_eight(seconds(utime)).p + (1.0 + 0.5 * u(rng)) * dir)) ==
                     Verdict::gated;
        }
        std::printf("measured scattered_glitches frames=%d gated=%d reacquisitions=%lld\n", 3 * K, gated,
                    static_cast<long long>(f.counters().reacquisitions));
        check(gated == 3 * K && f.counters().reacquisitions == 0, "glitches that disagree never re-acquire");
        // 3K frames of 5 ms: past the coasting timeout when 3K > 20 frames, else the estimate coasted through.
        feed(f, 401 + 3 * K, 700, rng);
        check(f.current().valid, "tracking again after the glitches");
    }
}

// Settling needs the covariance bound as well as settle_frames: with settle_frames = 1 the estimate is still invalid
// until every axis' velocity std is within settle_velocity_std_factor of the steady state (the first frames after an
// initialisation carry the 10 m/s prior; after one update it is 0.14 m/s against 0.063 m/s steady).
void test_settling_covariance() {
    Config cfg;
    cfg.settle_frames = 1;
    BodyFilter f(cfg);
    std::mt19937_64 rng(51);
    int first_valid = -1;
    double std_at_valid = 0;
    for (int k = 0; k < 20 && first_valid < 0; ++k) {
        f.update(noisy(kT0 + k * kPeriodUs, Eigen::Vector3d(0, 0, 1), rng));
        if (f.current().valid) {
            first_valid = k + 1;
            std_at_valid = std::sqrt(f.current().velocity_variance_m2_s2.maxCoeff());
        }
    }
    std::printf("measured settling_covariance settle_frames=1 valid_at_frame=%d velocity_std_m_s=%.4f\n", first_valid,
                std_at_valid);
    check(first_valid > 2, "settling waits for the velocity covariance, not only for settle_frames");
    check(std_at_valid > 0 && std_at_valid <= 2.0 * 0.0629 + 1e-4, "valid once the velocity std is within the bound");
}

// Normal flight: the vehicle's own truth from a session (flight_truth.bin, its timestamps with the vehicle process's
// jitter) through 0.5 mm mocap noise. Frames gated, re-acquisitions and the largest fused d2 are reported; the same
// without the timestamp term in the gate shows why it is there.
void test_normal_flight(const char *path) {
    std::ifstream in(path, std::ios::binary);
    std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    check(in.good() || in.eof(), std::string("read ") + path);
    const std::size_t n = bytes.size() / 16;
    check(n > 1000 && bytes.size() % 16 == 0, "flight truth has whole 16-byte records");
    for (const double jitter : {Config().timestamp_jitter_s, 0.0}) {
        Config cfg;
        cfg.timestamp_jitter_s = jitter;
        BodyFilter f(cfg);
        std::mt19937_64 rng(61);
        std::vector<double> d2;
        int64_t invalid_settled = 0;
        for (std::size_t i = 0; i < n; ++i) {
            uint32_t us = 0;
            float p[3];
            std::memcpy(&us, &bytes[16 * i], 4);  // little-endian, as every target here
            std::memcpy(p, &bytes[16 * i + 4], 12);
            const Verdict v = f.update(noisy(kT0 + us, Eigen::Vector3d(p[0], p[1], p[2]), rng));
            if (v == Verdict::accepted && f.current().initialised && !f.current().settling) {
                d2.push_back(f.current().innovation_d2);
                invalid_settled += !f.current().valid;
            }
        }
        const nc_est::Counters &c = f.counters();
        std::sort(d2.begin(), d2.end());
        double mean = 0;
        for (const double x : d2) mean += x / static_cast<double>(d2.size());
        std::printf("measured normal_flight%s frames=%zu episodes=%lld gated=%lld reacquisitions=%lld "
                    "d2_mean=%.2f d2_p999=%.1f fused_d2_max=%.1f gate_d2=%.0f\n",
                    jitter > 0 ? "" : "_without_timestamp_term", n, static_cast<long long>(c.initialisations),
                    static_cast<long long>(c.gated), static_cast<long long>(c.reacquisitions), mean,
                    d2[static_cast<std::size_t>(0.999 * static_cast<double>(d2.size() - 1))], c.fused_d2_max,
                    cfg.gate_d2);
        if (jitter > 0) {
            check(c.gated <= static_cast<int64_t>(n / 1000) && c.reacquisitions == 0,
                  "normal flight: at most 1 frame in 1000 gated, no re-acquisition");
            check(invalid_settled == 0, "normal flight: settled estimates stay valid");
        }
    }
}

}  // namespace

int main(int argc, char **argv) {
    test_decode();
    test_tracking();
    test_body_rates();
    test_short_dropout();
    test_long_dropout();
    test_rejections();
    test_extreme_timestamps();
    test_declared_reset();
    test_undeclared_jump();
    test_outliers();
    test_settling_covariance();
    if (argc > 1) {
        test_normal_flight(argv[1]);
    } else {
        std::printf("skipped normal_flight: no flight truth file given (nc_estimator_test FLIGHT_TRUTH)\n");
    }
    std::printf("%d checks, %d failures\n", checks, failures);
    return failures == 0 ? 0 : 1;
}
