"""Subtrees in worker processes."""


def grow_parallel(facets, law, n_laws, nodes, jobs, tick):
    raise NotImplementedError
