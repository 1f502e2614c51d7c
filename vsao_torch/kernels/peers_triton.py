"""Triton kernels (CUDA) for the four screen-space peers, SSAO, HBAO, GTAO and VBAO; their oracles
are the torch methods :func:`vsao_torch.methods.ssao.ssao`, :func:`~vsao_torch.methods.hbao.hbao`,
:func:`~vsao_torch.methods.gtao.gtao` and :func:`~vsao_torch.methods.vbao.vbao` (the ``per_pixel``
each hands to :func:`vsao_torch.methods.screen.run_peer`).

What they compute. Each entry point takes the inputs as ``run_peer`` holds them after
:func:`~vsao_torch.methods.screen.prepare` (depth (B, 1, H, W), the prepared normals (B, 3, H, W),
K (B, 3, 3) or (3, 3), radius > 0) and returns the **raw** AO of ``run_peer``'s per-pixel pass:
(B, 1, H, W) float64 (values computed in float32), NaN on background, before the edge-aware blur
and before :func:`~vsao_torch.methods.screen.finish` (NaN to 1, clamp to [0, 1]; HBAO's raw
value can leave [0, 1]). The output is float64 as the oracles' raw ``out`` is, so that
``kernels.edge_aware_blur`` takes its fused path on it; ``run_peer`` then blurs it with the
oriented normals, ``Surface(depth, normals, K).normals``, which :func:`oriented_normals_triton`
returns from the kernels' own table (float32) without building the float64 ``Surface``, and
finishes it as before. Radius 0 is ``run_peer``'s own early return (all ones) and is refused here.
A dispatcher (CUDA tensors, ``who`` the method)::

    normals, K, radius = prepare(depth, normals, K, radius, who)
    if radius == 0:
        return torch.ones_like(depth)
    ao = hbao_triton(depth, normals, K, radius, directions, steps)   # or ssao/gtao/vbao_triton
    if blur:
        ao = edge_aware_blur(ao, depth, oriented_normals_triton(depth, normals, K), radius)
    return finish(ao, depth)

How. Two launches. The first (``_surface_kernel``) stores per pixel what
:class:`~vsao_torch.methods.screen.Surface` stores: the oriented unit normal (``screen.pixel_frame``:
normalised, a missing one facing the camera, turned toward it), the depth (NaN on background) and
the bound on how far the tangent plane's depth may move, 8 float32 a pixel (one 32-byte sector for
the gathers). The second is the method's: one program per tile of TILE_H x TILE_W pixels of one
image, a lane a pixel, every direction and step fused in loops, the per-pixel noise of
``screen.pixel_noise`` (the Bayer ranks of :mod:`vsao_torch.constants`) read through small host
tables per rank (directions, step radii, kernel lengths: built in float64 with the oracle's own
torch ops, then rounded once), every surface sample reconstructed as ``Surface.at`` does (the
tangent plane of the pixel under the sample, met by the sample's camera ray, its depth held to the
bound).

Precision. float32 throughout, divisions and square roots correctly rounded (``tc.div``,
``tc.sqrt``), FMA contraction off, as the other Triton kernels. Where the oracle's float64 can
afford cancellation, the kernel is written so that float32 need not:

- a sample's offset from the pixel is formed from small terms, never as the difference of two
  positions (``S - origin`` cancels most of float32's 24 bits for a sample a few pixels from a
  pixel at depth 20): with ``t = z_c + dt``, ``dt = -z_c (e . N) / (d . N)`` (e: the sample's ray
  minus the ray of the pixel under it, under half a pixel), ``S - x = (z_c - z + dt) d + z (d -
  d_p)``, ``d - d_p`` being the screen offset over the focal length;
- SSAO's depth test ``z_s < q_z`` is ``(z_c - z + dt) + len w_z < 0`` (as ``- SSAO_MARGIN q_z``);
- a slice's normal angle gamma comes from both its sine and cosine (``asin`` of the smaller), not
  from ``acos`` of a cosine near 1 (an error of 6e-8 in the cosine is 3.5e-4 rad in ``acos``);
  HBAO's ``sin t`` is ``-sin gamma`` itself.

Triton's interpreter has no ``libdevice``, so ``acos``, ``asin`` and ``cos`` are written out
(Cephes' ``asinf``, ``cosf`` and ``sinf`` polynomials), plain arithmetic that a CUDA run and an
interpreter run compute alike (``tl.cos`` would be numpy's in one, libdevice's in the other). The
remaining differences from the float64 oracle are float32 rounding (up to 5e-7 on a pixel's AO with
normals estimated from depth, a few 1e-6 with given normals whose tangent planes lie near their
pixels' lines of sight, where d . N near 0 amplifies the rounding of N) and the thresholds a rounding
can flip: the pixel a sample falls in, SSAO's occlusion test, VBAO's hard cut at R and its sector
boundaries. tests/test_kernels_triton_peers.py states and tests the tolerance reached per method.
Compiled for sm_90 (TILE): 32, 51, 56, 61 and 64 registers (surface, SSAO, HBAO, GTAO, VBAO), no
spills.

triton is imported on first launch, never when this module is imported (see
:mod:`vsao_torch.kernels.triton_common`).
"""
from __future__ import annotations

