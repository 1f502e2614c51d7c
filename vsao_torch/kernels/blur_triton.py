"""Triton kernel (CUDA) for the edge-aware blur; its oracle is
:func:`vsao_torch.methods.screen.edge_aware_blur_torch`.

One program per tile of TILE_H x TILE_W pixels of one image; each lane is a
pixel and sums its 25 taps in the oracle's order with the oracle's formula:
tap weight times validity, depth weight ``exp(-((z_q - z_p) / sigma)^2)``
(``z_q`` = 0 on an invalid tap, so a NaN centre depth makes the weight NaN
there as in the oracle), crease weight ``max(n_q . n_p, 0)^8`` as three
squarings (NaN kept), then ``acc += w * ao_q`` and ``wsum += w``. Off-image
taps read zero normals, as the oracle's padding.

Precision. ``dtype=torch.float32`` (the default) computes in float32,
``torch.float64`` in float64; the input ``ao`` and the output are float64.
Triton's float32 ``exp`` and ``/`` compile to approximate PTX (``ex2.approx``
after a scaling by log2 e; ``div.full``: 2 ulp), so a CUDA run and an
interpreter run are close, not bitwise the same (FMA contraction is off, as
in the march, so every other operation is the same IEEE one). The
output is a weighted mean of AO values in [0, 1]: a relative error d in every
weight moves it by at most about 2 d, so float32's few-ulp weights give an
error of order 1e-6 (tests/test_kernels_triton_stages.py states and tests the
bound from measurement).

triton is imported on first launch, never when this module is imported
(see :mod:`vsao_torch.kernels.triton_common`).
"""
from __future__ import annotations

import torch

from .. import constants as C
from . import triton_common as tc

__all__ = ["edge_aware_blur_triton", "TILE"]

#: Pixels per program, (rows, columns): 128 lanes, 4 warps. Not tuned on a GPU yet.
TILE = (8, 16)
_DTYPES = (torch.float32, torch.float64)

tl = None  # triton.language, bound by tc.bind() at the first launch


@tc.lazy_jit
def _blur_kernel(ao_ptr, z_ptr, n_ptr, sigma_ptr, out_ptr, H, W,
                 DT: tl.constexpr, TILE_H: tl.constexpr, TILE_W: tl.constexpr):
    """Blur of one tile of image ``program_id(1)``; sigma: (1,) in the compute dtype."""
    b = tl.program_id(1).to(tl.int64)
    lane, i, j, in_img, pix = tc.tile_pixels(H, W, TILE_H, TILE_W)
    HW = H * W
    ao = ao_ptr + b * HW
    zz = z_ptr + b * HW
    nrm = n_ptr + b * 3 * HW
    sigma = tl.load(sigma_ptr)
    a_p = tl.load(ao + pix, mask=in_img, other=float("nan"))
    ok = (a_p == a_p) & (tl.abs(a_p) < float("inf"))  # finite (NaN compares False)
    z_p = tl.load(zz + pix, mask=in_img, other=0).to(DT)
    n0 = tl.load(nrm + pix, mask=in_img, other=0).to(DT)
    n1 = tl.load(nrm + HW + pix, mask=in_img, other=0).to(DT)
    n2 = tl.load(nrm + 2 * HW + pix, mask=in_img, other=0).to(DT)
    acc = tl.zeros(lane.shape, DT)
    wsum = tl.zeros(lane.shape, DT)
    for dy in tl.static_range(5):
        ii = i + (dy - 2)
        for dx in tl.static_range(5):
            jj = j + (dx - 2)
            # taps (1, 2, 2, 2, 1) / 8 per axis (constants.BLUR_TAPS): products of eighths, exact in either dtype
            tap = (1.0 if dy % 4 == 0 else 2.0) * (1.0 if dx % 4 == 0 else 2.0) / 64.0
            inside = in_img & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W)
            q = ii * W + jj
            a_q = tl.load(ao + q, mask=inside, other=float("nan"))
            valid = inside & (a_q == a_q) & (tl.abs(a_q) < float("inf"))
            z_q = tl.load(zz + q, mask=valid, other=0).to(DT)  # 0 on an invalid tap, as the oracle's padding
            m0 = tl.load(nrm + q, mask=inside, other=0).to(DT)
            m1 = tl.load(nrm + HW + q, mask=inside, other=0).to(DT)
            m2 = tl.load(nrm + 2 * HW + q, mask=inside, other=0).to(DT)
            w = tl.where(valid, tap, 0.0).to(DT)
            d = (z_q - z_p) / sigma
            w = w * tl.exp(-(d * d))
            c = (m0 * n0 + m1 * n1) + m2 * n2
            c = tl.where(c < 0, 0.0, c)  # clamp(min=0), NaN kept (tl.maximum would drop it on CUDA)
            c = c * c
            c = c * c
            w = w * (c * c)
            acc += w * tl.where(valid, a_q, 0.0).to(DT)
            wsum += w
    res = acc / tl.where(wsum < C.BLUR_WEIGHT_FLOOR, C.BLUR_WEIGHT_FLOOR, wsum)  # clamp_min, NaN kept
    tl.store(out_ptr + b * HW + pix, tl.where(ok, res.to(tl.float64), a_p), mask=in_img)


