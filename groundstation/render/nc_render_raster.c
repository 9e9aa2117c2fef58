/* nc_render: software drawing on the final RGB image, 4x4-sampled coverage (nc_render_raster.h). */
#include "nc_render_raster.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "nc_render_scene.h"

/* colour c with coverage a over pixel (x, y), rounded; nothing outside the image */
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

void fill_rect(nc_image *im, int x0, int y0, int x1, int y1, nc_col c)
{
    for (int y = y0; y < y1; y++)
        for (int x = x0; x < x1; x++) blend(im, x, y, c, 1);
}

void sw_capsule(nc_image *im, double x0, double y0, double x1, double y1, double rad, nc_col c)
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

void sw_ring(nc_image *im, double cx, double cy, double r_in, double r_out, nc_col c)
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

int text_width(const nc_font *f, const char *s)
{
    int w = 0;
    for (; *s; s++) w += glyph(f, *s)->advance;
    return w;
}

int draw_text(nc_image *im, const nc_font *f, int x, int y_top, const char *s, nc_col c)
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

void draw_label(nc_image *im, const nc_font *f, int x, int y_top, const char *s, nc_col c)
{
    for (int dy = -1; dy <= 1; dy++)
        for (int dx = -1; dx <= 1; dx++)
            if (dx || dy) draw_text(im, f, x + dx, y_top + dy, s, COL_BG);
    draw_text(im, f, x, y_top, s, c);
}

void fit_text(const nc_font *f, const char *s, int max_w, char *out, size_t cap)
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
