r"""Differentiable oriented VSAO from depth: the step march of
:func:`~vsao_torch.methods.vsao.march_voxels_torch` with its binary
"a set bin lies in the step's depth interval" test relaxed to a smooth
occupancy, so that AO has a gradient with respect to ``depth`` and ``normals``.

The hard march, per foreground pixel x with normal n (radius R, M cosine
directions w_m about n, S jittered steps t_s = R (s + jitter) / S, origin
o = x + h n lifted by :func:`~vsao_torch.methods.screen.ray_lift`):

    q_s = o + t_s w_m,   column c_s = floor(project(q_s)),
    [z_lo, z_hi] = the depths from halfway back to the previous point to q_s,
    blocked_s = a set bin of column c_s lies in [z_lo, z_hi],
    A = (1/M) sum_m prod_s (1 - blocked_s).

For depth-only voxels the set bins of column c are the interval
[d_c, d_c + T] (T the thickness, clipped at ``far``; d_c that pixel's depth),
quantised to bins. So ``blocked_s`` is the overlap test
``z_hi >= d_c and z_lo <= d_c + T``, two steps of signed distances. The soft
march replaces each step by a logistic of width s = ``softness`` R::

    o_s = sigmoid((z_hi - d_c) / s) * sigmoid((min(d_c + T, far) - z_lo) / s),
    V_m = prod_s (1 - o_s),          A = (1/M) sum_m V_m,

then the same edge-aware blur. Everything else is the hard march's, line for
line: the directions, rotations and jitter (:func:`pixel_noise`), the columns
(nearest pixel), which columns hold voxels (foreground with depth in
[near, far]) and which samples count (in front of the camera, on the image).
As s -> 0 each logistic tends to the step, so the soft forward tends to the
hard march on the continuous intervals; what remains is the hard march's
quantisation (each interval end moves by up to a bin), measured in
``tests/test_soft.py``.

**Mesh-layer voxels** (``voxels=``, e.g. from
:func:`~vsao_torch.voxel.mesh.voxelize_mesh`). A column's set bins form runs
[a_k, b_k] (bins a_k..b_k set, a_k - 1 and b_k + 1 not). The hard march's
step tests the bins lo = floor((z_lo - near) / b) .. hi = floor((z_hi - near)
/ b) (b the bin depth), and a run meets them iff lo <= b_k and hi >= a_k,
that is iff ``z_hi >= A_k and z_lo < B_k`` with the run's depth interval

    A_k = near + a_k b,   B_k = near + (b_k + 1) b.

So ``blocked_s = 1 - prod_k (1 - [z_hi >= A_k] [z_lo < B_k])`` (the union of
the runs' tests: exact for indicators), and the soft march relaxes each
pair as above::

    o_sk = sigmoid((z_hi - A_k) / s) * sigmoid((B_k - z_lo) / s),
    V_m = prod_s prod_k (1 - o_sk).

The run that starts at the column's own depth bin (a_k = the bin
:func:`~vsao_torch.voxel.grid.depth_bins` gives that pixel's depth d_c: its
visible surface) takes A_k = d_c, so the gradient reaches the occluder's
depth as in the depth-only case; the other ends are constants, since the
mesh is not an input (its back faces and hidden layers have no depth in the
G-buffer to move). As s -> 0 every o_sk tends to its indicator, so the soft
forward tends to the hard mesh-layer march but for the visible runs' starts,
each moved by d_c - (near + a_k b) in [0, b): less than a bin, the same
quantisation as the depth-only case's (measured in ``tests/test_soft.py``;
with every d_c on its bin's near edge the limit is the hard march). The hard march's
``STEP_SPAN`` cap (a step tests 64 bins at most) has no counterpart; no
preset's step spans that many. The runs are extracted once per call
(:func:`column_runs`), at most :data:`MAX_RUNS` per column.

Choices, and why:

* **s in units of R**, not bins: the relaxation then means the same at every
  preset and range (bins are R / bins_per_radius, and the range rounds them).
* **The nearest column, not bilinear depth.** The hard march reads the
  column the sample falls in; bilinear depth across a silhouette invents a
  surface between foreground and background that nothing occupies (and
  background has no depth to blend). So the gradient reaches the occluder's
  depth d_c and the sample's depth (through the origin x = depth * ray, the
  lift direction n and the directions w(n)), not the sample's screen position
  (floor has no gradient): a ray is not bent toward a column.
* **A further lift of** :data:`SOFT_LIFT` **s.** A logistic leaks
  sigmoid(-gap / s) wherever a sample passes a surface gap in front of it;
  the hard lift keeps a ray about one bin above its own surface, nothing to a
  logistic wider than a bin, and an open plane would darken itself (about
  0.77 at s = 0.02 R, balanced). The origin moves a further ``SOFT_LIFT * s``
  along n, which vanishes with s. The hard lift keeps its gradient
  (:func:`~vsao_torch.methods.screen.ray_lift` gives |n_xy| gradient 0
  where sqrt's is infinite), so the gradient is exact.
* **The voxel range is held fixed.** Fitted from depth (when ``near`` and
  ``far`` are not given), it sets only the lift's bin size, which columns
  hold voxels and where they are clipped; the gradient is exact for the
  range in use, which is held constant (as the bins are).
* **The blur's weights keep their gradient**, so that the gradient is the
  exact one of the forward (gradcheck, blurred and not). Its depth weight
  exp(-(dz / (R/4))^2) and crease weight c^8 are smooth; their part of the
  gradient moves depth and normals to change how neighbours are averaged,
  which is what the blurred output does. (Detaching them would make the
  blur a fixed linear map and the gradient that of the unblurred march
  seen through it: a one-line change, not an exact gradient.)

``straight_through`` (:func:`straight_through`) keeps the hard forward bit
for bit and takes this gradient; it is right where the output must be the
estimator's (data augmentation, a loss against hard AO, evaluation), the
soft forward where the loss must be the function whose gradient is taken
(gradient checks, optimisation that should not chase quantisation steps).

Memory: no (pixels x rays x steps) graph is kept. Pixels are marched in
chunks of :data:`SOFT_CHUNK` under :func:`torch.utils.checkpoint.checkpoint`
(recomputed in backward), and the blur likewise; what stays between forward
and backward is the float64 depth (8 bytes a pixel) and channels-last
normals (24) the chunks read, the foreground indices (8), the per-pixel AO
(8), the blur's inputs (16 for float32 depth and normals), the clamp's input
(8) and masks: :data:`KEPT_BYTES_PER_PIXEL` in all, the same for any M and
S (measured by counting the storages autograd saves, ``tests/test_soft.py``).
Mesh-layer voxels keep :data:`KEPT_BYTES_PER_RUN` more per run slot (R
slots: the most runs a column of the batch holds, at most MAX_RUNS) and 2
for the own bin, not the 1 of the depth-only ``holds`` mask.
Backward rebuilds one chunk's graph at a time: it saves 88 bytes per ray
step (measured), ``SOFT_CHUNK * M * S * 88`` bytes, 11.5 MB at balanced.
With R run slots it saves about 62 + 26 R bytes per ray step (measured, R =
1 to 16), so a chunk is ``SOFT_CHUNK // R`` pixels: its graph is then no
larger than the depth-only one's.
"""
from __future__ import annotations

