"""Machinery every screen-space estimator shares (VSAO's oriented march and
the peers), so that the methods differ in their estimators alone: the
per-pixel frame, the rotated direction sets, the step jitter, work over
foreground pixels in chunks, the tangent-plane surface under a screen
position, and the edge-aware blur that merges the 16 rotations."""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from .. import kernels
from ..kernels.threads import one_torch_thread
from ..checks import check_depth, check_K, check_normals, check_radius, foreground
from ..constants import (BAYER4, BLUR_SIGMA_DIVISOR, BLUR_TAP_SUM, BLUR_TAPS, BLUR_WEIGHT_FLOOR, GOLDEN_ANGLE, IN_FRONT,
                         LIFT_BINS, LIFT_PIXELS, LIFT_PULLBACK, NOISE_BLOCK, NOISE_EDGE, NOISE_FLOOR, NOISE_MAD, NORMAL_LENGTH_FLOOR,
                         NORMAL_MIN_LENGTH, SENSOR_NORMAL_HALF)
from ..geometry import normals_from_depth, project, tangent_frames, usable_normals

__all__ = ["CHUNK", "tone", "PixelFrame", "pixel_frame", "pixel_noise", "cosine_directions", "edge_aware_blur",
           "edge_aware_blur_torch",
           "Surface", "prepare", "finish", "foreground_indices", "run_per_pixel", "run_peer", "peer_ao_torch",
           "facing_normals", "ScreenAOModule", "ray_lift", "pull_back_lift", "column_rays", "depth_noise",
           "sensor_inputs"]

#: Foreground pixels per chunk: keeps each step's temporaries in cache
#: (measured 3.4x faster at 640x480, VSAO balanced, than one pass); results
#: do not depend on it.
CHUNK = 4096

# BAYER4 (the 4x4 ordered-dither ranks) and GOLDEN_ANGLE (the Fibonacci disk's turn) are defined in
# vsao_torch.constants, the one source the kernels read too; imported above, so importable from here as before.


class PixelFrame(NamedTuple):
    """Per foreground pixel, all float64 but the indices: image ``b``, row
    ``i``, column ``j``, intrinsics, depth ``z``, view-space position ``x``
    (N, 3), unit view vector ``view`` (toward the camera) and the unit normal
    ``n`` turned toward the camera (a missing normal faces it)."""

    b: torch.Tensor
    i: torch.Tensor
    j: torch.Tensor
    fx: torch.Tensor
    fy: torch.Tensor
    cx: torch.Tensor
    cy: torch.Tensor
    z: torch.Tensor
    x: torch.Tensor
    view: torch.Tensor
    n: torch.Tensor

    def take(self, rows) -> "PixelFrame":
        """The frame of a subset of its pixels."""
        return PixelFrame(*(f[rows] for f in self))


def pixel_frame(idx, H, W, z, normals, K) -> PixelFrame:
    """The :class:`PixelFrame` of the pixels with flat indices ``idx`` into
    (B, H, W); ``z`` is the float64 depth (B, 1, H, W)."""
    b_img, rem = idx // (H * W), idx % (H * W)
    i, j = rem // W, rem % W
    Kd = K.double()
    fx, fy, cx, cy = Kd[b_img, 0, 0], Kd[b_img, 1, 1], Kd[b_img, 0, 2], Kd[b_img, 1, 2]
    zz = z.reshape(-1)[idx]
    x = torch.stack([(j + 0.5 - cx) / fx * zz, -(i + 0.5 - cy) / fy * zz, -zz], 1)  # view-space position
    view = -x / x.norm(dim=1, keepdim=True)
    n = normals.double().permute(0, 2, 3, 1).reshape(-1, 3)[idx]
    n_len = n.norm(dim=1, keepdim=True)
    # no normal (shorter than NORMAL_MIN_LENGTH: zero or NaN): face the camera
    n = torch.where(n_len > NORMAL_MIN_LENGTH, n / n_len.clamp_min(NORMAL_LENGTH_FLOOR), view)
    n = torch.where((n * view).sum(1, keepdim=True) < 0, -n, n)
    return PixelFrame(b_img, i, j, fx, fy, cx, cy, zz, x, view, n)


