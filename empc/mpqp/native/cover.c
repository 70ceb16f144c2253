/* The coverage certificate's facets in batch (empc/mpqp/coverage.py): is facet F of region R covered by the
 * regions listed beyond it? One call decides many facets; the Python handles only those left undecided.
 *
 * Facet f of region R lies on the hyperplane n't = g0 (unit-norm rows, scaled parameters t in [-1, 1]^n).
 * In the hyperplane t = x0 + P y (x0 = g0 n, P an orthonormal basis of n's complement, the columns but
 * one of a Householder reflection), so the facet is the polytope {y : A y <= b} of R's other rows (R lies
 * in the box, so they bound it; an LP found unbounded leaves the facet to the caller). The pieces of F not
 * yet covered start as F itself; a listed neighbour N (in its order) removes itself from a piece Q,
 * relaxed by `slack`, and each row a't <= beta by `offset_tol` max(0, -a'n) more (along the normal, as
 * coverage.py's _relaxation). A row a't <= beta of N other than the one facing F (the same hyperplane, opposite,
 * to `offset_tol`, which does not cut: coverage.py's rule) is passed over when one row of Q or of the box
 * proves a't <= beta + slack on Q (a = beta_i A_i + r with beta_i > 0: a'y <= beta_i b_i + |r|_1 Y, Y >=
 * |y|_inf on the box): the rows of a neighbour that continue a row of R across the facet, most of them,
 * need no LP. The other rows k1, k2, ... leave the parts Q and {a_kp't <= beta_kp + slack, p < q} and
 * {a_kq't >= beta_kq + slack}, q = 1, 2, ...; a row that does not cut leaves an empty part. A part whose
 * inscribed ball (in the hyperplane) is proved at most `coverage` is dropped, one with a larger ball is a
 * new piece, for the next neighbour. F is covered (verdict 0) when no piece is left, or F itself is proved
 * that thin. A listed neighbour with two rows or more that may cut Q but whose overlap with Q holds no ball
 * wider than `coverage` (by the ball LP's answer: passing over drops nothing) leaves Q whole and not
 * removed (point location may still take it): it only touches Q, and its cuts would slice Q for nothing.
 *
 * A part is dropped only on a proof, not on an LP's answer: the Farkas bound of the ball LP's multipliers
 * lambda >= 0 (max r s.t. A y + |A_i| r <= b, r <= 1: r <= lambda'b + |A'lambda - e_r|_1 max(Y, 1)). The
 * LPs (lp_max in lp.c, from a feasible point: the piece's ball centre) only find the multipliers; where
 * one stops early or its multipliers prove nothing the facet is left to the Python (verdict 1), as is a
 * piece left once every listed neighbour has been removed, or more than max_pieces pieces. The bounds are
 * computed in floating point in the hyperplane's coordinates (rounding ~1e-15, well below slack = 1e-8).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "cover.h"

#define LP_ABOVE 4          /* simplex stopped at a point beyond `above` (as in lp.c) */

#define FLAT 1e-10          /* a row whose normal, projected on the hyperplane, is shorter is constant on it */

typedef struct {
    int first, count, next, loc_first, loc_count, skip_first, skip_count;
    double radius;
} Piece;

typedef struct {
    int n, k;               /* parameters, hyperplane dimension k = n - 1 */
    double Y;               /* |y|_inf <= Y on the facet's hyperplane within the box */
    double boxrows[2 * MAX_N * MAX_N], boxinv2[2 * MAX_N];  /* the box's rows in the hyperplane */
    /* rows (k + 1 doubles each: a, b) in a growable pool: the facet's own (base) rows first */
    double *rows;
    size_t nrows, cap_rows;
    int base;
    /* pieces: their extra rows (after the base rows) in the pool, the next listed neighbour to remove,
     * the regions located beyond them (in the int pool `located`), their balls */
    Piece *pieces;
    double *centres;
    int npieces, cap_pieces;
    int *located;
    size_t nlocated, cap_located;
    /* point location: regions' neighbour lists (per row), a stamp per region */
    const int *row_at, *row_count, *values;
    const double *region_centres;           /* a point inside each region (its Chebyshev centre) */
    const double *normal;                   /* the facet's hyperplane normal't = g0 */
    double g0;
    int regions, *mark, stamp;
    /* one LP's work */
    double *A, *b, *y, *x, *cuts;
    size_t cap_lp;
    double QR[2 * MAX_N * MAX_N];                 /* the working set's factors between the LPs of a piece */
    int lps;
} Ctx;

