/* nc_render: PNG files, written to a temporary name for the atomic rename in main. */
#ifndef NC_RENDER_PNG_H
#define NC_RENDER_PNG_H

#include <stddef.h>

/* encode the w x h RGB image rgb to a fresh temporary file next to path (path.tmp.XXXXXX, its name to tmp,
 * mode 0666 less the umask, synced); 0, or -1 with the message in g_err and no file left */
int write_png_tmp(const char *path, const unsigned char *rgb, int w, int h, char *tmp, size_t cap);

#endif