def pixel_noise(i, j):
    """Two per-pixel offsets in (0, 1) from the 4x4 ordered pattern: a rotation
    of the direction set and a jitter of the step positions."""
    bayer = torch.tensor(BAYER4, dtype=torch.float64, device=i.device)
    return (bayer[i % 4, j % 4] + 0.5) / 16, (bayer[(i + 2) % 4, (j + 1) % 4] + 0.5) / 16


def cosine_directions(count, rot, n):
    """(N, count, 3) directions cosine-distributed about unit normals n (N, 3):
    a Fibonacci disk lifted to the hemisphere (Malley's method), turned by
    the per-pixel rotation ``rot`` (radians, (N,))."""
    t_axis, b_axis = tangent_frames(n)
    m = torch.arange(count, device=n.device, dtype=torch.float64)
    r = torch.sqrt((m + 0.5) / count)[None, :, None]
    phi = m[None] * GOLDEN_ANGLE + rot[:, None]
    return (r * torch.cos(phi)[..., None]) * t_axis[:, None] + (r * torch.sin(phi)[..., None]) * b_axis[:, None] + \
        torch.sqrt((1 - r * r).clamp(min=0)) * n[:, None]


def edge_aware_blur(ao, depth, normals, radius):
    """5x5 blur with taps (1, 2, 2, 2, 1) / 8 per axis, which weighs every
    residue mod 4 equally and so averages out the 4x4 rotation pattern;
    taps across depth edges (|dz| >> radius / 4) or creases (normals apart)
    are dropped. NaN (background) never contributes.

    The fused kernel for float64 ``ao`` where one serves the device (bitwise
    the same), else :func:`edge_aware_blur_torch`.

    Args:
        ao: (B, 1, H, W) per-pixel estimate, NaN (non-finite) on background.
        depth: (B, 1, H, W); normals: (B, 3, H, W); radius: the AO radius.

    Returns:
        (B, 1, H, W) float64 (ao's dtype promoted), background as in ``ao``.
    """
    return kernels.edge_aware_blur(ao, depth, normals, radius)


def edge_aware_blur_torch(ao, depth, normals, radius):
    """The readable torch spec of :func:`edge_aware_blur` (same arguments and
    result) and its kernel's oracle: a Python loop over the 25 taps, tensors
    over pixels."""
    B, _, H, W = ao.shape
    tap = torch.tensor(BLUR_TAPS, dtype=torch.float64, device=ao.device) / BLUR_TAP_SUM
    z = depth.double()
    n = normals.double()
    valid = torch.isfinite(ao)
    a0 = torch.where(valid, ao, torch.zeros_like(ao))
    pad = (2, 2, 2, 2)
    ap = F.pad(a0, pad)
    vp = F.pad(valid.double(), pad)
    zp = F.pad(torch.where(valid, z, torch.zeros_like(z)), pad)
    np_ = F.pad(n, pad)
    acc = torch.zeros_like(a0)
    wsum = torch.zeros_like(a0)
    sigma = radius / BLUR_SIGMA_DIVISOR
    for dy in range(5):
        for dx in range(5):
            sl = (slice(None), slice(None), slice(dy, dy + H), slice(dx, dx + W))
            w = tap[dy] * tap[dx] * vp[sl]
            w = w * torch.exp(-((zp[sl] - z) / sigma) ** 2)
            # The crease weight c^8 as three squarings: torch's `c ** 8` takes
            # its SIMD lanes and its loop tails from two pow implementations
            # (1 ulp apart on ~2 % of inputs), so its result would depend on
            # where a pixel falls in the thread split.
            c = (np_[sl] * n).sum(1, keepdim=True).clamp(min=0)
            c = c * c
            c = c * c
            w = w * (c * c)
            acc += w * ap[sl]
            wsum += w
    return torch.where(valid, acc / wsum.clamp_min(BLUR_WEIGHT_FLOOR), ao)


def prepare(depth, normals, K, radius, who):
    """Validate the inputs of a screen-space method; estimate normals from
    depth when none are given. Returns (normals, K (B, 3, 3), radius)."""
    check_depth(depth)
    if normals is not None:
        check_normals(normals, depth)
    if K is None:
        raise ValueError(f"{who} needs `K`, the (3, 3) or (B, 3, 3) intrinsics")
    K = check_K(K, depth)
    radius = check_radius(radius, who)
    if normals is None and radius > 0:
        normals = normals_from_depth(depth, K)
    elif normals is not None:
        normals = usable_normals(normals, depth, K)  # zero, tiny and huge normals: as the conventions say
    return normals, K, radius


