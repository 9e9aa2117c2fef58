// nc_estimator: the ground station's state estimator process (groundstation.md section 1). NC_MOCAP frames in,
// NC_ESTIMATE out on every accepted frame (immediately: the mocap -> command chain must stay well under 2 ms),
// predicted estimates at --rate-hz while frames are missing, invalid after --coast-timeout-s, and a 10 Hz
// NC_HEARTBEAT. Frames outside the innovation gate are not fused; NC_EPISODE (a declared jump) re-initialises the
// filter. One thread: ppoll on the LCM file descriptor with a timeout to the next timer deadline.
#include <poll.h>
#include <signal.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include <lcm/lcm.h>

#include "kalman.hpp"
#include "mocap_decode.hpp"
#include "nclcm/episode_reset_t.hpp"
#include "nclcm/heartbeat_t.hpp"
#include "nclcm/mocap_frame_t.hpp"
#include "nclcm/state_estimate_t.hpp"

namespace {

struct Options {
    std::string lcm_url = "udpm://239.255.76.67:7667?ttl=0";
    int32_t body_id = 1;
    double rate_hz = 200.0;           // the mocap's nominal frame rate, and the coasting publication rate
    double coast_timeout_s = 0.1;     // DEFAULT: groundstation.md section 5 (mocap stale after 100 ms)
    double position_noise_m = 0.0005; // DEFAULT: a calibrated OptiTrack volume, as params.toml's simulated mocap
    // DEFAULT 10 m/s^2 (about 1 g of unmodelled acceleration per 5 ms frame): a racing-class pursuer manoeuvres at
    // 2-4 g with jerks of ~100 m/s^3. Measured on the core tests with 0.5 mm noise at 200 Hz: 2 m/s^2 lags
    // (0.4 m/s velocity RMS in a 20 m/s^2 turn), 40 m/s^2 passes the noise through (0.16 m/s on a gentle
    // figure-eight); 10 gives 0.07 m/s on the figure-eight and 0.17 m/s in the hard turn.
    double acceleration_noise_m_s2 = 10.0;
    double rate_filter_s = 0.01;      // DEFAULT: two frames; halves the finite-difference noise of the rates
    // DEFAULTS of the gate, settling and re-acquisition: kalman.hpp's Config, reasons in README.md.
    double gate_d2 = nc_est::Config().gate_d2;
    double timestamp_jitter_s = nc_est::Config().timestamp_jitter_s;
    int32_t settle_frames = nc_est::Config().settle_frames;
    int32_t reacquire_frames = nc_est::Config().reacquire_frames;
};

void usage(FILE *out) {
    std::fprintf(out,
                 "usage: nc_estimator [options]\n"
                 "  NC_MOCAP (nclcm::mocap_frame_t) and NC_EPISODE (declared jumps) in; NC_ESTIMATE\n"
                 "  (nclcm::state_estimate_t) and NC_HEARTBEAT out.\n"
                 "  --lcm-url URL                  LCM provider (default udpm://239.255.76.67:7667?ttl=0)\n"
                 "  --body-id N                    rigid body to track (default 1)\n"
                 "  --rate-hz HZ                   nominal mocap rate and coasting publication rate (default 200)\n"
                 "  --coast-timeout-s S            invalid after this long without a valid frame (default 0.1)\n"
                 "  --position-noise-m M           mocap position noise, 1 sigma (default 0.0005)\n"
                 "  --acceleration-noise-m-s2 A    white-noise acceleration, 1 sigma per nominal frame (default 10)\n"
                 "  --rate-filter-s S              body-rate low-pass time constant, 0 = off (default 0.01)\n"
                 "  --gate-d2 D2                   innovation gate: squared Mahalanobis distance (default 200)\n"
                 "  --timestamp-jitter-s S         frame timestamp uncertainty, 1 sigma, in the gate (default 0.001)\n"
                 "  --settle-frames N              invalid after a (re)initialisation: N frames fused (default 10)\n"
                 "  --reacquire-frames K           re-initialise on K consecutive gated frames that agree (default 5)\n"
                 "  --help                         this text\n"
                 "Exits 0 on SIGTERM/SIGINT, printing its counters as one JSON line on stdout; 2 on bad options;\n"
                 "1 if LCM cannot be opened.\n");
}

[[noreturn]] void bad_option(const std::string &message) {
    std::fprintf(stderr, "nc_estimator: %s (see --help)\n", message.c_str());
    std::exit(2);
}

std::string number(double v) {
    char text[32];
    std::snprintf(text, sizeof text, "%g", v);
    return text;
}

double parse_double(const std::string &name, const std::string &text, double lo, double hi, bool lo_inclusive) {
    errno = 0;
    char *end = nullptr;
    const double v = std::strtod(text.c_str(), &end);
    if (text.empty() || end == nullptr || *end != '\0' || errno == ERANGE || !std::isfinite(v)) {
        bad_option(name + ": '" + text + "' is not a finite number");
    }
    if ((lo_inclusive ? v < lo : v <= lo) || v > hi) {
        bad_option(name + ": " + text + " is outside " + (lo_inclusive ? "[" : "(") + number(lo) + ", " + number(hi) +
                   "]");
    }
    return v;
}

int32_t parse_int32(const std::string &name, const std::string &text) {
    errno = 0;
    char *end = nullptr;
    const long long v = std::strtoll(text.c_str(), &end, 10);
    if (text.empty() || end == nullptr || *end != '\0' || errno == ERANGE || v < std::numeric_limits<int32_t>::min() ||
        v > std::numeric_limits<int32_t>::max()) {
        bad_option(name + ": '" + text + "' is not a 32-bit integer");
    }
    return static_cast<int32_t>(v);
}

int32_t parse_count(const std::string &name, const std::string &text, int32_t lo, int32_t hi) {
    const int32_t v = parse_int32(name, text);
    if (v < lo || v > hi) bad_option(name + ": " + text + " is outside [" + std::to_string(lo) + ", " +
                                     std::to_string(hi) + "]");
    return v;
}

Options parse_options(int argc, char **argv) {
    Options o;
    for (int i = 1; i < argc; ++i) {
        std::string arg = argv[i];
        if (arg == "--help" || arg == "-h") {
            usage(stdout);
            std::exit(0);
        }
        std::string value;
        const std::size_t eq = arg.find('=');
        if (arg.rfind("--", 0) == 0 && eq != std::string::npos) {
            value = arg.substr(eq + 1);
            arg = arg.substr(0, eq);
        } else if (i + 1 < argc) {
            value = argv[++i];
        } else if (arg.rfind("--", 0) == 0) {
            bad_option(arg + " needs a value");
        }
        if (arg == "--lcm-url") {
            if (value.find("://") == std::string::npos) bad_option("--lcm-url: '" + value + "' is not provider://...");
            o.lcm_url = value;
        } else if (arg == "--body-id") {
            o.body_id = parse_int32(arg, value);
        } else if (arg == "--rate-hz") {
            o.rate_hz = parse_double(arg, value, 0.0, 10000.0, false);
        } else if (arg == "--coast-timeout-s") {
            o.coast_timeout_s = parse_double(arg, value, 0.0, 3600.0, false);
        } else if (arg == "--position-noise-m") {
            o.position_noise_m = parse_double(arg, value, 0.0, 10.0, false);
        } else if (arg == "--acceleration-noise-m-s2") {
            o.acceleration_noise_m_s2 = parse_double(arg, value, 0.0, 1e4, false);
        } else if (arg == "--rate-filter-s") {
            o.rate_filter_s = parse_double(arg, value, 0.0, 10.0, true);
        } else if (arg == "--gate-d2") {
            o.gate_d2 = parse_double(arg, value, 0.0, 1e12, false);
        } else if (arg == "--timestamp-jitter-s") {
            o.timestamp_jitter_s = parse_double(arg, value, 0.0, 1.0, true);
        } else if (arg == "--settle-frames") {
            o.settle_frames = parse_count(arg, value, 1, 100000);
        } else if (arg == "--reacquire-frames") {
            o.reacquire_frames = parse_count(arg, value, 1, 100000);
        } else {
            bad_option("unknown option '" + arg + "'");
        }
    }
    return o;
}

volatile sig_atomic_t g_stop = 0;
void on_signal(int) { g_stop = 1; }

int64_t clock_us(clockid_t id) {
    timespec ts{};
    clock_gettime(id, &ts);
    return static_cast<int64_t>(ts.tv_sec) * 1000000 + ts.tv_nsec / 1000;
}
int64_t realtime_us() { return clock_us(CLOCK_REALTIME); }  // what every process stamps with
int64_t monotonic_us() { return clock_us(CLOCK_MONOTONIC); }  // elapsed times and deadlines

constexpr int64_t kHeartbeatPeriodUs = 100000;  // 10 Hz
constexpr int64_t kNever = std::numeric_limits<int64_t>::max();

class Estimator {
public:
    // The C API throughout: a raw subscription hands over the bytes (decoded here, malformed ones counted), and
    // it avoids lcm-cpp's pointer-to-member dispatch, which GCC 12's -fsanitize=vptr instruments wrongly (the
    // sanitised build of this process crashes in lcm::LCMMHUntypedSubscription::cb_func; the C path is clean).
    Estimator(lcm_t *lc, const Options &o) : lc_(lc), opt_(o), filter_(make_config(o)) {
        period_us_ = std::max<int64_t>(1, std::llround(1e6 / o.rate_hz));
        subscribed_ = lcm_subscribe(lc_, "NC_MOCAP", &Estimator::on_mocap_cb, this) != nullptr &&
                      lcm_subscribe(lc_, "NC_EPISODE", &Estimator::on_episode_cb, this) != nullptr;
    }

