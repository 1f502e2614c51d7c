"""View-space geometry shared by every stage: tangent frames, the screen
projection and normals estimated from depth (OpenGL camera axes, pixel
centres at ``j + 0.5``, as in docs/conventions.md)."""
from __future__ import annotations

import numpy as np
import torch

from .camera import pixel_rays
from .checks import check_depth, check_K, foreground
from .constants import IN_FRONT  # defined there (shared with the kernels), importable from here as before
from .constants import FACING_MARGIN, NORMAL_FILL_PASSES, NORMAL_MIN_LENGTH, NORMAL_UNIT_TOLERANCE, SHADING_NORMAL_LEAN

__all__ = ["tangent_frames", "project", "normals_from_depth"]


def tangent_frames(n):
    """Orthonormal tangents (t, b) completing unit normals n (N, 3) to a frame
    (Duff et al. 2017, branchless); n a torch tensor or a numpy array (the
    same operations in the same order either way)."""
    xp = torch if isinstance(n, torch.Tensor) else np
    s = xp.where(n[:, 2] >= 0, 1.0, -1.0)
    s = s.to(n) if xp is torch else s
    a = -1.0 / (s + n[:, 2])
    bxy = n[:, 0] * n[:, 1] * a
    t = xp.stack([1 + s * n[:, 0] ** 2 * a, s * bxy, -s * n[:, 0]], 1)
    b = xp.stack([bxy, s + n[:, 1] ** 2 * a, -n[:, 1]], 1)
    return t, b


def project(q, fx, fy, cx, cy, z_ref):
    """Screen positions of view-space points.

    Args:
        q: (N, k, 3) points; fx, fy, cx, cy: (N,) intrinsics of each row;
        z_ref: (N,) depth of the pixel each row's points come from.
    Returns:
        (u, v, qz, in_front), each (N, k): pixel coordinates (pixel (i, j)
        spans u in [j, j + 1)), the points' depths, and whether each lies in
        front of the camera (u, v are finite garbage where it does not).
    """
    qz = -q[..., 2]
    in_front = qz > IN_FRONT * z_ref[:, None]
    qz_safe = torch.where(in_front, qz, torch.ones_like(qz))
    u = fx[:, None] * q[..., 0] / qz_safe + cx[:, None]
    v = cy[:, None] - fy[:, None] * q[..., 1] / qz_safe
    return u, v, qz, in_front


