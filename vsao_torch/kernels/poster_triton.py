"""Triton kernel (CUDA) for the poster's box count; its oracle is
:func:`vsao_torch.methods.poster.box_counts_torch` (bitwise: integer counts).

One program per tile of TILE_H x TILE_W pixels of one image (a 2D tile, so
that neighbouring lanes share most of their P x P boxes in cache); each lane
is a pixel, background lanes are masked. Per lane: the mask of its depth
window's bins in each of the NT words the window can touch (NT a
compile-time constant: 2 for the default 33 bins), then over the P x P
neighbours in the image, the set bits of each word ANDed with its mask,
counted by a SWAR popcount of the word as uint32 (portable to the
interpreter; LLVM compiles the pattern to one ``popc.b32`` for CUDA), plus, where
the window reaches past the last bin, the neighbour's last bin once per bin
past it (the oracle's rule: the column's last bin repeats).

triton is imported on first launch, never when this module is imported
(see :mod:`vsao_torch.kernels.triton_common`).
"""
from __future__ import annotations

import torch

from . import triton_common as tc

__all__ = ["box_counts_triton", "TILE"]

#: Pixels per program, (rows, columns): 128 lanes, 4 warps. Not tuned on a GPU yet.
TILE = (8, 16)

tl = None  # triton.language, bound by tc.bind() at the first launch


@tc.lazy_jit
def _box_counts_kernel(vox_ptr, k_ptr, set_ptr, sampled_ptr, H, W, NW, P, D,
                       NT: tl.constexpr, TILE_H: tl.constexpr, TILE_W: tl.constexpr):
    """Counts of one tile of image ``program_id(1)``; NT: the words a window touches at most."""
    b = tl.program_id(1).to(tl.int64)
    lane, i, j, in_img, pix = tc.tile_pixels(H, W, TILE_H, TILE_W)
    HW = H * W
    kk = tl.load(k_ptr + b * HW + pix, mask=in_img, other=-1).to(tl.int32)
    fg = in_img & (kk >= 0)
    bins = NW * 32
    r = P // 2
    h = D // 2
    lo = tl.maximum(kk - h, 0)
    hi = tl.minimum(kk + h, bins - 1)
    w0 = lo >> 5
    w1 = hi >> 5
    past = tl.maximum(kk + h - (bins - 1), 0)  # bins past the last: each repeats the last bin
    vox = vox_ptr + b * NW * HW
    one = tl.full(lane.shape, 1, tl.int64)
    acc = tl.zeros(lane.shape, tl.int32)
    for dy in range(0, P):
        ii = i + dy - r
        for dx in range(0, P):
            jj = j + dx - r
            nb = fg & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W)
            col = vox + tl.where(nb, ii * W + jj, 0)
            for t in tl.static_range(NT):
                w = w0 + t
                use = nb & (w <= w1)
                a = tl.minimum(tl.maximum(lo - 32 * w, 0), 32).to(tl.int64)  # bits [a, e) of word w
                e = tl.minimum(tl.maximum(hi - 32 * w + 1, 0), 32).to(tl.int64)
                mask = (((one << e) - 1) - ((one << a) - 1)).to(tl.uint32)  # < 2^32: the low 32 bits
                word = tl.load(col + tl.where(use, w, 0).to(tl.int64) * HW, mask=use, other=0)
                x = word.to(tl.uint32, bitcast=True) & mask  # unsigned: logical shifts below
                # popcount, SWAR (LLVM turns this pattern into one popc)
                x = x - ((x >> 1) & 0x55555555)
                x = (x & 0x33333333) + ((x >> 2) & 0x33333333)
                x = (x + (x >> 4)) & 0x0F0F0F0F
                acc += ((x * 0x01010101) >> 24).to(tl.int32)
            last = tl.load(col + (NW - 1) * HW, mask=nb & (past > 0), other=0)
            acc += tl.where(last < 0, past, 0)  # bit 31 of the last word: the last bin
    rows = tl.minimum(i + r, H - 1) - tl.maximum(i - r, 0) + 1
    cols = tl.minimum(j + r, W - 1) - tl.maximum(j - r, 0) + 1
    set_n = tl.where(fg, acc.to(tl.int64) - 1, 0)  # the pixel's own voxel is always set
    sampled = tl.where(fg, rows.to(tl.int64) * cols * D - 1, 0)
    tl.store(set_ptr + b * HW + pix, set_n, mask=in_img)
    tl.store(sampled_ptr + b * HW + pix, sampled, mask=in_img)


#: The jitted kernel; imports triton (first call only).
_kernel = tc.kernel_loader(globals(), "_box_counts_kernel")


def box_counts_triton(voxels: torch.Tensor, bins_idx: torch.Tensor, window, tile=TILE):
    """Same contract as :func:`vsao_torch.methods.poster.box_counts_torch`
    (``window`` already checked).

    CUDA tensors (or CPU tensors with ``TRITON_INTERPRET=1`` set before triton
    is first imported: the Triton interpreter, for tests).

    Args:
        voxels: (B, NW, H, W) int32 packed voxels.
        bins_idx: (B, 1, H, W) integer bin of each pixel's own voxel, -1 = none.
        window: (P, D) box size in pixels and bins, both odd.
        tile: (rows, columns) of pixels per program; powers of two.

    Returns:
        ``(set, sampled)``: (B, 1, H, W) int64 each, the pixel's own voxel
        excluded, 0 where ``bins_idx`` is -1.
    """
    if not isinstance(voxels, torch.Tensor) or voxels.dim() != 4 or voxels.dtype != torch.int32:
        raise ValueError("`voxels` must be a (B, NW, H, W) int32 tensor"
                         + (f", got {tuple(voxels.shape)} {voxels.dtype}" if isinstance(voxels, torch.Tensor) else ""))
    B, NW, H, W = voxels.shape
    if tuple(bins_idx.shape) != (B, 1, H, W) or bins_idx.device != voxels.device:
        raise ValueError(f"`bins_idx` must be (B, 1, H, W) = {(B, 1, H, W)} on {voxels.device}, got "
                         f"{tuple(bins_idx.shape)} on {bins_idx.device}")
    tc.check_device(voxels.device, "box_counts_triton")
    th, tw = tc.check_tile(tile)
    P, D = (int(v) for v in window)
    set_n = torch.empty(B, 1, H, W, dtype=torch.int64, device=voxels.device)
    sampled = torch.empty_like(set_n)
    if set_n.numel() == 0:
        return set_n, sampled
    nt = min(NW, (D - 2) // 32 + 2)  # as the oracle: the words a window of D bins can touch
    grid = (-(-H // th) * -(-W // tw), B)
    _kernel()[grid](voxels.detach().contiguous(), bins_idx.detach().contiguous(), set_n, sampled, H, W, NW, P, D,
                    NT=nt, TILE_H=th, TILE_W=tw, enable_fp_fusion=False)
    return set_n, sampled