import functools
import math

import torch

from .. import constants as C
from . import triton_common as tc

__all__ = ["ssao_triton", "hbao_triton", "gtao_triton", "vbao_triton", "oriented_normals_triton", "TILE", "SURF_STRIDE"]

#: Pixels per program, (rows, columns): 128 lanes, 4 warps. Not tuned on a GPU yet.
TILE = (8, 16)
#: float32 values per pixel of the surface table: n (3), depth, bound, 3 unused (32 bytes, one sector).
SURF_STRIDE = 8

tl = None  # triton.language, bound by tc.bind() at the first launch (importing this module must not import triton)


# --------------------------------------------------------------------------
# jitted helpers
# --------------------------------------------------------------------------

@tc.lazy_jit
def _asin_core(x):
    """asin(x) for x in [0, 0.5]: Cephes' asinf polynomial (x + x^3 P(x^2))."""
    z = x * x
    p = ((((4.2163199048E-2 * z + 2.4181311049E-2) * z + 4.5470025998E-2) * z + 7.4953002686E-2) * z
         + 1.6666752422E-1)
    return p * z * x + x


@tc.lazy_jit
def _acos(x):
    """acos(x), x clamped to [-1, 1] (Cephes' acosf: 2 asin(sqrt((1 - |x|) / 2)) past |x| = 0.5)."""
    x = tl.minimum(tl.maximum(x, -1.0), 1.0)
    a = tl.abs(x)
    big = a > 0.5
    p = _asin_core(tl.where(big, tc.sqrt(0.5 * (1.0 - a)), a))
    small = 1.5707963267948966 - tl.where(x < 0, -p, p)
    large = tl.where(x > 0, 2.0 * p, 3.141592653589793 - 2.0 * p)
    return tl.where(big, large, small)


@tc.lazy_jit
def _asin_abs(a):
    """asin(a) for a in [0, 1]."""
    a = tl.minimum(a, 1.0)
    big = a > 0.5
    p = _asin_core(tl.where(big, tc.sqrt(0.5 * (1.0 - a)), a))
    return tl.where(big, 1.5707963267948966 - 2.0 * p, p)


@tc.lazy_jit
def _cos(x):
    """cos(x) for |x| up to a few pi (the arcs' 2 h - gamma lies in [-3 pi / 2, 3 pi / 2]): Cephes'
    cosf and sinf polynomials on [-pi / 4, pi / 4] after subtracting the nearest multiple k of pi / 2
    in three parts (exact products for such k). Written out, not ``tl.cos``: the interpreter runs
    numpy's cos, CUDA libdevice's (with its own FMAs and a float64 reduction), so only plain
    arithmetic gives both the same bits."""
    k = tl.floor(x * 0.6366197723675814 + 0.5)
    r = ((x - k * 1.5703125) - k * 4.837512969970703125e-4) - k * 7.54978995489188216e-8
    z = r * r
    c = ((2.443315711809948e-5 * z - 1.388731625493765e-3) * z + 4.166664568298827e-2) * (z * z) - 0.5 * z + 1.0
    sn = ((-1.9515295891e-4 * z + 8.3321608736e-3) * z - 1.6666654611e-1) * z * r + r
    q = k.to(tl.int32) & 3  # cos(k pi / 2 + r): cos r, -sin r, -cos r, sin r
    return tl.where(q == 0, c, tl.where(q == 1, -sn, tl.where(q == 2, -c, sn)))


@tc.lazy_jit
def _arc(h, gamma, cos_g, sin_g):
    """methods.slices.arc: 1/4 (cos gamma - cos(2 h - gamma)) + h/2 sin gamma."""
    return 0.25 * (cos_g - _cos(2.0 * h - gamma)) + 0.5 * h * sin_g


@tc.lazy_jit
def _load_k(par):
    """fx, fy, cx, cy of an image (par: its row of the (B, 4) table)."""
    return tl.load(par), tl.load(par + 1), tl.load(par + 2), tl.load(par + 3)


