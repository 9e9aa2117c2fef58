/* nc_render: render one netcatch episode (a trajectory CSV of netcatch sil / the ground station) to PNG
 * views with OSMesa (software OpenGL, llvmpipe): perspective, top and side, optionally side by side.
 *
 *   nc_render [options] CSV OUT_PREFIX  ->  OUT_PREFIX_perspective.png, OUT_PREFIX_top.png, OUT_PREFIX_side.png
 *
 * The CSV's columns are found by header name (extra columns are ignored): t, pursuer_p{x,y,z},
 * pursuer_q{w,x,y,z} (scalar first, body to world), evader_p{x,y,z}. Rows with a non-finite value or a
 * zero quaternion in those columns are skipped and counted (a warning on stderr, a note in the legend).
 * Arena sizes come from the generated parameter header (params.toml). The net is the disc of the arena's
 * net radius R at p + R(q) [R, 0, 0], normal body x (../../shared/spec/interception.md section 2).
 *
 * The scene is drawn with GL at --supersample times the size and box-filtered down; text and the legend
 * are drawn in software on the final image. Output is deterministic for a given Mesa build and driver
 * (GALLIUM_DRIVER is set to llvmpipe unless the environment sets it). PNGs are written atomically (a
 * temporary file in the same folder, renamed once every view is written).
 *
 * Exit status: 0 success, 1 input or output error, 2 usage error.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <GL/osmesa.h>
#include <png.h>

#include "nc_font.h"
#include "netcatch_params.h"

#define NC_MIN_DIM 64
#define NC_MAX_DIM 4096
#define NC_MAX_SS_DIM 8192 /* supersampled buffer limit */
#define NC_PI 3.14159265358979323846

/* ------------------------------------------------------------------------------------------------ */
/* Errors                                                                                           */

static char g_err[1024];

