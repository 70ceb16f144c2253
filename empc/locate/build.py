"""The build over node cells: a cell's regions placed on the sides of its hyperplane, and the tree grown
from the root in pre-order.

A cell is what a node knows of the regions that meet it (``Cell``): their ids, a point of each region's
part in the cell, whether the region's Chebyshev ball lies in the cell, and the region's cuts, the
hyperplanes on the path that cut it (the others hold the whole region, so its part in the cell is the
region and its cuts). What a node does depends on its cell only, so subtrees can be grown in any order
and in any process (:mod:`.parallel`) and give the same tree.

Placing a region on the sides of hyperplane j (:func:`place`), ``tol.REDUNDANCY`` the margin: a region with
j as a facet is on its own side only; one whose ball lies in the cell and crosses j is on both; else
its point tells one side and one LP the other (max or min of a_j't over its part; both LPs for a point
on j), none for a side the region's bounding box does not reach. So a child's regions are all that meet its cell by more than the margin, and a cell whose
regions share one law is that law's leaf. A hyperplane is taken only when each child has fewer regions
than the node; the candidates of :mod:`.split` are tried in their order (``_ATTEMPTS`` of them), then the
facets of the node's smallest region (tree.py's step 5): each such node puts one of its facets on the
path, so once all are, the cell lies in that region and is its leaf.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from empc import tolerances as tol
from empc.locate.lp import KERNEL, extents
from empc.locate.split import candidates, ranked, rows_of

#: The best ranked candidates scored exactly at one node (compiled kernel), at most ...
_SCORED = 32

#: ... and at most this many (region, candidate) pairs at a node of many regions (at least _ATTEMPTS
#: candidates) ...
_SCORED_PAIRS = 8192

#: ... and placed, in the order of their keys, until one leaves each child fewer regions (then the
#: fallback).
_ATTEMPTS = 4

#: The key of a split that leaves a child all of the node's regions (score_splits in locate.c).
_NEVER = np.iinfo(np.int64).max


@dataclass(frozen=True, eq=False)
class Cell:
    """A node's view of the regions that meet its cell.

    Attributes
    ----------
    S : (k,) intp region ids
    P : (k, n) a point of each region's part in the cell
    inball : (k,) bool, the region's Chebyshev ball lies in the cell
    cuts : (k, w) int64 codes of the path hyperplanes that cut each region (2 j: a_j't <= b_j, 2 j + 1:
        a_j't >= b_j), the first ``ncut`` of each row
    ncut : (k,) intc
    path : tuple of the hyperplane ids on the node's path
    """

    S: np.ndarray
    P: np.ndarray
    inball: np.ndarray
    cuts: np.ndarray
    ncut: np.ndarray
    path: tuple

    def __len__(self) -> int:
        return len(self.S)


def root_cell(facets) -> Cell:
    k, n = facets.centres.shape
    return Cell(S=np.arange(k), P=facets.centres.copy(), inball=np.ones(k, bool), cuts=np.zeros((k, 0), np.int64),
                ncut=np.zeros(k, np.intc), path=())


def _blend(p, x, a, target):
    """Points on the segments p -> x (rows) where a't reaches ``target`` (clipped to the segment)."""
    ap, ax = p @ a, x @ a
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.clip(np.where(ax != ap, (target - ap) / (ax - ap), 0.0), 0.0, 1.0)
    return p + lam[:, None] * (x - p)


def place(facets, cell, j, rows, owner):
    """The children (left, right) of ``cell`` split by hyperplane j (module docstring); rows and owner:
    the cell's rows (:func:`.split.rows_of`)."""
    S, P = cell.S, cell.P
    a, b = facets.A[j], facets.b[j]
    margin = tol.REDUNDANCY
    hit = (facets.plane[rows] == j) & (facets.side[rows] != 0)
    known_left = np.zeros(len(S), bool)
    known_right = np.zeros(len(S), bool)
    known_left[owner[hit & (facets.side[rows] > 0)]] = True
    known_right[owner[hit & (facets.side[rows] < 0)]] = True
    known = known_left | known_right
    d = P @ a - b
    dc = facets.centres[S] @ a - b
    rho = facets.radii[S]
    cross = ~known & cell.inball & (np.abs(dc) < rho - margin)
    rest = ~known & ~cross
    p_left, p_right = rest & (d < -margin), rest & (d > margin)
    p_on = rest & ~p_left & ~p_right
    lo, hi = facets.lo[S] * a, facets.hi[S] * a      # the box bounds a't: no LP for a side it cannot reach
    reach_right = np.maximum(lo, hi).sum(axis=1) - b > margin
    reach_left = np.minimum(lo, hi).sum(axis=1) - b < -margin
    up = np.flatnonzero((p_left | p_on) & reach_right)           # max a't
    down = np.flatnonzero((p_right | p_on) & reach_left)         # min a't
    lps = np.concatenate([up, down])
    sense = np.concatenate([np.ones(len(up), np.intc), -np.ones(len(down), np.intc)])
    value, x = extents(facets, a, sense, S[lps], cell.cuts[lps], cell.ncut[lps], P[lps])
    vmax, xmax = np.full(len(S), -np.inf), P.copy()
    vmin, xmin = np.full(len(S), np.inf), P.copy()
    vmax[up], xmax[up] = value[:len(up)], x[:len(up)]
    vmin[down], xmin[down] = value[len(up):], x[len(up):]
    ext_right, ext_left = vmax > b + margin, vmin < b - margin
    left = known_left | cross | p_left | ext_left
    right = known_right | cross | p_right | ext_right
    left |= p_on & ~left & ~right                # a sliver on j counts as left
    both = left & right
    # points of the children
    PL, PR = P.copy(), P.copy()
    c = facets.centres[S]
    PL[cross] = c[cross] - np.outer((rho + dc)[cross] / 2, a)
    PR[cross] = c[cross] + np.outer((rho - dc)[cross] / 2, a)
    moved = ext_left & ~p_left & ~cross
    PL[moved] = _blend(P[moved], xmin[moved], a, 0.5 * (b + vmin[moved]))
    moved = ext_right & ~p_right & ~cross
    PR[moved] = _blend(P[moved], xmax[moved], a, 0.5 * (b + vmax[moved]))
    in_left = cell.inball & (known_left | (dc <= margin - rho))
    in_right = cell.inball & (known_right | (dc >= rho - margin))
    path = cell.path + (int(j),)
    children = []
    for side, inside, points, inball in ((0, left, PL, in_left), (1, right, PR, in_right)):
        keep = np.flatnonzero(inside)
        cut = both[keep]
        cuts, ncut = cell.cuts[keep], cell.ncut[keep].copy()
        if cut.any():
            width = int(ncut[cut].max()) + 1
            if width > cuts.shape[1]:
                cuts = np.hstack([cuts, np.full((len(keep), width - cuts.shape[1]), -1, np.int64)])
            else:
                cuts = cuts.copy()
            cuts[np.flatnonzero(cut), ncut[cut]] = 2 * int(j) + side
            ncut[cut] += 1
        children.append(Cell(S=S[keep], P=np.ascontiguousarray(points[keep]), inball=inball[keep], cuts=cuts,
                             ncut=ncut, path=path))
    return children[0], children[1]


def decide(facets, law, n_laws, cell):
    """What a node of ``cell`` is: ``(code, None, None, None)`` for a leaf (child code -(l + 1)), or
    ``(None, j, left, right)`` for a node testing hyperplane j, with its child cells."""
    labels = law[cell.S]
    if len(cell) == 0 or np.all(labels == labels[0]):
        return -(int(labels[0]) + 1) if len(cell) else None, None, None, None
    m = len(cell)
    rows, owner = rows_of(facets, cell.S)
    J = candidates(facets, cell.S, cell.P, cell.path, rows)
    if len(J):
        local = np.unique(labels, return_inverse=True)[1].reshape(-1)
        n_local = int(local.max()) + 1
        scored = min(_SCORED, max(_ATTEMPTS, _SCORED_PAIRS // m))
        if KERNEL is None or len(J) > scored:
            J = ranked(facets, cell.S, cell.P, cell.inball, local, n_local, J, rows, owner)[:scored]
        if KERNEL is not None:
            keys = KERNEL.score_splits(facets, cell, J, local, n_local, tol.REDUNDANCY)
            order = np.lexsort((J, *keys.T[::-1]))
            J = J[order[keys[order, 0] < _NEVER]]
        for j in J[:_ATTEMPTS]:
            left, right = place(facets, cell, j, rows, owner)
            if len(left) < m and len(right) < m:
                return None, int(j), left, right
    # fallback: the facets of the smallest region, each with some region beyond it
    r = int(np.lexsort((cell.S, facets.radii[cell.S]))[0])
    region = cell.S[r]
    lo, hi = facets.offsets[region], facets.offsets[region + 1]
    on_path = set(cell.path)
    for row in range(lo, hi):
        j, side = int(facets.plane[row]), int(facets.side[row])
        if side == 0 or j in on_path:
            continue
        left, right = place(facets, cell, j, rows, owner)
        if len(right if side > 0 else left):
            return None, j, left, right
    return -(int(law[region]) + 1), None, None, None


def default_leaf(law, cell, sibling):
    """The leaf of an empty child (a cell that meets no region: outside Theta_f): the law of the first
    region of the parent's ``cell`` its ``sibling`` does not hold, else of the parent's first region."""
    missing = np.setdiff1d(cell.S, sibling.S, assume_unique=True)
    return -(int(law[missing[0] if len(missing) else cell.S[0]]) + 1)


class Nodes:
    """Growing node tables: the hyperplane id of each node and its children's codes."""

    def __init__(self):
        self.plane, self.left, self.right = [], [], []

    def __len__(self) -> int:
        return len(self.plane)

    def add(self, j) -> int:
        self.plane.append(j)
        self.left.append(0)
        self.right.append(0)
        return len(self.plane) - 1

    def set(self, slot, code):
        """Sets the child ``slot`` (node, side) to ``code``; slot None is the root (returned)."""
        if slot is not None:
            (self.left if slot[1] == 0 else self.right)[slot[0]] = code
        return code

    def graft(self, other, code) -> int:
        """Appends the nodes of a subtree numbered from 0 (root ``code``); returns the root's code here."""
        offset = len(self.plane)
        self.plane += other.plane
        self.left += [c + offset if c >= 0 else c for c in other.left]
        self.right += [c + offset if c >= 0 else c for c in other.right]
        return code + offset if code >= 0 else code

    def preorder(self, root):
        """(plane, left, right) arrays renumbered in pre-order from ``root`` (left first), and the root's
        code."""
        if root < 0:
            return np.zeros(0, np.intp), np.zeros(0, np.int64), np.zeros(0, np.int64), root
        order, stack = [], [root]
        while stack:
            c = stack.pop()
            if c >= 0:
                order.append(c)
                stack += [self.right[c], self.left[c]]
        new = np.empty(len(self.plane), np.int64)
        new[order] = np.arange(len(order))
        left, right = np.array(self.left, np.int64)[order], np.array(self.right, np.int64)[order]
        left = np.where(left >= 0, new[np.maximum(left, 0)], left)
        right = np.where(right >= 0, new[np.maximum(right, 0)], right)
        return np.array(self.plane, np.intp)[order], left, right, 0


def grow(facets, law, n_laws, nodes, stack, tick=None, defer=None):
    """Grows the subtrees of the (cell, slot) pairs on ``stack`` into ``nodes``, in pre-order; ``tick()`` is
    called at each node (progress, budget, time limit). A cell ``defer(cell, slot)`` takes (returns
    True for) is left to it. Returns the root's code when the root was on the stack (slot None)."""
    root = None
    while stack:
        cell, slot = stack.pop()
        if defer is not None and slot is not None and defer(cell, slot):
            continue
        code, j, left, right = decide(facets, law, n_laws, cell)
        if j is None:
            value = nodes.set(slot, code if code is not None else -1)
        else:
            node = nodes.add(j)
            value = nodes.set(slot, node)
            for side, child, sibling in ((1, right, left), (0, left, right)):
                if len(child):
                    stack.append((child, (node, side)))
                else:
                    nodes.set((node, side), default_leaf(law, cell, sibling))
            if tick is not None:
                tick(len(nodes))
        if slot is None:
            root = value
    return root
