"""GTAO: ground-truth AO (Jimenez, Wu, Pesce, Jarabo 2016, "Practical realtime strategies for
accurate indirect occlusion"; read alongside Intel's XeGTAO): two horizons per slice, the
cosine-weighted visibility between them integrated analytically."""
from __future__ import annotations

import torch

from .screen import ScreenAOModule, run_peer
from .slices import HALF_PI, arc, check_slices, over_slices, sample_radii, slice_origin, slice_samples

__all__ = ["gtao", "GTAO", "gtao_per_pixel"]


def gtao(depth, normals=None, K=None, *, radius: float, directions: int = 4, steps: int = 8,
         falloff: float = 0.615, blur: bool = True) -> torch.Tensor:
    r"""Ground-truth AO (Jimenez et al. 2016; after XeGTAO).

    Args:
        depth, normals, K, radius, blur: as :func:`ssao`.
        directions: slices over [0, pi) per pixel (each has two sides).
        steps: samples per side, spaced by the square of (s + jitter) / steps.
        falloff: fraction of R over which a sample's horizon fades to the
            tangent (XeGTAO's default 0.615); 0 = a hard cut at R.

    Returns:
        (B, 1, H, W) accessibility in [0, 1], dtype of ``depth``; background 1.

    Math:
        Per slice the horizons :math:`h_1 \le 0 \le h_2` (highest samples each
        side, clamped to the hemisphere :math:`[\gamma - \pi/2, \gamma + \pi/2]`)
        bound the visible arc, whose cosine-weighted measure is
        :math:`\hat a = \sum_{h \in \{h_1, h_2\}} \frac{1}{4}(\cos\gamma - \cos(2h - \gamma)) + \frac{h}{2}\sin\gamma`,
        times the projected normal length :math:`|n_p|`.
        :math:`A = \sum_\phi |n_p|\,\hat a(h_1, h_2) / \sum_\phi |n_p|\,\hat a(\gamma - \pi/2, \gamma + \pi/2)`:
        we divide by the unoccluded slices' measure instead of by the slice
        count, so that a finite slice count gives an open plane exactly 1
        (both tend to the same limit).
    """
    check_slices(directions, steps)
    if not 0 <= falloff <= 1:
        raise ValueError(f"`falloff` must be in [0, 1], got {falloff!r}")

    return run_peer(depth, normals, K, radius, blur, "gtao", directions=directions, steps=steps, falloff=falloff)


def gtao_per_pixel(surf, frame, R, *, directions, steps, falloff):
    """The torch oracle's body (:func:`vsao_torch.methods.screen.peer_ao_torch`): raw AO (N,)
    float64 of the pixels of ``frame`` on ``surf``; kernels.peers_cpu computes the same per pixel."""
    rot, radii = sample_radii(surf, frame, R, steps, power=2)
    origin = slice_origin(frame)

    def per_slice(phi, gamma, pn_len):
        h = []
        for side in (1.0, -1.0):
            low = torch.cos(gamma + side * HALF_PI)  # the tangent: the lowest horizon
            cos_t, dist, _, valid = slice_samples(surf, frame, origin, phi, side, radii)
            # Linear fade from 1 at (1 - falloff) R to 0 at R.
            wgt = ((R - dist) / max(falloff * R, 1e-30)).clamp(0, 1) if falloff > 0 else (dist <= R).double()
            shc = torch.where(valid, low[:, None] + wgt * (cos_t - low[:, None]), low[:, None])
            top = torch.maximum(low, shc.max(1).values)
            ang = side * torch.acos(top)
            h.append(gamma + (ang - gamma).clamp(-HALF_PI, HALF_PI))
        full = pn_len * (arc(gamma + HALF_PI, gamma) + arc(gamma - HALF_PI, gamma))
        return pn_len * (arc(h[0], gamma) + arc(h[1], gamma)), full

    return over_slices(frame, rot, directions, per_slice)


class GTAO(ScreenAOModule):
    """Module form of :func:`gtao`. Shape: depth (B, 1, H, W), normals (B, 3, H, W) or None, K -> (B, 1, H, W)."""

    _fn = staticmethod(gtao)
