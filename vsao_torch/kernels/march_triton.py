"""Triton kernel (CUDA) for the oriented VSAO march; its oracle is
:func:`vsao_torch.methods.vsao.march_voxels_torch`.

One program per tile of TILE_H x TILE_W pixels of one image (a 2D tile, so
that the columns its rays visit overlap and stay in cache); every lane is a
pixel, background lanes are masked. Inside, a loop over the M directions and
the S steps of each does what the oracle does per pixel: the pixel frame,
the lift ``eps`` off the surface (one bin and the surface's slope across a
pixel, as a lift along the normal), the Bayer rotation and jitter, the
Fibonacci cosine direction, and per step the projected column, the
half-step bin range and a masked AND against at most 3 packed words. A ray
stops at its first hit: its lane's loads are masked off for the remaining
steps. No host synchronisation: the foreground test is in the kernel, the
per-image constants are small device tensors.

Precision. ``dtype=torch.float32`` (the default) computes in float32;
``torch.float64`` in float64. Either way every operation is one IEEE
operation in the oracle's order: divisions and square roots are the
correctly rounded ``div_rn`` / ``sqrt_rn`` (Triton's plain float32 ``/`` and
``sqrt`` compile to the approximate ``div.full.f32`` and
``sqrt.approx.ftz.f32``) and FMA contraction is off
(``enable_fp_fusion=False``), so a CUDA run and a ``TRITON_INTERPRET=1`` run
(numpy, IEEE) of the same inputs give the same bits (one exception: the
float32 floor compiles to ``cvt.rmi.ftz``, which floors a negative subnormal
to 0, not -1; no column or bin argument is subnormal in practice). Compiled
for sm_90: 54 registers (float64: 89), no spills. Against the float64
oracle, float64 differs only where torch is not plain IEEE (``Tensor.norm``
uses FMA, ``torch.sqrt`` is MKL's; see ``march_cpu``), float32 where a
``floor`` of a screen position or bin index lands on the other side of an
integer; both move a ray from blocked to open or back, so the AO of a pixel
(k / M) changes by whole rays on a small fraction of pixels
(tests/test_kernels_triton.py states and tests the tolerance).

triton is imported on first launch, never when this module is imported:
importing triton after an OpenGL render in the same process crashes unless
``vsao_torch.render`` preloaded it (see there).
"""
from __future__ import annotations

import functools
import math
import os

import torch

from ..geometry import IN_FRONT

__all__ = ["march_triton", "TILE"]

#: Pixels per program, (rows, columns): 128 lanes, 4 warps. Not tuned on a GPU yet.
TILE = (8, 16)
#: Bins one step tests at most: 64 bins span at most 3 words (as the oracle's STEP_SPAN).
_SPAN = 64
#: 4x4 ordered-dither ranks, as the oracle's per-pixel rotation and jitter.
_BAYER4 = (0, 8, 2, 10, 12, 4, 14, 6, 3, 11, 1, 9, 15, 7, 13, 5)
_DTYPES = (torch.float32, torch.float64)

# Importing this module must not import triton: ``tl`` is bound to
# triton.language by _kernel() on first use (the kernels look it up when they
# compile), and the functions marked _lazy_jit are replaced by their
# triton.jit versions then.
tl = None
_JIT = []


def _lazy_jit(fn):
    _JIT.append(fn.__name__)
    return fn


@_lazy_jit
def _div(a, b):
    """a / b correctly rounded (float32 ``/`` is approximate on CUDA; float64's is IEEE)."""
    if a.dtype == tl.float32:
        r = tl.math.div_rn(a, b)
    else:
        r = a / b
    return r


@_lazy_jit
def _sqrt(a):
    """sqrt(a) correctly rounded."""
    if a.dtype == tl.float32:
        r = tl.math.sqrt_rn(a)
    else:
        r = tl.sqrt(a)
    return r