static int fail(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(g_err, sizeof g_err, fmt, ap);
    va_end(ap);
    return -1;
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

/* ------------------------------------------------------------------------------------------------ */
/* Trajectory CSV                                                                                   */

enum { C_T, C_PX, C_PY, C_PZ, C_QW, C_QX, C_QY, C_QZ, C_EX, C_EY, C_EZ, C_COUNT };
static const char *const k_columns[C_COUNT] = {"t",          "pursuer_px", "pursuer_py", "pursuer_pz",
                                               "pursuer_qw", "pursuer_qx", "pursuer_qy", "pursuer_qz",
                                               "evader_px",  "evader_py",  "evader_pz"};

typedef struct {
    double t, p[3], q[4], e[3];
} nc_row;

typedef struct {
    nc_row *rows;
    size_t n, cap, skipped, data_lines;
} nc_traj;

static int read_file(const char *path, char **out, size_t *len)
{
    FILE *f = fopen(path, "rb");
    if (!f) return fail("cannot open '%s': %s", path, strerror(errno));
    size_t cap = 1 << 16, n = 0;
    char *buf = malloc(cap + 1);
    if (!buf) {
        fclose(f);
        return fail("out of memory");
    }
    for (;;) {
        if (n == cap) {
            char *grown = cap > SIZE_MAX / 4 ? NULL : realloc(buf, 2 * cap + 1);
            if (!grown) {
                free(buf);
                fclose(f);
                return fail("out of memory reading '%s'", path);
            }
            buf = grown;
            cap *= 2;
        }
        size_t got = fread(buf + n, 1, cap - n, f);
        n += got;
        if (got == 0) break;
    }
    int bad = ferror(f);
    int err = errno;
    fclose(f);
    if (bad) {
        free(buf);
        return fail("cannot read '%s': %s", path, strerror(err));
    }
    buf[n] = '\0';
    *out = buf;
    *len = n;
    return 0;
}

static void trim(const char **s, const char **e)
{
    while (*s < *e && (**s == ' ' || **s == '\t' || **s == '"')) (*s)++;
    while (*e > *s && ((*e)[-1] == ' ' || (*e)[-1] == '\t' || (*e)[-1] == '\r' || (*e)[-1] == '"')) (*e)--;
}

static int parse_number(const char *s, const char *e, double *out)
{
    char buf[64];
    trim(&s, &e);
    size_t n = (size_t)(e - s);
    if (n == 0 || n >= sizeof buf) return -1;
    memcpy(buf, s, n);
    buf[n] = '\0';
    char *end = NULL;
    *out = strtod(buf, &end);
    return end == buf + n ? 0 : -1;
}

static int push_row(nc_traj *tr, const nc_row *r)
{
    if (tr->n == tr->cap) {
        size_t cap = tr->cap ? 2 * tr->cap : 1024;
        nc_row *grown = cap > SIZE_MAX / sizeof *grown ? NULL : realloc(tr->rows, cap * sizeof *grown);
        if (!grown) return fail("out of memory");
        tr->rows = grown;
        tr->cap = cap;
    }
    tr->rows[tr->n++] = *r;
    return 0;
}

static int parse_csv(const char *path, const char *text, size_t len, nc_traj *tr)
{
    const char *p = text, *end = text + len;
    if (len >= 3 && memcmp(p, "\xEF\xBB\xBF", 3) == 0) p += 3;
    const char *eol = memchr(p, '\n', (size_t)(end - p));
    if (!eol) eol = end;
    const char *hs = p, *he = eol;
    trim(&hs, &he);
    if (hs == he) return fail("%s: empty file (no header line)", path);

    size_t nhdr = 1;
    for (const char *c = p; c < eol; c++) nhdr += *c == ',';
    int *map = malloc(nhdr * sizeof *map);
    if (!map) return fail("out of memory");
    long col[C_COUNT];
    for (int j = 0; j < C_COUNT; j++) col[j] = -1;
    size_t k = 0;
    for (const char *fs = p;; k++) {
        const char *comma = memchr(fs, ',', (size_t)(eol - fs));
        const char *fe = comma ? comma : eol, *ts = fs, *te = fe;
        trim(&ts, &te);
        map[k] = -1;
        for (int j = 0; j < C_COUNT; j++)
            if (col[j] < 0 && (size_t)(te - ts) == strlen(k_columns[j]) && memcmp(ts, k_columns[j], (size_t)(te - ts)) == 0) {
                col[j] = (long)k;
                map[k] = j;
            }
        if (!comma) break;
        fs = comma + 1;
    }
    char missing[512] = "";
    for (int j = 0; j < C_COUNT; j++)
        if (col[j] < 0) {
            size_t used = strlen(missing);
            snprintf(missing + used, sizeof missing - used, "%s%s", used ? ", " : "", k_columns[j]);
        }
    if (missing[0]) {
        free(map);
        return fail("%s: missing required column(s): %s", path, missing);
    }

    size_t lineno = 1;
    for (p = eol < end ? eol + 1 : end; p < end; p = eol < end ? eol + 1 : end) {
        lineno++;
        eol = memchr(p, '\n', (size_t)(end - p));
        if (!eol) eol = end;
        const char *ls = p, *le = eol;
        trim(&ls, &le);
        if (ls == le) continue;
        tr->data_lines++;
        double v[C_COUNT] = {0};
        k = 0;
        for (const char *fs = p;; k++) {
            const char *comma = memchr(fs, ',', (size_t)(eol - fs));
            const char *fe = comma ? comma : eol;
            if (k < nhdr && map[k] >= 0 && parse_number(fs, fe, &v[map[k]]) != 0) {
                const char *ts = fs, *te = fe;
                trim(&ts, &te);
                int shown = (int)(te - ts > 40 ? 40 : te - ts);
                const char *name = k_columns[map[k]];
                free(map);
                return fail("%s: line %zu, column '%s': not a number: '%.*s'", path, lineno, name, shown, ts);
            }
            if (!comma) break;
            fs = comma + 1;
        }
        if (k + 1 != nhdr) {
            free(map);
            return fail("%s: line %zu has %zu fields, the header has %zu", path, lineno, k + 1, nhdr);
        }
        int finite = 1;
        for (int j = 0; j < C_COUNT; j++) finite &= isfinite(v[j]) != 0;
        double qn = sqrt(v[C_QW] * v[C_QW] + v[C_QX] * v[C_QX] + v[C_QY] * v[C_QY] + v[C_QZ] * v[C_QZ]);
        if (!finite || !(qn > 1e-6)) {
            tr->skipped++;
            continue;
        }
        nc_row r = {v[C_T],
                    {v[C_PX], v[C_PY], v[C_PZ]},
                    {v[C_QW] / qn, v[C_QX] / qn, v[C_QY] / qn, v[C_QZ] / qn},
                    {v[C_EX], v[C_EY], v[C_EZ]}};
        if (push_row(tr, &r) != 0) {
            free(map);
            return -1;
        }
    }
    free(map);
    if (tr->data_lines == 0) return fail("%s: empty trajectory (a header but no data rows)", path);
    if (tr->n == 0)
        return fail("%s: empty trajectory (all %zu rows have non-finite values or a zero quaternion)", path,
                    tr->skipped);
    return 0;
}

/* ------------------------------------------------------------------------------------------------ */
/* Scene                                                                                            */

typedef struct {
    float r, g, b;
} nc_col;

static const nc_col COL_BG = {1.0f, 1.0f, 1.0f};
static const nc_col COL_FLOOR = {0.945f, 0.953f, 0.965f};
static const nc_col COL_GRID = {0.82f, 0.84f, 0.87f};
static const nc_col COL_ARENA = {0.27f, 0.30f, 0.35f};
static const nc_col COL_ZONE = {0.58f, 0.42f, 0.74f};
static const nc_col COL_SHADOW = {0.78f, 0.80f, 0.83f};
static const nc_col COL_TEXT = {0.13f, 0.15f, 0.19f};
static const nc_col COL_MUTED = {0.42f, 0.45f, 0.50f};
static const nc_col COL_P0 = {0.03f, 0.19f, 0.42f}; /* pursuer at t0: navy */
static const nc_col COL_P1 = {0.00f, 0.76f, 0.95f}; /* pursuer at t1: cyan */
static const nc_col COL_E0 = {0.65f, 0.06f, 0.08f}; /* evader at t0: dark red */
static const nc_col COL_E1 = {0.96f, 0.70f, 0.00f}; /* evader at t1: amber */
static const nc_col COL_CATCH = {0.10f, 0.63f, 0.24f};
static const nc_col COL_CRASH = {0.84f, 0.12f, 0.14f};
static const nc_col COL_WHITE = {1.0f, 1.0f, 1.0f};
static const nc_col COL_DARK = {0.10f, 0.11f, 0.13f};

enum { O_NONE, O_CATCH, O_PURSUER_CRASH, O_EVADER_CRASH, O_DOUBLE_CRASH, O_TIMEOUT, O_COUNT };
static const char *const k_outcomes[O_COUNT] = {"none",         "catch",        "pursuer_crash",
                                                "evader_crash", "double_crash", "timeout"};

enum { V_PERSPECTIVE, V_TOP, V_SIDE, V_COUNT };
static const char *const k_view_names[V_COUNT] = {"perspective", "top", "side"};
static const char *const k_view_titles[V_COUNT] = {"perspective", "top (x right, y up)", "side from -y (x right, z up)"};

typedef struct {
    const char *name;
    double half, height, zone_half, zone_z0, zone_z1, net_r, body_r, grid;
} nc_arena;

typedef struct {
    const nc_traj *tr;
    nc_arena ar;
    int outcome, supersample;
    const char *title;
    double t0, t1, tick_step;
    nc_col *pcol, *ecol; /* per row */
    double net_c[3], net_y[3], net_z[3];
} nc_scene;

static nc_arena arena_get(int large)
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

static nc_col mix(nc_col a, nc_col b, double u)
{
    float f = (float)(u < 0 ? 0 : u > 1 ? 1 : u);
    nc_col c = {a.r + f * (b.r - a.r), a.g + f * (b.g - a.g), a.b + f * (b.b - a.b)};
    return c;
}

/* body-to-world rotation of a unit quaternion (w, x, y, z): column c = body axis c in the world */
static void quat_axes(const double q[4], double ax[3][3])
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

static void normalize3(double v[3])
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

static void look_at(const double eye[3], const double centre[3], const double up[3], double m[16])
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

typedef struct {
    double view[16], proj[16], mvp[16];
    int persp;
    int vp[4]; /* GL viewport in supersampled pixels, origin bottom-left */
} nc_camera;

/* the zoom on the catch (perspective view): its own orthographic camera in a corner of the plot */
typedef struct {
    int on;
    nc_camera cam;
    double px_per_m, bar_m;
} nc_inset;

/* Fit the projection so every point lies inside the viewport, with a relative margin. */
static void camera_fit(nc_camera *cam, const double (*pts)[3], size_t n, double margin, double near_, double far_)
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

/* world point -> supersampled window pixel (origin bottom-left); 0 when behind the camera */
static int project(const nc_camera *cam, const double p[3], double win[2])
{
    double c[4];
    mat_apply(cam->mvp, p, c);
    if (!(c[3] > 1e-9)) return 0;
    win[0] = cam->vp[0] + (c[0] / c[3] + 1) * 0.5 * cam->vp[2];
    win[1] = cam->vp[1] + (c[1] / c[3] + 1) * 0.5 * cam->vp[3];
    return isfinite(win[0]) && isfinite(win[1]);
}

/* ------------------------------------------------------------------------------------------------ */
/* Software drawing on the final RGB image (text, legend)                                           */

typedef struct {
    unsigned char *px;
    int w, h;
} nc_image;

static void blend(nc_image *im, int x, int y, nc_col c, double a)
{
    if (x < 0 || y < 0 || x >= im->w || y >= im->h || a <= 0) return;
    if (a > 1) a = 1;
    unsigned char *p = im->px + 3 * ((size_t)y * (size_t)im->w + (size_t)x);
    const float rgb[3] = {c.r, c.g, c.b};
    for (int i = 0; i < 3; i++) {
        double v = p[i] * (1 - a) + 255.0 * rgb[i] * a;
        p[i] = (unsigned char)lrint(v < 0 ? 0 : v > 255 ? 255 : v);
    }
}

static void fill_rect(nc_image *im, int x0, int y0, int x1, int y1, nc_col c)
{
    for (int y = y0; y < y1; y++)
        for (int x = x0; x < x1; x++) blend(im, x, y, c, 1);
}

/* anti-aliased capsule (thick segment with round ends; a disc when both ends coincide), 4x4 samples */
static void sw_capsule(nc_image *im, double x0, double y0, double x1, double y1, double rad, nc_col c)
{
    int bx0 = (int)floor(fmin(x0, x1) - rad - 1), bx1 = (int)ceil(fmax(x0, x1) + rad + 1);
    int by0 = (int)floor(fmin(y0, y1) - rad - 1), by1 = (int)ceil(fmax(y0, y1) + rad + 1);
    double dx = x1 - x0, dy = y1 - y0, len2 = dx * dx + dy * dy;
    for (int y = by0; y <= by1; y++)
        for (int x = bx0; x <= bx1; x++) {
            int hit = 0;
            for (int sy = 0; sy < 4; sy++)
                for (int sx = 0; sx < 4; sx++) {
                    double px = x + (sx + 0.5) / 4, py = y + (sy + 0.5) / 4;
                    double u = len2 > 0 ? ((px - x0) * dx + (py - y0) * dy) / len2 : 0;
                    u = u < 0 ? 0 : u > 1 ? 1 : u;
                    double ex = px - (x0 + u * dx), ey = py - (y0 + u * dy);
                    hit += ex * ex + ey * ey <= rad * rad;
                }
            blend(im, x, y, c, hit / 16.0);
        }
}

static void sw_ring(nc_image *im, double cx, double cy, double r_in, double r_out, nc_col c)
{
    for (int y = (int)floor(cy - r_out - 1); y <= (int)ceil(cy + r_out + 1); y++)
        for (int x = (int)floor(cx - r_out - 1); x <= (int)ceil(cx + r_out + 1); x++) {
            int hit = 0;
            for (int sy = 0; sy < 4; sy++)
                for (int sx = 0; sx < 4; sx++) {
                    double ex = x + (sx + 0.5) / 4 - cx, ey = y + (sy + 0.5) / 4 - cy, d2 = ex * ex + ey * ey;
                    hit += d2 <= r_out * r_out && d2 >= r_in * r_in;
                }
            blend(im, x, y, c, hit / 16.0);
        }
}

static const nc_glyph *glyph(const nc_font *f, char ch)
{
    int i = (unsigned char)ch;
    return &f->glyphs[(i >= 32 && i < 127 ? i : '?') - 32];
}

static int text_width(const nc_font *f, const char *s)
{
    int w = 0;
    for (; *s; s++) w += glyph(f, *s)->advance;
    return w;
}

/* draw s with its ascender line at y_top; returns the advance */
static int draw_text(nc_image *im, const nc_font *f, int x, int y_top, const char *s, nc_col c)
{
    int x0 = x;
    for (; *s; s++) {
        const nc_glyph *g = glyph(f, *s);
        for (int j = 0; j < g->h; j++)
            for (int i = 0; i < g->w; i++) {
                char hx = g->coverage[j * g->w + i];
                int v = hx >= 'a' ? hx - 'a' + 10 : hx - '0';
                if (v) blend(im, x + g->left + i, y_top + g->top + j, c, v / 15.0);
            }
        x += g->advance;
    }
    return x - x0;
}

/* text with a white halo, for labels over the plot */
static void draw_label(nc_image *im, const nc_font *f, int x, int y_top, const char *s, nc_col c)
{
    for (int dy = -1; dy <= 1; dy++)
        for (int dx = -1; dx <= 1; dx++)
            if (dx || dy) draw_text(im, f, x + dx, y_top + dy, s, COL_BG);
    draw_text(im, f, x, y_top, s, c);
}

/* s shortened with "..." to fit max_w */
static void fit_text(const nc_font *f, const char *s, int max_w, char *out, size_t cap)
{
    snprintf(out, cap, "%s", s);
    size_t n = strlen(out);
    if (text_width(f, out) <= max_w) return;
    while (n > 0) {
        n--;
        snprintf(out + n, cap - n, "...");
        if (text_width(f, out) <= max_w) return;
    }
    out[0] = '\0';
}

/* ------------------------------------------------------------------------------------------------ */
/* Layout and legend                                                                                */

enum { L_GRADIENT, L_START, L_END, L_TICKS, L_TEXT, L_CATCH, L_CRASH };

typedef struct {
    int kind;
    nc_col c0, c1;
    char text[128];
    int width, priority; /* 0 essential .. 3 first to go */
} nc_legend_item;

typedef struct {
    int w, h, ss;
    const nc_font *font;
    int pad, title_h, legend_h, row_h;
    nc_legend_item items[12];
    int nitems, item_x[12], item_row[12];
} nc_layout;

static const nc_font *font_for(int w, int h)
{
    int target = h / 42 < w / 55 ? h / 42 : w / 55;
    const nc_font *f = &nc_fonts[0];
    for (int i = 0; i < NC_FONT_COUNT; i++)
        if (nc_fonts[i].size_px <= target) f = &nc_fonts[i];
    return f;
}

static void legend_add(nc_layout *L, int kind, nc_col c0, nc_col c1, const char *text, int priority)
{
    if (L->nitems >= (int)(sizeof L->items / sizeof L->items[0])) return;
    nc_legend_item *it = &L->items[L->nitems++];
    it->kind = kind;
    it->c0 = c0;
    it->c1 = c1;
    snprintf(it->text, sizeof it->text, "%s", text);
    it->priority = priority;
    int icon = kind == L_GRADIENT ? 3 * L->font->size_px : kind == L_TEXT ? 0 : L->font->size_px;
    it->width = icon + (icon ? L->pad : 0) + text_width(L->font, it->text);
}

static void layout_init(nc_layout *L, const nc_scene *sc, int w, int h)
{
    memset(L, 0, sizeof *L);
    L->w = w;
    L->h = h;
    L->ss = sc->supersample;
    L->font = font_for(w, h);
    L->pad = L->font->size_px / 2 > 2 ? L->font->size_px / 2 : 2;
    L->row_h = L->font->ascent + L->font->descent + L->pad;
    L->title_h = L->row_h + L->pad;
    char buf[128];
    legend_add(L, L_GRADIENT, COL_P0, COL_P1, "pursuer", 0);
    legend_add(L, L_GRADIENT, COL_E0, COL_E1, "evader", 0);
    snprintf(buf, sizeof buf, "t %.2f -> %.2f s", sc->t0, sc->t1);
    legend_add(L, L_TEXT, COL_TEXT, COL_TEXT, buf, 1);
    legend_add(L, L_START, COL_MUTED, COL_MUTED, "start", 3);
    legend_add(L, L_END, COL_MUTED, COL_MUTED, "end", 3);
    snprintf(buf, sizeof buf, "every %g s", sc->tick_step);
    legend_add(L, L_TICKS, COL_MUTED, COL_MUTED, buf, 3);
    const nc_row *last = &sc->tr->rows[sc->tr->n - 1];
    switch (sc->outcome) {
    case O_CATCH:
        snprintf(buf, sizeof buf, "catch at t = %.2f s (net R = %g m)", last->t, sc->ar.net_r);
        legend_add(L, L_CATCH, COL_CATCH, COL_CATCH, buf, 0);
        break;
    case O_PURSUER_CRASH:
    case O_EVADER_CRASH:
    case O_DOUBLE_CRASH:
        snprintf(buf, sizeof buf, "%s at t = %.2f s",
                 sc->outcome == O_PURSUER_CRASH  ? "pursuer crash"
                 : sc->outcome == O_EVADER_CRASH ? "evader crash"
                                                 : "double crash",
                 last->t);
        legend_add(L, L_CRASH, COL_CRASH, COL_CRASH, buf, 0);
        break;
    case O_TIMEOUT:
        snprintf(buf, sizeof buf, "timeout at t = %.2f s", last->t);
        legend_add(L, L_TEXT, COL_TEXT, COL_TEXT, buf, 0);
        break;
    default:
        break;
    }
    snprintf(buf, sizeof buf, "grid %g m", sc->ar.grid);
    legend_add(L, L_TEXT, COL_MUTED, COL_MUTED, buf, 2);
    if (sc->tr->skipped) {
        snprintf(buf, sizeof buf, "%zu non-finite rows skipped", sc->tr->skipped);
        legend_add(L, L_TEXT, COL_CRASH, COL_CRASH, buf, 0);
    }
    /* flow the items into rows; on small images drop the least important items (marker keys, then the grid
     * step, then the time range) until the legend fits in max_rows */
    const int max_rows = h < 400 ? 2 : 3;
    for (int level = 3;; level--) {
        int x = L->pad, row = 0, gap = L->font->size_px;
        for (int i = 0; i < L->nitems; i++) {
            if (L->items[i].priority > level) {
                L->item_row[i] = -1;
                continue;
            }
            if (x > L->pad && x + L->items[i].width > w - L->pad) {
                row++;
                x = L->pad;
            }
            L->item_x[i] = x;
            L->item_row[i] = row;
            x += L->items[i].width + gap;
        }
        L->legend_h = (row + 1) * L->row_h + L->pad;
        if (row < max_rows || level == 0) break;
    }
}

static void draw_legend(nc_image *im, const nc_layout *L)
{
    const nc_font *f = L->font;
    int top = L->h - L->legend_h;
    fill_rect(im, 0, top, L->w, top + 1, COL_GRID);
    for (int i = 0; i < L->nitems; i++) {
        const nc_legend_item *it = &L->items[i];
        if (L->item_row[i] < 0) continue;
        int x = L->item_x[i], y = top + L->pad / 2 + L->item_row[i] * L->row_h + L->pad / 2;
        double cy = y + 0.5 * (f->ascent + f->descent) - 0.5, r = 0.32 * f->size_px, cx = x + 0.5 * f->size_px;
        switch (it->kind) {
        case L_GRADIENT: {
            int bw = 3 * f->size_px, bh = f->size_px / 3 > 2 ? f->size_px / 3 : 2;
            for (int k = 0; k < bw; k++)
                fill_rect(im, x + k, (int)lrint(cy) - bh / 2, x + k + 1, (int)lrint(cy) - bh / 2 + bh,
                          mix(it->c0, it->c1, (double)k / (bw - 1)));
            x += bw + L->pad;
            break;
        }
        case L_START:
            sw_ring(im, cx, cy, 0.55 * r, r, COL_DARK);
            x += f->size_px + L->pad;
            break;
        case L_END:
            sw_capsule(im, cx, cy, cx, cy, r, COL_DARK);
            x += f->size_px + L->pad;
            break;
        case L_TICKS:
            sw_capsule(im, cx, cy, cx, cy, 0.6 * r, COL_DARK);
            sw_capsule(im, cx, cy, cx, cy, 0.3 * r, COL_WHITE);
            x += f->size_px + L->pad;
            break;
        case L_CATCH:
            sw_ring(im, cx, cy, 0.65 * r, 1.05 * r, it->c0);
            x += f->size_px + L->pad;
            break;
        case L_CRASH:
            sw_capsule(im, cx - r, cy - r, cx + r, cy + r, 0.22 * r, it->c0);
            sw_capsule(im, cx - r, cy + r, cx + r, cy - r, 0.22 * r, it->c0);
            x += f->size_px + L->pad;
            break;
        default:
            break;
        }
        draw_text(im, f, x, y, it->text, it->kind == L_TEXT || it->kind == L_CATCH || it->kind == L_CRASH ? it->c0 : COL_TEXT);
    }
}

/* ------------------------------------------------------------------------------------------------ */
/* GL drawing                                                                                       */

static float g_line_max = 1;

static void line_width(const nc_layout *L, double px)
{
    double w = px * L->ss * (L->h >= 480 ? L->h / 768.0 : 480 / 768.0) * 1.25;
    glLineWidth((GLfloat)(w < 1 ? 1 : w > g_line_max ? g_line_max : w));
}

static void gl_col(nc_col c, float a) { glColor4f(c.r, c.g, c.b, a); }
static void gl_v(const double p[3]) { glVertex3d(p[0], p[1], p[2]); }

/* marker radius in supersampled pixels */
static double marker_px(const nc_layout *L) { return (L->h >= 480 ? L->h / 768.0 : 480 / 768.0) * 6.0 * L->ss; }

static void gl_box_edges(double x0, double y0, double z0, double x1, double y1, double z1)
{
    double c[8][3];
    for (int i = 0; i < 8; i++) {
        c[i][0] = i & 1 ? x1 : x0;
        c[i][1] = i & 2 ? y1 : y0;
        c[i][2] = i & 4 ? z1 : z0;
    }
    glBegin(GL_LINES);
    for (int i = 0; i < 8; i++)
        for (int b = 1; b < 8; b <<= 1)
            if (!(i & b)) {
                gl_v(c[i]);
                gl_v(c[i | b]);
            }
    glEnd();
}

static void gl_box_faces(double x0, double y0, double z0, double x1, double y1, double z1)
{
    static const int faces[6][4] = {{0, 1, 3, 2}, {4, 5, 7, 6}, {0, 1, 5, 4}, {2, 3, 7, 6}, {0, 2, 6, 4}, {1, 3, 7, 5}};
    double c[8][3];
    for (int i = 0; i < 8; i++) {
        c[i][0] = i & 1 ? x1 : x0;
        c[i][1] = i & 2 ? y1 : y0;
        c[i][2] = i & 4 ? z1 : z0;
    }
    glBegin(GL_QUADS);
    for (int f = 0; f < 6; f++)
        for (int k = 0; k < 4; k++) gl_v(c[faces[f][k]]);
    glEnd();
}

static double clampd(double v, double lo, double hi) { return v < lo ? lo : v > hi ? hi : v; }

/* a drawing coordinate: finite values, far values clamped (GL works in float) */
static void safe_point(const double p[3], double lim, double out[3])
{
    for (int i = 0; i < 3; i++) out[i] = clampd(p[i], -lim, lim);
}

static void gl_path(const nc_scene *sc, int evader, int shadow, double lim)
{
    const nc_traj *tr = sc->tr;
    glBegin(GL_LINE_STRIP);
    for (size_t i = 0; i < tr->n; i++) {
        double q[3];
        safe_point(evader ? tr->rows[i].e : tr->rows[i].p, lim, q);
        if (shadow)
            q[2] = 0;
        else
            gl_col(evader ? sc->ecol[i] : sc->pcol[i], 1);
        gl_v(q);
    }
    glEnd();
}

static void gl_disc2d(double cx, double cy, double r, nc_col c)
{
    gl_col(c, 1);
    glBegin(GL_TRIANGLE_FAN);
    glVertex2d(cx, cy);
    for (int k = 0; k <= 48; k++) glVertex2d(cx + r * cos(2 * NC_PI * k / 48), cy + r * sin(2 * NC_PI * k / 48));
    glEnd();
}

static void gl_ring2d(double cx, double cy, double r_in, double r_out, nc_col c)
{
    gl_col(c, 1);
    glBegin(GL_TRIANGLE_STRIP);
    for (int k = 0; k <= 48; k++) {
        double a = 2 * NC_PI * k / 48;
        glVertex2d(cx + r_in * cos(a), cy + r_in * sin(a));
        glVertex2d(cx + r_out * cos(a), cy + r_out * sin(a));
    }
    glEnd();
}

static void gl_bar2d(double x0, double y0, double x1, double y1, double half_w, nc_col c)
{
    double dx = x1 - x0, dy = y1 - y0, n = sqrt(dx * dx + dy * dy);
    if (n <= 0) return;
    double nx = -dy / n * half_w, ny = dx / n * half_w;
    gl_col(c, 1);
    glBegin(GL_QUADS);
    glVertex2d(x0 + nx, y0 + ny);
    glVertex2d(x1 + nx, y1 + ny);
    glVertex2d(x1 - nx, y1 - ny);
    glVertex2d(x0 - nx, y0 - ny);
    glEnd();
}

static void gl_cross2d(double cx, double cy, double r, double half_w, nc_col c)
{
    gl_bar2d(cx - r, cy - r, cx + r, cy + r, half_w, c);
    gl_bar2d(cx - r, cy + r, cx + r, cy - r, half_w, c);
}

static void gl_net(const nc_scene *sc, const nc_layout *L, nc_col c, int caught)
{
    const nc_row *last = &sc->tr->rows[sc->tr->n - 1];
    const double r = sc->ar.net_r, *cc = sc->net_c, *ny = sc->net_y, *nz = sc->net_z;
    double pts[64][3];
    for (int k = 0; k < 64; k++) {
        double a = 2 * NC_PI * k / 64;
        for (int i = 0; i < 3; i++) pts[k][i] = cc[i] + r * (cos(a) * ny[i] + sin(a) * nz[i]);
    }
    gl_col(c, caught ? 0.30f : 0.18f);
    glBegin(GL_TRIANGLE_FAN);
    gl_v(cc);
    for (int k = 0; k <= 64; k++) gl_v(pts[k % 64]);
    glEnd();
    /* the mesh: chords along body y and z */
    line_width(L, 0.8);
    gl_col(c, 0.8f);
    glBegin(GL_LINES);
    for (int k = -3; k <= 3; k++) {
        double s = k / 4.0, h = sqrt(1 - s * s);
        for (int axis = 0; axis < 2; axis++) {
            const double *u = axis ? nz : ny, *v = axis ? ny : nz;
            double a[3], b[3];
            for (int i = 0; i < 3; i++) {
                a[i] = cc[i] + r * (s * u[i] - h * v[i]);
                b[i] = cc[i] + r * (s * u[i] + h * v[i]);
            }
            gl_v(a);
            gl_v(b);
        }
    }
    glEnd();
    line_width(L, 2.0);
    gl_col(c, 1);
    glBegin(GL_LINE_LOOP);
    for (int k = 0; k < 64; k++) gl_v(pts[k]);
    glEnd();
    /* the frame from the pursuer to the rim */
    line_width(L, 1.2);
    glBegin(GL_LINES);
    double rim_lo[3], rim_hi[3];
    for (int i = 0; i < 3; i++) {
        rim_lo[i] = cc[i] - r * nz[i];
        rim_hi[i] = cc[i] + r * nz[i];
    }
    gl_v(last->p);
    gl_v(rim_lo);
    gl_v(last->p);
    gl_v(rim_hi);
    glEnd();
}

/* ------------------------------------------------------------------------------------------------ */
/* One view                                                                                         */

typedef struct {
    int x, y, w, h; /* plot rectangle, final pixels, origin top-left */
} nc_rect;

static void tick_label(double v, char *buf, size_t cap)
{
    if (fabs(v) < 1e-9) v = 0;
    snprintf(buf, cap, "%g", v);
}

static nc_rect plot_rect(const nc_layout *L, int view, const nc_arena *ar)
{
    nc_rect r;
    int tick_w = 0;
    char buf[32];
    for (double v = -ar->half; v <= ar->half + 1e-9; v += ar->grid) {
        tick_label(v, buf, sizeof buf);
        int tw = text_width(L->font, buf);
        tick_w = tw > tick_w ? tw : tick_w;
    }
    int left = view == V_PERSPECTIVE ? L->pad : tick_w + 2 * L->pad;
    int bottom = view == V_PERSPECTIVE ? 0 : L->row_h;
    r.x = left;
    r.y = L->title_h;
    r.w = L->w - left - L->pad;
    r.h = L->h - L->title_h - L->legend_h - bottom;
    if (r.w < 8) r.w = 8;
    if (r.h < 8) r.h = 8;
    return r;
}

/* The zoom box: a square of a third of the plot's smaller side, in the plot corner that hides the fewest
 * path points (never the catch itself), showing a cube of 5 net radii around the evader at the catch. */
static void place_inset(const nc_scene *sc, const nc_layout *L, const nc_camera *cam, nc_inset *in)
{
    const nc_traj *tr = sc->tr;
    const nc_row *last = &tr->rows[tr->n - 1];
    const double lim = 10 * (sc->ar.half + sc->ar.height);
    const int *vp = cam->vp, margin = L->pad * L->ss;
    int side = (vp[2] < vp[3] ? vp[2] : vp[3]) * 36 / 100;
    memset(in, 0, sizeof *in);
    if (side < 48 * L->ss) return;
    /* corners in order of preference: top right, top left, bottom right, bottom left */
    const int xs[4] = {vp[0] + vp[2] - margin - side, vp[0] + margin, vp[0] + vp[2] - margin - side, vp[0] + margin};
    const int ys[4] = {vp[1] + vp[3] - margin - side, vp[1] + vp[3] - margin - side, vp[1] + margin, vp[1] + margin};
    double best = HUGE_VAL;
    int pick = 0;
    for (int c = 0; c < 4; c++) {
        double cost = 0, w[2], q[3];
        for (size_t i = 0; i < tr->n; i++)
            for (int who = 0; who < 2; who++) {
                safe_point(who ? tr->rows[i].e : tr->rows[i].p, lim, q);
                if (project(cam, q, w) && w[0] >= xs[c] - margin && w[0] <= xs[c] + side + margin &&
                    w[1] >= ys[c] - margin && w[1] <= ys[c] + side + margin)
                    cost += 1;
            }
        safe_point(last->e, lim, q);
        if (project(cam, q, w) && w[0] >= xs[c] - 4 * margin && w[0] <= xs[c] + side + 4 * margin &&
            w[1] >= ys[c] - 4 * margin && w[1] <= ys[c] + side + 4 * margin)
            cost += 1e9;
        if (cost < best) {
            best = cost;
            pick = c;
        }
    }
    in->on = 1;
    in->cam = *cam;
    in->cam.persp = 0;
    in->cam.vp[0] = xs[pick];
    in->cam.vp[1] = ys[pick];
    in->cam.vp[2] = side;
    in->cam.vp[3] = side;
    const double r = 2.5 * sc->ar.net_r;
    double cube[8][3];
    for (int i = 0; i < 8; i++)
        for (int j = 0; j < 3; j++) cube[i][j] = clampd(last->e[j], -lim, lim) + ((i >> j) & 1 ? r : -r);
    camera_fit(&in->cam, (const double(*)[3])cube, 8, 0.0, -1e5, 1e5);
    in->px_per_m = in->cam.proj[0] * 0.5 * side;
    in->bar_m = 2 * sc->ar.net_r;
}

static void setup_camera(const nc_scene *sc, const nc_layout *L, int view, nc_rect pr, nc_camera *cam, nc_inset *inset)
{
    const nc_arena *ar = &sc->ar;
    const int ss = L->ss;
    cam->vp[0] = pr.x * ss;
    cam->vp[1] = (L->h - pr.y - pr.h) * ss;
    cam->vp[2] = pr.w * ss;
    cam->vp[3] = pr.h * ss;
    cam->persp = view == V_PERSPECTIVE;
    /* fit the arena box and the paths (clamped to the box grown by 10 %) */
    double grow = 0.1 * ar->half;
    double lo[3] = {-ar->half, -ar->half, 0}, hi[3] = {ar->half, ar->half, ar->height};
    size_t n = 8 + 2 * sc->tr->n, k = 0;
    double(*pts)[3] = malloc(n * sizeof *pts);
    if (!pts) n = 8;
    double corners[8][3];
    for (int i = 0; i < 8; i++) {
        corners[i][0] = i & 1 ? hi[0] : lo[0];
        corners[i][1] = i & 2 ? hi[1] : lo[1];
        corners[i][2] = i & 4 ? hi[2] : lo[2];
    }
    double(*fit)[3] = pts ? pts : corners;
    if (pts) {
        memcpy(pts, corners, sizeof corners);
        k = 8;
        for (size_t i = 0; i < sc->tr->n; i++)
            for (int who = 0; who < 2; who++) {
                const double *p = who ? sc->tr->rows[i].e : sc->tr->rows[i].p;
                for (int j = 0; j < 3; j++) pts[k][j] = clampd(p[j], lo[j] - grow, hi[j] + grow);
                k++;
            }
    }
    double centre[3] = {0, 0, 0.5 * ar->height};
    double radius = sqrt(2 * (ar->half + grow) * (ar->half + grow) + 0.25 * (ar->height + 2 * grow) * (ar->height + 2 * grow));
    if (view == V_PERSPECTIVE) {
        double dir[3] = {0.62, -1.0, 0.78}, up[3] = {0, 0, 1}, eye[3];
        normalize3(dir);
        double dist = 3.0 * radius;
        for (int i = 0; i < 3; i++) eye[i] = centre[i] + dist * dir[i];
        look_at(eye, centre, up, cam->view);
        camera_fit(cam, (const double(*)[3])fit, n, 0.03, 0.2 * dist, 4 * dist);
        if (sc->outcome == O_CATCH) place_inset(sc, L, cam, inset);
    } else {
        double far_ = 4 * radius + 10;
        double eye[3], up[3];
        if (view == V_TOP) {
            double e[3] = {0, 0, ar->height + 2 * radius}, u[3] = {0, 1, 0};
            memcpy(eye, e, sizeof e);
            memcpy(up, u, sizeof u);
        } else {
            double e[3] = {0, -ar->half - 2 * radius, 0.5 * ar->height}, u[3] = {0, 0, 1};
            memcpy(eye, e, sizeof e);
            memcpy(up, u, sizeof u);
        }
        double c2[3] = {eye[0], eye[1], eye[2]};
        if (view == V_TOP)
            c2[2] = 0;
        else
            c2[1] = 0;
        look_at(eye, c2, up, cam->view);
        camera_fit(cam, (const double(*)[3])fit, n, 0.03, 0.01, far_ + 4 * radius);
    }
    free(pts);
}

static void gl_pixel_space(const nc_layout *L)
{
    glViewport(0, 0, L->w * L->ss, L->h * L->ss);
    glMatrixMode(GL_PROJECTION);
    glLoadIdentity();
    glOrtho(0, L->w * L->ss, 0, L->h * L->ss, -1, 1);
    glMatrixMode(GL_MODELVIEW);
    glLoadIdentity();
}

static int crashed(const nc_scene *sc, int who)
{
    return sc->outcome == O_DOUBLE_CRASH || (who == 0 && sc->outcome == O_PURSUER_CRASH) ||
           (who == 1 && sc->outcome == O_EVADER_CRASH);
}

/* start rings, end discs, time ticks, the catch ring and crash crosses, m = marker radius in pixels */
static void gl_markers(const nc_scene *sc, const nc_layout *L, const nc_camera *cam, double m, int ticks)
{
    const nc_traj *tr = sc->tr;
    const nc_row *last = &tr->rows[tr->n - 1];
    const double lim = 10 * (sc->ar.half + sc->ar.height);
    (void)L;
    for (int who = 0; who < 2 && ticks; who++) {
        double done = 0; /* ticks at t0 + k * step, k = 1, 2, ...: each at the first row at or after it */
        for (size_t i = 0; i < tr->n; i++) {
            double k = floor((tr->rows[i].t - sc->t0) / sc->tick_step + 1e-6);
            if (!(k > done)) continue;
            done = k;
            double w[2], q[3];
            safe_point(who ? tr->rows[i].e : tr->rows[i].p, lim, q);
            if (!project(cam, q, w)) continue;
            gl_disc2d(w[0], w[1], 0.62 * m, who ? sc->ecol[i] : sc->pcol[i]);
            gl_disc2d(w[0], w[1], 0.30 * m, COL_WHITE);
        }
    }
    for (int who = 0; who < 2; who++) {
        double w[2], q[3];
        safe_point(who ? tr->rows[0].e : tr->rows[0].p, lim, q);
        if (ticks && project(cam, q, w)) {
            gl_ring2d(w[0], w[1], 0.45 * m, 1.0 * m, COL_WHITE);
            gl_ring2d(w[0], w[1], 0.55 * m, 0.95 * m, who ? COL_E0 : COL_P0);
        }
        safe_point(who ? last->e : last->p, lim, q);
        if (ticks && project(cam, q, w)) {
            gl_disc2d(w[0], w[1], 1.05 * m, COL_DARK);
            gl_disc2d(w[0], w[1], 0.8 * m, who ? COL_E1 : COL_P1);
        } else if (project(cam, q, w)) {
            gl_disc2d(w[0], w[1], 0.35 * m, COL_DARK);
        }
    }
    if (sc->outcome == O_CATCH && ticks) {
        double w[2], q[3];
        safe_point(last->e, lim, q);
        if (project(cam, q, w)) {
            gl_ring2d(w[0], w[1], 1.9 * m, 2.6 * m, COL_WHITE);
            gl_ring2d(w[0], w[1], 2.0 * m, 2.5 * m, COL_CATCH);
        }
    }
    for (int who = 0; who < 2; who++) {
        double w[2], q[3];
        safe_point(who ? last->e : last->p, lim, q);
        if (crashed(sc, who) && project(cam, q, w)) {
            gl_cross2d(w[0], w[1], 1.9 * m, 0.55 * m, COL_WHITE);
            gl_cross2d(w[0], w[1], 1.7 * m, 0.32 * m, COL_CRASH);
        }
    }
}

static void gl_rect_outline(const int r[4], double lw, nc_col c)
{
    double x0 = r[0], y0 = r[1], x1 = r[0] + r[2], y1 = r[1] + r[3];
    gl_bar2d(x0, y0 + 0.5 * lw, x1, y0 + 0.5 * lw, 0.5 * lw, c);
    gl_bar2d(x0, y1 - 0.5 * lw, x1, y1 - 0.5 * lw, 0.5 * lw, c);
    gl_bar2d(x0 + 0.5 * lw, y0, x0 + 0.5 * lw, y1, 0.5 * lw, c);
    gl_bar2d(x1 - 0.5 * lw, y0, x1 - 0.5 * lw, y1, 0.5 * lw, c);
}

/* the zoom on the catch: paths, net and bodies to scale, orthographic, in its own box */
static void gl_inset(const nc_scene *sc, const nc_layout *L, const nc_camera *main_cam, const nc_inset *in)
{
    const nc_row *last = &sc->tr->rows[sc->tr->n - 1];
    const nc_camera *cam = &in->cam;
    const int *r = cam->vp;
    const double lim = 10 * (sc->ar.half + sc->ar.height), m = marker_px(L);
    /* a leader from the catch in the main view to the nearest corner of the box */
    double w[2], q[3];
    safe_point(last->e, lim, q);
    if (project(main_cam, q, w)) {
        double cx = w[0] < r[0] ? r[0] : r[0] + r[2], cy = w[1] < r[1] ? r[1] : r[1] + r[3];
        if (w[0] >= r[0] && w[0] <= r[0] + r[2]) cx = r[0] + 0.5 * r[2];
        if (w[1] >= r[1] && w[1] <= r[1] + r[3]) cy = r[1] + 0.5 * r[3];
        double dx = cx - w[0], dy = cy - w[1], n = sqrt(dx * dx + dy * dy);
        if (n > 2.6 * m) gl_bar2d(w[0] + 2.6 * m * dx / n, w[1] + 2.6 * m * dy / n, cx, cy, 0.5 * L->ss, COL_CATCH);
    }
    glScissor(r[0], r[1], r[2], r[3]);
    glClearColor(COL_BG.r, COL_BG.g, COL_BG.b, 1);
    glClear(GL_COLOR_BUFFER_BIT);
    glViewport(r[0], r[1], r[2], r[3]);
    glMatrixMode(GL_PROJECTION);
    glLoadMatrixd(cam->proj);
    glMatrixMode(GL_MODELVIEW);
    glLoadMatrixd(cam->view);
    gl_net(sc, L, COL_CATCH, 1);
    line_width(L, 2.4);
    gl_path(sc, 1, 0, lim);
    gl_path(sc, 0, 0, lim);
    gl_pixel_space(L);
    glScissor(r[0], r[1], r[2], r[3]);
    /* the bodies to scale */
    for (int who = 0; who < 2; who++) {
        safe_point(who ? last->e : last->p, lim, q);
        if (!project(cam, q, w)) continue;
        double br = sc->ar.body_r * in->px_per_m;
        glColor4f(who ? COL_E1.r : COL_P1.r, who ? COL_E1.g : COL_P1.g, who ? COL_E1.b : COL_P1.b, 0.25f);
        glBegin(GL_TRIANGLE_FAN);
        glVertex2d(w[0], w[1]);
        for (int k = 0; k <= 48; k++) glVertex2d(w[0] + br * cos(2 * NC_PI * k / 48), w[1] + br * sin(2 * NC_PI * k / 48));
        glEnd();
        gl_ring2d(w[0], w[1], br - 0.6 * L->ss, br + 0.6 * L->ss, who ? COL_E0 : COL_P0);
    }
    gl_markers(sc, L, cam, 0.6 * m, 0);
    /* scale bar, bottom left */
    double bx = r[0] + 1.0 * L->pad * L->ss, by = r[1] + 1.0 * L->pad * L->ss;
    gl_bar2d(bx, by, bx + in->bar_m * in->px_per_m, by, 0.8 * L->ss, COL_DARK);
    gl_bar2d(bx, by - 2.0 * L->ss, bx, by + 3.0 * L->ss, 0.8 * L->ss, COL_DARK);
    gl_bar2d(bx + in->bar_m * in->px_per_m, by - 2.0 * L->ss, bx + in->bar_m * in->px_per_m, by + 3.0 * L->ss, 0.8 * L->ss,
             COL_DARK);
    gl_rect_outline(r, 1.5 * L->ss, COL_CATCH);
}

static void render_scene_gl(const nc_scene *sc, const nc_layout *L, int view, const nc_camera *cam,
                            const nc_inset *inset)
{
    const nc_arena *ar = &sc->ar;
    const nc_traj *tr = sc->tr;
    const nc_row *last = &tr->rows[tr->n - 1];
    const double h = ar->half, H = ar->height, g = ar->grid, lim = 10 * (h + H);
    const int ss = L->ss;

    glViewport(0, 0, L->w * ss, L->h * ss);
    glClearColor(COL_BG.r, COL_BG.g, COL_BG.b, 1);
    glClear(GL_COLOR_BUFFER_BIT);
    glViewport(cam->vp[0], cam->vp[1], cam->vp[2], cam->vp[3]);
    glMatrixMode(GL_PROJECTION);
    glLoadMatrixd(cam->proj);
    glMatrixMode(GL_MODELVIEW);
    glLoadMatrixd(cam->view);

    /* floor (perspective, top) or back wall (side), with the grid */
    if (view != V_SIDE) {
        gl_col(COL_FLOOR, 1);
        glBegin(GL_QUADS);
        glVertex3d(-h, -h, 0);
        glVertex3d(h, -h, 0);
        glVertex3d(h, h, 0);
        glVertex3d(-h, h, 0);
        glEnd();
        line_width(L, 0.8);
        gl_col(COL_GRID, 1);
        glBegin(GL_LINES);
        for (double v = -h + g; v < h - 1e-9; v += g) {
            glVertex3d(v, -h, 0);
            glVertex3d(v, h, 0);
            glVertex3d(-h, v, 0);
            glVertex3d(h, v, 0);
        }
        glEnd();
    } else {
        gl_col(COL_FLOOR, 1);
        glBegin(GL_QUADS);
        glVertex3d(-h, h, 0);
        glVertex3d(h, h, 0);
        glVertex3d(h, h, H);
        glVertex3d(-h, h, H);
        glEnd();
        line_width(L, 0.8);
        gl_col(COL_GRID, 1);
        glBegin(GL_LINES);
        for (double v = -h + g; v < h - 1e-9; v += g) {
            glVertex3d(v, h, 0);
            glVertex3d(v, h, H);
        }
        for (double v = g; v < H - 1e-9; v += g) {
            glVertex3d(-h, h, v);
            glVertex3d(h, h, v);
        }
        glEnd();
    }

    /* evader zone: translucent volume, dashed edges */
    const double zh = ar->zone_half;
    if (view == V_PERSPECTIVE) {
        gl_col(COL_ZONE, 0.05f);
        gl_box_faces(-zh, -zh, ar->zone_z0, zh, zh, ar->zone_z1);
    } else {
        gl_col(COL_ZONE, 0.08f);
        glBegin(GL_QUADS);
        if (view == V_TOP) {
            glVertex3d(-zh, -zh, ar->zone_z1);
            glVertex3d(zh, -zh, ar->zone_z1);
            glVertex3d(zh, zh, ar->zone_z1);
            glVertex3d(-zh, zh, ar->zone_z1);
        } else {
            glVertex3d(-zh, -zh, ar->zone_z0);
            glVertex3d(zh, -zh, ar->zone_z0);
            glVertex3d(zh, -zh, ar->zone_z1);
            glVertex3d(-zh, -zh, ar->zone_z1);
        }
        glEnd();
    }
    glEnable(GL_LINE_STIPPLE);
    glLineStipple(2 * ss, 0x0F0F);
    line_width(L, 1.2);
    gl_col(COL_ZONE, 1);
    gl_box_edges(-ar->zone_half, -ar->zone_half, ar->zone_z0, ar->zone_half, ar->zone_half, ar->zone_z1);
    glDisable(GL_LINE_STIPPLE);

    /* the paths' shadows on the floor and the drop lines of the end points (perspective) */
    if (view == V_PERSPECTIVE) {
        line_width(L, 1.5);
        gl_col(COL_SHADOW, 1);
        gl_path(sc, 0, 1, lim);
        gl_path(sc, 1, 1, lim);
        glEnable(GL_LINE_STIPPLE);
        glLineStipple(ss, 0x3333);
        line_width(L, 1.0);
        gl_col(COL_MUTED, 1);
        glBegin(GL_LINES);
        for (int who = 0; who < 2; who++) {
            double a[3], b[3];
            safe_point(who ? last->e : last->p, lim, a);
            memcpy(b, a, sizeof a);
            b[2] = 0;
            gl_v(a);
            gl_v(b);
        }
        glEnd();
        glDisable(GL_LINE_STIPPLE);
    }

    /* arena box */
    line_width(L, 1.5);
    gl_col(COL_ARENA, 1);
    gl_box_edges(-h, -h, 0, h, h, H);

    /* axis triad at the origin (perspective) */
    if (view == V_PERSPECTIVE) {
        line_width(L, 1.5);
        gl_col(COL_DARK, 1);
        glBegin(GL_LINES);
        glVertex3d(0, 0, 0);
        glVertex3d(g, 0, 0);
        glVertex3d(0, 0, 0);
        glVertex3d(0, g, 0);
        glVertex3d(0, 0, 0);
        glVertex3d(0, 0, g);
        glEnd();
    }

    /* the net at the last pose: green at a catch, grey otherwise */
    if (sc->outcome == O_CATCH)
        gl_net(sc, L, COL_CATCH, 1);
    else
        gl_net(sc, L, COL_MUTED, 0);

    /* the paths, coloured by time (the pursuer on top) */
    line_width(L, 2.8);
    gl_path(sc, 1, 0, lim);
    gl_path(sc, 0, 0, lim);

    /* 2D overlay in supersampled pixels: markers, then the zoom on the catch */
    gl_pixel_space(L);
    glEnable(GL_SCISSOR_TEST);
    glScissor(cam->vp[0], cam->vp[1], cam->vp[2], cam->vp[3]);
    gl_markers(sc, L, cam, marker_px(L), 1);
    if (inset->on) gl_inset(sc, L, cam, inset);
    glDisable(GL_SCISSOR_TEST);
    glFinish();
}

static void downsample(const unsigned char *rgba, int ss, int w, int h, unsigned char *rgb)
{
    const int sw = w * ss, sh = h * ss, n = ss * ss;
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w; x++) {
            unsigned sum[3] = {0, 0, 0};
            for (int j = 0; j < ss; j++) {
                /* OSMesa rows are bottom-up */
                const unsigned char *row = rgba + 4 * (size_t)(sh - 1 - (y * ss + j)) * (size_t)sw;
                for (int i = 0; i < ss; i++)
                    for (int c = 0; c < 3; c++) sum[c] += row[4 * (x * ss + i) + c];
            }
            for (int c = 0; c < 3; c++) rgb[3 * ((size_t)y * w + x) + c] = (unsigned char)((sum[c] + n / 2) / n);
        }
}

