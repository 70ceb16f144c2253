/* Point location by a walk (empc/locate): theta's region reached from a start point by crossing facets.
 *
 * The tables (docs/design.md, "Point location"): hyperplanes a_j't <= b_j (unit normals); region r's rows
 * first[r] .. first[r + 1] - 1, row i the code 2 j (a_j't <= b_j) or 2 j + 1 (a_j't >= b_j); row i's
 * neighbours across it nbr[nbr_first[i] .. nbr_first[i + 1] - 1] (none on the boundary of Theta_f).
 *
 * The walk from p0 in region r to theta follows the segment p(t) = p0 + t (theta - p0): in region r the
 * rows violated at theta by more than the margin are the ones the segment leaves r through, the first
 * at t_i = -v_i(p0) / (v_i(theta) - v_i(p0)); none violated means theta is in r. Across that row it goes
 * to the neighbour the crossing point p(t_i) violates least. A convex region meets a segment in one
 * interval, so a walk inside a convex cell visits only regions that meet the cell, each at most once
 * (the step cap is for rounding); past the cap every region is searched. The build asks each walk which
 * coordinates its crossings are due to (blame), to halve cells where that removes the most.
 *
 * The descent: a k-d tree whose node c halves its cell [lo, hi] at the middle of coordinate node_dim[c];
 * a child c >= 0 is a node, c < 0 the leaf -(c + 1), whose walk starts in leaf_region from the cell's
 * centre (leaf_start < 0) or from start_point[leaf_start] (a cell whose centre is outside Theta_f); a
 * leaf_start of INSIDE_CELL marks a cell that lies in its region, where a theta in the box needs no walk.
 *
 * The library is loaded with ctypes; the module init only makes it importable.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>

#include "locate.h"

static double row_value(int n, const double *A, const double *b, int64_t code, const double *x)
{
    const int64_t j = code >> 1;
    const double *a = A + (size_t)j * n;
    double s = -b[j];
    for (int l = 0; l < n; l++) s += a[l] * x[l];
    return (code & 1) ? -s : s;
}

static double worst_row(int n, const double *A, const double *b, const int64_t *code, const int64_t *first,
                        int64_t r, const double *x)
{
    double worst = -INFINITY;
    for (int64_t i = first[r]; i < first[r + 1]; i++) {
        const double v = row_value(n, A, b, code[i], x);
        worst = v > worst ? v : worst;
    }
    return worst;
}

/* Every region searched: the one theta violates least. */
static int64_t search(int n, const double *theta, const double *A, const double *b, const int64_t *code,
                      const int64_t *first, int64_t n_regions, double margin, int *status)
{
    int64_t best = 0;
    double least = INFINITY;
    for (int64_t r = 0; r < n_regions; r++) {
        const double v = worst_row(n, A, b, code, first, r, theta);
        if (v < least) least = v, best = r;
    }
    *status = least <= margin ? WALK_INSIDE : WALK_OUTSIDE;
    return best;
}

/* Adds to blame[l] the share of coordinate l in crossing row i on the way p0 -> theta: |a_l d_l| / sum |a d|. */
static void add_blame(int n, const double *A, int64_t code, const double *theta, const double *p0, double *blame)
{
    const double *a = A + (size_t)(code >> 1) * n;
    double sum = 0.0;
    for (int l = 0; l < n; l++) sum += fabs(a[l] * (theta[l] - p0[l]));
    if (sum > 0.0)
        for (int l = 0; l < n; l++) blame[l] += fabs(a[l] * (theta[l] - p0[l])) / sum;
}

static int64_t walk(int n, const double *theta, const double *p0, int64_t r, const double *A, const double *b,
                    const int64_t *code, const int64_t *first, const int64_t *nbr_first, const int64_t *nbr,
                    int64_t n_regions, double margin, int max_steps, double *x, double *blame, int *status,
                    int *steps)
{
    for (int step = 1; step <= max_steps; step++) {
        int64_t out = -1;
        double t_out = INFINITY;
        for (int64_t i = first[r]; i < first[r + 1]; i++) {
            const double v1 = row_value(n, A, b, code[i], theta);
            if (v1 <= margin) continue;
            const double v0 = row_value(n, A, b, code[i], p0);
            const double t = v0 < 0.0 ? -v0 / (v1 - v0) : 0.0;
            if (t < t_out) t_out = t, out = i;
        }
        if (out < 0) {
            *status = WALK_INSIDE, *steps = step;
            return r;
        }
        const int64_t k0 = nbr_first[out], k1 = nbr_first[out + 1];
        if (blame != NULL && k0 != k1) add_blame(n, A, code[out], theta, p0, blame);
        if (k0 == k1) {
            *status = WALK_OUTSIDE, *steps = step;
            return r;
        }
        if (k1 - k0 == 1) {
            r = nbr[k0];
            continue;
        }
        for (int l = 0; l < n; l++) x[l] = p0[l] + t_out * (theta[l] - p0[l]);
        double least = INFINITY;
        for (int64_t k = k0; k < k1; k++) {
            const double v = worst_row(n, A, b, code, first, nbr[k], x);
            if (v < least) least = v, r = nbr[k];
        }
    }
    *steps = WALK_SEARCHED;
    return search(n, theta, A, b, code, first, n_regions, margin, status);
}

