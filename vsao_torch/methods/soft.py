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
Backward rebuilds one chunk's graph at a time: it saves 88 bytes per ray
step (measured), ``SOFT_CHUNK * M * S * 88`` bytes, 11.5 MB at balanced.
"""
from __future__ import annotations

import math

import torch
from torch.utils.checkpoint import checkpoint

from ..checks import check_bins, check_count, check_thickness, foreground, per_image
from ..geometry import project
from ..voxel import bins_for_span, fit_voxel_range
from .presets import OrientedPreset
from .screen import cosine_directions, edge_aware_blur_torch, finish, foreground_indices, pixel_frame, pixel_noise, \
    prepare, ray_lift

__all__ = ["soft_oriented_ao", "soft_march", "straight_through", "DEFAULT_SOFTNESS", "SOFT_CHUNK",
           "SOFT_LIFT", "KEPT_BYTES_PER_PIXEL"]

#: Default logistic width s / R: on the demo scene (balanced, 160 x 120,
#: R = 1) mean |soft - hard| over the foreground is 0.007 and 66 % of its
#: pixels get a depth gradient above 1e-3 of the largest; at 0.1 R: 0.059 and
#: 91 %, at 0.005 R: 0.003 and 25 % (README table).
DEFAULT_SOFTNESS = 0.02
#: Extra origin lift in units of s: a sample level with its origin leaks
#: sigmoid(-SOFT_LIFT) = 1.8 % occupancy into its own surface's column.
SOFT_LIFT = 4.0
#: Foreground pixels per checkpointed chunk: backward rebuilds one chunk's
#: graph (88 bytes per ray step: 11.5 MB at balanced's 8 x 16); 256 and
#: 4096 ran no faster at 160 x 120.
SOFT_CHUNK = 1024
#: Bytes per image pixel the autograd graph keeps between forward and
#: backward, float32 depth and normals, blurred: 72 measured on the demo
#: render (82 % foreground), at most 76 (all foreground).
KEPT_BYTES_PER_PIXEL = 76


def soft_oriented_ao(depth, normals, K, *, radius, config: OrientedPreset, near=None, far=None, bins=None,
                     thickness=None, softness=None, who: str = "soft_oriented_ao") -> torch.Tensor:
    """The soft oriented VSAO of depth-only voxels, differentiable with
    respect to ``depth`` and ``normals`` (arguments as
    :func:`~vsao_torch.methods.vsao.oriented_ao`; the voxel range and bins
    are resolved as there and set only the bin-sized lift).

    Args:
        softness: logistic width s / R, > 0 (default :data:`DEFAULT_SOFTNESS`).
        thickness: T in scene units (default ``config.thickness_per_radius * R``);
            a one-element tensor gets a gradient too (fitting T to a reference).

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``, background
        1; it carries a ``grad_fn`` whenever an input requires grad (background
        pixels and radius 0 get gradient 0).
    """
    softness = DEFAULT_SOFTNESS if softness is None else softness
    if isinstance(softness, bool) or not isinstance(softness, (int, float)) or not 0 < softness < math.inf:
        raise ValueError(f"`softness` must be a finite logistic width in units of R, > 0, got {softness!r} "
                         "(differentiable='straight_through' keeps the hard forward)")
    if config.traversal != "steps":
        raise ValueError(f"the soft march relaxes traversal 'steps', got {config.traversal!r}")
    given = normals
    normals, K, radius = prepare(depth, normals, K, radius, who)
    if radius == 0:  # nothing lies within distance 0
        return _zero_gradient(torch.ones_like(depth), depth, given)
    check_count(config.directions, "directions")
    check_count(config.steps, "steps")
    near_t, far_t, bins_t = _grid(depth, radius, config, near, far, bins)
    th = radius * config.thickness_per_radius if thickness is None else _soft_thickness(thickness)
    ao = soft_march(depth, normals, K, near_t, far_t, (far_t - near_t) / bins_t, radius, th,
                    softness * radius, config.directions, config.steps)
    if config.blur:
        # Weights from finite stand-ins on background: a NaN there makes a NaN
        # weight, and its 0 gradient times NaN reaches the neighbours' AO. The
        # foreground's weights are unchanged (background taps weigh 0).
        fg = foreground(depth.detach())
        z_w = torch.where(fg, depth, torch.zeros_like(depth))
        n_w = torch.where(fg, normals, torch.zeros_like(normals))
        ao = checkpoint(edge_aware_blur_torch, ao, z_w, n_w, radius, use_reentrant=False)
    return _zero_gradient(finish(ao, depth), depth, given)


def soft_march(depth, normals, K, near, far, bin_size, radius, thickness, width, directions, steps):
    """Soft visible fraction of ``directions`` rays per foreground pixel.

    Args:
        depth: (B, 1, H, W); normals: (B, 3, H, W); K: (B, 3, 3).
        near, far, bin_size: (B,) float64 voxel range and bin depth.
        radius: R; thickness: T in scene units (``math.inf``: to ``far``);
        width: the logistic width s in scene units; directions, steps: M, S.

    Returns:
        (B, 1, H, W) float64, NaN on background; differentiable in depth and normals.
    """
    B, _, H, W = depth.shape
    z = depth.double()  # read by every chunk: made once, kept once
    z_flat = z.reshape(-1)
    # Channels-last float64 normals, so that each chunk's pixel_frame gathers
    # its rows without a copy of the image.
    n_last = normals.double().permute(0, 2, 3, 1).contiguous()
    n_view = n_last.permute(0, 3, 1, 2)
    b_of = torch.arange(B, device=depth.device).repeat_interleave(H * W)
    zd = z_flat.detach()
    # Which columns hold voxels, as depth_bins decides: foreground in [near, far].
    holds = foreground(zd) & (zd >= near[b_of]) & (zd <= far[b_of])
    out = torch.full((B * H * W,), float("nan"), dtype=torch.float64, device=depth.device)
    for idx in foreground_indices(zd.view(B, 1, H, W)).split(SOFT_CHUNK):
        out[idx] = checkpoint(_chunk_visibility, z, n_view, K, idx, holds, near, far, bin_size, radius, thickness,
                              width, directions, steps, use_reentrant=False)
    return out.view(B, 1, H, W)


def _chunk_visibility(z, n_view, K, idx, holds, near, far, bin_size, radius, thickness, width, directions, steps):
    """(N,) soft visible fraction of the pixels ``idx``: the hard march's
    ``per_chunk`` with the soft occupancy (see the module docstring)."""
    B, _, H, W = z.shape
    f = pixel_frame(idx, H, W, z, n_view, K)
    bs = bin_size[f.b]
    lift = ray_lift(f, bs, radius, directions, steps) + SOFT_LIFT * width
    o = f.x + lift[:, None] * f.n
    rot, jitter = pixel_noise(f.i, f.j)
    dirs = cosine_directions(directions, 2 * math.pi * rot, f.n)
    ts = radius * (torch.arange(steps, device=z.device, dtype=torch.float64)[None] + jitter[:, None]) / steps
    N, M, S = idx.numel(), directions, steps
    q = o[:, None, None, :] + ts[:, None, :, None] * dirs[:, :, None, :]  # (N, M, S, 3)
    u, v, qz, in_front = (t.view(N, M, S) for t in project(q.view(N, M * S, 3), f.fx, f.fy, f.cx, f.cy, f.z))
    jj, ii = torch.floor(u).detach(), torch.floor(v).detach()
    inside = in_front & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W)
    row = f.b[:, None, None] * (H * W) + ii.long().clamp(0, H - 1) * W + jj.long().clamp(0, W - 1)
    occupied = inside & holds[row]
    # A safe depth where no voxels are: where() then passes them exactly 0
    # gradient (a NaN background depth times 0 would be NaN).
    d = torch.where(occupied, z.reshape(-1)[row], torch.ones_like(qz))
    # A step covers the depths from halfway back to the previous point (the
    # origin for the first) to its own, as in the hard march.
    prev_z = torch.cat([(-o[:, 2])[:, None, None].expand(N, M, 1), qz[..., :-1]], 2)
    z_half = 0.5 * (prev_z + qz)
    z_lo, z_hi = torch.minimum(z_half, qz), torch.maximum(z_half, qz)
    top = torch.minimum(d + thickness, far[f.b][:, None, None])  # the voxels end at d + T, clipped at far
    occ = torch.sigmoid((z_hi - d) / width) * torch.sigmoid((top - z_lo) / width)
    occ = torch.where(occupied, occ, torch.zeros_like(occ))
    return torch.prod(1 - occ, dim=2).sum(1) / directions


def straight_through(hard: torch.Tensor, soft: torch.Tensor) -> torch.Tensor:
    """``hard`` in the forward (bit for bit: soft - soft is +0 for finite soft),
    ``soft``'s gradient in the backward."""
    return hard + (soft - soft.detach())


def _grid(depth, radius, config, near, far, bins):
    """Per image (near, far, bins) as float64 (B,), resolved as
    :func:`~vsao_torch.methods.vsao.oriented_ao` resolves them (each image
    its own fitted bin count when nothing is given)."""
    B = depth.shape[0]
    if near is None or far is None:
        fit_near, fit_far, fit_bins = fit_voxel_range(depth.detach(), radius, config.bins_per_radius, by_image=True)
        if bins is None:
            bins = fit_bins if near is None and far is None else max(fit_bins)
        near = fit_near if near is None else near
        far = fit_far if far is None else far
    elif bins is None:
        span = float(torch.as_tensor(far, dtype=torch.float64).max() - torch.as_tensor(near, dtype=torch.float64).min())
        bins = bins_for_span(span, radius, config.bins_per_radius)
    for n in (bins if isinstance(bins, list) else [bins]):
        check_bins(n)
    bins_t = per_image(bins, B, depth.device, "bins")
    return per_image(near, B, depth.device, "near"), per_image(far, B, depth.device, "far"), bins_t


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
