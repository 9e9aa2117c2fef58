/* nc_render: the arena of params.toml, colour blending, the body axes of a quaternion, and the camera math. */
#include "nc_render_scene.h"

#include <math.h>
#include <string.h>

#include "netcatch_params.h"

const char *const k_outcomes[O_COUNT] = {"none", "catch", "pursuer_crash", "evader_crash", "double_crash", "timeout"};

const char *const k_view_names[V_COUNT] = {"perspective", "top", "side"};

nc_arena arena_get(int large)
{
    nc_arena a;
    a.name = large ? "large" : "small";
    a.half = 0.5 * (large ? NC_ARENA_LARGE_SIZE_XY_M : NC_ARENA_SMALL_SIZE_XY_M);
    a.height = large ? NC_ARENA_LARGE_HEIGHT_M : NC_ARENA_SMALL_HEIGHT_M;
    a.zone_half = 0.5 * (large ? NC_ARENA_LARGE_EVADER_ZONE_XY_M : NC_ARENA_SMALL_EVADER_ZONE_XY_M);
    double zh = large ? NC_ARENA_LARGE_EVADER_ZONE_HEIGHT_M : NC_ARENA_SMALL_EVADER_ZONE_HEIGHT_M;
    a.zone_z0 = 0.5 * (a.height - zh);
    a.zone_z1 = 0.5 * (a.height + zh);
    a.net_r = large ? NC_ARENA_LARGE_NET_RADIUS_M : NC_ARENA_SMALL_NET_RADIUS_M;
    a.body_r = large ? NC_ARENA_LARGE_BODY_RADIUS_M : NC_ARENA_SMALL_BODY_RADIUS_M;
    /* a "nice" grid step near an eighth of the arena side: 1, 2 or 5 times a power of ten */
    double raw = 2.0 * a.half / 8.0, mag = pow(10.0, floor(log10(raw))), step = mag;
    if (raw >= 5 * mag)
        step = 5 * mag;
    else if (raw >= 2 * mag)
        step = 2 * mag;
    a.grid = step;
    return a;
}

nc_col mix(nc_col a, nc_col b, double u)
{
    float f = (float)(u < 0 ? 0 : u > 1 ? 1 : u);
    nc_col c = {a.r + f * (b.r - a.r), a.g + f * (b.g - a.g), a.b + f * (b.b - a.b)};
    return c;
}

void quat_axes(const double q[4], double ax[3][3])
{
    double w = q[0], x = q[1], y = q[2], z = q[3];
    double m[3][3] = {{1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)},
                      {2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)},
                      {2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)}};
    for (int c = 0; c < 3; c++)
        for (int r = 0; r < 3; r++) ax[c][r] = m[r][c];
}

/* ------------------------------------------------------------------------------------------------ */
/* Matrices (column-major, as GL)                                                                   */

static void mat_mul(const double a[16], const double b[16], double out[16])
{
    double r[16];
    for (int c = 0; c < 4; c++)
        for (int i = 0; i < 4; i++) {
            double s = 0;
            for (int k = 0; k < 4; k++) s += a[k * 4 + i] * b[c * 4 + k];
            r[c * 4 + i] = s;
        }
    memcpy(out, r, sizeof r);
}

static void mat_apply(const double m[16], const double p[3], double out[4])
{
    for (int i = 0; i < 4; i++) out[i] = m[i] * p[0] + m[4 + i] * p[1] + m[8 + i] * p[2] + m[12 + i];
}

void normalize3(double v[3])
{
    double n = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    for (int i = 0; i < 3; i++) v[i] /= n;
}

static void cross3(const double a[3], const double b[3], double out[3])
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

void look_at(const double eye[3], const double centre[3], const double up[3], double m[16])
{
    double f[3] = {centre[0] - eye[0], centre[1] - eye[1], centre[2] - eye[2]}, s[3], u[3];
    normalize3(f);
    cross3(f, up, s);
    normalize3(s);
    cross3(s, f, u);
    double r[16] = {s[0], u[0], -f[0], 0, s[1], u[1], -f[1], 0, s[2], u[2], -f[2], 0, 0, 0, 0, 1};
    for (int i = 0; i < 3; i++) r[12 + i] = -(r[i] * eye[0] + r[4 + i] * eye[1] + r[8 + i] * eye[2]);
    memcpy(m, r, sizeof r);
}

void camera_fit(nc_camera *cam, const double (*pts)[3], size_t n, double margin, double near_, double far_)
{
    double lo[2] = {HUGE_VAL, HUGE_VAL}, hi[2] = {-HUGE_VAL, -HUGE_VAL};
    for (size_t i = 0; i < n; i++) {
        double e[4];
        mat_apply(cam->view, pts[i], e);
        double x = e[0], y = e[1];
        if (cam->persp) {
            if (-e[2] < near_) continue;
            x /= -e[2];
            y /= -e[2];
        }
        lo[0] = fmin(lo[0], x);
        lo[1] = fmin(lo[1], y);
        hi[0] = fmax(hi[0], x);
        hi[1] = fmax(hi[1], y);
    }
    double cx = 0.5 * (lo[0] + hi[0]), cy = 0.5 * (lo[1] + hi[1]);
    double hw = fmax(0.5 * (hi[0] - lo[0]), 1e-6) * (1 + margin), hh = fmax(0.5 * (hi[1] - lo[1]), 1e-6) * (1 + margin);
    double aspect = (double)cam->vp[2] / cam->vp[3];
    if (hw / hh < aspect)
        hw = hh * aspect;
    else
        hh = hw / aspect;
    double l = cx - hw, r = cx + hw, b = cy - hh, t = cy + hh, *m = cam->proj;
    memset(m, 0, 16 * sizeof *m);
    if (cam->persp) {
        l *= near_, r *= near_, b *= near_, t *= near_;
        m[0] = 2 * near_ / (r - l);
        m[5] = 2 * near_ / (t - b);
        m[8] = (r + l) / (r - l);
        m[9] = (t + b) / (t - b);
        m[10] = -(far_ + near_) / (far_ - near_);
        m[11] = -1;
        m[14] = -2 * far_ * near_ / (far_ - near_);
    } else {
        m[0] = 2 / (r - l);
        m[5] = 2 / (t - b);
        m[10] = -2 / (far_ - near_);
        m[12] = -(r + l) / (r - l);
        m[13] = -(t + b) / (t - b);
        m[14] = -(far_ + near_) / (far_ - near_);
        m[15] = 1;
    }
    mat_mul(cam->proj, cam->view, cam->mvp);
}

int project(const nc_camera *cam, const double p[3], double win[2])
{
    double c[4];
    mat_apply(cam->mvp, p, c);
    if (!(c[3] > 1e-9)) return 0;
    win[0] = cam->vp[0] + (c[0] / c[3] + 1) * 0.5 * cam->vp[2];
    win[1] = cam->vp[1] + (c[1] / c[3] + 1) * 0.5 * cam->vp[3];
    return isfinite(win[0]) && isfinite(win[1]);
}
