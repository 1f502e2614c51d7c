"""Every surface layer of a mesh in the screen-space voxels: :func:`voxelize_mesh`
rasterizes the triangles once per view (the fused kernel,
:func:`vsao_torch.kernels.voxelize_mesh`); :func:`voxelize_mesh_embree`, the
same found with Embree by re-tracing past each hit, is its slow, readable oracle."""
from __future__ import annotations

import numpy as np
import torch

from ..camera import Camera, world_rays
from ..checks import check_bins, check_count, per_image
from ..embree import EmbreeScene
from .pack import bin_range_masks, renamed_thickness

__all__ = ["voxelize_mesh", "voxelize_mesh_embree"]


def voxelize_mesh(mesh, cameras, near, far, bins: int = 128, solid: bool = False, thickness_bins: int = 1,
                  **deprecated) -> torch.Tensor:
    """Multi-layer voxelization of a mesh: every surface crossing along each
    pixel's ray sets its bin (what the poster's single-pass GPU voxelization
    does), by rasterizing the triangles once per view (Eisemann and Decoret's
    single pass; :func:`vsao_torch.kernels.voxelize_mesh`, bitwise
    :func:`voxelize_mesh_embree` on the cases tested).

    Args:
        mesh: a path, trimesh mesh/scene, or :class:`~vsao_torch.embree.EmbreeScene`.
        cameras: a :class:`~vsao_torch.camera.Camera` or a list (one size).
        near, far: the voxel range (numbers or one per camera; CUDA tensors
            voxelize on the GPU).
        bins: a multiple of 32.
        solid: also fill the bins from each entry crossing (a face turned to
            the camera) to the next exit behind it, as Eisemann and Decoret's
            solid voxelization fills interiors; needs outward normals. Open
            surfaces, with no exit behind them, keep ``thickness_bins``.
        thickness_bins: bins set from each crossing away from the camera: 1
            marks the crossing only; more gives thin surfaces a depth that
            stepped rays cannot skip.

    Returns:
        (B, bins // 32, H, W) int32 voxels (bin 0 nearest the camera).
    """
    thickness_bins = renamed_thickness(thickness_bins, deprecated, 1)
    check_bins(bins)
    check_count(thickness_bins, "thickness_bins")
    from .. import kernels  # the kernels import the voxel layer's oracles

    return kernels.voxelize_mesh(mesh, cameras, near, far, bins, solid=solid, thickness_bins=thickness_bins)


def voxelize_mesh_embree(mesh, cameras, near, far, bins: int = 128, solid: bool = False, max_layers: int = 32,
                         thickness_bins: int = 1):
    """:func:`voxelize_mesh` found with Embree by re-tracing past each hit:
    the rasterizing kernel's oracle (arguments as there).

    Args:
        mesh: a path, trimesh mesh/scene, or :class:`~vsao_torch.embree.EmbreeScene`.
        cameras: a :class:`~vsao_torch.camera.Camera` or a list (one size).
        near, far: the voxel range (numbers or one per camera).
        bins: a multiple of 32.
        solid: also fill the bins from each entry crossing (a face turned to
            the camera) to the next exit behind it, as Eisemann and Decoret's
            solid voxelization fills interiors; needs outward normals. Open
            surfaces, with no exit behind them, keep ``thickness``.
        max_layers: crossings followed per ray.
        thickness_bins: bins set from each crossing away from the camera.

    Returns:
        (B, bins // 32, H, W) int32 voxels (bin 0 nearest the camera).
    """
    check_bins(bins)
    check_count(thickness_bins, "thickness_bins")
    scene = EmbreeScene.of(mesh)
    cams = [cameras] if isinstance(cameras, Camera) else list(cameras)
    B = len(cams)
    near_t = per_image(near, B, "cpu", "near")
    far_t = per_image(far, B, "cpu", "far")
    out = []
    for b, cam in enumerate(cams):
        H, W = cam.height, cam.width
        o, d = world_rays(cam)  # ray parameter t is view depth
        step = 1e-6 * scene.scale
        t_prev = np.zeros(len(d))
        alive = np.ones(len(d), bool)
        hits, enters = [], []
        for _ in range(max_layers):
            ids = np.flatnonzero(alive)
            if not len(ids):
                break
            t, ng = scene.intersect(o + (t_prev[ids] + step)[:, None] * d[ids], d[ids])
            ok = np.isfinite(t)
            t_abs = np.full(len(d), np.nan)
            t_abs[ids[ok]] = t_prev[ids[ok]] + step + t[ok]
            enter = np.zeros(len(d), bool)
            enter[ids[ok]] = np.einsum("ij,ij->i", ng[ok], d[ids[ok]]) < 0  # faces the camera: the ray enters
            hits.append(t_abs)
            enters.append(enter)
            t_prev[ids[ok]] = t_abs[ids[ok]]
            alive[ids[~ok]] = False
        z = torch.from_numpy(np.stack(hits) if hits else np.full((1, len(d)), np.nan))  # (L, H*W)
        entry = torch.from_numpy(np.stack(enters) if enters else np.zeros((1, len(d)), bool))
        k = torch.floor((z - near_t[b]) / (far_t[b] - near_t[b]) * bins)
        hit = torch.isfinite(z)
        kk = torch.where(hit, k, torch.full_like(k, -1)).long()
        hi = kk + thickness_bins - 1
        if solid:
            # From each entry to the next exit behind it (outward normals);
            # an entry with no exit behind it (an open surface) keeps `thickness_bins`.
            next_exit = torch.full_like(kk[0], -1)
            for layer in range(kk.shape[0] - 1, -1, -1):
                is_exit = hit[layer] & ~entry[layer]
                hi[layer] = torch.where(entry[layer] & (next_exit >= 0), next_exit, hi[layer])
                hi[layer] = torch.where(is_exit, kk[layer], hi[layer])
                next_exit = torch.where(is_exit, kk[layer], next_exit)
        lo = torch.where(hit, kk.clamp(min=0), torch.ones_like(kk))
        hi = torch.where(hit & (hi >= 0), hi, torch.zeros_like(hi))  # empty for misses
        masks = bin_range_masks(lo, hi, bins)
        words = masks[0]
        for m in masks[1:]:
            words = words | m
        out.append(words.T.reshape(bins // 32, H, W))
    return torch.stack(out)
