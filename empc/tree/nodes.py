"""The node tables of a tree under construction: hyperplanes and children, lattice leaves, and the
grafting and pre-order renumbering that let subtrees built apart (in worker processes) make the same
tables as one build."""

from __future__ import annotations

import numpy as np


class Nodes:
    """Growing node tables (hyperplanes in the scaled space t), numbered in pre-order, and lattice leaves."""

    def __init__(self, n, n_laws, nu):
        self.n, self.n_laws, self.nu = n, n_laws, nu
        self.a, self.b, self.left, self.right = [], [], [], []
        self.lattice_first, self.lattice_law, self.term_first, self.term_mask = [0], [], [0], []
        self.most = 0                                        # pieces of the largest lattice leaf

    def __len__(self):
        return len(self.b)

    def sizes(self):
        """(nodes, (lattice leaves, pieces, terms, most pieces of a leaf)) so far, for the budget."""
        return len(self.b), (len(self.lattice_first) - 1, len(self.lattice_law), len(self.term_mask), self.most)

    def add_lattice(self, laws, terms):
        """A lattice leaf of pieces ``laws`` and, per input, its term masks: the leaf's child code."""
        self.lattice_law.extend(laws)
        self.lattice_first.append(len(self.lattice_law))
        self.most = max(self.most, len(laws))
        for masks in terms:
            self.term_mask.extend(masks)
            self.term_first.append(len(self.term_mask))
        return -(self.n_laws + len(self.lattice_first) - 1)

    def add(self, a, b):
        self.a.append(a)
        self.b.append(b)
        self.left.append(0)
        self.right.append(0)
        return len(self.b) - 1

    def graft(self, other, code):
        """Appends the tables of a subtree built apart (``other``, numbered from 0, root ``code``); returns
        the root's code here."""
        nodes, lattices = len(self.b), len(self.lattice_first) - 1
        pieces, terms = len(self.lattice_law), len(self.term_mask)

        def moved(c):
            return c + nodes if c >= 0 else c - lattices if c < -self.n_laws else c

        self.a += other.a
        self.b += other.b
        self.left += [moved(c) for c in other.left]
        self.right += [moved(c) for c in other.right]
        self.lattice_law += other.lattice_law
        self.lattice_first += [f + pieces for f in other.lattice_first[1:]]
        self.term_mask += other.term_mask
        self.term_first += [f + terms for f in other.term_first[1:]]
        self.most = max(self.most, other.most)
        return moved(code)

    def renumber(self, root):
        """Numbers the nodes and lattice leaves in pre-order from ``root`` (left first), as one build
        does; returns the root's code."""
        order, leaves, stack = [], [], [root]
        while stack:
            c = stack.pop()
            if c >= 0:
                order.append(c)
                stack += [self.right[c], self.left[c]]
            elif c < -self.n_laws:
                leaves.append(-c - self.n_laws - 1)
        node_at = {old: new for new, old in enumerate(order)}
        leaf_at = {old: new for new, old in enumerate(leaves)}

        def moved(c):
            if c >= 0:
                return node_at[c]
            return -(self.n_laws + leaf_at[-c - self.n_laws - 1] + 1) if c < -self.n_laws else c

        self.a, self.b = [self.a[i] for i in order], [self.b[i] for i in order]
        self.left, self.right = [moved(self.left[i]) for i in order], [moved(self.right[i]) for i in order]
        laws, first, masks, term_first = self.lattice_law, self.lattice_first, self.term_mask, self.term_first
        self.lattice_law, self.lattice_first, self.term_mask, self.term_first = [], [0], [], [0]
        for i in leaves:
            self.lattice_law += laws[first[i]:first[i + 1]]
            self.lattice_first.append(len(self.lattice_law))
            for k in range(i * self.nu, (i + 1) * self.nu):
                self.term_mask += masks[term_first[k]:term_first[k + 1]]
                self.term_first.append(len(self.term_mask))
        return moved(root)

    def arrays(self, c, s):
        """The Tree's node and lattice fields; nodes in theta, unit-norm normals: a_t't <= b_t with
        t = (theta - c) / s is (a_t / s)'theta <= b_t + (a_t / s)'c."""
        lattices = {"lattice_first": self.lattice_first, "lattice_law": self.lattice_law,
                    "term_first": self.term_first, "term_mask": self.term_mask}
        if not self.b:
            return {"node_a": np.zeros((0, self.n)), "node_b": np.zeros(0), "node_left": np.zeros(0, np.int64),
                    "node_right": np.zeros(0, np.int64), **lattices}
        A = np.array(self.a) / s
        norms = np.linalg.norm(A, axis=1)
        return {"node_a": A / norms[:, None], "node_b": (np.array(self.b) + A @ c) / norms,
                "node_left": np.array(self.left, np.int64), "node_right": np.array(self.right, np.int64),
                **lattices}