@tc.lazy_jit
def _surface_at(surf_ptr, b64, u, v, H, W, fx, fy, cx, cy, live):
    """Surface.at for one sample a lane: the pixel under (u, v), its tangent plane met by the ray d.

    Returns:
        ``(d0, d1, dt, zc, valid)``: the ray d = (d0, d1, -1) through (u, v), the depth offset of the
        meeting point from the pixel's own depth zc (t = zc + dt, held to +-bound; 0 where the plane
        is parallel to d, as the oracle's non-finite t), and whether that pixel is foreground.
    """
    ju = tl.floor(u)
    iv = tl.floor(v)
    inside = live & (ju >= 0) & (ju < W) & (iv >= 0) & (iv < H)
    pix = (tl.where(inside, iv, 0).to(tl.int32) * W + tl.where(inside, ju, 0).to(tl.int32)).to(tl.int64)
    row = surf_ptr + (b64 * H * W + pix) * 8
    m0 = tl.load(row, mask=inside, other=0.0)
    m1 = tl.load(row + 1, mask=inside, other=0.0)
    m2 = tl.load(row + 2, mask=inside, other=1.0)
    zc = tl.load(row + 3, mask=inside, other=float("nan"))
    bound = tl.load(row + 4, mask=inside, other=0.0)
    valid = inside & (zc == zc)  # NaN depth: background
    zc = tl.where(valid, zc, 1.0)
    d0 = tc.div(u - cx, fx)
    d1 = tc.div(-(v - cy), fy)
    # e = d - d_c: the sample's ray minus the ray through the centre of the pixel under it
    e0 = tc.div(u - (ju + 0.5), fx)
    e1 = tc.div(-(v - (iv + 0.5)), fy)
    dn = d0 * m0 + d1 * m1 - m2
    en = e0 * m0 + e1 * m1
    dt = tc.div(-zc * en, dn)  # t - zc: (P . N) / (d . N) - zc, P = zc d_c
    dt = tl.where(tl.abs(dt) < float("inf"), dt, 0.0)  # NaN fails too
    dt = tl.minimum(tl.maximum(dt, -bound), bound)
    return d0, d1, dt, zc, valid


@tc.lazy_jit
def _slice_sample(surf_ptr, b64, i, j, du, dv, H, W, fx, fy, cx, cy, zz, lift, v0, v1, v2, fg):
    """methods.slices.slice_samples for one sample a lane, at (du, dv) pixels from the pixel centre.

    Returns:
        ``(cos_t, dist, valid, t, d0, d1, del0, del1, del2)``: cos of the angle to V and the distance,
        both from the lifted origin, validity, the sample S = t (d0, d1, -1) and S - origin.
    """
    u = (j.to(tl.float32) + 0.5) + du
    v = (i.to(tl.float32) + 0.5) + dv
    d0, d1, dt, zc, valid = _surface_at(surf_ptr, b64, u, v, H, W, fx, fy, cx, cy, fg)
    dz = (zc - zz) + dt
    # S - origin = (t - z) d + z (d - d_p) - lift V, d - d_p = (du / fx, -dv / fy, 0): no cancellation
    del0 = dz * d0 + zz * tc.div(du, fx) - lift * v0
    del1 = dz * d1 + zz * tc.div(-dv, fy) - lift * v1
    del2 = -dz - lift * v2
    dist = tc.sqrt(del0 * del0 + del1 * del1 + del2 * del2)
    cos_t = tc.div(del0 * v0 + del1 * v1 + del2 * v2, tl.maximum(dist, 1e-30))
    cos_t = tl.minimum(tl.maximum(cos_t, -1.0), 1.0)
    return cos_t, dist, valid & (dist > 0), zc + dt, d0, d1, del0, del1, del2


@tc.lazy_jit
def _slice_frame(c_phi, s_phi, fx, fy, v0, v1, v2, n0, n1, n2):
    """methods.slices.slice_frame for screen direction (cos phi, sin phi).

    Returns:
        ``(gamma, cos_g, sin_g, pn_len)``: the signed angle of the projected normal from V (toward
        phi), its cosine and sine (from the projected normal's components) and the projected
        normal's length.
    """
    d0 = tc.div(c_phi, fx)
    d1 = tc.div(-s_phi, fy)
    dv = d0 * v0 + d1 * v1
    o0 = d0 - dv * v0
    o1 = d1 - dv * v1
    o2 = -dv * v2
    on = tc.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    o0 = tc.div(o0, on)
    o1 = tc.div(o1, on)
    o2 = tc.div(o2, on)
    a0 = o1 * v2 - o2 * v1  # ortho x V: the slice plane's normal
    a1 = o2 * v0 - o0 * v2
    a2 = o0 * v1 - o1 * v0
    na = n0 * a0 + n1 * a1 + n2 * a2
    p0 = n0 - na * a0
    p1 = n1 - na * a1
    p2 = n2 - na * a2
    pn_len = tl.maximum(tc.sqrt(p0 * p0 + p1 * p1 + p2 * p2), 1e-12)
    cos_g = tl.minimum(tl.maximum(tc.div(p0 * v0 + p1 * v1 + p2 * v2, pn_len), -1.0), 1.0)
    sin_g = tl.minimum(tl.maximum(tc.div(p0 * o0 + p1 * o1 + p2 * o2, pn_len), -1.0), 1.0)
    # |gamma| from the smaller of |sin| and |cos| (each well conditioned there); sign(0) = +, as the oracle
    g_abs = tl.where(tl.abs(sin_g) < tl.abs(cos_g), _asin_abs(tl.abs(sin_g)), _acos(cos_g))
    gamma = tl.where(sin_g < 0, -g_abs, g_abs)
    return gamma, cos_g, sin_g, pn_len


@tc.lazy_jit
def _popcount32(x):
    """Set bits of int64 values in [0, 2^32) (SWAR)."""
    x = x - ((x >> 1) & 0x55555555)
    x = (x & 0x33333333) + ((x >> 2) & 0x33333333)
    x = (x + (x >> 4)) & 0x0F0F0F0F
    return ((x * 0x01010101) >> 24) & 0xFF


