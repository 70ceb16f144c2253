/* The enumerator's exploration in C: empc.mpqp.solver._Enumerator's run, cross, _entering, _steps,
 * _reverse, _known_or_new and add, one for one (the Python there is the reference and the fallback
 * without a compiler; both give the same regions in the same order). Regions are crossed facet by facet
 * in breadth-first order; active sets are bitmasks in an open-addressing hash table; the regions
 * computed (found or not yet) live in pools, by id. What the C does not decide it hands back to the
 * Python through callbacks: a region whose Chebyshev ball or minimal form critical_region leaves
 * (finish), a facet covered point by point (cover), and an exchange's piece of a facet that
 * exchange_pieces leaves (width); when one raises, the Python sets failed and the C returns
 * CALLBACK_FAILED. Loaded with ctypes by empc/mpqp/kernel.py.
 *
 * Worker threads (threads > 1 in ex_new) compute critical regions ahead of the loop: before region r
 * is crossed, the sets one step across the unresolved facets of the regions found after it (a dual
 * facet's set less i, a primal facet's exchange, or of several the one the ratio test picks at the
 * region's centre) are queued, and a worker computes each into its own task. The loop's compute takes
 * a task's result in place of calling critical_region (a function of the set alone), so the regions,
 * their order and every count are those of one thread; the loop alone changes the explorer's state. */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200809L      /* pthread_sigmask and sched_yield under -std=c11 */
#endif
#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "explore.h"
#include "layout.h"

#if !defined(_WIN32) && !defined(__STDC_NO_ATOMICS__)
#define THREADS 1
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <stdatomic.h>
#endif

#define OUT_OF_MEMORY (-2)
#define OVER_BUDGET (-3)         /* more than max_regions regions */
#define CALLBACK_FAILED (-4)     /* the Python raised: it holds the exception */
#define OUTSIDE 1                /* outside[q]: j outside the span (critical_region's 1) */
#define FARKAS 2                 /* outside[q], set by reclaim: j inside, no alpha_i > rank (the Farkas boundary) */


#define AT(pool, type) ((type *)(pool).data)

/* count more elements of size bytes at the end of the pool: their index, or -1 out of memory */
static int take(Pool *p, int count, size_t size)
{
    if (count > INT_MAX / 2 - p->n) return -1;
    if (p->n + count > p->cap) {
        size_t cap = p->cap ? (size_t)p->cap : 64;
        while (cap < (size_t)(p->n + count)) cap *= 2;
        char *data = realloc(p->data, cap * size);
        if (data == NULL) return -1;
        p->data = data, p->cap = (int)cap;
    }
    int at = p->n;
    p->n += count;
    return at;
}

#define TAKE(pool, count, type) take(&(pool), (count), sizeof(type))

/* the pool's capacity doubled, its elements kept (out of memory: left as it is, for take to report) */
static void grow(Pool *p, size_t size)
{
    const int n = p->n;
    if (take(p, p->cap - p->n + 1, size) >= 0) p->n = n;
}

static void to_mask(const Explorer *X, const int *key, int k, uint64_t *mask)
{
    memset(mask, 0, (size_t)X->words * sizeof(uint64_t));
    for (int j = 0; j < k; j++) mask[key[j] >> 6] |= (uint64_t)1 << (key[j] & 63);
}

static unsigned hash(const uint64_t *mask, int words)
{
    uint64_t h = 0x9e3779b97f4a7c15ULL;
    for (int w = 0; w < words; w++) {
        h ^= mask[w];
        h *= 0xff51afd7ed558ccdULL;
        h ^= h >> 33;
    }
    return (unsigned)h;
}

/* the entry of an active set, or -1 */
static int find(const Explorer *X, const uint64_t *mask)
{
    const uint64_t *masks = AT(X->masks, uint64_t);
    for (unsigned s = hash(mask, X->words) & (unsigned)(X->slots - 1);; s = (s + 1) & (unsigned)(X->slots - 1)) {
        int e = X->slot[s] - 1;
        if (e < 0) return -1;
        if (!memcmp(masks + (size_t)e * X->words, mask, (size_t)X->words * sizeof(uint64_t))) return e;
    }
}

static int place(Explorer *X, int e)
{
    const uint64_t *mask = AT(X->masks, uint64_t) + (size_t)e * X->words;
    unsigned s = hash(mask, X->words) & (unsigned)(X->slots - 1);
    while (X->slot[s]) s = (s + 1) & (unsigned)(X->slots - 1);
    X->slot[s] = e + 1;
    return e;
}

/* a new entry (the set not in the table): its index, or -1 out of memory */
static int insert(Explorer *X, const uint64_t *mask, int id)
{
    if (2 * (X->masks.n / X->words + 1) > X->slots) {      /* at most half full */
        int *slot = calloc((size_t)X->slots * 2, sizeof(int));
        if (slot == NULL) return -1;
        free(X->slot);
        X->slot = slot, X->slots *= 2;
        for (int e = 0; e < X->entry_id.n; e++) place(X, e);
    }
    int at = TAKE(X->masks, X->words, uint64_t), e = TAKE(X->entry_id, 1, int);
    if (at < 0 || e < 0 || TAKE(X->entry_found, 1, int) < 0) return -1;
    memcpy(AT(X->masks, uint64_t) + at, mask, (size_t)X->words * sizeof(uint64_t));
    AT(X->entry_id, int)[e] = id;
    AT(X->entry_found, int)[e] = -1;
    return place(X, e);
}

/* A result computed elsewhere (ex_offer, from ex_compute on another process): what critical_region
 * gave for the set, its LPs, and the region's stored id when it gave one. compute takes it in place of
 * calling critical_region (a function of the set alone), counting the same LPs: the loop's regions, their
 * order and every count stay those of one thread. */
typedef struct {
    int id, status, weak, lps, exact;      /* exact: of the LPs, those the Python's HiGHS solved */
} Offer;

/* the offer of an active set, or -1 */
static int offer_find(const Explorer *X, const uint64_t *mask)
{
    if (!X->offer_slots) return -1;
    const uint64_t *masks = AT(X->offer_masks, uint64_t);
    const unsigned wrap = (unsigned)(X->offer_slots - 1);
    for (unsigned s = hash(mask, X->words) & wrap;; s = (s + 1) & wrap) {
        int e = X->offer_slot[s] - 1;
        if (e < 0) return -1;
        if (!memcmp(masks + (size_t)e * X->words, mask, (size_t)X->words * sizeof(uint64_t))) return e;
    }
}

static void offer_place(Explorer *X, int e)
{
    const uint64_t *mask = AT(X->offer_masks, uint64_t) + (size_t)e * X->words;
    const unsigned wrap = (unsigned)(X->offer_slots - 1);
    unsigned s = hash(mask, X->words) & wrap;
    while (X->offer_slot[s]) s = (s + 1) & wrap;
    X->offer_slot[s] = e + 1;
}