@_lazy_jit
def _march_kernel(vox_ptr, depth_ptr, nrm_ptr, par_ptr, dtab_ptr, tstab_ptr, bayer_ptr, out_ptr,
                  H, W, NW, M, S,
                  DT: tl.constexpr, TILE_H: tl.constexpr, TILE_W: tl.constexpr, SPAN: tl.constexpr):
    """AO of one tile of image ``program_id(1)``. par (B, 10): fx, fy, cx, cy,
    near, bin size, mu, sqrt(1 - mu^2), R / S, IN_FRONT; dtab (16, M, 3); tstab (16, S); bayer (16,)."""
    b = tl.program_id(1)
    tiles_w = tl.cdiv(W, TILE_W)
    lane = tl.arange(0, TILE_H * TILE_W)
    i = (tl.program_id(0) // tiles_w) * TILE_H + lane // TILE_W
    j = (tl.program_id(0) % tiles_w) * TILE_W + lane % TILE_W
    HW = H * W
    in_img = (i < H) & (j < W)
    pix = i * W + j
    b64 = b.to(tl.int64)
    zr = tl.load(depth_ptr + b64 * HW + pix, mask=in_img, other=0)
    fg = in_img & (zr > 0) & (zr < float("inf"))  # finite and positive (NaN compares False)
    zz = tl.where(fg, zr, 1).to(DT)
    par = par_ptr + b64 * 10
    fx = tl.load(par)
    fy = tl.load(par + 1)
    cx = tl.load(par + 2)
    cy = tl.load(par + 3)
    nb = tl.load(par + 4)
    bs = tl.load(par + 5)
    mu = tl.load(par + 6)  # the half step's lowest ray: w . n = sqrt(0.5 / M)
    mu_c = tl.load(par + 7)  # sqrt(1 - mu^2)
    step_len = tl.load(par + 8)  # R / S
    in_front_rel = tl.load(par + 9)

    # ---- pixel frame (screen.pixel_frame): position x, view vector v, normal n facing the camera
    x0 = _div(j.to(DT) + 0.5 - cx, fx) * zz
    x1 = _div(-(i.to(DT) + 0.5 - cy), fy) * zz
    x2 = -zz
    xn = _sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    v0 = _div(-x0, xn)
    v1 = _div(-x1, xn)
    v2 = _div(-x2, xn)
    nrm = nrm_ptr + b64 * 3 * HW + pix
    n0 = tl.load(nrm, mask=fg, other=0).to(DT)
    n1 = tl.load(nrm + HW, mask=fg, other=0).to(DT)
    n2 = tl.load(nrm + 2 * HW, mask=fg, other=0).to(DT)
    nl = _sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    has_n = nl > 1e-6  # False for a zero or NaN normal: then face the camera
    nd = tl.maximum(nl, 1e-30)
    n0 = tl.where(has_n, _div(n0, nd), v0)
    n1 = tl.where(has_n, _div(n1, nd), v1)
    n2 = tl.where(has_n, _div(n2, nd), v2)
    flip = n0 * v0 + n1 * v1 + n2 * v2 < 0
    n0 = tl.where(flip, -n0, n0)
    n1 = tl.where(flip, -n1, n1)
    n2 = tl.where(flip, -n2, n2)
    cos_view = n0 * v0 + n1 * v1 + n2 * v2  # n . r >= 0
    n0 = tl.where(fg, n0, 0)  # background lanes: finite garbage, never stored
    n1 = tl.where(fg, n1, 0)
    n2 = tl.where(fg, n2, 1)

    # ---- the lift eps (methods.screen.ray_lift): 1.05 bin (n . r) / rz + 0.71 (depth / fx) |n_xy|, plus the
    # half step of the lowest ray, max(0, 0.5 w_z (n . r) / rz - mu) R / S
    rz = _div(zz, xn)
    n_xy = _sqrt(tl.maximum(1 - n2 * n2, 0.0))
    eps = _div(1.05 * bs * cos_view, rz) + 0.71 * _div(zz, fx) * n_xy
    w_z = mu * n2 + mu_c * n_xy
    eps = eps + tl.maximum(_div(0.5 * w_z * cos_view, rz) - mu, 0.0) * step_len
    o0 = x0 + eps * n0
    o1 = x1 + eps * n1
    o2 = x2 + eps * n2

    # ---- tangent frame (geometry.tangent_frames, Duff et al. 2017)
    sg = tl.where(n2 >= 0, 1.0, -1.0).to(DT)
    a = _div(tl.full(n2.shape, -1.0, DT), sg + n2)
    bxy = n0 * n1 * a
    t0 = 1 + sg * (n0 * n0) * a
    t1 = sg * bxy
    t2 = -sg * n0
    c0 = bxy
    c1 = sg + (n1 * n1) * a
    c2 = -n1
    rank = tl.load(bayer_ptr + (i % 4) * 4 + j % 4)  # rotation rank (screen.pixel_noise)
    jrank = tl.load(bayer_ptr + ((i + 2) % 4) * 4 + (j + 1) % 4)  # jitter rank

    lo_max = NW * 32 - 1
    vox = vox_ptr + b64 * NW * HW
    one = tl.full(lane.shape, 1, tl.int64)
    visible = tl.zeros(lane.shape, tl.int32)
    for m in range(M):
        # ray m (screen.cosine_directions): (r cos phi) t + (r sin phi) b + sqrt(1 - r^2) n
        drow = dtab_ptr + (rank * M + m) * 3
        rc = tl.load(drow)
        rs = tl.load(drow + 1)
        sz = tl.load(drow + 2)
        d0 = rc * t0 + rs * c0 + sz * n0
        d1 = rc * t1 + rs * c1 + sz * n1
        d2 = rc * t2 + rs * c2 + sz * n2
        blocked = ~fg  # background lanes never load
        prev_z = -o2  # the first step's range reaches back to the ray origin
        for s in range(S):
            ts = tl.load(tstab_ptr + jrank * S + s)
            q0 = o0 + ts * d0
            q1 = o1 + ts * d1
            qz = -(o2 + ts * d2)
            # geometry.project
            in_front = qz > in_front_rel * zz
            qz_safe = tl.where(in_front, qz, 1)
            jj = tl.floor(_div(fx * q0, qz_safe) + cx)
            ii = tl.floor(cy - _div(fy * q1, qz_safe))
            bq = tl.floor(_div(qz - nb, bs))
            bh = tl.floor(_div(0.5 * (prev_z + qz) - nb, bs))
            prev_z = qz
            lo = tl.minimum(bh, bq)
            hi = tl.maximum(bh, bq)
            lo = tl.maximum(tl.maximum(lo, hi - (SPAN - 1)), 0)
            live = ~blocked & in_front & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W) & (hi >= 0) & (lo <= lo_max)
            # float -> int only where the values are in range
            lo_i = tl.where(live, lo, 0).to(tl.int32)
            hi_i = tl.where(live, tl.minimum(hi, lo_max), 0).to(tl.int32)
            col = vox + tl.where(live, ii, 0).to(tl.int32) * W + tl.where(live, jj, 0).to(tl.int32)
            w0 = lo_i >> 5
            w1 = hi_i >> 5
            for k in tl.static_range(3):
                w = w0 + k
                use = live & (w <= w1)
                a_bit = tl.minimum(tl.maximum(lo_i - 32 * w, 0), 31).to(tl.int64)
                b_bit = tl.minimum(tl.maximum(hi_i - 32 * w + 1, 0), 32).to(tl.int64)
                mask = ((one << b_bit) - 1) - ((one << a_bit) - 1)  # bits a_bit .. b_bit - 1
                word = tl.load(col + w.to(tl.int64) * HW, mask=use, other=0).to(tl.int64)
                blocked = blocked | (use & ((word & mask) != 0))
        visible += tl.where(blocked, 0, 1)
    ao = visible.to(tl.float64) / M  # k / M in float64, as the oracle: equal counts give equal bits
    tl.store(out_ptr + b64 * HW + pix, tl.where(fg, ao, float("nan")), mask=in_img)


