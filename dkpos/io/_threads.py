"""The small thread pools that decode and encode frames (Pillow, zlib and NumPy release the GIL).

A pool left by an exception (``KeyboardInterrupt`` included) or by an
abandoned generator cancels the work still queued and returns without
waiting for it, so stopping a stream or a failing write never waits for
frames nobody will use.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

__all__ = ["default_workers", "thread_pool", "run_parallel"]


def default_workers() -> int:
    """Decoding threads: the CPUs this process may use, at most 4."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        n = os.cpu_count() or 1
    return max(1, min(4, n))


@contextlib.contextmanager
def thread_pool(workers: int) -> Iterator[ThreadPoolExecutor]:
    """A pool of ``workers`` threads that, when its block is left by an exception (``KeyboardInterrupt``
    included) or an abandoned generator, cancels the work still queued and returns without waiting for it."""
    pool = ThreadPoolExecutor(workers, thread_name_prefix="dkpos-io")
    try:
        yield pool
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def run_parallel(fn: Callable, items: Iterable, workers: int) -> list:
    """``[fn(x) for x in items]`` on ``workers`` threads; the first error cancels what is still queued."""
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with thread_pool(workers) as pool:
        futures = [pool.submit(fn, x) for x in items]
        return [f.result() for f in futures]