static void annotate(nc_image *im, const nc_scene *sc, const nc_layout *L, int view, const nc_camera *cam,
                     const nc_inset *inset)
{
    const nc_font *f = L->font;
    const nc_arena *ar = &sc->ar;
    const int ss = L->ss;
    char buf[256], fitted[256];
    /* title strip: the episode title on the left, the view and the arena on the right */
    snprintf(buf, sizeof buf, "%s | %s arena %gx%gx%g m", k_view_titles[view], ar->name, 2 * ar->half, 2 * ar->half,
             ar->height);
    int right_w = text_width(f, buf);
    if (right_w > L->w - 2 * L->pad) {
        snprintf(buf, sizeof buf, "%s", k_view_names[view]);
        right_w = text_width(f, buf);
    }
    int ty = L->pad;
    draw_text(im, f, L->w - L->pad - right_w, ty, buf, COL_MUTED);
    fit_text(f, sc->title, L->w - 3 * L->pad - right_w, fitted, sizeof fitted);
    draw_text(im, f, L->pad, ty, fitted, COL_TEXT);
    fill_rect(im, 0, L->title_h - 1, L->w, L->title_h, COL_GRID);

    /* tick labels on the ortho views */
    if (view != V_PERSPECTIVE) {
        double w[2];
        int last_right = -1000000;
        for (double v = -ar->half; v <= ar->half + 1e-9; v += ar->grid) {
            double p[3] = {v, -ar->half, 0};
            if (!project(cam, p, w)) continue;
            tick_label(v, buf, sizeof buf);
            int tw = text_width(f, buf), x = (int)lrint(w[0] / ss) - tw / 2;
            int y = (int)lrint(L->h - w[1] / ss) + L->pad / 2;
            if (x < last_right + f->size_px / 2) continue;
            draw_text(im, f, x, y, buf, COL_MUTED);
            last_right = x + tw;
        }
        double vmax = view == V_TOP ? ar->half : ar->height, vmin = view == V_TOP ? -ar->half : 0;
        int last_top = 1000000;
        for (double v = vmin; v <= vmax + 1e-9; v += ar->grid) {
            double p[3] = {-ar->half, view == V_TOP ? v : -ar->half, view == V_TOP ? 0 : v};
            if (!project(cam, p, w)) continue;
            tick_label(v, buf, sizeof buf);
            int tw = text_width(f, buf), x = (int)lrint(w[0] / ss) - tw - L->pad;
            int y = (int)lrint(L->h - w[1] / ss) - (f->ascent + f->descent) / 2;
            if (y + f->ascent + f->descent > last_top) continue;
            draw_text(im, f, x, y, buf, COL_MUTED);
            last_top = y;
        }
        /* axis names at the far ends */
        double px[3] = {ar->half, -ar->half, 0};
        if (project(cam, px, w)) {
            int x = (int)lrint(w[0] / ss) - L->pad / 2, y = (int)lrint(L->h - w[1] / ss) - f->ascent - f->descent - L->pad / 2;
            draw_label(im, f, x - text_width(f, "x [m]") - L->pad / 2, y, "x [m]", COL_MUTED);
        }
        double py[3] = {-ar->half, view == V_TOP ? ar->half : -ar->half, view == V_TOP ? 0 : ar->height};
        const char *name = view == V_TOP ? "y [m]" : "z [m]";
        if (project(cam, py, w)) {
            int x = (int)lrint(w[0] / ss) + L->pad, y = (int)lrint(L->h - w[1] / ss) + L->pad / 2;
            draw_label(im, f, x, y, name, COL_MUTED);
        }
    } else {
        static const char *const names[3] = {"x", "y", "z"};
        for (int a = 0; a < 3; a++) {
            double p[3] = {0, 0, 0}, w[2];
            p[a] = 1.25 * ar->grid;
            if (!project(cam, p, w)) continue;
            int x = (int)lrint(w[0] / ss) - text_width(f, names[a]) / 2;
            int y = (int)lrint(L->h - w[1] / ss) - (f->ascent + f->descent) / 2;
            draw_label(im, f, x, y, names[a], COL_TEXT);
        }
    }
    if (inset->on) {
        const int *r = inset->cam.vp;
        int x = r[0] / ss + L->pad, y = L->h - (r[1] + r[3]) / ss + L->pad / 2;
        draw_label(im, f, x, y, "at the catch (to scale)", COL_CATCH);
        snprintf(buf, sizeof buf, "%g m", inset->bar_m);
        int bx = r[0] / ss + L->pad, by = L->h - r[1] / ss - L->pad - (f->ascent + f->descent) - 2;
        draw_label(im, f, bx + (int)lrint(0.5 * inset->bar_m * inset->px_per_m / ss) - text_width(f, buf) / 2, by, buf,
                   COL_TEXT);
    }
    draw_legend(im, L);
}

