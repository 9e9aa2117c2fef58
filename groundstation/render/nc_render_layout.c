/* nc_render: the layout of the views and the legend (nc_render_layout.h). */
#include "nc_render_layout.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "nc_render_raster.h"
#include "nc_render_scene.h"

/* the kinds of legend item (nc_legend_item.kind): the key drawn before the text, none for L_TEXT */
enum { L_GRADIENT, L_START, L_END, L_TICKS, L_TEXT, L_CATCH, L_CRASH };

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

void layout_init(nc_layout *L, const nc_scene *sc, int w, int h)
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

void draw_legend(nc_image *im, const nc_layout *L)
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
