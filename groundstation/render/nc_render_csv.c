/* nc_render: the trajectory CSV, read whole and parsed by header name (nc_render_csv.h). */
#include "nc_render_csv.h"

#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "nc_render_err.h"

/* the required columns, by the header names of netcatch sil --trajectories */
enum { C_T, C_PX, C_PY, C_PZ, C_QW, C_QX, C_QY, C_QZ, C_EX, C_EY, C_EZ, C_COUNT };
static const char *const k_columns[C_COUNT] = {"t",          "pursuer_px", "pursuer_py", "pursuer_pz",
                                               "pursuer_qw", "pursuer_qx", "pursuer_qy", "pursuer_qz",
                                               "evader_px",  "evader_py",  "evader_pz"};

int read_file(const char *path, char **out, size_t *len)
{
    FILE *f = fopen(path, "rb");
    if (!f) return fail("cannot open '%s': %s", path, strerror(errno));
    size_t cap = 1 << 16, n = 0;
    char *buf = malloc(cap + 1);
    if (!buf) {
        fclose(f);
        return fail("out of memory");
    }
    for (;;) {
        if (n == cap) {
            char *grown = cap > SIZE_MAX / 4 ? NULL : realloc(buf, 2 * cap + 1);
            if (!grown) {
                free(buf);
                fclose(f);
                return fail("out of memory reading '%s'", path);
            }
            buf = grown;
            cap *= 2;
        }
        size_t got = fread(buf + n, 1, cap - n, f);
        n += got;
        if (got == 0) break;
    }
    int bad = ferror(f);
    int err = errno;
    fclose(f);
    if (bad) {
        free(buf);
        return fail("cannot read '%s': %s", path, strerror(err));
    }
    buf[n] = '\0';
    *out = buf;
    *len = n;
    return 0;
}

static void trim(const char **s, const char **e)
{
    while (*s < *e && (**s == ' ' || **s == '\t' || **s == '"')) (*s)++;
    while (*e > *s && ((*e)[-1] == ' ' || (*e)[-1] == '\t' || (*e)[-1] == '\r' || (*e)[-1] == '"')) (*e)--;
}

static int parse_number(const char *s, const char *e, double *out)
{
    char buf[64];
    trim(&s, &e);
    size_t n = (size_t)(e - s);
    if (n == 0 || n >= sizeof buf) return -1;
    memcpy(buf, s, n);
    buf[n] = '\0';
    char *end = NULL;
    *out = strtod(buf, &end);
    return end == buf + n ? 0 : -1;
}

static int push_row(nc_traj *tr, const nc_row *r)
{
    if (tr->n == tr->cap) {
        size_t cap = tr->cap ? 2 * tr->cap : 1024;
        nc_row *grown = cap > SIZE_MAX / sizeof *grown ? NULL : realloc(tr->rows, cap * sizeof *grown);
        if (!grown) return fail("out of memory");
        tr->rows = grown;
        tr->cap = cap;
    }
    tr->rows[tr->n++] = *r;
    return 0;
}

int parse_csv(const char *path, const char *text, size_t len, nc_traj *tr)
{
    const char *p = text, *end = text + len;
    if (len >= 3 && memcmp(p, "\xEF\xBB\xBF", 3) == 0) p += 3;
    const char *eol = memchr(p, '\n', (size_t)(end - p));
    if (!eol) eol = end;
    const char *hs = p, *he = eol;
    trim(&hs, &he);
    if (hs == he) return fail("%s: empty file (no header line)", path);

    size_t nhdr = 1;
    for (const char *c = p; c < eol; c++) nhdr += *c == ',';
    int *map = malloc(nhdr * sizeof *map);
    if (!map) return fail("out of memory");
    long col[C_COUNT];
    for (int j = 0; j < C_COUNT; j++) col[j] = -1;
    size_t k = 0;
    for (const char *fs = p;; k++) {
        const char *comma = memchr(fs, ',', (size_t)(eol - fs));
        const char *fe = comma ? comma : eol, *ts = fs, *te = fe;
        trim(&ts, &te);
        map[k] = -1;
        for (int j = 0; j < C_COUNT; j++)
            if (col[j] < 0 && (size_t)(te - ts) == strlen(k_columns[j]) && memcmp(ts, k_columns[j], (size_t)(te - ts)) == 0) {
                col[j] = (long)k;
                map[k] = j;
            }
        if (!comma) break;
        fs = comma + 1;
    }
    char missing[512] = "";
    for (int j = 0; j < C_COUNT; j++)
        if (col[j] < 0) {
            size_t used = strlen(missing);
            snprintf(missing + used, sizeof missing - used, "%s%s", used ? ", " : "", k_columns[j]);
        }
    if (missing[0]) {
        free(map);
        return fail("%s: missing required column(s): %s", path, missing);
    }

    size_t lineno = 1;
    for (p = eol < end ? eol + 1 : end; p < end; p = eol < end ? eol + 1 : end) {
        lineno++;
        eol = memchr(p, '\n', (size_t)(end - p));
        if (!eol) eol = end;
        const char *ls = p, *le = eol;
        trim(&ls, &le);
        if (ls == le) continue;
        tr->data_lines++;
        double v[C_COUNT] = {0};
        k = 0;
        for (const char *fs = p;; k++) {
            const char *comma = memchr(fs, ',', (size_t)(eol - fs));
            const char *fe = comma ? comma : eol;
            if (k < nhdr && map[k] >= 0 && parse_number(fs, fe, &v[map[k]]) != 0) {
                const char *ts = fs, *te = fe;
                trim(&ts, &te);
                int shown = (int)(te - ts > 40 ? 40 : te - ts);
                const char *name = k_columns[map[k]];
                free(map);
                return fail("%s: line %zu, column '%s': not a number: '%.*s'", path, lineno, name, shown, ts);
            }
            if (!comma) break;
            fs = comma + 1;
        }
        if (k + 1 != nhdr) {
            free(map);
            return fail("%s: line %zu has %zu fields, the header has %zu", path, lineno, k + 1, nhdr);
        }
        int finite = 1;
        for (int j = 0; j < C_COUNT; j++) finite &= isfinite(v[j]) != 0;
        double qn = sqrt(v[C_QW] * v[C_QW] + v[C_QX] * v[C_QX] + v[C_QY] * v[C_QY] + v[C_QZ] * v[C_QZ]);
        if (!finite || !(qn > 1e-6)) {
            tr->skipped++;
            continue;
        }
        nc_row r = {v[C_T],
                    {v[C_PX], v[C_PY], v[C_PZ]},
                    {v[C_QW] / qn, v[C_QX] / qn, v[C_QY] / qn, v[C_QZ] / qn},
                    {v[C_EX], v[C_EY], v[C_EZ]}};
        if (push_row(tr, &r) != 0) {
            free(map);
            return -1;
        }
    }
    free(map);
    if (tr->data_lines == 0) return fail("%s: empty trajectory (a header but no data rows)", path);
    if (tr->n == 0)
        return fail("%s: empty trajectory (all %zu rows have non-finite values or a zero quaternion)", path,
                    tr->skipped);
    return 0;
}
