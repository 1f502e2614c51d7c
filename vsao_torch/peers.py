r"""Screen-space AO peers of VSAO, on the same inputs and outputs as
:func:`~vsao_torch.ao.voxel_ao`: depth (B, 1, H, W), normals (B, 3, H, W) or
None, K, a world-space radius R -> accessibility (B, 1, H, W) in [0, 1].

- :func:`ssao`: normal-oriented hemisphere kernel with a range check
  (Mittring 2007, "Finding next gen: CryEngine 2"; the hemisphere variant as
  popularised by J. Chapman's SSAO tutorial).
- :func:`hbao`: horizon-based AO (Bavoil, Sainz, Dimitrov 2008, "Image-space
  horizon-based ambient occlusion"): horizon angles along screen directions,
  attenuated by W(r) = 1 - r^2 / R^2.
- :func:`gtao`: ground-truth AO (Jimenez, Wu, Pesce, Jarabo 2016, "Practical
  realtime strategies for accurate indirect occlusion"; read alongside Intel's
  XeGTAO): two horizons per slice, the cosine-weighted visibility between them
  integrated analytically.
- :func:`vbao`: visibility-bitmask AO (Therrien, Levesque, Gilet 2023,
  "Screen space indirect lighting with visibility bitmask"): a 32-sector
  bitmask per slice; each sample occludes the sectors between its front face
  and its back face, a constant ``thickness`` behind it.

Shared with VSAO so that the comparison is of the estimators alone: the
per-pixel 4x4 rotation of the sample pattern, the foreground-only work
(background pixels are never computed), the normal handling (missing normals
face the camera, normals facing away are turned), and the same edge-aware 5x5
blur, which averages the 16 rotations as each paper's own denoiser does.

Samples are taken at exact (sub-pixel) screen positions; the surface there
is the tangent plane of the nearest pixel (its position and normal),
intersected with the sample's camera ray. A planar surface is therefore
reconstructed exactly, and an open plane comes out exactly 1 for every peer
(tested), where point-sampled depth would make a tilted plane occlude itself.

Conventions of the slice methods (HBAO, GTAO, VBAO): for screen direction
phi, the slice is the plane through the camera and the pixel containing that
screen line; angles theta are measured in it from the view vector V (pixel
to camera), positive toward phi. The normal projected onto the slice makes
the signed angle gamma with V; the slice's hemisphere is
[gamma - pi/2, gamma + pi/2].

Integer sample counts, a hard visibility test or horizon maxima: like VSAO,
these give no useful gradient.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from ._checks import check_count, check_depth, check_K, check_normals, check_radius
from .ao import _CHUNK, _cosine_directions, _edge_aware_blur, _pixel_frame, _pixel_noise

__all__ = ["ssao", "hbao", "gtao", "vbao", "SSAO", "HBAO", "GTAO", "VBAO", "PEERS"]

_HALF_PI = math.pi / 2


class _Surface:
    """Per-pixel view-space positions and oriented normals of a batch, for
    reconstructing the surface under any screen position."""

    def __init__(self, depth, normals, K):
        B, _, H, W = depth.shape
        self.B, self.H, self.W = B, H, W
        z = depth.double()
        fg = (torch.isfinite(z) & (z > 0)).reshape(-1)
        self.idx = fg.nonzero().squeeze(1)
        n_rows = B * H * W + 1  # the last row: off-image / background
        dev = depth.device
        frame = _pixel_frame(self.idx, H, W, z, normals, K)
        self.frame = frame
        x, n, fx, fy = frame[8], frame[10], frame[3], frame[4]
        self.P = torch.zeros(n_rows, 3, dtype=torch.float64, device=dev)
        self.N = torch.zeros_like(self.P)
        self.valid = torch.zeros(n_rows, dtype=torch.bool, device=dev)
        self.P[self.idx], self.N[self.idx], self.valid[self.idx] = x, n, True
        # How far the tangent-plane depth may move from the pixel's own depth:
        # across 0.71 px a plane's depth moves by about
        # 0.71 * z^2 |n_xy| / (f |P . n|); 1.5x that, with |P . n| >= 0.05 |P|
        # so grazing pixels do not extrapolate without bound.
        zz = -x[:, 2]
        pn = (x * n).sum(1).abs().clamp_min(0.05 * x.norm(dim=1))
        self.bound = torch.zeros(n_rows, dtype=torch.float64, device=dev)
        self.bound[self.idx] = 1.5 * 0.71 * zz ** 2 * n[:, :2].norm(dim=1) / (torch.minimum(fx, fy) * pn)
        n_img = torch.zeros(B * H * W, 3, dtype=torch.float64, device=dev)
        n_img[self.idx] = n
        self.normals = n_img.view(B, H, W, 3).permute(0, 3, 1, 2)

    def at(self, b_img, u, v, fx, fy, cx, cy):
        """Surface points under screen positions (u, v) (pixels, shape (N, k)):
        returns positions (N, k, 3) and a validity mask (N, k)."""
        H, W = self.H, self.W
        ju, iv = torch.floor(u), torch.floor(v)
        inside = (ju >= 0) & (ju < W) & (iv >= 0) & (iv < H)
        row = torch.where(inside, b_img[:, None] * (H * W) + iv.clamp(0, H - 1).long() * W + ju.clamp(0, W - 1).long(),
                          torch.full_like(ju, H * W * self.B).long())
        valid = self.valid[row]
        Pc, Nc, bound = self.P[row], self.N[row], self.bound[row]
        d = torch.stack([(u - cx[:, None]) / fx[:, None], -(v - cy[:, None]) / fy[:, None], -torch.ones_like(u)], -1)
        zc = -Pc[..., 2]
        t = (Pc * Nc).sum(-1) / (d * Nc).sum(-1)  # ray d meets the tangent plane at depth t (d.z = -1)
        t = torch.where(torch.isfinite(t), t, zc)
        t = torch.minimum(torch.maximum(t, zc - bound), zc + bound)
        return t[..., None] * d, valid


def _prepare(depth, normals, K, radius, who):
    check_depth(depth)
    if normals is not None:
        check_normals(normals, depth)
    if K is None:
        raise ValueError(f"{who} needs `K`, the (3, 3) or (B, 3, 3) intrinsics")
    K = check_K(K, depth)
    radius = check_radius(radius, who)
    if normals is None and radius > 0:
        from .render import normals_from_depth

        normals = normals_from_depth(depth, K)
    return normals, K, radius


def _run(depth, normals, K, radius, blur, who, per_pixel):
    """Validate, run ``per_pixel(surface, frame, radius)`` over chunks of
    foreground pixels, blur, and return AO in the depth's dtype."""
    normals, K, radius = _prepare(depth, normals, K, radius, who)
    if radius == 0:  # nothing lies within distance 0
        return torch.ones_like(depth)
    surf = _Surface(depth, normals, K)
    B, _, H, W = depth.shape
    out = torch.full((B * H * W,), float("nan"), dtype=torch.float64, device=depth.device)
    rows = torch.arange(surf.idx.numel(), device=depth.device)
    for chunk in rows.split(_CHUNK):
        frame = [f[chunk] for f in surf.frame]
        out[surf.idx[chunk]] = per_pixel(surf, frame, radius)
    ao = out.view(B, 1, H, W)
    if blur:
        ao = _edge_aware_blur(ao, depth, surf.normals, radius)
    return torch.where(torch.isnan(ao), torch.ones_like(ao), ao).clamp(0, 1).to(depth.dtype)