@tc.lazy_jit
def _pixel_setup(depth_ptr, nrm_ptr, par_ptr, H, W, TILE_H: tl.constexpr, TILE_W: tl.constexpr):
    """The tile's pixels, their image's intrinsics and their frames (tc.pixel_frame) with V."""
    b64 = tl.program_id(1).to(tl.int64)
    lane, i, j, in_img, pix = tc.tile_pixels(H, W, TILE_H, TILE_W)
    fx, fy, cx, cy = _load_k(par_ptr + b64 * 4)
    fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view = tc.pixel_frame(depth_ptr, nrm_ptr, b64, i, j, in_img, pix, H * W,
                                                                  fx, fy, cx, cy, tl.float32)
    v0 = tc.div(-x0, xn)
    v1 = tc.div(-x1, xn)
    v2 = tc.div(-x2, xn)
    return b64, lane, i, j, in_img, pix, fx, fy, cx, cy, fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view, v0, v1, v2


@tc.lazy_jit
def _store(out_ptr, b64, H, W, pix, fg, in_img, ao):
    tl.store(out_ptr + b64 * H * W + pix, tl.where(fg, ao.to(tl.float64), float("nan")), mask=in_img)


# --------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------

@tc.lazy_jit
def _surface_kernel(depth_ptr, nrm_ptr, par_ptr, surf_ptr, H, W, TILE_H: tl.constexpr, TILE_W: tl.constexpr):
    """Surface's per-pixel table: n (oriented, unit), depth (NaN on background), bound."""
    b64, lane, i, j, in_img, pix, fx, fy, cx, cy, fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view, v0, v1, v2 = \
        _pixel_setup(depth_ptr, nrm_ptr, par_ptr, H, W, TILE_H, TILE_W)
    # bound = 1.5 LIFT_PIXELS z^2 |n_xy| / (min(fx, fy) max(|x . n|, 0.05 |x|)) (screen.Surface)
    pn = tl.maximum(tl.abs(x0 * n0 + x1 * n1 + x2 * n2), 0.05 * xn)
    bound = tc.div(1.5 * C.LIFT_PIXELS * (zz * zz) * tc.sqrt(n0 * n0 + n1 * n1), tl.minimum(fx, fy) * pn)
    row = surf_ptr + (b64 * H * W + pix) * 8
    tl.store(row, n0, mask=in_img)
    tl.store(row + 1, n1, mask=in_img)
    tl.store(row + 2, n2, mask=in_img)
    tl.store(row + 3, tl.where(fg, zz, float("nan")), mask=in_img)
    tl.store(row + 4, bound, mask=in_img)


@tc.lazy_jit
def _ssao_kernel(depth_ptr, nrm_ptr, par_ptr, surf_ptr, dtab_ptr, ltab_ptr, bayer_ptr, out_ptr, H, W, M, R,
                 TILE_H: tl.constexpr, TILE_W: tl.constexpr):
    """methods.ssao's per_pixel; dtab (16, M, 3): the direction disk, ltab (16, M): the kernel lengths
    R (0.1 + 0.9 u^2) per jitter rank."""
    b64, lane, i, j, in_img, pix, fx, fy, cx, cy, fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view, v0, v1, v2 = \
        _pixel_setup(depth_ptr, nrm_ptr, par_ptr, H, W, TILE_H, TILE_W)
    t0, t1, t2, c0, c1, c2 = tc.tangent_frame(n0, n1, n2, tl.float32)
    rank = tc.bayer_rank(bayer_ptr, i, j)  # rotation
    jrank = tc.bayer_rank(bayer_ptr, i + 2, j + 1)  # jitter
    acc = tl.zeros(lane.shape, tl.float32)
    for m in range(M):
        w0, w1, w2 = tc.ray_direction(dtab_ptr, rank, M, m, t0, t1, t2, c0, c1, c2, n0, n1, n2)
        ln = tl.load(ltab_ptr + jrank * M + m)
        q0 = x0 + ln * w0
        q1 = x1 + ln * w1
        qz = zz - ln * w2
        # geometry.project
        in_front = qz > C.IN_FRONT * zz
        qz_safe = tl.where(in_front, qz, 1.0)
        u = tc.div(fx * q0, qz_safe) + cx
        v = cy - tc.div(fy * q1, qz_safe)
        d0, d1, dt, zc, valid = _surface_at(surf_ptr, b64, u, v, H, W, fx, fy, cx, cy, fg)
        gap = (zc - zz) + dt  # z_scene - z(x)
        # z_scene < q_z (1 - SSAO_MARGIN), as z_scene - q_z = gap + len w_z
        occluded = valid & in_front & (gap + ln * w2 < -C.SSAO_MARGIN * qz)
        # smoothstep(0, 1, t), t = clamp(R / |z - z_scene|, 0, 1)
        tr = tl.minimum(tl.maximum(tc.div(tl.full(gap.shape, R, tl.float32), tl.maximum(tl.abs(gap), 1e-30)), 0.0), 1.0)
        acc += tl.where(occluded, tr * tr * (3.0 - 2.0 * tr), 0.0)
    _store(out_ptr, b64, H, W, pix, fg, in_img, 1.0 - tc.div(acc, tl.full(acc.shape, M, tl.float32)))


