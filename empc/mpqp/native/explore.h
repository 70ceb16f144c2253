/* The enumerator's exploration loop (explore.c): its state, the callbacks into the Python, and the
 * functions empc/mpqp/kernel.py binds. */
#ifndef EMPC_EXPLORE_H
#define EMPC_EXPLORE_H

#include <stdint.h>

#include "layout.h"
#include "lp.h"

typedef int (*Finish)(const int *key, int k, int status);   /* stored id (ex_store), -1 none */
typedef void (*Cover)(int r, int f);                         /* the neighbours by ex_push */
typedef int (*Width)(int id, int f, int p, const double *ratios, int q);   /* 1 or 0 */

typedef struct {
    char *data;
    int n, cap;           /* elements used, allocated */
} Pool;

typedef struct Workers Workers;

/* The pools, read by the Python (kernel.py mirrors this struct's head up to failed; explore_layouts
 * lets the loader check it). Per stored region
 * (id): its active set's size and offset in keys, its facets' count and offset in the facet pools, the
 * offsets of its multipliers (lam, k x (n + 1)) and of its facets' alpha (nf x k), its ball, its law.
 * Per facet: the row G t <= g, the tags (count, offset in tkind / tindex), whether its entering
 * constraint is outside the span (outside), its neighbours once resolved (count, offset in nbs). Per
 * region found, in order: its id (order). Facets bounding Theta_f: (id, facet) pairs (boundary).
 * Once a region is crossed its multipliers and (unless reverse may read them again) alpha are dropped as
 * the pools grow (reclaim: lam_at, alpha_at -1, the pools compacted); ex_release frees what only the
 * exploration reads when it is over, ex_drop a pool once copied out. */
typedef struct {
    Pool k, nf, key_at, facet_at, lam_at, alpha_at, radius, center, Kz, kz;
    Pool keys, G, g, outside, tag_n, tag_at, nb_n, nb_at, tkind, tindex, lam, alpha, nbs, order, boundary, list;
    int head, lps, rejected;
    int exact_lps;                       /* LPs the Python solved by HiGHS for results offered (ex_offer) */
    int failed;                          /* set by the Python when a callback raised: its value is void */
    /* private */
    const Problem *pb;
    Region *out;
    Finish finish;
    Cover cover;
    Width width;
    int max_regions, words;
    double margin, close;
    Pool masks, entry_id, entry_found;    /* the hash table's entries: active set, stored id (-1 rejected), found */
    int *slot, slots;                     /* entry + 1 by hash, 0 empty; slots a power of 2 */
    uint64_t *mask;                       /* scratch */
    Workers *workers;                     /* NULL: one thread */
    int ahead;                            /* the next found region whose facets' sets are to be queued */
    Pool offer_masks, offer;              /* results computed elsewhere (ex_offer): active set, Offer */
    int *offer_slot, offer_slots;         /* offer + 1 by hash, 0 empty; 0 slots: none offered */
    int swept;                            /* found regions whose crossing-only state was dropped (reclaim) */
    int live;                             /* the first stored id whose multipliers are still held */
} Explorer;

int ex_store(Explorer *X, const int *key, int k, int nf, const double *G, const double *g, const int *start,
             const int *kind, const int *index, const unsigned char *outside, const double *alpha,
             const double *lam, const double *center, double radius, const double *Kz, const double *kz);
int ex_lookup(Explorer *X, const int *key, int k);
int ex_add(Explorer *X, int id);
int ex_push(Explorer *X, int r);
int ex_explore(Explorer *X, int budget);
Explorer *ex_new(const Problem *pb, Region *out, int max_regions, double margin, double close, Finish finish,
                 Cover cover, Width width, int threads);
void ex_facets(const Explorer *X, double *G, double *g, int *nb_at, int *nb_n);
void ex_free(Explorer *X);
void ex_release(Explorer *X);
void ex_drop(Pool *pool);
int ex_compute(Explorer *X, int count, const int *keys, const int *sizes, int *status, int *weak, int *lps);
int ex_offer(Explorer *X, int count, const int *keys, const int *sizes, const int *status, const int *weak,
             const int *lps, const int *exact, const int *nf, const double *G, const double *g, const int *tag_n, const int *kind,
             const int *index, const unsigned char *outside, const double *alpha, const double *lam,
             const double *center, const double *radius, const double *Kz, const double *kz);
int ex_ahead(Explorer *X, const int *ids, int count, int *keys, int *sizes, int *from, int cap);
const EmpcLayout *explore_layouts(void);

#endif