static double dotk(int k, const double *a, const double *b)
{
    double s = 0.0;
    for (int l = 0; l < k; l++) s += a[l] * b[l];
    return s;
}

static int grow_rows(Ctx *c, size_t more)
{
    if (c->nrows + more <= c->cap_rows) return 1;
    size_t cap = 2 * (c->nrows + more) + 64;
    double *r = realloc(c->rows, cap * (size_t)(c->k + 1) * sizeof(double));
    if (r == NULL) return 0;
    c->rows = r, c->cap_rows = cap;
    return 1;
}

static int grow_lp(Ctx *c, size_t m)
{
    if (m <= c->cap_lp) return 1;
    size_t cap = 2 * m + 64, k1 = (size_t)c->k + 1;
    free(c->A);
    c->A = malloc(cap * (k1 + 4) * sizeof(double) + 2 * k1 * sizeof(double));
    if (c->A == NULL) return 0;
    c->b = c->A + cap * k1, c->y = c->b + cap, c->cuts = c->y + cap, c->x = c->cuts + 2 * cap;
    /* cuts: unused spare; x: 2 (k + 1) */
    c->cap_lp = cap;
    return 1;
}

static int push_piece(Ctx *c, Piece piece, const double *centre)
{
    if (c->npieces == c->cap_pieces) {
        int cap = 2 * c->cap_pieces + 16;
        Piece *p = realloc(c->pieces, (size_t)cap * sizeof(Piece));
        if (p != NULL) c->pieces = p;
        double *ce = realloc(c->centres, (size_t)cap * (size_t)c->k * sizeof(double));
        if (ce != NULL) c->centres = ce;
        if (p == NULL || ce == NULL) return 0;
        c->cap_pieces = cap;
    }
    c->pieces[c->npieces] = piece;
    memcpy(c->centres + (size_t)c->npieces++ * c->k, centre, (size_t)c->k * sizeof(double));
    return 1;
}

static int grow_located(Ctx *c, size_t more)
{
    if (c->nlocated + more <= c->cap_located) return 1;
    size_t cap = 2 * (c->nlocated + more) + 64;
    int *l = realloc(c->located, cap * sizeof(int));
    if (l == NULL) return 0;
    c->located = l, c->cap_located = cap;
    return 1;
}

/* The rows of a polytope: the base rows, `count` pool rows from `first`, then `nextra` rows of `extra`
 * (k + 1 doubles each) into the LP's A (rows of k columns, or k + 1 with the ball's weight column when
 * `ball`) and b; constant rows (FLAT) that hold at y = 0 are left out (the polytope only grows, and they
 * hold to FLAT sqrt(k) Y). Returns the number of rows, -1 when a constant row fails by more than that
 * (the polytope is empty in the box), -2 out of memory. */
static int assemble(Ctx *c, int first, int count, const double *extra, int nextra, int ball)
{
    const int k = c->k, k1 = k + 1, width = ball ? k1 : k;
    size_t total = (size_t)c->base + count + nextra + 1;
    if (!grow_lp(c, total)) return -2;
    int m = 0;
    for (size_t i = 0; i < (size_t)c->base + count + nextra; i++) {
        const double *row = i < (size_t)c->base ? c->rows + i * k1
                          : i < (size_t)c->base + count ? c->rows + ((size_t)first + i - c->base) * k1
                          : extra + (i - c->base - count) * k1;
        double w = sqrt(dotk(k, row, row));
        if (w <= FLAT) {
            if (row[k] >= 0.0) continue;
            if (row[k] < -FLAT * sqrt((double)k) * c->Y) return -1;    /* |a'y| <= |a|_1 Y */
        }
        double *Ai = c->A + (size_t)m * width;
        memcpy(Ai, row, (size_t)k * sizeof(double));
        if (ball) Ai[k] = w;
        c->b[m++] = row[k];
    }
    return m;
}

