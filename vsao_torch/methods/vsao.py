r"""Oriented, world-scaled voxel-space AO: the AO integral of the conventions
estimated by marching cosine-distributed rays through the packed voxels, and
:func:`voxel_ao`, the entry point for every VSAO preset (the poster's box
count included).

For a world-space radius R, per foreground pixel, M directions are drawn
cosine-distributed about the normal (a Fibonacci disk lifted to the
hemisphere, rotated per pixel in a 4x4 ordered pattern), so that

    A_R(x) = (1/pi) integral (1 - V_R(x, w)) (w . n) dw  ~=  (1/M) sum_m (1 - V_m)

(the pdf (w . n) / pi cancels the cosine, so each direction weighs 1/M).
Each ray starts just above the surface (one bin plus the surface's slope
across a pixel, so an open plane never sees itself) and is cut into S steps
up to R; each step projects to a pixel column and covers a bin range there,
and the ray is blocked when ``popcount(column words & range mask) > 0``.
"""
from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

from .. import kernels
from ..checks import (check_bins, check_count, check_depth, check_K, check_normals, check_radius, check_thickness,
                      check_voxels, per_image)
from ..geometry import project
from ..voxel import bin_range_masks, bins_for_span, depth_bins, fit_voxel_range, pack_bins, popcount, thickness_bins
from .poster import poster_ao
from .presets import OrientedPreset, PosterPreset, get_preset
from .screen import cosine_directions, edge_aware_blur, finish, pixel_noise, prepare, run_per_pixel

__all__ = ["voxel_ao", "oriented_ao", "march_voxels", "march_voxels_torch", "mesh_voxel_ao", "VoxelAO"]

#: Bins one step tests at most: 64 bins span at most 3 words.
STEP_SPAN = 64


def voxel_ao(depth: torch.Tensor, normals: torch.Tensor | None = None, K: torch.Tensor | None = None, *,
             radius: float | None = None, preset: str = "poster", near=None, far=None, bins: int | None = None,
             window=None, thickness: float | None = None, voxels: torch.Tensor | None = None,
             directions: int | None = None, steps: int | None = None, blur: bool | None = None) -> torch.Tensor:
    r"""Voxel-space ambient occlusion of a batch of depth maps.

    Args:
        depth: (B, 1, H, W) view-space linear depth; <= 0, NaN, inf = background.
        normals: (B, 3, H, W) view-space normals. The oriented presets need
            them (estimated from depth with kornia when None); ``poster``
            ignores them.
        K: (3, 3) or (B, 3, 3) intrinsics; needed by the oriented presets.
        radius: AO radius R in scene units; needed by the oriented presets
            (``poster``'s box is fixed in pixels and bins).
        preset: a name in :data:`~vsao_torch.methods.presets.PRESETS`.
        near, far: the voxel range (numbers or (B,) tensors). Default for
            ``poster``: each image's foreground min and max; for the
            oriented presets: :func:`~vsao_torch.voxel.grid.fit_voxel_range`.
            Pass the camera's znear/zfar for the poster's grid literally.
        bins: depth bins per pixel, a multiple of 32 (default: the preset's,
            or for oriented presets from R and the range).
        window: ``poster`` only: (pixels, bins) box size, both odd.
        thickness: filled behind each visible surface of depth-only input,
            in scene units (``math.inf``: solid to the far end). Default: the
            preset's (solid for ``poster``, 0.5 R for the oriented ones).
        voxels: (B, NW, H, W) int32 voxels made elsewhere, e.g. by
            :func:`~vsao_torch.voxel.mesh.voxelize_mesh` (all layers of a
            mesh); then ``near`` and ``far`` must be the ones they were made with.
        directions, steps: oriented presets: override the ray count and steps per ray.
        blur: oriented presets: override the edge-aware blur (False shows the
            raw rotated-pattern estimate).

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``; background 1.

    Shape:
        depth (B, 1, H, W), normals (B, 3, H, W), K (3, 3) or (B, 3, 3) -> (B, 1, H, W).

    Math:
        ``poster``: :math:`A(p) = 1 - N_{set}(p) / N_{sampled}(p)` over the
        7 x 7 x 33 box around p's voxel (:func:`~vsao_torch.methods.poster.poster_ao`).

        Oriented presets: :math:`A \approx \frac{1}{M}\sum_m (1 - V_m)` with M
        cosine-distributed rays marched through the voxels
        (:func:`oriented_ao`). Counts are integers, so there is no useful gradient.
    """
    cfg = get_preset(preset)
    check_depth(depth)
    if normals is not None:
        check_normals(normals, depth)
    if K is not None:
        K = check_K(K, depth)
    if isinstance(cfg, PosterPreset):
        for name, v in (("directions", directions), ("steps", steps), ("blur", blur)):
            if v is not None:
                raise ValueError(f"`{name}` is a setting of the oriented presets, not of preset 'poster'")
        return poster_ao(depth, near=near, far=far, bins=cfg.bins if bins is None else bins,
                         window=cfg.window if window is None else window,
                         thickness=cfg.thickness if thickness is None else thickness, voxels=voxels)
    if window is not None:
        raise ValueError(f"`window` is a setting of preset 'poster', not of preset {preset!r}")
    changes = {k: v for k, v in (("directions", directions), ("steps", steps)) if v is not None}
    if blur is not None:
        changes["blur"] = bool(blur)
    return oriented_ao(depth, normals, K, radius=radius, config=dataclasses.replace(cfg, **changes), near=near,
                       far=far, bins=bins, thickness=thickness, voxels=voxels, who=f"preset {preset!r}")


