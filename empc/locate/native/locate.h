/* The point location of large partitions (locate.c), bound with ctypes by empc/locate/kernel.py
 * (empc/native.py). The walk and the descent are those of the generated C (codegen_templates/c). */
#ifndef EMPC_LOCATE_H
#define EMPC_LOCATE_H

#include <stdint.h>

#define WALK_INSIDE 0            /* theta lies in the end region (every row to the margin) */
#define WALK_OUTSIDE 1           /* the segment left Theta_f through a facet without neighbours */
#define WALK_INVALID 2           /* theta not finite */

/* leaf_start of a cell that lies in its region (empc/locate/model.py's INSIDE_CELL). */
#define INSIDE_CELL (-2)

/* A walk's counted regions when it ended by the search of every region (the step cap was hit). */
#define WALK_SEARCHED (-1)

int walk_batch(int count, int n, const double *theta, const double *start, const int64_t *start_region,
               const double *A, const double *b, const int64_t *code, const int64_t *first,
               const int64_t *nbr_first, const int64_t *nbr, int64_t n_regions, double margin, int max_steps,
               int64_t *region, int *status, int *steps, double *blame);

int locate_batch(int count, int n, const double *theta, const double *box_lo, const double *box_hi,
                 const int64_t *node_dim, const int64_t *node_left, const int64_t *node_right, int64_t root,
                 const int64_t *leaf_region, const int64_t *leaf_start, const double *start_point,
                 const double *A, const double *b, const int64_t *code, const int64_t *first,
                 const int64_t *nbr_first, const int64_t *nbr, int64_t n_regions, double margin, int max_steps,
                 int64_t *region, int *status, int *steps);

int inside_batch(int count, int n, const double *lo, const double *hi, const int64_t *start_region,
                 const double *A, const double *b, const int64_t *code, const int64_t *first, double margin,
                 unsigned char *inside, double *share);

#endif
