/* nc_render's error message: the module that fails formats it, main prints it. */
#include "nc_render_err.h"

#include <stdarg.h>
#include <stdio.h>

char g_err[1024];

int fail(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(g_err, sizeof g_err, fmt, ap);
    va_end(ap);
    return -1;
}