import warnings
from typing import NamedTuple

import torch
from torch.utils.checkpoint import checkpoint

from ..checks import check_count, check_thickness, check_voxels, foreground, per_image
from ..constants import LIFT_PULLBACK
from ..geometry import project
from ..voxel import depth_bins, depth_thickness
from ..voxel.grid import resolve_grid
from .presets import DEFAULT_SOFTNESS, OrientedPreset
from .screen import edge_aware_blur_torch, finish, foreground_indices, half_back_depths, pixel_frame, prepare, \
    ray_lift, sensor_inputs, step_rays, tone

__all__ = ["soft_oriented_ao", "soft_march", "column_runs", "straight_through", "gradient_mode", "GRADIENT_MODES",
           "SoftGrid", "SoftRays", "MeshRuns", "DEFAULT_SOFTNESS", "SOFT_CHUNK",
           "SOFT_LIFT", "KEPT_BYTES_PER_PIXEL", "KEPT_BYTES_PER_RUN", "MAX_RUNS", "RUN_PIECE"]

#: Extra origin lift in units of s: a sample level with its origin leaks
#: sigmoid(-SOFT_LIFT) = 1.8 % occupancy into its own surface's column.
SOFT_LIFT = 4.0
#: The values of ``differentiable=``: no gradient, the soft march, or the
#: hard forward with the soft march's gradient.
GRADIENT_MODES = (None, "soft", "straight_through")
#: Foreground pixels per checkpointed chunk: backward rebuilds one chunk's
#: graph (88 bytes per ray step: 11.5 MB at balanced's 8 x 16); 256 and
#: 4096 ran no faster at 160 x 120.
SOFT_CHUNK = 1024
#: Bytes per image pixel the autograd graph keeps between forward and
#: backward, float32 depth and normals, blurred: 72 measured on the demo
#: render (82 % foreground), at most 76 (all foreground).
KEPT_BYTES_PER_PIXEL = 76
#: Run slots a mesh-layer column keeps at most. The suite's meshes, as
#: :func:`~vsao_torch.methods.vsao.mesh_voxel_ao` voxelizes them (16 scenes x
#: 3 views at 240 x 180), hold at most 14 runs in a column at balanced's bins
#: (10 at fast's; 99.9 % of columns hold 6 or fewer): 16 keeps them all. A
#: column with more has its runs from the 16th on merged into one (the 16th's
#: start to the last's end): conservative, more occlusion, never less.
MAX_RUNS = 16
#: Bytes kept per pixel per run slot: its first and last bin, int16 each.
KEPT_BYTES_PER_RUN = 4
#: Pixels per piece of :func:`column_runs`: its int64 word temporaries
#: (about 48 bytes per word per pixel) then stay under 50 MiB at 1024 bins.
RUN_PIECE = 1 << 15