/* |A'lambda - cost|_1 over the m rows of A (width columns), and lambda'b in *yb: lambda >= 0 only. */
static double residual(int m, int width, const double *A, const double *b, const double *lambda,
                       const double *cost, double *yb)
{
    double r = 0.0, s = 0.0;
    for (int l = 0; l < width; l++) {
        double t = -cost[l];
        for (int i = 0; i < m; i++) if (lambda[i] > 0.0) t += lambda[i] * A[(size_t)i * width + l];
        r += fabs(t);
    }
    for (int i = 0; i < m; i++) if (lambda[i] > 0.0) s += lambda[i] * b[i];
    *yb = s;
    return r;
}

/* Is a'y <= d proved on the piece by one of its rows (i in the piece's list `which` of `nw` rows, their
 * inverse squared norms in inv2): a = beta A_i + r with beta > 0, so a'y <= beta b_i + |r|_1 Y? The
 * rows of a neighbour that continue a row of R across the facet (most) are settled so; the others are
 * left to the parts' LPs, where a row that does not cut leaves an empty part. */
static int proved_below(const Ctx *c, int nw, const double *const *which, const double *inv2, const double *a,
                        double d)
{
    const int k = c->k;
    for (int i = 0; i < nw; i++) {
        const double *row = which[i];
        double beta = dotk(k, a, row) * inv2[i];
        if (beta <= 0.0) continue;
        double r = 0.0;
        for (int l = 0; l < k; l++) r += fabs(a[l] - beta * row[l]);
        if (beta * row[k] + r * c->Y <= d) return 1;
    }
    return 0;
}

/* The inscribed ball of the part (piece rows, then nextra rows of extra): 0 a ball of radius above
 * `coverage` (its centre in centre_out), 1 proved at most `coverage` (or empty), 2 not decided, -2 out of
 * memory. The LP starts from `centre` (a point of the piece) with the radius its least weighted slack. */
static int part_ball(Ctx *c, int first, int count, const double *extra, int nextra, const double *centre,
                     double coverage, double *centre_out, double *radius_out)
{
    const int k = c->k, k1 = k + 1;
    int m = assemble(c, first, count, extra, nextra, 1);
    if (m == -1) return 1;
    if (m < 0) return m;
    double *A = c->A, *b = c->b, *x = c->x, *cost = c->x + k1;
    double r0 = 1.0;
    for (int i = 0; i < m; i++) {
        double s = (b[i] - dotk(k, A + (size_t)i * k1, centre)) / A[(size_t)i * k1 + k];
        if (s < r0) r0 = s;
    }
    double *cap = A + (size_t)m * k1;       /* r <= 1 */
    memset(cap, 0, (size_t)k1 * sizeof(double));
    cap[k] = 1.0;
    b[m++] = 1.0;
    memcpy(x, centre, (size_t)k * sizeof(double));
    x[k] = r0;
    memset(cost, 0, (size_t)k1 * sizeof(double));
    cost[k] = 1.0;
    c->lps++;
    int status = lp_max(m, k1, A, b, cost, x, c->y, 50 * (m + k1), INFINITY);
    if (status != 0) return 2;
    if (x[k] > coverage) {
        for (int i = 0; i < m; i++)          /* the centre inside, for the LPs that start from it */
            if (dotk(k1, A + (size_t)i * k1, x) - b[i] > 1e-9) return 2;
        memcpy(centre_out, x, (size_t)k * sizeof(double));
        *radius_out = x[k];
        return 0;
    }
    double yb, r = residual(m, k1, A, b, c->y, cost, &yb);
    return yb + r * (c->Y > 1.0 ? c->Y : 1.0) <= coverage ? 1 : 2;
}

/* The largest violation of region r's rows at t (n columns), stopping at the first above margin. */
static double violation(int n, const double *G, const double *g, const int *offsets, int r, const double *t,
                        double margin)
{
    double worst = -INFINITY;
    for (int i = offsets[r]; i < offsets[r + 1]; i++) {
        double v = dotk(n, G + (size_t)i * n, t) - g[i];
        if (v > margin) return v;
        if (v > worst) worst = v;
    }
    return worst;
}

