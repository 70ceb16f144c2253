/* The coverage certificate's facets in batch (cover.c), bound with ctypes by empc/mpqp/kernel.py. */
#ifndef EMPC_COVER_H
#define EMPC_COVER_H

#include "lp.h"

/* Decides facets facet[i] of regions region[i], i < count: verdict[i] 0 covered, 1 left to the caller;
 * lps[i] the LPs it took. Returns 0, or < 0 out of memory. */
int cover_facets(int n, const double *G, const double *g, const int *offsets, int regions, const int *row_at,
                 const int *row_count, const int *values, const double *region_centres, int count, const int *facet, const int *region,
                 double slack, double offset_tol, double coverage, double step, int max_pieces,
                 unsigned char *verdict, int *lps);
/* The regions r = list[j], j < count (r = j where list is NULL; rows offsets[r] .. offsets[r + 1] - 1 of
 * G t <= g) that hold t to margin, passing over those whose box (lo, hi: row r; NULL for none) misses t:
 * their ids r in found, their largest violation in value; returns how many. */
int regions_holding(int n, const double *G, const double *g, const int *offsets, int count, const int *list,
                    const double *lo, const double *hi, const double *t, double margin, int *found, double *value);

#endif
