r"""The pyramid traversal: the exact column traversal of
:func:`~vsao_torch.methods.vsao.march_voxels_dda_torch` walked through an
OR-reduced column pyramid (:mod:`vsao_torch.voxel.pyramid`), skipping empty
space a whole coarse cell at a time, so that the cells a ray tests grow
about with log R instead of R, and finding exactly the DDA's hits.

A cell of level l (s = 2^l pixels on a side) holds the OR of its pixels'
words, so it is empty in a bin interval only if every pixel column in it is.
A ray walks cells as the DDA walks columns (boundaries at multiples of s),
testing in each the exact bin interval it spans there, and:

* an empty cell is passed whole, exactly as the DDA would pass every column
  of it the ray crosses; after it the ray goes one level up (the parent of
  the cell it enters), up to the coarsest level;
* an occupied cell above level 0 is not a hit: the ray goes one level down,
  into the half-by-half child it is in at that t, without moving;
* an occupied cell at level 0 is the DDA's hit.

A hit is thus found in a column exactly where the DDA finds it, with the
same entry and exit t (every t is the DDA's formula at the same boundary),
and empty space costs about one test per level (hierarchical-Z tracing,
with OR-reduced bitmask columns where that keeps min/max depths). Coarse
cells near the origin hold the ray's own surface, and a test there costs a
descent; capping the level by the ray's clearance above its tangent plane
to avoid that was measured (benchmarks/results/pyramid.md) and dropped:
it cost 5-35 % more tests than it saved. So was a conservative variant
that never descends (a cell at distance t at most t / 4 across): it
over-occludes, and the study scored it below the step march.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch

from ..voxel import bin_range_masks
from ..voxel.pyramid import build_pyramid, flatten_pyramid, pyramid_levels
from .screen import CHUNK, ColumnRay, column_rays, cross_u, cross_v, foreground_indices, pixel_frame

__all__ = ["PyramidMarch", "march_voxels_pyramid_torch", "pyramid_rays"]


class CellStep(NamedTuple):
    """Where a ray of the pyramid walk is, one float64 column each: t, the
    cell's column and row at its level, the level, and whether the last cell
    tested was empty (1.0)."""

    t: torch.Tensor
    j: torch.Tensor
    i: torch.Tensor
    level: torch.Tensor
    was_empty: torch.Tensor


class PyramidMarch(NamedTuple):
    """What :func:`pyramid_rays` finds: ``ao`` (B, 1, H, W) float64, the
    visible fraction, NaN on background; per ray m of pixel (b, i, j),
    ``hit[b, m, i, j]`` (bool) and ``cells[b, m, i, j]`` (int64), the
    cells it tested (0 on background and for rays starting behind the camera)."""

    ao: torch.Tensor
    hit: torch.Tensor
    cells: torch.Tensor


def march_voxels_pyramid_torch(voxels, near, far, depth, normals, K, radius, directions, *,
                               max_level=None) -> torch.Tensor:
    """The pyramid traversal's readable torch spec and its kernel's oracle
    (arguments and result as :func:`~vsao_torch.methods.vsao.march_voxels`
    with ``traversal="dda"``, and the same result: see :func:`pyramid_rays`).
    Returns (B, 1, H, W) float64, NaN on background."""
    return pyramid_rays(voxels, near, far, depth, normals, K, radius, directions, max_level=max_level).ao


def pyramid_rays(voxels, near, far, depth, normals, K, radius, directions, *, max_level=None) -> PyramidMarch:
    r"""March the DDA's rays (same directions, origins, stopping rules) through
    the column pyramid of ``voxels`` (the module docstring gives the rules).

    Args:
        voxels: (B, NW, H, W) int32; near, far: (B,) float64 voxel range;
        depth, normals, K: the G-buffer (K (B, 3, 3)); radius: R;
        directions: M rays per pixel.
        max_level: the coarsest level used (default: the one whose single
            cell covers the image); 0 walks level 0 only: the DDA.

    Returns:
        :class:`PyramidMarch`.

    Per test, in float64, in this order (what a kernel must reproduce). A
    ray starts as the DDA's (t = 0, its origin's column j0 and row i0, kept)
    at level 0 and carries t, its cell (J, I), its level l and whether its
    last cell was empty. Then:

    1. After an empty cell, if ``l < L``: ``l += 1``, ``J, I = floor(J / 2), floor(I / 2)``.
    2. ``S = 2^l``; the DDA's exits t_u, t_v at ``U = (J + [su > 0]) S``,
       ``V = (I + [sv > 0]) S``, its t_out, bins and mask, the cell's row in
       level l's ceil(H / S) x ceil(W / S) grid (inside as the DDA's).
    3. Occupied and ``l = 0``: hit. Occupied and ``l > 0``: ``l -= 1``,
       ``J = 2 J + past(j0 >= J S + S / 2, t_m <= t, su)`` with t_m the
       t_u formula at ``U = J S + S / 2`` (``past``: su > 0: either;
       su < 0: the first and not the second; su = 0: the first), I likewise
       with the t_v formula, i0 and sv; t unchanged. Empty: the DDA's step to
       the next cell at level l, t = t_out, and the DDA's stop rules with
       level l's grid.
    """
    B, NW, H, W = voxels.shape
    bins = NW * 32
    dev = depth.device
    L = pyramid_levels(H, W) if max_level is None else max_level
    table, offsets = flatten_pyramid(build_pyramid(voxels, L))
    empty = offsets[-1]  # the all-zero row: off the image
    # cell side per level, in pixels: exact powers of two (from ints: no pow, whose SIMD lanes may round)
    size = torch.tensor([float(2 ** l) for l in range(L + 1)], dtype=torch.float64, device=dev)
    h_l = torch.tensor([-(-H // 2 ** l) for l in range(L + 1)], dtype=torch.float64, device=dev)
    w_l = torch.tensor([-(-W // 2 ** l) for l in range(L + 1)], dtype=torch.float64, device=dev)
    words = torch.arange(NW, device=dev)
    # As the DDA: a path crosses at most H + W columns; each column is
    # reached at most once more per level going up and once going down.
    max_tests = (H + W + 8) * (2 * L + 1)
    inf = torch.tensor(math.inf, dtype=torch.float64, device=dev)
    M = directions

    z_img = depth.double()
    ao = torch.full((B * H * W,), float("nan"), dtype=torch.float64, device=dev)
    hit_all = torch.zeros(B * H * W, M, dtype=torch.bool, device=dev)
    cells_all = torch.zeros(B * H * W, M, dtype=torch.int64, device=dev)
    for idx in foreground_indices(z_img).split(CHUNK):
        f = pixel_frame(idx, H, W, z_img, normals, K)
        N = idx.numel()
        fixed, j, i, live = column_rays(f, near, far, bins, radius, directions, table, H, W)
        fixed = torch.cat([fixed, torch.stack([j, i], 1)], 1)  # j, i: the origin's, kept
        zero = torch.zeros_like(j)
        pos = torch.stack([zero, j, i, zero, zero], 1)  # t, J, I, level, last cell empty
        ray = torch.arange(N * M, device=dev)
        fixed, pos, ray = fixed[live], pos[live], ray[live]
        hit = torch.zeros(N * M, dtype=torch.bool, device=dev)
        cells = torch.zeros(N * M, dtype=torch.int64, device=dev)
        for _ in range(max_tests):
            if ray.numel() == 0:
                break
            r, j0, i0 = ColumnRay(*fixed[:, :16].unbind(1)), fixed[:, 16], fixed[:, 17]
            p = CellStep(*pos.unbind(1))
            t, j, i, lv = p.t, p.j, p.i, p.level
            up = (p.was_empty > 0) & (lv < L)  # one level up after an empty cell: the parent of the one entered
            j, i, lv = torch.where(up, torch.floor(j / 2), j), torch.where(up, torch.floor(i / 2), i), lv + up.double()
            lvl = lv.long()
            cell, Hl, Wl = size[lvl], h_l[lvl], w_l[lvl]
            cells[ray] += 1
            # the t where the ray leaves the cell through its next vertical / horizontal boundary
            t_u = cross_u((j + (r.su > 0).double()) * cell, r, inf)
            t_v = cross_v((i + (r.sv > 0).double()) * cell, r, inf)
            t_out = torch.maximum(torch.minimum(torch.minimum(t_u, t_v), r.t_end), t)
            # the bins of the depths at the cell's entry and exit: the ray spans all between
            b_in = torch.floor((r.z0 - t * r.wz - r.near) / r.bin_size)
            b_out = torch.floor((r.z0 - t_out * r.wz - r.near) / r.bin_size)
            lo, hi = torch.minimum(b_in, b_out), torch.maximum(b_in, b_out)
            inside = (i >= 0) & (i < Hl) & (j >= 0) & (j < Wl) & (hi >= 0) & (lo <= bins - 1)
            row = torch.where(inside, offsets[lvl] + (r.image * (Hl * Wl) + i.clamp(min=0) * Wl
                                                      + j.clamp(min=0)).long(), empty)
            masks = bin_range_masks(torch.where(inside, lo.clamp(min=0), torch.zeros_like(lo)).long(),
                                    torch.where(inside, hi, -torch.ones_like(hi)).long(), bins)  # (rays, NW)
            occupied = inside & ((table[row[:, None] * NW + words] & masks) != 0).any(1)
            down = occupied & (lv > 0)
            blocked = occupied & ~down
            hit[ray[blocked]] = True
            # empty: into the next cell (both at a corner); occupied above level 0: into the child the ray is in at t
            mid = cell / 2
            right = _past(j0 >= j * cell + mid, cross_u(j * cell + mid, r, inf) <= t, r.su)
            below = _past(i0 >= i * cell + mid, cross_v(i * cell + mid, r, inf) <= t, r.sv)
            j = torch.where(down, 2 * j + right.double(), j + torch.where(t_u <= t_v, r.su, torch.zeros_like(r.su)))
            i = torch.where(down, 2 * i + below.double(), i + torch.where(t_v <= t_u, r.sv, torch.zeros_like(r.sv)))
            gone = (((j < 0) & (r.su <= 0)) | ((j >= Wl) & (r.su >= 0)) | ((i < 0) & (r.sv <= 0))
                    | ((i >= Hl) & (r.sv >= 0)))
            keep = down | (~occupied & (t_out < r.t_end) & ~gone)
            pos = torch.stack([torch.where(down, t, t_out), j, i, lv - down.double(), (~occupied).double()], 1)
            fixed, pos, ray = fixed[keep], pos[keep], ray[keep]
        ao[idx] = (~hit).double().view(N, M).sum(1) / directions
        hit_all[idx], cells_all[idx] = hit.view(N, M), cells.view(N, M)

    def image(a):  # (B H W, M) -> (B, M, H, W)
        return a.view(B, H, W, M).permute(0, 3, 1, 2)

    return PyramidMarch(ao.view(B, 1, H, W), image(hit_all), image(cells_all))


def _past(origin_past, crossed, sign):
    """Whether the ray is past a mid line at t on one axis: moving toward the
    far side, if its origin was or it has crossed by t; moving back, if its
    origin was and it has not crossed; not moving, if its origin was."""
    return torch.where(sign > 0, origin_past | crossed, torch.where(sign < 0, origin_past & ~crossed, origin_past))
