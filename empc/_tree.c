/* The tree build's split search in C (empc/tree.py): sweep is _sweep of tree.py without sample points
 * (the large partitions' case, and the cells of the small ones that hold no point): the same candidates,
 * counts and key, so the same split bitwise, with four sorts and a merge per normal in place of numpy's
 * sorts and cumulative sums over (normals x thresholds) arrays.
 *
 * The library is loaded with ctypes (tree.py); the module init only makes it importable.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static int ascending(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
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
        for (q = 0; q < 4; ++q) qsort(list[q], (size_t)size[q], sizeof(double), ascending);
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

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_tree", NULL, -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__tree(void)
{
    return PyModule_Create(&module);
}
