/* nc_render's error message: the module that fails formats it into g_err, main prints it. */
#ifndef NC_RENDER_ERR_H
#define NC_RENDER_ERR_H

extern char g_err[1024];

/* printf into g_err; returns -1, so that `return fail(...)` reports and fails in one */
int fail(const char *fmt, ...);

#endif