/* Whether region r has a point beyond the facet's hyperplane: its centre. Only such a region is removed
 * from a piece: convex and holding the piece (relaxed) and a point beyond, it covers the side beyond the
 * piece near it, not only the piece (a region on R's side holding F would not). */
static int is_beyond(const Ctx *c, int r)
{
    return dotk(c->n, c->normal, c->region_centres + (size_t)r * c->n) > c->g0;
}

/* Whether region r is removed from the piece: R, a listed neighbour not passed over (skip, nskip: those
 * that left the piece whole), a located one. */
static int removed(int r, int region, int nnb, const int *nb, const int *loc, int nloc, const int *skip, int nskip)
{
    if (r == region) return 1;
    for (int i = 0; i < nloc; i++) if (loc[i] == r) return 1;
    for (int i = 0; i < nnb; i++)
        if (nb[i] == r) {
            for (int q = 0; q < nskip; q++) if (skip[q] == r) return 0;
            return 1;
        }
    return 0;
}

/* A region not removed from the piece (R, the listed neighbours but those passed over, the located ones) holding (to margin) a
 * point t0 + h normal, h = step, step / 10, .., step / 1e4, 0 in turn (none beyond the box, to margin):
 * first among the neighbours of the removed regions (their rows' lists), then among all; the deepest,
 * the first in order on a tie. -1 if none. Any region holding the point serves: its removal is proved. */
static int region_beyond(Ctx *c, const double *G, const double *g, const int *offsets, int region, int nnb,
                         const int *nb, const int *loc, int nloc, const int *skip, int nskip, const double *t0,
                         const double *normal, double step, double margin)
{
    const int n = c->n;
    for (int pass = 0; pass < 2; pass++) {
        double h = step;
        for (int s = 0; s < 6; s++, h = s < 5 ? h / 10.0 : 0.0) {
            double t[MAX_N];
            int outside = 0;
            for (int l = 0; l < n; l++) {
                t[l] = t0[l] + h * normal[l];
                outside |= fabs(t[l]) > 1.0 + margin;
            }
            if (outside) continue;
            int best = -1;
            double best_v = INFINITY;
            if (pass == 0) {
                if (++c->stamp == 0x7fffffff) {
                    memset(c->mark, 0, (size_t)c->regions * sizeof(int));
                    c->stamp = 1;
                }
                for (int q = -1; q < nnb + nloc; q++) {
                    int owner = q < 0 ? region : q < nnb ? nb[q] : loc[q - nnb];
                    if (owner < 0 || owner >= c->regions) continue;
                    for (int i = offsets[owner]; i < offsets[owner + 1]; i++)
                        for (int e = c->row_at[i]; e < c->row_at[i] + c->row_count[i]; e++) {
                            int r = c->values[e];
                            if (r < 0 || r >= c->regions || c->mark[r] == c->stamp) continue;
                            c->mark[r] = c->stamp;
                            if (removed(r, region, nnb, nb, loc, nloc, skip, nskip) || !is_beyond(c, r)) continue;
                            double v = violation(n, G, g, offsets, r, t, margin);
                            if (v <= margin && (v < best_v || (v == best_v && r < best))) best = r, best_v = v;
                        }
                }
            } else {
                for (int r = 0; r < c->regions; r++) {
                    double v = violation(n, G, g, offsets, r, t, margin);
                    if (v <= margin && v < best_v && !removed(r, region, nnb, nb, loc, nloc, skip, nskip) && is_beyond(c, r))
                        best = r, best_v = v;
                }
            }
            if (best >= 0) return best;
        }
    }
    return -1;
}