/* ------------------------------------------------------------------------------------------------ */
/* PNG output                                                                                       */

static int png_encode(FILE *f, const unsigned char *rgb, int w, int h)
{
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
    if (!png) return fail("libpng: cannot create the writer");
    png_infop info = png_create_info_struct(png);
    png_bytep *rows = malloc((size_t)h * sizeof *rows);
    if (!info || !rows) {
        png_destroy_write_struct(&png, info ? &info : NULL);
        free(rows);
        return fail("out of memory");
    }
    for (int y = 0; y < h; y++) rows[y] = (png_bytep)(uintptr_t)(rgb + 3 * (size_t)y * (size_t)w);
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_write_struct(&png, &info);
        free(rows);
        return fail("libpng: write failed");
    }
    png_init_io(png, f);
    png_set_IHDR(png, info, (png_uint_32)w, (png_uint_32)h, 8, PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
                 PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    png_write_info(png, info);
    png_write_image(png, rows);
    png_write_end(png, NULL);
    png_destroy_write_struct(&png, &info);
    free(rows);
    return 0;
}

/* write to a fresh temporary file next to `path`; its name goes to tmp */
static int write_png_tmp(const char *path, const unsigned char *rgb, int w, int h, char *tmp, size_t cap)
{
    if ((size_t)snprintf(tmp, cap, "%s.tmp.XXXXXX", path) >= cap) return fail("output path too long: '%s'", path);
    int fd = mkstemp(tmp);
    if (fd < 0) {
        int err = errno;
        tmp[0] = '\0';
        return fail("cannot create a temporary file next to '%s': %s", path, strerror(err));
    }
    mode_t mask = umask(0);
    umask(mask);
    int rc = fchmod(fd, 0666 & ~mask) == 0 ? 0 : fail("cannot set the mode of '%s': %s", tmp, strerror(errno));
    FILE *f = rc == 0 ? fdopen(fd, "wb") : NULL;
    if (!f) {
        if (rc == 0) rc = fail("cannot open '%s': %s", tmp, strerror(errno));
        close(fd);
    } else {
        if (png_encode(f, rgb, w, h) != 0) rc = -1;
        if (rc == 0 && (fflush(f) != 0 || fsync(fileno(f)) != 0)) rc = fail("cannot write '%s': %s", tmp, strerror(errno));
        if (fclose(f) != 0 && rc == 0) rc = fail("cannot write '%s': %s", tmp, strerror(errno));
    }
    if (rc != 0) {
        unlink(tmp);
        tmp[0] = '\0';
    }
    return rc;
}

