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
 *
 * This file: the command line, the scene of the episode and main's stages. The rest: nc_render_csv.c (the
 * CSV), nc_render_scene.c (arena, colours, camera math), nc_render_layout.c (title strip, legend),
 * nc_render_gl.c (one view: camera, GL drawing, filter down, text), nc_render_raster.c (software shapes
 * and text), nc_render_png.c (PNG files), nc_render_err.c (the error message main prints).
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <GL/osmesa.h>

#include "nc_render_csv.h"
#include "nc_render_err.h"
#include "nc_render_gl.h"
#include "nc_render_layout.h"
#include "nc_render_png.h"
#include "nc_render_raster.h"
#include "nc_render_scene.h"

#define NC_MIN_DIM 64
#define NC_MAX_DIM 4096
#define NC_MAX_SS_DIM 8192 /* supersampled buffer limit */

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

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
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
    gl_line_range_init();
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