def _sample_radii(surf, frame, radius, steps, power):
    """Per pixel: the slice rotation in [0, 1) and the screen distances (N, S)
    of the steps, r_px * ((s + jitter) / S) ** power, where r_px is R
    projected at the pixel's depth, at most the image's larger side."""
    i, j, fx, zz = frame[1], frame[2], frame[3], frame[7]
    rot, jitter = _pixel_noise(i, j)
    r_px = (radius * fx / zz).clamp(max=float(max(surf.H, surf.W)))
    s = (torch.arange(steps, device=i.device, dtype=torch.float64)[None] + jitter[:, None]) / steps
    return rot, r_px[:, None] * s ** power


# ---------------------------------------------------------------- SSAO


def ssao(depth, normals=None, K=None, *, radius: float, samples: int = 16, blur: bool = True) -> torch.Tensor:
    r"""Screen-space AO with a normal-oriented hemisphere kernel and a range check
    (Mittring 2007; the hemisphere variant after Chapman's tutorial).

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

    def per_pixel(surf, frame, R):
        b_img, i, j, fx, fy, cx, cy, zz, x, view, n = frame
        rot, jitter = _pixel_noise(i, j)
        w = _cosine_directions(samples, 2 * math.pi * rot, n)  # (N, M, 3)
        # Lengths decorrelated from the directions' order (golden-ratio sequence).
        m = torch.arange(samples, device=x.device, dtype=torch.float64)
        u = torch.frac(m[None] * 0.6180339887498949 + jitter[:, None])
        q = x[:, None] + (R * (0.1 + 0.9 * u * u))[..., None] * w  # (N, M, 3)
        qz = -q[..., 2]
        in_front = qz > 1e-9 * zz[:, None]
        qz_safe = torch.where(in_front, qz, torch.ones_like(qz))
        S, valid = surf.at(b_img, fx[:, None] * q[..., 0] / qz_safe + cx[:, None],
                           cy[:, None] - fy[:, None] * q[..., 1] / qz_safe, fx, fy, cx, cy)
        zs = -S[..., 2]
        occluded = valid & in_front & (zs < qz * (1 - 1e-9))
        # smoothstep(0, 1, t) = 3t^2 - 2t^3 on t = clamp(R / |dz|, 0, 1)
        t = (R / (zz[:, None] - zs).abs().clamp_min(1e-30)).clamp(0, 1)
        return 1 - (occluded.double() * (t * t * (3 - 2 * t))).mean(1)

    return _run(depth, normals, K, radius, blur, "ssao", per_pixel)


# ---------------------------------------------------- slice methods


def _slices(frame, phi):
    """Slice frame for screen directions phi (N,): the view-space direction
    of the screen line, the signed angle gamma of the projected normal from
    V and the projected normal's length."""
    b_img, i, j, fx, fy, cx, cy, zz, x, view, n = frame
    # Screen (du, dv) = (cos phi, sin phi) pixels; view y is up, v is down.
    d = torch.stack([torch.cos(phi) / fx, -torch.sin(phi) / fy, torch.zeros_like(phi)], 1)
    ortho = d - (d * view).sum(1, keepdim=True) * view
    ortho = ortho / ortho.norm(dim=1, keepdim=True)
    axis = torch.cross(ortho, view, dim=1)  # normal of the slice plane
    pn = n - (n * axis).sum(1, keepdim=True) * axis
    pn_len = pn.norm(dim=1).clamp_min(1e-12)
    cos_g = ((pn * view).sum(1) / pn_len).clamp(-1, 1)
    gamma = torch.where((pn * ortho).sum(1) < 0, -1.0, 1.0).to(cos_g) * torch.acos(cos_g)
    return gamma, pn_len