/* a new offer (the set not offered yet): 0, or -1 out of memory */
static int offer_insert(Explorer *X, const uint64_t *mask, Offer offer)
{
    if (2 * (X->offer.n + 1) > X->offer_slots) {           /* at most half full */
        int slots = X->offer_slots ? 2 * X->offer_slots : 1024;
        int *slot = calloc((size_t)slots, sizeof(int));
        if (slot == NULL) return -1;
        free(X->offer_slot);
        X->offer_slot = slot, X->offer_slots = slots;
        for (int e = 0; e < X->offer.n; e++) offer_place(X, e);
    }
    int at = TAKE(X->offer_masks, X->words, uint64_t), e = TAKE(X->offer, 1, Offer);
    if (at < 0 || e < 0) return -1;
    memcpy(AT(X->offer_masks, uint64_t) + at, mask, (size_t)X->words * sizeof(uint64_t));
    AT(X->offer, Offer)[e] = offer;
    offer_place(X, e);
    return 0;
}

/* Whether steps reads alpha of facet q of a crossed region again: reverse, from a region found later,
 * steps back across a facet left without neighbours (a primal one, j inside the span); of those, the
 * ones where no alpha_i exceeds rank (the Farkas boundary, what steps then returns) are marked FARKAS
 * in outside, which steps reads first. */
static int alpha_read_again(Explorer *X, int id)
{
    const int k = AT(X->k, int)[id], at = AT(X->facet_at, int)[id];
    int again = 0;
    for (int f = 0; f < AT(X->nf, int)[id]; f++) {
        const int q = at + f;
        if (AT(X->nb_n, int)[q] || AT(X->tag_n, int)[q] != 1 || AT(X->outside, unsigned char)[q] ||
            AT(X->tkind, int)[AT(X->tag_at, int)[q]] != KIND_PRIMAL)
            continue;
        const double *alpha = AT(X->alpha, double) + AT(X->alpha_at, int)[id] + (size_t)f * k;
        int inside = 0;
        for (int i = 0; i < k; i++) inside |= alpha[i] > X->pb->rank;
        if (inside) again = 1;
        else AT(X->outside, unsigned char)[q] = FARKAS;
    }
    return again;
}

/* Drops the multipliers (lam) and alpha of the regions crossed (those found before the one being
 * crossed), which only crossing reads (cross and next_set read the region crossed or later ones), but
 * for the alpha reverse may read again (alpha_read_again): the two pools compacted in place, by id
 * (their blocks are in id order), offsets -1 for those dropped. At a pool's growth, so the pools hold
 * about the frontier's multipliers, not every region's; doubled when over half is still held. */
static void reclaim(Explorer *X)
{
    const int n1 = X->pb->n + 1, done = X->head - 1;
    for (; X->swept < done; X->swept++) {
        const int id = AT(X->order, int)[X->swept];
        if (AT(X->lam_at, int)[id] < 0) continue;
        if (!alpha_read_again(X, id)) AT(X->alpha_at, int)[id] = -1;
        AT(X->lam_at, int)[id] = -1;
    }
    size_t lam = 0, alpha = 0;
    int first = -1;
    for (int id = X->live; id < X->k.n; id++) {
        const int k = AT(X->k, int)[id], l = AT(X->lam_at, int)[id], a = AT(X->alpha_at, int)[id];
        if (l >= 0) {
            memmove(AT(X->lam, double) + lam, AT(X->lam, double) + l, (size_t)k * n1 * sizeof(double));
            AT(X->lam_at, int)[id] = (int)lam, lam += (size_t)k * n1;
        }
        if (a >= 0) {
            const size_t size = (size_t)AT(X->nf, int)[id] * k;
            memmove(AT(X->alpha, double) + alpha, AT(X->alpha, double) + a, size * sizeof(double));
            AT(X->alpha_at, int)[id] = (int)alpha, alpha += size;
        }
        if (first < 0 && (l >= 0 || a >= 0)) first = id;
    }
    X->live = first < 0 ? X->k.n : first;      /* the ids before hold nothing: not walked again */
    X->lam.n = (int)lam, X->alpha.n = (int)alpha;
    if (2 * X->lam.n > X->lam.cap) grow(&X->lam, sizeof(double));
    if (2 * X->alpha.n > X->alpha.cap) grow(&X->alpha, sizeof(double));
}

/* Stores a region: its sorted active set, facets (nf rows of G, g; facet q's tags kind / index at
 * start[q] .. start[q + 1] - 1; outside and alpha as critical_region writes them), multipliers, ball and
 * law. Returns its id, or -1 out of memory. */
int ex_store(Explorer *X, const int *key, int k, int nf, const double *G, const double *g, const int *start,
             const int *kind, const int *index, const unsigned char *outside, const double *alpha,
             const double *lam, const double *center, double radius, const double *Kz, const double *kz)
{
    const int n = X->pb->n, nv = X->pb->nv, tags = start[nf] - start[0];
    if (X->lam.n + k * (n + 1) > X->lam.cap || X->alpha.n + nf * k > X->alpha.cap) reclaim(X);
    int id = TAKE(X->k, 1, int), key_at = TAKE(X->keys, k, int), facet = TAKE(X->g, nf, double);
    int tag_at = TAKE(X->tkind, tags, int), lam_at = TAKE(X->lam, k * (n + 1), double);
    int alpha_at = TAKE(X->alpha, nf * k, double);
    if (id < 0 || key_at < 0 || facet < 0 || tag_at < 0 || lam_at < 0 || alpha_at < 0 ||
        TAKE(X->nf, 1, int) < 0 || TAKE(X->key_at, 1, int) < 0 || TAKE(X->facet_at, 1, int) < 0 ||
        TAKE(X->lam_at, 1, int) < 0 || TAKE(X->alpha_at, 1, int) < 0 || TAKE(X->radius, 1, double) < 0 ||
        TAKE(X->center, n, double) < 0 || TAKE(X->Kz, nv * n, double) < 0 || TAKE(X->kz, nv, double) < 0 ||
        TAKE(X->G, nf * n, double) < 0 || TAKE(X->outside, nf, unsigned char) < 0 ||
        TAKE(X->tag_n, nf, int) < 0 || TAKE(X->tag_at, nf, int) < 0 || TAKE(X->nb_n, nf, int) < 0 ||
        TAKE(X->nb_at, nf, int) < 0 || TAKE(X->tindex, tags, int) < 0)
        return -1;
    AT(X->k, int)[id] = k, AT(X->nf, int)[id] = nf, AT(X->key_at, int)[id] = key_at;
    AT(X->facet_at, int)[id] = facet, AT(X->lam_at, int)[id] = lam_at, AT(X->alpha_at, int)[id] = alpha_at;
    AT(X->radius, double)[id] = radius;
    memcpy(AT(X->keys, int) + key_at, key, (size_t)k * sizeof(int));
    memcpy(AT(X->G, double) + (size_t)facet * n, G, (size_t)nf * n * sizeof(double));
    memcpy(AT(X->g, double) + facet, g, (size_t)nf * sizeof(double));
    memcpy(AT(X->outside, unsigned char) + facet, outside, (size_t)nf);
    memcpy(AT(X->tkind, int) + tag_at, kind + start[0], (size_t)tags * sizeof(int));
    memcpy(AT(X->tindex, int) + tag_at, index + start[0], (size_t)tags * sizeof(int));
    for (int q = 0; q < nf; q++) {
        AT(X->tag_n, int)[facet + q] = start[q + 1] - start[q];
        AT(X->tag_at, int)[facet + q] = tag_at + start[q] - start[0];
        AT(X->nb_n, int)[facet + q] = 0;
        AT(X->nb_at, int)[facet + q] = 0;
    }
    memcpy(AT(X->lam, double) + lam_at, lam, (size_t)k * (n + 1) * sizeof(double));
    memcpy(AT(X->alpha, double) + alpha_at, alpha, (size_t)nf * k * sizeof(double));
    memcpy(AT(X->center, double) + (size_t)id * n, center, (size_t)n * sizeof(double));
    memcpy(AT(X->Kz, double) + (size_t)id * nv * n, Kz, (size_t)nv * n * sizeof(double));
    memcpy(AT(X->kz, double) + (size_t)id * nv, kz, (size_t)nv * sizeof(double));
    return id;
}

