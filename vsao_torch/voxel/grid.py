"""The voxel grid a scene needs: the depth range it spans and the bins that
cut it. A pixel owns ``bins`` equal depth bins over ``[near, far]``; bin 0 is
nearest the camera."""
from __future__ import annotations

import math

import torch

from ..checks import check_bins, check_depth, foreground, per_image

__all__ = ["fit_depth_range", "fit_voxel_range", "depth_bins", "bins_for_span", "thickness_bins", "MAX_BINS"]

#: Bins per pixel at most: 32 words, 4 KiB per pixel column. Past it bins
#: get coarser than R / bins_per_radius instead of memory growing further.
MAX_BINS = 1024


def fit_depth_range(depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-image (near, far) = min and max of the foreground depths, shape (B,).
    Images without foreground get (1, 2), an arbitrary valid range."""
    check_depth(depth)
    d = depth.detach().double()
    valid = foreground(d)
    inf = torch.tensor(float("inf"), dtype=d.dtype, device=d.device)
    near = torch.where(valid, d, inf).amin(dim=(1, 2, 3))
    far = torch.where(valid, d, -inf).amax(dim=(1, 2, 3))
    empty = ~valid.any(dim=3).any(dim=2).any(dim=1)
    near = torch.where(empty, torch.ones_like(near), near)
    far = torch.where(empty, 2 * torch.ones_like(far), far)
    return near, far


def fit_voxel_range(depth: torch.Tensor, radius: float, bins_per_radius: float, max_bins: int = MAX_BINS):
    """Voxel range and bin count that model only what the image needs.

    The range spans the foreground depths (0.1 % and 99.9 % quantiles, so a
    few stray pixels do not stretch it) widened by ``radius`` on both sides,
    since rays reach that far. Bins are ``radius / bins_per_radius`` deep,
    rounded up to a multiple of 32 and capped at ``max_bins`` (then coarser).
    Returns (near (B,), far (B,), bins).
    """
    z = depth.detach().double().flatten(1)
    valid = foreground(z)
    near, far = [], []
    for row, ok in zip(z, valid):
        fg = row[ok]
        if fg.numel() == 0:
            near.append(1.0)
            far.append(2.0)
            continue
        q = torch.quantile(fg, torch.tensor([0.001, 0.999], dtype=fg.dtype, device=fg.device)) if fg.numel() > 1 \
            else fg.repeat(2)
        near.append(max(float(q[0]) - radius, float(q[0]) * 1e-3))
        far.append(float(q[1]) + radius)
    near_t = torch.tensor(near, dtype=torch.float64, device=depth.device)
    far_t = torch.tensor(far, dtype=torch.float64, device=depth.device)
    return near_t, far_t, bins_for_span(float((far_t - near_t).max()), radius, bins_per_radius, max_bins)


def bins_for_span(span: float, radius: float, bins_per_radius: float, max_bins: int = MAX_BINS) -> int:
    """Bins of depth radius / bins_per_radius over ``span``: a multiple of 32 in [32, max_bins]."""
    need = math.ceil(span / (radius / bins_per_radius))
    return int(min(max_bins, max(32, -(-need // 32) * 32)))


def thickness_bins(thickness: float, near, far, bins: int) -> int:
    """A thickness in scene units as a whole number of bins (at least one) of the finest image's grid."""
    return max(1, math.ceil(float(thickness) / float(((far - near) / bins).min())))


def depth_bins(depth: torch.Tensor, near, far, bins: int = 128) -> torch.Tensor:
    """Bin index of every pixel: ``k = floor((z - near) / (far - near) * bins)``,
    with ``z = far`` in the last bin. -1 for background and for depths outside
    ``[near, far]`` (they are not voxelized). Returns (B, 1, H, W) int64."""
    check_depth(depth)
    check_bins(bins)
    B = depth.shape[0]
    near = per_image(near, B, depth.device, "near").view(B, 1, 1, 1)
    far = per_image(far, B, depth.device, "far").view(B, 1, 1, 1)
    if (far <= near).any():
        raise ValueError(f"expected `near` < `far` for every image, got near={near.flatten().tolist()}, "
                         f"far={far.flatten().tolist()}")
    z = depth.double()
    outside = ~(foreground(z) & (z >= near) & (z <= far))
    # In place after the first op: one float64 buffer, not four (memory per pixel).
    k = (z - near).div_(far - near).mul_(bins).floor_().clamp_(0, bins - 1)
    del z
    return k.masked_fill_(outside, -1).long()
