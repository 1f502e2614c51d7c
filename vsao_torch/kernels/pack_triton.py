"""Triton kernel (CUDA) packing bin indices into voxel words; its oracle is
:func:`vsao_torch.voxel.pack.pack_bins_torch` (bitwise: integer work only).

One program per block of pixels of one image; each lane is a pixel and
writes all of its column's words (one coalesced store per word), from the
bin range ``k .. k + t - 1`` (t: the image's thickness, one per image, read
on the device; or to the last bin) as bits ``[a, e)`` of each word, built in
int64 where a shift by 32 is safe.
No temporaries: the packed voxels are all the memory it takes.

triton is imported on first launch, never when this module is imported
(see :mod:`vsao_torch.kernels.triton_common`).
"""
from __future__ import annotations

import torch

from . import triton_common as tc

__all__ = ["pack_bins_triton", "BLOCK"]

#: Pixels per program (4 warps, two pixels a thread). Not tuned on a GPU yet.
BLOCK = 256

tl = None  # triton.language, bound by tc.bind() at the first launch


@tc.lazy_jit
def _pack_kernel(k_ptr, t_ptr, out_ptr, HW, NW, BINS, T_IMAGE, T_PIXEL, SOLID: tl.constexpr, BLOCK: tl.constexpr):
    """Words of ``BLOCK`` pixels of image ``program_id(1)``: bins k .. k + t - 1, t = thickness at
    ``b * T_IMAGE + p * T_PIXEL`` (strides: (1, 0) one per image, (HW, 1) one per pixel; int64, so
    that any t is exact), or with SOLID to the last bin."""
    b = tl.program_id(1).to(tl.int64)
    p = tl.program_id(0) * BLOCK + tl.arange(0, BLOCK)
    inside = p < HW
    lo = tl.load(k_ptr + b * HW + p, mask=inside, other=-1).to(tl.int64)
    if SOLID:
        hi = tl.zeros(lo.shape, tl.int64) + (BINS - 1)
    else:
        t = tl.load(t_ptr + b * T_IMAGE + p * T_PIXEL, mask=inside, other=1)
        hi = tl.minimum(lo + t - 1, BINS - 1)
    hi = tl.where(lo >= 0, hi, -1)  # no bins for background: an empty range
    one = tl.full(lo.shape, 1, tl.int64)
    out = out_ptr + b * NW * HW + p
    for w in range(NW):
        a = tl.minimum(tl.maximum(lo - 32 * w, 0), 32)  # first selected bit of this word
        e = tl.minimum(tl.maximum(hi - 32 * w + 1, 0), 32)  # one past the last
        m = tl.where(e > a, ((one << e) - 1) - ((one << a) - 1), 0)
        m = tl.where(m >= 2147483648, m - 4294967296, m)  # the same 32 bits as int32 (bit 31 is the sign)
        tl.store(out, m.to(tl.int32), mask=inside)
        out += HW  # the next word plane


#: The jitted kernel; imports triton (first call only).
_kernel = tc.kernel_loader(globals(), "_pack_kernel")


def pack_bins_triton(k: torch.Tensor, bins: int, thickness, block: int = BLOCK) -> torch.Tensor:
    """Same contract as :func:`vsao_torch.voxel.pack.pack_bins_torch`.

    CUDA tensors (or CPU tensors with ``TRITON_INTERPRET=1`` set before triton
    is first imported: the Triton interpreter, for tests).

    Args:
        k: (B, 1, H, W) integer bin indices, negative = none.
        bins: bins per pixel, a multiple of 32.
        thickness: bins set from each pixel's own away from the camera (>= 1):
            an int, a (B,) (or one-element) integer tensor of one per image, or a
            (B, 1, H, W) one of one per pixel (read on the device, never on the
            host); or None: to the far end.
        block: pixels per program, a power of two.

    Returns:
        (B, bins // 32, H, W) int32 on ``k``'s device.
    """
    if not isinstance(k, torch.Tensor) or k.dim() != 4 or k.shape[1] != 1 or k.dtype.is_floating_point:
        raise ValueError("`k` must be a (B, 1, H, W) integer tensor"
                         + (f", got {tuple(k.shape)} {k.dtype}" if isinstance(k, torch.Tensor) else ""))
    tc.check_device(k.device, "pack_bins_triton")
    if block < 1 or block & (block - 1):
        raise ValueError(f"`block` must be a power of two, got {block}")
    B, _, H, W = k.shape
    NW = bins // 32
    out = torch.empty(B, NW, H, W, dtype=torch.int32, device=k.device)
    if out.numel() == 0:
        return out
    strides = (1, 0)  # one per image
    if isinstance(thickness, torch.Tensor):
        pixel = thickness.dim() == 4 and tuple(thickness.shape) == (B, 1, H, W)
        if thickness.dtype.is_floating_point or not (pixel or thickness.numel() in (1, B)):
            raise ValueError(f"`thickness` as a tensor must hold integers, one per image (B = {B}) or one per "
                             f"pixel {(B, 1, H, W)}, got {thickness.dtype} of shape {tuple(thickness.shape)}")
        t = thickness.to(device=k.device, dtype=torch.int64)
        t, strides = (t.contiguous(), (H * W, 1)) if pixel else (t.reshape(-1).expand(B).contiguous(), strides)
    else:  # filled on the device: no copy from the host
        t = torch.full((B,), 0 if thickness is None else int(thickness), dtype=torch.int64, device=k.device)
    _kernel()[(-(-(H * W) // block), B)](k.detach().contiguous(), t, out, H * W, NW, bins, *strides,
                                         SOLID=thickness is None, BLOCK=block, enable_fp_fusion=False)
    return out
