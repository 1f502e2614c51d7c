"""The poster's voxel-space AO (Penmatsa, Nichols, Wyman): AO from occupancy
counts in the screen-space voxel buffer.

For a pixel p in depth bin b_p, sample the box of ``P x P`` pixels and ``D``
bins centred on its voxel (default 7 x 7 x 33) and estimate the occluded
fraction of the AO integral by the fraction of sampled voxels that are set::

    A(p) = 1 - (set voxels in the box, p's own excluded) / (voxels sampled)

The poster voxelizes the scene solidly (Eisemann and Decoret 2008); from a
depth map everything behind each visible surface is taken as filled, which
gives the look the poster describes: open surfaces a medium grey (half the
box is solid), edges lighter.

Neighbours outside the image are not sampled. Along depth the box always has
D bins: bins in front of bin 0 are empty (nothing lies nearer than the range
starts) and bins past the last repeat the column's last bin (a column solid to
the far end stays solid). Set voxels are counted per neighbour by ANDing its
packed words with the mask of bins ``b_p - D//2 .. b_p + D//2`` and summing a
popcount table over the result. Only foreground pixels are computed.
"""
from __future__ import annotations

import math

import torch

from .. import kernels
from ..checks import check_depth, check_voxels, check_window, per_image
from .presets import PosterPreset, configure
from ..voxel import bin_range_masks, depth_bins, fit_depth_range, pack_bins, popcount, thickness_bins

__all__ = ["poster_ao", "box_counts", "box_counts_torch"]


def box_counts(voxels: torch.Tensor, bins_idx: torch.Tensor, window=(7, 33)):
    """Set and sampled voxel counts in each foreground pixel's box.

    The fused kernel where one serves the device (integer counts: bitwise
    the same), else :func:`box_counts_torch`.

    Args:
        voxels: (B, NW, H, W) int32 packed voxels.
        bins_idx: (B, 1, H, W) int64 bin of each pixel's own voxel, -1 = none.
        window: (pixels, bins) box size, both odd.

    Returns:
        ``(set, sampled)``: (B, 1, H, W) int64 counts, the pixel's own voxel
        excluded from both; 0 where ``bins_idx`` is -1.
    """
    window = check_window(window)
    return kernels.box_counts(voxels, bins_idx, window)  # the fused kernel where one serves, else box_counts_torch


