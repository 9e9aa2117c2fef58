/* nc_render: the trajectory CSV (netcatch sil --trajectories), columns found by header name. */
#ifndef NC_RENDER_CSV_H
#define NC_RENDER_CSV_H

#include <stddef.h>

/* one row: time, pursuer position and unit quaternion (w, x, y, z, body to world), evader position */
typedef struct {
    double t, p[3], q[4], e[3];
} nc_row;

/* the rows kept; skipped counts those with a non-finite value or a zero quaternion, of data_lines */
typedef struct {
    nc_row *rows;
    size_t n, cap, skipped, data_lines;
} nc_traj;

/* the whole file, NUL-terminated, into *out (the caller frees it); 0, or -1 with the message in g_err */
int read_file(const char *path, char **out, size_t *len);

/* the rows of text into tr (the caller frees tr->rows, also after a failure); 0, or -1 with the message
 * naming path and, for a bad field, its line and column */
int parse_csv(const char *path, const char *text, size_t len, nc_traj *tr);

#endif
