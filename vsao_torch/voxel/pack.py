"""Depth packed into the screen-space voxel bitmask: bin ``k`` of a pixel is
bit ``k % 32`` of word ``k // 32`` (the poster's 128 bins = four 32-bit
words). Bit 31 is the sign bit, so every shift here either works in int64 or
masks after shifting (torch ``>>`` on int32 is arithmetic)."""
from __future__ import annotations

import warnings

import torch

from .. import kernels
from ..checks import check_count
from .grid import depth_bins

__all__ = ["voxelize_depth", "pack_bins", "pack_bins_torch", "unpack_voxels", "popcount", "bin_range_masks", "as_int32_bits"]

_LUT16: dict = {}


def _lut16(device) -> torch.Tensor:
    """Popcount of every 16-bit value (int32, 256 KiB): torch has no popcount op."""
    if device not in _LUT16:
        v = torch.arange(65536, dtype=torch.int32)
        c = torch.zeros(65536, dtype=torch.int32)
        for b in range(16):
            c += (v >> b) & 1
        _LUT16[device] = c.to(device)
    return _LUT16[device]


def popcount(words: torch.Tensor) -> torch.Tensor:
    """Set bits per int32 word, by two 16-bit table lookups. Returns int32, same shape."""
    if words.dtype != torch.int32:
        raise TypeError(f"`words` must be int32, got {words.dtype}")
    lut = _lut16(words.device)
    flat = words.reshape(-1)
    # `& 0xFFFF` after the shift drops the sign bits an arithmetic shift copies in.
    # index_select takes the int32 halves as they are (no int64 copy).
    lo = lut.index_select(0, flat & 0xFFFF)
    hi = lut.index_select(0, (flat >> 16) & 0xFFFF)
    return (lo + hi).view(words.shape)


def as_int32_bits(x: torch.Tensor) -> torch.Tensor:
    """int64 values in [0, 2^32) -> int32 with the same 32 bits (two's complement)."""
    return torch.where(x >= 2**31, x - 2**32, x).to(torch.int32)


def bin_range_masks(lo: torch.Tensor, hi: torch.Tensor, bins: int, words: torch.Tensor | None = None) -> torch.Tensor:
    """Word masks selecting bins ``lo..hi`` (inclusive, clipped to the column).

    Args:
        lo, hi: int64 tensors of one shape S.
        words: optional int64 ``(*S, T)`` word indices: the masks of just those
            words (cheaper than all ``bins // 32`` when a range spans few).
    Returns:
        ``(*S, bins // 32)`` int32 masks, or ``(*S, T)`` with ``words``.
    """
    if words is None:
        base = torch.arange(0, bins, 32, device=lo.device, dtype=torch.int64)
    else:
        base = words * 32
    a = (lo.unsqueeze(-1) - base).clamp(0, 32)  # first selected bit in each word
    b = (hi.clamp(max=bins - 1).unsqueeze(-1) - base + 1).clamp(0, 32)  # one past the last
    # bits [a, b) in int64, where shifting by 32 is safe: (2^b - 1) - (2^a - 1)
    m = ((torch.ones_like(b) << b) - 1) - ((torch.ones_like(a) << a) - 1)
    return as_int32_bits(torch.where(b > a, m, torch.zeros_like(m)))


def renamed_thickness(thickness_bins, deprecated: dict, default):
    """``thickness_bins``, or the value passed by its name before 0.2,
    ``thickness`` (a count of bins then; ``thickness`` now means scene units
    everywhere), with a DeprecationWarning. Any other keyword is refused."""
    extra = sorted(set(deprecated) - {"thickness"})
    if extra:
        raise TypeError(f"unexpected keyword argument {extra[0]!r}")
    if "thickness" in deprecated:
        if thickness_bins is not default:
            raise TypeError("pass `thickness_bins` only (`thickness` is its old name)")
        warnings.warn("`thickness` (a count of bins) is now `thickness_bins`; `thickness` means scene units",
                      DeprecationWarning, stacklevel=3)
        return deprecated["thickness"]
    return thickness_bins