    bool subscribed() const { return subscribed_; }

    void run() {
        const int fd = lcm_get_fileno(lc_);
        sigset_t unblocked;
        sigset_t blocked;
        sigemptyset(&blocked);
        sigaddset(&blocked, SIGTERM);
        sigaddset(&blocked, SIGINT);
        sigprocmask(SIG_BLOCK, &blocked, &unblocked);  // delivered only inside ppoll: no lost wake-up
        sigdelset(&unblocked, SIGTERM);
        sigdelset(&unblocked, SIGINT);
        next_heartbeat_ = monotonic_us();
        while (!g_stop) {
            const int64_t now = monotonic_us();
            if (now >= next_heartbeat_) {
                publish_heartbeat(now);
                next_heartbeat_ += kHeartbeatPeriodUs;
                if (next_heartbeat_ <= now) next_heartbeat_ = now + kHeartbeatPeriodUs;
            }
            if (now >= next_coast_) {
                publish_coasting(now);
                next_coast_ += period_us_;
                if (next_coast_ <= now) next_coast_ = now + period_us_;
            }
            const int64_t wait = std::max<int64_t>(0, std::min(next_heartbeat_, next_coast_) - monotonic_us());
            timespec ts{};
            ts.tv_sec = static_cast<time_t>(wait / 1000000);
            ts.tv_nsec = static_cast<long>((wait % 1000000) * 1000);
            pollfd pfd{fd, POLLIN, 0};
            const int ready = ppoll(&pfd, 1, &ts, &unblocked);
            if (ready > 0 && (pfd.revents & POLLIN)) {
                if (lcm_handle_timeout(lc_, 0) < 0) ++lcm_errors_;
            } else if (ready < 0 && errno != EINTR) {
                ++lcm_errors_;
            }
        }
    }

