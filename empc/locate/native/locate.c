/* The hot loop of the point-location build (empc/locate): the LPs that place a node's regions on the
 * sides of its hyperplane, all of a node's in one call.
 *
 * LP k is max sense[k] a't over region[k]'s part in the node's cell: the region's rows (G t <= h, rows
 * offsets[r] .. offsets[r + 1] - 1) and its cuts, the hyperplanes on the node's path that cut the region
 * (codes[k width .. k width + ncut[k] - 1]: 2 j for a_j't <= b_j, 2 j + 1 for a_j't >= b_j). It starts from
 * x[k] (n entries, a point of the part) and is solved by lp_max, the enumerator's primal active-set
 * method (empc/mpqp/native/lp.c). On return value[k] is a't at the optimum and x[k] the optimum (status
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

/* The part of region S[i] in the cell (rows and cuts) into M, rhs; returns its number of rows. */
static int part_rows(int n, int64_t r, const int64_t *offsets, const double *G, const double *h,
                     const double *A, const double *b, const int64_t *codes, int ncut, double *M, double *rhs)
{
    const int64_t first = offsets[r];
    const int own = (int)(offsets[r + 1] - first);
    memcpy(M, G + (size_t)first * n, (size_t)own * n * sizeof(double));
    memcpy(rhs, h + first, (size_t)own * sizeof(double));
    for (int i = 0; i < ncut; i++) {
        const int64_t code = codes[i], j = code >> 1;
        const double sign = (code & 1) ? -1.0 : 1.0;
        for (int l = 0; l < n; l++) M[(size_t)(own + i) * n + l] = sign * A[(size_t)j * n + l];
        rhs[own + i] = sign * b[j];
    }
    return own + ncut;
}

/* Does the part (M, rhs: m rows) reach beyond sense a't > sense b + margin? From x (a point of it, copied).
 * 1 yes, 0 no, -1 undecided (a start off a row, an LP that ended otherwise: the caller counts it as yes). */
static int beyond(int m, int n, const double *M, const double *rhs, const double *a, double b, int sense,
                  double margin, const double *x0, double *x, double *y, double *c)
{
    memcpy(x, x0, (size_t)n * sizeof(double));
    for (int i = 0; i < m; i++) {
        double s = -rhs[i];
        for (int l = 0; l < n; l++) s += M[(size_t)i * n + l] * x[l];
        if (s > START_SLACK) return -1;
    }
    for (int l = 0; l < n; l++) c[l] = sense * a[l];
    const double above = sense * b + margin;
    int lp = lp_max(m, n, M, rhs, c, x, y, 50 * (m + n), above);
    double v = 0.0;
    for (int l = 0; l < n; l++) v += c[l] * x[l];
    if (lp == 4) return 1;                       /* LP_ABOVE: a point beyond, feasible along the way */
    if (lp != 0) return -1;
    return v > above;
}

/* The exact key of each candidate split J[k] of a node of m regions S (points P, balls in the cell
 * where inball, cuts codes / ncut of width) as place() in build.py decides the sides: keys[4 k ..] =
 * the larger number of laws of the children, the regions on both sides, the larger number of regions,
 * the summed number of laws (law: the regions' labels 0 .. n_laws - 1, by position). A region with the hyperplane as a facet (plane, side of its rows) is on its
 * side; a ball in the cell that crosses it, on both; else its point's side, and the other by an LP
 * stopped once the part reaches beyond (an undecided LP counts as beyond: conservative), none for a side
 * the region's bounding box (lo, hi: regions x n) does not reach. Returns 0,
 * or -1 out of memory. */
int score_splits(int count, int n, const int64_t *J, const double *A, const double *b, int m,
                 const int64_t *S, const double *P, const unsigned char *inball, int width, const int64_t *codes,
                 const int *ncut, const int64_t *offsets, const double *G, const double *h,
                 const int64_t *plane, const signed char *side, const double *centres, const double *radii,
                 const int64_t *law, int n_laws, const double *lo, const double *hi, double margin, int64_t *keys)
{
    int most = 0;
    for (int i = 0; i < m; i++) {
        const int rows = (int)(offsets[S[i] + 1] - offsets[S[i]]) + ncut[i];
        most = rows > most ? rows : most;
    }
    double *M = malloc(((size_t)most * (n + 2) + 2 * (size_t)n) * sizeof(double));
    int *seen = calloc((size_t)n_laws, sizeof(int));
    if (M == NULL || seen == NULL) {
        free(M), free(seen);
        return -1;
    }
    double *rhs = M + (size_t)most * n, *y = rhs + most, *c = y + most, *x = c + n;
    for (int k = 0; k < count; k++) {
        const int64_t j = J[k];
        const double *a = A + (size_t)j * n;
        const double bj = b[j];
        int64_t n_left = 0, n_right = 0, both = 0, laws_left = 0, laws_right = 0;
        for (int i = 0; i < m; i++) {
            const int64_t r = S[i];
            int left = 0, right = 0, known = 0;
            for (int64_t q = offsets[r]; q < offsets[r + 1]; q++) {
                if (plane[q] == j && side[q] != 0) {
                    known = 1;
                    left = side[q] > 0, right = side[q] < 0;
                    break;
                }
            }
            if (!known) {
                const double *p = P + (size_t)i * n, *ctr = centres + (size_t)r * n;
                double d = -bj, dc = -bj;
                for (int l = 0; l < n; l++) d += a[l] * p[l], dc += a[l] * ctr[l];
                if (inball[i] && fabs(dc) < radii[r] - margin) {
                    left = right = 1;
                } else {
                    /* the region's box bounds a't: no LP for a side it cannot reach */
                    double top = -bj, bottom = -bj;
                    for (int l = 0; l < n; l++) {
                        const double u = a[l] * lo[(size_t)r * n + l], v = a[l] * hi[(size_t)r * n + l];
                        top += u > v ? u : v, bottom += u < v ? u : v;
                    }
                    left = d < -margin, right = d > margin;
                    const int rows = (!right && top > margin) || (!left && bottom < -margin)
                        ? part_rows(n, r, offsets, G, h, A, b, codes + (size_t)i * width, ncut[i], M, rhs) : 0;
                    if (!right && top > margin) right = beyond(rows, n, M, rhs, a, bj, 1, margin, p, x, y, c) != 0;
                    if (!left && bottom < -margin) left = beyond(rows, n, M, rhs, a, bj, -1, margin, p, x, y, c) != 0;
                    if (!left && !right) left = 1;
                }
            }
            n_left += left, n_right += right, both += left && right;
            /* laws: seen[l] bit 1 on the left, bit 2 on the right, for this candidate (reset below) */
            const int64_t l = law[i];
            if (left && !(seen[l] & 1)) seen[l] |= 1, laws_left++;
            if (right && !(seen[l] & 2)) seen[l] |= 2, laws_right++;
        }
        for (int i = 0; i < m; i++) seen[law[i]] = 0;
        keys[4 * k] = laws_left > laws_right ? laws_left : laws_right;
        keys[4 * k + 1] = both;
        keys[4 * k + 2] = n_left > n_right ? n_left : n_right;
        keys[4 * k + 3] = laws_left + laws_right;
        if (n_left >= m || n_right >= m) keys[4 * k] = INT64_MAX;    /* no progress: never taken */
    }
    free(M), free(seen);
    return 0;
}

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_locate", NULL, -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__locate(void)
{
    return PyModule_Create(&module);
}
