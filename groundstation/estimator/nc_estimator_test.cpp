// Unit tests of the filter core (kalman.hpp), run plain and under ASan/UBSan by tests/test_estimator.py.
// Prints one "measured ..." line per quantity and "FAIL ..." per failed check; exits 1 if any check failed.
#include "kalman.hpp"
#include "mocap_decode.hpp"
#include "nclcm/heartbeat_t.hpp"

#include <cmath>
#include <cstdio>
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
    check(e.valid && e.initialised && c.initialisations == 2, "a fresh frame re-initialises and revalidates");
    check((e.position_m - s.p).norm() < 1e-6 && e.velocity_m_s.norm() == 0.0, "re-initialised at the fresh frame");
    check(c.dropouts == 1 && c.frames_missed == 49, "one dropout of 49 frames counted");
    check(c.rejected == 49 && c.rejected_tracking == 49, "tracking-lost frames counted");
    feed(f, 251, 400, rng);
    check(f.current().valid && (f.current().position_m - figure_eight(seconds(kT0 + 399 * kPeriodUs)).p).norm() < 5e-3,
          "tracks again after re-initialisation");
    // A restarted source (timestamps back in time) is accepted once the filter is invalid.
    check(!f.check(kT0 + 399 * kPeriodUs + 200000), "invalid after a second timeout");
    check(f.update(frame_at(kT0, Eigen::Vector3d(1, 2, 3))) == Verdict::accepted, "restarted source accepted");
    check(f.current().valid, "valid after the restart");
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
    check(f.predict(hi).valid == false && f.predict(lo).valid, "prediction across the whole int64 range");
    check(!f.check(hi), "invalid at INT64_MAX");
    check(f.update(frame_at(hi, Eigen::Vector3d(1, 0, 1))) == Verdict::accepted, "frame at INT64_MAX re-initialises");
    check(f.update(frame_at(hi, Eigen::Vector3d(1, 0, 1))) == Verdict::non_increasing_time, "nothing after INT64_MAX");
    check(f.update(frame_at(0, Eigen::Vector3d(1, 0, 1))) == Verdict::non_increasing_time, "no jump back while valid");
    const Estimate e = f.predict(lo);
    check(e.valid && e.position_m.allFinite() && e.velocity_m_s.allFinite() && e.position_variance_m2.allFinite(),
          "finite state after the extremes");
    std::printf("measured extreme_timestamps accepted=%lld rejected=%lld initialisations=%lld\n",
                static_cast<long long>(f.counters().accepted), static_cast<long long>(f.counters().rejected),
                static_cast<long long>(f.counters().initialisations));
}

}  // namespace

int main() {
    test_decode();
    test_tracking();
    test_body_rates();
    test_short_dropout();
    test_long_dropout();
    test_rejections();
    test_extreme_timestamps();
    std::printf("%d checks, %d failures\n", checks, failures);
    return failures == 0 ? 0 : 1;
}