/* One facet: 0 covered by the listed neighbours, 1 left to the caller, -2 out of memory. */
static int one_facet(Ctx *c, const double *G, const double *g, const int *offsets, int region, int f,
                     int nnb, const int *nb, double slack, double offset_tol, double coverage, double step,
                     int max_pieces)
{
    const int n = c->n, k = c->k, k1 = k + 1;
    const double *normal = G + (size_t)f * n, g0 = g[f];
    c->normal = normal, c->g0 = g0;
    /* Householder: H = I - 2 v v' / v'v, v = normal + sign(normal_p) e_p maps normal to -sign e_p; P its
     * columns but p */
    int p = 0;
    for (int l = 1; l < n; l++) if (fabs(normal[l]) > fabs(normal[p])) p = l;
    double v[MAX_N], x0[MAX_N], P[MAX_N * MAX_N];    /* P row-major n x k */
    memcpy(v, normal, (size_t)n * sizeof(double));
    v[p] += normal[p] >= 0.0 ? 1.0 : -1.0;
    double vv = dotk(n, v, v);
    for (int i = 0; i < n; i++) {
        x0[i] = g0 * normal[i];
        for (int l = 0, col = 0; l < n; l++) {
            if (l == p) continue;
            P[i * k + col++] = (i == l ? 1.0 : 0.0) - 2.0 * v[i] * v[l] / vv;
        }
    }
    double x0norm = sqrt(dotk(n, x0, x0));
    c->Y = sqrt((double)n) + x0norm + 1e-6;
    /* base rows: R's other rows (bounded: R lies in the box; an unbounded LP leaves the facet to the
     * caller) */
    const int a0 = offsets[region], a1 = offsets[region + 1];
    c->nrows = 0;
    if (!grow_rows(c, (size_t)(a1 - a0))) return -2;
    for (int i = a0; i < a1; i++) {
        if (i == f) continue;
        double *row = c->rows + c->nrows * k1;
        const double *a = G + (size_t)i * n;
        for (int col = 0; col < k; col++) {
            double s = 0.0;
            for (int l = 0; l < n; l++) s += a[l] * P[l * k + col];
            row[col] = s;
        }
        row[k] = g[i] - dotk(n, a, x0);
        c->nrows++;
    }
    c->base = (int)c->nrows;
    for (int i = 0; i < 2 * n; i++) {                   /* row i: (i odd ? -1 : 1) e_(i / 2) t <= 1 */
        double *row = c->boxrows + (size_t)i * k1, sign = i % 2 ? -1.0 : 1.0;
        for (int col = 0; col < k; col++) row[col] = sign * P[(i / 2) * k + col];
        row[k] = 1.0 - sign * x0[i / 2];
        double w2 = dotk(k, row, row);
        c->boxinv2[i] = w2 > FLAT * FLAT ? 1.0 / w2 : 0.0;
    }
    c->npieces = 0;
    c->nlocated = 0;
    /* F itself */
    double zero[MAX_N], centre[MAX_N], radius;
    memset(zero, 0, sizeof zero);
    int status = part_ball(c, 0, 0, NULL, 0, zero, coverage, centre, &radius);
    if (status == 1) return 0;
    if (status != 0) return status == 2 ? 1 : status;
    if (!push_piece(c, (Piece){(int)c->nrows, 0, 0, 0, 0, 0, 0, radius}, centre)) return -2;
    int examined = 0, popped = 0;           /* pieces cut, pieces taken (also those j passes over) */
    while (c->npieces > 0) {
        if (++popped > 20 * max_pieces) return 1;
        Piece piece = c->pieces[--c->npieces];
        const int first = piece.first, count = piece.count, next = piece.next;
        double here[MAX_N];
        memcpy(here, c->centres + (size_t)c->npieces * k, (size_t)k * sizeof(double));
        int j, located = next >= nnb;
        if (!located) {
            j = nb[next];
            if (j == region || j < 0 || j >= c->regions || !is_beyond(c, j)) {
                piece.next++;
                if (!push_piece(c, piece, here)) return -2;
                continue;
            }
        } else {
            /* beyond every listed neighbour: a region holding a point just beyond the piece's centre */
            double t0[MAX_N];
            for (int i = 0; i < n; i++) t0[i] = x0[i] + dotk(k, P + (size_t)i * k, here);
            j = region_beyond(c, G, g, offsets, region, nnb, nb, c->located + piece.loc_first, piece.loc_count,
                              c->located + piece.skip_first, piece.skip_count, t0, normal,
                              fmin(step, 0.25 * piece.radius), slack);
            if (j < 0) return 1;                     /* none: the caller's (Theta_f's boundary, a hole) */
        }
        /* neighbour j's rows but the facing one, as rows of the hyperplane (a, beta + slack), in its order */
        const int b0 = offsets[j], b1 = offsets[j + 1], nw = c->base + count;
        double *cuts = malloc(2 * (size_t)(b1 - b0 + 1) * k1 * sizeof(double) + (size_t)(nw + 2 * n) * sizeof(double)
                              + (size_t)(nw + 2 * n) * sizeof(double *));
        if (cuts == NULL) return -2;
        double *jrows = cuts + (size_t)(b1 - b0 + 1) * k1, *inv2 = jrows + (size_t)(b1 - b0 + 1) * k1;
        const double **which = (const double **)(inv2 + nw + 2 * n);
        int nj = 0;
        for (int i = b0; i < b1; i++) {
            const double *a = G + (size_t)i * n;
            double diff = fabs(g[i] + g0);
            for (int l = 0; l < n && diff <= offset_tol; l++) diff = fmax(diff, fabs(a[l] + normal[l]));
            if (diff <= offset_tol) continue;        /* the facing facet does not cut */
            double *row = jrows + (size_t)nj++ * k1;
            for (int col = 0; col < k; col++) {
                double s = 0.0;
                for (int l = 0; l < n; l++) s += a[l] * P[l * k + col];
                row[col] = s;
            }
            /* relaxed by slack, and along the facet's normal by offset_tol (coverage.py's _minus) */
            row[k] = g[i] + slack + offset_tol * fmax(0.0, -dotk(n, a, normal)) - dotk(n, a, x0);
        }
        int ncuts = 0, used = 0, m = -3, W[MAX_N], size = 0;
        double xs[MAX_N];
        for (int i = 0; i < 2 * n; i++) {           /* the box's rows +-e_l t <= 1, as candidates only */
            double *row = c->boxrows + (size_t)i * k1;
            which[used] = row, inv2[used++] = c->boxinv2[i];
        }
        for (int i = 0; i < nw; i++) {
            const double *row = i < c->base ? c->rows + (size_t)i * k1 : c->rows + ((size_t)first + i - c->base) * k1;
            double w2 = dotk(k, row, row);
            if (w2 <= FLAT * FLAT) continue;
            which[used] = row, inv2[used++] = 1.0 / w2;
        }
        int candidates = 0;                          /* j's rows that one row of the piece or box does not pass */
        for (int i = 0; i < nj; i++) {
            double *row = jrows + (size_t)i * k1;
            if (proved_below(c, used, which, inv2, row, row[k])) continue;
            if (candidates < i) memcpy(jrows + (size_t)candidates * k1, row, (size_t)k1 * sizeof(double));
            candidates++;
        }
        /* a listed j that may cut the piece by two rows or more but meets it in no ball wider than coverage
         * (or the LP does not show one): the piece stays whole, j passed over (sound: nothing is dropped).
         * Cut by j's rows, a piece j only touches would fall into one part per row, and such slices
         * multiply over the many regions that touch a facet along its ridges. A located j holds a point
         * beyond the piece's centre: it cuts. */
        if (!located && candidates >= 2) {
            double out[MAX_N], r_out;
            status = part_ball(c, first, count, jrows, candidates, here, coverage, out, &r_out);  /* the rest hold */
            if (status == -2) {
                free(cuts);
                return -2;
            }
            if (status != 0) {                       /* j stays unremoved: its id in the piece's skip list */
                free(cuts);
                if (!grow_located(c, (size_t)piece.skip_count + 1)) return -2;
                memmove(c->located + c->nlocated, c->located + piece.skip_first, (size_t)piece.skip_count * sizeof(int));
                c->located[c->nlocated + piece.skip_count] = j;
                piece.skip_first = (int)c->nlocated;
                c->nlocated += (size_t)piece.skip_count + 1;
                piece.skip_count++;
                piece.next++;
                if (!push_piece(c, piece, here)) return -2;
                continue;
            }
        }
        for (int i = 0; i < candidates; i++) {
            double *row = cuts + (size_t)ncuts * k1;
            memcpy(row, jrows + (size_t)i * k1, (size_t)k1 * sizeof(double));
            /* max a'y over the piece, from where the last of its LPs ended (its vertex, working set and
             * factors), the first from its centre: a bound proves the row does not cut, or the LP stops at
             * a point beyond it */
            if (m == -3) {
                m = assemble(c, first, count, NULL, 0, 0);
                if (m == -2) {
                    free(cuts);
                    return -2;
                }
                memcpy(xs, here, (size_t)k * sizeof(double));
                size = 0;
            }
            if (m == -1) continue;                   /* the piece is empty */
            c->lps++;
            int st = simplex(m, k, c->A, c->b, row, xs, c->y, 50 * (m + k), row[k], W, &size, c->QR);
            if (st == 0) {
                double yb, r = residual(m, k, c->A, c->b, c->y, row, &yb);
                if (yb + r * c->Y <= row[k]) continue;
            } else if (st != LP_ABOVE) {
                memcpy(xs, here, (size_t)k * sizeof(double));
                size = 0;
            }
            ncuts++;
        }
        if (m == -1) ncuts = 0;
        if (++examined > max_pieces) {
            free(cuts);
            return 1;
        }
        /* the parts: earlier cuts held, cut q reversed */
        for (int qq = 0; qq < ncuts; qq++) {
            double *row = cuts + (size_t)qq * k1;
            for (int col = 0; col <= k; col++) row[col] = -row[col];
            double out[MAX_N], r_out;
            status = part_ball(c, first, count, cuts, qq + 1, here, coverage, out, &r_out);
            for (int col = 0; col <= k; col++) row[col] = -row[col];
            if (status == 1) continue;
            if (status != 0) {
                free(cuts);
                return status == 2 ? 1 : status;
            }
            /* the new piece: the parent's extra rows, then cuts 0..qq-1 and cut qq reversed */
            size_t at = c->nrows;
            if (!grow_rows(c, (size_t)count + qq + 1)) {
                free(cuts);
                return -2;
            }
            memmove(c->rows + at * k1, c->rows + (size_t)first * k1, (size_t)count * k1 * sizeof(double));
            memcpy(c->rows + (at + count) * k1, cuts, (size_t)(qq + 1) * k1 * sizeof(double));
            double *last = c->rows + (at + count + qq) * k1;
            for (int col = 0; col <= k; col++) last[col] = -last[col];
            c->nrows += (size_t)count + qq + 1;
            Piece child = {(int)at, count + qq + 1, located ? next : next + 1, piece.loc_first, piece.loc_count,
                           piece.skip_first, piece.skip_count, r_out};
            if (located) {                           /* its located regions: the parent's and j */
                if (!grow_located(c, (size_t)piece.loc_count + 1)) {
                    free(cuts);
                    return -2;
                }
                child.loc_first = (int)c->nlocated;
                memmove(c->located + c->nlocated, c->located + piece.loc_first, (size_t)piece.loc_count * sizeof(int));
                c->located[c->nlocated + piece.loc_count] = j;
                c->nlocated += (size_t)piece.loc_count + 1;
                child.loc_count++;
            }
            if (!push_piece(c, child, out)) {
                free(cuts);
                return -2;
            }
        }
        free(cuts);
    }
    return 0;
}

