"""SSAO: a normal-oriented hemisphere kernel with a range check (Mittring
2007, "Finding next gen: CryEngine 2"; the hemisphere variant as popularised
by J. Chapman's SSAO tutorial)."""
from __future__ import annotations

import math

import torch

from ..checks import check_count
from ..constants import SSAO_INV_PHI as INV_PHI, SSAO_NEARER as NEARER
from ..geometry import project
from .screen import ScreenAOModule, cosine_directions, pixel_noise, run_peer

__all__ = ["ssao", "SSAO", "ssao_per_pixel", "INV_PHI", "NEARER"]

# INV_PHI (1 / golden ratio: the kernel lengths' low-discrepancy sequence) and NEARER (the margin of
# the occlusion test) are defined in vsao_torch.constants, which the kernels read too.


def ssao(depth, normals=None, K=None, *, radius: float, samples: int = 16, blur: bool = True) -> torch.Tensor:
    r"""Screen-space AO with a normal-oriented hemisphere kernel and a range check.

    Args:
        depth: (B, 1, H, W) view-space depth; <= 0, NaN, inf = background.
        normals: (B, 3, H, W) view-space normals, or None (estimated from depth).
        K: (3, 3) or (B, 3, 3) intrinsics.
        radius: kernel radius R in scene units.
        samples: kernel points per pixel.
        blur: the shared edge-aware 5x5 blur (False shows the raw estimate).

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``; background 1.

    Math:
        Kernel points :math:`q_m = x + R s_m \omega_m`, with :math:`\omega_m`
        cosine-distributed about n (rotated per pixel) and lengths
        :math:`s_m = 0.1 + 0.9 u_m^2` (more points near x, as in the
        tutorial). A point is occluded when the surface seen along its camera
        ray is nearer than it, :math:`z_{scene}(q_m) < z(q_m)`; the range check
        :math:`\mathrm{smoothstep}(0, 1, R / |z(x) - z_{scene}|)` fades
        occluders far in front of x. :math:`A = 1 - \frac{1}{M}\sum_m
        occluded_m \cdot range_m`: an estimate of the occluded fraction of
        the hemisphere's volume, not of the cosine-weighted AO integral,
        which is why SSAO over-darkens broad concave regions.
    """
    check_count(samples, "samples")
    return run_peer(depth, normals, K, radius, blur, "ssao", samples=samples)


def ssao_per_pixel(surf, f, R, *, samples):
    """The torch oracle's body (:func:`vsao_torch.methods.screen.peer_ao_torch`): raw AO (N,)
    float64 of the pixels of frame ``f`` on ``surf``; kernels.peers_cpu computes the same per pixel."""
    rot, jitter = pixel_noise(f.i, f.j)
    w = cosine_directions(samples, 2 * math.pi * rot, f.n)  # (N, M, 3)
    m = torch.arange(samples, device=f.x.device, dtype=torch.float64)
    u = torch.frac(m[None] * INV_PHI + jitter[:, None])
    q = f.x[:, None] + (R * (0.1 + 0.9 * u * u))[..., None] * w  # (N, M, 3)
    su, sv, qz, in_front = project(q, f.fx, f.fy, f.cx, f.cy, f.z)
    S, valid = surf.at(f.b, su, sv, f.fx, f.fy, f.cx, f.cy)
    zs = -S[..., 2]
    occluded = valid & in_front & (zs < qz * NEARER)
    # smoothstep(0, 1, t) = 3t^2 - 2t^3 on t = clamp(R / |dz|, 0, 1)
    t = (R / (f.z[:, None] - zs).abs().clamp_min(1e-30)).clamp(0, 1)
    return 1 - (occluded.double() * (t * t * (3 - 2 * t))).mean(1)


class SSAO(ScreenAOModule):
    """Module form of :func:`ssao`. Shape: depth (B, 1, H, W), normals (B, 3, H, W) or None, K -> (B, 1, H, W)."""

    _fn = staticmethod(ssao)
