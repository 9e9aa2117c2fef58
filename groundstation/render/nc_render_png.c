/* nc_render: PNG encoding (libpng, no time stamp: the same pixels give the same bytes) and the temporary
 * files of the atomic write (main renames them once every view is written). */
#define _POSIX_C_SOURCE 200809L

#include "nc_render_png.h"

#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include <png.h>

#include "nc_render_err.h"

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

int write_png_tmp(const char *path, const unsigned char *rgb, int w, int h, char *tmp, size_t cap)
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