    void print_counters() const {
        const nc_est::Counters &c = filter_.counters();
        std::printf("{\"process\": \"estimator\", \"frames\": %" PRId64 ", \"accepted\": %" PRId64
                    ", \"rejected\": %" PRId64 ", \"rejected_tracking\": %" PRId64 ", \"rejected_non_finite\": %" PRId64
                    ", \"rejected_quaternion\": %" PRId64 ", \"rejected_time\": %" PRId64
                    ", \"body_absent\": %" PRId64 ", \"malformed\": %" PRId64 ", \"dropouts\": %" PRId64
                    ", \"frames_missed\": %" PRId64 ", \"initialisations\": %" PRId64 ", \"invalidations\": %" PRId64
                    ", \"gated\": %" PRId64 ", \"settle_restarts\": %" PRId64 ", \"resets\": %" PRId64
                    ", \"reacquisitions\": %" PRId64 ", \"settled\": %" PRId64 ", \"fused_d2_max\": %.1f"
                    ", \"episode_messages\": %" PRId64 ", \"episode_repeated\": %" PRId64
                    ", \"malformed_episode\": %" PRId64
                    ", \"estimates_published\": %" PRId64 ", \"coasting_estimates\": %" PRId64
                    ", \"heartbeats\": %" PRId64 ", \"lcm_errors\": %" PRId64
                    ", \"receive_to_publish_us_mean\": %.1f, \"receive_to_publish_us_max\": %" PRId64 "}\n",
                    frames_, c.accepted, rejected(), c.rejected_tracking, c.rejected_non_finite, c.rejected_quaternion,
                    c.rejected_time, body_absent_, malformed_, c.dropouts, c.frames_missed, c.initialisations,
                    c.invalidations, c.gated, c.settle_restarts, c.resets, c.reacquisitions, c.settled,
                    c.fused_d2_max, episode_messages_, episode_repeated_, malformed_episode_, estimates_,
                    coasting_estimates_, heartbeats_, lcm_errors_,
                    c.accepted > 0 ? static_cast<double>(latency_sum_us_) / static_cast<double>(c.accepted) : 0.0,
                    latency_max_us_);
        std::fflush(stdout);
    }

private:
    static nc_est::Config make_config(const Options &o) {
        nc_est::Config c;
        c.position_noise_m = o.position_noise_m;
        c.acceleration_noise_m_s2 = o.acceleration_noise_m_s2;
        c.rate_filter_s = o.rate_filter_s;
        c.coast_timeout_s = o.coast_timeout_s;
        c.nominal_rate_hz = o.rate_hz;
        c.gate_d2 = o.gate_d2;
        c.timestamp_jitter_s = o.timestamp_jitter_s;
        c.settle_frames = o.settle_frames;
        c.reacquire_frames = o.reacquire_frames;
        return c;
    }