def usable_normals(normals: torch.Tensor, depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Given normals as every method reads them (the conventions' unit
    view-space normals): on foreground pixels, a normal off unit length by
    more than :data:`~vsao_torch.constants.NORMAL_UNIT_TOLERANCE` is
    normalised, and one that is no normal (shorter than
    :data:`~vsao_torch.constants.NORMAL_MIN_LENGTH`, NaN or infinite) becomes
    the direction facing the camera at that pixel, ``-x / |x|``; a NaN or
    infinite normal on background is 0 (no neighbour's weight may read it).
    A normal leaning away from the camera by less than
    :data:`~vsao_torch.constants.SHADING_NORMAL_LEAN` (a smoothed normal past
    a silhouette) is mirrored across the plane normal to the line of sight,
    to face the camera by at least a margin, so it keeps pointing out of the
    object; one leaning further is left to the methods, which negate it as
    reversed. Where nothing needs it (most rendered and estimated normals)
    ``normals`` itself is returned.

    Args:
        normals: (B, 3, H, W); depth: (B, 1, H, W); K: (B, 3, 3).
    """
    fg = foreground(depth.detach())  # on a tensor that requires grad, isfinite would save it
    length = normals.detach().double().norm(dim=1, keepdim=True)  # float64: a huge normal's length is finite
    none = ~(torch.isfinite(length) & (length > NORMAL_MIN_LENGTH)) & fg
    off = ((length - 1).abs() > NORMAL_UNIT_TOLERANCE) & fg & ~none
    stray = ~torch.isfinite(length) & ~fg
    ray = pixel_rays(K.double(), *depth.shape[-2:])
    view = -ray / ray.norm(dim=1, keepdim=True)  # float64, toward the camera: rounded once, at the end
    # n . v of the unit normal; the margin outlasts rounding the mirrored normal to its dtype
    lean_dot = (normals.detach().double() * view).sum(1, keepdim=True) / torch.where(none, 1.0, length)
    margin = max(FACING_MARGIN, 8 * torch.finfo(normals.dtype).eps) if normals.is_floating_point() else FACING_MARGIN
    lean = fg & ~none & (lean_dot < margin) & (lean_dot > -SHADING_NORMAL_LEAN)
    if not bool((none | off | stray | lean).any()):  # one host read; the common case keeps its bits and its graph
        return normals
    facing = view.to(normals.dtype)
    unit = torch.where(off, normals / length.clamp_min(NORMAL_MIN_LENGTH).to(normals.dtype), normals)
    # mirrored: n + (max(-d, margin) - d) v, so n . v becomes max(-d, margin), then unit again
    v = view.to(unit.dtype)
    d = (unit * v).sum(1, keepdim=True)
    bent = unit + ((-d).clamp_min(margin) - d) * v
    bent = bent / bent.norm(dim=1, keepdim=True).clamp_min(NORMAL_MIN_LENGTH)
    unit = torch.where(lean, bent, unit)
    return torch.where(none, facing, torch.where(stray, torch.zeros_like(unit), unit))


def normals_from_depth(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """View-space normals estimated from depth alone (for RGB-D input).

    Args:
        depth: (B, 1, H, W) linear depth, background <= 0 or non-finite.
        K: (B, 3, 3) or (3, 3) intrinsics.
    Returns:
        (B, 3, H, W) unit normals in OpenGL camera axes, facing the camera;
        0 on background pixels.

    Points come from kornia's ``depth_to_3d_v2``. Each tangent is the
    one-sided difference (forward or backward) with the smaller depth step
    whose neighbour is foreground, so normals stay exact up to silhouettes and
    creases instead of mixing both sides as central differences do. A pixel
    with no foreground neighbour along a row or a column takes the mean of its
    3 x 3 neighbours' normals.
    """
    import kornia

    check_depth(depth)
    K = check_K(K, depth)
    valid = foreground(depth)
    d = torch.where(valid, depth, torch.zeros_like(depth)).float()
    # kornia works in OpenCV axes (+Y down, +Z forward) with pixel centres at
    # integers; shifting the principal point by 0.5 matches our u = j + 0.5.
    Kc = K.float().clone()
    Kc[:, 0, 2] -= 0.5
    Kc[:, 1, 2] -= 0.5
    p = kornia.geometry.depth.depth_to_3d_v2(d[:, 0], Kc).permute(0, 3, 1, 2)  # (B, 3, H, W), OpenCV
    p = p * torch.tensor([1.0, -1.0, -1.0], device=p.device).view(1, 3, 1, 1)  # -> OpenGL

    def tangent(dim):
        n = p.shape[dim]
        fwd = torch.cat([p.narrow(dim, 1, n - 1) - p.narrow(dim, 0, n - 1), torch.zeros_like(p.narrow(dim, 0, 1))], dim)
        bwd = torch.cat([torch.zeros_like(p.narrow(dim, 0, 1)), p.narrow(dim, 1, n - 1) - p.narrow(dim, 0, n - 1)], dim)
        v = valid.float()
        ok_f = torch.cat([v.narrow(dim, 1, n - 1), torch.zeros_like(v.narrow(dim, 0, 1))], dim) > 0
        ok_b = torch.cat([torch.zeros_like(v.narrow(dim, 0, 1)), v.narrow(dim, 0, n - 1)], dim) > 0
        use_f = ok_f & (~ok_b | (fwd[:, 2:3].abs() <= bwd[:, 2:3].abs()))
        return torch.where(use_f, fwd, torch.where(ok_b, bwd, torch.zeros_like(fwd)))

    n = torch.linalg.cross(tangent(3), tangent(2), dim=1)
    n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-30)
    facing_away = (n * pixel_rays(K, *depth.shape[-2:]).to(n)).sum(1, keepdim=True) > 0
    n = torch.where(facing_away, -n, n)  # face the camera: n . d < 0 along the pixel's ray d
    n = torch.where(valid, n, torch.zeros_like(n))
    # A pixel with background on both sides along a row or a column (a sensor's hole or dropout beside
    # it, a one-pixel strip) has no tangent there and so no normal; it would face the camera, and on a
    # floor seen at 35 degrees its rays then start inside the floor's neighbouring columns: AO 0 beside
    # 8 of 130 dropouts measured (tests/test_sensor_depth.py). It takes the mean of its 3 x 3
    # neighbours' normals instead, where one has a normal (none has: as before); repeated, so a strip
    # of such pixels fills from its ends (a sensor's one-row strip between two holes).
    for _ in range(NORMAL_FILL_PASSES):
        missing = valid & (n.norm(dim=1, keepdim=True) == 0)
        if not bool(missing.any()):
            break
        around = torch.nn.functional.avg_pool2d(n, 3, 1, 1, count_include_pad=False)
        length = around.norm(dim=1, keepdim=True)
        n = torch.where(missing & (length > NORMAL_MIN_LENGTH), around / length.clamp_min(1e-30), n)
    return n.to(depth.dtype)
