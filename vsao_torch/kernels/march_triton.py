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

import torch

from ..constants import IN_FRONT, STEP_SPAN
from . import triton_common as tc
from .shared import step_table

__all__ = ["march_triton", "TILE"]

#: Pixels per program, (rows, columns): 128 lanes, 4 warps. Not tuned on a GPU yet.
TILE = (8, 16)
_DTYPES = (torch.float32, torch.float64)

tl = None  # triton.language, bound by tc.bind() at the first launch (importing this module must not import triton)


@tc.lazy_jit
def _march_kernel(vox_ptr, depth_ptr, nrm_ptr, par_ptr, dtab_ptr, tstab_ptr, bayer_ptr, out_ptr,
                  H, W, NW, M, S,
                  DT: tl.constexpr, TILE_H: tl.constexpr, TILE_W: tl.constexpr, SPAN: tl.constexpr):
    """AO of one tile of image ``program_id(1)``. par (B, 10): fx, fy, cx, cy,
    near, bin size, mu, sqrt(1 - mu^2), R / S, IN_FRONT; dtab (16, M, 3); tstab (16, S); bayer (16,)."""
    b64 = tl.program_id(1).to(tl.int64)
    lane, i, j, in_img, pix = tc.tile_pixels(H, W, TILE_H, TILE_W)
    HW = H * W
    par = par_ptr + b64 * 10
    fx, fy, cx, cy, nb, bs = tc.load_march_params(par)  # nb: near, bs: bin size
    mu = tl.load(par + 6)  # the half step's lowest ray: w . n = sqrt(0.5 / M)
    mu_c = tl.load(par + 7)  # sqrt(1 - mu^2)
    step_len = tl.load(par + 8)  # R / S
    in_front_rel = tl.load(par + 9)

    # ---- pixel frame (screen.pixel_frame): position x, normal n facing the camera, n . r
    fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view = tc.pixel_frame(depth_ptr, nrm_ptr, b64, i, j, in_img, pix, HW,
                                                                  fx, fy, cx, cy, DT)
    # ---- the lift eps (methods.screen.ray_lift): LIFT_BINS bin (n . r) / rz + LIFT_PIXELS (depth / fx) |n_xy|,
    # plus the half step of the lowest ray, max(0, 0.5 w_z (n . r) / rz - mu) R / S
    eps, rz, n_xy = tc.ray_lift(zz, xn, bs, fx, cos_view, n2)
    w_z = mu * n2 + mu_c * n_xy
    eps = eps + tl.maximum(tc.div(0.5 * w_z * cos_view, rz) - mu, 0.0) * step_len
    # LIFT_PULLBACK of it where the origin lies in a set bin of its column (screen.pull_back_lift)
    eps = tc.pulled_back(eps, fg, zz, x0, x1, x2, n0, n1, n2, fx, fy, cx, cy, nb, bs, in_front_rel, vox_ptr, b64, H, W,
                         NW, PIXEL_MAJOR=False)
    o0 = x0 + eps * n0
    o1 = x1 + eps * n1
    o2 = x2 + eps * n2
    # ---- tangent frame (geometry.tangent_frames, Duff et al. 2017), Bayer ranks (screen.pixel_noise)
    t0, t1, t2, c0, c1, c2 = tc.tangent_frame(n0, n1, n2, DT)
    rank = tc.bayer_rank(bayer_ptr, i, j)  # rotation
    jrank = tc.bayer_rank(bayer_ptr, i + 2, j + 1)  # jitter

    lo_max = NW * 32 - 1
    vox = vox_ptr + b64 * NW * HW
    one = tl.full(lane.shape, 1, tl.int64)
    visible = tl.zeros(lane.shape, tl.int32)
    for m in range(M):
        # ray m (screen.cosine_directions)
        d0, d1, d2 = tc.ray_direction(dtab_ptr, rank, M, m, t0, t1, t2, c0, c1, c2, n0, n1, n2)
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
            jj = tl.floor(tc.div(fx * q0, qz_safe) + cx)
            ii = tl.floor(cy - tc.div(fy * q1, qz_safe))
            bq = tl.floor(tc.div(qz - nb, bs))
            bh = tl.floor(tc.div(0.5 * (prev_z + qz) - nb, bs))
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
                mask = tc.word_bits(lo_i, hi_i, w, one)  # the interval's bits in word w
                word = tl.load(col + w.to(tl.int64) * HW, mask=use, other=0).to(tl.int64)
                blocked = blocked | (use & ((word & mask) != 0))
        visible += tl.where(blocked, 0, 1)
    tc.store_ao(out_ptr, b64, HW, pix, fg, in_img, visible, M)  # k / M


#: The jitted kernel; imports triton (first call only).
_kernel = tc.kernel_loader(globals(), "_march_kernel")


@functools.lru_cache(maxsize=32)
def _step_table(steps: int, radius: float, dtype: torch.dtype, device: str):
    """Step distances (16, S) on ``device``, as :func:`triton_common.direction_tables` builds its tables."""
    return step_table(steps, radius, torch.float64).to(device=device, dtype=dtype).contiguous()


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
    B, NW, H, W = tc.check_march_inputs(voxels, depth, normals)
    dev = depth.device
    tc.check_device(dev, "march_triton")
    th, tw = tc.check_tile(tile)
    kernel = _kernel()
    mu = math.sqrt(0.5 / int(directions))  # as ray_lift, in Python float64
    par = tc.march_params(K, near, far, B, NW, dev, (mu, math.sqrt(1 - mu * mu), float(radius) / int(steps), IN_FRONT),
                          dtype)
    dtab, bayer = tc.direction_tables(int(directions), dtype, str(dev))
    tstab = _step_table(int(steps), float(radius), dtype, str(dev))
    out = torch.empty(B, 1, H, W, dtype=torch.float64, device=dev)
    if B * H * W == 0:
        return out
    grid = (((H + th - 1) // th) * ((W + tw - 1) // tw), B)
    kernel[grid](voxels.detach().contiguous(), depth.detach().contiguous(), normals.detach().contiguous(), par, dtab,
                 tstab, bayer, out, H, W, NW, int(directions), int(steps),
                 DT=tl.float32 if dtype == torch.float32 else tl.float64, TILE_H=th, TILE_W=tw, SPAN=STEP_SPAN,
                 enable_fp_fusion=False)
    return out
