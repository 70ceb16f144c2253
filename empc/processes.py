"""Worker processes that a Ctrl-C can neither leave half-started, nor make print tracebacks, nor hang.

A Ctrl-C in a terminal sends SIGINT to the whole foreground process group: to the workers as well as
to the process that started them. :func:`spawn_pool` starts each worker with SIGINT ignored (a
disposition that survives exec, and that Python then keeps), so only the starting process acts on it:
its KeyboardInterrupt leaves the ``with`` block, whose exit terminates the workers. While the workers
start, this process defers a Ctrl-C until they run (it is raised inside the ``with`` block), so that it
never cuts short the pickle a starting worker is being sent. Only during each worker's fork and exec
(milliseconds) is SIGINT ignored here too.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.util
import signal
import threading


@contextlib.contextmanager
def spawn_pool(jobs: int, initializer=None, initargs=()):
    """A ``multiprocessing`` pool of ``jobs`` spawned workers, ended (terminated) when the block exits."""
    if threading.current_thread() is not threading.main_thread():
        with multiprocessing.get_context("spawn").Pool(jobs, initializer, initargs) as pool:
            yield pool
        return
    caught, handler = [], signal.getsignal(signal.SIGINT)
    defer = handler is not None
    if defer:
        signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        with _children_ignore_sigint():
            pool = multiprocessing.get_context("spawn").Pool(jobs, initializer, initargs)
    finally:
        if defer:
            signal.signal(signal.SIGINT, handler)
    with pool:
        if caught:
            signal.raise_signal(signal.SIGINT)      # to the handler restored: KeyboardInterrupt by default
        yield pool


@contextlib.contextmanager
def _children_ignore_sigint():
    """Processes spawned in the block (from this, the main thread) start with SIGINT ignored."""
    spawn = multiprocessing.util.spawnv_passfds

    def spawn_ignoring(path, args, passfds):
        if threading.current_thread() is not threading.main_thread():
            return spawn(path, args, passfds)
        during = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            return spawn(path, args, passfds)
        finally:
            signal.signal(signal.SIGINT, during)

    multiprocessing.util.spawnv_passfds = spawn_ignoring
    try:
        yield
    finally:
        multiprocessing.util.spawnv_passfds = spawn
