"""Fused numba CPU kernel for the poster's box count; its oracle is
:func:`vsao_torch.methods.poster.box_counts_torch`.

One prange iteration per image row; per foreground pixel, the mask of its
depth window's bins in each word it touches (at most two for the default 33
bins) is ANDed with that word of every in-image neighbour in the P x P box
and the set bits counted (LLVM ``ctpop``), plus, where the window reaches
past the last bin, the neighbour's last bin once per bin past it (the
oracle's rule: the column's last bin repeats). Word planes are read row by
row in the (B, NW, H, W) layout, with no copy. All counts are integers:
bitwise the oracle.
"""
from __future__ import annotations

import numpy as np
import torch
from llvmlite import ir
from numba import njit, prange, types
from numba.core.extending import intrinsic

__all__ = ["box_counts_numba"]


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


@njit(parallel=True, cache=True)
def _box_counts(vox, k, P, D, set_n, sampled):
    B, NW, H, W = vox.shape
    bins = NW * 32
    r = P // 2
    h = D // 2
    for row in prange(B * H):
        b = row // H
        i = row - b * H
        i0 = max(i - r, 0)
        i1 = min(i + r, H - 1)
        for j in range(W):
            kk = k[b, i, j]
            if kk < 0:
                set_n[b, i, j] = 0
                sampled[b, i, j] = 0
                continue
            j0 = max(j - r, 0)
            j1 = min(j + r, W - 1)
            lo = max(kk - h, 0)
            hi = min(kk + h, bins - 1)
            acc = np.int64(0)
            for w in range(lo >> 5, (hi >> 5) + 1):
                a = max(lo - 32 * w, 0)  # bits [a, e) of word w
                e = min(hi - 32 * w + 1, 32)
                mask = ((np.int64(1) << e) - 1) - ((np.int64(1) << a) - 1)
                for ii in range(i0, i1 + 1):
                    for jj in range(j0, j1 + 1):
                        acc += _popcount(np.int64(vox[b, w, ii, jj]) & mask)  # mask < 2^32 drops the sign fill
            past = kk + h - (bins - 1)
            if past > 0:  # bins past the last repeat the column's last bin (bit 31 of the last word)
                for ii in range(i0, i1 + 1):
                    for jj in range(j0, j1 + 1):
                        if vox[b, NW - 1, ii, jj] < 0:
                            acc += past
            set_n[b, i, j] = acc - 1  # the pixel's own voxel is always set
            sampled[b, i, j] = (i1 - i0 + 1) * (j1 - j0 + 1) * D - 1


def box_counts_numba(voxels: torch.Tensor, bins_idx: torch.Tensor, window) -> tuple[torch.Tensor, torch.Tensor]:
    """Same contract as :func:`vsao_torch.methods.poster.box_counts_torch`
    (CPU tensors; ``window`` already checked): ``(set, sampled)``, (B, 1, H, W)
    int64 each, the pixel's own voxel excluded, 0 where ``bins_idx`` is -1.
    Threads: numba.set_num_threads."""
    P, D = window
    B, _, H, W = voxels.shape
    vox = voxels.detach().contiguous().numpy()
    k = bins_idx.detach().reshape(B, H, W).to(torch.int64).contiguous().numpy()
    set_n = np.empty((B, H, W), np.int64)
    sampled = np.empty((B, H, W), np.int64)
    _box_counts(vox, k, int(P), int(D), set_n, sampled)
    return torch.from_numpy(set_n).view(B, 1, H, W), torch.from_numpy(sampled).view(B, 1, H, W)
