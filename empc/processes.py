"""Worker processes that a Ctrl-C neither leaves half-started nor makes print tracebacks or hang.

A Ctrl-C in a terminal sends SIGINT to the whole foreground process group: to the workers as well as
to the process that started them. :func:`spawn_pool`'s workers ignore SIGINT from their initializer
on, so only the starting process acts on it: its KeyboardInterrupt leaves the ``with`` block, whose
exit terminates the workers. While the workers start, the starting process defers a Ctrl-C until they
run (it is raised inside the ``with`` block), so that it never cuts short the pickle a starting worker
is being sent. (A worker hit by a terminal's Ctrl-C in the fraction of a second before its initializer
runs can still print a traceback; the run ends as cleanly.)
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import threading


@contextlib.contextmanager
def spawn_pool(jobs: int, initializer=None, initargs=()):
    """A ``multiprocessing`` pool of ``jobs`` spawned workers, ended (terminated) when the block exits."""
    start = (_ignore_sigint, (initializer, tuple(initargs)))
    if threading.current_thread() is not threading.main_thread():
        with multiprocessing.get_context("spawn").Pool(jobs, *start) as pool:
            yield pool
        return
    caught, handler = [], signal.getsignal(signal.SIGINT)
    defer = handler is not None
    if defer:
        signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        pool = multiprocessing.get_context("spawn").Pool(jobs, *start)
    finally:
        if defer:
            signal.signal(signal.SIGINT, handler)
    with pool:
        if caught:
            signal.raise_signal(signal.SIGINT)      # to the handler restored: KeyboardInterrupt by default
        yield pool


def _ignore_sigint(initializer, initargs):
    """A worker's start: SIGINT ignored, then the caller's initializer."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if initializer is not None:
        initializer(*initargs)
