"""Timing and memory of one callable, and the one description of the machine
that every benchmark prints.

Timing: one warm-up run (its output is the one scored), then ``repeats``
timed runs, or fewer when one run is long (at least one, about ``budget_s``
seconds in all); the median is reported. Peak memory: on CPU the process's
resident set, sampled every millisecond during one extra run, minus the
resident set before it; on CUDA ``torch.cuda.max_memory_allocated``.
"""
from __future__ import annotations

import os
import platform
import statistics
import threading
import time
from typing import NamedTuple

import torch

__all__ = ["sync", "measure", "peak_memory", "machine_info", "Timing"]


def sync(device):
    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


def measure(fn, device="cpu", repeats: int = 3, budget_s: float | None = 3.0):
    """(output of the warm-up run, median ms, all timed ms): ``repeats`` timed
    runs after the warm-up, fewer (at least one) when they would take more
    than ``budget_s`` in all; ``budget_s=None``: always ``repeats``."""
    t = time.perf_counter()
    out = fn()
    sync(device)
    warm = time.perf_counter() - t
    n = repeats if budget_s is None else int(max(1, min(repeats, budget_s // max(warm, 1e-9))))
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        sync(device)
        times.append((time.perf_counter() - t) * 1e3)
    return out, statistics.median(times), times


class Timing(NamedTuple):
    """How a study times each callable: where (``device``, synchronised),
    at most ``repeats`` timed runs after the warm-up, about ``budget_s`` in all."""

    device: object = "cpu"
    repeats: int = 3
    budget_s: float | None = 3.0

    def measure(self, fn):
        """:func:`measure` with these settings."""
        return measure(fn, self.device, self.repeats, self.budget_s)


def _rss_bytes():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _trim_heap():
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: the measure is then a lower bound
        pass


def peak_memory(fn, device="cpu") -> float:
    """Peak extra memory of one run of ``fn``, MiB (see the module docstring)."""
    if str(device).startswith("cuda"):
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
        fn()
        torch.cuda.synchronize()
        return (torch.cuda.max_memory_allocated() - base) / 2**20
    _trim_heap()  # give freed heap pages back, or reused pages would hide the run's allocations
    base = _rss_bytes()
    peak = [base]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _rss_bytes())
            time.sleep(0.001)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    try:
        fn()
    finally:
        stop.set()
        th.join()
    return max(0, peak[0] - base) / 2**20


def machine_info(device="cpu") -> str:
    """CPU model (as /proc/cpuinfo names it), cores, torch version and threads, and the GPU if used."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    s = f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} torch threads"
    if str(device).startswith("cuda"):
        s += f", GPU {torch.cuda.get_device_name(device)} (torch methods; Embree on the CPU)"
    else:
        s += ", CPU only"
    return s