#ifdef THREADS
/* A Region's buffers (sized as empc.mpqp.kernel.RegionKernel's): what critical_region returns (the law,
 * multipliers, ball and facets: a task's) or what it works in (a worker's); 0 out of memory. */
enum { RESULT, SCRATCH };

static int region_new(const Problem *pb, Region *out, int part)
{
    const size_t m = (size_t)pb->m, nv = (size_t)pb->nv, n = (size_t)pb->n, P = m + 2 * n;
    const size_t reals = part == RESULT ? nv * (n + 1) + nv * n + nv + n + P * n + P + P * nv
                                        : 2 * nv * nv + P * n + 2 * P + (size_t)region_work(pb->m, pb->nv, pb->n);
    const size_t ints = part == RESULT ? 3 * P + 1 : 3 * P + 1 + 4 * P;
    double *d = malloc(reals * sizeof(double));
    int *i = malloc(ints * sizeof(int));
    unsigned char *u = malloc(P);
    if (d == NULL || i == NULL || u == NULL) {
        free(d), free(i), free(u);
        return 0;
    }
    if (part == RESULT) {
        out->lam = d, out->Kz = d + nv * (n + 1), out->kz = out->Kz + nv * n, out->center = out->kz + nv;
        out->Gf = out->center + n, out->gf = out->Gf + P * n, out->alpha = out->gf + P;
        out->fstart = i, out->fkind = i + P + 1, out->findex = out->fkind + P;
        out->outside = u;
    } else {
        out->Qt = d, out->W = d + nv * nv, out->G = out->W + nv * nv, out->g = out->G + P * n;
        out->bound = out->g + P, out->work = out->bound + P;
        out->start = i, out->kind = i + P + 1, out->index = out->kind + P, out->iwork = out->index + P;
        out->keep = u;
    }
    return 1;
}

static void region_free(Region *out, int part)
{
    if (part == RESULT)
        free(out->lam), free(out->fstart), free(out->outside);
    else
        free(out->Qt), free(out->start), free(out->keep);
}

/* A task's life: queued by the loop, claimed (by a worker, or cancelled by the loop back to free), done
 * by the worker, taken by the loop (free). */
enum { TASK_FREE, TASK_QUEUED, TASK_CLAIMED, TASK_DONE };

typedef struct {
    Region out;                                   /* its results; a worker's buffers while it computes */
    int key[MAX_N + 1], k, region, seq, status;   /* the set, the found region that queued it, when, result */
    uint64_t *mask;                               /* the set as a bitmask (words of the explorer) */
    atomic_int state;
} Task;

#define TASKS_PER_WORKER 64      /* enough queued sets that a worker rarely waits while the loop is in
                                  * Python (point-wise covers) */

typedef struct {
    Workers *P;
    Region scratch;
    pthread_t thread;
} Worker;

struct Workers {
    const Problem *pb;
    Task *tasks;
    int count, stop, threads, queued;     /* tasks; queued: the number of the last task queued */
    int results, scratches;               /* the buffers made (all but out of memory) */
    uint64_t *masks;
    Worker *worker;
    pthread_mutex_t lock;                 /* for wake */
    pthread_cond_t wake;
};

/* A worker takes the task queued last (furthest ahead of the loop, which computes the nearer ones
 * itself when it reaches them first: taking the first instead, a worker was often on the one the loop
 * came to wait for, and two threads gained nothing). */
static void *work(void *arg)
{
    Worker *self = arg;
    Workers *P = self->P;
    const Region *s = &self->scratch;
    for (;;) {
        int best = -1;
        pthread_mutex_lock(&P->lock);
        while (!P->stop) {
            for (int t = 0; t < P->count; t++)
                if (atomic_load(&P->tasks[t].state) == TASK_QUEUED &&
                    (best < 0 || P->tasks[t].seq > P->tasks[best].seq))
                    best = t;
            if (best >= 0) break;
            pthread_cond_wait(&P->wake, &P->lock);
        }
        pthread_mutex_unlock(&P->lock);
        if (best < 0) return NULL;
        Task *t = &P->tasks[best];
        int queued = TASK_QUEUED;
        if (!atomic_compare_exchange_strong(&t->state, &queued, TASK_CLAIMED)) continue;    /* cancelled */
        Region *o = &t->out;
        o->Qt = s->Qt, o->W = s->W, o->G = s->G, o->g = s->g, o->bound = s->bound, o->work = s->work;
        o->start = s->start, o->kind = s->kind, o->index = s->index, o->iwork = s->iwork, o->keep = s->keep;
        t->status = critical_region(P->pb, t->key, t->k, o);
        atomic_store(&t->state, TASK_DONE);
    }
}

static void workers_free(Workers *P)
{
    if (P == NULL) return;
    pthread_mutex_lock(&P->lock);
    P->stop = 1;
    pthread_cond_broadcast(&P->wake);
    pthread_mutex_unlock(&P->lock);
    for (int w = 0; w < P->threads; w++) pthread_join(P->worker[w].thread, NULL);
    for (int w = 0; w < P->scratches; w++) region_free(&P->worker[w].scratch, SCRATCH);
    for (int t = 0; t < P->results; t++) region_free(&P->tasks[t].out, RESULT);
    pthread_mutex_destroy(&P->lock);
    pthread_cond_destroy(&P->wake);
    free(P->tasks), free(P->worker), free(P->masks), free(P);
}

