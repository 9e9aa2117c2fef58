/* nc_render: one view: its camera, the scene drawn with GL (supersampled), the filter down, and the text
 * (nc_render_gl.h). */
#include "nc_render_gl.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <GL/gl.h>

#include "nc_render_layout.h"
#include "nc_render_raster.h"
#include "nc_render_scene.h"

#define NC_PI 3.14159265358979323846

/* the title strip's names of the views, by V_* */
static const char *const k_view_titles[V_COUNT] = {"perspective", "top (x right, y up)", "side from -y (x right, z up)"};

/* ------------------------------------------------------------------------------------------------ */
/* GL drawing                                                                                       */

/* the widest line the driver draws (gl_line_range_init); line_width() clamps to it */
static float g_line_max = 1;

void gl_line_range_init(void)
{
    GLfloat range[2] = {1, 1};
    glGetFloatv(GL_ALIASED_LINE_WIDTH_RANGE, range);
    g_line_max = range[1] > 1 ? range[1] : 1;
}

static void line_width(const nc_layout *L, double px)
{
    double w = px * L->ss * (L->h >= 480 ? L->h / 768.0 : 480 / 768.0) * 1.25;
    glLineWidth((GLfloat)(w < 1 ? 1 : w > g_line_max ? g_line_max : w));
}

static void gl_col(nc_col c, float a) { glColor4f(c.r, c.g, c.b, a); }
static void gl_v(const double p[3]) { glVertex3d(p[0], p[1], p[2]); }

/* marker radius in supersampled pixels */
static double marker_px(const nc_layout *L) { return (L->h >= 480 ? L->h / 768.0 : 480 / 768.0) * 6.0 * L->ss; }

/* corner i of the box: bit 0 picks x1 over x0, bit 1 y1, bit 2 z1 */
static void box_corners(double x0, double y0, double z0, double x1, double y1, double z1, double c[8][3])
{
    for (int i = 0; i < 8; i++) {
        c[i][0] = i & 1 ? x1 : x0;
        c[i][1] = i & 2 ? y1 : y0;
        c[i][2] = i & 4 ? z1 : z0;
    }
}

static void gl_box_edges(double x0, double y0, double z0, double x1, double y1, double z1)
{
    double c[8][3];
    box_corners(x0, y0, z0, x1, y1, z1, c);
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
    box_corners(x0, y0, z0, x1, y1, z1, c);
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

static void tick_label(double v, char *buf, size_t cap)
{
    if (fabs(v) < 1e-9) v = 0;
    snprintf(buf, cap, "%g", v);
}

nc_rect plot_rect(const nc_layout *L, int view, const nc_arena *ar)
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

void setup_camera(const nc_scene *sc, const nc_layout *L, int view, nc_rect pr, nc_camera *cam, nc_inset *inset)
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

void render_scene_gl(const nc_scene *sc, const nc_layout *L, int view, const nc_camera *cam,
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

void downsample(const unsigned char *rgba, int ss, int w, int h, unsigned char *rgb)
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

void annotate(nc_image *im, const nc_scene *sc, const nc_layout *L, int view, const nc_camera *cam,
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
