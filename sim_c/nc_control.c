#include "nc_control.h"

#include <math.h>

#ifdef NC_SIM_FLOAT32
#define SQRT sqrtf
#define COS cosf
#define SIN sinf
#define ATAN2 atan2f
#define FMOD fmodf
#define FLOOR floorf
#else
#define SQRT sqrt
#define COS cos
#define SIN sin
#define ATAN2 atan2
#define FMOD fmod
#define FLOOR floor
#endif
#define EPS ((nc_real)1e-9)
#define PI ((nc_real)3.14159265358979323846)

typedef struct {
    nc_real size_xy, height, zone_xy, zone_height, body_radius, kp, kv, speed, apf_influence, apf_gain;
} nc_arena;

static nc_arena nc_arena_of(int large)
{
    nc_arena a;
    if (large) {
        a = (nc_arena){NC_ARENA_LARGE_SIZE_XY_M, NC_ARENA_LARGE_HEIGHT_M, NC_ARENA_LARGE_EVADER_ZONE_XY_M,
                       NC_ARENA_LARGE_EVADER_ZONE_HEIGHT_M, NC_ARENA_LARGE_BODY_RADIUS_M,
                       NC_ARENA_LARGE_POSITION_SCALE_M, NC_ARENA_LARGE_VELOCITY_SCALE_M_S,
                       NC_ARENA_LARGE_HEURISTIC_SPEED_M_S, NC_ARENA_LARGE_APF_INFLUENCE_M, NC_ARENA_LARGE_APF_GAIN_M3};
    } else {
        a = (nc_arena){NC_ARENA_SMALL_SIZE_XY_M, NC_ARENA_SMALL_HEIGHT_M, NC_ARENA_SMALL_EVADER_ZONE_XY_M,
                       NC_ARENA_SMALL_EVADER_ZONE_HEIGHT_M, NC_ARENA_SMALL_BODY_RADIUS_M,
                       NC_ARENA_SMALL_POSITION_SCALE_M, NC_ARENA_SMALL_VELOCITY_SCALE_M_S,
                       NC_ARENA_SMALL_HEURISTIC_SPEED_M_S, NC_ARENA_SMALL_APF_INFLUENCE_M, NC_ARENA_SMALL_APF_GAIN_M3};
    }
    return a;
}

