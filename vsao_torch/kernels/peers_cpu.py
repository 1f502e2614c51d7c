"""Fused numba CPU kernels for the screen-space peers SSAO, HBAO, GTAO and
VBAO; their oracle is :func:`vsao_torch.methods.screen.peer_ao_torch` (the
methods' ``<name>_per_pixel`` bodies over a :class:`~vsao_torch.methods.screen.Surface`).

Two passes, both serial ``nogil`` functions on interleaved image rows from
the shared pool (:mod:`vsao_torch.kernels.threads`, as ``march_cpu``):

1. the surface (``Surface.__init__``): per pixel its view-space position,
   oriented unit normal (``pixel_frame``, shared with ``march_cpu``'s
   ``frame_at``), foreground flag and tangent-plane bound, in flat arrays with
   one extra row for off-image and background look-ups, as the oracle's;
2. per foreground pixel, the method's whole estimate: every sample's screen
   position, its ``Surface.at`` tangent-plane look-up, validity and range
   tests and the reduction, in registers. Nothing of size pixels x samples
   is stored.

What depends on the pixel noise alone (16 Bayer ranks: the SSAO directions'
disk and kernel lengths, the slices' cos/sin phi, the step radii) comes from
tables built with the oracles' own torch ops (``kernels.shared``), so those
values are bitwise the oracle's. Arithmetic is done in the oracle's order
and roundings (float64, no FMA contraction; ``Tensor.norm`` as torch's FMA
form, ``march_cpu.norm3``). What is not bitwise: the per-pixel
transcendentals (acos of the slice normal angle, cos/sin of gamma and of the
horizons, acos of the sample angles) are numba's libm, torch's are MKL VML
(1 ulp apart on a small share of inputs), and torch's inner sums (SSAO's
mean over samples, HBAO's sum over steps) use SIMD lanes where the kernel
sums left to right. tests/test_kernels_peers.py bounds the raw AO's
difference from the oracle at 1e-12 (it sees 8e-16 at most).

Work per sample against the published costs:

- SSAO (Mittring 2007): one depth fetch per sample, as published, plus the
  tangent-plane reconstruction (one dot product and a division) that
  replaces the raw depth read, and the sample's projection (two divisions).
- HBAO (Bavoil, Sainz, Dimitrov 2008): per step one fetch, the horizon
  update (a running max) and the attenuation, as published; the sample's
  elevation takes a norm (sqrt) and a division, where the paper's tangent
  form takes an atan. Per direction, the slice frame (one acos, one cos).
- GTAO (Jimenez et al. 2016): per step one fetch and a max into the side's
  horizon, as published; per slice two acos (the horizons, as published),
  plus the slice-frame acos and two cos of the tangent, and the analytic
  cos-weighted integral as four arcs (each cos gamma, cos(2h - gamma),
  sin gamma, as the oracle writes them; the paper's closed form needs the
  same few terms once per slice).
- VBAO (Therrien et al. 2023): per step one fetch plus the back face (a
  second norm) and two sector look-ups, each an acos and an arc (two cos,
  one sin): the published method's per-sample cost is the two angles (it
  uses atan or a fast acos) and a shift, in uniform-angle sectors. Our
  equal-weight (cos-weighted) sectors are what adds the arcs per sample,
  which is why VBAO's sample is the dearest of the four.

Measured (benchmarks/results/peers_speed.md) under heavy load, so only
roughly: every fused peer at its default took 0.6-1.1x the time of ``vsao
depth balanced`` in the same run, against 3-28x for the torch oracles.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
import torch
from numba import njit

from ..constants import IN_FRONT, LIFT_PIXELS, ORIGIN_LIFT
from ..constants import SSAO_INV_PHI as INV_PHI, SSAO_NEARER as NEARER
from ..constants import VBAO_SECTORS as SECTORS
from .march_cpu import BAYER4_TABLE, as_read, clamp_max, clamp_min, depth_at, frame_at, maximum, minimum, norm3, row_jobs
from .shared import direction_table, length_table, radius_table, slice_table
from .threads import num_threads, run_jobs, thread_pool

HALF_PI = math.pi / 2

__all__ = ["peer_ao_numba"]

_KERNEL = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
_HELPER = dict(cache=True, inline="always", error_model="numpy")

# The oracles' constants, as numba reads them (module-level numbers are frozen into the code).
_HALF_PI = HALF_PI
_ORIGIN_LIFT = ORIGIN_LIFT
_NEARER = NEARER
_SECTORS = SECTORS

#: The pixels' inputs: image size, flat depth, prepared normals, intrinsics (B, 4: fx, fy, cx, cy).
_Pixels = namedtuple("_Pixels", "H W z nrm cam")
#: The surface (methods.screen.Surface): per flat pixel (plus one last row for off-image and
#: background) position P (n, 3), oriented normal N (n, 3), foreground flag and plane bound.
_Surf = namedtuple("_Surf", "B H W P N valid bound")


# --------------------------------------------------------------------------
# pass 1: the surface
# --------------------------------------------------------------------------

@njit(**_HELPER)
def _norm2(a, b):
    """Tensor.norm(dim=1) of a (N, 2) row (torch's FMA form, as norm3)."""
    return norm3(a, b, 0.0)


@njit(**_KERNEL)
def _surface_rows(r0, rstep, px, P, N, valid, bound):
    """Surface.__init__ for the pixels of rows r0, r0 + rstep, ... (rows b * H + i)."""
    W = px.W
    for r in range(r0, (P.shape[0] - 1) // W, rstep):
        for p in range(r * W, r * W + W):
            zz = depth_at(px.z, p, P)
            if zz > 0.0:
                f = frame_at(p, zz, px.H, W, px.nrm, px.cam)
                P[p, 0] = f.x0
                P[p, 1] = f.x1
                P[p, 2] = f.x2
                N[p, 0] = f.n0
                N[p, 1] = f.n1
                N[p, 2] = f.n2
                valid[p] = True
                z2 = -f.x2
                pn = clamp_min(abs(f.x0 * f.n0 + f.x1 * f.n1 + f.x2 * f.n2), 0.05 * f.xn)
                nxy = _norm2(f.n0, f.n1)
                bound[p] = 1.5 * LIFT_PIXELS * (z2 * z2) * nxy / (minimum(f.fx, f.fy) * pn)


# --------------------------------------------------------------------------
# shared per-sample helpers
# --------------------------------------------------------------------------

@njit(**_HELPER)
def _at(sf, b, u, v, fx, fy, cx, cy):
    """Surface.at for one screen position: the point (3 floats) and its validity."""
    H = sf.H
    W = sf.W
    ju = np.floor(u)
    iv = np.floor(v)
    row = sf.B * H * W
    if ju >= 0 and ju < W and iv >= 0 and iv < H:
        row = b * (H * W) + np.int64(iv) * W + np.int64(ju)
    ok = sf.valid[row]
    p0 = sf.P[row, 0]
    p1 = sf.P[row, 1]
    p2 = sf.P[row, 2]
    m0 = sf.N[row, 0]
    m1 = sf.N[row, 1]
    m2 = sf.N[row, 2]
    bd = sf.bound[row]
    d0 = (u - cx) / fx
    d1 = -(v - cy) / fy
    d2 = -1.0
    zc = -p2
    t = (p0 * m0 + p1 * m1 + p2 * m2) / (d0 * m0 + d1 * m1 + d2 * m2)
    if not math.isfinite(t):
        t = zc
    t = minimum(maximum(t, zc - bd), zc + bd)
    return t * d0, t * d1, t * d2, ok


@njit(**_HELPER)
def _clamp(x, lo, hi):  # torch.clamp(x, lo, hi): NaN stays NaN
    return clamp_max(clamp_min(x, lo), hi)


@njit(**_HELPER)
def _slice_frame(f, v0, v1, v2, cp, sp):
    """methods.slices.slice_frame for one pixel and (cos phi, sin phi): (gamma, |n_p|)."""
    d0 = cp / f.fx
    d1 = -sp / f.fy
    d2 = 0.0
    dv = d0 * v0 + d1 * v1 + d2 * v2
    o0 = d0 - dv * v0
    o1 = d1 - dv * v1
    o2 = d2 - dv * v2
    on = norm3(o0, o1, o2)
    o0 = o0 / on
    o1 = o1 / on
    o2 = o2 / on
    a0 = o1 * v2 - o2 * v1  # torch.cross(ortho, view)
    a1 = o2 * v0 - o0 * v2
    a2 = o0 * v1 - o1 * v0
    na = f.n0 * a0 + f.n1 * a1 + f.n2 * a2
    p0 = f.n0 - na * a0
    p1 = f.n1 - na * a1
    p2 = f.n2 - na * a2
    pl = clamp_min(norm3(p0, p1, p2), 1e-12)
    cg = _clamp((p0 * v0 + p1 * v1 + p2 * v2) / pl, -1.0, 1.0)
    sgn = -1.0 if p0 * o0 + p1 * o1 + p2 * o2 < 0 else 1.0
    return sgn * math.acos(cg), pl


@njit(**_HELPER)
def _origin(f, v0, v1, v2):
    """methods.slices.slice_origin: x lifted ORIGIN_LIFT of its depth above its plane, along V."""
    zz = -f.x2
    c = clamp_min(f.n0 * v0 + f.n1 * v1 + f.n2 * v2, 0.05)
    s = _ORIGIN_LIFT * zz / c
    return f.x0 + s * v0, f.x1 + s * v1, f.x2 + s * v2


@njit(**_HELPER)
def _slice_sample(sf, f, o0, o1, o2, v0, v1, v2, rad, cp, sp):
    """methods.slices.slice_samples for one sample at signed screen distance ``rad`` (side * r):
    (cos theta, distance, the point, valid)."""
    u = (f.j + 0.5) + rad * cp
    v = (f.i + 0.5) + rad * sp
    s0, s1, s2, ok = _at(sf, f.b, u, v, f.fx, f.fy, f.cx, f.cy)
    e0 = s0 - o0
    e1 = s1 - o1
    e2 = s2 - o2
    dist = norm3(e0, e1, e2)
    ct = (e0 * v0 + e1 * v1 + e2 * v2) / clamp_min(dist, 1e-30)
    return _clamp(ct, -1.0, 1.0), dist, s0, s1, s2, ok and dist > 0


@njit(**_HELPER)
def _arc(h, g):
    """methods.slices.arc: the cos-weighted slice measure between 0 and h."""
    return 0.25 * (math.cos(g) - math.cos(2 * h - g)) + 0.5 * h * math.sin(g)


@njit(**_HELPER)
def _sign(x):  # torch.sign
    if x > 0:
        return 1.0
    if x < 0:
        return -1.0
    return x * 0.0 if x != x else 0.0


# --------------------------------------------------------------------------
# pass 2: one kernel per method
# --------------------------------------------------------------------------

@njit(**_KERNEL)
def _ssao_rows(r0, rstep, px, sf, R, dtab, utab, out):
    """methods.ssao.ssao_per_pixel for the foreground pixels of rows r0, r0 + rstep, ..."""
    W = px.W
    M = dtab.shape[1]
    for r in range(r0, out.shape[0] // W, rstep):
        for p in range(r * W, r * W + W):
            zz = depth_at(px.z, p, out)
            if not zz > 0.0:
                continue
            f = frame_at(p, zz, px.H, W, px.nrm, px.cam)
            rank = BAYER4_TABLE[f.i % 4, f.j % 4]
            jrank = BAYER4_TABLE[(f.i + 2) % 4, (f.j + 1) % 4]
            # tangent frame (geometry.tangent_frames)
            s = 1.0 if f.n2 >= 0 else -1.0
            a = -1.0 / (s + f.n2)
            bxy = f.n0 * f.n1 * a
            t0 = 1 + s * (f.n0 * f.n0) * a
            t1 = s * bxy
            t2 = -s * f.n0
            c0 = bxy
            c1 = s + (f.n1 * f.n1) * a
            c2 = -f.n1
            acc = 0.0
            for m in range(M):
                rc = dtab[rank, m, 0]
                rs = dtab[rank, m, 1]
                sz = dtab[rank, m, 2]
                w0 = rc * t0 + rs * c0 + sz * f.n0
                w1 = rc * t1 + rs * c1 + sz * f.n1
                w2 = rc * t2 + rs * c2 + sz * f.n2
                uu = utab[jrank, m]
                ln = R * (0.1 + 0.9 * uu * uu)
                q0 = f.x0 + ln * w0
                q1 = f.x1 + ln * w1
                q2 = f.x2 + ln * w2
                qz = -q2  # geometry.project
                front = qz > IN_FRONT * zz
                qs = qz if front else 1.0
                su = f.fx * q0 / qs + f.cx
                sv = f.cy - f.fy * q1 / qs
                _, _, S2, ok = _at(sf, f.b, su, sv, f.fx, f.fy, f.cx, f.cy)
                zs = -S2
                occ = ok and front and zs < qz * _NEARER
                tt = _clamp(R / clamp_min(abs(zz - zs), 1e-30), 0.0, 1.0)
                acc += (1.0 if occ else 0.0) * (tt * tt * (3 - 2 * tt))
            out[p] = 1 - acc / M


@njit(**_KERNEL)
def _hbao_rows(r0, rstep, px, sf, R, ptab, rtab, out):
    """methods.hbao.hbao_per_pixel for the foreground pixels of rows r0, r0 + rstep, ..."""
    W = px.W
    D = ptab.shape[1]
    S = rtab.shape[1]
    rmax = np.float64(max(px.H, W))
    for r in range(r0, out.shape[0] // W, rstep):
        for p in range(r * W, r * W + W):
            zz = depth_at(px.z, p, out)
            if not zz > 0.0:
                continue
            f = frame_at(p, zz, px.H, W, px.nrm, px.cam)
            rank = BAYER4_TABLE[f.i % 4, f.j % 4]
            jrank = BAYER4_TABLE[(f.i + 2) % 4, (f.j + 1) % 4]
            v0 = -f.x0 / f.xn
            v1 = -f.x1 / f.xn
            v2 = -f.x2 / f.xn
            o0, o1, o2 = _origin(f, v0, v1, v2)
            r_px = clamp_max(R * f.fx / zz, rmax)
            occ = 0.0
            for k in range(D):
                cp = ptab[rank, k, 0]
                sp = ptab[rank, k, 1]
                gamma, _ = _slice_frame(f, v0, v1, v2, cp, sp)
                top = math.cos(gamma + _HALF_PI)
                part = 0.0
                for st in range(S):
                    sh, dist, _, _, _, ok = _slice_sample(sf, f, o0, o1, o2, v0, v1, v2, r_px * rtab[jrank, st],
                                                          cp, sp)
                    if not (ok and dist <= R):
                        sh = -2.0
                    new = sh if (sh >= top or sh != sh) else top  # torch.cummax
                    q = dist / R
                    w = clamp_min(1 - q * q, 0.0)
                    part += w * (new - top)
                    top = new
                occ += part
            out[p] = 1 - occ / D


@njit(**_KERNEL)
def _gtao_rows(r0, rstep, px, sf, R, ptab, rtab, falloff, out):
    """methods.gtao.gtao_per_pixel for the foreground pixels of rows r0, r0 + rstep, ..."""
    W = px.W
    D = ptab.shape[1]
    S = rtab.shape[1]
    rmax = np.float64(max(px.H, W))
    fden = max(falloff * R, 1e-30)
    for r in range(r0, out.shape[0] // W, rstep):
        for p in range(r * W, r * W + W):
            zz = depth_at(px.z, p, out)
            if not zz > 0.0:
                continue
            f = frame_at(p, zz, px.H, W, px.nrm, px.cam)
            rank = BAYER4_TABLE[f.i % 4, f.j % 4]
            jrank = BAYER4_TABLE[(f.i + 2) % 4, (f.j + 1) % 4]
            v0 = -f.x0 / f.xn
            v1 = -f.x1 / f.xn
            v2 = -f.x2 / f.xn
            o0, o1, o2 = _origin(f, v0, v1, v2)
            r_px = clamp_max(R * f.fx / zz, rmax)
            num = 0.0
            den = 0.0
            for k in range(D):
                cp = ptab[rank, k, 0]
                sp = ptab[rank, k, 1]
                gamma, pl = _slice_frame(f, v0, v1, v2, cp, sp)
                h0 = 0.0
                h1 = 0.0
                for si in range(2):
                    side = 1.0 if si == 0 else -1.0
                    low = math.cos(gamma + side * _HALF_PI)
                    mx = -np.inf
                    for st in range(S):
                        ct, dist, _, _, _, ok = _slice_sample(sf, f, o0, o1, o2, v0, v1, v2,
                                                              side * (r_px * rtab[jrank, st]), cp, sp)
                        if falloff > 0:
                            wgt = _clamp((R - dist) / fden, 0.0, 1.0)
                        else:
                            wgt = 1.0 if dist <= R else 0.0
                        shc = low + wgt * (ct - low) if ok else low
                        mx = maximum(mx, shc)
                    top = maximum(low, mx)
                    ang = side * math.acos(top)
                    h = gamma + _clamp(ang - gamma, -_HALF_PI, _HALF_PI)
                    if si == 0:
                        h0 = h
                    else:
                        h1 = h
                num += pl * (_arc(h0, gamma) + _arc(h1, gamma))
                den += pl * (_arc(gamma + _HALF_PI, gamma) + _arc(gamma - _HALF_PI, gamma))
            out[p] = num / den


@njit(**_HELPER)
def _sector(theta, lo, hi, c_lo, total, gamma):
    """vbao's sector(theta): C(theta) / C(hi) in [0, 1], times the sector count."""
    theta = minimum(maximum(theta, lo), hi)
    c = c_lo + _sign(theta) * _arc(theta, gamma)
    return _clamp(c / total, 0.0, 1.0) * _SECTORS


@njit(**_KERNEL)
def _vbao_rows(r0, rstep, px, sf, R, ptab, rtab, th, out):
    """methods.vbao.vbao_per_pixel for the foreground pixels of rows r0, r0 + rstep, ..."""
    W = px.W
    D = ptab.shape[1]
    S = rtab.shape[1]
    rmax = np.float64(max(px.H, W))
    for r in range(r0, out.shape[0] // W, rstep):
        for p in range(r * W, r * W + W):
            zz = depth_at(px.z, p, out)
            if not zz > 0.0:
                continue
            f = frame_at(p, zz, px.H, W, px.nrm, px.cam)
            rank = BAYER4_TABLE[f.i % 4, f.j % 4]
            jrank = BAYER4_TABLE[(f.i + 2) % 4, (f.j + 1) % 4]
            v0 = -f.x0 / f.xn
            v1 = -f.x1 / f.xn
            v2 = -f.x2 / f.xn
            o0, o1, o2 = _origin(f, v0, v1, v2)
            r_px = clamp_max(R * f.fx / zz, rmax)
            num = 0.0
            den = 0.0
            for k in range(D):
                cp = ptab[rank, k, 0]
                sp = ptab[rank, k, 1]
                gamma, pl = _slice_frame(f, v0, v1, v2, cp, sp)
                lo = gamma - _HALF_PI
                hi = gamma + _HALF_PI
                c_lo = _arc(lo, gamma)
                total = c_lo + _arc(hi, gamma)
                mask = np.int64(0)
                for si in range(2):
                    side = 1.0 if si == 0 else -1.0
                    for st in range(S):
                        cf, dist, s0, s1, s2, ok = _slice_sample(sf, f, o0, o1, o2, v0, v1, v2,
                                                                 side * (r_px * rtab[jrank, st]), cp, sp)
                        if not (ok and dist <= R):
                            continue
                        sn = norm3(s0, s1, s2)
                        e0 = s0 + th * s0 / sn - o0  # the back face, along the camera ray
                        e1 = s1 + th * s1 / sn - o1
                        e2 = s2 + th * s2 / sn - o2
                        cb = _clamp((e0 * v0 + e1 * v1 + e2 * v2) / clamp_min(norm3(e0, e1, e2), 1e-30), -1.0, 1.0)
                        a = _sector(side * math.acos(cf), lo, hi, c_lo, total, gamma)
                        b = _sector(side * math.acos(cb), lo, hi, c_lo, total, gamma)
                        first = np.int64(np.floor(minimum(a, b) + 1e-6))
                        last = np.int64(np.ceil(maximum(a, b) - 1e-6))
                        if last > first:
                            mask |= (np.int64(1) << min(max(last, 0), _SECTORS)) - \
                                (np.int64(1) << min(max(first, 0), _SECTORS))
                cnt = 0
                m = mask & 0xFFFFFFFF
                while m:
                    m &= m - 1
                    cnt += 1
                w = pl * total
                num += w * (1 - cnt / _SECTORS)
                den += w
            out[p] = num / den


# --------------------------------------------------------------------------
# host side
# --------------------------------------------------------------------------

def peer_ao_numba(name, depth, normals, K, radius, **params):
    """Same contract as :func:`vsao_torch.methods.screen.peer_ao_torch` for CPU tensors: (raw AO
    (B, 1, H, W) float64, NaN on background; the oriented normals (B, 3, H, W) float64).
    depth and normals float32 or float64 (read as they are). Threads: torch's count."""
    B, _, H, W = depth.shape
    z = as_read(depth, "depth").reshape(-1)
    nrm = as_read(normals, "normals")
    if K.dim() == 2:
        K = K.expand(B, 3, 3)
    Kd = K.detach().double()
    cam = torch.stack([Kd[:, 0, 0], Kd[:, 1, 1], Kd[:, 0, 2], Kd[:, 1, 2]], 1).contiguous().numpy()
    n = B * H * W
    P = np.zeros((n + 1, 3))
    N = np.zeros((n + 1, 3))
    valid = np.zeros(n + 1, dtype=np.bool_)
    bound = np.zeros(n + 1)
    out_t = torch.full((n,), math.nan, dtype=torch.float64)
    out = out_t.numpy()
    facing = torch.from_numpy(N[:n]).view(B, H, W, 3).permute(0, 3, 1, 2)
    if n == 0:
        return out_t.view(B, 1, H, W), facing
    threads = num_threads()
    pool = thread_pool(threads)
    jobs = row_jobs(B * H, threads)
    px = _Pixels(H, W, z, nrm, cam)
    run_jobs(pool, _surface_rows, [(r0, rs, px, P, N, valid, bound) for r0, rs in jobs])
    sf = _Surf(B, H, W, P, N, valid, bound)
    R = float(radius)
    if name == "ssao":
        M = int(params["samples"])
        args = (direction_table(M).numpy(), length_table(M, INV_PHI).numpy())
        fn = _ssao_rows
    else:
        D, S = int(params["directions"]), int(params["steps"])
        ptab = slice_table(D, full_circle=name == "hbao").numpy()
        rtab = radius_table(S, 1 if name == "hbao" else 2).numpy()
        if name == "hbao":
            args, fn = (ptab, rtab), _hbao_rows
        elif name == "gtao":
            args, fn = (ptab, rtab, float(params["falloff"])), _gtao_rows
        else:
            th = params.get("thickness")
            args, fn = (ptab, rtab, 0.5 * R if th is None else float(th)), _vbao_rows
    run_jobs(pool, fn, [(r0, rs, px, sf, R) + args + (out,) for r0, rs in jobs])
    return out_t.view(B, 1, H, W), facing