@functools.cache
def _kernel():
    """The jitted kernel; imports triton (first call only)."""
    global tl
    import triton
    import triton.language

    tl = triton.language
    for name in _JIT:
        globals()[name] = triton.jit(globals()[name])
    return _march_kernel


@functools.lru_cache(maxsize=32)
def _tables(directions: int, steps: int, radius: float, dtype: torch.dtype, device: str):
    """Direction disk (16, M, 3), step distances (16, S) and Bayer ranks (16,)
    on ``device``: built on the CPU in float64 with torch's ops (bitwise the
    oracle's values), then rounded to ``dtype``; cached, so a repeated call
    copies nothing to the device."""
    from .march_cpu import direction_table, step_table

    dtab = direction_table(directions, torch.float64).to(device=device, dtype=dtype).contiguous()
    tstab = step_table(steps, radius, torch.float64).to(device=device, dtype=dtype).contiguous()
    bayer = torch.tensor(_BAYER4, dtype=torch.int32, device=device)
    return dtab, tstab, bayer


def march_triton(voxels, near, far, depth, normals, K, radius, directions, steps, dtype=torch.float32,
                 tile=TILE) -> torch.Tensor:
    """Same contract as :func:`vsao_torch.methods.vsao.march_voxels_torch`:
    the visible fraction of ``directions`` rays per foreground pixel.

    CUDA tensors (or CPU tensors with ``TRITON_INTERPRET=1`` set before triton
    is first imported: the Triton interpreter, for tests).

    Args:
        voxels: (B, NW, H, W) int32 packed voxels; near, far: (B,) (or
            numbers) their depth range.
        depth: (B, 1, H, W); normals: (B, 3, H, W); K: (B, 3, 3) or (3, 3).
        radius: float; directions, steps: ints.
        dtype: compute dtype, torch.float32 (default) or torch.float64.
        tile: (rows, columns) of pixels per program; powers of two.

    Returns:
        (B, 1, H, W) float64 on ``depth``'s device, k / directions, NaN on background.
    """
    if dtype not in _DTYPES:
        raise TypeError(f"`dtype` must be torch.float32 or torch.float64, got {dtype}")
    if not isinstance(voxels, torch.Tensor) or voxels.dim() != 4 or voxels.dtype != torch.int32:
        raise ValueError("`voxels` must be a (B, NW, H, W) int32 tensor"
                         + (f", got {tuple(voxels.shape)} {voxels.dtype}" if isinstance(voxels, torch.Tensor) else ""))
    B, NW, H, W = voxels.shape
    dev = depth.device
    if voxels.device != dev or normals.device != dev:
        raise ValueError(f"`voxels` and `normals` must be on depth's device {dev}, got {voxels.device} and "
                         f"{normals.device}")
    if dev.type != "cuda" and os.environ.get("TRITON_INTERPRET") != "1":
        raise ValueError(f"march_triton needs CUDA tensors (or TRITON_INTERPRET=1 for CPU ones), got {dev}")
    if tuple(depth.shape) != (B, 1, H, W) or tuple(normals.shape) != (B, 3, H, W):
        raise ValueError(f"`depth` must be (B, 1, H, W) = {(B, 1, H, W)} and `normals` (B, 3, H, W), got "
                         f"{tuple(depth.shape)} and {tuple(normals.shape)}")
    th, tw = tile
    if th < 1 or tw < 1 or th & (th - 1) or tw & (tw - 1):
        raise ValueError(f"`tile` must be two powers of two, got {tile}")
    kernel = _kernel()
    K = K.detach().to(device=dev, dtype=torch.float64)
    K = K.expand(B, 3, 3) if K.dim() == 2 else K
    near_t = torch.as_tensor(near, device=dev)
    far_t = torch.as_tensor(far, device=dev)
    # As the oracle: near and (far - near) / bins in their own dtype (float64), then the compute dtype.
    bin_size = ((far_t - near_t) / (NW * 32)).reshape(-1).expand(B).double()
    mu = math.sqrt(0.5 / int(directions))  # as ray_lift, in Python float64
    par = torch.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], near_t.reshape(-1).expand(B).double(),
                       bin_size] + [torch.full((B,), c, dtype=torch.float64, device=dev) for c in (
                           mu, math.sqrt(1 - mu * mu), float(radius) / int(steps), IN_FRONT)], 1)
    par = par.to(dtype).contiguous()
    dtab, tstab, bayer = _tables(int(directions), int(steps), float(radius), dtype, str(dev))
    out = torch.empty(B, 1, H, W, dtype=torch.float64, device=dev)
    if B * H * W == 0:
        return out
    grid = (((H + th - 1) // th) * ((W + tw - 1) // tw), B)
    kernel[grid](voxels.detach().contiguous(), depth.detach().contiguous(), normals.detach().contiguous(), par, dtab,
                 tstab, bayer, out, H, W, NW, int(directions), int(steps),
                 DT=tl.float32 if dtype == torch.float32 else tl.float64, TILE_H=th, TILE_W=tw, SPAN=_SPAN,
                 enable_fp_fusion=False)
    return out
