r"""What the slice methods (HBAO, GTAO, VBAO) share.

For screen direction phi, the slice is the plane through the camera and the
pixel containing that screen line; angles theta are measured in it from the
view vector V (pixel to camera), positive toward phi. The normal projected
onto the slice makes the signed angle gamma with V; the slice's hemisphere is
[gamma - pi/2, gamma + pi/2]. Samples are taken at exact (sub-pixel) screen
positions on the nearest pixel's tangent plane (:class:`~vsao_torch.methods.screen.Surface`).
"""
from __future__ import annotations

import math

import torch

from ..checks import check_count
from ..constants import ORIGIN_LIFT
from .screen import pixel_noise

__all__ = ["HALF_PI", "check_slices", "sample_radii", "slice_frame", "slice_samples", "over_slices",
           "slice_origin", "arc"]

HALF_PI = math.pi / 2

# ORIGIN_LIFT (the fraction of its depth a pixel is lifted to measure angles from; see
# slice_origin) is defined in vsao_torch.constants, which the Triton kernels read too.


def check_slices(directions, steps):
    check_count(directions, "directions")
    check_count(steps, "steps")


def sample_radii(surf, frame, radius, steps, power):
    """Per pixel: the slice rotation in [0, 1) and the screen distances (N, S)
    of the steps, r_px * ((s + jitter) / S) ** power, where r_px is R
    projected at the pixel's depth, at most the image's larger side."""
    rot, jitter = pixel_noise(frame.i, frame.j)
    r_px = (radius * frame.fx / frame.z).clamp(max=float(max(surf.H, surf.W)))
    s = (torch.arange(steps, device=frame.i.device, dtype=torch.float64)[None] + jitter[:, None]) / steps
    return rot, r_px[:, None] * s ** power


def slice_frame(frame, phi):
    """Slice frame for screen directions phi (N,): the signed angle gamma of
    the projected normal from V and the projected normal's length."""
    view, n = frame.view, frame.n
    # Screen (du, dv) = (cos phi, sin phi) pixels; view y is up, v is down.
    d = torch.stack([torch.cos(phi) / frame.fx, -torch.sin(phi) / frame.fy, torch.zeros_like(phi)], 1)
    ortho = d - (d * view).sum(1, keepdim=True) * view
    ortho = ortho / ortho.norm(dim=1, keepdim=True)
    axis = torch.cross(ortho, view, dim=1)  # normal of the slice plane
    pn = n - (n * axis).sum(1, keepdim=True) * axis
    pn_len = pn.norm(dim=1).clamp_min(1e-12)
    cos_g = ((pn * view).sum(1) / pn_len).clamp(-1, 1)
    gamma = torch.where((pn * ortho).sum(1) < 0, -1.0, 1.0).to(cos_g) * torch.acos(cos_g)
    return gamma, pn_len


def slice_samples(surf, frame, origin, phi, side, radii):
    """Surface samples at ``radii`` (N, S) pixels from each pixel along
    side * (cos phi, sin phi): returns cos(theta) to V and distance, both
    from ``origin`` (:func:`slice_origin`), the sample positions (N, S, 3)
    and validity."""
    u = (frame.j + 0.5)[:, None] + side * radii * torch.cos(phi)[:, None]
    v = (frame.i + 0.5)[:, None] + side * radii * torch.sin(phi)[:, None]
    S, valid = surf.at(frame.b, u, v, frame.fx, frame.fy, frame.cx, frame.cy)
    delta = S - origin[:, None]
    dist = delta.norm(dim=-1)
    cos_t = (delta * frame.view[:, None]).sum(-1) / dist.clamp_min(1e-30)
    return cos_t.clamp(-1, 1), dist, S, valid & (dist > 0)


def over_slices(frame, rot, directions, per_slice):
    """sum_k num_k / sum_k den_k over the slices phi_k = pi (k + rot) / directions,
    where ``per_slice(phi, gamma, pn_len)`` returns (num, den) per pixel."""
    num = torch.zeros_like(rot)
    den = torch.zeros_like(rot)
    for k in range(directions):
        phi = math.pi * (k + rot) / directions
        a, b = per_slice(phi, *slice_frame(frame, phi))
        num += a
        den += b
    return num / den


def slice_origin(frame):
    """The point angles are measured from: x moved toward the camera until it
    is ORIGIN_LIFT of its depth above its tangent plane. Rendered depth is
    float32 from a non-linear z-buffer (seen here: 7e-5 scene units of error
    at depth 26), and without the lift a plane's own noisy samples rise above
    its tangent. The move is along V, which lies in every slice, so it changes
    no in-slice angle but the samples' (a lift along n would tilt them out of
    the slice). 2e-4 z is far below any useful R."""
    return frame.x + (ORIGIN_LIFT * frame.z / (frame.n * frame.view).sum(1).clamp(min=0.05))[:, None] * frame.view


def arc(h, gamma):
    r"""Cosine-weighted slice measure between 0 and h (either sign):
    :math:`\left|\int_0^h \cos(\theta - \gamma)\,|\sin\theta|\,d\theta\right|
    = \frac{1}{4}(\cos\gamma - \cos(2h - \gamma)) + \frac{h}{2}\sin\gamma`
    (GTAO's inner integral, one side)."""
    return 0.25 * (torch.cos(gamma) - torch.cos(2 * h - gamma)) + 0.5 * h * torch.sin(gamma)
