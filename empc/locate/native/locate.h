/* The point-location build's compiled part (locate.c), bound with ctypes by empc/locate/lp.py (empc/native.py). */
#ifndef EMPC_LOCATE_H
#define EMPC_LOCATE_H

#include <stdint.h>

#include "lp.h"                  /* lp_max: the enumerator's LP (empc/mpqp/native/lp.c, compiled in) */

#define SIDE_OPTIMAL 0           /* value and point decided */
#define SIDE_START 1             /* the start point is off a row by more than START_SLACK */
#define SIDE_FAILED 2            /* the LP did not end optimal and feasible: the caller decides */


int side_lps(int count, int n, const double *a, const int *sense, const int64_t *region,
             const int64_t *offsets, const double *G, const double *h, const double *A, const double *b,
             int width, const int64_t *codes, const int *ncut, double *x, double *value, int *status);

int score_splits(int count, int n, const int64_t *J, const double *A, const double *b, int m,
                 const int64_t *S, const double *P, const unsigned char *inball, int width, const int64_t *codes,
                 const int *ncut, const int64_t *offsets, const double *G, const double *h,
                 const int64_t *plane, const signed char *side, const double *centres, const double *radii,
                 const int64_t *law, int n_laws, const double *lo, const double *hi, double margin,
                 int64_t *keys);

#endif