def box_counts_torch(voxels: torch.Tensor, bins_idx: torch.Tensor, window=(7, 33)):
    """The readable torch spec of :func:`box_counts` (same arguments and
    result) and its kernel's oracle: tensors over foreground pixels, a Python
    loop over the P x P neighbours."""
    P, D = check_window(window)
    B, NW, H, W = voxels.shape
    bins = NW * 32
    fg = (bins_idx[:, 0] >= 0).reshape(-1)  # (B*H*W,)
    idx = fg.nonzero().squeeze(1)  # flat indices of foreground pixels
    set_n = torch.zeros(B * H * W, dtype=torch.int64, device=voxels.device)
    sampled = torch.zeros_like(set_n)
    if idx.numel():
        b_img, rem = idx // (H * W), idx % (H * W)
        i, j = rem // W, rem % W
        k = bins_idx.reshape(-1)[idx]
        lo, hi = k - D // 2, k + D // 2
        # Only the words the depth window touches: at most (D - 2) // 32 + 2.
        nt = min(NW, (D - 2) // 32 + 2)
        w_first = lo.clamp(min=0) // 32
        w_last = hi.clamp(max=bins - 1) // 32
        w = w_first[:, None] + torch.arange(nt, device=idx.device)  # (N, nt)
        touched = w <= w_last[:, None]
        w = w.clamp(max=NW - 1)
        masks = bin_range_masks(lo, hi, bins).gather(1, w)
        masks = torch.where(touched, masks, torch.zeros_like(masks))  # a clamped repeat counts nothing
        # Pixel-major words plus one all-empty row for neighbours off the image.
        table = torch.cat([voxels.permute(0, 2, 3, 1).reshape(-1),
                           torch.zeros(NW, dtype=torch.int32, device=voxels.device)])
        empty_row = B * H * W
        acc = torch.zeros(idx.numel(), dtype=torch.int32, device=voxels.device)
        past_far = torch.clamp(hi - (bins - 1), min=0).to(torch.int32)
        any_past_far = bool((past_far > 0).any())
        r = P // 2
        for dy in range(-r, r + 1):
            ii = i + dy
            for dx in range(-r, r + 1):
                jj = j + dx
                inside = (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W)
                row = torch.where(inside, b_img * H * W + ii * W + jj, torch.full_like(idx, empty_row)) * NW
                acc += popcount(table[row[:, None] + w] & masks).sum(1, dtype=torch.int32)
                if any_past_far:  # bins past the last repeat the column's last bin
                    acc += past_far * ((table[row + NW - 1] >> 31) & 1)
        rows = (torch.clamp(i + r, max=H - 1) - torch.clamp(i - r, min=0) + 1)
        cols = (torch.clamp(j + r, max=W - 1) - torch.clamp(j - r, min=0) + 1)
        set_n[idx] = acc.long() - 1  # the pixel's own voxel is always set
        sampled[idx] = rows * cols * D - 1
    return set_n.view(B, 1, H, W), sampled.view(B, 1, H, W)


def poster_ao(depth: torch.Tensor, *, near=None, far=None, voxels: torch.Tensor | None = None, preset="poster",
              **overrides) -> torch.Tensor:
    r"""The poster's box count: unoriented VSAO of a batch of depth maps (no
    radius, normals or intrinsics: the box is fixed in pixels and bins).

    Args:
        depth: (B, 1, H, W) view-space linear depth; <= 0, NaN, inf = background.
        near, far: the voxel range (numbers or (B,)); default each image's
            foreground min and max. The camera's znear/zfar give the poster's
            grid literally.
        voxels: (B, NW, H, W) int32 voxels made elsewhere (then ``near`` and
            ``far`` must be the ones they were made with).
        preset: ``"poster"`` or a :class:`~vsao_torch.methods.presets.PosterPreset`.
        **overrides: the preset's settings by name: ``bins`` (per pixel, a
            multiple of 32; 128), ``window`` ((pixels, bins), both odd;
            (7, 33)), ``thickness`` (scene units filled behind each visible
            surface; ``math.inf``: solid, as the poster).

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``; background 1.

    Shape:
        depth (B, 1, H, W) -> (B, 1, H, W).

    Math:
        :math:`A(p) = 1 - N_{set}(p) / N_{sampled}(p)` over the box around p's
        voxel, p's own voxel excluded (7 x 7 x 33: 1616 samples). Counts are
        exact integers: the output is piecewise constant, with no useful gradient.
    """
    cfg = configure(preset, overrides, PosterPreset)
    bins, window, thickness = cfg.bins, tuple(cfg.window), float(cfg.thickness)
    check_depth(depth)
    if voxels is not None:
        bins = check_voxels(voxels, depth, near, far)
    if near is None or far is None:
        fit_near, fit_far = fit_depth_range(depth)
        near = fit_near if near is None else near
        far = fit_far if far is None else far
        # Widen a degenerate range (one depth everywhere) so the bins exist.
        far = torch.as_tensor(far, dtype=torch.float64, device=depth.device)
        near = torch.as_tensor(near, dtype=torch.float64, device=depth.device)
        far = torch.where(far > near, far, near * (1 + 1e-6) + 1e-12)
    k = depth_bins(depth, near, far, bins)
    if voxels is None:
        B = depth.shape[0]
        t_bins = None if math.isinf(thickness) else thickness_bins(
            thickness, per_image(near, B, depth.device, "near"), per_image(far, B, depth.device, "far"), bins)
        voxels = pack_bins(k, bins, t_bins)
    else:  # a caller's voxels need not hold each pixel's own bin, which the count assumes set
        voxels = voxels | pack_bins(k, bins, 1)
    set_n, sampled = box_counts(voxels, k, window)
    del voxels
    # 1 - set / sampled in float64, in place (the counts are 16 bytes per pixel already)
    ao = set_n.double().div_(sampled.clamp_(min=1)).neg_().add_(1).masked_fill_(k < 0, 1)
    return ao.to(depth.dtype)