static int all_finite(int n, const double *x)
{
    for (int l = 0; l < n; l++)
        if (!isfinite(x[l])) return 0;
    return 1;
}

static int in_box(int n, const double *x, const double *lo, const double *hi)
{
    for (int l = 0; l < n; l++)
        if (x[l] < lo[l] || x[l] > hi[l]) return 0;
    return 1;
}

int walk_batch(int count, int n, const double *theta, const double *start, const int64_t *start_region,
               const double *A, const double *b, const int64_t *code, const int64_t *first,
               const int64_t *nbr_first, const int64_t *nbr, int64_t n_regions, double margin, int max_steps,
               int64_t *region, int *status, int *steps, double *blame)
{
    double *x = malloc((size_t)n * sizeof(double));
    if (x == NULL) return -1;
    for (int k = 0; k < count; k++) {
        const double *th = theta + (size_t)k * n;
        if (!all_finite(n, th)) {
            region[k] = start_region[k], status[k] = WALK_INVALID, steps[k] = 0;
            continue;
        }
        region[k] = walk(n, th, start + (size_t)k * n, start_region[k], A, b, code, first, nbr_first, nbr,
                         n_regions, margin, max_steps, x, blame == NULL ? NULL : blame + (size_t)k * n, status + k,
                         steps + k);
    }
    free(x);
    return 0;
}

int locate_batch(int count, int n, const double *theta, const double *box_lo, const double *box_hi,
                 const int64_t *node_dim, const int64_t *node_left, const int64_t *node_right, int64_t root,
                 const int64_t *leaf_region, const int64_t *leaf_start, const double *start_point,
                 const double *A, const double *b, const int64_t *code, const int64_t *first,
                 const int64_t *nbr_first, const int64_t *nbr, int64_t n_regions, double margin, int max_steps,
                 int64_t *region, int *status, int *steps)
{
    double *x = malloc((size_t)3 * n * sizeof(double));
    if (x == NULL) return -1;
    double *lo = x + n, *hi = lo + n;
    for (int k = 0; k < count; k++) {
        const double *th = theta + (size_t)k * n;
        if (!all_finite(n, th)) {
            region[k] = 0, status[k] = WALK_INVALID, steps[k] = 0;
            continue;
        }
        for (int l = 0; l < n; l++) lo[l] = box_lo[l], hi[l] = box_hi[l];
        int64_t c = root;
        while (c >= 0) {
            const int64_t d = node_dim[c];
            const double mid = 0.5 * (lo[d] + hi[d]);
            if (th[d] <= mid) hi[d] = mid, c = node_left[c];
            else lo[d] = mid, c = node_right[c];
        }
        const int64_t leaf = -(c + 1), r = leaf_region[leaf];
        if (leaf_start[leaf] == INSIDE_CELL && in_box(n, th, box_lo, box_hi)) {
            region[k] = r, status[k] = WALK_INSIDE, steps[k] = 0;
            continue;
        }
        const double *p0 = start_point + (size_t)(leaf_start[leaf] < 0 ? 0 : leaf_start[leaf]) * n;
        if (leaf_start[leaf] < 0) {
            for (int l = 0; l < n; l++) lo[l] = 0.5 * (lo[l] + hi[l]);
            p0 = lo;
        }
        region[k] = walk(n, th, p0, r, A, b, code, first, nbr_first, nbr, n_regions, margin, max_steps, x,
                         NULL, status + k, steps + k);
    }
    free(x);
    return 0;
}

/* Whether each cell [lo_k, hi_k] lies in its start region (every row's maximum over the box, a'c + sum |a| h,
 * at most b + margin, c the centre and h the half widths), and for a cell that does not, the coordinates'
 * shares |a_l| h_l / sum |a| h summed over the rows that the box crosses (the build's split coordinate). */
int inside_batch(int count, int n, const double *lo, const double *hi, const int64_t *start_region,
                 const double *A, const double *b, const int64_t *code, const int64_t *first, double margin,
                 unsigned char *inside, double *share)
{
    for (int k = 0; k < count; k++) {
        const double *L = lo + (size_t)k * n, *H = hi + (size_t)k * n;
        double *sh = share + (size_t)k * n;
        const int64_t r = start_region[k];
        inside[k] = 1;
        for (int l = 0; l < n; l++) sh[l] = 0.0;
        for (int64_t i = first[r]; i < first[r + 1]; i++) {
            const double *a = A + (size_t)(code[i] >> 1) * n;
            const double sign = (code[i] & 1) ? -1.0 : 1.0;
            double centre = 0.0, spread = 0.0;
            for (int l = 0; l < n; l++) {
                centre += sign * a[l] * (0.5 * (L[l] + H[l]));
                spread += fabs(a[l]) * (0.5 * (H[l] - L[l]));
            }
            if (centre + spread - sign * b[code[i] >> 1] <= margin) continue;
            inside[k] = 0;
            const double scale = 1.0 / (spread > 1e-300 ? spread : 1e-300);
            for (int l = 0; l < n; l++) sh[l] += fabs(a[l]) * (0.5 * (H[l] - L[l])) * scale;
        }
    }
    return 0;
}

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_locate", NULL, -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__locate(void)
{
    return PyModule_Create(&module);
}