def gradient_mode(differentiable, overrides=()) -> str | None:
    """The one spelling of the gradient mode: None, "soft" or
    "straight_through". ``True`` and ``False`` (this argument's values before
    0.2) still mean "soft" and None, with a DeprecationWarning. ``softness``
    among the ``overrides`` needs a mode."""
    if isinstance(differentiable, bool):
        warnings.warn(f"differentiable={differentiable} is deprecated: pass "
                      f"{repr('soft') if differentiable else 'None'}", DeprecationWarning, stacklevel=3)
        differentiable = "soft" if differentiable else None
    if differentiable not in GRADIENT_MODES:
        raise ValueError(f"`differentiable` must be one of {list(GRADIENT_MODES)}, got {differentiable!r}")
    if differentiable is None and "softness" in overrides:
        raise ValueError("`softness` is a setting of differentiable='soft' or 'straight_through'")
    return differentiable


def soft_oriented_ao(depth, normals, K, *, radius, config: OrientedPreset, near=None, far=None, voxels=None,
                     who: str = "soft_oriented_ao") -> torch.Tensor:
    """The soft oriented VSAO of depth-only or mesh-layer voxels,
    differentiable with respect to ``depth`` and ``normals`` (arguments as
    :func:`~vsao_torch.methods.vsao.oriented_ao`; the voxel range and bins
    are resolved as there, by :func:`~vsao_torch.voxel.grid.resolve_grid`,
    and set the bin-sized lift, and for depth-only voxels which columns hold
    voxels).

    ``config.softness``: the logistic width s / R, > 0. ``config.thickness``:
    depth-only voxels: T in scene units (None: ``thickness_per_radius`` R);
    a one-element tensor gets a gradient too (fitting T to a reference).
    Mesh-layer voxels hold their thickness already (a number is unused, as
    the hard path does; a tensor is refused: it would get no gradient).
    ``voxels``: (B, NW, H, W) int32 mesh-layer voxels and the ``near``,
    ``far`` they were made with (module docstring: their runs; no gradient).

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``, background
        1; it carries a ``grad_fn`` whenever an input requires grad (background
        pixels and radius 0 get gradient 0).
    """
    if config.traversal != "steps":
        raise ValueError(f"the soft march relaxes traversal 'steps', got {config.traversal!r}")
    given = normals
    normals, K, radius = prepare(depth, normals, K, radius, who)
    if radius == 0:  # nothing lies within distance 0
        return _zero_gradient(torch.ones_like(depth), depth, given)
    thickness = config.thickness
    runs = None
    if voxels is not None:
        bins = check_voxels(voxels, depth, near, far)
        if torch.is_tensor(thickness):
            raise ValueError("`thickness` as a tensor (fitting T) needs depth-only voxels: mesh-layer `voxels` "
                             "hold their thickness already")
        per = [bins] * depth.shape[0]
    else:
        near, far, per = resolve_grid(depth, radius, config.bins_per_radius, near, far, config.bins)
    B = depth.shape[0]
    near_t, far_t = per_image(near, B, depth.device, "near"), per_image(far, B, depth.device, "far")
    bins_t = per_image(per, B, depth.device, "bins")
    if voxels is not None:
        # Each pixel's own bin, as the hard path bins depth: its run (if one
        # starts there) takes the pixel's depth as its start.
        runs = MeshRuns(column_runs(voxels), depth_bins(depth, near_t, far_t, per[0]).reshape(-1).to(torch.int16))
    th = config.depth_cap(radius) if thickness is None or runs is not None else _soft_thickness(thickness)
    origin, normals = sensor_inputs(depth, normals, radius, config.sensor_bias)  # as the hard march
    if runs is None:  # the hard path's thickness model, the same map (voxel.thickness)
        th = depth_thickness(depth, normals, K, radius, config.thickness_per_extent, th)
    grid = SoftGrid(near_t, far_t, (far_t - near_t) / bins_t)
    rays = SoftRays(radius, config.directions, config.steps, th, config.softness * radius)
    ao = soft_march(depth, normals, K, grid, rays, runs, origin=None if origin is depth else origin)
    if config.blur:
        # Weights from finite stand-ins on background: a NaN there makes a NaN
        # weight, and its 0 gradient times NaN reaches the neighbours' AO. The
        # foreground's weights are unchanged (background taps weigh 0).
        fg = foreground(depth.detach())
        z_w = torch.where(fg, depth, torch.zeros_like(depth))
        n_w = torch.where(fg, normals, torch.zeros_like(normals))
        ao = checkpoint(edge_aware_blur_torch, ao, z_w, n_w, radius, use_reentrant=False)
    return _zero_gradient(finish(tone(ao, config.occlusion_gain, config.exponent), depth), depth, given)