/* threads worker threads (signals blocked: the Python's handlers run on the main thread), or NULL */
static Workers *workers_new(const Problem *pb, int threads, int words)
{
    Workers *P = calloc(1, sizeof(Workers));
    if (P == NULL) return NULL;
    P->pb = pb, P->count = TASKS_PER_WORKER * threads;
    P->tasks = calloc((size_t)P->count, sizeof(Task));
    P->worker = calloc((size_t)threads, sizeof(Worker));
    P->masks = calloc((size_t)P->count * (size_t)words, sizeof(uint64_t));
    if (P->tasks == NULL || P->worker == NULL || P->masks == NULL || pthread_mutex_init(&P->lock, NULL)) {
        free(P->tasks), free(P->worker), free(P->masks), free(P);
        return NULL;
    }
    pthread_cond_init(&P->wake, NULL);
    for (int t = 0; t < P->count; t++) {
        atomic_init(&P->tasks[t].state, TASK_FREE);
        P->tasks[t].mask = P->masks + (size_t)t * words;
    }
    while (P->results < P->count && region_new(pb, &P->tasks[P->results].out, RESULT)) P->results++;
    while (P->scratches < threads && region_new(pb, &P->worker[P->scratches].scratch, SCRATCH)) P->scratches++;
    int ok = P->results == P->count && P->scratches == threads;
    sigset_t all, previous;
    sigfillset(&all);
    pthread_sigmask(SIG_BLOCK, &all, &previous);
    while (ok && P->threads < threads) {
        P->worker[P->threads].P = P;
        ok = !pthread_create(&P->worker[P->threads].thread, NULL, work, &P->worker[P->threads]);
        P->threads += ok;
    }
    pthread_sigmask(SIG_SETMASK, &previous, NULL);
    if (!ok) {
        workers_free(P);
        return NULL;
    }
    return P;
}

/* the task (not free) of the set of mask, or -1 (only the loop writes the masks) */
static int task_of(const Explorer *X, const uint64_t *mask)
{
    const Workers *P = X->workers;
    for (int t = 0; t < P->count; t++)
        if (atomic_load(&P->tasks[t].state) != TASK_FREE &&
            !memcmp(P->tasks[t].mask, mask, (size_t)X->words * sizeof(uint64_t)))
            return t;
    return -1;
}

/* The task computing the set of mask, done (the loop takes its result, then frees it), or -1: none, or
 * one not started (cancelled: the loop computes the set itself). A task under way is waited for. */
static int task_done(const Explorer *X, const uint64_t *mask)
{
    const int t = task_of(X, mask);
    if (t < 0) return -1;
    atomic_int *state = &X->workers->tasks[t].state;
    int queued = TASK_QUEUED;
    if (atomic_compare_exchange_strong(state, &queued, TASK_FREE)) return -1;
    while (atomic_load(state) != TASK_DONE) sched_yield();
    return t;
}

/* a free task (the tasks of regions crossed before region r freed first), or -1 */
static int task_free(const Explorer *X, int r)
{
    Workers *P = X->workers;
    int free_task = -1;
    for (int t = 0; t < P->count; t++) {
        Task *task = &P->tasks[t];
        int state = atomic_load(&task->state);
        if (task->region < r && state == TASK_QUEUED &&
            atomic_compare_exchange_strong(&task->state, &state, TASK_FREE))
            state = TASK_FREE;
        if (task->region < r && state == TASK_DONE) atomic_store(&task->state, state = TASK_FREE);
        if (state == TASK_FREE && free_task < 0) free_task = t;
    }
    return free_task;
}

#endif

/* The stored id of the region of a sorted active set (_Enumerator.region): critical_region, an
 * identically zero multiplier dropped and the rest tried again, what it leaves finished by the Python.
 * -1 when there is none (the sets that fail are entered as rejected), < -1 on error. A set met on the
 * way that is in the table already is taken from there (the same region: critical_region is a function
 * of the set). */
static int compute(Explorer *X, const int *key, int k)
{
    int set[MAX_N + 1];                  /* a set entering one constraint may exceed nv: rejected */
    memcpy(set, key, (size_t)k * sizeof(int));
    for (;;) {
        to_mask(X, set, k, X->mask);
        int e = find(X, X->mask);
        if (e >= 0) return AT(X->entry_id, int)[e];
        const Region *o = X->out;
        int status = -1, id;
        const int offered = offer_find(X, X->mask);
        if (offered >= 0) {
            const Offer of = AT(X->offer, Offer)[offered];
            X->lps += of.lps, X->exact_lps += of.exact;
            if (of.status == REGION_WEAK) {
                int j = 0;
                for (int i = 0; i < k; i++)
                    if (set[i] != of.weak) set[j++] = set[i];
                k = j;
                continue;
            }
            if (of.status == REGION_OK) return of.id;
            if (insert(X, X->mask, -1) < 0) return OUT_OF_MEMORY;     /* REGION_REJECTED */
            X->rejected++;
            return -1;
        }
#ifdef THREADS
        int t = X->workers ? task_done(X, X->mask) : -1;
        Task *task = t < 0 ? NULL : &X->workers->tasks[t];
        if (task && (task->status == REGION_OK || task->status == REGION_REJECTED))
            status = task->status, o = &task->out;      /* the others need X->out: for the Python */
        else if (task)
            atomic_store(&task->state, TASK_FREE);
#endif
        if (status < 0) status = critical_region(X->pb, set, k, X->out);
        X->lps += o->lps;
        if (status == REGION_WEAK) {
            int j = 0;
            for (int i = 0; i < k; i++)
                if (set[i] != X->out->weak) set[j++] = set[i];
            k = j;
            continue;
        }
        if (status == REGION_OK) {
            id = ex_store(X, set, k, o->facets, o->Gf, o->gf, o->fstart, o->fkind, o->findex, o->outside, o->alpha,
                          o->lam, o->center, o->radius, o->Kz, o->kz);
#ifdef THREADS
            if (o != X->out) atomic_store(&task->state, TASK_FREE);
#endif
            if (id < 0) return OUT_OF_MEMORY;
            return id;
        }
#ifdef THREADS
        if (o != X->out) atomic_store(&task->state, TASK_FREE);
#endif
        id = status == REGION_REJECTED ? -1 : X->finish(set, k, status);
        if (X->failed) return CALLBACK_FAILED;
        if (id == -1) {
            to_mask(X, set, k, X->mask);
            if (insert(X, X->mask, -1) < 0) return OUT_OF_MEMORY;
            X->rejected++;
        }
        return id;
    }
}