@tc.lazy_jit
def _hbao_kernel(depth_ptr, nrm_ptr, par_ptr, surf_ptr, ptab_ptr, rtab_ptr, bayer_ptr, out_ptr, H, W, D, S, R,
                 max_px, TILE_H: tl.constexpr, TILE_W: tl.constexpr):
    """methods.hbao's per_pixel; ptab (16, D, 2): cos, sin of phi_k = 2 pi (k + rot) / D per rotation
    rank; rtab (16, S): (s + jitter) / S per jitter rank."""
    b64, lane, i, j, in_img, pix, fx, fy, cx, cy, fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view, v0, v1, v2 = \
        _pixel_setup(depth_ptr, nrm_ptr, par_ptr, H, W, TILE_H, TILE_W)
    rank = tc.bayer_rank(bayer_ptr, i, j)
    jrank = tc.bayer_rank(bayer_ptr, i + 2, j + 1)
    r_px = tl.minimum(tc.div(R * fx, zz), max_px)
    lift = tc.div(C.ORIGIN_LIFT * zz, tl.maximum(cos_view, 0.05))  # slices.slice_origin
    occ = tl.zeros(lane.shape, tl.float32)
    for k in range(D):
        c_phi = tl.load(ptab_ptr + (rank * D + k) * 2)
        s_phi = tl.load(ptab_ptr + (rank * D + k) * 2 + 1)
        gamma, cos_g, sin_g, pn_len = _slice_frame(c_phi, s_phi, fx, fy, v0, v1, v2, n0, n1, n2)
        top = -sin_g  # sin t = cos(gamma + pi / 2): the running horizon starts at the tangent
        for s in range(S):
            rs = r_px * tl.load(rtab_ptr + jrank * S + s)
            cos_t, dist, valid, t, d0, d1, e0, e1, e2 = _slice_sample(surf_ptr, b64, i, j, rs * c_phi, rs * s_phi,
                                                                      H, W, fx, fy, cx, cy, zz, lift, v0, v1, v2, fg)
            sh = tl.where(valid & (dist <= R), cos_t, -2.0)
            new_top = tl.maximum(top, sh)
            r = tc.div(dist, R)
            occ += tl.maximum(1.0 - r * r, 0.0) * (new_top - top)
            top = new_top
    _store(out_ptr, b64, H, W, pix, fg, in_img, 1.0 - tc.div(occ, tl.full(occ.shape, D, tl.float32)))


@tc.lazy_jit
def _gtao_kernel(depth_ptr, nrm_ptr, par_ptr, surf_ptr, ptab_ptr, rtab_ptr, bayer_ptr, out_ptr, H, W, D, S, R,
                 max_px, fall_r, TILE_H: tl.constexpr, TILE_W: tl.constexpr, HARD: tl.constexpr):
    """methods.gtao's per_pixel; ptab (16, D, 2): phi_k = pi (k + rot) / D; rtab (16, S): ((s + jitter)
    / S)^2; fall_r: max(falloff R, 1e-30); HARD: falloff 0 (a hard cut at R)."""
    b64, lane, i, j, in_img, pix, fx, fy, cx, cy, fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view, v0, v1, v2 = \
        _pixel_setup(depth_ptr, nrm_ptr, par_ptr, H, W, TILE_H, TILE_W)
    rank = tc.bayer_rank(bayer_ptr, i, j)
    jrank = tc.bayer_rank(bayer_ptr, i + 2, j + 1)
    r_px = tl.minimum(tc.div(R * fx, zz), max_px)
    lift = tc.div(C.ORIGIN_LIFT * zz, tl.maximum(cos_view, 0.05))
    num = tl.zeros(lane.shape, tl.float32)
    den = tl.zeros(lane.shape, tl.float32)
    for k in range(D):
        c_phi = tl.load(ptab_ptr + (rank * D + k) * 2)
        s_phi = tl.load(ptab_ptr + (rank * D + k) * 2 + 1)
        gamma, cos_g, sin_g, pn_len = _slice_frame(c_phi, s_phi, fx, fy, v0, v1, v2, n0, n1, n2)
        arcs = tl.zeros(lane.shape, tl.float32)
        for side_i in tl.static_range(2):
            side = 1.0 - 2.0 * side_i
            low = -side * sin_g  # cos(gamma + side pi / 2): the tangent, the lowest horizon
            top = low
            for s in range(S):
                rs = side * r_px * tl.load(rtab_ptr + jrank * S + s)
                cos_t, dist, valid, t, d0, d1, e0, e1, e2 = _slice_sample(surf_ptr, b64, i, j, rs * c_phi,
                                                                          rs * s_phi, H, W, fx, fy, cx, cy, zz, lift,
                                                                          v0, v1, v2, fg)
                if HARD:
                    wgt = tl.where(dist <= R, 1.0, 0.0)
                else:
                    wgt = tl.minimum(tl.maximum(tc.div(R - dist, fall_r), 0.0), 1.0)
                top = tl.maximum(top, tl.where(valid, low + wgt * (cos_t - low), low))
            ang = side * _acos(top)
            h = gamma + tl.minimum(tl.maximum(ang - gamma, -1.5707963267948966), 1.5707963267948966)
            arcs += _arc(h, gamma, cos_g, sin_g)
        full = _arc(gamma + 1.5707963267948966, gamma, cos_g, sin_g) + _arc(gamma - 1.5707963267948966, gamma,
                                                                            cos_g, sin_g)
        num += pn_len * arcs
        den += pn_len * full
    _store(out_ptr, b64, H, W, pix, fg, in_img, tc.div(num, den))