class SoftGrid(NamedTuple):
    """Each image's voxel range and bin depth, (B,) float64."""

    near: torch.Tensor
    far: torch.Tensor
    bin_size: torch.Tensor


class SoftRays(NamedTuple):
    """What the soft march's rays are: R, M directions, S steps, the
    depth-only thickness T in scene units (``math.inf``: to ``far``; a
    float64 scalar tensor to fit it; a (B, 1, H, W) map, one per pixel:
    :func:`~vsao_torch.voxel.thickness.depth_thickness`) and the logistic width s in scene units."""

    radius: float
    directions: int
    steps: int
    thickness: object
    width: float


class MeshRuns(NamedTuple):
    """Mesh-layer voxels as the soft march reads them: :func:`column_runs`
    (B H W, R, 2) and each pixel's own bin (B H W,) int16, -1 for none."""

    runs: torch.Tensor
    own: torch.Tensor


def soft_march(depth, normals, K, grid: SoftGrid, rays: SoftRays, runs: MeshRuns | None = None, origin=None):
    """Soft visible fraction of ``rays.directions`` rays per foreground pixel.

    Args:
        depth: (B, 1, H, W); normals: (B, 3, H, W); K: (B, 3, 3).
        grid: each image's voxel range and bin depth; rays: R, M, S, T, s.
        runs: None for depth-only voxels (each column [d_c, min(d_c + T, far)]),
            or the mesh-layer voxels' runs (``rays.thickness`` is then unused).
        origin: (B, 1, H, W) the depths the rays start from on their pixels'
            lines of sight (:func:`~vsao_torch.methods.screen.sensor_inputs`),
            or None: ``depth``, where the columns' voxels are.

    Returns:
        (B, 1, H, W) float64, NaN on background; differentiable in depth and normals.
    """
    B, _, H, W = depth.shape
    z = depth.double()  # read by every chunk: made once, kept once
    zo = z if origin is None else origin.double()
    z_flat = z.reshape(-1)
    # Channels-last float64 normals, so that each chunk's pixel_frame gathers
    # its rows without a copy of the image.
    n_last = normals.double().permute(0, 2, 3, 1).contiguous()
    n_view = n_last.permute(0, 3, 1, 2)
    zd = z_flat.detach()
    chunk, own = SOFT_CHUNK, None
    if runs is None:
        b_of = torch.arange(B, device=depth.device).repeat_interleave(H * W)
        # Which columns hold voxels, as depth_bins decides: foreground in [near, far].
        columns = foreground(zd) & (zd >= grid.near[b_of]) & (zd <= grid.far[b_of])
    else:
        columns, own = runs
        chunk = max(1, SOFT_CHUNK // columns.shape[1])  # a chunk's graph no larger than R = 1's
    out = torch.full((B * H * W,), float("nan"), dtype=torch.float64, device=depth.device)
    for idx in foreground_indices(zd.view(B, 1, H, W)).split(chunk):
        # every tensor a top-level argument, so that what checkpoint keeps is what autograd's hooks see
        out[idx] = checkpoint(_chunk_visibility, z, zo, n_view, K, idx, columns, own, *grid, rays,
                              use_reentrant=False)
    return out.view(B, 1, H, W)


def _chunk_visibility(z, zo, n_view, K, idx, columns, own, near, far, bin_size, rays: SoftRays):
    """(N,) soft visible fraction of the pixels ``idx``: the hard march's
    ``per_chunk`` with the soft occupancy (see the module docstring).
    Depth-only voxels: ``columns`` (B H W,) bool, which columns hold voxels,
    and ``own`` None; mesh layers: ``columns`` and ``own`` the
    :class:`MeshRuns`' runs and own bins. near, far, bin_size: a :class:`SoftGrid`.
    ``zo``: the depths the rays start from (``z`` but on sensor depth)."""
    B, _, H, W = z.shape
    f = pixel_frame(idx, H, W, zo, n_view, K)
    bs = bin_size[f.b]
    radius, M, S, width = rays.radius, rays.directions, rays.steps, rays.width
    lift = ray_lift(f, bs, radius, M, S)
    if own is not None:  # mesh layers: the hard march's pull-back (screen.pull_back_lift), on the runs
        o = (f.x + lift[:, None] * f.n).detach()
        u, v, oz, in_front = project(o[:, None, :], f.fx, f.fy, f.cx, f.cy, f.z)
        jj, ii, bo = torch.floor(u[:, 0]), torch.floor(v[:, 0]), torch.floor((oz[:, 0] - near[f.b]) / bs)
        inside = in_front[:, 0] & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W)
        row = f.b * (H * W) + ii.long().clamp(0, H - 1) * W + jj.long().clamp(0, W - 1)
        first, last = columns[row].long().unbind(-1)  # (N, R) bins, -1 for no run
        occupied = inside & ((first >= 0) & (first <= bo[:, None]) & (bo[:, None] <= last)).any(1)
        lift = torch.where(occupied, lift * LIFT_PULLBACK, lift)
    lift = lift + SOFT_LIFT * width
    o, dirs, ts = step_rays(f, lift, radius, M, S)
    N = idx.numel()
    q = o[:, None, None, :] + ts[:, None, :, None] * dirs[:, :, None, :]  # (N, M, S, 3)
    u, v, qz, in_front = (t.view(N, M, S) for t in project(q.view(N, M * S, 3), f.fx, f.fy, f.cx, f.cy, f.z))
    jj, ii = torch.floor(u).detach(), torch.floor(v).detach()
    inside = in_front & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W)
    row = f.b[:, None, None] * (H * W) + ii.long().clamp(0, H - 1) * W + jj.long().clamp(0, W - 1)
    # A step covers the depths from halfway back to the previous point (the
    # origin for the first) to its own, as in the hard march.
    z_half = half_back_depths(o, qz)
    z_lo, z_hi = torch.minimum(z_half, qz)[..., None], torch.maximum(z_half, qz)[..., None]
    # Each column's layers as depth intervals [start, end], (N, M, S, R), and
    # which of them are there. Where there is no layer, or the start is a
    # background depth, where() passes exactly 0 gradient (a NaN depth times
    # 0 would be NaN).
    if own is None:  # depth-only: one layer, [d_c, d_c + T] clipped at far
        present = (inside & columns[row])[..., None]
        start = torch.where(present, z.reshape(-1)[row][..., None], torch.ones_like(z_lo))
        t = rays.thickness
        if torch.is_tensor(t) and t.dim() == 4:  # one per pixel: the thickness of the column's own sample
            t = torch.where(present, t.reshape(-1)[row][..., None], torch.ones_like(z_lo))
        end = torch.minimum(start + t, far[f.b][:, None, None, None])
    else:
        first, last = columns[row].long().unbind(-1)  # bins, -1 for no run
        present = inside[..., None] & (first >= 0)
        base, size = near[f.b][:, None, None, None], bs[:, None, None, None]
        visible = present & (first == own[row].long()[..., None])  # the run at the column's own depth bin
        start = torch.where(visible, z.reshape(-1)[row][..., None], base + first * size)
        end = base + (last + 1) * size
    occ = torch.sigmoid((z_hi - start) / width) * torch.sigmoid((end - z_lo) / width)
    free = torch.where(present, 1 - occ, torch.ones_like(occ))
    # One layer: the product over it is the layer itself (skipping it keeps
    # the backward's saved tensors to the depth-only march's).
    free = free[..., 0] if free.shape[-1] == 1 else free.prod(-1)
    return torch.prod(free, dim=2).sum(1) / M