/* the entry of the region's own (canonical) active set, or -1 */
static int own_entry(Explorer *X, int id)
{
    to_mask(X, AT(X->keys, int) + AT(X->key_at, int)[id], AT(X->k, int)[id], X->mask);
    return find(X, X->mask);
}

/* _known_or_new: the region of an active set, the one found if its region is found, else the stored
 * one (computed now if new); -1 none, < -1 error. */
int ex_lookup(Explorer *X, const int *key, int k)
{
    to_mask(X, key, k, X->mask);
    int e = find(X, X->mask), id;
    if (e >= 0) {
        id = AT(X->entry_id, int)[e];
    } else {
        id = compute(X, key, k);
        if (id < -1) return id;
        to_mask(X, key, k, X->mask);
        if (find(X, X->mask) < 0 && insert(X, X->mask, id) < 0) return OUT_OF_MEMORY;
    }
    if (id < 0) return -1;
    int own = own_entry(X, id);
    int found = own < 0 ? -1 : AT(X->entry_found, int)[own];
    return found < 0 ? id : AT(X->order, int)[found];
}

/* add: the region found (its index among those found, in order), or < 0 (OVER_BUDGET, OUT_OF_MEMORY) */
int ex_add(Explorer *X, int id)
{
    int e = own_entry(X, id);
    if (e >= 0 && AT(X->entry_found, int)[e] >= 0) return AT(X->entry_found, int)[e];
    if (X->order.n >= X->max_regions) return OVER_BUDGET;
    if (e < 0) {
        e = insert(X, X->mask, id);
        if (e < 0) return OUT_OF_MEMORY;
    }
    int r = TAKE(X->order, 1, int);
    if (r < 0) return OUT_OF_MEMORY;
    AT(X->order, int)[r] = id;
    AT(X->entry_found, int)[e] = r;
    return r;
}

/* a neighbour of the facet being crossed, from the cover callback */
int ex_push(Explorer *X, int r)
{
    int at = TAKE(X->list, 1, int);
    if (at < 0) return OUT_OF_MEMORY;
    AT(X->list, int)[at] = r;
    return 0;
}

/* _Candidate.facing: how many of region a's facets lie on the hyperplane of facet f of region b, reversed
 * (offsets first), and the first of them in *first */
static int facing(const Explorer *X, int a, int b, int f, int *first)
{
    const int n = X->pb->n, fa = AT(X->facet_at, int)[a], fb = AT(X->facet_at, int)[b] + f;
    const double *G = AT(X->G, double), *g = AT(X->g, double), *normal = G + (size_t)fb * n;
    const double lo = -g[fb] - X->close, hi = -g[fb] + X->close;
    int count = 0;
    for (int q = 0; q < AT(X->nf, int)[a]; q++) {
        if (g[fa + q] < lo || g[fa + q] > hi) continue;
        const double *Gq = G + (size_t)(fa + q) * n;
        double largest = 0.0;
        for (int c = 0; c < n; c++) largest = fmax(largest, fabs(Gq[c] + normal[c]));
        if (largest <= X->close && count++ == 0) *first = q;
    }
    return count;
}

/* an active set with constraint leave (if >= 0) out and join (if >= 0) in, sorted; its size */
static int step(const int *act, int k, int leave, int join, int *key)
{
    int size = 0;
    for (int i = 0; i < k; i++) {
        if (join >= 0 && join < act[i]) key[size++] = join, join = -1;
        if (act[i] != leave) key[size++] = act[i];
    }
    if (join >= 0) key[size++] = join;
    return size;
}

#define BOUNDARY (-1)

/* _steps across primal facet f (constraint j entering) of region id: BOUNDARY (Farkas), or the sets
 * across (keys, each of *size), with the rows k of the exchanges in leave (-1: j outside the span) */
static int steps(const Explorer *X, int id, int f, int (*keys)[MAX_N + 1], int *leave, int *size)
{
    const int k = AT(X->k, int)[id], q = AT(X->facet_at, int)[id] + f;
    const int *act = AT(X->keys, int) + AT(X->key_at, int)[id];
    const int j = AT(X->tindex, int)[AT(X->tag_at, int)[q]];
    if (AT(X->outside, unsigned char)[q] == FARKAS) return BOUNDARY;
    if (AT(X->outside, unsigned char)[q] == OUTSIDE) {
        *size = step(act, k, -1, j, keys[0]);
        leave[0] = -1;
        return 1;
    }
    const double *alpha = AT(X->alpha, double) + AT(X->alpha_at, int)[id] + (size_t)f * k;
    int count = 0;
    for (int i = 0; i < k; i++)
        if (alpha[i] > X->pb->rank) {
            *size = step(act, k, act[i], j, keys[count]);
            leave[count++] = i;
        }
    return count ? count : BOUNDARY;
}

/* The set one step across facet f of stored region id, before it is crossed: a dual facet's set less i,
 * a primal facet's exchange (of several, the one the dual ratio test picks at the region's centre); its
 * size, or -1 for none (a box facet, several tags, the Farkas boundary, more than nv rows). */
static int next_set(const Explorer *X, int id, int f, int *key)
{
    const int n = X->pb->n, k = AT(X->k, int)[id];
    const int q = AT(X->facet_at, int)[id] + f, tag = AT(X->tag_at, int)[q];
    const int *act = AT(X->keys, int) + AT(X->key_at, int)[id];
    if (AT(X->tag_n, int)[q] != 1 || AT(X->tkind, int)[tag] == KIND_BOX) return -1;
    int keys[MAX_N][MAX_N + 1], leave[MAX_N], size, count = 1;
    if (AT(X->tkind, int)[tag] == KIND_DUAL)
        size = step(act, k, AT(X->tindex, int)[tag], -1, keys[0]);
    else
        count = steps(X, id, f, keys, leave, &size);
    if (count == BOUNDARY || size > X->pb->nv) return -1;
    int win = 0;
    if (count > 1) {
        const double *lam = AT(X->lam, double) + AT(X->lam_at, int)[id];
        const double *alpha = AT(X->alpha, double) + AT(X->alpha_at, int)[id] + (size_t)f * k;
        const double *c = AT(X->center, double) + (size_t)id * n;
        double least = INFINITY;
        for (int p = 0; p < count; p++) {
            const double *l = lam + leave[p] * (n + 1);
            double ratio = l[0];
            for (int j = 0; j < n; j++) ratio += l[j + 1] * c[j];
            ratio /= alpha[leave[p]];
            if (ratio < least) least = ratio, win = p;
        }
    }
    memcpy(key, keys[win], (size_t)size * sizeof(int));
    return size;
}

static int boundary(Explorer *X, int id, int f)
{
    int at = TAKE(X->boundary, 2, int);
    if (at < 0) return OUT_OF_MEMORY;
    AT(X->boundary, int)[at] = id, AT(X->boundary, int)[at + 1] = f;
    return 0;
}

