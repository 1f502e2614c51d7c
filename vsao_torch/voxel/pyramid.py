"""OR-reduced column pyramids of the packed voxels (the poster's
multiresolution future work): level ``l`` has cells of ``2^l x 2^l`` pixels,
cell (I, J) covering rows ``[I 2^l, (I + 1) 2^l)`` and columns
``[J 2^l, (J + 1) 2^l)``, and its words are the bitwise OR of its pixels'
words, bin for bin. A cell is occupied in a bin if any of its pixels is, so a
test against a coarse cell can only find more than the same test against its
pixels (conservative: it may over-occlude, never under-occlude). Cells past
the image's right or bottom edge hold zeros there (nothing lies off the
image), so level ``l`` is ``ceil(H / 2^l) x ceil(W / 2^l)``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["pyramid_levels", "build_pyramid", "flatten_pyramid"]


def pyramid_levels(H: int, W: int) -> int:
    """The coarsest useful level of an H x W image: the first whose one cell
    covers the whole image, ``ceil(log2(max(H, W)))`` (0 for one pixel)."""
    return max(int(max(H, W)) - 1, 0).bit_length()


def build_pyramid(voxels: torch.Tensor, max_level: int | None = None) -> list[torch.Tensor]:
    """Levels 0 .. ``max_level`` of the column pyramid, each the OR of 2 x 2
    cells of the one below (which is the OR of its pixels: OR is associative).

    Args:
        voxels: (B, NW, H, W) int32 packed voxels (level 0, returned as is).
        max_level: the coarsest level; default :func:`pyramid_levels`.

    Returns:
        A list of ``max_level + 1`` int32 tensors, level l of shape
        (B, NW, ceil(H / 2^l), ceil(W / 2^l)).
    """
    if not isinstance(voxels, torch.Tensor) or voxels.dtype != torch.int32 or voxels.dim() != 4:
        got = f"{voxels.dtype} {tuple(voxels.shape)}" if isinstance(voxels, torch.Tensor) else type(voxels).__name__
        raise ValueError(f"`voxels` must be int32 (B, NW, H, W), got {got}")
    H, W = voxels.shape[-2:]
    if max_level is None:
        max_level = pyramid_levels(H, W)
    elif not isinstance(max_level, int) or isinstance(max_level, bool) or max_level < 0:
        raise ValueError(f"`max_level` must be a non-negative integer (0: level 0 only), got {max_level!r}")
    levels = [voxels]
    for _ in range(max_level):
        x = levels[-1]
        # Zeros pad an odd edge: the missing pixels are off the image, empty.
        x = F.pad(x, (0, x.shape[-1] % 2, 0, x.shape[-2] % 2))
        levels.append(x[..., 0::2, 0::2] | x[..., 0::2, 1::2] | x[..., 1::2, 0::2] | x[..., 1::2, 1::2])
    return levels


def flatten_pyramid(levels: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """All levels in one gather table, for a traversal that reads any level.

    Args:
        levels: from :func:`build_pyramid`.

    Returns:
        ``(table, offsets)``: ``table`` int32 of (rows + 1) * NW words, row
        ``offsets[l] + b Hl Wl + I Wl + J`` holding cell (I, J) of image b at
        level l (its NW words contiguous), and a last all-zero row;
        ``offsets`` int64 (L + 2,), the first row of each level and, last,
        the zero row's index.
    """
    NW = levels[0].shape[1]
    rows = [lv.permute(0, 2, 3, 1).reshape(-1) for lv in levels]
    sizes = torch.tensor([0] + [r.numel() // NW for r in rows], dtype=torch.int64)
    offsets = sizes.cumsum(0).to(levels[0].device)
    table = torch.cat(rows + [torch.zeros(NW, dtype=torch.int32, device=levels[0].device)])
    return table, offsets
