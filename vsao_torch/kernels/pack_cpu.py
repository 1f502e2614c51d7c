"""Fused numba CPU kernel packing bin indices into voxel words; its oracle is
:func:`vsao_torch.voxel.pack.pack_bins` (bitwise: integer work only).

One prange iteration per (image, row) writes every word of the row's
columns straight into the output: no temporaries, so the packed voxels
(4 bytes per pixel per word) are all the memory it takes.
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit, prange

__all__ = ["pack_bins_numba"]


@njit(parallel=True, cache=True, fastmath=False)
def _pack(k, bins, thickness, out):
    """k (B, H, W) int64, -1 = none; thickness <= 0 = to the far end; out (B, NW, H, W) int32."""
    B, H, W = k.shape
    NW = out.shape[1]
    for r in prange(B * H):
        b, i = r // H, r % H
        for j in range(W):
            lo = k[b, i, j]
            hi = bins - 1 if thickness <= 0 else min(lo + thickness - 1, bins - 1)
            for w in range(NW):
                if lo < 0:
                    out[b, w, i, j] = 0
                    continue
                a = min(max(lo - 32 * w, 0), 32)  # first selected bit of this word
                e = min(max(hi - 32 * w + 1, 0), 32)  # one past the last
                m = ((np.int64(1) << e) - 1) - ((np.int64(1) << a) - 1) if e > a else np.int64(0)
                out[b, w, i, j] = np.int32(m - (np.int64(1) << 32) if m >= (np.int64(1) << 31) else m)


def pack_bins_numba(k: torch.Tensor, bins: int, thickness: int | None) -> torch.Tensor:
    """(B, 1, H, W) int64 bin indices -> (B, bins // 32, H, W) int32 words (contract of ``pack_bins``)."""
    kk = k[:, 0].contiguous().numpy()
    out = np.empty((kk.shape[0], bins // 32) + kk.shape[1:], dtype=np.int32)
    _pack(kk, np.int64(bins), np.int64(-1 if thickness is None else thickness), out)
    return torch.from_numpy(out)
