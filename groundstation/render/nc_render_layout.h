/* nc_render: the layout shared by the three views (font, paddings, title strip, legend rows), and the legend. */
#ifndef NC_RENDER_LAYOUT_H
#define NC_RENDER_LAYOUT_H

#include "nc_font.h"
#include "nc_render_raster.h"
#include "nc_render_scene.h"

typedef struct {
    int kind; /* L_* of nc_render_layout.c */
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

/* L for w x h views of sc: the font for the size, paddings, strip heights, the supersampling, and the legend
 * flowed into rows (on small images without its least important items) */
void layout_init(nc_layout *L, const nc_scene *sc, int w, int h);

/* the legend strip at the bottom of the final image */
void draw_legend(nc_image *im, const nc_layout *L);

#endif