/* Facets facet[t] (rows of G, g: n columns, unit norm) of regions region[t] (rows offsets[r] ..
 * offsets[r + 1] - 1, r < regions); row i's neighbours are values[row_at[i] .. row_at[i] + row_count[i] - 1]
 * (the enumerator's lists, tried first in their order, then point location from their regions' lists and
 * then all regions; only regions whose point in region_centres (regions x n) lies beyond the facet; steps beyond a piece: min(step, radius / 4) .. 1e-4 of it, and 0, as coverage.py's
 * _region_beyond). verdict[t] 0 covered, 1 left to the caller; lps[t] the LPs solved for it. Returns 0,
 * or -1 out of memory (verdicts from the failing facet on are 1). */
int cover_facets(int n, const double *G, const double *g, const int *offsets, int regions, const int *row_at,
                 const int *row_count, const int *values, const double *region_centres, int count, const int *facet, const int *region,
                 double slack, double offset_tol, double coverage, double step, int max_pieces,
                 unsigned char *verdict, int *lps)
{
    Ctx c;
    memset(&c, 0, sizeof c);
    c.n = n, c.k = n - 1;
    c.row_at = row_at, c.row_count = row_count, c.values = values, c.regions = regions;
    c.region_centres = region_centres;
    int code = 0;
    for (int t = 0; t < count; t++) verdict[t] = 1, lps[t] = 0;
    if (n < 2 || n > MAX_N) return 0;
    c.mark = calloc((size_t)regions + 1, sizeof(int));
    if (c.mark == NULL) return -1;
    for (int t = 0; t < count; t++) {
        c.lps = 0;
        int f = facet[t];
        int s = one_facet(&c, G, g, offsets, region[t], f, row_count[f], values + row_at[f], slack, offset_tol,
                          coverage, step, max_pieces);
        lps[t] = c.lps;
        if (s < 0) {
            code = -1;
            break;
        }
        verdict[t] = (unsigned char)s;
    }
    free(c.rows), free(c.pieces), free(c.centres), free(c.A), free(c.located), free(c.mark);
    return code;
}