static int same(const int *a, int ka, const int *b, int kb)
{
    return ka == kb && !memcmp(a, b, (size_t)ka * sizeof(int));
}

/* _reverse: facet back of found region r faces facet f of the region (id) crossed from it; written
 * now if crossing it would give that region alone */
static int reverse(Explorer *X, int r, int id, int back)
{
    const int nb = AT(X->order, int)[r], q = AT(X->facet_at, int)[nb] + back;
    if (AT(X->nb_n, int)[q] || AT(X->tag_n, int)[q] != 1) return 0;
    const int kind = AT(X->tkind, int)[AT(X->tag_at, int)[q]], i = AT(X->tindex, int)[AT(X->tag_at, int)[q]];
    int keys[MAX_N][MAX_N + 1], leave[MAX_N], size, count;
    const int *act = AT(X->keys, int) + AT(X->key_at, int)[nb];
    if (kind == KIND_DUAL) {
        size = step(act, AT(X->k, int)[nb], i, -1, keys[0]);
        count = 1;
    } else if (kind == KIND_PRIMAL) {
        count = steps(X, nb, back, keys, leave, &size);
    } else {
        return 0;
    }
    if (count != 1 || !same(keys[0], size, AT(X->keys, int) + AT(X->key_at, int)[id], AT(X->k, int)[id])) return 0;
    int at = TAKE(X->nbs, 1, int), own = own_entry(X, id);
    if (at < 0) return OUT_OF_MEMORY;
    AT(X->nbs, int)[at] = AT(X->entry_found, int)[own];
    AT(X->nb_n, int)[q] = 1, AT(X->nb_at, int)[q] = at;
    return 0;
}

#ifdef THREADS
/* Queues the sets one step across the unresolved facets of the found regions from X->ahead on, before
 * found region r is crossed, while tasks are free. Of a facet's several exchanges only the one that
 * wins the ratio test at the region's centre (queuing all of them wasted more sets than it used). */
static void queue_ahead(Explorer *X, int r)
{
    Workers *P = X->workers;
    X->ahead = X->ahead > r ? X->ahead : r;
    for (; X->ahead < X->order.n; X->ahead++) {
        const int id = AT(X->order, int)[X->ahead];
        for (int f = 0; f < AT(X->nf, int)[id]; f++) {
            int keys[1][MAX_N + 1];
            if (AT(X->nb_n, int)[AT(X->facet_at, int)[id] + f]) continue;
            const int size = next_set(X, id, f, keys[0]);
            if (size < 0) continue;
            to_mask(X, keys[0], size, X->mask);
            if (find(X, X->mask) >= 0 || task_of(X, X->mask) >= 0) continue;
            int t = task_free(X, r);
            if (t < 0) return;                              /* this region's other facets: next time */
            Task *task = &P->tasks[t];
            pthread_mutex_lock(&P->lock);              /* a worker reads seq of the tasks queued */
            memcpy(task->key, keys[0], (size_t)size * sizeof(int));
            memcpy(task->mask, X->mask, (size_t)X->words * sizeof(uint64_t));
            task->k = size, task->region = X->ahead, task->seq = ++P->queued;
            atomic_store(&task->state, TASK_QUEUED);
            pthread_cond_signal(&P->wake);
            pthread_mutex_unlock(&P->lock);
        }
    }
}
#endif

/* cross: the neighbours across facet f of found region r, into X->list (none: Theta_f's boundary) */
static int cross(Explorer *X, int r, int f)
{
    const int id = AT(X->order, int)[r], q = AT(X->facet_at, int)[id] + f, n = X->pb->n, n1 = n + 1;
    const int tags = AT(X->tag_n, int)[q], tag = AT(X->tag_at, int)[q];
    X->list.n = 0;
    for (int t = 0; t < tags; t++)
        if (AT(X->tkind, int)[tag + t] == KIND_BOX) return boundary(X, id, f);
    if (tags == 1) {
        int keys[MAX_N][MAX_N + 1], leave[MAX_N], size, count, k = AT(X->k, int)[id];
        const int *act = AT(X->keys, int) + AT(X->key_at, int)[id];
        if (AT(X->tkind, int)[tag] == KIND_DUAL) {
            size = step(act, k, AT(X->tindex, int)[tag], -1, keys[0]);
            count = 1;
        } else {
            count = steps(X, id, f, keys, leave, &size);
            if (count == BOUNDARY) return boundary(X, id, f);
            if (count > 1) {                 /* the dual ratio test's pieces (_entering) */
                double ratios[MAX_N * (MAX_N + 1)];
                unsigned char skip[MAX_N], keep[MAX_N];
                const double *lam = AT(X->lam, double) + AT(X->lam_at, int)[id];
                const double *alpha = AT(X->alpha, double) + AT(X->alpha_at, int)[id] + (size_t)f * k;
                for (int p = 0; p < count; p++)
                    for (int c = 0; c < n1; c++) ratios[p * n1 + c] = lam[leave[p] * n1 + c] / alpha[leave[p]];
                for (int p = 0; p < count; p++) {     /* a region known already with the facet reversed */
                    int row;
                    to_mask(X, keys[p], size, X->mask);
                    int e = find(X, X->mask);
                    skip[p] = 0;
                    if (e >= 0 && AT(X->entry_id, int)[e] >= 0) {
                        int nb = ex_lookup(X, keys[p], size);
                        if (nb < -1) return nb;
                        skip[p] = nb >= 0 && facing(X, nb, id, f, &row) > 0;
                    }
                }
                const int fa = AT(X->facet_at, int)[id];
                int lps = exchange_pieces(AT(X->nf, int)[id], n, AT(X->G, double) + (size_t)fa * n,
                                          AT(X->g, double) + fa, f, AT(X->center, double) + (size_t)id * n, count,
                                          ratios, skip, X->margin, X->pb->zero_row, X->pb->redundancy,
                                          X->pb->feasibility, X->pb->min_radius, keep);
                if (lps < 0) return OUT_OF_MEMORY;
                X->lps += lps;
                int kept = 0;
                for (int p = 0; p < count; p++) {
                    int width = keep[p] == 2 ? X->width(id, f, count, ratios, p) : keep[p];
                    if (X->failed) return CALLBACK_FAILED;
                    if (width) memmove(keys[kept++], keys[p], sizeof(keys[p]));
                }
                count = kept;
            }
        }
        if (count > 0) {
            int nbs[MAX_N], rows = 0, back = 0, all = 1;
            for (int p = 0; p < count; p++) {
                nbs[p] = ex_lookup(X, keys[p], size);
                if (nbs[p] < -1) return nbs[p];
            }
            for (int p = count - 1; p >= 0 && all; p--) {     /* the first last: its rows and facet back */
                rows = nbs[p] < 0 ? 0 : facing(X, nbs[p], id, f, &back);
                all = rows > 0;
            }
            if (all) {
                for (int p = 0; p < count; p++) {
                    int found = ex_add(X, nbs[p]), known = 0;
                    if (found < 0) return found;
                    for (int l = 0; l < X->list.n; l++) known |= AT(X->list, int)[l] == found;
                    if (!known && ex_push(X, found) < 0) return OUT_OF_MEMORY;
                }
                return X->list.n == 1 && rows == 1 ? reverse(X, AT(X->list, int)[0], id, back) : 0;
            }
        }
    }
    X->cover(r, f);
    return X->failed ? CALLBACK_FAILED : 0;
}

