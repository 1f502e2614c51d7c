"""The voxel grid a scene needs: the depth range it spans and the bins that
cut it. A pixel owns ``bins`` equal depth bins over ``[near, far]``; bin 0 is
nearest the camera."""
from __future__ import annotations

import math

import torch

from ..checks import check_bins, check_depth, foreground, per_image

__all__ = ["fit_depth_range", "fit_voxel_range", "resolve_grid", "foreground_quantiles", "depth_bins", "bins_for_span",
           "thickness_bins", "MAX_BINS", "RANGE_QUANTILES"]

#: Bins per pixel at most: 32 words, 4 KiB per pixel column. Past it bins
#: get coarser than R / bins_per_radius instead of memory growing further.
MAX_BINS = 1024


def fit_depth_range(depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-image (near, far) = min and max of the foreground depths, shape (B,)
    float64. Images without foreground get (1, 2), an arbitrary valid range."""
    check_depth(depth)
    d = _native(depth)  # min and max in the depth's own dtype, then widened: exact, no float64 copy
    valid = foreground(d)
    near = d.masked_fill(~valid, float("inf")).amin(dim=(1, 2, 3)).double()
    far = d.masked_fill(~valid, float("-inf")).amax(dim=(1, 2, 3)).double()
    empty = ~valid.flatten(1).any(1)
    near = torch.where(empty, torch.ones_like(near), near)
    far = torch.where(empty, 2 * torch.ones_like(far), far)
    return near, far


def _native(depth: torch.Tensor) -> torch.Tensor:
    """Depth in a dtype order statistics can be taken in without rounding
    (float32 or float64 as it is; half types widened to float32, exactly)."""
    d = depth.detach()
    return d if d.dtype in (torch.float32, torch.float64) else d.float()


#: Foreground depth quantiles the fitted range spans: 0.1 % and 99.9 %, so
#: that a few stray pixels do not stretch it.
RANGE_QUANTILES = (0.001, 0.999)


def foreground_quantiles(depth: torch.Tensor, q) -> torch.Tensor:
    """Quantiles of each image's foreground depths, all images at once.

    Bitwise what ``torch.quantile(fg, q)`` (linear interpolation) gives for
    each image's foreground depths ``fg``, without its limit of 2^24
    elements and with no per-image loop or host read: the rank ``q (n - 1)``
    from each image's own foreground count n, the two order statistics around
    it, and :func:`torch.lerp` between them, as torch.quantile does. The order
    statistics come from :func:`torch.topk` of the few smallest (for q <= 1/2)
    or largest foreground depths that any count n <= H W can need; k is set
    by the image size alone (for q = 0.1 %: 0.1 % of the pixels, plus 3), so
    the cost is far below a sort's for quantiles near the ends.

    Args:
        depth: (B, 1, H, W); <= 0, NaN, inf = background.
        q: quantiles in [0, 1], a sequence of floats.

    Returns:
        (B, len(q)) float64; NaN for an image without foreground.
    """
    check_depth(depth)
    q = [float(v) for v in q]
    if not q or not all(0 <= v <= 1 for v in q):
        raise ValueError(f"`q` must be quantiles in [0, 1], got {q!r}")
    z = _native(depth).flatten(1)  # ordered in its own dtype; only the few order statistics are widened
    B, N = z.shape
    if N == 0:  # no pixels, no foreground
        return torch.full((B, len(q)), float("nan"), dtype=torch.float64, device=z.device)
    valid = foreground(z)
    n = valid.sum(1, keepdim=True)  # (B, 1) foreground count
    # filled on the device, not copied from the host (a copy would wait for the stream)
    qs = torch.stack([torch.full((), float(v), dtype=torch.float64, device=z.device) for v in q])
    ranks = qs * (n - 1)  # (B, Q), as torch.quantile: q * (count - 1); n = 0 is dropped at the end
    below = ranks.long().clamp(min=0)  # truncation = floor, ranks >= 0
    above = ranks.ceil().long().clamp(min=0)
    weights = ranks - below
    # Order statistic r of an image's foreground: the r-th smallest, or the
    # (n - 1 - r)-th largest. rank(n) = q (n - 1) grows with n, so the
    # largest image bounds what either side must hold: above <= ceil(q (N - 1))
    # and n - 1 - below < (N - 1)(1 - q) + 1 (+ 1 for rounding).
    small = [v for v in q if v <= 0.5]
    large = [v for v in q if v > 0.5]
    if small:
        ascending = _extremes(z, valid, min(N, math.ceil(max(small) * (N - 1)) + 1), largest=False)
    if large:
        descending = _extremes(z, valid, min(N, math.floor((N - 1) * (1 - min(large))) + 3), largest=True)
    cols = []
    for c, v in enumerate(q):
        r = torch.stack([below[:, c], above[:, c]], 1)
        if v <= 0.5:
            pair = ascending.gather(1, r.clamp(max=ascending.shape[1] - 1))
        else:
            pair = descending.gather(1, (n - 1 - r).clamp(0, descending.shape[1] - 1))
        cols.append(torch.lerp(pair[:, 0], pair[:, 1], weights[:, c]))
    out = torch.stack(cols, 1)
    return torch.where(n > 0, out, torch.full_like(out, float("nan")))


#: Columns per piece in :func:`_extremes`, at least: torch.topk on the CPU
#: keeps a (value, index) pair of 16 bytes for every element of a row, so a
#: whole image row would cost 16 bytes per pixel; a piece costs 16 per column
#: of it, per thread.
TOPK_PIECE = 1 << 16


def _extremes(z: torch.Tensor, valid: torch.Tensor, k: int, largest: bool) -> torch.Tensor:
    """The k smallest (or largest) foreground values of each row of ``z``
    (B, N), sorted, float64; background as +inf (-inf). The k extremes of a
    row are among the k extremes of its pieces, so topk of each piece of
    :data:`TOPK_PIECE` columns (at least 32 k: the candidates stay a small
    share of the row), then topk of those: the same values as one topk of
    the row, in one buffer of z's dtype."""
    B, N = z.shape
    piece = min(N, max(TOPK_PIECE, 32 * k))
    pieces = -(-N // piece)
    fill = float("-inf") if largest else float("inf")
    buf = torch.full((B, pieces * piece), fill, dtype=z.dtype, device=z.device)
    buf[:, :N].copy_(z).masked_fill_(~valid, fill)
    top = buf.view(B * pieces, piece).topk(k, 1, largest=largest).values
    if pieces > 1:
        top = top.reshape(B, pieces * k).topk(k, 1, largest=largest).values
    return top.double()


def fit_voxel_range(depth: torch.Tensor, radius: float, bins_per_radius: float, max_bins: int = MAX_BINS, *,
                    by_image: bool = False):
    """Voxel range and bin count that model only what the image needs.

    The range spans the foreground depths (the :data:`RANGE_QUANTILES`, so a
    few stray pixels do not stretch it; :func:`foreground_quantiles`, all
    images at once) widened by ``radius`` on both sides, since rays reach that
    far. Bins are ``radius / bins_per_radius`` deep, rounded up to a multiple
    of 32 and capped at ``max_bins`` (then coarser). An image without
    foreground gets the range (1, 2).

    The bin count sets a tensor shape, so it is read from the device: once
    per call (the only host read here).

    Args:
        depth: (B, 1, H, W).
        radius: AO radius R > 0; bins_per_radius: bins per R (> 0).
        max_bins: the cap on the bin count.
        by_image: return each image's own bin count (a list of B ints)
            instead of the count of the widest range (an int, their maximum).

    Returns:
        (near (B,), far (B,), bins) with near, far float64 on depth's device.
    """
    if not radius > 0 or not bins_per_radius > 0:
        raise ValueError(f"fit_voxel_range needs `radius` > 0 and `bins_per_radius` > 0, got {radius!r} "
                         f"and {bins_per_radius!r}")
    q = foreground_quantiles(depth, RANGE_QUANTILES)
    lo, hi = q[:, 0], q[:, 1]
    empty = torch.isnan(lo)
    near = torch.where(empty, torch.ones_like(lo), torch.maximum(lo - radius, lo * 1e-3))
    far = torch.where(empty, 2 * torch.ones_like(hi), hi + radius)
    bins = bins_for_span(far - near, radius, bins_per_radius, max_bins).tolist()  # the one host read
    return near, far, bins if by_image else max(bins)


def bins_for_span(span, radius: float, bins_per_radius: float, max_bins: int = MAX_BINS):
    """Bins of depth radius / bins_per_radius over ``span``: a multiple of 32 in [32, max_bins].
    ``span``: a number (returns an int) or a tensor (returns int64 of its shape, no host read)."""
    if not isinstance(span, torch.Tensor):
        need = math.ceil(span / (radius / bins_per_radius))
        return int(min(max_bins, max(32, -(-need // 32) * 32)))
    # The same in tensor ops; ``need`` is capped first (at a multiple of 32
    # far above any bin count) so that its int64 conversion cannot overflow.
    need = torch.ceil(span.double() / (radius / bins_per_radius)).clamp(max=2.0 ** 40)
    return (torch.ceil(need / 32) * 32).clamp(32, max_bins).long()


def resolve_grid(depth: torch.Tensor, radius: float, bins_per_radius: float, near=None, far=None,
                 bins: int | None = None) -> tuple:
    """The voxel range and bin counts of an oriented march, decided once for
    the hard march, the soft march and mesh layers alike.

    - ``near`` and ``far`` not both given: each image's fitted range
      (:func:`fit_voxel_range`) where one is missing; with nothing given
      each image keeps its own fitted bin count (a batch then gives what its
      images give one by one), else all take ``bins`` or the widest's count.
    - both given and no ``bins``: the bins for the batch's widest span
      (:func:`bins_for_span`).

    Returns:
        (near, far, bins): near and far as given or fitted ((B,) float64
        tensors where fitted), bins a list of B checked ints.
    """
    B = depth.shape[0]
    if near is None or far is None:
        fit_near, fit_far, fit_bins = fit_voxel_range(depth.detach(), radius, bins_per_radius, by_image=True)
        if bins is None:
            per = fit_bins if near is None and far is None else [max(fit_bins)] * B
        else:
            per = [bins] * B
        near = fit_near if near is None else near
        far = fit_far if far is None else far
    elif bins is None:
        span = float(torch.as_tensor(far, dtype=torch.float64).max() - torch.as_tensor(near, dtype=torch.float64).min())
        per = [bins_for_span(span, radius, bins_per_radius)] * B
    else:
        per = [bins] * B
    for n in set(per):
        check_bins(n)
    return near, far, per


def thickness_bins(thickness, near, far, bins: int, *, by_image: bool = False):
    """A thickness in scene units as a whole number of bins (at least one):
    of the finest image's grid (an int, one host read), or with ``by_image``
    of each image's own grid ((B,) int64 on near's device, no host read).
    A (B, 1, H, W) map of thicknesses (:func:`~vsao_torch.voxel.thickness.depth_thickness`)
    gives (B, 1, H, W) int64 bins, each pixel in its image's grid (1 on background)."""
    size = torch.as_tensor(far, dtype=torch.float64) - torch.as_tensor(near, dtype=torch.float64)
    if torch.is_tensor(thickness) and thickness.dim() == 4:
        per = torch.ceil(thickness.detach().double() / (size.reshape(-1, 1, 1, 1).to(thickness.device) / bins))
        return torch.nan_to_num(per, nan=1.0).clamp(min=1, max=2.0 ** 40).long()
    # A tensor numerator: torch computes ``number / tensor`` as a reciprocal
    # times the number (two roundings), not as the division the int form was.
    t = torch.full((), float(thickness), dtype=torch.float64, device=size.device)  # no host-to-device copy
    per = torch.ceil(t / (size.reshape(-1) / bins)).clamp(min=1, max=2.0 ** 40).long()
    return per if by_image else int(per.max())


#: Pixels per piece of :func:`depth_bins` on the CPU: its float64
#: temporaries (the widened depth, the bin, the mask) then take a few hundred
#: KiB at any image size instead of 25 bytes per pixel, and stay in cache;
#: under torch's parallel grain (32768) each op runs on the calling thread,
#: where a parallel region costs a time slice on a busy machine. Other
#: devices take one piece (launches are their cost, not memory).
DEPTH_BINS_PIECE = 1 << 14


def depth_bins(depth: torch.Tensor, near, far, bins: int = 128) -> torch.Tensor:
    """Bin index of every pixel: ``k = floor((z - near) / (far - near) * bins)``,
    with ``z = far`` in the last bin. -1 for background and for depths outside
    ``[near, far]`` (they are not voxelized).

    ``near`` < ``far`` is checked where the values are on the host (numbers,
    CPU tensors); device tensors are not read back (that would wait for the
    device), and an image whose ``far <= near`` there gets no bins (all -1).

    Returns:
        (B, 1, H, W) int64.
    """
    check_depth(depth)
    check_bins(bins)
    B = depth.shape[0]
    near_t = per_image(near, B, depth.device, "near")
    far_t = per_image(far, B, depth.device, "far")
    if all(not isinstance(v, torch.Tensor) or v.device.type == "cpu" for v in (near, far)):
        lo, hi = (t if t.device.type == "cpu" else per_image(v, B, "cpu", name)
                  for t, v, name in ((near_t, near, "near"), (far_t, far, "far")))
        if (hi <= lo).any():
            raise ValueError(f"expected `near` < `far` for every image, got near={lo.tolist()}, far={hi.tolist()}")
    near_t, far_t = near_t.view(B, 1), far_t.view(B, 1)
    empty = far_t <= near_t  # only where unchecked: the range holds no depth
    d = depth.detach().flatten(1)
    N = d.shape[1]
    out = torch.empty((B, N), dtype=torch.int64, device=depth.device)
    step = max(1, DEPTH_BINS_PIECE // B) if depth.device.type == "cpu" else max(N, 1)
    for s in range(0, N, step):
        z = d[:, s:s + step].double()
        outside = ~(foreground(z) & (z >= near_t) & (z <= far_t)) | empty
        # In place after the first op: one float64 buffer, not four. Clamped
        # first, the copy into int64 (truncation) is the floor: same bins.
        k = (z - near_t).div_(far_t - near_t).mul_(bins).clamp_(0, bins - 1)
        out[:, s:s + step] = k.masked_fill_(outside, -1)
    return out.view(depth.shape)
