r"""Oriented, world-scaled voxel-space AO: the AO integral of the conventions
estimated by marching cosine-distributed rays through the packed voxels, and
:func:`voxel_ao`, the entry point for every VSAO preset (the poster's box
count included).

For a world-space radius R, per foreground pixel, M directions are drawn
cosine-distributed about the normal (a Fibonacci disk lifted to the
hemisphere, rotated per pixel in a 4x4 ordered pattern), so that ::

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
import warnings

import torch
from torch import nn

from .. import kernels
from ..checks import check_depth, check_K, check_normals, check_radius, check_voxels, per_image
from ..constants import STEP_SPAN  # bins one step tests at most (importable from here, as before)
from ..geometry import project
from ..voxel import bin_range_masks, depth_bins, depth_thickness, pack_bins, popcount, thickness_bins
from ..voxel.grid import resolve_grid
from .poster import poster_ao
from .presets import OrientedPreset, PosterPreset, configure, get_preset
from .pyramid import march_voxels_pyramid_torch
from .screen import ColumnRay, column_rays, cross_u, cross_v, edge_aware_blur, finish, half_back_depths, prepare, \
    pull_back_lift, ray_lift, run_per_pixel, sensor_inputs, step_rays, tone
from .soft import gradient_mode, soft_oriented_ao, straight_through

__all__ = ["voxel_ao", "oriented_ao", "march_voxels", "march_voxels_torch", "mesh_voxel_ao", "VoxelAO"]


def voxel_ao(depth: torch.Tensor, normals: torch.Tensor | None = None, K: torch.Tensor | None = None, *,
             radius: float | None = None, preset="balanced", near=None, far=None, voxels: torch.Tensor | None = None,
             differentiable: str | None = None, **overrides) -> torch.Tensor:
    r"""Oriented voxel-space ambient occlusion of a batch of depth maps.

    Args:
        depth: (B, 1, H, W) view-space linear depth; <= 0, NaN, inf = background.
        normals: (B, 3, H, W) view-space normals (estimated from depth with
            kornia when None).
        K: (3, 3) or (B, 3, 3) intrinsics.
        radius: AO radius R in scene units.
        preset: a name in :data:`~vsao_torch.methods.presets.PRESETS`
            (default ``"balanced"``) or an
            :class:`~vsao_torch.methods.presets.OrientedPreset`.
        near, far: the voxel range (numbers or (B,) tensors); default
            :func:`~vsao_torch.voxel.grid.fit_voxel_range` per image.
        voxels: (B, NW, H, W) int32 voxels made elsewhere, e.g. by
            :func:`~vsao_torch.voxel.mesh.voxelize_mesh` (all layers of a
            mesh); then ``near`` and ``far`` must be the ones they were made with.
        differentiable: None (no gradient: integer counts), ``"soft"`` (the
            soft march, :mod:`~vsao_torch.methods.soft`: a smooth forward with
            its exact gradient in ``depth``, ``normals`` and a tensor
            ``thickness``) or ``"straight_through"`` (this function's hard
            output bit for bit with the soft march's gradient). Given
            ``voxels`` are constants but for each column's visible run, which
            starts at that pixel's depth.
        **overrides: any setting of the preset, by its field name, e.g.
            ``directions``, ``steps``, ``blur=False`` (the raw rotated-pattern
            estimate), ``bins`` (depth bins per pixel, a multiple of 32),
            ``thickness`` (scene units behind each depth-only surface;
            ``math.inf``: solid), ``softness`` (the soft march's logistic
            width in units of R), ``traversal``.

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``; background 1.

    Shape:
        depth (B, 1, H, W), normals (B, 3, H, W), K (3, 3) or (B, 3, 3) -> (B, 1, H, W).

    Math:
        :math:`A \approx \frac{1}{M}\sum_m (1 - V_m)` with M cosine-distributed
        rays marched through the voxels (:func:`oriented_ao`). Counts are
        integers, so there is no useful gradient; ``differentiable`` relaxes
        each step's test to a logistic overlap of the step's depth interval
        with the column's voxel runs.

    The poster's box count is :func:`~vsao_torch.methods.poster.poster_ao`;
    ``preset="poster"`` here still runs it (deprecated: it takes no radius,
    normals or K).
    """
    mode = gradient_mode(differentiable, overrides)
    if isinstance(get_preset(preset), PosterPreset):
        return _poster_by_name(depth, radius, mode, near=near, far=far, voxels=voxels, **overrides)
    cfg = configure(preset, overrides, OrientedPreset)
    check_depth(depth)
    if normals is not None:
        check_normals(normals, depth)
    if K is not None:
        K = check_K(K, depth)
    who = f"preset {preset!r}" if isinstance(preset, str) else "voxel_ao"
    grid = dict(radius=radius, config=cfg, near=near, far=far, voxels=voxels, who=who)
    if mode is None:
        return oriented_ao(depth, normals, K, **grid)
    soft = soft_oriented_ao(depth, normals, K, **grid)
    if mode == "soft":
        return soft
    plain = None if normals is None else normals.detach()
    return straight_through(oriented_ao(depth.detach(), plain, K, **grid), soft)


def _poster_by_name(depth, radius, mode, **kwargs):
    """``voxel_ao(preset="poster")``: kept for scripts written before
    :func:`poster_ao` was public. The box is fixed in pixels and bins, so a
    radius would be ignored: warned, not refused, as such scripts pass one
    for every preset."""
    warnings.warn("voxel_ao(preset='poster') is deprecated: call poster_ao(depth, ...), the poster's box count",
                  DeprecationWarning, stacklevel=3)
    if radius is not None:
        warnings.warn(f"the poster's box count has no radius: radius={radius!r} is ignored (its box is "
                      "fixed in pixels and bins; an oriented preset such as 'balanced' takes R)", stacklevel=3)
    if mode is not None:
        raise ValueError("`differentiable` needs an oriented preset, got preset 'poster'")
    settings = {k: kwargs.pop(k) for k in list(kwargs) if k not in ("near", "far", "voxels")}
    configure("poster", settings)  # names the settings the box count has, if one is not
    return poster_ao(depth, **kwargs, **settings)


def by_bin_count(depth, bins_by_image, run):
    """``run(sel, n_bins)`` for the images ``sel`` of each bin count, put back in the batch's order.

    A batch gives exactly what its images give one by one, and an image's
    bin count changes its march (bin size, lift, thickness): so one march per
    bin count present (one in most batches), as the march takes one bin count
    per call. ``sel`` is a (k,) index tensor.
    """
    out = torch.empty_like(depth)
    for n_bins in sorted(set(bins_by_image)):
        sel = torch.tensor([b for b, n in enumerate(bins_by_image) if n == n_bins], device=depth.device)
        out[sel] = run(sel, n_bins)
    return out


def oriented_ao(depth, normals, K, *, radius, config: OrientedPreset, near=None, far=None, voxels=None,
                who: str = "oriented_ao") -> torch.Tensor:
    """Oriented VSAO with an explicit :class:`~vsao_torch.methods.presets.OrientedPreset`
    (the arguments as :func:`voxel_ao`'s; ``config.bins`` and
    ``config.thickness`` as its overrides). Voxels are made from ``depth``
    unless given; the range is fitted per image unless given."""
    normals, K, radius = prepare(depth, normals, K, radius, who)
    if radius == 0:  # nothing lies within distance 0
        return torch.ones_like(depth)
    B = depth.shape[0]
    if voxels is not None:
        bins = check_voxels(voxels, depth, near, far)
    else:
        near, far, per = resolve_grid(depth, radius, config.bins_per_radius, near, far, config.bins)
        if len(set(per)) > 1:  # each image's own fitted bin count: one march per count
            return by_bin_count(depth, per, lambda sel, n_bins: oriented_ao(
                depth[sel], normals[sel], K[sel], radius=radius, config=dataclasses.replace(config, bins=n_bins),
                near=near[sel], far=far[sel], who=who))
        bins = per[0]
    near_t = per_image(near, B, depth.device, "near")
    far_t = per_image(far, B, depth.device, "far")
    # sensor depth: averaged normals and origins lifted by the noise (both as given on rendered depth)
    origin, normals = sensor_inputs(depth, normals, radius, config.sensor_bias)
    if voxels is None:
        th = depth_thickness(depth, normals, K, radius, config.thickness_per_extent, float(config.depth_cap(radius)))
        # Each image's (or pixel's) thickness in its own bins (as one by one), in one pass.
        t = None if not torch.is_tensor(th) and math.isinf(th) else thickness_bins(th, near_t, far_t, bins, by_image=True)
        voxels = pack_bins(depth_bins(depth, near_t, far_t, bins), bins, t)  # the bin indices die here
    ao = march_voxels(voxels, near_t, far_t, origin, normals, K, radius, config.directions, config.steps,
                      config.traversal)
    del voxels  # dead: the blur's memory is then its own (a caller's voxels stay the caller's)
    if config.blur:
        ao = edge_aware_blur(ao, depth, normals, radius)
    return finish(tone(ao, config.occlusion_gain, config.exponent), depth)


def march_voxels(voxels, near, far, depth, normals, K, radius, directions, steps, traversal="steps"):
    """Visible fraction of ``directions`` rays per foreground pixel, marched in
    ``steps`` (or, ``traversal="dda"``, column by column) through the packed
    voxels (near, far: (B,) float64; K (B, 3, 3)). Returns (B, 1, H, W)
    float64, NaN on background. :func:`vsao_torch.kernels.march`: the fused kernel where one serves
    the device (bitwise the same on CPU; it builds the pyramid's levels), else :func:`march_voxels_torch`."""
    return kernels.march(voxels, near, far, depth, normals, K, radius, directions, steps, traversal)


def march_voxels_torch(voxels, near, far, depth, normals, K, radius, directions, steps, traversal="steps"):
    """The readable torch spec of the march and the kernels' oracle (arguments
    as :func:`march_voxels`). ``traversal="steps"``: a Python loop over
    directions, tensors over pixels x steps; ``"dda"``:
    :func:`march_voxels_dda_torch` (``steps`` unused)."""
    if traversal == "dda":
        return march_voxels_dda_torch(voxels, near, far, depth, normals, K, radius, directions)
    if traversal == "pyramid":
        return march_voxels_pyramid_torch(voxels, near, far, depth, normals, K, radius, directions)
    if traversal != "steps":
        raise ValueError(f"`traversal` must be 'steps', 'dda' or 'pyramid', got {traversal!r}")
    B, NW, H, W = voxels.shape
    bins = NW * 32
    dev = depth.device
    table = torch.cat([voxels.permute(0, 2, 3, 1).reshape(-1), torch.zeros(NW, dtype=torch.int32, device=dev)])
    empty = B * H * W  # the all-zero row: off the image, or behind the camera
    word_off = torch.arange(3, device=dev)

    def per_chunk(idx, f):
        near_b, bin_size = near[f.b], ((far - near) / bins)[f.b]
        lift = ray_lift(f, bin_size, radius, directions, steps)
        lift = pull_back_lift(f, lift, table, near_b, bin_size, H, W, NW)
        rays = step_rays(f, lift, radius, directions, steps)
        visible = torch.zeros(idx.numel(), dtype=torch.float64, device=dev)
        for m in range(directions):
            q = rays.origin[:, None, :] + rays.ts[..., None] * rays.dirs[:, m, None, :]  # (N, S, 3)
            u, v, qz, in_front = project(q, f.fx, f.fy, f.cx, f.cy, f.z)
            jj, ii = torch.floor(u), torch.floor(v)
            inside = in_front & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W)
            bq = torch.floor((qz - near_b[:, None]) / bin_size[:, None])
            # A step covers the depths from halfway back to the previous point
            # (the ray origin for the first) to this point, in this point's column.
            b_half = torch.floor((half_back_depths(rays.origin, qz) - near_b[:, None]) / bin_size[:, None])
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


def march_voxels_dda_torch(voxels, near, far, depth, normals, K, radius, directions):
    """The exact column traversal, readable torch spec and the kernel's oracle:
    each ray walks the pixel columns it crosses (a 2D DDA in screen space)
    up to distance R and is blocked where a set bin lies in the exact depth
    interval it spans in one of them. The rays of a chunk still going advance
    one column per iteration (arguments as :func:`march_voxels`; no steps, no
    jitter). They start at :func:`ray_lift` without its half-step term.

    Along a ray q(t) = o + t w the depth z0 - t w_z is linear in t, and the
    screen position moves monotonically in u and in v (u = fx x / z + cx
    has du/dt of the sign of w_x z0 + o_x w_z throughout). So a column is
    left where its next boundary u = U (or v = V) is crossed, at the t that
    solves fx x(t) = (U - cx) z(t), and the ray's depths in it are those at
    its entry and exit t: perspective-correct. A boundary is crossed only if
    the linear function fx x(t) - (U - cx) z(t) moves toward 0 (a boundary
    past the vanishing point never is). Rays stop at R, behind the camera
    (depth <= IN_FRONT x the pixel's), at a first hit, or leaving the image
    (a projected line never comes back), and after H + W + 8 columns at most.
    """
    B, NW, H, W = voxels.shape
    bins = NW * 32
    dev = depth.device
    table = torch.cat([voxels.permute(0, 2, 3, 1).reshape(-1), torch.zeros(NW, dtype=torch.int32, device=dev)])
    empty = B * H * W  # the all-zero row: off the image
    words = torch.arange(NW, device=dev)
    max_cells = H + W + 8  # a path is monotone in rows and columns: it crosses at most H + W of them
    inf = torch.tensor(math.inf, dtype=torch.float64, device=dev)

    def per_chunk(idx, f):
        N, M = idx.numel(), directions
        fixed, j, i, live = column_rays(f, near, far, bins, radius, directions, table, H, W)
        pos = torch.stack([torch.zeros_like(j), j, i], 1)  # where each ray is: t, column j, row i
        ray = torch.arange(N * M, device=dev)
        fixed, pos, ray = fixed[live], pos[live], ray[live]
        hit = torch.zeros(N * M, dtype=torch.bool, device=dev)
        for _ in range(max_cells):
            if ray.numel() == 0:
                break
            r = ColumnRay(*fixed.unbind(1))
            t, j, i = pos.unbind(1)
            # the t where the ray leaves the column through its next vertical / horizontal boundary
            t_u = cross_u(j + (r.su > 0).double(), r, inf)
            t_v = cross_v(i + (r.sv > 0).double(), r, inf)
            t_out = torch.maximum(torch.minimum(torch.minimum(t_u, t_v), r.t_end), t)
            # the bins of the depths at the column's entry and exit: the ray spans all between
            b_in = torch.floor((r.z0 - t * r.wz - r.near) / r.bin_size)
            b_out = torch.floor((r.z0 - t_out * r.wz - r.near) / r.bin_size)
            lo, hi = torch.minimum(b_in, b_out), torch.maximum(b_in, b_out)
            inside = (i >= 0) & (i < H) & (j >= 0) & (j < W) & (hi >= 0) & (lo <= bins - 1)
            row = torch.where(inside, (r.image * (H * W) + i.clamp(0, H - 1) * W + j.clamp(0, W - 1)).long(),
                              torch.full_like(ray, empty))
            masks = bin_range_masks(torch.where(inside, lo.clamp(min=0), torch.zeros_like(lo)).long(),
                                    torch.where(inside, hi, -torch.ones_like(hi)).long(), bins)  # (rays, NW)
            blocked = inside & ((table[row[:, None] * NW + words] & masks) != 0).any(1)
            hit[ray[blocked]] = True
            # into the next column (both at a corner)
            j = j + torch.where(t_u <= t_v, r.su, torch.zeros_like(r.su))
            i = i + torch.where(t_v <= t_u, r.sv, torch.zeros_like(r.sv))
            gone = ((j < 0) & (r.su <= 0)) | ((j >= W) & (r.su >= 0)) | ((i < 0) & (r.sv <= 0)) | ((i >= H) & (r.sv >= 0))
            keep = ~blocked & (t_out < r.t_end) & ~gone
            fixed, pos, ray = fixed[keep], torch.stack([t_out, j, i], 1)[keep], ray[keep]
        return (~hit).double().view(N, M).sum(1) / directions

    return run_per_pixel(depth, normals, K, per_chunk)


def mesh_voxel_ao(mesh, cameras, depth, normals, K, radius: float, preset="balanced", *,
                  differentiable: str | None = None, **overrides) -> torch.Tensor:
    """:func:`voxel_ao` over every surface layer of a mesh: the range fitted
    to ``depth``, :func:`~vsao_torch.voxel.mesh.voxelize_mesh` with interiors
    filled from entry to exit (on a mesh wound consistently: see
    :func:`_solid_fill`) and the preset's thickness behind open surfaces
    (as depth-only input gets behind its visible one), then the preset.

    Args:
        mesh: a path, trimesh mesh/scene or EmbreeScene; cameras: the views of
            ``depth`` (B of them); depth, normals, K: their G-buffer.
        radius: AO radius R in scene units; preset: an oriented preset
            (default ``"balanced"``) or its config.
        differentiable, **overrides: as :func:`voxel_ao`'s: the gradient
            reaches ``depth`` and ``normals``; the voxelization itself has none
            (the mesh is not an input).
    """
    differentiable = gradient_mode(differentiable, overrides)
    cfg = configure(preset, overrides, OrientedPreset)
    if "sensor_bias" not in overrides:
        # The G-buffer is the mesh's own render: no sensor noise to model, and the noise estimate reads a
        # mesh that fills the view with pixel-scale detail (a scan, an isolated bunny) as noise (issue 22).
        cfg = dataclasses.replace(cfg, sensor_bias=0)
    radius = check_radius(radius, "mesh_voxel_ao")
    if radius == 0:
        return voxel_ao(depth, normals, K, radius=0.0, preset=cfg, differentiable=differentiable)
    mesh, solid = _solid_fill(mesh)
    near, far, fit_bins = resolve_grid(depth, radius, cfg.bins_per_radius, bins=cfg.bins)
    if len(set(fit_bins)) > 1:  # each view as it is alone: see by_bin_count
        K = check_K(K, depth)
        return by_bin_count(depth, fit_bins, lambda sel, n: mesh_voxel_ao(
            mesh, [cameras[i] for i in sel.tolist()], depth[sel], normals[sel], K[sel], radius,
            dataclasses.replace(cfg, bins=n), differentiable=differentiable))
    bins = fit_bins[0]
    t_bins = thickness_bins(float(cfg.thickness_at(radius)), near, far, bins)
    # rasterized once per view (on the depth's device); Embree is its oracle
    vox = kernels.voxelize_mesh(mesh, cameras, near, far, bins, solid=solid, thickness_bins=t_bins).to(depth.device)
    return voxel_ao(depth, normals, K, radius=radius, preset=cfg, voxels=vox, near=near, far=far,
                    differentiable=differentiable)


def _solid_fill(mesh):
    """``(mesh, solid)``: the mesh loaded once (a path read here, not again
    per use) and whether its interiors may be filled from entry to exit.

    The fill reads a crossing whose face turns to the camera as an entry, so
    it needs faces wound consistently: where neighbouring faces disagree (a
    scanned or exported scene such as pybullet_data's samurai monastery), a
    flipped face pairs with an exit far behind it and fills the air between
    -- rays of the surfaces in front start inside that false solid and go
    black. Such a mesh gets the preset's thickness behind every crossing
    instead, as open surfaces do. (Consistent but open meshes keep the fill:
    an entry with no exit behind it keeps the thickness already.)
    """
    from ..embree import EmbreeScene
    from ..kernels.shared import PreparedMesh
    from ..scenes import as_mesh

    if isinstance(mesh, PreparedMesh):
        return mesh, True  # already prepared by the caller: its choice
    tri = mesh.mesh if isinstance(mesh, EmbreeScene) else as_mesh(mesh)
    return (mesh if isinstance(mesh, EmbreeScene) else tri), bool(tri.is_winding_consistent)


class VoxelAO(nn.Module):
    """Module form of :func:`voxel_ao`; the keyword arguments (radius, preset,
    default ``"balanced"``, ``differentiable``, the preset's overrides) are
    fixed at construction. Mesh-layer voxels are made per batch: pass them to
    :func:`voxel_ao` or use :func:`mesh_voxel_ao`.

    Shape:
        depth (B, 1, H, W), normals (B, 3, H, W) or None, K (3, 3)/(B, 3, 3) or None
        -> (B, 1, H, W).
    """

    def __init__(self, preset="balanced", **kwargs):
        super().__init__()
        get_preset(preset)
        self.preset, self.kwargs = preset, kwargs

    def forward(self, depth, normals=None, K=None):
        return voxel_ao(depth, normals, K, preset=self.preset, **self.kwargs)

    def extra_repr(self):
        return f"preset={self.preset!r}" + "".join(f", {k}={v!r}" for k, v in self.kwargs.items())
