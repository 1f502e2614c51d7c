"""Voxel-space ambient occlusion (Penmatsa, Nichols, Wyman): AO from occupancy
counts in the screen-space voxel buffer.

The poster voxelizes the scene solidly (Eisemann and Decoret 2008); from a
depth map the ``poster`` preset takes everything behind each visible surface
as filled (``thickness=None``), which gives the look the poster describes:
open surfaces a medium grey (half the box is solid), edges lighter.

For a pixel p in depth bin b_p, the poster samples the box of
``P x P`` pixels and ``D`` bins centred on its voxel (default 7 x 7 x 33)
and estimates the occluded fraction of the AO integral by the fraction of
sampled voxels that are set:

    A(p) = 1 - (set voxels in the box, p's own excluded) / (voxels sampled)

Neighbours outside the image are not sampled. Along depth the box always has
D bins: bins in front of bin 0 are empty (nothing lies nearer than the range
starts) and bins past the last repeat the column's last bin (a column solid to
the far end stays solid), so the near and far ends of the range need no
special care. Set voxels are counted per neighbour by ANDing its
packed words with the mask of bins ``b_p - D//2 .. b_p + D//2`` and summing a
popcount table over the result. Only foreground pixels are computed.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ._checks import check_count, check_depth, check_K, check_normals, check_radius
from .camera import tangent_frames
from .voxelize import _check_bins, _pack_bins, bin_range_masks, depth_bins, fit_depth_range, popcount

__all__ = ["voxel_ao", "mesh_voxel_ao", "VoxelAO", "PRESETS", "box_counts", "fit_voxel_range"]

#: Named settings.
#:
#: ``poster``: the poster's unoriented box count: 128 bins, 7 x 7 x 33 box,
#: solid behind each surface. Kept as the baseline.
#:
#: ``fast``, ``balanced``, ``accurate``: oriented, world-scaled voxel AO (see
#: :func:`voxel_ao`): ``directions`` cosine-distributed rays per pixel marched
#: in ``steps`` through the packed voxels to ``radius``, bins of
#: ``radius / bins_per_radius``, ``thickness`` (in units of radius) filled
#: behind depth-only surfaces, and an edge-aware 5x5 blur that merges the 16
#: per-pixel rotations of the direction set.
PRESETS = {
    "poster": dict(bins=128, window=(7, 33), thickness=None),
    "fast": dict(directions=6, steps=6, bins_per_radius=12, thickness=0.5, blur=True),
    "balanced": dict(directions=12, steps=10, bins_per_radius=24, thickness=0.5, blur=True),
    "accurate": dict(directions=24, steps=16, bins_per_radius=48, thickness=0.5, blur=True),
}


def _check_window(window):
    ok = (isinstance(window, (tuple, list)) and len(window) == 2
          and all(isinstance(w, int) and w >= 1 and w % 2 == 1 for w in window))
    if not ok:
        raise ValueError(f"`window` must be (pixels, bins), two odd positive integers, e.g. (7, 33); got {window!r}")
    return tuple(window)


def box_counts(voxels: torch.Tensor, bins_idx: torch.Tensor, window=(7, 33)):
    """Set and sampled voxel counts in each foreground pixel's box.

    Args:
        voxels: (B, NW, H, W) int32 packed voxels.
        bins_idx: (B, 1, H, W) int64 bin of each pixel's own voxel, -1 = none.
        window: (pixels, bins) box size, both odd.

    Returns:
        ``(set, sampled)``: (B, 1, H, W) int64 counts, the pixel's own voxel
        excluded from both; 0 where ``bins_idx`` is -1.
    """
    P, D = _check_window(window)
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


# 4x4 ordered-dither ranks: neighbouring pixels get far-apart rotations, and
# any 4x4 block holds each of the 16 exactly once.
_BAYER4 = ((0, 8, 2, 10), (12, 4, 14, 6), (3, 11, 1, 9), (15, 7, 13, 5))
_GOLDEN_ANGLE = math.pi * (3 - math.sqrt(5))


def _pixel_noise(i, j):
    """Two per-pixel offsets in (0, 1) from the 4x4 ordered pattern: a rotation
    of the direction set and a jitter of the step positions."""
    bayer = torch.tensor(_BAYER4, dtype=torch.float64, device=i.device)
    return (bayer[i % 4, j % 4] + 0.5) / 16, (bayer[(i + 2) % 4, (j + 1) % 4] + 0.5) / 16


def _cosine_directions(count, rot, n):
    """(N, count, 3) directions cosine-distributed about unit normals n (N, 3):
    a Fibonacci disk lifted to the hemisphere (Malley's method), turned by
    the per-pixel rotation ``rot`` (radians, (N,))."""
    t_axis, b_axis = tangent_frames(n)
    m = torch.arange(count, device=n.device, dtype=torch.float64)
    r = torch.sqrt((m + 0.5) / count)[None, :, None]
    phi = m[None] * _GOLDEN_ANGLE + rot[:, None]
    return (r * torch.cos(phi)[..., None]) * t_axis[:, None] + (r * torch.sin(phi)[..., None]) * b_axis[:, None] + \
        torch.sqrt((1 - r * r).clamp(min=0)) * n[:, None]


def fit_voxel_range(depth: torch.Tensor, radius: float, bins_per_radius: float, max_bins: int = 1024):
    """Voxel range and bin count that model only what the image needs.

    The range spans the foreground depths (0.1 % and 99.9 % quantiles, so a
    few stray pixels do not stretch it) widened by ``radius`` on both sides,
    since rays reach that far. Bins are ``radius / bins_per_radius`` deep,
    rounded up to a multiple of 32 and capped at ``max_bins`` (then coarser).
    Returns (near (B,), far (B,), bins).
    """
    z = depth.detach().double().flatten(1)
    near, far = [], []
    for row in z:
        fg = row[torch.isfinite(row) & (row > 0)]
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
    return near_t, far_t, _bins_for_span(float((far_t - near_t).max()), radius, bins_per_radius, max_bins)


def _bins_for_span(span: float, radius: float, bins_per_radius: float, max_bins: int = 1024) -> int:
    """Bins of depth radius / bins_per_radius over ``span``: a multiple of 32 in [32, max_bins]."""
    need = math.ceil(span / (radius / bins_per_radius))
    return int(min(max_bins, max(32, -(-need // 32) * 32)))


def _thickness_bins(thickness: float, near, far, bins: int) -> int:
    """A thickness in scene units as a whole number of bins (at least one)."""
    return max(1, math.ceil(float(thickness) / float(((far - near) / bins).min())))


def _oriented_ao(voxels, near, far, depth, normals, K, radius, directions, steps):
    """Accessibility of every foreground pixel by marching cosine-distributed
    rays through the packed voxels. Returns (B, 1, H, W) float64, NaN on background."""
    B, NW, H, W = voxels.shape
    bins = NW * 32
    dev = depth.device
    z = depth.double()
    fg = (torch.isfinite(z) & (z > 0)).reshape(-1)
    out = torch.full((B * H * W,), float("nan"), dtype=torch.float64, device=dev)
    table = torch.cat([voxels.permute(0, 2, 3, 1).reshape(-1), torch.zeros(NW, dtype=torch.int32, device=dev)])
    all_idx = fg.nonzero().squeeze(1)
    # Chunks of pixels keep each step's temporaries in cache (measured 3.4x
    # faster at 640x480 (balanced) than one pass); results do not depend on it.
    for idx in all_idx.split(_CHUNK):
        out[idx] = _march(idx, table, near, far, bins, NW, B, H, W, z, normals, K, radius, directions, steps)
    return out.view(B, 1, H, W)


_CHUNK = 4096


def _pixel_frame(idx, H, W, z, normals, K):
    """Per foreground pixel (flat indices ``idx``): image index, row, column,
    intrinsics, view-space position x, unit view vector (toward the camera)
    and the unit normal turned toward the camera (a missing normal faces it).
    All float64; shared by the VSAO march and the screen-space peers."""
    b_img, rem = idx // (H * W), idx % (H * W)
    i, j = rem // W, rem % W
    Kd = K.double()
    fx, fy, cx, cy = Kd[b_img, 0, 0], Kd[b_img, 1, 1], Kd[b_img, 0, 2], Kd[b_img, 1, 2]
    zz = z.reshape(-1)[idx]
    x = torch.stack([(j + 0.5 - cx) / fx * zz, -(i + 0.5 - cy) / fy * zz, -zz], 1)  # view-space position
    view = -x / x.norm(dim=1, keepdim=True)
    n = normals.double().permute(0, 2, 3, 1).reshape(-1, 3)[idx]
    n_len = n.norm(dim=1, keepdim=True)
    n = torch.where(n_len > 1e-6, n / n_len.clamp_min(1e-30), view)  # no normal: face the camera
    n = torch.where((n * view).sum(1, keepdim=True) < 0, -n, n)
    return b_img, i, j, fx, fy, cx, cy, zz, x, view, n


def _march(idx, table, near, far, bins, NW, B, H, W, z, normals, K, radius, directions, steps):
    """Visible fraction of the rays of the foreground pixels ``idx`` (flat indices)."""
    dev = z.device
    b_img, i, j, fx, fy, cx, cy, zz, x, view, n = _pixel_frame(idx, H, W, z, normals, K)
    near_b, bin_size = near[b_img], ((far - near) / bins)[b_img]
    # Start the rays above the surface, far enough that no point on them is
    # in the bin of the surface under it, as a pixel column stores it (at the
    # pixel centre, up to half a pixel diagonal away). A lift h along n puts a
    # point h * rz / (n . r) >= h * rz in depth in front of the surface on its
    # own pixel ray (r: unit ray, rz = depth / distance); across 0.71 pixel a
    # plane's depth moves by 0.71 * (depth / fx) * |n_xy| / n_z.
    n_z = n[:, 2].abs().clamp(min=0.05)
    slope = (1 - n[:, 2] ** 2).clamp(min=0).sqrt() / n_z
    # The slope part is capped at R / 4 (grazing views); the bin part never
    # is: where the 1024-bin cap makes bins deeper than R, a ray must still
    # leave its own bin, and then sees nothing nearer than a bin.
    rz = zz / x.norm(dim=1)
    bin_lift = 1.05 * bin_size / rz
    eps = torch.maximum((bin_lift + 0.71 * (zz / fx) * slope / rz).clamp(max=0.25 * radius), bin_lift)
    o = x + eps[:, None] * n
    rot, jitter = _pixel_noise(i, j)
    dirs = _cosine_directions(directions, 2 * math.pi * rot, n)
    ts = radius * (torch.arange(steps, device=dev, dtype=torch.float64)[None] + jitter[:, None]) / steps  # (N, S)
    empty = B * H * W
    span = 64  # bins tested per step at most: 3 words
    word_off = torch.arange(3, device=dev)
    visible = torch.zeros(idx.numel(), dtype=torch.float64, device=dev)
    for m in range(directions):
        q = o[:, None, :] + ts[..., None] * dirs[:, m, None, :]  # (N, S, 3)
        qz = -q[..., 2]
        in_front = qz > 1e-9
        qz_safe = torch.where(in_front, qz, torch.ones_like(qz))
        jj = torch.floor(fx[:, None] * q[..., 0] / qz_safe + cx[:, None])
        ii = torch.floor(cy[:, None] - fy[:, None] * q[..., 1] / qz_safe)
        inside = in_front & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W)
        bq = torch.floor((qz - near_b[:, None]) / bin_size[:, None])
        # A step covers the depths from halfway back to the previous point
        # (the ray origin for the first) to this point, in this point's column.
        prev_z = torch.cat([-o[:, 2:3], qz[:, :-1]], 1)
        b_half = torch.floor((0.5 * (prev_z + qz) - near_b[:, None]) / bin_size[:, None])
        lo = torch.minimum(b_half, bq)
        hi = torch.maximum(b_half, bq)
        lo = torch.maximum(lo, hi - (span - 1)).clamp(min=0)
        inside = inside & (hi >= 0) & (lo <= bins - 1)
        lo, hi = lo.long(), hi.long().clamp(max=bins - 1)
        row = torch.where(inside, b_img[:, None] * (H * W) + ii.long().clamp(0, H - 1) * W + jj.long().clamp(0, W - 1),
                          torch.full_like(lo, empty))
        words = (lo // 32)[..., None] + word_off
        masks = bin_range_masks(lo, hi, bins, words.clamp(max=NW - 1))
        masks = torch.where(words <= NW - 1, masks, torch.zeros_like(masks))
        hit = (popcount(table[row[..., None] * NW + words.clamp(max=NW - 1)] & masks).sum(-1) > 0) & inside
        visible += (~hit.any(1)).double()
    return visible / directions


def _edge_aware_blur(ao, depth, normals, radius):
    """5x5 blur with taps (1, 2, 2, 2, 1) / 8 per axis, which weighs every
    residue mod 4 equally and so averages out the 4x4 rotation pattern;
    taps across depth edges (|dz| >> radius / 4) or creases (normals apart)
    are dropped. NaN (background) never contributes."""
    B, _, H, W = ao.shape
    tap = torch.tensor([1.0, 2, 2, 2, 1], dtype=torch.float64, device=ao.device) / 8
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
    sigma = radius / 4
    for dy in range(5):
        for dx in range(5):
            sl = (slice(None), slice(None), slice(dy, dy + H), slice(dx, dx + W))
            w = tap[dy] * tap[dx] * vp[sl]
            w = w * torch.exp(-((zp[sl] - z) / sigma) ** 2)
            w = w * ((np_[sl] * n).sum(1, keepdim=True).clamp(min=0) ** 8)
            acc += w * ap[sl]
            wsum += w
    return torch.where(valid, acc / wsum.clamp_min(1e-12), ao)


def voxel_ao(depth: torch.Tensor, normals: torch.Tensor | None = None, K: torch.Tensor | None = None, *,
             radius: float | None = None, preset: str = "poster", near=None, far=None, bins: int | None = None,
             window=None, thickness="preset", voxels: torch.Tensor | None = None,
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
        preset: a name in :data:`PRESETS`.
        near, far: the voxel range (numbers or (B,) tensors). Default for
            ``poster``: each image's foreground min and max; for the
            oriented presets: :func:`fit_voxel_range`. Pass the camera's
            znear/zfar for the poster's grid literally.
        bins: depth bins per pixel, a multiple of 32 (default: the preset's,
            or for oriented presets from R and the range).
        window: ``poster`` only: (pixels, bins) box size, both odd.
        thickness: what is filled behind each visible surface of depth-only
            input: bins for ``poster``, scene units for the oriented presets
            (default 0.5 R); None = solid to the far end.
        voxels: (B, NW, H, W) int32 voxels made elsewhere, e.g. by
            :func:`~vsao_torch.voxelize.voxelize_mesh` (all layers of a
            mesh); then ``near`` and ``far`` must be the ones they were made with.
        directions, steps: override the preset's ray count and steps per ray.
        blur: override the preset's edge-aware blur (False shows the raw
            rotated-pattern estimate).

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``; background 1.

    Math:
        ``poster``: :math:`A(p) = 1 - N_{set}(p) / N_{sampled}(p)` over the
        7 x 7 x 33 box around p's voxel, p's own voxel excluded (1616 samples).

        Oriented presets estimate the AO integral of the conventions,
        :math:`A_R(x) = \frac{1}{\pi}\int_\Omega (1 - V_R(x, \omega))\,(\omega\cdot n)\,d\omega`,
        by Monte Carlo with M cosine-distributed directions (pdf
        :math:`\omega\cdot n/\pi` cancels the cosine, so each direction
        weighs 1/M): :math:`A \approx \frac{1}{M}\sum_m (1 - V_m)`. The
        visibility :math:`V_m` is read from the voxels: the ray from x
        (lifted one bin plus a pixel's slope off the surface, so an open
        plane never sees itself and gives exactly 1) is cut into S steps up
        to R; each step projects to a pixel column and covers a bin range,
        and the ray is blocked when popcount(column words & range mask) > 0
        at any step. The cubic count of the poster becomes a count along the
        rays inside the hemisphere, which is why open surfaces read 1 and
        creases darken like the reference. Counts are integers, so there is
        no useful gradient.
    """
    if preset not in PRESETS:
        raise ValueError(f"`preset` must be one of {sorted(PRESETS)}, got {preset!r}")
    check_depth(depth)
    if normals is not None:
        check_normals(normals, depth)
    if K is not None:
        K = check_K(K, depth)
    cfg = dict(PRESETS[preset])
    if "window" not in cfg:
        if blur is not None:
            cfg["blur"] = bool(blur)
        return _voxel_ao_oriented(depth, normals, K, radius, cfg, near, far, bins, thickness, voxels,
                                  directions, steps, preset)
    bins = cfg["bins"] if bins is None else bins
    window = _check_window(cfg["window"] if window is None else window)
    _check_bins(bins)
    if near is None or far is None:
        if voxels is not None:
            raise ValueError("`voxels` given: pass the `near` and `far` they were made with")
        fit_near, fit_far = fit_depth_range(depth)
        near = fit_near if near is None else near
        far = fit_far if far is None else far
        # Widen a degenerate range (one depth everywhere) so the bins exist.
        far = torch.as_tensor(far, dtype=torch.float64, device=depth.device)
        near = torch.as_tensor(near, dtype=torch.float64, device=depth.device)
        far = torch.where(far > near, far, near * (1 + 1e-6) + 1e-12)
    if voxels is not None:
        bins = _check_voxels(voxels, depth)
    k = depth_bins(depth, near, far, bins)
    if voxels is None:
        voxels = _pack_bins(k, bins, cfg["thickness"] if thickness == "preset" else thickness)
    set_n, sampled = box_counts(voxels | _pack_bins(k, bins, 1), k, window)
    occluded = set_n.double() / sampled.clamp(min=1).double()
    ao = torch.where(k >= 0, 1 - occluded, torch.ones_like(occluded))
    return ao.to(depth.dtype)


def _check_voxels(voxels, depth) -> int:
    B, _, H, W = depth.shape
    if not isinstance(voxels, torch.Tensor) or voxels.dtype != torch.int32 or voxels.dim() != 4 \
            or voxels.shape[0] != B or voxels.shape[2:] != (H, W):
        got = f"{voxels.dtype} {tuple(voxels.shape)}" if isinstance(voxels, torch.Tensor) else type(voxels).__name__
        raise ValueError(f"`voxels` must be int32 of shape (B, NW, H, W) = ({B}, NW, {H}, {W}), got {got}")
    if voxels.device != depth.device:
        raise ValueError(f"`voxels` is on {voxels.device} but depth is on {depth.device}")
    return voxels.shape[1] * 32


def _voxel_ao_oriented(depth, normals, K, radius, cfg, near, far, bins, thickness, voxels, directions, steps,
                       preset):
    if K is None:
        raise ValueError(f"preset {preset!r} needs `K`, the (3, 3) or (B, 3, 3) intrinsics")
    radius = check_radius(radius, f"preset {preset!r}")
    if radius == 0:  # nothing lies within distance 0
        return torch.ones_like(depth)
    directions = cfg["directions"] if directions is None else directions
    steps = cfg["steps"] if steps is None else steps
    check_count(directions, "directions")
    check_count(steps, "steps")
    if normals is None:
        from .render import normals_from_depth

        normals = normals_from_depth(depth, K)
    B = depth.shape[0]
    if voxels is None and near is None and far is None and B > 1:
        # Each image gets its own fitted range and bin count, so that a batch
        # gives exactly what its images give one by one.
        return torch.cat([_voxel_ao_oriented(depth[b:b + 1], normals[b:b + 1], K[b:b + 1], radius, cfg, None, None,
                                             bins, thickness, None, directions, steps, preset) for b in range(B)])
    if voxels is not None:
        if near is None or far is None:
            raise ValueError("`voxels` given: pass the `near` and `far` they were made with")
        bins = _check_voxels(voxels, depth)
    else:
        if near is None or far is None:
            fit_near, fit_far, fit_bins = fit_voxel_range(depth, radius, cfg["bins_per_radius"])
            near = fit_near if near is None else near
            far = fit_far if far is None else far
            bins = fit_bins if bins is None else bins
        elif bins is None:
            span = float(torch.as_tensor(far, dtype=torch.float64).max() - torch.as_tensor(near, dtype=torch.float64).min())
            bins = _bins_for_span(span, radius, cfg["bins_per_radius"])
    _check_bins(bins)
    near_t = torch.as_tensor(near, dtype=torch.float64, device=depth.device).reshape(-1).expand(B).contiguous()
    far_t = torch.as_tensor(far, dtype=torch.float64, device=depth.device).reshape(-1).expand(B).contiguous()
    if voxels is None:
        k = depth_bins(depth, near_t, far_t, bins)
        th = radius * cfg["thickness"] if thickness == "preset" else thickness
        if th is None:
            t_bins = None
        else:
            if not isinstance(th, (int, float)) or th <= 0:
                raise ValueError(f"`thickness` must be a positive distance in scene units or None, got {th!r}")
            t_bins = _thickness_bins(th, near_t, far_t, bins)
        voxels = _pack_bins(k, bins, t_bins)
    ao = _oriented_ao(voxels, near_t, far_t, depth, normals, K, radius, directions, steps)
    if cfg.get("blur"):
        ao = _edge_aware_blur(ao, depth, normals, radius)
    return torch.where(torch.isnan(ao), torch.ones_like(ao), ao).clamp(0, 1).to(depth.dtype)


def mesh_voxel_ao(mesh, cameras, depth, normals, K, radius: float, preset: str = "accurate") -> torch.Tensor:
    """:func:`voxel_ao` over every surface layer of a mesh: the range fitted
    to ``depth``, :func:`~vsao_torch.voxelize.voxelize_mesh` with interiors
    filled from entry to exit and the preset's thickness behind open surfaces
    (as depth-only input gets behind its visible one), then the preset.

    Args:
        mesh: a path, trimesh mesh/scene or EmbreeScene; cameras: the views of
            ``depth`` (B of them); depth, normals, K: their G-buffer.
    """
    from .voxelize import voxelize_mesh

    cfg = PRESETS.get(preset, {})
    if "bins_per_radius" not in cfg:
        raise ValueError(f"`preset` must be an oriented preset (fast, balanced, accurate), got {preset!r}")
    if not isinstance(radius, (int, float)) or not radius >= 0:
        raise ValueError(f"`radius` must be a non-negative distance in scene units, got {radius!r}")
    if radius == 0:
        return voxel_ao(depth, normals, K, radius=0.0, preset=preset)
    near, far, bins = fit_voxel_range(depth, float(radius), cfg["bins_per_radius"])
    t_bins = _thickness_bins(cfg["thickness"] * radius, near, far, bins)
    vox = voxelize_mesh(mesh, cameras, near, far, bins, solid=True, thickness=t_bins).to(depth.device)
    return voxel_ao(depth, normals, K, radius=radius, preset=preset, voxels=vox, near=near, far=far)


class VoxelAO(nn.Module):
    """Module form of :func:`voxel_ao`; the keyword arguments are fixed at construction.

    Shape:
        depth (B, 1, H, W), normals (B, 3, H, W) or None, K (3, 3)/(B, 3, 3) or None
        -> (B, 1, H, W).
    """

    def __init__(self, preset: str = "poster", **kwargs):
        super().__init__()
        if preset not in PRESETS:
            raise ValueError(f"`preset` must be one of {sorted(PRESETS)}, got {preset!r}")
        self.preset, self.kwargs = preset, kwargs

    def forward(self, depth, normals=None, K=None):
        return voxel_ao(depth, normals, K, preset=self.preset, **self.kwargs)

    def extra_repr(self):
        return f"preset={self.preset!r}" + "".join(f", {k}={v!r}" for k, v in self.kwargs.items())
