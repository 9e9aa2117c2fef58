// Decoding of NC_MOCAP messages for the estimator: raw bytes in, one body's Frame out. Anything that is not a
// well-formed nclcm::mocap_frame_t (random bytes, truncation, a wrong fingerprint, an absurd body count) is
// reported as malformed, never thrown and never allowed to allocate without bound.
#pragma once

#include <cstddef>
#include <cstdint>
#include <exception>

#include "kalman.hpp"
#include "nclcm/mocap_frame_t.hpp"

namespace nc_est {

enum class Decoded { ok, malformed, body_absent };

// Size of an encoded mocap_frame_t without its bodies: fingerprint, utime, seq, frame_number, latency_s,
// num_bodies; and per body: body_id, position (3 floats), quaternion (4 floats), tracking_valid.
constexpr std::size_t kMocapHeaderBytes = 8 + 8 + 8 + 8 + 8 + 4;
constexpr std::size_t kMocapBodyBytes = 4 + 3 * 4 + 4 * 4 + 1;

inline Decoded decode_mocap(const void *data, std::size_t size, int32_t body_id, nclcm::mocap_frame_t &msg,
                            Frame &out) {
    if (data == nullptr || size < kMocapHeaderBytes || size > static_cast<std::size_t>(INT32_MAX)) {
        return Decoded::malformed;
    }
    // The generated decoder resizes its vectors to num_bodies before checking the length (a negative count
    // throws, a huge one allocates gigabytes): check the count against the bytes first.
    const auto *b = static_cast<const uint8_t *>(data) + (kMocapHeaderBytes - 4);
    const int64_t num_bodies = static_cast<int32_t>((static_cast<uint32_t>(b[0]) << 24) |
                                                    (static_cast<uint32_t>(b[1]) << 16) |
                                                    (static_cast<uint32_t>(b[2]) << 8) | static_cast<uint32_t>(b[3]));
    if (num_bodies < 0 || static_cast<std::size_t>(num_bodies) > (size - kMocapHeaderBytes) / kMocapBodyBytes) {
        return Decoded::malformed;
    }
    try {
        if (msg.decode(data, 0, static_cast<int>(size)) < 0) return Decoded::malformed;
    } catch (const std::exception &) {
        return Decoded::malformed;
    }
    if (msg.num_bodies != num_bodies) return Decoded::malformed;
    for (int32_t i = 0; i < msg.num_bodies; ++i) {
        if (msg.body_id[i] != body_id) continue;
        out.utime = msg.utime;
        out.tracking_valid = msg.tracking_valid[i] != 0;
        for (int k = 0; k < 3; ++k) out.position_m[k] = static_cast<double>(msg.position_m[i][k]);
        for (int k = 0; k < 4; ++k) out.quaternion_wxyz[k] = static_cast<double>(msg.quaternion_wxyz[i][k]);
        return Decoded::ok;
    }
    return Decoded::body_absent;
}

}  // namespace nc_est