def _slice_samples(surf, frame, origin, phi, side, radii):
    """Surface samples at ``radii`` (N, S) pixels from each pixel along
    side * (cos phi, sin phi): returns cos(theta) to V and distance, both
    from ``origin`` (:func:`_origin`), the sample positions (N, S, 3) and
    validity."""
    b_img, i, j, fx, fy, cx, cy, zz, x, view, n = frame
    u = (j + 0.5)[:, None] + side * radii * torch.cos(phi)[:, None]
    v = (i + 0.5)[:, None] + side * radii * torch.sin(phi)[:, None]
    S, valid = surf.at(b_img, u, v, fx, fy, cx, cy)
    delta = S - origin[:, None]
    dist = delta.norm(dim=-1)
    cos_t = (delta * view[:, None]).sum(-1) / dist.clamp_min(1e-30)
    return cos_t.clamp(-1, 1), dist, S, valid & (dist > 0)


def _over_slices(frame, rot, directions, per_slice):
    """sum_k num_k / sum_k den_k over the slices phi_k = pi (k + rot) / directions,
    where ``per_slice(phi, gamma, pn_len)`` returns (num, den) per pixel."""
    num = torch.zeros_like(rot)
    den = torch.zeros_like(rot)
    for k in range(directions):
        phi = math.pi * (k + rot) / directions
        a, b = per_slice(phi, *_slices(frame, phi))
        num += a
        den += b
    return num / den


