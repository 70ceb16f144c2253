/* The hot loop of the point-location build (empc/locate): the LPs that place a node's regions on the
 * sides of its hyperplane, all of a node's in one call.
 *
 * LP k is max sense[k] a't over region[k]'s part in the node's cell: the region's rows (G t <= h, rows
 * offsets[r] .. offsets[r + 1] - 1) and its cuts, the hyperplanes on the node's path that cut the region
 * (codes[k width .. k width + ncut[k] - 1]: 2 j for a_j't <= b_j, 2 j + 1 for a_j't >= b_j). It starts from
 * x[k] (n entries, a point of the part) and is solved by lp_max, the enumerator's primal active-set
 * method (empc/mpqp/_lp.c). On return value[k] is a't at the optimum and x[k] the optimum (status
 * SIDE_OPTIMAL), or status says why not (the caller solves that LP another way).
 *
 * The library is loaded with ctypes; the module init only makes it importable.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "locate.h"

#define START_SLACK 1e-9         /* a start point may be off a row by this (rounding of a blend) */
#define FEASIBLE 1e-8            /* an optimum must hold every row to this */

int side_lps(int count, int n, const double *a, const int *sense, const int64_t *region,
             const int64_t *offsets, const double *G, const double *h, const double *A, const double *b,
             int width, const int64_t *codes, const int *ncut, double *x, double *value, int *status)
{
    int most = 0, done = 0;
    for (int k = 0; k < count; k++) {
        const int64_t r = region[k];
        const int m = (int)(offsets[r + 1] - offsets[r]) + ncut[k];
        most = m > most ? m : most;
    }
    double *M = malloc(((size_t)most * (n + 2) + n) * sizeof(double));
    if (M == NULL) return -1;
    double *rhs = M + (size_t)most * n, *y = rhs + most, *c = y + most;
    for (int k = 0; k < count; k++) {
        const int64_t r = region[k], first = offsets[r];
        const int own = (int)(offsets[r + 1] - first), m = own + ncut[k];
        double *xk = x + (size_t)k * n;
        memcpy(M, G + (size_t)first * n, (size_t)own * n * sizeof(double));
        memcpy(rhs, h + first, (size_t)own * sizeof(double));
        for (int i = 0; i < ncut[k]; i++) {
            const int64_t code = codes[(size_t)k * width + i], j = code >> 1;
            const double sign = (code & 1) ? -1.0 : 1.0;
            for (int l = 0; l < n; l++) M[(size_t)(own + i) * n + l] = sign * A[(size_t)j * n + l];
            rhs[own + i] = sign * b[j];
        }
        double worst = 0.0;
        for (int i = 0; i < m; i++) {
            double s = -rhs[i];
            for (int l = 0; l < n; l++) s += M[(size_t)i * n + l] * xk[l];
            worst = s > worst ? s : worst;
        }
        if (worst > START_SLACK) {
            status[k] = SIDE_START;
            continue;
        }
        for (int l = 0; l < n; l++) c[l] = sense[k] * a[l];
        int lp = lp_max(m, n, M, rhs, c, xk, y, 50 * (m + n), INFINITY);
        worst = 0.0;
        for (int i = 0; i < m && lp == 0; i++) {
            double s = -rhs[i];
            for (int l = 0; l < n; l++) s += M[(size_t)i * n + l] * xk[l];
            worst = s > worst ? s : worst;
        }
        if (lp != 0 || worst > FEASIBLE) {
            status[k] = SIDE_FAILED;
            continue;
        }
        double v = 0.0;
        for (int l = 0; l < n; l++) v += a[l] * xk[l];
        value[k] = v;
        status[k] = SIDE_OPTIMAL;
        done++;
    }
    free(M);
    return done;
}

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_locate", NULL, -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__locate(void)
{
    return PyModule_Create(&module);
}
