"""Fused numba CPU kernel for the poster's box count; its oracle is
:func:`vsao_torch.methods.poster.box_counts_torch`.

Each call of the serial ``nogil`` kernel takes a block of image rows, from
the shared thread pool (:mod:`vsao_torch.kernels.threads`; no ``prange``,
whose compile costs seconds more on a cold cache). Per foreground pixel, the
mask of its depth window's bins in each word it touches (at most two for the
default 33 bins) is ANDed with that word of every in-image neighbour in the P x P box
and the set bits counted (LLVM ``ctpop``), plus, where the window reaches
past the last bin, the neighbour's last bin once per bin past it (the
oracle's rule: the column's last bin repeats). Along a row, the next pixel of
the same bin (most of a surface) slides the box by one column: 2 columns of
P neighbours counted instead of P x P. Word planes are read row by
row in the (B, NW, H, W) layout, with no copy. All counts are integers:
bitwise the oracle.
"""
from __future__ import annotations

import numpy as np
import torch
from llvmlite import ir
from numba import njit, types
from numba.core.extending import intrinsic

from .threads import num_threads, run_jobs, thread_pool

__all__ = ["box_counts_numba"]

# Row blocks per thread, taken as threads free up: rows differ in foreground
# (sky above, floor below), so equal shares would leave a thread idle.
_ROW_BLOCKS = 4


@intrinsic
def _popcount(typingctx, x):
    """Set bits of an int64 (llvm.ctpop: one instruction where the CPU has it)."""
    if not (isinstance(x, types.Integer) and x.bitwidth == 64):
        return None

    def codegen(context, builder, sig, args):
        ty = args[0].type
        fn = builder.module.declare_intrinsic("llvm.ctpop", [ty], ir.FunctionType(ty, [ty]))
        return builder.call(fn, args)

    return x(x), codegen


@njit(cache=True, nogil=True, error_model="numpy")
def _column(vox, b, i0, i1, x, w0, w1, masks, last, past):
    """Set bins of one neighbour column x, rows i0..i1, in the window: words
    w0..w1 ANDed with ``masks[w - w0]``, plus ``past`` for each neighbour
    whose last bin is set (bins past the last repeat it; ``last``: word NW - 1)."""
    acc = np.int64(0)
    for w in range(w0, w1 + 1):
        m = masks[w - w0]
        for ii in range(i0, i1 + 1):
            acc += _popcount(np.int64(vox[b, w, ii, x]) & m)  # m < 2^32 drops the sign fill
    if past > 0:
        for ii in range(i0, i1 + 1):
            if vox[b, last, ii, x] < 0:
                acc += past
    return acc


@njit(cache=True, nogil=True, error_model="numpy")
def _box_counts(vox, k, P, D, set_n, sampled, r0, r1):
    """Rows r0..r1-1 of the flattened (B * H, W) image. A run of pixels with
    one bin along a row slides its box: the count of the previous pixel, less
    the column that left, plus the one that came (integers: exact)."""
    B, NW, H, W = vox.shape
    bins = NW * 32
    r = P // 2
    h = D // 2
    masks = np.empty(NW, np.int64)
    for row in range(r0, r1):
        b = row // H
        i = row - b * H
        i0 = max(i - r, 0)
        i1 = min(i + r, H - 1)
        run_k = -1  # the bin of the run the previous pixel belongs to (-1: none)
        acc = np.int64(0)
        w0 = w1 = past = 0
        for j in range(W):
            kk = k[b, i, j]
            if kk < 0:
                set_n[b, i, j] = 0
                sampled[b, i, j] = 0
                run_k = -1
                continue
            j0 = max(j - r, 0)
            j1 = min(j + r, W - 1)
            if kk == run_k:
                if j - 1 - r >= 0:
                    acc -= _column(vox, b, i0, i1, j - 1 - r, w0, w1, masks, NW - 1, past)
                if j + r <= W - 1:
                    acc += _column(vox, b, i0, i1, j + r, w0, w1, masks, NW - 1, past)
            else:
                lo = max(kk - h, 0)
                hi = min(kk + h, bins - 1)
                w0, w1 = lo >> 5, hi >> 5
                for w in range(w0, w1 + 1):
                    a = max(lo - 32 * w, 0)  # bits [a, e) of word w
                    e = min(hi - 32 * w + 1, 32)
                    masks[w - w0] = ((np.int64(1) << e) - 1) - ((np.int64(1) << a) - 1)
                past = max(kk + h - (bins - 1), 0)
                acc = np.int64(0)
                for x in range(j0, j1 + 1):
                    acc += _column(vox, b, i0, i1, x, w0, w1, masks, NW - 1, past)
                run_k = kk
            set_n[b, i, j] = acc - 1  # the pixel's own voxel is always set
            sampled[b, i, j] = (i1 - i0 + 1) * (j1 - j0 + 1) * D - 1


def box_counts_numba(voxels: torch.Tensor, bins_idx: torch.Tensor, window) -> tuple[torch.Tensor, torch.Tensor]:
    """Same contract as :func:`vsao_torch.methods.poster.box_counts_torch`
    (CPU tensors; ``window`` already checked): ``(set, sampled)``, (B, 1, H, W)
    int64 each, the pixel's own voxel excluded, 0 where ``bins_idx`` is -1.
    Threads: numba's count."""
    P, D = window
    B, _, H, W = voxels.shape
    vox = voxels.detach().contiguous().numpy()
    k = bins_idx.detach().reshape(B, H, W).to(torch.int64).contiguous().numpy()
    set_n = np.empty((B, H, W), np.int64)
    sampled = np.empty((B, H, W), np.int64)
    threads = num_threads()
    cuts = np.linspace(0, B * H, min(_ROW_BLOCKS * threads, B * H) + 1).round().astype(np.int64)
    run_jobs(thread_pool(threads), _box_counts, [(vox, k, int(P), int(D), set_n, sampled, cuts[c], cuts[c + 1])
                                                 for c in range(len(cuts) - 1)])
    return torch.from_numpy(set_n).view(B, 1, H, W), torch.from_numpy(sampled).view(B, 1, H, W)