#: The jitted kernel; imports triton (first call only).
_kernel = tc.kernel_loader(globals(), "_blur_kernel")


def edge_aware_blur_triton(ao: torch.Tensor, depth: torch.Tensor, normals: torch.Tensor, radius: float,
                           dtype=torch.float32, tile=TILE) -> torch.Tensor:
    """Same contract as :func:`vsao_torch.methods.screen.edge_aware_blur_torch`
    for float64 ``ao``, within the tolerance of the module docstring.

    CUDA tensors (or CPU tensors with ``TRITON_INTERPRET=1`` set before triton
    is first imported: the Triton interpreter, for tests).

    Args:
        ao: (B, 1, H, W) float64, non-finite (NaN) on background.
        depth: (B, 1, H, W); normals: (B, 3, H, W); any float dtype.
        radius: the AO radius (the depth weight's scale is radius / 4).
        dtype: compute dtype, torch.float32 (default) or torch.float64.
        tile: (rows, columns) of pixels per program; powers of two.

    Returns:
        (B, 1, H, W) float64 on ``ao``'s device, ``ao`` where it is not finite.
    """
    if dtype not in _DTYPES:
        raise TypeError(f"`dtype` must be torch.float32 or torch.float64, got {dtype}")
    if not isinstance(ao, torch.Tensor) or ao.dim() != 4 or ao.shape[1] != 1 or ao.dtype != torch.float64:
        raise ValueError("`ao` must be a (B, 1, H, W) float64 tensor"
                         + (f", got {tuple(ao.shape)} {ao.dtype}" if isinstance(ao, torch.Tensor) else ""))
    B, _, H, W = ao.shape
    dev = ao.device
    if tuple(depth.shape) != (B, 1, H, W) or tuple(normals.shape) != (B, 3, H, W):
        raise ValueError(f"`depth` must be (B, 1, H, W) = {(B, 1, H, W)} and `normals` (B, 3, H, W), got "
                         f"{tuple(depth.shape)} and {tuple(normals.shape)}")
    if depth.device != dev or normals.device != dev:
        raise ValueError(f"`depth` and `normals` must be on ao's device {dev}, got {depth.device} and "
                         f"{normals.device}")
    tc.check_device(dev, "edge_aware_blur_triton")
    th, tw = tc.check_tile(tile)
    out = torch.empty_like(ao, memory_format=torch.contiguous_format)
    if out.numel() == 0:
        return out
    kernel = _kernel()
    # sigma as the oracle's (radius / 4 in Python floats), rounded once to the compute dtype; a tensor, since
    # a Python float argument would reach the kernel as float32 whatever the compute dtype; filled on the
    # device (torch.full), not copied from the host (a copy would wait for the device).
    sigma = torch.full((1,), radius / C.BLUR_SIGMA_DIVISOR, dtype=dtype, device=dev)
    grid = (-(-H // th) * -(-W // tw), B)
    kernel[grid](ao.detach().contiguous(), depth.detach().contiguous(), normals.detach().contiguous(), sigma, out,
                 H, W, DT=tl.float32 if dtype == torch.float32 else tl.float64, TILE_H=th, TILE_W=tw,
                 enable_fp_fusion=False)
    return out
