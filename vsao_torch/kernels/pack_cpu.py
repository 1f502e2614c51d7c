"""Fused numba CPU kernel packing bin indices into voxel words; its oracle is
:func:`vsao_torch.voxel.pack.pack_bins_torch` (bitwise: integer work only).

Each call of the serial ``nogil`` kernel takes a block of (image, row) rows
and writes every word of their columns straight into the output, from the
shared thread pool (:mod:`vsao_torch.kernels.threads`): no temporaries, so
the packed voxels (4 bytes per pixel per word) are all the memory it takes.
A thickness per image (the bins of each image's own grid) or per pixel (the
depth-only thickness model, :mod:`vsao_torch.voxel.thickness`) packs the layer
``k .. k + t - 1`` in one pass, where the oracle's callers once packed two
solid columns and XORed them.
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit

from .shared import per_pixel
from .threads import num_threads, run_jobs, thread_pool

__all__ = ["pack_bins_numba"]


@njit(cache=True, nogil=True)
def _pack(k, bins, solid, thickness, out, r0, r1):
    """Rows r0..r1-1 of the flattened (B * H, W) image. k (B, H, W) int64, -1 = none;
    ``solid``: to the far end, else ``thickness[b, i, j]`` bins (a per-image thickness is broadcast
    with stride 0); out (B, NW, H, W) int32."""
    B, H, W = k.shape
    NW = out.shape[1]
    for r in range(r0, r1):
        b, i = r // H, r % H
        for j in range(W):
            lo = k[b, i, j]
            t = thickness[b, i, j]
            hi = bins - 1 if solid else min(lo + t - 1, bins - 1)
            for w in range(NW):
                if lo < 0:
                    out[b, w, i, j] = 0
                    continue
                a = min(max(lo - 32 * w, 0), 32)  # first selected bit of this word
                e = min(max(hi - 32 * w + 1, 0), 32)  # one past the last
                m = ((np.int64(1) << e) - 1) - ((np.int64(1) << a) - 1) if e > a else np.int64(0)
                out[b, w, i, j] = np.int32(m - (np.int64(1) << 32) if m >= (np.int64(1) << 31) else m)


def pack_bins_numba(k: torch.Tensor, bins: int, thickness) -> torch.Tensor:
    """(B, 1, H, W) int64 bin indices -> (B, bins // 32, H, W) int32 words
    (contract of :func:`vsao_torch.voxel.pack.pack_bins`; ``thickness``: an
    int, None (solid), (B,) integers, one per image, or (B, 1, H, W) integers, one per pixel).
    Threads: numba's count."""
    kk = k[:, 0].contiguous().numpy()
    B, H, W = kk.shape
    out = np.empty((B, bins // 32, H, W), dtype=np.int32)
    solid = thickness is None
    t = np.zeros((B, H, W), np.int64) if solid else per_pixel(thickness, B, H, W).numpy()  # stride 0 per image: no copy
    threads = num_threads()
    cuts = np.linspace(0, B * H, min(threads, B * H) + 1).round().astype(np.int64)
    run_jobs(thread_pool(threads), _pack, [(kk, np.int64(bins), solid, t, out, cuts[c], cuts[c + 1])
                                           for c in range(len(cuts) - 1)])
    return torch.from_numpy(out)
