"""The point-location binary search tree of an explicit law (Tøndel, Johansen and Bemporad 2003).

:mod:`~empc.tree.model` (the tree and its byte accounting), :mod:`~empc.tree.build` (the construction),
:mod:`~empc.tree.laws` (merging equal laws), :mod:`~empc.tree.split` (the split search),
:mod:`~empc.tree.clip` (the regions' parts in a cell), :mod:`~empc.tree.lattice` (lattice leaves),
:mod:`~empc.tree.nodes` (the node tables), :mod:`~empc.tree.workers` (worker processes),
:mod:`~empc.tree.kernel` (the compiled sweep).
"""

from empc.spec import LATTICE_BITS
from empc.tree.build import build_tree
from empc.tree.laws import merge_laws
from empc.tree.model import Tree, lattice_bytes

__all__ = ["LATTICE_BITS", "Tree", "build_tree", "lattice_bytes", "merge_laws"]