def _origin(frame):
    """The point angles are measured from: x moved toward the camera until it
    is 2e-4 of its depth above its tangent plane. Rendered depth is float32
    from a non-linear z-buffer (seen here: 7e-5 scene units of error at depth
    26), and without the lift a plane's own noisy samples rise above its
    tangent. The move is along V, which lies in every slice, so it changes
    no in-slice angle but the samples' (a lift along n would tilt them out
    of the slice). 2e-4 z is far below any useful R."""
    zz, x, view, n = frame[7], frame[8], frame[9], frame[10]
    return x + (2e-4 * zz / (n * view).sum(1).clamp(min=0.05))[:, None] * view


def _arc(h, gamma):
    r"""Cosine-weighted slice measure between 0 and h (either sign):
    :math:`\left|\int_0^h \cos(\theta - \gamma)\,|\sin\theta|\,d\theta\right|
    = \frac{1}{4}(\cos\gamma - \cos(2h - \gamma)) + \frac{h}{2}\sin\gamma`
    (GTAO's inner integral, one side)."""
    return 0.25 * (torch.cos(gamma) - torch.cos(2 * h - gamma)) + 0.5 * h * torch.sin(gamma)


def _check_slices(directions, steps):
    check_count(directions, "directions")
    check_count(steps, "steps")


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
    _check_slices(directions, steps)

    def per_pixel(surf, frame, R):
        rot, radii = _sample_radii(surf, frame, R, steps, power=1)
        origin = _origin(frame)
        occ = torch.zeros_like(rot)
        for k in range(directions):
            phi = 2 * math.pi * (k + rot) / directions
            gamma, _ = _slices(frame, phi)
            sin_t = torch.cos(gamma + _HALF_PI)  # elevation of the tangent: cos of its angle to V
            sin_h, dist, _, valid = _slice_samples(surf, frame, origin, phi, 1.0, radii)
            sin_h = torch.where(valid & (dist <= R), sin_h, torch.full_like(sin_h, -2.0))
            top = torch.cummax(torch.cat([sin_t[:, None], sin_h], 1), 1).values  # running horizon
            w = (1 - (dist / R) ** 2).clamp(min=0)
            occ += (w * (top[:, 1:] - top[:, :-1])).sum(1)
        return 1 - occ / directions

    return _run(depth, normals, K, radius, blur, "hbao", per_pixel)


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
    _check_slices(directions, steps)
    if not 0 <= falloff <= 1:
        raise ValueError(f"`falloff` must be in [0, 1], got {falloff!r}")

    def per_pixel(surf, frame, R):
        rot, radii = _sample_radii(surf, frame, R, steps, power=2)
        origin = _origin(frame)

        def per_slice(phi, gamma, pn_len):
            h = []
            for side in (1.0, -1.0):
                low = torch.cos(gamma + side * _HALF_PI)  # the tangent: the lowest horizon
                cos_t, dist, _, valid = _slice_samples(surf, frame, origin, phi, side, radii)
                # Linear fade from 1 at (1 - falloff) R to 0 at R.
                wgt = ((R - dist) / max(falloff * R, 1e-30)).clamp(0, 1) if falloff > 0 else (dist <= R).double()
                shc = torch.where(valid, low[:, None] + wgt * (cos_t - low[:, None]), low[:, None])
                top = torch.maximum(low, shc.max(1).values)
                ang = side * torch.acos(top)
                h.append(gamma + (ang - gamma).clamp(-_HALF_PI, _HALF_PI))
            full = pn_len * (_arc(gamma + _HALF_PI, gamma) + _arc(gamma - _HALF_PI, gamma))
            return pn_len * (_arc(h[0], gamma) + _arc(h[1], gamma)), full

        return _over_slices(frame, rot, directions, per_slice)

    return _run(depth, normals, K, radius, blur, "gtao", per_pixel)