static nc_real nc_norm(const nc_real v[3]) { return SQRT(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }
static nc_real nc_max(nc_real a, nc_real b) { return a > b ? a : b; }
static nc_real nc_min(nc_real a, nc_real b) { return a < b ? a : b; }
static nc_real nc_clip(nc_real x, nc_real lo, nc_real hi) { return x < lo ? lo : (x > hi ? hi : x); }

static void nc_cross3(const nc_real a[3], const nc_real b[3], nc_real out[3])
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

static void nc_saturate(nc_real v[3], nc_real limit)
{
    nc_real scale = nc_min(1, limit / nc_max(nc_norm(v), EPS));
    for (int i = 0; i < 3; i++) v[i] *= scale;
}

static void nc_normalise(nc_real v[3])
{
    nc_real n = nc_max(nc_norm(v), EPS);
    for (int i = 0; i < 3; i++) v[i] /= n;
}

void nc_se3_command(const nc_real p[3], const nc_real v[3], const nc_real rot[9], const nc_se3_reference *ref,
                    nc_se3_mode mode, nc_real command[4])
{
    const nc_real kp[3] = {NC_SE3_POSITION_GAIN_1_S2_0, NC_SE3_POSITION_GAIN_1_S2_1, NC_SE3_POSITION_GAIN_1_S2_2};
    const nc_real kv[3] = {NC_SE3_VELOCITY_GAIN_1_S_0, NC_SE3_VELOCITY_GAIN_1_S_1, NC_SE3_VELOCITY_GAIN_1_S_2};
    nc_real a[3];
    for (int i = 0; i < 3; i++) {
        if (mode == NC_SE3_POSITION)
            a[i] = -kp[i] * (p[i] - ref->position_m[i]) - kv[i] * (v[i] - ref->velocity_m_s[i]) + ref->accel_m_s2[i];
        else if (mode == NC_SE3_VELOCITY)
            a[i] = kv[i] * (ref->velocity_m_s[i] - v[i]);
        else
            a[i] = ref->accel_m_s2[i];
    }
    nc_saturate(a, NC_SE3_ACCEL_MAX_M_S2);
    nc_real t[3] = {a[0], a[1], a[2] + (nc_real)NC_SIM_GRAVITY_M_S2};
#if NC_SE3_TILT_LIMIT_ENABLED
    {
        nc_real vertical = nc_max(t[2], EPS), limit = vertical * (nc_real)tan(NC_SE3_TILT_MAX_RAD);
        nc_real nh = nc_max(SQRT(t[0] * t[0] + t[1] * t[1]), EPS), s = nc_min(1, limit / nh);
        t[0] *= s;
        t[1] *= s;
        t[2] = vertical;
    }
#endif
    nc_real collective = t[0] * rot[2] + t[1] * rot[5] + t[2] * rot[8]; /* on the body z axis (column 2) */
    nc_real b3[3] = {t[0], t[1], t[2]}, c1[3] = {COS(ref->yaw_rad), SIN(ref->yaw_rad), 0}, b2[3], b1[3];
    nc_normalise(b3);
    nc_cross3(b3, c1, b2);
    nc_normalise(b2);
    nc_cross3(b2, b3, b1);
    nc_real rd[9] = {b1[0], b2[0], b3[0], b1[1], b2[1], b3[1], b1[2], b2[2], b3[2]}; /* columns b1 b2 b3 */
    /* err = 0.5 (Rd^T R - R^T Rd); e_R = vee(err) */
    nc_real e[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            nc_real x = 0, y = 0;
            for (int k = 0; k < 3; k++) {
                x += rd[k * 3 + i] * rot[k * 3 + j];
                y += rot[k * 3 + i] * rd[k * 3 + j];
            }
            e[i * 3 + j] = (nc_real)0.5 * (x - y);
        }
    const nc_real e_rot[3] = {e[7], e[2], e[3]};
    const nc_real kr = NC_SE3_ATTITUDE_GAIN_1_S;
    nc_real raw[4] = {collective, -kr * e_rot[0], -kr * e_rot[1], -kr * e_rot[2] + ref->yaw_rate_rad_s};
    nc_quad_clip_command(raw, command);
}

typedef struct {
    nc_real position[3], velocity[3], rot[9], offset[3], rel_velocity[3];
} nc_decoded;

static nc_decoded nc_decode(const nc_arena *a, const nc_real obs[24])
{
    nc_decoded d;
    nc_real w[6];
    for (int i = 0; i < 6; i++) w[i] = obs[18 + i] * a->kp;
    d.position[0] = (nc_real)0.5 * (w[1] - w[0]);
    d.position[1] = (nc_real)0.5 * (w[3] - w[2]);
    d.position[2] = w[5];
    for (int i = 0; i < 3; i++) {
        d.velocity[i] = obs[i] * a->kv;
        d.offset[i] = obs[12 + i] * a->kp;
        d.rel_velocity[i] = obs[15 + i] * a->kv;
    }
    for (int i = 0; i < 9; i++) d.rot[i] = obs[3 + i];
    return d;
}

static nc_real nc_heading(const nc_real rot[9]) { return ATAN2(rot[3], rot[0]); }

static nc_real nc_wrap(nc_real angle)
{
    /* Python's (angle + pi) % (2 pi) - pi: a floored modulo */
    nc_real x = angle + PI, m = 2 * PI;
    return x - m * FLOOR(x / m) - PI;
}

static nc_real nc_net_yaw(const nc_decoded *d)
{
    nc_real psi = nc_heading(d->rot), target = ATAN2(d->offset[1], d->offset[0]);
    nc_real step = NC_BASELINES_PURSUER_YAW_STEP_MAX_RAD;
    return psi + nc_clip(nc_wrap(target - psi), -step, step);
}

static void nc_apf_velocity(const nc_arena *a, const nc_real p[3], const nc_real offset[3], nc_real out[3])
{
    nc_real sq = offset[0] * offset[0] + offset[1] * offset[1] + offset[2] * offset[2];
    nc_real away[3];
    for (int i = 0; i < 3; i++) away[i] = -offset[i] / nc_max(sq, EPS * EPS);
    nc_real n = nc_max(nc_norm(away), (nc_real)1e-9);
    for (int i = 0; i < 3; i++) away[i] /= n;
    nc_real hxy = (nc_real)0.5 * a->zone_xy, zc = (nc_real)0.5 * a->height, hz = (nc_real)0.5 * a->zone_height;
    const nc_real dist[6] = {hxy - p[0], p[0] + hxy, hxy - p[1], p[1] + hxy, zc + hz - p[2], p[2] - (zc - hz)};
    static const nc_real normals[6][3] = {{-1, 0, 0}, {1, 0, 0}, {0, -1, 0}, {0, 1, 0}, {0, 0, -1}, {0, 0, 1}};
    nc_real total[3] = {away[0], away[1], away[2]}, push[3] = {0, 0, 0};
    for (int f = 0; f < 6; f++) {
        nc_real rho = nc_max(dist[f] - a->body_radius, (nc_real)NC_BASELINES_APF_CLEARANCE_FLOOR_M);
        nc_real mag = rho < a->apf_influence ? a->apf_gain * (1 / rho - 1 / a->apf_influence) / (rho * rho) : 0;
        for (int i = 0; i < 3; i++) push[i] += mag * normals[f][i];
    }
    for (int i = 0; i < 3; i++) total[i] += push[i];
    nc_real tn = nc_max(nc_norm(total), (nc_real)1e-9);
    for (int i = 0; i < 3; i++) out[i] = a->speed * total[i] / tn;
}

void nc_heuristic_command(nc_heuristic kind, int large, const nc_real obs[24], const nc_real spawn[4],
                          nc_real command[4])
{
    nc_arena a = nc_arena_of(large);
    nc_decoded d = nc_decode(&a, obs);
    nc_se3_reference ref = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}, 0, 0};
    nc_se3_mode mode = NC_SE3_VELOCITY;
    if (kind == NC_HEURISTIC_PP) {
        nc_real r = nc_max(nc_norm(d.offset), EPS);
        for (int i = 0; i < 3; i++) ref.velocity_m_s[i] = a.speed * (d.offset[i] / r);
        ref.yaw_rad = nc_net_yaw(&d);
    } else if (kind == NC_HEURISTIC_FRPN) {
        nc_real range = nc_max(nc_norm(d.offset), EPS), speed = nc_norm(d.rel_velocity);
        const nc_real g = NC_BASELINES_FRPN_GAIN, w = NC_BASELINES_FRPN_WEIGHT;
        for (int i = 0; i < 3; i++) {
            nc_real lpn = (speed * speed / (range * range)) * d.offset[i] + (speed / range) * d.rel_velocity[i];
            ref.accel_m_s2[i] = g * ((1 - w) * lpn + w * d.offset[i]);
        }
        nc_saturate(ref.accel_m_s2, NC_BASELINES_FRPN_ACCEL_MAX_M_S2);
        ref.yaw_rad = nc_net_yaw(&d);
        mode = NC_SE3_ACCELERATION;
    } else if (kind == NC_HEURISTIC_HOVER) {
        for (int i = 0; i < 3; i++) ref.position_m[i] = spawn[i];
        ref.yaw_rad = spawn[3];
        mode = NC_SE3_POSITION;
    } else {
        nc_apf_velocity(&a, d.position, d.offset, ref.velocity_m_s);
        ref.yaw_rad = nc_heading(d.rot);
    }
    nc_se3_command(d.position, d.velocity, d.rot, &ref, mode, command);
}

void nc_observe(int large, const nc_quad_state *self, const nc_quad_state *other, nc_real obs[24])
{
    nc_arena a = nc_arena_of(large);
    nc_real rot[9];
    nc_quad_rotation(self->quaternion_wxyz, rot);
    const nc_real *p = self->position_m, half = (nc_real)0.5 * a.size_xy;
    for (int i = 0; i < 3; i++) {
        obs[i] = self->velocity_m_s[i] / a.kv;
        obs[12 + i] = (other->position_m[i] - p[i]) / a.kp;
        obs[15 + i] = (other->velocity_m_s[i] - self->velocity_m_s[i]) / a.kv;
    }
    for (int i = 0; i < 9; i++) obs[3 + i] = rot[i];
    const nc_real walls[6] = {half - p[0], p[0] + half, half - p[1], p[1] + half, a.height - p[2], p[2]};
    for (int i = 0; i < 6; i++) obs[18 + i] = walls[i] / a.kp;
    const nc_real clip = NC_TASK_OBSERVATION_CLIP;
    for (int i = 0; i < 24; i++) obs[i] = nc_clip(obs[i], -clip, clip);
}