/* ------------------------------------------------------------------------------------------------ */
/* Command line                                                                                     */

typedef struct {
    int large, outcome, width, height, combined, supersample, timing;
    const char *title, *csv, *prefix;
} nc_options;

static void usage(FILE *out)
{
    fprintf(out,
            "usage: nc_render [options] CSV OUT_PREFIX\n"
            "Render a netcatch episode CSV to OUT_PREFIX_perspective.png, OUT_PREFIX_top.png, OUT_PREFIX_side.png.\n"
            "  --arena small|large        arena of params.toml (default small)\n"
            "  --outcome catch|pursuer_crash|evader_crash|double_crash|timeout|none  (default none)\n"
            "  --width N, --height N      size of each view in pixels, %d..%d (default 1024x768)\n"
            "  --title TEXT               title line (default: the CSV file name)\n"
            "  --combined                 also write OUT_PREFIX.png, the three views side by side\n"
            "  --supersample N            anti-aliasing factor 1..4 (default 3)\n"
            "  --timing                   print the time of each stage to stderr\n"
            "  -h, --help                 this text\n"
            "Required CSV columns (by header name, others ignored): t, pursuer_px..pz, pursuer_qw..qz,\n"
            "evader_px..pz. Rows with non-finite values are skipped and counted.\n",
            NC_MIN_DIM, NC_MAX_DIM);
}

