"""Screen-space voxelization: each pixel's depth packed into an int32 bitmask column.

A pixel owns ``bins`` depth bins spanning ``[near, far]`` in equal steps (the
poster's 128 bins = four 32-bit words). Bin ``k`` is bit ``k % 32`` of word
``k // 32``; bit 31 is the sign bit, so every shift here either works in
int64 or masks after shifting (torch ``>>`` on int32 is arithmetic).
"""
from __future__ import annotations

import torch

from ._checks import check_depth

__all__ = ["voxelize_depth", "voxelize_mesh", "depth_bins", "unpack_voxels", "popcount", "bin_range_masks",
           "fit_depth_range"]

_LUT16: dict = {}


def _lut16(device) -> torch.Tensor:
    """Popcount of every 16-bit value (int32, 256 KiB): torch has no popcount op."""
    if device not in _LUT16:
        v = torch.arange(65536, dtype=torch.int32)
        c = torch.zeros(65536, dtype=torch.int32)
        for b in range(16):
            c += (v >> b) & 1
        _LUT16[device] = c.to(device)
    return _LUT16[device]


def popcount(words: torch.Tensor) -> torch.Tensor:
    """Set bits per int32 word, by two 16-bit table lookups. Returns int32, same shape."""
    if words.dtype != torch.int32:
        raise TypeError(f"`words` must be int32, got {words.dtype}")
    lut = _lut16(words.device)
    flat = words.reshape(-1)
    # `& 0xFFFF` after the shift drops the sign bits an arithmetic shift copies in.
    # index_select takes the int32 halves as they are (no int64 copy).
    lo = lut.index_select(0, flat & 0xFFFF)
    hi = lut.index_select(0, (flat >> 16) & 0xFFFF)
    return (lo + hi).view(words.shape)


def _as_int32_bits(x: torch.Tensor) -> torch.Tensor:
    """int64 values in [0, 2^32) -> int32 with the same 32 bits (two's complement)."""
    return torch.where(x >= 2**31, x - 2**32, x).to(torch.int32)


def _per_image(v, B, device, name) -> torch.Tensor:
    t = torch.as_tensor(v, dtype=torch.float64, device=device).reshape(-1)
    if t.numel() not in (1, B):
        raise ValueError(f"`{name}` must be a number or have one value per image (B = {B}), got {t.numel()} values")
    if not torch.isfinite(t).all():
        raise ValueError(f"`{name}` must be finite, got {t.tolist()}")
    return t.expand(B).reshape(B, 1, 1, 1)


