r"""How thick a depth-only surface is: the one assumption a depth map cannot answer.

A depth map shows the front of every object; the voxels behind it are a guess. One constant slab
of T behind every sample (0.1's 0.5 R) closes the gap beneath a part thinner than T standing over a
floor: a floor point's rays pass under the part, through its slab, and the floor goes dark where
it is lit (issue 22: almost all the gross errors of depth-only VSAO lay there).

The model here takes a part to be about as deep as it is wide on screen, a thin part thin:

.. math::

    T(p) = \mathrm{clamp}\big(c \, e(p),\; T_{min},\; T_{max}\big),
    \qquad e(p) = \min\big(w_{row}(p), w_{col}(p)\big) \, \frac{z(p)}{f}

where :math:`w_{row}` is the length in pixels of the run of depth-continuous pixels through p
along its row (:math:`w_{col}` along its column), :math:`z/f` a pixel's width in scene units at
p's depth, :math:`c` = ``thickness_per_extent`` (an :class:`~vsao_torch.methods.presets.OrientedPreset`
field), :math:`T_{max}` = ``thickness_per_radius`` R (the slab of 0.1, so a wide surface keeps it)
and :math:`T_{min}` = :data:`~vsao_torch.constants.THICKNESS_FLOOR` R. Two neighbours are continuous
when each one's tangent plane (its normal) predicts the other's depth to within
:data:`~vsao_torch.constants.EXTENT_TOLERANCE` of it: a silhouette over a floor breaks the run, a
slanted or curved surface does not.

The map is computed once per image from the detached depth and normals (torch ops, any device):
the hard march packs it per pixel (:func:`~vsao_torch.voxel.pack.pack_bins`, numba and Triton
kernels alike) and the soft march reads the same map (no gradient flows through the run lengths;
a fitted ``thickness`` tensor caps it, and gets its gradient where the cap holds).
"""
from __future__ import annotations

import torch

from ..camera import pixel_rays
from ..checks import foreground
from ..constants import EXTENT_TOLERANCE, THICKNESS_FLOOR
from ..kernels.threads import one_torch_thread

__all__ = ["surface_extent", "depth_thickness"]


def _continuous(z, fg, n, r, dim):
    """(B, H, W - 1) or (B, H - 1, W): whether neighbours along ``dim`` (2: rows, 1: columns) lie on
    one surface: each one's tangent plane predicts the other's depth within EXTENT_TOLERANCE."""
    L = z.shape[dim]
    first = lambda t, d: t.narrow(d, 0, L - 1)  # noqa: E731
    second = lambda t, d: t.narrow(d, 1, L - 1)  # noqa: E731
    z0, z1 = first(z, dim), second(z, dim)
    n0, n1, r0, r1 = first(n, dim + 1), second(n, dim + 1), first(r, dim + 1), second(r, dim + 1)
    # A point at depth z on pixel ray r (r.z = -1) is z r; plane n . x = n . (z_p r_p) meets ray r_q
    # at depth z_p (n . r_p) / (n . r_q).
    pred1 = z0 * (n0 * r0).sum(1) / (n0 * r1).sum(1)
    pred0 = z1 * (n1 * r1).sum(1) / (n1 * r0).sum(1)
    scale = torch.minimum(z0, z1)
    err = torch.minimum((pred1 - z1).abs(), (pred0 - z0).abs()) / scale
    return first(fg, dim) & second(fg, dim) & (torch.nan_to_num(err, nan=float("inf")) <= EXTENT_TOLERANCE)


def _run_lengths(linked):
    """(B, H, L - 1) links between neighbours along the last axis -> (B, H, L) the length of the
    linked run each element lies in (an element with no links: 1)."""
    B, H, Lm = linked.shape
    pos = torch.arange(Lm, device=linked.device).expand(B, H, Lm)
    cut = ~linked
    # A run ends at the first cut at or after an element (or at the last element) and starts
    # after the last cut before it (or at the first).
    last = torch.where(cut, pos, torch.full_like(pos, Lm)).flip(2).cummin(2).values.flip(2)
    end = torch.cat([last, last.new_full((B, H, 1), Lm)], 2)
    start = torch.cat([pos.new_zeros((B, H, 1)), torch.where(cut, pos, torch.full_like(pos, -1)).cummax(2).values + 1], 2)
    return (end - start + 1).double()


@one_torch_thread()  # image-sized passes: on a busy machine a parallel region waits a time slice
def surface_extent(depth: torch.Tensor, normals: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    r"""Per pixel, the width in scene units of the depth-continuous surface through it: the shorter
    of its row's and its column's run, times a pixel's width at its depth (module notes, e(p)).

    Args:
        depth: (B, 1, H, W) view depth, background <= 0 / NaN / inf.
        normals: (B, 3, H, W) unit view-space normals facing the camera (as
            :func:`~vsao_torch.methods.screen.prepare` returns them).
        K: (B, 3, 3) intrinsics.

    Returns:
        (B, 1, H, W) float64, NaN on background.
    """
    z = depth.detach()[:, 0].double()
    fg = foreground(z)
    r = pixel_rays(K.detach().double(), z.shape[1], z.shape[2])
    n = normals.detach().double()
    rows = _run_lengths(_continuous(z, fg, n, r, 2)) / K[:, 0, 0].double().view(-1, 1, 1)
    cols = _run_lengths(_continuous(z, fg, n, r, 1).transpose(1, 2)).transpose(1, 2) / K[:, 1, 1].double().view(-1, 1, 1)
    e = torch.minimum(rows, cols) * z
    return torch.where(fg, e, torch.full_like(e, float("nan")))[:, None]


def depth_thickness(depth, normals, K, radius: float, per_extent, cap):
    """The thickness behind each depth-only sample, scene units (module notes, T(p)).

    Args:
        depth, normals, K: as :func:`surface_extent`.
        radius: R (sets the floor :data:`~vsao_torch.constants.THICKNESS_FLOOR` R).
        per_extent: c, thickness per unit of extent; None: the constant slab ``cap``.
        cap: T_max in scene units (a number, ``math.inf``, or a one-element tensor being fitted).

    Returns:
        ``cap`` itself where ``per_extent`` is None, else (B, 1, H, W) float64 (a tensor ``cap`` keeps
        its gradient where it is the smaller), NaN on background.
    """
    if per_extent is None:
        return cap
    t = (per_extent * surface_extent(depth, normals, K)).clamp(min=THICKNESS_FLOOR * radius)
    cap = cap.reshape(()).double() if torch.is_tensor(cap) else torch.tensor(float(cap), dtype=torch.float64)
    return torch.minimum(t, cap.to(t.device))