static int parse_int(const char *s, int lo, int hi, int *out)
{
    char *end = NULL;
    errno = 0;
    long v = strtol(s, &end, 10);
    if (errno || end == s || *end || v < lo || v > hi) return -1;
    *out = (int)v;
    return 0;
}

/* 0 ok, 1 help printed, -1 usage error (message in g_err) */
static int parse_args(int argc, char **argv, nc_options *o)
{
    memset(o, 0, sizeof *o);
    o->width = 1024;
    o->height = 768;
    o->supersample = 3;
    const char *pos[2] = {NULL, NULL};
    int npos = 0, only_pos = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (only_pos || a[0] != '-' || a[1] == '\0') {
            if (npos >= 2) return fail("unexpected argument '%s' (expected CSV OUT_PREFIX)", a);
            pos[npos++] = a;
            continue;
        }
        if (strcmp(a, "--") == 0) {
            only_pos = 1;
            continue;
        }
        if (strcmp(a, "-h") == 0 || strcmp(a, "--help") == 0) return 1;
        if (strcmp(a, "--combined") == 0) {
            o->combined = 1;
            continue;
        }
        if (strcmp(a, "--timing") == 0) {
            o->timing = 1;
            continue;
        }
        static const char *const valued[] = {"--arena", "--outcome", "--width", "--height", "--title", "--supersample"};
        const char *val = NULL;
        int which = -1;
        for (int k = 0; k < (int)(sizeof valued / sizeof valued[0]); k++) {
            size_t n = strlen(valued[k]);
            if (strncmp(a, valued[k], n) == 0 && (a[n] == '\0' || a[n] == '=')) {
                which = k;
                if (a[n] == '=')
                    val = a + n + 1;
                else if (i + 1 < argc)
                    val = argv[++i];
                else
                    return fail("option %s needs a value", valued[k]);
                break;
            }
        }
        if (which < 0) return fail("unknown option '%s'", a);
        switch (which) {
        case 0:
            if (strcmp(val, "small") == 0)
                o->large = 0;
            else if (strcmp(val, "large") == 0)
                o->large = 1;
            else
                return fail("--arena must be small or large, not '%s'", val);
            break;
        case 1:
            o->outcome = -1;
            for (int k = 0; k < O_COUNT; k++)
                if (strcmp(val, k_outcomes[k]) == 0) o->outcome = k;
            if (o->outcome < 0)
                return fail("--outcome must be catch, pursuer_crash, evader_crash, double_crash, timeout or none, not '%s'",
                            val);
            break;
        case 2:
            if (parse_int(val, NC_MIN_DIM, NC_MAX_DIM, &o->width) != 0)
                return fail("--width must be an integer in %d..%d, not '%s'", NC_MIN_DIM, NC_MAX_DIM, val);
            break;
        case 3:
            if (parse_int(val, NC_MIN_DIM, NC_MAX_DIM, &o->height) != 0)
                return fail("--height must be an integer in %d..%d, not '%s'", NC_MIN_DIM, NC_MAX_DIM, val);
            break;
        case 4:
            o->title = val;
            break;
        case 5:
            if (parse_int(val, 1, 4, &o->supersample) != 0) return fail("--supersample must be 1..4, not '%s'", val);
            break;
        default:
            break;
        }
    }
    if (npos < 2) return fail("expected CSV OUT_PREFIX");
    o->csv = pos[0];
    o->prefix = pos[1];
    while (o->supersample > 1 && (o->width * o->supersample > NC_MAX_SS_DIM || o->height * o->supersample > NC_MAX_SS_DIM))
        o->supersample--;
    return 0;
}

