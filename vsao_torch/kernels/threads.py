"""The thread pool the CPU kernels share.

The kernels are serial ``nogil`` numba functions called on chunks of their
work from a :class:`~concurrent.futures.ThreadPoolExecutor`, not
``parallel=True`` functions over ``prange``: a parallel function costs up to
a second more to compile (and recompiles its callees into itself), and
OpenMP's workers spin-wait between passes, which starves torch's own pool on
a busy machine. Pool threads sleep between calls.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

__all__ = ["thread_pool", "run_jobs", "num_threads"]

_POOL = {}  # thread count -> ThreadPoolExecutor, made on first use


def num_threads() -> int:
    """Threads the CPU kernels use: torch's count (``torch.set_num_threads``).

    torch's, not numba's, for two reasons. A ``DataLoader`` worker sets
    torch to one thread, and the kernels then follow: two workers do not run
    two kernel threads each on two cores. And ``numba.get_num_threads()``
    starts numba's OpenMP layer, which resets torch's count: in a forked
    ``DataLoader`` worker that had set torch to one thread, the next parallel
    torch op then deadlocked in libgomp (a fresh training script hung).
    """
    import torch

    return int(torch.get_num_threads())


def thread_pool(threads: int | None = None):
    """A pool of ``threads`` workers (default :func:`num_threads`) kept for
    later calls (starting them anew cost about 0.4 ms a call); None for one
    thread."""
    threads = num_threads() if threads is None else int(threads)
    if threads < 2:
        return None
    if threads not in _POOL:
        _POOL[threads] = ThreadPoolExecutor(threads, thread_name_prefix="vsao-kernel")
    return _POOL[threads]


# A forked child (a DataLoader worker) has the dict but not the threads.
os.register_at_fork(after_in_child=_POOL.clear)


def run_jobs(pool, fn, jobs):
    """``[fn(*args) for args in jobs]``, on ``pool`` if there is one and more
    than one job (``fn`` must release the GIL to gain anything)."""
    if pool is None or len(jobs) < 2:
        return [fn(*a) for a in jobs]
    return list(pool.map(lambda a: fn(*a), jobs))
