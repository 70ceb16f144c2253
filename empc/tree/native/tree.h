/* The tree build's split search in C (tree.c), bound with ctypes by empc/tree/kernel.py. */
#ifndef EMPC_TREE_H
#define EMPC_TREE_H

int sweep(int m, int k, int L, const double *lo, const double *hi, const int *law, double redundancy,
          double *work, double *key, double *b);
void extents(int m, int k, const int *first, const double *P, double *lo, double *hi, double *work);

#endif