#if defined(__SANITIZE_ADDRESS__)
/* LeakSanitizer: libOSMesa keeps its framebuffer records for the life of the process (inside Mesa, not here). */
const char *__lsan_default_suppressions(void);
const char *__lsan_default_suppressions(void) { return "leak:libOSMesa.so\n"; }
const char *__lsan_default_options(void);
const char *__lsan_default_options(void) { return "print_suppressions=0"; }
#endif

static const char *base_name(const char *path)
{
    const char *s = strrchr(path, '/');
    return s ? s + 1 : path;
}

int main(int argc, char **argv)
{
    nc_options opt;
    int pa = parse_args(argc, argv, &opt);
    if (pa == 1) {
        usage(stdout);
        return 0;
    }
    if (pa != 0) {
        fprintf(stderr, "nc_render: error: %s\n", g_err);
        usage(stderr);
        return 2;
    }

    int status = 1;
    char *text = NULL;
    size_t len = 0;
    nc_traj tr = {0};
    nc_scene sc;
    memset(&sc, 0, sizeof sc);
    OSMesaContext ctx = NULL;
    unsigned char *glbuf = NULL, *views[V_COUNT] = {NULL, NULL, NULL}, *combined = NULL;
    char paths[V_COUNT + 1][4096], tmps[V_COUNT + 1][4200];
    memset(tmps, 0, sizeof tmps);
    int nout = opt.combined ? V_COUNT + 1 : V_COUNT;

    double t_start = now_s(), t_mark = t_start;
#define NC_STAGE(name)                                                                             \
    do {                                                                                           \
        double t_now_ = now_s();                                                                   \
        if (opt.timing) fprintf(stderr, "nc_render: timing: %-28s %8.1f ms\n", name, 1e3 * (t_now_ - t_mark)); \
        t_mark = t_now_;                                                                           \
    } while (0)
    if (read_file(opt.csv, &text, &len) != 0 || parse_csv(opt.csv, text, len, &tr) != 0) goto done;
    NC_STAGE("read + parse CSV");
    if (tr.skipped)
        fprintf(stderr, "nc_render: warning: %s: skipped %zu of %zu rows with non-finite values or a zero quaternion\n",
                opt.csv, tr.skipped, tr.data_lines);
    for (int v = 0; v < nout; v++) {
        const char *suffix = v < V_COUNT ? k_view_names[v] : NULL;
        int n = suffix ? snprintf(paths[v], sizeof paths[v], "%s_%s.png", opt.prefix, suffix)
                       : snprintf(paths[v], sizeof paths[v], "%s.png", opt.prefix);
        if (n < 0 || (size_t)n >= sizeof paths[v]) {
            fail("output prefix too long");
            goto done;
        }
    }

    /* the scene */
    sc.tr = &tr;
    sc.ar = arena_get(opt.large);
    sc.outcome = opt.outcome;
    sc.supersample = opt.supersample;
    sc.title = opt.title ? opt.title : base_name(opt.csv);
    sc.t0 = HUGE_VAL;
    sc.t1 = -HUGE_VAL;
    for (size_t i = 0; i < tr.n; i++) {
        sc.t0 = fmin(sc.t0, tr.rows[i].t);
        sc.t1 = fmax(sc.t1, tr.rows[i].t);
    }
    {
        double span = sc.t1 - sc.t0, raw = span / 8, mag = raw > 0 ? pow(10.0, floor(log10(raw))) : 1;
        sc.tick_step = raw >= 5 * mag ? 5 * mag : raw >= 2 * mag ? 2 * mag : mag;
        if (sc.tick_step < 1 && span >= 1) sc.tick_step = 1;
        if (!(sc.tick_step > 0)) sc.tick_step = 1;
    }
    sc.pcol = malloc(tr.n * sizeof *sc.pcol);
    sc.ecol = malloc(tr.n * sizeof *sc.ecol);
    if (!sc.pcol || !sc.ecol) {
        fail("out of memory");
        goto done;
    }
    for (size_t i = 0; i < tr.n; i++) {
        double u = sc.t1 > sc.t0 ? (tr.rows[i].t - sc.t0) / (sc.t1 - sc.t0) : 1;
        sc.pcol[i] = mix(COL_P0, COL_P1, u);
        sc.ecol[i] = mix(COL_E0, COL_E1, u);
    }
    {
        const nc_row *last = &tr.rows[tr.n - 1];
        double ax[3][3];
        quat_axes(last->q, ax);
        for (int i = 0; i < 3; i++) {
            sc.net_c[i] = last->p[i] + sc.ar.net_r * ax[0][i];
            sc.net_y[i] = ax[1][i];
            sc.net_z[i] = ax[2][i];
        }
    }

    /* GL */
    setenv("GALLIUM_DRIVER", "llvmpipe", 0);
    const int ss = opt.supersample, W = opt.width, H = opt.height;
    glbuf = malloc(4 * (size_t)W * ss * (size_t)H * ss);
    for (int v = 0; v < V_COUNT; v++) views[v] = malloc(3 * (size_t)W * H);
    if (!glbuf || !views[0] || !views[1] || !views[2]) {
        fail("out of memory");
        goto done;
    }
    ctx = OSMesaCreateContextExt(OSMESA_RGBA, 0, 0, 0, NULL);
    if (!ctx) {
        fail("OSMesaCreateContextExt failed (is libOSMesa's software driver available?)");
        goto done;
    }
    if (!OSMesaMakeCurrent(ctx, glbuf, GL_UNSIGNED_BYTE, W * ss, H * ss)) {
        fail("OSMesaMakeCurrent failed for a %dx%d buffer", W * ss, H * ss);
        goto done;
    }
    {
        GLfloat range[2] = {1, 1};
        glGetFloatv(GL_ALIASED_LINE_WIDTH_RANGE, range);
        g_line_max = range[1] > 1 ? range[1] : 1;
    }
    NC_STAGE("GL context");
    glDisable(GL_DEPTH_TEST);
    glDisable(GL_LINE_SMOOTH);
    glDisable(GL_CULL_FACE);
    glEnable(GL_BLEND);
    glBlendFunc(GL_SRC_ALPHA, GL_ONE_MINUS_SRC_ALPHA);
    nc_layout L;
    layout_init(&L, &sc, W, H);
    for (int v = 0; v < V_COUNT; v++) {
        nc_camera cam;
        nc_rect pr = plot_rect(&L, v, &sc.ar);
        nc_inset inset;
        memset(&inset, 0, sizeof inset);
        setup_camera(&sc, &L, v, pr, &cam, &inset);
        render_scene_gl(&sc, &L, v, &cam, &inset);
        NC_STAGE(v == 0 ? "GL draw perspective" : v == 1 ? "GL draw top" : "GL draw side");
        GLenum err = glGetError();
        if (err != GL_NO_ERROR) {
            fail("OpenGL error 0x%x while rendering the %s view", (unsigned)err, k_view_names[v]);
            goto done;
        }
        downsample(glbuf, ss, W, H, views[v]);
        nc_image im = {views[v], W, H};
        annotate(&im, &sc, &L, v, &cam, &inset);
        NC_STAGE("downsample + text");
    }
    if (opt.combined) {
        combined = malloc(3 * (size_t)W * 3 * H);
        if (!combined) {
            fail("out of memory");
            goto done;
        }
        for (int y = 0; y < H; y++)
            for (int v = 0; v < V_COUNT; v++)
                memcpy(combined + 3 * ((size_t)y * 3 * W + (size_t)v * W), views[v] + 3 * (size_t)y * W, 3 * (size_t)W);
    }

    /* all temporaries first, then the renames */
    for (int v = 0; v < nout; v++) {
        const unsigned char *img = v < V_COUNT ? views[v] : combined;
        if (write_png_tmp(paths[v], img, v < V_COUNT ? W : 3 * W, H, tmps[v], sizeof tmps[v]) != 0) goto done;
        NC_STAGE("PNG encode + write");
    }
    for (int v = 0; v < nout; v++) {
        if (rename(tmps[v], paths[v]) != 0) {
            fail("cannot rename '%s' to '%s': %s", tmps[v], paths[v], strerror(errno));
            goto done;
        }
        tmps[v][0] = '\0';
    }
    for (int v = 0; v < nout; v++) printf("wrote %s\n", paths[v]);
    if (opt.timing) fprintf(stderr, "nc_render: timing: %-28s %8.1f ms\n", "total", 1e3 * (now_s() - t_start));
#undef NC_STAGE
    status = 0;

done:
    if (status != 0) fprintf(stderr, "nc_render: error: %s\n", g_err);
    for (int v = 0; v < V_COUNT + 1; v++)
        if (tmps[v][0]) unlink(tmps[v]);
    if (ctx) {
        OSMesaMakeCurrent(NULL, NULL, GL_UNSIGNED_BYTE, 0, 0);
        OSMesaDestroyContext(ctx);
    }
    free(combined);
    for (int v = 0; v < V_COUNT; v++) free(views[v]);
    free(glbuf);
    free(sc.pcol);
    free(sc.ecol);
    free(tr.rows);
    free(text);
    return status;
}