@tc.lazy_jit
def _sector(theta, lo_h, hi_h, c_lo, total, gamma, cos_g, sin_g):
    """vbao's sector(): theta -> C(theta) / C(hi) in [0, 1], times the sector count."""
    theta = tl.minimum(tl.maximum(theta, lo_h), hi_h)
    sgn = tl.where(theta > 0, 1.0, tl.where(theta < 0, -1.0, 0.0))
    c = c_lo + sgn * _arc(theta, gamma, cos_g, sin_g)
    return tl.minimum(tl.maximum(tc.div(c, total), 0.0), 1.0) * C.VBAO_SECTORS


@tc.lazy_jit
def _vbao_kernel(depth_ptr, nrm_ptr, par_ptr, surf_ptr, ptab_ptr, rtab_ptr, bayer_ptr, out_ptr, H, W, D, S, R,
                 max_px, th, TILE_H: tl.constexpr, TILE_W: tl.constexpr):
    """methods.vbao's per_pixel; tables as _gtao_kernel's; th: the thickness behind each sample."""
    tl.static_assert(C.VBAO_SECTORS <= 32)  # the mask: bits of one int64 lane, counted by _popcount32
    b64, lane, i, j, in_img, pix, fx, fy, cx, cy, fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view, v0, v1, v2 = \
        _pixel_setup(depth_ptr, nrm_ptr, par_ptr, H, W, TILE_H, TILE_W)
    rank = tc.bayer_rank(bayer_ptr, i, j)
    jrank = tc.bayer_rank(bayer_ptr, i + 2, j + 1)
    r_px = tl.minimum(tc.div(R * fx, zz), max_px)
    lift = tc.div(C.ORIGIN_LIFT * zz, tl.maximum(cos_view, 0.05))
    one = tl.full(lane.shape, 1, tl.int64)
    num = tl.zeros(lane.shape, tl.float32)
    den = tl.zeros(lane.shape, tl.float32)
    for k in range(D):
        c_phi = tl.load(ptab_ptr + (rank * D + k) * 2)
        s_phi = tl.load(ptab_ptr + (rank * D + k) * 2 + 1)
        gamma, cos_g, sin_g, pn_len = _slice_frame(c_phi, s_phi, fx, fy, v0, v1, v2, n0, n1, n2)
        lo_h = gamma - 1.5707963267948966
        hi_h = gamma + 1.5707963267948966
        c_lo = _arc(lo_h, gamma, cos_g, sin_g)
        total = c_lo + _arc(hi_h, gamma, cos_g, sin_g)
        mask = tl.zeros(lane.shape, tl.int64)
        for side_i in tl.static_range(2):
            side = 1.0 - 2.0 * side_i
            for s in range(S):
                rs = side * r_px * tl.load(rtab_ptr + jrank * S + s)
                cos_f, dist, valid, t, d0, d1, e0, e1, e2 = _slice_sample(surf_ptr, b64, i, j, rs * c_phi,
                                                                          rs * s_phi, H, W, fx, fy, cx, cy, zz, lift,
                                                                          v0, v1, v2, fg)
                # the back face: S moved th further along its camera ray, S + th S / |S|
                sn = tl.maximum(tc.sqrt((t * d0) * (t * d0) + (t * d1) * (t * d1) + t * t), 1e-30)
                b0 = e0 + th * tc.div(t * d0, sn)
                b1 = e1 + th * tc.div(t * d1, sn)
                b2 = e2 + th * tc.div(-t, sn)
                bn = tl.maximum(tc.sqrt(b0 * b0 + b1 * b1 + b2 * b2), 1e-30)
                cos_b = tc.div(b0 * v0 + b1 * v1 + b2 * v2, bn)
                use = valid & (dist <= R)
                a = _sector(side * _acos(tl.where(use, cos_f, 0.0)), lo_h, hi_h, c_lo, total, gamma, cos_g, sin_g)
                b = _sector(side * _acos(tl.where(use, cos_b, 0.0)), lo_h, hi_h, c_lo, total, gamma, cos_g, sin_g)
                # sectors the arc overlaps by more than 1e-6 of a sector
                first = tl.minimum(tl.maximum(tl.floor(tl.minimum(a, b) + 1e-6), 0.0), C.VBAO_SECTORS).to(tl.int64)
                last = tl.minimum(tl.maximum(tl.ceil(tl.maximum(a, b) - 1e-6), 0.0), C.VBAO_SECTORS).to(tl.int64)
                bits = (one << last) - (one << first)
                mask = mask | tl.where(use & (last > first), bits, 0)
        w = pn_len * total
        num += w * (1.0 - tc.div(_popcount32(mask).to(tl.float32), tl.full(mask.shape, C.VBAO_SECTORS, tl.float32)))
        den += w
    _store(out_ptr, b64, H, W, pix, fg, in_img, tc.div(num, den))


