/* nc_render: one view (V_*): its plot rectangle and camera, the scene drawn with GL at L->ss times the size
 * (a current context with the blending state of main), the filter down to the final image, and the text
 * and legend on it. */
#ifndef NC_RENDER_GL_H
#define NC_RENDER_GL_H

#include "nc_render_layout.h"
#include "nc_render_raster.h"
#include "nc_render_scene.h"

typedef struct {
    int x, y, w, h; /* plot rectangle, final pixels, origin top-left */
} nc_rect;

/* the zoom on the catch (perspective view): its own orthographic camera in a corner of the plot */
typedef struct {
    int on;
    nc_camera cam;
    double px_per_m, bar_m;
} nc_inset;

/* read the driver's widest line; once, with the context current, before drawing */
void gl_line_range_init(void);

/* the plot rectangle of the view: inside the title and legend strips, room for the ortho views' tick labels */
nc_rect plot_rect(const nc_layout *L, int view, const nc_arena *ar);

/* the view's camera fitted to the arena and the paths in pr; the inset placed at a catch (perspective), left
 * off otherwise (the caller zeroes it) */
void setup_camera(const nc_scene *sc, const nc_layout *L, int view, nc_rect pr, nc_camera *cam, nc_inset *inset);

/* the view drawn into the current GL buffer (finished on return; glGetError tells of a failure) */
void render_scene_gl(const nc_scene *sc, const nc_layout *L, int view, const nc_camera *cam,
                     const nc_inset *inset);

/* the w x h RGB image from the (w ss) x (h ss) RGBA GL buffer, box-filtered, rows turned top-down */
void downsample(const unsigned char *rgba, int ss, int w, int h, unsigned char *rgb);

/* the text on the final image: title strip, tick labels or axis names, the inset's labels, and the legend */
void annotate(nc_image *im, const nc_scene *sc, const nc_layout *L, int view, const nc_camera *cam,
              const nc_inset *inset);

#endif