def oriented_ao(depth, normals, K, *, radius, config: OrientedPreset, near=None, far=None, bins=None,
                thickness=None, voxels=None, who: str = "oriented_ao") -> torch.Tensor:
    """Oriented VSAO with an explicit :class:`~vsao_torch.methods.presets.OrientedPreset`
    (the arguments as :func:`voxel_ao`'s). Voxels are made from ``depth``
    unless given; the range is fitted per image unless given."""
    normals, K, radius = prepare(depth, normals, K, radius, who)
    if radius == 0:  # nothing lies within distance 0
        return torch.ones_like(depth)
    check_count(config.directions, "directions")
    check_count(config.steps, "steps")
    if thickness is not None:
        check_thickness(thickness)
    B = depth.shape[0]
    if voxels is None and near is None and far is None and B > 1:
        # Each image gets its own fitted range and bin count, so that a batch
        # gives exactly what its images give one by one.
        return torch.cat([oriented_ao(depth[b:b + 1], normals[b:b + 1], K[b:b + 1], radius=radius, config=config,
                                      bins=bins, thickness=thickness, who=who) for b in range(B)])
    if voxels is not None:
        if near is None or far is None:
            raise ValueError("`voxels` given: pass the `near` and `far` they were made with")
        bins = check_voxels(voxels, depth)
    elif near is None or far is None:
        fit_near, fit_far, fit_bins = fit_voxel_range(depth, radius, config.bins_per_radius)
        near = fit_near if near is None else near
        far = fit_far if far is None else far
        bins = fit_bins if bins is None else bins
    elif bins is None:
        span = float(torch.as_tensor(far, dtype=torch.float64).max() - torch.as_tensor(near, dtype=torch.float64).min())
        bins = bins_for_span(span, radius, config.bins_per_radius)
    check_bins(bins)
    near_t = per_image(near, B, depth.device, "near")
    far_t = per_image(far, B, depth.device, "far")
    if voxels is None:
        k = depth_bins(depth, near_t, far_t, bins)
        th = radius * config.thickness_per_radius if thickness is None else thickness
        voxels = pack_bins(k, bins, None if math.isinf(th) else thickness_bins(th, near_t, far_t, bins))
    ao = march_voxels(voxels, near_t, far_t, depth, normals, K, radius, config.directions, config.steps)
    if config.blur:
        ao = edge_aware_blur(ao, depth, normals, radius)
    return finish(ao, depth)


def march_voxels(voxels, near, far, depth, normals, K, radius, directions, steps):
    """Visible fraction of ``directions`` rays per foreground pixel, marched in
    ``steps`` through the packed voxels (near, far: (B,) float64; K (B, 3, 3)).
    Returns (B, 1, H, W) float64, NaN on background. The fused kernel where
    one serves the device (bitwise the same), else :func:`march_voxels_torch`."""
    if kernels.available(depth.device):
        return kernels.march(voxels, near, far, depth, normals, K, radius, directions, steps)
    return march_voxels_torch(voxels, near, far, depth, normals, K, radius, directions, steps)