    int64_t rejected() const { return filter_.counters().rejected + body_absent_; }

    static void on_mocap_cb(const lcm_recv_buf_t *rbuf, const char *, void *self) {
        static_cast<Estimator *>(self)->on_mocap(rbuf);
    }
    static void on_episode_cb(const lcm_recv_buf_t *rbuf, const char *, void *self) {
        static_cast<Estimator *>(self)->on_episode(rbuf);
    }

    // A declared jump: the vehicle goes to a new spawn between two frames. The filter re-initialises on the next
    // frame and stays invalid until settled; an invalid estimate goes out at once so that nobody acts on the old
    // one meanwhile. A repeated episode number moves nothing (the vehicle ignores it too) and is only counted.
    void on_episode(const lcm_recv_buf_t *rbuf) {
        nclcm::episode_reset_t msg;
        if (rbuf->data_size > static_cast<uint32_t>(INT32_MAX) ||
            msg.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) < 0) {
            ++malformed_;
            ++malformed_episode_;
            return;
        }
        ++episode_messages_;
        if (have_episode_ && msg.episode == last_episode_) {
            ++episode_repeated_;
            return;
        }
        have_episode_ = true;
        last_episode_ = msg.episode;
        filter_.declare_reset();
        if (filter_.has_state()) {
            const int64_t now = monotonic_us();
            publish(filter_.predict(source_now(now)), realtime_us());
            ++coasting_estimates_;
        }
    }

