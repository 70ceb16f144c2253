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
/* The regions r < count (rows offsets[r] .. offsets[r + 1] - 1 of G t <= g) that hold t to margin,
 * passing over those whose box (lo, hi; NULL for none) misses t: their ids in found, their largest
 * violation in value; returns how many. */
int regions_holding(int n, const double *G, const double *g, const int *offsets, int count, const double *lo,
                    const double *hi, const double *t, double margin, int *found, double *value);
/* The regions that hold one of the points t[p n .. p n + n - 1], p < points, to margin, their least
 * largest violation in value: the regions' boxes (lo, hi: the regions order[0 .. count - 1] in that
 * order) in a complete binary tree of boxes (node i's node_lo, node_hi hold its children's, 2 i + 1 and
 * 2 i + 2; the last leaves = a power of two nodes are leaves, leaf j the boxes j leaf_size .. (j + 1)
 * leaf_size - 1; its depth at most 62), those that miss the points' hull passed over; in the order of
 * the tree's leaves. n <= 64. */
int regions_in_tree(int n, const double *G, const double *g, const int *offsets, int count, int leaves,
                    int leaf_size, const double *node_lo, const double *node_hi, const int *order,
                    const double *lo, const double *hi, int points, const double *t, double margin, int *found,
                    double *value);

#endif
