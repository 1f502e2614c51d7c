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
from contextlib import contextmanager

__all__ = ["thread_pool", "run_jobs", "num_threads", "one_torch_thread"]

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


@contextmanager
def one_torch_thread():
    """torch ops inside run on the calling thread only. For the short image-sized torch passes
    around the kernels (the thickness map, the noise estimate): each op above torch's parallel grain
    opens an OpenMP region, and on a machine whose cores are all busy every region waits a time
    slice for a descheduled worker (issue 22: depth-only VSAO ran 18.8x slower beside two busy
    processes on 2 cores). Their results do not depend on the thread count (no floating-point sums
    that torch splits by thread)."""
    import torch

    n = 1 if torch.compiler.is_compiling() else torch.get_num_threads()  # traced: the graph's own business
    if n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)