#: The jitted kernels; imports triton (first call only).
_kernels = tc.kernel_loader(globals(), "_surface_kernel", "_ssao_kernel", "_hbao_kernel", "_gtao_kernel",
                            "_vbao_kernel")


# --------------------------------------------------------------------------
# host side
# --------------------------------------------------------------------------

def _rot_jitter():
    """(16,) float64 rotation and jitter of each Bayer rank, as screen.pixel_noise computes them."""
    rank = torch.arange(C.BAYER_RANKS, dtype=torch.float64)
    return (rank + 0.5) / 16


@functools.lru_cache(maxsize=32)
def _length_table(samples: int, radius: float, device: str):
    """SSAO's kernel lengths R (0.1 + 0.9 u^2), u = frac(m / phi + jitter), (16, samples) float32."""
    m = torch.arange(samples, dtype=torch.float64)
    u = torch.frac(m[None] * C.SSAO_INV_PHI + _rot_jitter()[:, None])
    return (radius * (0.1 + 0.9 * u * u)).to(device=device, dtype=torch.float32).contiguous()


@functools.lru_cache(maxsize=32)
def _phi_table(directions: int, full_circle: bool, device: str):
    """(16, D, 2) float32 cos, sin of the slice directions per rotation rank: HBAO's
    2 pi (k + rot) / D (full circle), GTAO's and VBAO's pi (k + rot) / D."""
    k = torch.arange(directions, dtype=torch.float64)
    rot = _rot_jitter()[:, None]
    phi = (2 * math.pi * (k + rot) / directions) if full_circle else (math.pi * (k + rot) / directions)
    return torch.stack([torch.cos(phi), torch.sin(phi)], -1).to(device=device, dtype=torch.float32).contiguous()


@functools.lru_cache(maxsize=32)
def _radius_table(steps: int, power: int, device: str):
    """(16, S) float32 ((s + jitter) / S)^power per jitter rank (slices.sample_radii without r_px)."""
    s = (torch.arange(steps, dtype=torch.float64)[None] + _rot_jitter()[:, None]) / steps
    return (s ** power).to(device=device, dtype=torch.float32).contiguous()


