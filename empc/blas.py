"""One BLAS thread for the small dense linear algebra of the enumerator, the tree and the checks.

On matrices of tens of rows BLAS threads only contend (4-5x slower on 2 busy cores), and one thread
gives the same numbers, to the last bit, whatever the machine's core count. threadpoolctl's
``threadpool_limits`` scans the process's shared libraries on every call (~3 ms, most of the time of a
small mpQP), so the scan is done once and its controller reused.
"""

from __future__ import annotations

import functools

from threadpoolctl import ThreadpoolController


@functools.cache
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


def one_blas_thread():
    """A context manager that limits BLAS to one thread inside it."""
    return _controller().limit(limits=1, user_api="blas")