def column_runs(voxels: torch.Tensor, cap: int = MAX_RUNS) -> torch.Tensor:
    """The runs of set bins in every column of packed voxels, nearest first.

    A run is bins a..b all set with a - 1 and b + 1 not (or off the column).
    Torch ops over pieces of :data:`RUN_PIECE` pixels (no per-pixel loop),
    on the words: a run starts at a set bit whose nearer neighbour (the bit
    below, or bit 31 of the word before) is clear, and ends at one whose
    farther neighbour is clear. Only the words holding a start or an end are
    unpacked (most are empty); ``nonzero`` lists their bits in (pixel, bin)
    order, and a start's rank in its column is its slot.

    Args:
        voxels: (B, NW, H, W) int32.
        cap: slots per column at most; a column with more runs keeps its
            first ``cap - 1`` and one from the ``cap``-th's start to its
            last run's end (see :data:`MAX_RUNS`).

    Returns:
        (B H W, R, 2) int16 (int32 past 32768 bins): each slot's first and
        last bin, -1 where a column has fewer runs; R = the most runs any
        column holds, capped at ``cap`` (at least 1). One host read (R).

    Shape:
        (B, NW, H, W) -> (B * H * W, R, 2), pixels in (b, row, column) order.
    """
    check_count(cap, "cap", " of run slots")
    B, NW, H, W = voxels.shape
    P, dev = B * H * W, voxels.device
    dtype = torch.int16 if NW * 32 <= 2 ** 15 else torch.int32
    out = torch.full((P, cap, 2), -1, dtype=dtype, device=dev)
    flat = voxels.permute(0, 2, 3, 1).reshape(P, NW)
    bit = torch.arange(32, device=dev)
    most = torch.zeros((), dtype=torch.int64, device=dev)
    for s in range(0, P, RUN_PIECE):
        w = flat[s:s + RUN_PIECE].long() & 0xFFFFFFFF  # the 32 bits, unsigned, in int64 (no sign fill)
        none = torch.zeros_like(w[:, :1])
        below = (w << 1 & 0xFFFFFFFF) | torch.cat([none, w[:, :-1] >> 31], 1)  # each bit's nearer neighbour
        above = (w >> 1) | torch.cat([w[:, 1:] & 1, none], 1) << 31  # and its farther one
        for end, edge in enumerate((w & ~below, w & ~above)):  # run starts, run ends
            pix, word = edge.nonzero(as_tuple=True)
            at, b = ((edge[pix, word][:, None] >> bit) & 1).nonzero(as_tuple=True)
            pix, k = pix[at], word[at] * 32 + b
            count = torch.bincount(pix, minlength=w.shape[0])
            rank = torch.arange(pix.numel(), device=dev) - (count.cumsum(0) - count)[pix]
            # starts: the first cap; ends: the first cap - 1 and each column's
            # last in slot cap - 1 (a column's start and end counts are equal)
            keep = rank < cap if end == 0 else (rank < cap - 1) | (rank == count[pix] - 1)
            out[s + pix[keep], rank[keep].clamp(max=cap - 1), end] = k[keep].to(dtype)
        most = torch.maximum(most, count.max())
    return out[:, :max(1, min(cap, int(most)))].contiguous()