def _setup(depth, normals, K, radius, who, tile):
    """Checks; the (B, 4) intrinsics, the surface table (first launch), the grid, the output.
    ``radius`` None: not checked (oriented_normals_triton)."""
    if not isinstance(depth, torch.Tensor) or depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"{who}: `depth` must be a (B, 1, H, W) tensor")
    B, _, H, W = depth.shape
    dev = depth.device
    if not isinstance(normals, torch.Tensor) or tuple(normals.shape) != (B, 3, H, W):
        raise ValueError(f"{who}: `normals` must be the prepared (B, 3, H, W) = {(B, 3, H, W)} normals")
    if not isinstance(K, torch.Tensor) or K.shape[-2:] != (3, 3) or K.dim() not in (2, 3) or \
            (K.dim() == 3 and K.shape[0] not in (1, B)):
        raise ValueError(f"{who}: `K` must be (3, 3) or (B, 3, 3)")
    if normals.device != dev or K.device != dev:
        raise ValueError(f"{who}: `normals` and `K` must be on depth's device {dev}")
    if radius is not None and not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
        raise ValueError(f"{who}: `radius` must be positive and finite, got {radius!r} (run_peer returns ones for 0)")
    tc.check_device(dev, who)
    th, tw = tc.check_tile(tile)
    Kd = K.detach().to(dtype=torch.float64)
    Kd = Kd.expand(B, 3, 3) if Kd.dim() == 2 or Kd.shape[0] == 1 else Kd
    par = torch.stack([Kd[:, 0, 0], Kd[:, 1, 1], Kd[:, 0, 2], Kd[:, 1, 2]], 1).to(torch.float32).contiguous()
    out = torch.empty(B, 1, H, W, dtype=torch.float64, device=dev)
    if out.numel() == 0:
        raise ValueError(f"{who}: `depth` holds no pixel")  # as screen.prepare (check_depth)
    kernels = _kernels()
    grid = (-(-H // th) * -(-W // tw), B)
    depth = depth.detach().contiguous()
    normals = normals.detach().contiguous()
    surf = torch.empty(B * H * W * SURF_STRIDE, dtype=torch.float32, device=dev)
    kernels[0][grid](depth, normals, par, surf, H, W, TILE_H=th, TILE_W=tw, enable_fp_fusion=False)
    bayer = torch.tensor(tc.BAYER4, dtype=torch.int32, device=dev)
    return kernels, grid, depth, normals, par, surf, bayer, out, (H, W), (th, tw)


def oriented_normals_triton(depth, normals, K, tile=TILE) -> torch.Tensor:
    """``Surface(depth, normals, K).normals`` (the normals ``run_peer`` blurs with): the unit normals
    turned toward the camera, a missing one facing it, zero on background; (B, 3, H, W) float32,
    from the kernels' own surface table, so a CUDA ``run_peer`` need not build the float64
    :class:`~vsao_torch.methods.screen.Surface`. Arguments as :func:`ssao_triton`."""
    _, _, _, _, _, surf, _, _, (H, W), _ = _setup(depth, normals, K, None, "oriented_normals_triton", tile)
    table = surf.view(-1, H, W, SURF_STRIDE)
    n = torch.where(torch.isnan(table[..., 3:4]), torch.zeros_like(table[..., :3]), table[..., :3])
    return n.permute(0, 3, 1, 2).contiguous()


def ssao_triton(depth, normals, K, radius: float, samples: int = 16, tile=TILE) -> torch.Tensor:
    """Raw SSAO (methods.ssao.ssao's per-pixel pass, before blur and finish) of prepared inputs.

    Args:
        depth: (B, 1, H, W); normals: (B, 3, H, W) as ``screen.prepare`` returns them; K: (3, 3) or
            (B, 3, 3); radius > 0; samples: kernel points per pixel; tile: (rows, columns) of pixels
            per program, powers of two. CUDA tensors (CPU ones under ``TRITON_INTERPRET=1``).

    Returns:
        (B, 1, H, W) float64 (computed in float32), NaN on background.
    """
    kernels, grid, depth, normals, par, surf, bayer, out, (H, W), (th, tw) = _setup(depth, normals, K, radius,
                                                                                   "ssao_triton", tile)
    dev = str(depth.device)
    dtab, _ = tc.direction_tables(int(samples), torch.float32, dev)
    kernels[1][grid](depth, normals, par, surf, dtab, _length_table(int(samples), float(radius), dev), bayer, out,
                     H, W, int(samples), float(radius), TILE_H=th, TILE_W=tw, enable_fp_fusion=False)
    return out


def hbao_triton(depth, normals, K, radius: float, directions: int = 8, steps: int = 6, tile=TILE) -> torch.Tensor:
    """Raw HBAO (methods.hbao.hbao's per-pixel pass); arguments as :func:`ssao_triton`, directions
    over the full circle and steps per direction as the oracle's. Returns (B, 1, H, W) float64, NaN
    on background."""
    kernels, grid, depth, normals, par, surf, bayer, out, (H, W), (th, tw) = _setup(depth, normals, K, radius,
                                                                                   "hbao_triton", tile)
    dev = str(depth.device)
    kernels[2][grid](depth, normals, par, surf, _phi_table(int(directions), True, dev),
                     _radius_table(int(steps), 1, dev), bayer, out, H, W, int(directions), int(steps), float(radius),
                     float(max(H, W)), TILE_H=th, TILE_W=tw, enable_fp_fusion=False)
    return out


def gtao_triton(depth, normals, K, radius: float, directions: int = 4, steps: int = 8, falloff: float = 0.615,
                tile=TILE) -> torch.Tensor:
    """Raw GTAO (methods.gtao.gtao's per-pixel pass); arguments as :func:`ssao_triton`, the slices,
    steps per side and ``falloff`` as the oracle's. Returns (B, 1, H, W) float64, NaN on background."""
    if not 0 <= falloff <= 1:
        raise ValueError(f"`falloff` must be in [0, 1], got {falloff!r}")
    kernels, grid, depth, normals, par, surf, bayer, out, (H, W), (th, tw) = _setup(depth, normals, K, radius,
                                                                                   "gtao_triton", tile)
    dev = str(depth.device)
    kernels[3][grid](depth, normals, par, surf, _phi_table(int(directions), False, dev),
                     _radius_table(int(steps), 2, dev), bayer, out, H, W, int(directions), int(steps), float(radius),
                     float(max(H, W)), max(falloff * float(radius), 1e-30), TILE_H=th, TILE_W=tw,
                     HARD=falloff == 0, enable_fp_fusion=False)
    return out


def vbao_triton(depth, normals, K, radius: float, directions: int = 4, steps: int = 8,
                thickness: float | None = None, tile=TILE) -> torch.Tensor:
    """Raw VBAO (methods.vbao.vbao's per-pixel pass); arguments as :func:`ssao_triton`, the slices,
    steps per side and ``thickness`` (None: 0.5 R) as the oracle's. Returns (B, 1, H, W) float64,
    NaN on background."""
    kernels, grid, depth, normals, par, surf, bayer, out, (H, W), (th, tw) = _setup(depth, normals, K, radius,
                                                                                   "vbao_triton", tile)
    dev = str(depth.device)
    thick = 0.5 * float(radius) if thickness is None else float(thickness)
    kernels[4][grid](depth, normals, par, surf, _phi_table(int(directions), False, dev),
                     _radius_table(int(steps), 2, dev), bayer, out, H, W, int(directions), int(steps), float(radius),
                     float(max(H, W)), thick, TILE_H=th, TILE_W=tw, enable_fp_fusion=False)
    return out
