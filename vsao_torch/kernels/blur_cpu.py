"""Fused numba CPU kernel for the edge-aware blur; its oracle is
:func:`vsao_torch.methods.screen.edge_aware_blur_torch`.

Per pixel, the 25 taps in the oracle's order with the oracle's roundings
(float64, no FMA contraction): tap weight, depth weight
``exp(-((z_q - z_p) / sigma)^2)``, crease weight ``max(n_q . n_p, 0)^8``
(three squarings, as the oracle), then ``acc += w * ao_q`` and ``wsum += w``.
Depth and normals are read as they come, float32 or float64, and widened to
float64 (exactly, as the oracle's ``.double()``) in a scratch of the rows a
block of work reads, a few hundred KiB: no float64 copy of the images.

The depth weight's exp is torch's own (MKL VML on this build, not glibc's:
1 ulp apart on a few % of inputs, see march_cpu), so it is taken by
``torch.exp`` between two numba passes, and the weight of a pixel pair is the
same from either end (its argument is symmetric, bit for bit): pass 1 writes
the argument of the 12 pairs to a pixel's "forward" neighbours (below, or
right on its row), torch.exp turns them into weights in place, pass 2 blurs,
reading a backward neighbour's weight from that neighbour's forward entry.
The buffer covers a band of rows at a time (:data:`BAND_PIXELS`), so it
stays small at any image size. A tap on a background or off-image pixel
weighs 0 in the oracle unless a NaN makes it NaN (a NaN centre depth, NaN
normals): pass 2 keeps those NaNs, so background NaN handling is the
oracle's too.

Threads: both passes are serial ``nogil`` functions called on blocks of a
band's rows from the shared pool (:mod:`vsao_torch.kernels.threads`: no
``prange``, whose compile costs seconds more on a cold cache); torch.exp
runs between them on the calling thread, with torch's own threads. NumPy's
error model (no ZeroDivisionError checks: sigma > 0 and the clamped weight
sum never divide by zero) makes the passes 7 % cheaper.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from ..constants import BLUR_SIGMA_DIVISOR, BLUR_TAP_SUM, BLUR_TAPS, BLUR_WEIGHT_FLOOR
from .threads import num_threads, run_jobs, thread_pool

__all__ = ["edge_aware_blur_numba", "BAND_PIXELS"]

#: Pixels per band of rows: the pair buffer is 12 float64 per pixel of a
#: band (3 MiB), so it stays near cache size at any image size. Each band
#: recomputes the pairs of the 2 rows above it (2 % more exp at 640 x 480).
BAND_PIXELS = 1 << 15

_TAP = np.array(BLUR_TAPS) / BLUR_TAP_SUM  # as the oracle: every residue mod 4 weighs the same
# The 12 forward offsets (dy, dx): later rows, or the same row to the right.
_FORWARD = np.array([(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3) if dy > 0 or (dy == 0 and dx > 0)],
                    dtype=np.int64)
# For tap (dy + 2, dx + 2): f >= 0 reads the pixel's own forward entry f, -1 - f
# the neighbour's entry f (offset (-dy, -dx)), and 12 marks the centre.
_PAIR = np.full((5, 5), 12, dtype=np.int64)
for _f, (_dy, _dx) in enumerate(_FORWARD):
    _PAIR[_dy + 2, _dx + 2] = _f
    _PAIR[2 - _dy, 2 - _dx] = -1 - _f


@njit(cache=True, nogil=True, error_model="numpy")
def _widen_rows(src, s0, s1):
    """Rows s0..s1-1 of the flattened (B * H, W) planes of src (B, C, H, W),
    as float64 (C, s1 - s0, W): each value converted once, not at every tap
    that reads it (that cost the float32 blur 10 %)."""
    B, C, H, W = src.shape
    out = np.empty((C, s1 - s0, W))
    for r in range(s0, s1):
        b = r // H
        i = r - b * H
        for c in range(C):
            for j in range(W):
                out[c, r - s0, j] = src[b, c, i, j]
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _pair_arguments(r0, r1, e0, ao, z, sigma, fwd, arg):
    """arg[f, (row - e0) * W + j] = -((z_q - z_p) / sigma)^2 for rows r0..r1-1
    of the flattened (B * H, W) image, q = p + fwd[f], both foreground and in
    the same image (else 0: unused); z float32 or float64."""
    B, _, H, W = ao.shape
    s1 = min(r1 + 2, B * H)  # forward neighbours lie up to 2 rows below
    zw = _widen_rows(z, r0, s1)[0]
    for r in range(r0, r1):
        b = r // H
        i = r - b * H
        for j in range(W):
            base = (r - e0) * W + j
            ok = math.isfinite(ao[b, 0, i, j])
            zp = zw[r - r0, j]
            for f in range(fwd.shape[0]):
                ii = i + fwd[f, 0]
                jj = j + fwd[f, 1]
                a = 0.0
                if ok and ii < H and 0 <= jj < W and math.isfinite(ao[b, 0, ii, jj]):
                    d = (zw[r + fwd[f, 0] - r0, jj] - zp) / sigma
                    a = -(d * d)
                arg[f, base] = a


@njit(cache=True, nogil=True, error_model="numpy")
def _blur_rows(r0, r1, e0, ao, z, nrm, sigma, tap, pair, weight, out):
    """Blur rows r0..r1-1; ``weight``: the pair weights of rows e0.. (e0 <= r0 - 2 or 0).
    z, nrm float32 or float64."""
    B, _, H, W = ao.shape
    s0, s1 = max(r0 - 2, 0), min(r1 + 2, B * H)  # the rows the taps reach
    nw = _widen_rows(nrm, s0, s1)
    for r in range(r0, r1):
        b = r // H
        i = r - b * H
        for j in range(W):
            a_p = ao[b, 0, i, j]
            if not math.isfinite(a_p):
                out[b, 0, i, j] = a_p
                continue
            zp = np.float64(z[b, 0, i, j])
            n0 = nw[0, r - s0, j]
            n1 = nw[1, r - s0, j]
            n2 = nw[2, r - s0, j]
            acc = 0.0
            wsum = 0.0
            for dy in range(5):
                ii = i + dy - 2
                for dx in range(5):
                    jj = j + dx - 2
                    w = tap[dy] * tap[dx]
                    inside = 0 <= ii < H and 0 <= jj < W
                    m0 = m1 = m2 = 0.0  # the oracle pads normals with zeros
                    a_q = 0.0
                    valid = False
                    if inside:
                        q = r + dy - 2 - s0
                        m0 = nw[0, q, jj]
                        m1 = nw[1, q, jj]
                        m2 = nw[2, q, jj]
                        a_q = ao[b, 0, ii, jj]
                        valid = math.isfinite(a_q)
                    if valid:
                        f = pair[dy, dx]
                        if f == 12:  # the centre: the argument is -0 (exp: 1) or NaN, exact in any exp
                            d = (zp - zp) / sigma
                            e = math.exp(-(d * d))
                        elif f >= 0:
                            e = weight[f, (r - e0) * W + j]
                        else:
                            e = weight[-1 - f, (b * H + ii - e0) * W + jj]
                        w = w * e
                    else:
                        # The oracle's tap weighs 0 * exp(-((0 - z_p) / sigma)^2): 0, or NaN where that is NaN.
                        d = (0.0 - zp) / sigma
                        w = w * 0.0 if d * d == d * d else math.nan
                        a_q = 0.0
                    c = (m0 * n0 + m1 * n1) + m2 * n2
                    c = 0.0 if c < 0.0 else c  # clamp(min=0); NaN stays NaN
                    c = c * c
                    c = c * c
                    w = w * (c * c)
                    acc += w * a_q
                    wsum += w
            out[b, 0, i, j] = acc / (BLUR_WEIGHT_FLOOR if wsum < BLUR_WEIGHT_FLOOR else wsum)


def _blocks(r0: int, r1: int, n: int):
    """[r0, r1) in at most ``n`` contiguous blocks of rows, as (start, stop) pairs."""
    cuts = np.linspace(r0, r1, min(n, r1 - r0) + 1).round().astype(np.int64)
    return list(zip(cuts[:-1].tolist(), cuts[1:].tolist()))


def _as_read(depth: torch.Tensor, normals: torch.Tensor):
    """Depth and normals as contiguous arrays the kernels read as they are:
    float32 or float64 of one dtype (one compiled specialisation each, a few
    seconds of compile on a cold cache), else both widened to float64. Every
    widening is exact, so each way reads the values the oracle reads."""
    z, n = depth.detach(), normals.detach()
    if z.dtype != n.dtype or z.dtype not in (torch.float32, torch.float64):
        z, n = z.double(), n.double()
    return z.contiguous().numpy(), n.contiguous().numpy()


def edge_aware_blur_numba(ao: torch.Tensor, depth: torch.Tensor, normals: torch.Tensor, radius: float) -> torch.Tensor:
    """Same contract as :func:`vsao_torch.methods.screen.edge_aware_blur_torch`
    for float64 ``ao`` (B, 1, H, W) (CPU tensors): bitwise its result.
    depth (B, 1, H, W) and normals (B, 3, H, W) of any float dtype (float32
    or float64 ones of one dtype are read in place). Threads: numba's count."""
    if ao.dtype != torch.float64:
        raise TypeError(f"`ao` must be float64 for the blur kernel, got {ao.dtype}")
    B, _, H, W = ao.shape
    a = ao.detach().contiguous().numpy()
    z, n = _as_read(depth, normals)
    sigma = np.float64(radius / BLUR_SIGMA_DIVISOR)  # as the oracle: R / 4 in Python floats
    out = np.empty_like(a)
    rows = B * H
    band = max(1, BAND_PIXELS // max(W, 1))
    nf = _FORWARD.shape[0]
    buf = np.empty(nf * (band + 2) * W)
    threads = num_threads()
    pool = thread_pool(threads)
    for r0 in range(0, rows, band):
        r1 = min(rows, r0 + band)
        e0 = max(r0 - 2, 0)  # backward neighbours lie up to 2 rows above
        arg = buf[:nf * (r1 - e0) * W].reshape(nf, (r1 - e0) * W)
        run_jobs(pool, _pair_arguments, [(lo, hi, e0, a, z, sigma, _FORWARD, arg)
                                         for lo, hi in _blocks(e0, r1, threads)])
        w = torch.from_numpy(arg)
        torch.exp(w, out=w)
        run_jobs(pool, _blur_rows, [(lo, hi, e0, a, z, n, sigma, _TAP, _PAIR, arg, out)
                                    for lo, hi in _blocks(r0, r1, threads)])
    return torch.from_numpy(out)