def pack_bins(k: torch.Tensor, bins: int, thickness_bins=1) -> torch.Tensor:
    """Bin indices packed into voxel words.

    Args:
        k: (B, 1, H, W) int64 bin indices, -1 = none (see :func:`depth_bins`).
        bins: bins per pixel, a multiple of 32.
        thickness_bins: bins set from each pixel's own away from the camera: a
            positive int; a (B,) int64 tensor of one per image (each image's
            thickness in its own grid, as :func:`thickness_bins` gives with
            ``by_image``); a (B, 1, H, W) int64 tensor of one per pixel (the
            depth-only thickness model, :func:`~vsao_torch.voxel.thickness.depth_thickness`);
            tensor values (>= 1) are not read back from the device; or None: to the far end (solid).

    Returns:
        (B, bins // 32, H, W) int32: bit ``b % 32`` of word ``b // 32`` set for
        the bins ``k .. k + thickness_bins - 1`` (clipped to the column).
    """
    thickness = thickness_bins
    if isinstance(thickness, torch.Tensor):
        B = k.shape[0]
        pixel = thickness.dim() == 4 and thickness.shape == k.shape
        if thickness.dtype != torch.int64 or not (pixel or thickness.numel() in (1, B)):
            raise ValueError(f"`thickness_bins` as a tensor must be int64 with one value per image (B = {B}) or "
                             f"one per pixel {tuple(k.shape)}, got {thickness.dtype} of shape {tuple(thickness.shape)}")
        thickness = thickness.to(k.device) if pixel else thickness.to(k.device).reshape(-1).expand(B)
    elif thickness is not None:
        check_count(thickness, "thickness_bins", " (or None, solid)")
    return kernels.pack_bins(k, bins, thickness)  # the fused kernel where one serves, else pack_bins_torch


def pack_bins_torch(k: torch.Tensor, bins: int, thickness_bins=1) -> torch.Tensor:
    """The readable spec of :func:`pack_bins` and its kernel's oracle."""
    k = k[:, 0]
    if thickness_bins is None:
        hi = torch.full_like(k, bins - 1)
    else:
        t = torch.as_tensor(thickness_bins, dtype=torch.int64, device=k.device)
        hi = k + (t[:, 0] if t.dim() == 4 else t.reshape(-1, 1, 1)) - 1  # per pixel, or per image
    hi = torch.where(k >= 0, hi, torch.full_like(k, -1))  # empty range for background
    # One word at a time: the int64 temporaries of bin_range_masks then take
    # 8 bytes per pixel each, not 8 per pixel per word (a 128-bin column of
    # 4 words peaked at 340 bytes per pixel done all at once).
    out = torch.empty((k.shape[0], bins // 32) + k.shape[1:], dtype=torch.int32, device=k.device)
    for w in range(bins // 32):
        out[:, w] = bin_range_masks(k - 32 * w, hi - 32 * w, 32)[..., 0]
    return out


def voxelize_depth(depth: torch.Tensor, near, far, bins: int = 128, thickness_bins: int | None = 1,
                   **deprecated) -> torch.Tensor:
    """Pack depth into the screen-space voxel bitmask buffer.

    Args:
        depth: (B, 1, H, W) view-space linear depth; 0, negative, NaN or inf = background.
        near, far: the voxel range: numbers, or one value per image (B,).
        bins: depth bins per pixel, a multiple of 32 (poster: 128).
        thickness_bins: bins set per pixel from its surface bin away from the
            camera: 1 = the visible surface only; ``None`` = solid from the
            surface to the far end (a height field: what lies behind a depth
            map is taken as filled). (Thickness in scene units, as the AO
            methods take it, is :func:`~vsao_torch.voxel.grid.thickness_bins` away.)

    Returns:
        (B, bins // 32, H, W) int32: bit ``k % 32`` of word ``k // 32`` is set
        for the bins ``k`` the pixel fills (see :func:`~vsao_torch.voxel.grid.depth_bins`).
    """
    thickness_bins = renamed_thickness(thickness_bins, deprecated, 1)
    return pack_bins(depth_bins(depth, near, far, bins), bins, thickness_bins)


def unpack_voxels(voxels: torch.Tensor) -> torch.Tensor:
    """The dense form, for tests and inspection: (B, NW, H, W) int32 -> (B, NW * 32, H, W) bool."""
    if not isinstance(voxels, torch.Tensor) or voxels.dtype != torch.int32 or voxels.dim() != 4:
        got = f"{voxels.dtype} {tuple(voxels.shape)}" if isinstance(voxels, torch.Tensor) else type(voxels).__name__
        raise ValueError(f"`voxels` must be int32 (B, NW, H, W), got {got}")
    shifts = torch.arange(32, device=voxels.device, dtype=torch.int32).view(1, 1, 32, 1, 1)
    bits = ((voxels.unsqueeze(2) >> shifts) & 1).bool()  # (B, NW, 32, H, W); & 1 undoes the sign fill
    return bits.flatten(1, 2)
