/* nc_render: software drawing on the final RGB image (text, legend, marker keys): 4x4-sampled shapes and
 * text in the fonts of nc_font.h, all in final pixels, origin top-left. */
#ifndef NC_RENDER_RASTER_H
#define NC_RENDER_RASTER_H

#include <stddef.h>

#include "nc_font.h"
#include "nc_render_scene.h"

/* w x h RGB, 3 bytes a pixel, rows top-down */
typedef struct {
    unsigned char *px;
    int w, h;
} nc_image;

/* the pixels [x0, x1) x [y0, y1) in c */
void fill_rect(nc_image *im, int x0, int y0, int x1, int y1, nc_col c);

/* anti-aliased capsule (thick segment with round ends; a disc when both ends coincide), 4x4 samples */
void sw_capsule(nc_image *im, double x0, double y0, double x1, double y1, double rad, nc_col c);

/* anti-aliased annulus r_in..r_out */
void sw_ring(nc_image *im, double cx, double cy, double r_in, double r_out, nc_col c);

int text_width(const nc_font *f, const char *s);

/* draw s with its ascender line at y_top; returns the advance */
int draw_text(nc_image *im, const nc_font *f, int x, int y_top, const char *s, nc_col c);

/* text with a white halo, for labels over the plot */
void draw_label(nc_image *im, const nc_font *f, int x, int y_top, const char *s, nc_col c);

/* s shortened with "..." to fit max_w */
void fit_text(const nc_font *f, const char *s, int max_w, char *out, size_t cap);

#endif
