/* The tree build's split search in C (empc/tree/): sweep is _sweep of the Python without sample points
 * (the large partitions' case, and the cells of the small ones that hold no point): the same candidates,
 * counts and key, so the same split bitwise, with four sorts and a merge per normal in place of numpy's
 * sorts and cumulative sums over (normals x thresholds) arrays.
 *
 * extents gives the sweep its vertex extents (min and max per point set, in place of numpy's reduceat).
 *
 * Its functions are declared in tree.h and bound with ctypes (empc/native.py); it is an extension
 * module only so that pip builds it, and its module init only makes it importable.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tree.h"

/* Sorts x[0 .. n - 1] ascending: quicksort on the median of three, insertion sort below 16 entries
 * (qsort's comparator calls were a third of the sweep). */
static void sort(double *x, int n)
{
    while (n > 16) {
        double *a = x, *b = x + n / 2, *c = x + n - 1, pivot, t;
        int i = 0, j = n - 1;
        if (*b < *a) t = *a, *a = *b, *b = t;
        if (*c < *b) t = *b, *b = *c, *c = t;
        if (*b < *a) t = *a, *a = *b, *b = t;
        pivot = *b;
        for (;;) {                       /* Hoare partition: x[0 .. j] <= pivot <= x[j + 1 .. n - 1] */
            while (x[i] < pivot) ++i;
            while (pivot < x[j]) --j;
            if (i >= j) break;
            t = x[i], x[i] = x[j], x[j] = t;
            ++i, --j;
        }
        if (j + 1 < n - j - 1) {         /* recurse on the smaller side, loop on the larger */
            sort(x, j + 1);
            x += j + 1, n -= j + 1;
        } else {
            sort(x + j + 1, n - j - 1);
            n = j + 1;
        }
    }
    for (int i = 1; i < n; ++i) {
        double v = x[i];
        int j = i - 1;
        for (; j >= 0 && v < x[j]; --j) x[j + 1] = x[j];
        x[j + 1] = v;
    }
}

/* key a < key b, lexicographically over 5 entries */
static int less(const double *a, const double *b)
{
    int i;
    for (i = 0; i < 5; ++i)
        if (a[i] != b[i]) return a[i] < b[i];
    return 0;
}

/* The best offset along each of m normals for k regions with vertex extents lo, hi (m x k, row-major)
 * and law labels law (k, 0 .. L - 1): a region is left of a't = b for b > lo + redundancy, right for
 * b < hi - redundancy, a law where one of its regions is. Candidates are the midpoints between
 * consecutive distinct thresholds (regions' and laws'), admissible where each side has fewer than k
 * regions; key (most laws of a side, summed laws, most regions of a side, summed regions, -gap), the
 * first smallest in (normal, offset) order. Writes key (5) and *b; returns the normal's row, or -1 when
 * no offset is admissible. work: 2 (k + L) doubles. */
int sweep(int m, int k, int L, const double *lo, const double *hi, const int *law, double redundancy,
          double *work, double *key, double *b)
{
    double *list[4] = {work, work + k, work + 2 * k, work + 2 * k + L};
    const int size[4] = {k, k, L, L};
    const int total = 2 * (k + L);
    int i, r, best = -1;
    for (i = 0; i < m; ++i) {
        int at[4] = {0, 0, 0, 0}, t, q;
        for (r = 0; r < L; ++r) {
            list[2][r] = INFINITY;
            list[3][r] = -INFINITY;
        }
        for (r = 0; r < k; ++r) {
            const double enter = lo[(size_t)i * k + r] + redundancy, leave = hi[(size_t)i * k + r] - redundancy;
            list[0][r] = enter;
            list[1][r] = leave;
            if (enter < list[2][law[r]]) list[2][law[r]] = enter;
            if (leave > list[3][law[r]]) list[3][law[r]] = leave;
        }
        for (q = 0; q < 4; ++q) sort(list[q], size[q]);
        for (t = 0; t < total - 1; ++t) {
            double v = 0.0, w = INFINITY, gap;
            int low = -1, nL, nR, lawsL, lawsR;
            for (q = 0; q < 4; ++q)            /* the smallest head of the four lists */
                if (at[q] < size[q] && (low < 0 || list[q][at[q]] < v)) {
                    v = list[q][at[q]];
                    low = q;
                }
            at[low]++;
            for (q = 0; q < 4; ++q)
                if (at[q] < size[q] && list[q][at[q]] < w) w = list[q][at[q]];
            gap = w - v;
            if (!(gap > 0)) continue;
            nL = at[0];
            nR = k - at[1];
            lawsL = at[2];
            lawsR = L - at[3];
            if (nL >= k || nR >= k) continue;
            {
                const double candidate[5] = {lawsL > lawsR ? lawsL : lawsR, lawsL + lawsR, nL > nR ? nL : nR,
                                             nL + nR, -gap};
                if (best < 0 || less(candidate, key)) {
                    memcpy(key, candidate, sizeof candidate);
                    *b = 0.5 * (v + w);
                    best = i;
                }
            }
        }
    }
    return best;
}

/* The extents of k point sets along m normals (_extents of tree.py): lo[i k + r], hi[i k + r] the smallest
 * and largest P[v m + i] over the points v = first[r] .. first[r + 1] - 1, P the points' projections
 * (row-major, a row per point, a column per normal). The same values as numpy's minimum / maximum.reduceat
 * over the rows (min and max are exact; a zero may differ in sign), each set's extremes gathered in work
 * (2 m doubles). */
void extents(int m, int k, const int *first, const double *P, double *lo, double *hi, double *work)
{
    double *low = work, *high = work + m;
    int r, i, v;
    for (r = 0; r < k; ++r) {
        memcpy(low, P + (size_t)first[r] * m, (size_t)m * sizeof(double));
        memcpy(high, low, (size_t)m * sizeof(double));
        for (v = first[r] + 1; v < first[r + 1]; ++v) {
            const double *row = P + (size_t)v * m;
            for (i = 0; i < m; ++i) {
                low[i] = row[i] < low[i] ? row[i] : low[i];
                high[i] = row[i] > high[i] ? row[i] : high[i];
            }
        }
        for (i = 0; i < m; ++i) {
            lo[(size_t)i * k + r] = low[i];
            hi[(size_t)i * k + r] = high[i];
        }
    }
}

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_tree", NULL, -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__tree(void)
{
    return PyModule_Create(&module);
}
