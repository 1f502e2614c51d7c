"""HBAO: horizon-based AO (Bavoil, Sainz, Dimitrov 2008, "Image-space horizon-based ambient
occlusion"): horizon angles along screen directions, attenuated by W(r) = 1 - r^2 / R^2."""
from __future__ import annotations

import math

import torch

from .screen import ScreenAOModule, run_peer
from .slices import HALF_PI, check_slices, sample_radii, slice_frame, slice_origin, slice_samples

__all__ = ["hbao", "HBAO", "hbao_per_pixel"]


def hbao(depth, normals=None, K=None, *, radius: float, directions: int = 8, steps: int = 6,
         blur: bool = True) -> torch.Tensor:
    r"""Horizon-based AO (Bavoil, Sainz, Dimitrov 2008).

    Args:
        depth, normals, K, radius, blur: as :func:`ssao`.
        directions: screen directions over the full circle per pixel.
        steps: samples per direction, evenly spaced (jittered) to R.

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``; background 1.

    Math:
        Along direction :math:`\phi`, the tangent angle t and the horizon
        angle h are elevations above the plane perpendicular to V (t from
        the normal, h the highest sample within R). With the attenuation
        :math:`W(r) = 1 - r^2/R^2` applied per horizon increment, as the
        paper's per-sample form does,
        :math:`A = 1 - \frac{1}{N_d}\sum_\phi \sum_s W(r_s)\,(\sin h_s - \sin h_{s-1})`,
        :math:`h_0 = t`: the paper's
        :math:`1 - \frac{1}{2\pi}\int (\sin h - \sin t) W\,d\phi`, which
        weighs directions by the cosine to V, not to the normal.
    """
    check_slices(directions, steps)
    return run_peer(depth, normals, K, radius, blur, "hbao", directions=directions, steps=steps)


def hbao_per_pixel(surf, frame, R, *, directions, steps):
    """The torch oracle's body (:func:`vsao_torch.methods.screen.peer_ao_torch`): raw AO (N,)
    float64 of the pixels of ``frame`` on ``surf``; kernels.peers_cpu computes the same per pixel."""
    rot, radii = sample_radii(surf, frame, R, steps, power=1)
    origin = slice_origin(frame)
    occ = torch.zeros_like(rot)
    for k in range(directions):
        phi = 2 * math.pi * (k + rot) / directions
        gamma, _ = slice_frame(frame, phi)
        sin_t = torch.cos(gamma + HALF_PI)  # elevation of the tangent: cos of its angle to V
        sin_h, dist, _, valid = slice_samples(surf, frame, origin, phi, 1.0, radii)
        sin_h = torch.where(valid & (dist <= R), sin_h, torch.full_like(sin_h, -2.0))
        top = torch.cummax(torch.cat([sin_t[:, None], sin_h], 1), 1).values  # running horizon
        w = (1 - (dist / R) ** 2).clamp(min=0)
        occ += (w * (top[:, 1:] - top[:, :-1])).sum(1)
    return 1 - occ / directions


class HBAO(ScreenAOModule):
    """Module form of :func:`hbao`. Shape: depth (B, 1, H, W), normals (B, 3, H, W) or None, K -> (B, 1, H, W)."""

    _fn = staticmethod(hbao)