def fit_depth_range(depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-image (near, far) = min and max of the foreground depths, shape (B,).
    Images without foreground get (1, 2), an arbitrary valid range."""
    check_depth(depth)
    d = depth.detach().double()
    valid = torch.isfinite(d) & (d > 0)
    inf = torch.tensor(float("inf"), dtype=d.dtype, device=d.device)
    near = torch.where(valid, d, inf).amin(dim=(1, 2, 3))
    far = torch.where(valid, d, -inf).amax(dim=(1, 2, 3))
    empty = ~valid.any(dim=3).any(dim=2).any(dim=1)
    near = torch.where(empty, torch.ones_like(near), near)
    far = torch.where(empty, 2 * torch.ones_like(far), far)
    return near, far


def depth_bins(depth: torch.Tensor, near, far, bins: int = 128) -> torch.Tensor:
    """Bin index of every pixel: ``k = floor((z - near) / (far - near) * bins)``,
    with ``z = far`` in the last bin. -1 for background and for depths outside
    ``[near, far]`` (they are not voxelized). Returns (B, 1, H, W) int64."""
    check_depth(depth)
    _check_bins(bins)
    B = depth.shape[0]
    near = _per_image(near, B, depth.device, "near")
    far = _per_image(far, B, depth.device, "far")
    if (far <= near).any():
        raise ValueError(f"expected `near` < `far` for every image, got near={near.flatten().tolist()}, "
                         f"far={far.flatten().tolist()}")
    z = depth.double()
    inside = torch.isfinite(z) & (z > 0) & (z >= near) & (z <= far)
    k = torch.floor((z - near) / (far - near) * bins).clamp(0, bins - 1)
    return torch.where(inside, k, torch.full_like(k, -1)).long()


def _check_bins(bins):
    if not isinstance(bins, int) or isinstance(bins, bool) or bins < 32 or bins % 32:
        raise ValueError(f"`bins` must be a positive multiple of 32 (32, 64, 128, ...), got {bins!r}")


def voxelize_depth(depth: torch.Tensor, near, far, bins: int = 128, thickness: int | None = 1) -> torch.Tensor:
    """Pack depth into the screen-space voxel bitmask buffer.

    Args:
        depth: (B, 1, H, W) view-space linear depth; 0, negative, NaN or inf = background.
        near, far: the voxel range: numbers, or one value per image (B,).
        bins: depth bins per pixel, a multiple of 32 (poster: 128).
        thickness: bins set per pixel, from its surface bin away from the
            camera: 1 = the visible surface only; ``None`` = solid from the
            surface to the far end (a height field: what lies behind a depth
            map is taken as filled).

    Returns:
        (B, bins // 32, H, W) int32: bit ``k % 32`` of word ``k // 32`` is set
        for the bins ``k`` the pixel fills (see :func:`depth_bins`).
    """
    k = depth_bins(depth, near, far, bins)
    return _pack_bins(k, bins, thickness)


def _pack_bins(k: torch.Tensor, bins: int, thickness: int | None = 1) -> torch.Tensor:
    """(B, 1, H, W) bin indices (-1 = none) -> (B, bins // 32, H, W) packed words."""
    if thickness is not None and (not isinstance(thickness, int) or thickness < 1):
        raise ValueError(f"`thickness` must be a positive number of bins or None (solid), got {thickness!r}")
    hi = torch.full_like(k, bins - 1) if thickness is None else k + thickness - 1
    hi = torch.where(k >= 0, hi, torch.full_like(k, -1))  # empty range for background
    return bin_range_masks(k[:, 0], hi[:, 0], bins).permute(0, 3, 1, 2).contiguous()


def unpack_voxels(voxels: torch.Tensor) -> torch.Tensor:
    """The dense form, for tests: (B, NW, H, W) int32 -> (B, NW * 32, H, W) bool."""
    if voxels.dtype != torch.int32 or voxels.dim() != 4:
        raise ValueError(f"`voxels` must be int32 (B, NW, H, W), got {voxels.dtype} {tuple(voxels.shape)}")
    shifts = torch.arange(32, device=voxels.device, dtype=torch.int32).view(1, 1, 32, 1, 1)
    bits = ((voxels.unsqueeze(2) >> shifts) & 1).bool()  # (B, NW, 32, H, W); & 1 undoes the sign fill
    B, NW, _, H, W = bits.shape
    return bits.reshape(B, NW * 32, H, W)


def bin_range_masks(lo: torch.Tensor, hi: torch.Tensor, bins: int, words: torch.Tensor | None = None) -> torch.Tensor:
    """Word masks selecting bins ``lo..hi`` (inclusive, clipped to the column).

    Args:
        lo, hi: int64 tensors of one shape S.
        words: optional int64 (*S, T) word indices: the masks of just those
            words (cheaper than all ``bins // 32`` when a range spans few).
    Returns:
        (*S, bins // 32) int32 masks, or (*S, T) with ``words``.
    """
    if words is None:
        base = torch.arange(0, bins, 32, device=lo.device, dtype=torch.int64)
    else:
        base = words * 32
    a = (lo.unsqueeze(-1) - base).clamp(0, 32)  # first selected bit in each word
    b = (hi.clamp(max=bins - 1).unsqueeze(-1) - base + 1).clamp(0, 32)  # one past the last
    # bits [a, b) in int64, where shifting by 32 is safe: (2^b - 1) - (2^a - 1)
    m = ((torch.ones_like(b) << b) - 1) - ((torch.ones_like(a) << a) - 1)
    return _as_int32_bits(torch.where(b > a, m, torch.zeros_like(m)))


def voxelize_mesh(mesh, cameras, near, far, bins: int = 128, solid: bool = False, max_layers: int = 32,
                  thickness: int = 1):
    """Multi-layer voxelization of a mesh: every surface crossing along each
    pixel's ray sets its bin (what the poster's single-pass GPU voxelization
    does), found with Embree by re-tracing past each hit.

    Args:
        mesh: a path, trimesh mesh/scene, or :class:`~vsao_torch.reference.EmbreeScene`.
        cameras: a :class:`~vsao_torch.camera.Camera` or a list (one size).
        near, far: the voxel range (numbers or one per camera).
        bins: a multiple of 32.
        solid: also fill the bins from each entry crossing (a face turned to
            the camera) to the next exit behind it, as Eisemann and Decoret's
            solid voxelization fills interiors; needs outward normals. Open
            surfaces, with no exit behind them, keep ``thickness``.
        max_layers: crossings followed per ray.
        thickness: bins set from each crossing away from the camera: 1 marks
            the crossing only; more gives thin surfaces a depth that stepped
            rays cannot skip.

    Returns:
        (B, bins // 32, H, W) int32 voxels (bin 0 nearest the camera).
    """
    import numpy as np

    from .camera import Camera, world_rays
    from .reference import EmbreeScene

    _check_bins(bins)
    if not isinstance(thickness, int) or isinstance(thickness, bool) or thickness < 1:
        raise ValueError(f"`thickness` must be a positive number of bins, got {thickness!r}")
    scene = mesh if isinstance(mesh, EmbreeScene) else EmbreeScene(mesh)
    cams = [cameras] if isinstance(cameras, Camera) else list(cameras)
    B = len(cams)
    near_t = _per_image(near, B, "cpu", "near").flatten()
    far_t = _per_image(far, B, "cpu", "far").flatten()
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
        hi = kk + thickness - 1
        if solid:
            # From each entry to the next exit behind it (outward normals);
            # an entry with no exit behind it (an open surface) keeps `thickness`.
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
