"""The explicit solution of an mpQP: critical regions with affine laws (docs/design.md, "The mpQP")."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from empc import tolerances as tol


@dataclass(frozen=True)
class Region:
    """A critical region {theta : E theta <= e} in minimal form (unit-norm rows), with its law
    z*(theta) = K theta + k, optimal active set, and the regions adjacent across each facet
    (``neighbours[i]`` for row i; empty where the facet lies on the boundary of Theta_f)."""

    E: np.ndarray
    e: np.ndarray
    K: np.ndarray
    k: np.ndarray
    active: tuple[int, ...]
    neighbours: tuple[tuple[int, ...], ...]
    center: np.ndarray          # Chebyshev centre, in theta's own units
    radius: float               # Chebyshev radius, in theta scaled to [-1, 1] per component (the
                                # enumerator's space: t = (theta - c) / s, c and s the box's centre and half-widths)

    def contains(self, theta, margin=tol.LOCATE) -> bool:
        return bool(np.all(self.E @ theta - self.e <= margin))

    def law(self, theta) -> np.ndarray:
        return self.K @ theta + self.k


class Ragged:
    """Tuples of ints stored flat: tuple i is ``values[at[i]:at[i] + count[i]]`` (a region's active set, a
    facet's neighbours)."""

    def __init__(self, values, at, count):
        self.values, self.at, self.count = values, at, count

    @classmethod
    def of(cls, tuples):
        count = np.array([len(t) for t in tuples], dtype=np.intp)
        at = np.cumsum(count) - count
        return cls(np.fromiter((v for t in tuples for v in t), dtype=np.intp, count=int(count.sum())), at, count)

    def packed(self) -> np.ndarray:
        """The tuples' values one after another, tuple 0 first (``values`` may hold unused ones)."""
        count = np.asarray(self.count, np.int64)
        starts = np.cumsum(count) - count
        return np.asarray(self.values)[np.repeat(np.asarray(self.at, np.int64) - starts, count)
                                       + np.arange(int(count.sum()))]

    def __len__(self) -> int:
        return len(self.at)

    def __getitem__(self, i) -> tuple[int, ...]:
        return tuple(self.values[self.at[i]:self.at[i] + self.count[i]].tolist())


class Regions(Sequence):
    """A partition's regions stacked: region r is rows ``offsets[r]:offsets[r + 1]`` of (E, e), K[r], k[r],
    centers[r], radii[r], active set ``actives[r]`` and facet f's neighbours ``neighbours[f]`` (f a row).
    Indexing makes the :class:`Region` (views of these arrays), so an enumeration's regions and facets
    are not a Python object each until asked for (a partition may hold a million regions and tens of
    millions of facets)."""

    def __init__(self, E, e, offsets, K, k, centers, radii, actives: Ragged, neighbours: Ragged):
        self.E, self.e, self.offsets, self.K, self.k = E, e, np.asarray(offsets, dtype=np.intp), K, k
        self.centers, self.radii, self.actives, self.neighbours = centers, np.asarray(radii, float), actives, neighbours

    @classmethod
    def of(cls, regions, n):
        """Regions of a list of :class:`Region` (n parameters)."""
        if not regions:
            return cls(np.empty((0, n)), np.empty(0), [0], np.empty((0, 0, n)), np.empty((0, 0)), np.empty((0, n)),
                       [], Ragged.of([]), Ragged.of([]))
        return cls(np.vstack([r.E for r in regions]), np.concatenate([r.e for r in regions]),
                   np.cumsum([0] + [len(r.e) for r in regions]), np.stack([r.K for r in regions]),
                   np.stack([r.k for r in regions]), np.stack([r.center for r in regions]),
                   [r.radius for r in regions], Ragged.of([r.active for r in regions]),
                   Ragged.of([nbs for r in regions for nbs in r.neighbours]))

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, r):
        if isinstance(r, slice):
            return [self[i] for i in range(*r.indices(len(self)))]
        r = range(len(self))[r]
        a, b = self.offsets[r], self.offsets[r + 1]
        return Region(E=self.E[a:b], e=self.e[a:b], K=self.K[r], k=self.k[r], active=self.actives[r],
                      neighbours=tuple(self.neighbours[f] for f in range(a, b)), center=self.centers[r],
                      radius=float(self.radii[r]))


@dataclass
class Partition:
    """Critical regions covering Theta_f = {theta in box : the QP is feasible}, with H-representation
    ``feasible_set = (E_f, e_f)`` of Theta_f (minimal, unit-norm rows, includes the box facets) and the
    enumeration statistics. ``regions`` may be given as a list; it is kept as :class:`Regions`."""

    problem: object
    regions: Regions
    feasible_set: tuple[np.ndarray, np.ndarray]
    stats: dict = field(default_factory=dict)

    def __post_init__(self):
        self._box = (np.asarray(self.problem.lb), np.asarray(self.problem.ub))
        if not isinstance(self.regions, Regions):
            self.regions = Regions.of(list(self.regions), self._box[0].size)

    def violations(self, theta) -> np.ndarray:
        """Largest facet violation of theta in each region (<= 0 inside)."""
        regions = self.regions
        return np.maximum.reduceat(regions.E @ theta - regions.e, regions.offsets[:-1])

    def __len__(self) -> int:
        return len(self.regions)

    def __iter__(self):
        return iter(self.regions)

    def __getitem__(self, i) -> Region:
        return self.regions[i]

    def in_feasible_set(self, theta, margin=tol.LOCATE) -> bool:
        """theta in Theta_f (from its H-representation)."""
        E, e = self.feasible_set
        theta = np.asarray(theta, float)
        return bool(np.all(np.isfinite(theta)) and np.all(E @ theta - e <= margin))

    def locate(self, theta, margin=tol.LOCATE) -> int | None:
        """Index of a region containing theta (the one it is deepest in), or None outside Theta_f."""
        theta = np.asarray(theta, float).reshape(-1)
        if not self.regions or not np.all(np.isfinite(theta)):
            return None
        lb, ub = self._box
        if np.any(theta < lb - margin) or np.any(theta > ub + margin):
            return None
        v = self.violations(theta)
        i = int(np.argmin(v))
        return i if v[i] <= margin else None

    def evaluate(self, theta) -> np.ndarray:
        """The optimiser z*(theta); ValueError outside Theta_f."""
        i = self.locate(theta)
        if i is None:
            raise ValueError("theta is outside the feasible parameter set Theta_f")
        return self.regions[i].law(np.asarray(theta, float).reshape(-1))

    def plot(self, ax, x, y, fix=None, color="region", trajectory=None):
        """Draw the exact 2-D slice of the regions in parameters ``x`` and ``y`` (names or indices) on the
        matplotlib axes ``ax``, the others fixed by ``fix`` ({name: value}; default 0 clipped into the box):
        coloured by ``"region"``, ``"law"`` (first-input law) or ``"u"``, with Theta_f's boundary and an
        optional (m, 2) ``trajectory``. Returns the :class:`empc.plot.slice.Slice` drawn."""
        from empc.plot.figure import plot_partition

        return plot_partition(ax, self, x, y, fix=fix, color=color, trajectory=trajectory)

    def __repr__(self) -> str:
        return f"Partition({len(self)} regions, {self.stats.get('time', float('nan')):.3g} s)"