_SECTORS = 32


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
    from .voxelize import _as_int32_bits, popcount

    _check_slices(directions, steps)
    if thickness is not None and not (isinstance(thickness, (int, float)) and math.isfinite(thickness)
                                      and thickness > 0):
        raise ValueError(f"`thickness` must be a positive distance in scene units or None, got {thickness!r}")

    def per_pixel(surf, frame, R):
        view = frame[9]
        th = 0.5 * R if thickness is None else float(thickness)
        rot, radii = _sample_radii(surf, frame, R, steps, power=2)
        origin = _origin(frame)

        def per_slice(phi, gamma, pn_len):
            lo_h, hi_h = gamma - _HALF_PI, gamma + _HALF_PI
            c_lo = _arc(lo_h, gamma)
            total = c_lo + _arc(hi_h, gamma)

            def sector(theta):  # theta -> C(theta) / C(hi), in [0, 1]
                theta = torch.minimum(torch.maximum(theta, lo_h[:, None]), hi_h[:, None])
                c = c_lo[:, None] + torch.sign(theta) * _arc(theta, gamma[:, None])
                return (c / total[:, None]).clamp(0, 1) * _SECTORS

            mask = torch.zeros(rot.shape, dtype=torch.int64, device=rot.device)
            for side in (1.0, -1.0):
                cos_f, dist, S, valid = _slice_samples(surf, frame, origin, phi, side, radii)
                back = S + th * S / S.norm(dim=-1, keepdim=True)  # the back face, along the camera ray
                delta_b = back - origin[:, None]
                cos_b = ((delta_b * view[:, None]).sum(-1) / delta_b.norm(dim=-1).clamp_min(1e-30)).clamp(-1, 1)
                a, b = sector(side * torch.acos(cos_f)), sector(side * torch.acos(cos_b))
                # Sectors the arc overlaps by more than 1e-6 of a sector (so an
                # arc that only touches a boundary, as a plane's does, sets none).
                first = torch.floor(torch.minimum(a, b) + 1e-6).long()
                last = torch.ceil(torch.maximum(a, b) - 1e-6).long()
                bits = torch.where(valid & (dist <= R) & (last > first),
                                   (1 << last.clamp(0, _SECTORS)) - (1 << first.clamp(0, _SECTORS)),
                                   torch.zeros_like(first))
                for st in range(steps):
                    mask |= bits[:, st]
            w = pn_len * total
            return w * (1 - popcount(_as_int32_bits(mask)).double() / _SECTORS), w

        return _over_slices(frame, rot, directions, per_slice)

    return _run(depth, normals, K, radius, blur, "vbao", per_pixel)


#: name -> operator, for the CLI and the benchmarks.
PEERS = {"ssao": ssao, "hbao": hbao, "gtao": gtao, "vbao": vbao}


class _PeerModule(nn.Module):
    _fn = None

    def __init__(self, radius: float, **kwargs):
        super().__init__()
        self.radius, self.kwargs = radius, kwargs

    def forward(self, depth, normals=None, K=None):
        return type(self)._fn(depth, normals, K, radius=self.radius, **self.kwargs)

    def extra_repr(self):
        return f"radius={self.radius!r}" + "".join(f", {k}={v!r}" for k, v in self.kwargs.items())


class SSAO(_PeerModule):
    """Module form of :func:`ssao`. Shape: depth (B, 1, H, W), normals (B, 3, H, W) or None, K -> (B, 1, H, W)."""
    _fn = staticmethod(ssao)


class HBAO(_PeerModule):
    """Module form of :func:`hbao`. Shape: as :class:`SSAO`."""
    _fn = staticmethod(hbao)


class GTAO(_PeerModule):
    """Module form of :func:`gtao`. Shape: as :class:`SSAO`."""
    _fn = staticmethod(gtao)


class VBAO(_PeerModule):
    """Module form of :func:`vbao`. Shape: as :class:`SSAO`."""
    _fn = staticmethod(vbao)