/* run: crosses the unresolved facets of up to budget regions in order. Returns 1 when every region
 * found is crossed, 0 when more are left, < 0 on error. */
int ex_explore(Explorer *X, int budget)
{
    for (; X->head < X->order.n && budget > 0; budget--) {
        int r = X->head++;
#ifdef THREADS
        if (X->workers) queue_ahead(X, r);
#endif
        for (int f = 0; f < AT(X->nf, int)[AT(X->order, int)[r]]; f++) {
            if (AT(X->nb_n, int)[AT(X->facet_at, int)[AT(X->order, int)[r]] + f]) continue;
            int status = cross(X, r, f);
            if (status < 0) return status;
            if (!X->list.n) continue;
            int at = TAKE(X->nbs, X->list.n, int), q = AT(X->facet_at, int)[AT(X->order, int)[r]] + f;
            if (at < 0) return OUT_OF_MEMORY;
            memcpy(AT(X->nbs, int) + at, AT(X->list, int), (size_t)X->list.n * sizeof(int));
            AT(X->nb_n, int)[q] = X->list.n, AT(X->nb_at, int)[q] = at;
        }
    }
    return X->head >= X->order.n;
}

/* The regions of count sorted active sets (set i: sizes[i] ints of keys, one after the other), computed
 * apart from any exploration (a Dask task's, empc/mpqp/distributed.py): critical_region's status of each,
 * with its LPs, the identically zero multiplier's constraint (REGION_WEAK) and, for REGION_OK, the region
 * stored (ids in order from the explorer's next; ex_ahead lists the sets across its facets). The table is
 * not touched. 0, or OUT_OF_MEMORY. */
int ex_compute(Explorer *X, int count, const int *keys, const int *sizes, int *status, int *weak, int *lps)
{
    const Region *o = X->out;
    for (int i = 0, at = 0; i < count; at += sizes[i++]) {
        status[i] = critical_region(X->pb, keys + at, sizes[i], X->out);
        lps[i] = o->lps, weak[i] = status[i] == REGION_WEAK ? o->weak : -1;
        if (status[i] == REGION_OK &&
            ex_store(X, keys + at, sizes[i], o->facets, o->Gf, o->gf, o->fstart, o->fkind, o->findex, o->outside,
                     o->alpha, o->lam, o->center, o->radius, o->Kz, o->kz) < 0)
            return OUT_OF_MEMORY;
    }
    return 0;
}

/* Offers ex_compute's results (its statuses and the regions it stored, in order, as its pools hold them:
 * per region nf facets, each with tag_n tags): stored here, and taken by compute in place of
 * critical_region. REGION_BALL and REGION_ROW, which need the Python, and sets offered before are
 * left. 0, or OUT_OF_MEMORY. */
int ex_offer(Explorer *X, int count, const int *keys, const int *sizes, const int *status, const int *weak,
             const int *lps, const int *exact, const int *nf, const double *G, const double *g, const int *tag_n, const int *kind,
             const int *index, const unsigned char *outside, const double *alpha, const double *lam,
             const double *center, const double *radius, const double *Kz, const double *kz)
{
    const int n = X->pb->n, nv = X->pb->nv;
    int *start = malloc(((size_t)X->pb->m + 2 * (size_t)n + 1) * sizeof(int));
    if (start == NULL) return OUT_OF_MEMORY;
    size_t facet = 0, tag = 0, multiplier = 0, coordinate = 0;
    int code = 0;
    for (int i = 0, at = 0, r = 0; i < count && code == 0; at += sizes[i++]) {
        Offer of = {-1, status[i], weak[i], lps[i], exact[i]};
        const int k = sizes[i];
        to_mask(X, keys + at, k, X->mask);
        const int skip = (status[i] != REGION_OK && status[i] != REGION_REJECTED && status[i] != REGION_WEAK) ||
                         offer_find(X, X->mask) >= 0;
        if (status[i] == REGION_OK) {               /* its rows are in the arrays, offered or not */
            const int facets = nf[r];
            start[0] = 0;
            for (int q = 0; q < facets; q++) start[q + 1] = start[q] + tag_n[facet + q];
            if (!skip)
                of.id = ex_store(X, keys + at, k, facets, G + facet * n, g + facet, start, kind + tag, index + tag,
                                 outside + facet, alpha + coordinate, lam + multiplier, center + (size_t)r * n,
                                 radius[r], Kz + (size_t)r * nv * n, kz + (size_t)r * nv);
            if (!skip && of.id < 0) code = OUT_OF_MEMORY;
            facet += (size_t)facets, tag += (size_t)start[facets];
            multiplier += (size_t)k * (n + 1), coordinate += (size_t)facets * k, r++;
        }
        if (code == 0 && !skip && offer_insert(X, X->mask, of) < 0) code = OUT_OF_MEMORY;
    }
    free(start);
    return code;
}

/* The sets one step across the facets not yet resolved of count stored regions that are neither in the
 * table nor offered: a dual facet's set less i, a primal facet's exchanges (all of them: the loop may
 * look up any the ratio test leaves a piece of), one after the other into keys (at most cap ints), their
 * sizes into sizes and the position in ids of the region they cross from into from: their number, or
 * -1 if cap is short. */
int ex_ahead(Explorer *X, const int *ids, int count, int *keys, int *sizes, int *from, int cap)
{
    int sets = 0, used = 0;
    for (int i = 0; i < count; i++) {
        const int id = ids[i], k = AT(X->k, int)[id];
        const int *act = AT(X->keys, int) + AT(X->key_at, int)[id];
        for (int f = 0; f < AT(X->nf, int)[id]; f++) {
            const int q = AT(X->facet_at, int)[id] + f, tag = AT(X->tag_at, int)[q];
            if (AT(X->nb_n, int)[q] || AT(X->tag_n, int)[q] != 1 || AT(X->tkind, int)[tag] == KIND_BOX) continue;
            int next[MAX_N][MAX_N + 1], leave[MAX_N], size, steps_across = 1;
            if (AT(X->tkind, int)[tag] == KIND_DUAL)
                size = step(act, k, AT(X->tindex, int)[tag], -1, next[0]);
            else
                steps_across = steps(X, id, f, next, leave, &size);
            if (steps_across == BOUNDARY || size > X->pb->nv) continue;
            for (int p = 0; p < steps_across; p++) {
                to_mask(X, next[p], size, X->mask);
                if (find(X, X->mask) >= 0 || offer_find(X, X->mask) >= 0) continue;
                if (used + size > cap) return -1;
                memcpy(keys + used, next[p], (size_t)size * sizeof(int));
                used += size, from[sets] = i, sizes[sets++] = size;
            }
        }
    }
    return sets;
}