    void on_mocap(const lcm_recv_buf_t *rbuf) {
        nc_est::Frame frame;
        const nc_est::Decoded d = nc_est::decode_mocap(rbuf->data, rbuf->data_size, opt_.body_id, scratch_, frame);
        if (d == nc_est::Decoded::malformed) {
            ++malformed_;
            return;
        }
        ++frames_;
        if (d == nc_est::Decoded::body_absent) {
            ++body_absent_;
            return;
        }
        if (filter_.update(frame) != nc_est::Verdict::accepted) return;
        const int64_t now = monotonic_us();
        last_accepted_mono_ = now;
        next_coast_ = now + period_us_ + period_us_ / 2;  // a frame later than 1.5 periods: start coasting
        publish(filter_.current(), frame.utime);
        // Socket receipt (LCM's recv_utime, CLOCK_REALTIME) to the estimate handed to the socket.
        const int64_t spent = realtime_us() - rbuf->recv_utime;
        latency_sum_us_ += spent;
        latency_max_us_ = std::max(latency_max_us_, spent);
    }

    // The filter's (source) clock now: the last frame's time plus the time elapsed here since it arrived.
    // Saturating: a frame may carry any int64 timestamp.
    int64_t source_now(int64_t mono_now) const {
        int64_t t = 0;
        if (__builtin_add_overflow(filter_.last_utime(), mono_now - last_accepted_mono_, &t)) {
            t = std::numeric_limits<int64_t>::max();
        }
        return t;
    }

    void publish_coasting(int64_t mono_now) {
        if (!filter_.has_state()) {
            next_coast_ = kNever;
            return;
        }
        const int64_t t = source_now(mono_now);
        filter_.check(t);
        ++coasting_estimates_;
        publish(filter_.predict(t), realtime_us());
    }

    void publish(const nc_est::Estimate &e, int64_t utime) {
        const nc_est::Counters &c = filter_.counters();
        nclcm::state_estimate_t m;
        m.utime = utime;
        m.seq = estimate_seq_++;
        m.body_id = opt_.body_id;
        for (int i = 0; i < 3; ++i) {
            m.position_m[i] = e.position_m[i];
            m.velocity_m_s[i] = e.velocity_m_s[i];
            m.body_rate_rad_s[i] = e.body_rate_rad_s[i];
            m.position_variance_m2[i] = e.position_variance_m2[i];
            m.velocity_variance_m2_s2[i] = e.velocity_variance_m2_s2[i];
        }
        for (int i = 0; i < 4; ++i) m.quaternion_wxyz[i] = e.quaternion_wxyz[i];
        m.valid = e.valid;
        m.last_mocap_utime = e.last_mocap_utime;
        m.settling = e.settling;
        m.gated_frames = c.gated;
        m.resets = c.resets;
        m.reacquisitions = c.reacquisitions;
        m.innovation_d2 = e.innovation_d2;
        publish_message("NC_ESTIMATE", m);
        ++estimates_;
    }

    void publish_heartbeat(int64_t mono_now) {
        nclcm::heartbeat_t hb;
        hb.utime = realtime_us();
        hb.seq = heartbeat_seq_++;
        hb.process = "estimator";
        hb.pid = static_cast<int32_t>(getpid());
        char state[64];
        if (!filter_.has_state()) {
            hb.health = 2;
            std::snprintf(state, sizeof state, "invalid: no mocap yet");
        } else {
            const double age = 1e-6 * static_cast<double>(mono_now - last_accepted_mono_);
            const bool valid = filter_.check(source_now(mono_now));
            if (filter_.reset_pending()) {
                hb.health = 2;
                std::snprintf(state, sizeof state, "invalid: reset, waiting for a frame");
            } else if (filter_.settling() && age <= opt_.coast_timeout_s) {
                hb.health = 2;
                std::snprintf(state, sizeof state, "invalid: settling %d/%d frames", filter_.settle_count(),
                              opt_.settle_frames);
            } else if (!valid) {
                hb.health = 2;
                std::snprintf(state, sizeof state, "invalid: no mocap for %.2f s", age);
            } else if (mono_now - last_accepted_mono_ > period_us_ + period_us_ / 2) {
                hb.health = 1;
                std::snprintf(state, sizeof state, "coasting %.3f s", age);
            } else {
                hb.health = 0;
                std::snprintf(state, sizeof state, "valid");
            }
        }
        const nc_est::Counters &c = filter_.counters();
        char detail[160];
        std::snprintf(detail, sizeof detail, "%s; gated %" PRId64 ", resets %" PRId64 ", reacquired %" PRId64, state,
                      c.gated, c.resets, c.reacquisitions);
        hb.detail = detail;
        hb.messages_dropped = malformed_ + rejected() + c.gated;
        publish_message("NC_HEARTBEAT", hb);
        ++heartbeats_;
    }

