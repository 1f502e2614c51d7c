"""VBAO: visibility-bitmask AO (Therrien, Levesque, Gilet 2023, "Screen space indirect lighting
with visibility bitmask"): a 32-sector bitmask per slice; each sample occludes the sectors
between its front face and its back face, a constant ``thickness`` behind it."""
from __future__ import annotations

import torch

from ..checks import check_thickness
from ..constants import VBAO_SECTORS as SECTORS
from ..voxel import as_int32_bits, popcount
from .screen import ScreenAOModule, run_peer
from .slices import HALF_PI, arc, check_slices, over_slices, sample_radii, slice_origin, slice_samples

__all__ = ["vbao", "VBAO", "vbao_per_pixel", "SECTORS"]

# SECTORS (per slice: one int32 word, counted with popcount) is defined in vsao_torch.constants as
# VBAO_SECTORS, which the Triton kernel reads too.


def vbao(depth, normals=None, K=None, *, radius: float, directions: int = 4, steps: int = 8,
         thickness: float | None = None, blur: bool = True) -> torch.Tensor:
    r"""Visibility-bitmask AO (Therrien, Levesque, Gilet 2023).

    Args:
        depth, normals, K, radius, blur: as :func:`ssao`.
        directions: slices over [0, pi) per pixel (each has two sides).
        steps: samples per side, spaced as in :func:`gtao`.
        thickness: the constant thickness assumed behind every visible
            surface, scene units (default 0.5 R, what VSAO's depth-only
            presets fill).

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``; background 1.

    Math:
        Each slice's hemisphere is cut into 32 sectors, one bit each of an
        int32 word. A sample within R occludes the angles between its front
        face and its back face (the sample moved ``thickness`` further along
        its camera ray), :math:`[\theta_f, \theta_b]`, and sets the bits of the
        sectors it overlaps; unlike a horizon, it leaves the sectors behind a
        thin occluder open. We place the sector boundaries where the
        cosine-weighted slice measure
        :math:`C(\theta) = \int_{\gamma - \pi/2}^{\theta} \cos(t - \gamma)|\sin t|\,dt`
        reaches k/32 of the whole, so every sector weighs the same and a
        popcount gives the slice's visible fraction:
        :math:`A = \sum_\phi w_\phi (1 - \mathrm{popcount}(mask_\phi)/32) / \sum_\phi w_\phi`,
        :math:`w_\phi = |n_p| C(\gamma + \pi/2)`. (The paper's sectors are
        uniform in angle; equal-weight sectors make the count cosine-weighted,
        the AO of the conventions.)
    """
    check_slices(directions, steps)
    if thickness is not None:
        check_thickness(thickness, allow_inf=False)

    return run_peer(depth, normals, K, radius, blur, "vbao", directions=directions, steps=steps,
                    thickness=thickness)


def vbao_per_pixel(surf, frame, R, *, directions, steps, thickness):
    """The torch oracle's body (:func:`vsao_torch.methods.screen.peer_ao_torch`): raw AO (N,)
    float64 of the pixels of ``frame`` on ``surf``; kernels.peers_cpu computes the same per pixel."""
    view = frame.view
    th = 0.5 * R if thickness is None else float(thickness)
    rot, radii = sample_radii(surf, frame, R, steps, power=2)
    origin = slice_origin(frame)

    def per_slice(phi, gamma, pn_len):
        lo_h, hi_h = gamma - HALF_PI, gamma + HALF_PI
        c_lo = arc(lo_h, gamma)
        total = c_lo + arc(hi_h, gamma)

        def sector(theta):  # theta -> C(theta) / C(hi), in [0, 1]
            theta = torch.minimum(torch.maximum(theta, lo_h[:, None]), hi_h[:, None])
            c = c_lo[:, None] + torch.sign(theta) * arc(theta, gamma[:, None])
            return (c / total[:, None]).clamp(0, 1) * SECTORS

        mask = torch.zeros(rot.shape, dtype=torch.int64, device=rot.device)
        for side in (1.0, -1.0):
            cos_f, dist, S, valid = slice_samples(surf, frame, origin, phi, side, radii)
            back = S + th * S / S.norm(dim=-1, keepdim=True)  # the back face, along the camera ray
            delta_b = back - origin[:, None]
            cos_b = ((delta_b * view[:, None]).sum(-1) / delta_b.norm(dim=-1).clamp_min(1e-30)).clamp(-1, 1)
            a, b = sector(side * torch.acos(cos_f)), sector(side * torch.acos(cos_b))
            # Sectors the arc overlaps by more than 1e-6 of a sector (so an
            # arc that only touches a boundary, as a plane's does, sets none).
            first = torch.floor(torch.minimum(a, b) + 1e-6).long()
            last = torch.ceil(torch.maximum(a, b) - 1e-6).long()
            bits = torch.where(valid & (dist <= R) & (last > first),
                               (1 << last.clamp(0, SECTORS)) - (1 << first.clamp(0, SECTORS)),
                               torch.zeros_like(first))
            for st in range(steps):
                mask |= bits[:, st]
        w = pn_len * total
        return w * (1 - popcount(as_int32_bits(mask)).double() / SECTORS), w

    return over_slices(frame, rot, directions, per_slice)


class VBAO(ScreenAOModule):
    """Module form of :func:`vbao`. Shape: depth (B, 1, H, W), normals (B, 3, H, W) or None, K -> (B, 1, H, W)."""

    _fn = staticmethod(vbao)