/* An explorer; threads - 1 worker threads beside the loop (where the C has threads; without, or when
 * they cannot start, the loop computes every region itself: the same regions). */
Explorer *ex_new(const Problem *pb, Region *out, int max_regions, double margin, double close, Finish finish,
                 Cover cover, Width width, int threads)
{
    Explorer *X = calloc(1, sizeof(Explorer));
    if (X == NULL) return NULL;
    X->pb = pb, X->out = out, X->max_regions = max_regions, X->margin = margin, X->close = close;
    X->finish = finish, X->cover = cover, X->width = width;
    X->words = (pb->m + 63) / 64 > 0 ? (pb->m + 63) / 64 : 1;
    X->slots = 1024;
    X->slot = calloc((size_t)X->slots, sizeof(int));
    X->mask = calloc((size_t)X->words, sizeof(uint64_t));
    if (X->slot == NULL || X->mask == NULL) {
        free(X->slot);
        free(X->mask);
        free(X);
        return NULL;
    }
#ifdef THREADS
    if (threads > 1) X->workers = workers_new(pb, threads - 1, X->words);
#else
    (void)threads;
#endif
    return X;
}

/* The found regions' facets, in the order found (empc.mpqp.kernel.Explorer.stacked): region order[r]'s
 * rows of G (n each), g, nb_at and nb_n after those of the regions before it. One pass of copies, with
 * no index array per row (tens of millions of facets stay within memory). */
void ex_facets(const Explorer *X, double *G, double *g, int *nb_at, int *nb_n)
{
    const int n = X->pb->n;
    size_t row = 0;
    for (int r = 0; r < X->order.n; r++) {
        const int id = AT(X->order, int)[r], nf = AT(X->nf, int)[id], at = AT(X->facet_at, int)[id];
        memcpy(G + row * n, AT(X->G, double) + (size_t)at * n, (size_t)nf * n * sizeof(double));
        memcpy(g + row, AT(X->g, double) + at, (size_t)nf * sizeof(double));
        memcpy(nb_at + row, AT(X->nb_at, int) + at, (size_t)nf * sizeof(int));
        memcpy(nb_n + row, AT(X->nb_n, int) + at, (size_t)nf * sizeof(int));
        row += (size_t)nf;
    }
}

/* Frees what only the exploration reads, once it is over (the active sets' table, the offers, the
 * worker threads, the multipliers, alpha, tags, the boundary's pairs: about half of the pools), before
 * the partition is built from the rest: the explorer then answers ex_facets and its pools alone. */
void ex_release(Explorer *X)
{
#ifdef THREADS
    workers_free(X->workers);
    X->workers = NULL;
#endif
    Pool *pools[] = {&X->lam_at, &X->alpha_at, &X->outside, &X->tag_n, &X->tag_at, &X->tkind, &X->tindex, &X->lam,
                     &X->alpha, &X->boundary, &X->list, &X->masks, &X->entry_id, &X->entry_found,
                     &X->offer_masks, &X->offer};
    for (size_t p = 0; p < sizeof(pools) / sizeof(pools[0]); p++) ex_drop(pools[p]);
    free(X->slot), free(X->offer_slot);
    X->slot = X->offer_slot = NULL, X->slots = X->offer_slots = 0;
}

/* A pool freed and emptied (empc.mpqp.kernel.Explorer.stacked, as it copies each out). */
void ex_drop(Pool *pool)
{
    free(pool->data);
    pool->data = NULL, pool->n = pool->cap = 0;
}

void ex_free(Explorer *X)
{
    if (X == NULL) return;
#ifdef THREADS
    workers_free(X->workers);
#endif
    Pool *pools[] = {&X->k, &X->nf, &X->key_at, &X->facet_at, &X->lam_at, &X->alpha_at, &X->radius, &X->center,
                     &X->Kz, &X->kz, &X->keys, &X->G, &X->g, &X->outside, &X->tag_n, &X->tag_at, &X->nb_n,
                     &X->nb_at, &X->tkind, &X->tindex, &X->lam, &X->alpha, &X->nbs, &X->order, &X->boundary,
                     &X->list, &X->masks, &X->entry_id, &X->entry_found, &X->offer_masks, &X->offer};
    for (size_t p = 0; p < sizeof(pools) / sizeof(pools[0]); p++) free(pools[p]->data);
    free(X->slot);
    free(X->offer_slot);
    free(X->mask);
    free(X);
}

/* The layouts kernel.py's ctypes mirrors read (checked when empc/native.py loads the library). */
static const EmpcLayout layouts[] = {
    EMPC_SIZE(Pool), EMPC_FIELD(Pool, data), EMPC_FIELD(Pool, n), EMPC_FIELD(Pool, cap),
    EMPC_FIELD(Explorer, k), EMPC_FIELD(Explorer, nf), EMPC_FIELD(Explorer, key_at), EMPC_FIELD(Explorer, facet_at),
    EMPC_FIELD(Explorer, lam_at), EMPC_FIELD(Explorer, alpha_at), EMPC_FIELD(Explorer, radius),
    EMPC_FIELD(Explorer, center), EMPC_FIELD(Explorer, Kz), EMPC_FIELD(Explorer, kz), EMPC_FIELD(Explorer, keys),
    EMPC_FIELD(Explorer, G), EMPC_FIELD(Explorer, g), EMPC_FIELD(Explorer, outside), EMPC_FIELD(Explorer, tag_n),
    EMPC_FIELD(Explorer, tag_at), EMPC_FIELD(Explorer, nb_n), EMPC_FIELD(Explorer, nb_at),
    EMPC_FIELD(Explorer, tkind), EMPC_FIELD(Explorer, tindex), EMPC_FIELD(Explorer, lam),
    EMPC_FIELD(Explorer, alpha), EMPC_FIELD(Explorer, nbs), EMPC_FIELD(Explorer, order),
    EMPC_FIELD(Explorer, boundary), EMPC_FIELD(Explorer, list), EMPC_FIELD(Explorer, head),
    EMPC_FIELD(Explorer, lps), EMPC_FIELD(Explorer, rejected), EMPC_FIELD(Explorer, exact_lps),
    EMPC_FIELD(Explorer, failed),
    EMPC_END
};

const EmpcLayout *explore_layouts(void)
{
    return layouts;
}