def march_voxels_torch(voxels, near, far, depth, normals, K, radius, directions, steps):
    """The readable torch spec of the march and the kernels' oracle: a Python
    loop over directions, tensors over pixels x steps (arguments as
    :func:`march_voxels`)."""
    B, NW, H, W = voxels.shape
    bins = NW * 32
    dev = depth.device
    table = torch.cat([voxels.permute(0, 2, 3, 1).reshape(-1), torch.zeros(NW, dtype=torch.int32, device=dev)])
    empty = B * H * W  # the all-zero row: off the image, or behind the camera
    word_off = torch.arange(3, device=dev)

    def per_chunk(idx, f):
        near_b, bin_size = near[f.b], ((far - near) / bins)[f.b]
        # Start the rays above the surface, far enough that no point on them is
        # in the bin of the surface under it, as a pixel column stores it (at the
        # pixel centre, up to half a pixel diagonal away). A lift h along n puts a
        # point h * rz / (n . r) >= h * rz in depth in front of the surface on its
        # own pixel ray (r: unit ray, rz = depth / distance); across 0.71 pixel a
        # plane's depth moves by 0.71 * (depth / fx) * |n_xy| / n_z.
        n_z = f.n[:, 2].abs().clamp(min=0.05)
        slope = (1 - f.n[:, 2] ** 2).clamp(min=0).sqrt() / n_z
        # The slope part is capped at R / 4 (grazing views); the bin part never
        # is: where the bin cap makes bins deeper than R, a ray must still
        # leave its own bin, and then sees nothing nearer than a bin.
        rz = f.z / f.x.norm(dim=1)
        bin_lift = 1.05 * bin_size / rz
        eps = torch.maximum((bin_lift + 0.71 * (f.z / f.fx) * slope / rz).clamp(max=0.25 * radius), bin_lift)
        o = f.x + eps[:, None] * f.n
        rot, jitter = pixel_noise(f.i, f.j)
        dirs = cosine_directions(directions, 2 * math.pi * rot, f.n)
        ts = radius * (torch.arange(steps, device=dev, dtype=torch.float64)[None] + jitter[:, None]) / steps  # (N, S)
        visible = torch.zeros(idx.numel(), dtype=torch.float64, device=dev)
        for m in range(directions):
            q = o[:, None, :] + ts[..., None] * dirs[:, m, None, :]  # (N, S, 3)
            u, v, qz, in_front = project(q, f.fx, f.fy, f.cx, f.cy, f.z)
            jj, ii = torch.floor(u), torch.floor(v)
            inside = in_front & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W)
            bq = torch.floor((qz - near_b[:, None]) / bin_size[:, None])
            # A step covers the depths from halfway back to the previous point
            # (the ray origin for the first) to this point, in this point's column.
            prev_z = torch.cat([-o[:, 2:3], qz[:, :-1]], 1)
            b_half = torch.floor((0.5 * (prev_z + qz) - near_b[:, None]) / bin_size[:, None])
            lo = torch.minimum(b_half, bq)
            hi = torch.maximum(b_half, bq)
            lo = torch.maximum(lo, hi - (STEP_SPAN - 1)).clamp(min=0)
            inside = inside & (hi >= 0) & (lo <= bins - 1)
            lo, hi = lo.long(), hi.long().clamp(max=bins - 1)
            row = torch.where(inside, f.b[:, None] * (H * W) + ii.long().clamp(0, H - 1) * W
                              + jj.long().clamp(0, W - 1), torch.full_like(lo, empty))
            words = (lo // 32)[..., None] + word_off
            masks = bin_range_masks(lo, hi, bins, words.clamp(max=NW - 1))
            masks = torch.where(words <= NW - 1, masks, torch.zeros_like(masks))
            hit = (popcount(table[row[..., None] * NW + words.clamp(max=NW - 1)] & masks).sum(-1) > 0) & inside
            visible += (~hit.any(1)).double()
        return visible / directions

    return run_per_pixel(depth, normals, K, per_chunk)


def mesh_voxel_ao(mesh, cameras, depth, normals, K, radius: float, preset: str = "accurate") -> torch.Tensor:
    """:func:`voxel_ao` over every surface layer of a mesh: the range fitted
    to ``depth``, :func:`~vsao_torch.voxel.mesh.voxelize_mesh` with interiors
    filled from entry to exit and the preset's thickness behind open surfaces
    (as depth-only input gets behind its visible one), then the preset.

    Args:
        mesh: a path, trimesh mesh/scene or EmbreeScene; cameras: the views of
            ``depth`` (B of them); depth, normals, K: their G-buffer.
        radius: AO radius R in scene units; preset: an oriented preset.
    """
    cfg = get_preset(preset, OrientedPreset)
    radius = check_radius(radius, "mesh_voxel_ao")
    if radius == 0:
        return voxel_ao(depth, normals, K, radius=0.0, preset=preset)
    near, far, bins = fit_voxel_range(depth, radius, cfg.bins_per_radius)
    t_bins = thickness_bins(cfg.thickness_per_radius * radius, near, far, bins)
    if kernels.BACKEND == "numba":  # rasterized once per view; the Embree voxelizer is its oracle
        vox = kernels.voxelize_mesh(mesh, cameras, near.cpu(), far.cpu(), bins, solid=True, thickness=t_bins)
    else:
        from ..voxel import voxelize_mesh  # Embree loads only when mesh layers are asked for

        vox = voxelize_mesh(mesh, cameras, near, far, bins, solid=True, thickness=t_bins)
    vox = vox.to(depth.device)
    return voxel_ao(depth, normals, K, radius=radius, preset=preset, voxels=vox, near=near, far=far)


class VoxelAO(nn.Module):
    """Module form of :func:`voxel_ao`; the keyword arguments are fixed at construction.

    Shape:
        depth (B, 1, H, W), normals (B, 3, H, W) or None, K (3, 3)/(B, 3, 3) or None
        -> (B, 1, H, W).
    """

    def __init__(self, preset: str = "poster", **kwargs):
        super().__init__()
        get_preset(preset)
        self.preset, self.kwargs = preset, kwargs

    def forward(self, depth, normals=None, K=None):
        return voxel_ao(depth, normals, K, preset=self.preset, **self.kwargs)

    def extra_repr(self):
        return f"preset={self.preset!r}" + "".join(f", {k}={v!r}" for k, v in self.kwargs.items())