    template <class Message>
    void publish_message(const char *channel, const Message &m) {
        const int size = m.getEncodedSize();
        if (size > static_cast<int>(buffer_.size())) buffer_.resize(static_cast<std::size_t>(size));
        if (m.encode(buffer_.data(), 0, size) != size ||
            lcm_publish(lc_, channel, buffer_.data(), static_cast<unsigned int>(size)) != 0) {
            ++lcm_errors_;
        }
    }

    lcm_t *lc_;
    bool subscribed_ = false;
    std::vector<uint8_t> buffer_ = std::vector<uint8_t>(512);  // encode buffer, reused (no allocation per frame)
    Options opt_;
    nc_est::BodyFilter filter_;
    nclcm::mocap_frame_t scratch_;
    int64_t period_us_ = 5000;
    int64_t last_accepted_mono_ = 0;
    int64_t next_coast_ = kNever;
    int64_t next_heartbeat_ = 0;
    int64_t estimate_seq_ = 0, heartbeat_seq_ = 0;
    int64_t frames_ = 0, malformed_ = 0, body_absent_ = 0, estimates_ = 0, coasting_estimates_ = 0, heartbeats_ = 0;
    int64_t lcm_errors_ = 0;
    int64_t episode_messages_ = 0, episode_repeated_ = 0, malformed_episode_ = 0;
    bool have_episode_ = false;
    int32_t last_episode_ = 0;
    int64_t latency_sum_us_ = 0, latency_max_us_ = 0;
};

}  // namespace

int main(int argc, char **argv) {
    const Options opt = parse_options(argc, argv);
    struct sigaction sa {};
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, nullptr);
    sigaction(SIGINT, &sa, nullptr);
    lcm_t *lc = lcm_create(opt.lcm_url.c_str());
    if (lc == nullptr) {
        std::fprintf(stderr, "nc_estimator: cannot open LCM at '%s' (udpm needs a multicast route)\n",
                     opt.lcm_url.c_str());
        return 1;
    }
    std::fprintf(stderr,
                 "nc_estimator: body %d on %s, %.1f Hz, coast timeout %.3f s, position noise %.4g m, acceleration "
                 "noise %.4g m/s^2, rate filter %.4g s, gate d2 %.4g (timestamp jitter %.4g s), settle %d frames, "
                 "reacquire after %d\n",
                 opt.body_id, opt.lcm_url.c_str(), opt.rate_hz, opt.coast_timeout_s, opt.position_noise_m,
                 opt.acceleration_noise_m_s2, opt.rate_filter_s, opt.gate_d2, opt.timestamp_jitter_s, opt.settle_frames,
                 opt.reacquire_frames);
    {
        Estimator estimator(lc, opt);
        if (!estimator.subscribed()) {
            std::fprintf(stderr, "nc_estimator: cannot subscribe NC_MOCAP / NC_EPISODE\n");
            lcm_destroy(lc);
            return 1;
        }
        estimator.run();
        estimator.print_counters();
    }
    lcm_destroy(lc);
    return 0;
}