def straight_through(hard: torch.Tensor, soft: torch.Tensor) -> torch.Tensor:
    """``hard`` in the forward (bit for bit: soft - soft is +0 for finite soft),
    ``soft``'s gradient in the backward."""
    return hard + (soft - soft.detach())


def _soft_thickness(thickness):
    """A number (checked as the hard path checks it) or a positive one-element
    tensor, kept as a float64 scalar so that its gradient flows (fitting T)."""
    if not torch.is_tensor(thickness):
        return check_thickness(thickness)
    if thickness.numel() != 1 or not thickness.is_floating_point() or not bool(thickness.detach().reshape(()) > 0):
        raise ValueError("`thickness` must be a positive distance in scene units (a number, or a one-element "
                         f"floating-point tensor to fit it), got {thickness!r}")
    return thickness.reshape(()).double()


def _zero_gradient(out, depth, normals):
    """``out`` tied to the inputs with gradient 0 where it has no grad_fn of
    its own (radius 0, all background), so a loss on it can still backward."""
    if out.requires_grad:
        return out
    for t in (depth, normals):
        if t is not None and t.requires_grad:
            # summed in float64: finite half values cannot overflow to inf there (0 * inf = NaN)
            out = out + (0 * torch.where(torch.isfinite(t), t, torch.zeros_like(t)).double().sum()).to(out.dtype)
    return out
