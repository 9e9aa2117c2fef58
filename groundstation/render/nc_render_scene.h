/* nc_render: the scene of one episode (colours, outcome and view codes, the arena, colours by time, the net)
 * and the camera math (column-major matrices, as GL). */
#ifndef NC_RENDER_SCENE_H
#define NC_RENDER_SCENE_H

#include <stddef.h>

#include "nc_render_csv.h"

typedef struct {
    float r, g, b;
} nc_col;

/* static: constants each file folds into its code (an unused one costs nothing) */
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
extern const char *const k_outcomes[O_COUNT]; /* the names of --outcome */

enum { V_PERSPECTIVE, V_TOP, V_SIDE, V_COUNT };
extern const char *const k_view_names[V_COUNT]; /* the output files' suffixes */

/* an arena of params.toml in metres: the box [-half, half]^2 x [0, height], the evader zone, the net and
 * body radii, and the floor grid's step */
typedef struct {
    const char *name;
    double half, height, zone_half, zone_z0, zone_z1, net_r, body_r, grid;
} nc_arena;

/* what every view draws: the rows, the arena, the options that change the picture, the time range and its
 * tick step, the colour of each row, and the net at the last row (centre, body y and z) */
typedef struct {
    const nc_traj *tr;
    nc_arena ar;
    int outcome, supersample;
    const char *title;
    double t0, t1, tick_step;
    nc_col *pcol, *ecol; /* per row */
    double net_c[3], net_y[3], net_z[3];
} nc_scene;

/* the sizes of params.toml's small or large arena, and a grid step */
nc_arena arena_get(int large);

/* a + u (b - a), u clamped to [0, 1] */
nc_col mix(nc_col a, nc_col b, double u);

/* body-to-world rotation of a unit quaternion (w, x, y, z): column c = body axis c in the world */
void quat_axes(const double q[4], double ax[3][3]);

/* v scaled to unit length */
void normalize3(double v[3]);

/* the view matrix of an eye looking at centre, with up pointing up in the picture (as gluLookAt) */
void look_at(const double eye[3], const double centre[3], const double up[3], double m[16]);

typedef struct {
    double view[16], proj[16], mvp[16];
    int persp;
    int vp[4]; /* GL viewport in supersampled pixels, origin bottom-left */
} nc_camera;

/* Fit the projection so every point lies inside the viewport, with a relative margin. */
void camera_fit(nc_camera *cam, const double (*pts)[3], size_t n, double margin, double near_, double far_);

/* world point -> supersampled window pixel (origin bottom-left); 0 when behind the camera */
int project(const nc_camera *cam, const double p[3], double win[2]);

#endif