/* Whether the box lo .. hi misses the box tlo .. thi. */
static int misses_box(int n, const double *lo, const double *hi, const double *tlo, const double *thi)
{
    for (int l = 0; l < n; l++)
        if (thi[l] < lo[l] || tlo[l] > hi[l]) return 1;
    return 0;
}

/* The regions that hold t to `margin` (every row's violation G_i t - g_i at most margin), in order: their
 * indices in found and their largest violations in value; a region is left at its first row violated by
 * more, and regions whose box (lo, hi, count x n; NULL for none) misses t are passed over. Returns how
 * many were found: coverage.py's point location. */
int regions_holding(int n, const double *G, const double *g, const int *offsets, int count, const double *lo,
                    const double *hi, const double *t, double margin, int *found, double *value)
{
    int k = 0;
    for (int r = 0; r < count; r++) {
        if (lo != NULL && misses_box(n, lo + (size_t)r * n, hi + (size_t)r * n, t, t)) continue;
        double worst = violation(n, G, g, offsets, r, t, margin);
        if (worst <= margin) found[k] = r, value[k++] = worst;
    }
    return k;
}

int regions_in_tree(int n, const double *G, const double *g, const int *offsets, int count, int leaves,
                    int leaf_size, const double *node_lo, const double *node_hi, const int *order,
                    const double *lo, const double *hi, int points, const double *t, double margin, int *found,
                    double *value)
{
    double tlo[64], thi[64];                    /* the points' hull (n <= 64, as the kernel's max_n) */
    int stack[64], depth = 0, k = 0;
    for (int l = 0; l < n; l++) {
        tlo[l] = INFINITY, thi[l] = -INFINITY;
        for (int p = 0; p < points; p++) {
            if (t[(size_t)p * n + l] < tlo[l]) tlo[l] = t[(size_t)p * n + l];
            if (t[(size_t)p * n + l] > thi[l]) thi[l] = t[(size_t)p * n + l];
        }
    }
    stack[depth++] = 0;
    while (depth > 0) {
        int node = stack[--depth];
        if (misses_box(n, node_lo + (size_t)node * n, node_hi + (size_t)node * n, tlo, thi)) continue;
        if (node < leaves - 1) {                /* inner: children 2 node + 1, 2 node + 2 */
            stack[depth++] = 2 * node + 2;
            stack[depth++] = 2 * node + 1;
            continue;
        }
        int first = (node - (leaves - 1)) * leaf_size, last = first + leaf_size < count ? first + leaf_size : count;
        for (int j = first; j < last; j++) {
            if (misses_box(n, lo + (size_t)j * n, hi + (size_t)j * n, tlo, thi)) continue;
            double least = INFINITY;
            for (int p = 0; p < points; p++) {
                double worst = violation(n, G, g, offsets, order[j], t + (size_t)p * n, margin);
                if (worst < least) least = worst;
            }
            if (least <= margin) found[k] = order[j], value[k++] = least;
        }
    }
    return k;
}
