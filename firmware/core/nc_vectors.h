#ifndef NC_VECTORS_H
#define NC_VECTORS_H
/* Runs the policy on every input of in_path and writes out_path; the count, or -1 on an I/O error. */
long nc_vectors_run(const char *in_path, const char *out_path);
#endif