@one_torch_thread()  # image-sized passes: on a busy machine a parallel region waits a time slice
def depth_noise(depth: torch.Tensor) -> torch.Tensor:
    """Each pixel's depth noise, a standard deviation in scene units, estimated from the depth itself.

    On a plane 1 / depth is affine in the pixel coordinates, so its second
    difference along a row or a column is 0 (up to rounding), on a smooth curved
    surface it varies slowly, and on noisy depth of std sigma it has std
    sqrt(6) sigma / z^2. Per block of :data:`~vsao_torch.constants.NOISE_BLOCK`
    pixels and axis, the median absolute deviation of ``z^2 x second difference``
    from its block median, over ``NOISE_MAD sqrt(6)``, averaged over the two axes;
    then one law per image, sigma = c z^2, c the median over the blocks of
    sigma_block / z_block^2 (noise is in every block, pixel-scale geometry in few). Differences that reach across a depth edge (a neighbour
    :data:`~vsao_torch.constants.NOISE_EDGE` of the depth away) or a hole take no
    part, and the few across creases do not move a median. Below
    :data:`~vsao_torch.constants.NOISE_FLOOR` of the depth it is 0: rendered
    depth has none (no bias then, bit for bit).

    Args:
        depth: (B, 1, H, W), background <= 0 or non-finite.
    Returns:
        (B, 1, H, W) float64, 0 on background and where no noise is measured.
    """
    z = depth.detach().double()
    fg = foreground(z)
    B, _, H, W = z.shape
    nan = math.nan
    zs = torch.where(fg, z, torch.full_like(z, nan))[:, 0]
    d2 = torch.full((B, 2, H, W), nan, dtype=torch.float64, device=z.device)

    def second(a, b, c):  # z_b^2 times the second difference of 1 / z; NaN across an edge or a hole
        jump = torch.maximum((a - b).abs(), (c - b).abs()) > NOISE_EDGE * b
        d = (1 / a - 2 / b + 1 / c) * (b * b)
        return torch.where(jump, torch.full_like(d, nan), d)  # NaN (a hole) fails both tests: stays NaN

    d2[:, 0, :, 1:-1] = second(zs[:, :, :-2], zs[:, :, 1:-1], zs[:, :, 2:])
    d2[:, 1, 1:-1, :] = second(zs[:, :-2, :], zs[:, 1:-1, :], zs[:, 2:, :])
    k = NOISE_BLOCK
    Hb, Wb = -(-H // k), -(-W // k)
    if B * Hb * Wb == 0:
        return torch.zeros_like(z)
    blocks = F.pad(d2, (0, Wb * k - W, 0, Hb * k - H), value=nan)
    blocks = blocks.reshape(B, 2, Hb, k, Wb, k).permute(0, 1, 2, 4, 3, 5).reshape(B, 2, Hb, Wb, k * k)
    mad = (blocks - blocks.nanmedian(-1, keepdim=True).values).abs().nanmedian(-1).values
    block_sigma = (mad / (NOISE_MAD * math.sqrt(6))).nanmean(1)  # (B, Hb, Wb); NaN: a block with no difference
    zb = F.pad(zs, (0, Wb * k - W, 0, Hb * k - H), value=nan).reshape(B, Hb, k, Wb, k).permute(0, 1, 3, 2, 4)
    zb = zb.reshape(B, Hb, Wb, k * k).nanmedian(-1).values
    # One noise law per image, sigma = c z^2 (both sensors' axial noise grows as z^2), c the median over
    # its blocks: a sensor's noise is in every block, the geometry a clean render shows at the pixel scale
    # (a small sphere's varying curvature, a crease's block) in a few, which the median does not see.
    c = (block_sigma / (zb * zb)).reshape(B, -1).nanmedian(-1).values
    c = torch.nan_to_num(c, nan=0.0).view(B, 1, 1, 1)
    zz = torch.where(fg, z, torch.zeros_like(z))
    sigma = c * zz * zz
    return torch.where(fg & (sigma >= NOISE_FLOOR * zz), sigma, torch.zeros_like(sigma))


@one_torch_thread()
def sensor_inputs(depth, normals, radius, bias):
    """What the march reads from sensor depth: ``(origin_depth, normals)``.

    Where :func:`depth_noise` measures noise sigma (RGB-D depth; not rendered
    depth, where both come back as they are, bit for bit):

    - the normals are averaged over a (2 h + 1)^2 window (h =
      :data:`~vsao_torch.constants.SENSOR_NORMAL_HALF`), each neighbour weighed
      by exp(-(dz / (R / BLUR_SIGMA_DIVISOR))^2) as the blur weighs depth, so
      no surface across an edge leans in: a normal estimated from noisy depth
      tilts by tens of degrees and sends the low rays into its own surface;
    - the ray origins start ``bias * sigma`` nearer the camera on their pixel's
      line of sight (``origin_depth``; the voxels stay at ``depth``): the
      columns the first steps cross hold that surface up to a few sigma nearer.

    The march kernels read ``origin_depth`` as their depth input (the pixel
    frame, the lift), so every traversal, the soft march and the kernels lift
    by the same values, computed once here. ``bias`` 0 turns it off. The noise
    estimate and the averaging weights are statistics of the input, held fixed
    (detached) for the soft march's gradient, as the fitted voxel range is; the
    gradient reaches the depth through the origins and the normals through
    their average.

    Args:
        depth: (B, 1, H, W); normals: (B, 3, H, W) as :func:`prepare` returns
            them; radius: R; bias: lift in sigmas (``OrientedPreset.sensor_bias``).
    """
    if not bias:
        return depth, normals
    sigma = depth_noise(depth)
    noisy = sigma > 0
    if not bool(noisy.any()):
        return depth, normals
    B, _, H, W = depth.shape
    z = depth.detach().double()
    fg = foreground(z)
    zz = torch.where(fg, z, torch.zeros_like(z))
    n = torch.where(fg, normals.double(), torch.zeros_like(normals.double()))
    h = SENSOR_NORMAL_HALF
    pad = (h, h, h, h)
    zp, vp, npad = F.pad(zz, pad), F.pad(fg.double(), pad), F.pad(n, pad)
    acc = torch.zeros_like(n)
    s = radius / BLUR_SIGMA_DIVISOR
    for dy in range(2 * h + 1):
        for dx in range(2 * h + 1):
            sl = (slice(None), slice(None), slice(dy, dy + H), slice(dx, dx + W))
            acc += vp[sl] * torch.exp(-((zp[sl] - zz) / s) ** 2) * npad[sl]
    length = acc.norm(dim=1, keepdim=True)
    smooth = acc / length.clamp_min(NORMAL_LENGTH_FLOOR)  # float64: the march widens normals to it anyway
    normals = torch.where(noisy & (length > NORMAL_MIN_LENGTH), smooth, normals)
    # at most half the depth: a map of pure noise (sigma ~ depth) keeps its pixels in front of the camera
    lift = torch.minimum(bias * sigma, 0.5 * zz)
    origin = torch.where(noisy, depth.double() - lift, depth.double())
    return origin, normals


def tone(ao, gain: float = 1.0, exponent: float = 1.0):
    r"""The presets' tone curve on accessibility in [0, 1] (NaN stays NaN):
    :math:`A' = \max(0, 1 - g (1 - A))^p`, gain g on the occlusion, exponent p;
    g = p = 1 returns ``ao`` itself (bit for bit). The gradient is finite at
    A' = 0 for any p > 0 (0 there: the clamp holds it)."""
    if gain == 1 and exponent == 1:
        return ao
    base = (1 - gain * (1 - ao)).clamp(min=0)
    if exponent == 1:
        return base
    lifted = base.clamp(min=torch.finfo(base.dtype).tiny) ** exponent  # p x^(p-1) finite where it is used
    return torch.where(base > 0, lifted, base)


def finish(ao, depth):
    """Background (NaN) to 1, clamped to [0, 1], in the depth's dtype."""
    return torch.where(torch.isnan(ao), torch.ones_like(ao), ao).clamp(0, 1).to(depth.dtype)


def foreground_indices(depth) -> torch.Tensor:
    """Flat indices into (B, H, W) of the foreground pixels."""
    return foreground(depth).reshape(-1).nonzero().squeeze(1)


def run_per_pixel(depth, normals, K, per_chunk):
    """``per_chunk(idx, frame)`` -> (N,) float64 over chunks of foreground
    pixels; returns (B, 1, H, W) float64 with NaN on background."""
    B, _, H, W = depth.shape
    z = depth.double()
    out = torch.full((B * H * W,), float("nan"), dtype=torch.float64, device=depth.device)
    for idx in foreground_indices(z).split(CHUNK):
        out[idx] = per_chunk(idx, pixel_frame(idx, H, W, z, normals, K))
    return out.view(B, 1, H, W)


class Surface:
    """Per-pixel view-space positions and oriented normals of a batch, for
    reconstructing the surface under any screen position: the tangent plane
    of the nearest pixel, intersected with the position's camera ray (a
    plane is reconstructed exactly)."""

    def __init__(self, depth, normals, K):
        B, _, H, W = depth.shape
        self.B, self.H, self.W = B, H, W
        z = depth.double()
        self.idx = foreground_indices(z)
        n_rows = B * H * W + 1  # the last row: off-image / background
        dev = depth.device
        self.frame = frame = pixel_frame(self.idx, H, W, z, normals, K)
        x, n = frame.x, frame.n
        self.P = torch.zeros(n_rows, 3, dtype=torch.float64, device=dev)
        self.N = torch.zeros_like(self.P)
        self.valid = torch.zeros(n_rows, dtype=torch.bool, device=dev)
        self.P[self.idx], self.N[self.idx], self.valid[self.idx] = x, n, True
        # How far the tangent-plane depth may move from the pixel's own depth:
        # across 0.71 px a plane's depth moves by about
        # 0.71 * z^2 |n_xy| / (f |P . n|); 1.5x that, with |P . n| >= 0.05 |P|
        # so grazing pixels do not extrapolate without bound.
        zz = -x[:, 2]
        pn = (x * n).sum(1).abs().clamp_min(0.05 * x.norm(dim=1))
        self.bound = torch.zeros(n_rows, dtype=torch.float64, device=dev)
        self.bound[self.idx] = 1.5 * LIFT_PIXELS * zz ** 2 * n[:, :2].norm(dim=1) / \
            (torch.minimum(frame.fx, frame.fy) * pn)
        n_img = torch.zeros(B * H * W, 3, dtype=torch.float64, device=dev)
        n_img[self.idx] = n
        self.normals = n_img.view(B, H, W, 3).permute(0, 3, 1, 2)

    def at(self, b_img, u, v, fx, fy, cx, cy):
        """Surface points under screen positions (u, v) (pixels, shape (N, k)):
        returns positions (N, k, 3) and a validity mask (N, k)."""
        H, W = self.H, self.W
        ju, iv = torch.floor(u), torch.floor(v)
        inside = (ju >= 0) & (ju < W) & (iv >= 0) & (iv < H)
        row = torch.where(inside, b_img[:, None] * (H * W) + iv.clamp(0, H - 1).long() * W + ju.clamp(0, W - 1).long(),
                          torch.full_like(ju, H * W * self.B).long())
        valid = self.valid[row]
        Pc, Nc, bound = self.P[row], self.N[row], self.bound[row]
        d = torch.stack([(u - cx[:, None]) / fx[:, None], -(v - cy[:, None]) / fy[:, None], -torch.ones_like(u)], -1)
        zc = -Pc[..., 2]
        t = (Pc * Nc).sum(-1) / (d * Nc).sum(-1)  # ray d meets the tangent plane at depth t (d.z = -1)
        t = torch.where(torch.isfinite(t), t, zc)
        t = torch.minimum(torch.maximum(t, zc - bound), zc + bound)
        return t[..., None] * d, valid


def peer_ao_torch(name, depth, normals, K, radius, **params):
    """The torch oracle of the peers' kernels (:func:`vsao_torch.kernels.peer_ao`): raw
    (pre-blur) AO of peer ``name`` ("ssao", "hbao", "gtao", "vbao"), its ``<name>_per_pixel``
    body run with ``params`` over chunks of the foreground pixels of a :class:`Surface`.

    Args: depth (B, 1, H, W); normals (B, 3, H, W) as :func:`prepare` returns them; K (B, 3, 3);
    radius > 0. Returns (ao (B, 1, H, W) float64, NaN on background; the oriented normals
    (B, 3, H, W) float64 the blur reads, :attr:`Surface.normals`)."""
    from .gtao import gtao_per_pixel  # the methods import this module: import on call
    from .hbao import hbao_per_pixel
    from .ssao import ssao_per_pixel
    from .vbao import vbao_per_pixel

    per_pixel = {"ssao": ssao_per_pixel, "hbao": hbao_per_pixel, "gtao": gtao_per_pixel,
                 "vbao": vbao_per_pixel}[name]
    surf = Surface(depth, normals, K)
    B, _, H, W = depth.shape
    out = torch.full((B * H * W,), float("nan"), dtype=torch.float64, device=depth.device)
    rows = torch.arange(surf.idx.numel(), device=depth.device)
    for chunk in rows.split(CHUNK):
        out[surf.idx[chunk]] = per_pixel(surf, surf.frame.take(chunk), radius, **params)
    return out.view(B, 1, H, W), surf.normals


def facing_normals(depth, normals, K):
    """(B, 3, H, W) float64: the unit normals of :func:`pixel_frame` (turned toward the camera,
    a missing one facing it), zero on background, as :attr:`Surface.normals`: what the blur reads
    after a kernel that returns the raw AO alone."""
    B, _, H, W = depth.shape
    z = depth.double()
    idx = foreground_indices(z)
    n_img = torch.zeros(B * H * W, 3, dtype=torch.float64, device=depth.device)
    n_img[idx] = pixel_frame(idx, H, W, z, normals, K).n
    return n_img.view(B, H, W, 3).permute(0, 3, 1, 2)


def run_peer(depth, normals, K, radius, blur, who, **params):
    """Validate, compute the raw AO of peer ``who`` with ``params`` (:func:`vsao_torch.kernels.peer_ao`:
    the fused kernel where one serves, else :func:`peer_ao_torch`), blur, and return AO in the
    depth's dtype: the body every peer (SSAO, HBAO, GTAO, VBAO) shares."""
    normals, K, radius = prepare(depth, normals, K, radius, who)
    if radius == 0:  # nothing lies within distance 0
        return torch.ones_like(depth)
    ao, facing = kernels.peer_ao(who, depth, normals, K, radius, **params)
    if blur:
        if facing is None:  # a kernel that returns the raw AO alone
            facing = facing_normals(depth, normals, K)
        ao = edge_aware_blur(ao, depth, facing, radius)
    return finish(ao, depth)


class ScreenAOModule(nn.Module):
    """Module form of a screen-space AO function: ``radius`` and the keyword
    arguments are fixed at construction.

    Shape: depth (B, 1, H, W), normals (B, 3, H, W) or None, K (3, 3) or (B, 3, 3) -> (B, 1, H, W).
    """

    _fn = None

    def __init__(self, radius: float, **kwargs):
        super().__init__()
        self.radius, self.kwargs = radius, kwargs

    def forward(self, depth, normals=None, K=None):
        return type(self)._fn(depth, normals, K, radius=self.radius, **self.kwargs)

    def extra_repr(self):
        return f"radius={self.radius!r}" + "".join(f", {k}={v!r}" for k, v in self.kwargs.items())


def ray_lift(f, bin_size, radius, directions, steps=None):
    """How far above its surface, along the normal, each pixel's rays start:
    far enough that no point on them lands in the bin of the surface under
    it, as a pixel column stores it (the bin at the pixel centre, up to half
    a pixel diagonal from where a ray crosses the column).

    A lift h along n puts the origin D = h * rz / (n . r) in depth in front of
    the tangent plane on its own line of sight (r: unit ray to the pixel, rz
    = depth / distance). Across 0.71 pixel the plane's depth moves by
    0.71 * depth^2 * |n_xy| / (fx * c), c = depth * (n . r) / rz being the
    plane's distance from the camera. D = 1.05 bins + that slope takes

        h = 1.05 * bin * (n . r) / rz + 0.71 * (depth / fx) * |n_xy|,

    so the slope part is 0.71 of a pixel's footprint at most, whatever the
    incidence. (Taking D itself as h, as if the lift were along r, overshoots
    by 1 / (n . r): at grazing incidence, n . r -> 0, the rays of a floor
    started up to R / 4 above it, inside whatever stands on it, and its
    contact shadows came out far too dark.) Nothing is capped: a lift of a
    footprint past R / 4 only arises where a pixel spans more than about R / 3,
    and a smaller one there lets a surface see itself.

    ``steps`` (the step march) adds the half step: a step tests the depths from
    halfway back to the previous point in its own column, so a ray heading
    toward the camera tests up to ``0.5 * (R / steps) * w_z`` behind its
    point, while its clearance above the plane grows by ``(w . n) / c`` per
    unit depth. For the lowest ray of the set (w . n = mu = sqrt(0.5 / M),
    the rim of the Fibonacci disk) turned most toward the camera
    (w_z = mu n_z + sqrt(1 - mu^2) |n_xy|), the shortfall in height is
    ``max(0, 0.5 * w_z * (n . r) / rz - mu) * R / steps``; it is 0 facing the
    camera and at grazing incidence. The exact traversal needs no such term.

    Args:
        f: the :class:`~vsao_torch.methods.screen.PixelFrame` of N pixels;
            bin_size: (N,) their bin depth; radius: R; directions: M;
            steps: S, or None for the exact traversal.
    Returns:
        (N,) float64 lift along each pixel's normal.
    """
    rz = f.z / f.x.norm(dim=1)
    cos_view = (f.n * f.view).sum(1)  # n . r >= 0: n faces the camera
    # |n_xy| = sqrt(1 - n_z^2), with gradient 0 (not sqrt's infinite one) where
    # a normal faces along the view axis: the soft march differentiates this
    n_xy2 = (1 - f.n[:, 2] ** 2).clamp(min=0)
    n_xy = torch.where(n_xy2 > 0, torch.where(n_xy2 > 0, n_xy2, torch.ones_like(n_xy2)).sqrt(), torch.zeros_like(n_xy2))
    lift = LIFT_BINS * bin_size * cos_view / rz + LIFT_PIXELS * (f.z / f.fx) * n_xy
    if steps is not None:
        mu = math.sqrt(0.5 / directions)
        w_z = mu * f.n[:, 2] + math.sqrt(1 - mu * mu) * n_xy
        lift = lift + (0.5 * w_z * cos_view / rz - mu).clamp(min=0) * (radius / steps)
    return lift


def pull_back_lift(f, lift, table, near_b, bin_size, H, W, NW):
    """``lift`` (N,), times :data:`~vsao_torch.constants.LIFT_PULLBACK` where the
    lifted origin lies in a set bin of the column it projects into: the tangent
    plane the lift clears models the surface across half a pixel only, so an
    origin in solid marks a concave spot (a neighbouring column's solid at the
    pixel's own depth, under an overhang), where every ray would be blocked at
    its first step. ``table``: the voxels pixel-major, row b H W + i W + j of NW
    int32 words first (the pyramid's level 0 too); near_b, bin_size (N,)."""
    o = f.x + lift[:, None] * f.n
    u, v, oz, in_front = project(o[:, None, :], f.fx, f.fy, f.cx, f.cy, f.z)
    jj, ii, bo = torch.floor(u[:, 0]), torch.floor(v[:, 0]), torch.floor((oz[:, 0] - near_b) / bin_size)
    inside = in_front[:, 0] & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W) & (bo >= 0) & (bo <= NW * 32 - 1)
    zero = torch.zeros_like(bo)
    row = f.b * (H * W) + torch.where(inside, ii, zero).long() * W + torch.where(inside, jj, zero).long()
    bo = torch.where(inside, bo, zero).long()
    occupied = inside & (((table[row * NW + bo // 32] >> (bo % 32).int()) & 1) != 0)
    return torch.where(occupied, lift * LIFT_PULLBACK, lift)


class StepRays(NamedTuple):
    """The step march's rays of N pixels, shared by the hard torch march, the
    soft march and so the kernels' oracle: q_s = o + t_s w_m."""

    #: (N, 3) origins, lifted along the normal.
    origin: torch.Tensor
    #: (N, M, 3) cosine-distributed directions, rotated per pixel.
    dirs: torch.Tensor
    #: (N, S) jittered distances t_s = R (s + jitter) / S.
    ts: torch.Tensor


def step_rays(f, lift, radius, directions, steps) -> StepRays:
    """The rays of the step march from the pixels ``f`` lifted by ``lift`` (N,)
    along their normals: M directions rotated by the pixel's Bayer rank
    (:func:`pixel_noise`), S steps jittered by it."""
    o = f.x + lift[:, None] * f.n
    rot, jitter = pixel_noise(f.i, f.j)
    dirs = cosine_directions(directions, 2 * math.pi * rot, f.n)
    ts = radius * (torch.arange(steps, device=f.x.device, dtype=torch.float64)[None] + jitter[:, None]) / steps
    return StepRays(o, dirs, ts)


def half_back_depths(origin, qz):
    """Depth halfway back to each step's previous point (the origin for the
    first): a step covers the depths from there to its own, ``qz`` (..., S)
    with the pixel first."""
    lead = (-origin[:, 2]).reshape((-1,) + (1,) * (qz.dim() - 1)).expand(qz.shape[:-1] + (1,))
    return 0.5 * (torch.cat([lead, qz[..., :-1]], -1) + qz)


class ColumnRay(NamedTuple):
    """The fixed part of the exact traversals' rays, one (rays,) float64
    tensor a field: the columns of :func:`column_rays`'s ``fixed``, in order."""

    ox: torch.Tensor
    oy: torch.Tensor
    #: the origin's depth
    z0: torch.Tensor
    wx: torch.Tensor
    wy: torch.Tensor
    wz: torch.Tensor
    fx: torch.Tensor
    fy: torch.Tensor
    cx: torch.Tensor
    cy: torch.Tensor
    #: the voxel range's near end and bin depth of the ray's image
    near: torch.Tensor
    bin_size: torch.Tensor
    image: torch.Tensor
    #: where the ray stops: R, or in front of the camera
    t_end: torch.Tensor
    #: +1 where u grows along the ray, and v
    su: torch.Tensor
    sv: torch.Tensor


def cross_u(U, r: ColumnRay, inf):
    """The t where the ray crosses the vertical line u = U moving as ``r.su``
    says (inf: never): fx x(t) = (U - cx) z(t), linear in t."""
    slope = r.fx * r.wx + (U - r.cx) * r.wz
    return torch.where(r.su * slope > 0, ((U - r.cx) * r.z0 - r.fx * r.ox) / slope, inf)


def cross_v(V, r: ColumnRay, inf):
    """The t where the ray crosses the horizontal line v = V, as :func:`cross_u`."""
    slope = r.fy * r.wy + (r.cy - V) * r.wz
    return torch.where(r.sv * slope < 0, ((r.cy - V) * r.z0 - r.fy * r.oy) / slope, inf)


def column_rays(f, near, far, bins, radius, directions, table, H, W):
    """The rays of the exact traversals (DDA and pyramid), one row per ray
    (ray m of pixel n at n * M + m): what stays fixed along each, where it
    starts, and which start in front of the camera.

    Args:
        f: the :class:`PixelFrame` of N pixels; near, far: (B,) the voxel
            range; bins: bins per column; radius: R; directions: M; table:
            the voxels pixel-major, as :func:`pull_back_lift` reads them, of H x W images.
    Returns:
        ``(fixed, j, i, live)``: fixed (N M, 16) float64, the columns of a
        :class:`ColumnRay` (``ColumnRay(*fixed.unbind(1))``); j, i (N M,) the
        origin's column and row, as geometry.project; live (N M,) bool.
    """
    N, M = f.z.shape[0], directions
    near_b, bin_size = near[f.b], ((far - near) / bins)[f.b]
    lift = pull_back_lift(f, ray_lift(f, bin_size, radius, directions), table, near_b, bin_size, H, W, bins // 32)
    o = f.x + lift[:, None] * f.n
    rot, _ = pixel_noise(f.i, f.j)
    w = cosine_directions(directions, 2 * math.pi * rot, f.n).reshape(N * M, 3)
    wx, wy, wz = w.unbind(1)

    def per_ray(a):  # (N,) -> (N * M,)
        return a[:, None].expand(N, M).reshape(-1)

    ox, oy, z0 = per_ray(o[:, 0]), per_ray(o[:, 1]), per_ray(-o[:, 2])
    fx, fy, cx, cy = per_ray(f.fx), per_ray(f.fy), per_ray(f.cx), per_ray(f.cy)
    z_min = IN_FRONT * per_ray(f.z)
    t_end = torch.where(wz > 0, ((z0 - z_min) / wz).clamp(max=radius), torch.full_like(wz, radius))
    z_safe = torch.where(z0 > z_min, z0, torch.ones_like(z0))
    j = torch.floor(fx * ox / z_safe + cx)
    i = torch.floor(cy - fy * oy / z_safe)
    su = torch.sign(wx * z0 + ox * wz)
    sv = -torch.sign(wy * z0 + oy * wz)
    fixed = torch.stack([ox, oy, z0, wx, wy, wz, fx, fy, cx, cy, per_ray(near_b), per_ray(bin_size),
                         per_ray(f.b).double(), t_end, su, sv], 1)
    return fixed, j, i, z0 > z_min  # a ray starting behind the camera sees nothing
