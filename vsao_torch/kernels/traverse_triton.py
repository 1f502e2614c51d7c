"""Triton kernel (CUDA) for the exact traversals of the oriented VSAO march:
the column DDA (oracle :func:`vsao_torch.methods.vsao.march_voxels_dda_torch`)
and the walk through the OR-reduced column pyramid (oracle
:func:`vsao_torch.methods.pyramid.march_voxels_pyramid_torch`, the same hits).

One kernel serves both (``PYRAMID`` a compile-time flag): the DDA is the
pyramid walk held at level 0, so with the flag off the level logic compiles
away and the words are read from the (B, NW, H, W) planes; with it on, from
the flattened levels of :func:`vsao_torch.voxel.pyramid.flatten_pyramid`.
One program per tile of TILE_H x TILE_W pixels of one image, every lane a
pixel, background lanes masked; per direction, a ``while`` loop that runs
until the last ray of the tile stops (at R, behind the camera, at a hit,
leaving the image, or after the oracle's bound on tests). Per iteration a
lane does what the oracle does for one ray and one cell: the exits through
the cell's next vertical and horizontal lines, the bins of the depths at
entry and exit, a masked AND over every word of that interval (as many as it
spans, up to all NW: the exact interval, not a capped one), then the step to
the next cell, or, in the pyramid, one level up after an empty cell and one
down, into the child the ray is in, after an occupied coarse one. The pixel
setup (frame, lift without the step march's half-step term, Bayer rotation,
tangent frame) is the same operations as :mod:`vsao_torch.kernels.march_triton`'s
(written out again: that module's jitted helpers are private to it).
Compiled for sm_90: DDA 64 registers, pyramid 80 (float64: 96, 128), no
spills. Not timed on a GPU yet (tile size, a lane taking its next ray when
its last one stops, and the per-iteration tile reductions are untuned).

Precision, as ``march_triton``: every operation is one IEEE operation in the
oracle's order (``div_rn``, ``sqrt_rn``, ``enable_fp_fusion=False``), so a
CUDA run and a ``TRITON_INTERPRET=1`` run give the same bits (but for
march_triton's one exception: the float32 floor is ``cvt.rmi.ftz``, which
floors a negative subnormal to 0; no bin or column argument is one). What the
oracle recomputes (an exit through a line not crossed, the entry bin, a
coarse cell's exits after a descent) is recomputed here as well, or carried
where the inputs are the same (the entry bin: the last exit's), which gives
the same bits. float64 compute differs from the oracle only where torch is
not plain IEEE (FMA in ``Tensor.norm``, MKL's ``sqrt``); float32 where a
floor of a bin index or the origin's column lands on the other side of an
integer, or an exit comparison at a corner flips (``t_u <= t_v``, which can
send a ray through the other diagonal neighbour). Either moves a ray from
blocked to open or back on a small fraction of pixels
(tests/test_kernels_triton_traverse.py states and tests the tolerance).

Column and row indices are int32: the origin's, clamped to
+-:data:`_INDEX_CLAMP` before conversion (a ray starting that far off the
image never reaches it within the oracle's bound on tests, so it is open
either way). triton is imported on first launch, never when this module is
imported (importing triton after an OpenGL render crashes; see
``vsao_torch.render``).
"""
from __future__ import annotations

import functools
import os

import torch

from ..geometry import IN_FRONT

__all__ = ["traverse_triton", "TILE"]

#: Pixels per program, (rows, columns): 128 lanes, 4 warps, as march_triton. Not tuned on a GPU yet.
TILE = (8, 16)
#: |origin column or row| kept before int32 conversion: 2^30, far beyond what a ray can walk back
#: within the oracle's bound on tests ((H + W + 8) (2 L + 1) cells of at most 2^L pixels).
_INDEX_CLAMP = float(2 ** 30)
#: 4x4 ordered-dither ranks, as the oracle's per-pixel rotation.
_BAYER4 = (0, 8, 2, 10, 12, 4, 14, 6, 3, 11, 1, 9, 15, 7, 13, 5)
_DTYPES = (torch.float32, torch.float64)
_TRAVERSALS = ("dda", "pyramid")

# Importing this module must not import triton: ``tl`` is bound to
# triton.language by _kernel() on first use, and the functions marked
# _lazy_jit are replaced by their triton.jit versions then.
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
def _sign(a):
    """torch.sign as int32 (0 for +-0)."""
    return tl.where(a > 0, 1, tl.where(a < 0, -1, 0)).to(tl.int32)


@_lazy_jit
def _cross_u(U, su, fx, cx, z0, o0, wx, wz):
    """The t where a ray crosses the vertical line u = U moving as su says (inf: never),
    as the oracles' t_u: fx x(t) = (U - cx) z(t). ``su * slope > 0`` without the product."""
    slope = fx * wx + (U - cx) * wz
    crosses = ((su > 0) & (slope > 0)) | ((su < 0) & (slope < 0))
    return tl.where(crosses, _div((U - cx) * z0 - fx * o0, tl.where(crosses, slope, 1)), float("inf"))


@_lazy_jit
def _cross_v(V, sv, fy, cy, z0, o1, wy, wz):
    """The t where a ray crosses the horizontal line v = V, as the oracles' t_v (``sv * slope < 0``)."""
    slope = fy * wy + (cy - V) * wz
    crosses = ((sv > 0) & (slope < 0)) | ((sv < 0) & (slope > 0))
    return tl.where(crosses, _div((cy - V) * z0 - fy * o1, tl.where(crosses, slope, 1)), float("inf"))


@_lazy_jit
def _past(origin_past, crossed, sign):
    """methods.pyramid._past: whether the ray is past a mid line at t on one axis."""
    return tl.where(sign > 0, origin_past | crossed, tl.where(sign < 0, origin_past & ~crossed, origin_past))


@_lazy_jit
def _traverse_kernel(vox_ptr, tab_ptr, off_ptr, depth_ptr, nrm_ptr, par_ptr, dtab_ptr, bayer_ptr, out_ptr,
                     H, W, NW, M, L,
                     DT: tl.constexpr, TILE_H: tl.constexpr, TILE_W: tl.constexpr, PYRAMID: tl.constexpr,
                     CLAMP: tl.constexpr):
    """AO of one tile of image ``program_id(1)``. par (B, 8): fx, fy, cx, cy, near, bin size, R, IN_FRONT;
    dtab (16, M, 3); bayer (16,). PYRAMID: words from tab_ptr (flattened levels 0 .. L, level l's
    first row at off_ptr[l]), else from vox_ptr (B, NW, H, W) and L unused."""
    b = tl.program_id(1)
    tiles_w = tl.cdiv(W, TILE_W)
    lane = tl.arange(0, TILE_H * TILE_W)
    i_px = (tl.program_id(0) // tiles_w) * TILE_H + lane // TILE_W
    j_px = (tl.program_id(0) % tiles_w) * TILE_W + lane % TILE_W
    HW = H * W
    in_img = (i_px < H) & (j_px < W)
    pix = i_px * W + j_px
    b64 = b.to(tl.int64)
    zr = tl.load(depth_ptr + b64 * HW + pix, mask=in_img, other=0)
    fg = in_img & (zr > 0) & (zr < float("inf"))  # finite and positive (NaN compares False)
    zz = tl.where(fg, zr, 1).to(DT)
    par = par_ptr + b64 * 8
    fx = tl.load(par)
    fy = tl.load(par + 1)
    cx = tl.load(par + 2)
    cy = tl.load(par + 3)
    nb = tl.load(par + 4)
    bs = tl.load(par + 5)
    radius = tl.load(par + 6)
    in_front_rel = tl.load(par + 7)

    # ---- pixel frame (screen.pixel_frame), as march_triton
    x0 = _div(j_px.to(DT) + 0.5 - cx, fx) * zz
    x1 = _div(-(i_px.to(DT) + 0.5 - cy), fy) * zz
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
    cos_view = n0 * v0 + n1 * v1 + n2 * v2
    n0 = tl.where(fg, n0, 0)  # background lanes: finite garbage, never stored
    n1 = tl.where(fg, n1, 0)
    n2 = tl.where(fg, n2, 1)

    # ---- the lift (methods.screen.ray_lift, steps=None): 1.05 bin (n . r) / rz + 0.71 (depth / fx) |n_xy|
    rz = _div(zz, xn)
    n_xy = _sqrt(tl.maximum(1 - n2 * n2, 0.0))
    eps = _div(1.05 * bs * cos_view, rz) + 0.71 * _div(zz, fx) * n_xy
    o0 = x0 + eps * n0
    o1 = x1 + eps * n1
    o2 = x2 + eps * n2
    z0 = -o2
    zmin = in_front_rel * zz  # as column_rays: behind the camera below this depth
    start = fg & (z0 > zmin)  # a ray starting behind the camera sees nothing
    z_safe = tl.where(start, z0, 1)
    # the origin's column and row (geometry.project), kept for the pyramid's descents
    j0f = tl.floor(_div(fx * o0, z_safe) + cx)
    i0f = tl.floor(cy - _div(fy * o1, z_safe))
    # clamped before the int conversion (see _INDEX_CLAMP); the pyramid compares the float
    j0f = tl.minimum(tl.maximum(tl.where(start, j0f, 0), -CLAMP), CLAMP)
    i0f = tl.minimum(tl.maximum(tl.where(start, i0f, 0), -CLAMP), CLAMP)
    j0 = j0f.to(tl.int32)
    i0 = i0f.to(tl.int32)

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
    rank = tl.load(bayer_ptr + (i_px % 4) * 4 + j_px % 4)  # rotation rank (screen.pixel_noise)

    lo_max = NW * 32 - 1
    vox = vox_ptr + b64 * NW * HW
    one = tl.full(lane.shape, 1, tl.int64)
    zero_i = tl.zeros(lane.shape, tl.int32)
    # The oracle's bound on tests: a path crosses at most H + W + 8 columns, each
    # reached at most once more per level going up and once going down.
    if PYRAMID:
        max_tests = (H + W + 8) * (2 * L + 1)
    else:
        max_tests = H + W + 8
    visible = zero_i
    for m in range(M):
        # ray m (screen.cosine_directions): (r cos phi) t + (r sin phi) b + sqrt(1 - r^2) n
        drow = dtab_ptr + (rank * M + m) * 3
        rc = tl.load(drow)
        rs = tl.load(drow + 1)
        sz = tl.load(drow + 2)
        wx = rc * t0 + rs * c0 + sz * n0
        wy = rc * t1 + rs * c1 + sz * n1
        wz = rc * t2 + rs * c2 + sz * n2
        # ---- column_rays: where the ray stops, which way it moves on screen
        te = tl.where(wz > 0, tl.minimum(_div(z0 - zmin, tl.where(wz > 0, wz, 1)), radius), radius)
        su = _sign(wx * z0 + o0 * wz)
        sv = -_sign(wy * z0 + o1 * wz)
        t = tl.zeros(lane.shape, DT)
        j = j0
        i = i0
        lv = zero_i  # the pyramid's level; 0 throughout for the DDA
        was_empty = zero_i != 0
        exits_known = zero_i != 0
        t_u = t
        t_v = t
        b_in = tl.floor(_div(z0 - t * wz - nb, bs))
        alive = start
        blocked = zero_i != 0
        tests = 0
        # the bound on tests is on iterations: every ray of the tile starts with the first
        while (tests < max_tests) & (tl.max(alive.to(tl.int32), axis=0) > 0):
            if PYRAMID:  # after an empty cell, one level up: the parent of the cell entered
                up = was_empty & (lv < L)
                j = tl.where(up, j >> 1, j)  # floor(j / 2), negative j included
                i = tl.where(up, i >> 1, i)
                lv = lv + up.to(tl.int32)
            side = one.to(tl.int32) << lv  # the cell's side in pixels, 2^lv
            S = side.to(DT)  # exact
            Hl = (H + side - 1) >> lv  # level lv's grid: ceil(H / 2^lv) x ceil(W / 2^lv)
            Wl = (W + side - 1) >> lv
            # the t where the ray leaves the cell through its next vertical / horizontal line
            tu_new = _cross_u(tl.where(su > 0, j + 1, j).to(DT) * S, su, fx, cx, z0, o0, wx, wz)
            tv_new = _cross_v(tl.where(sv > 0, i + 1, i).to(DT) * S, sv, fy, cy, z0, o1, wy, wz)
            t_u = tl.where(exits_known, t_u, tu_new)
            t_v = tl.where(exits_known, t_v, tv_new)
            t_out = tl.maximum(tl.minimum(tl.minimum(t_u, t_v), te), t)
            # the bins of the depths at the cell's entry and exit: the ray spans all between
            b_out = tl.floor(_div(z0 - t_out * wz - nb, bs))
            lo = tl.minimum(b_in, b_out)
            hi = tl.maximum(b_in, b_out)
            inside = alive & (i >= 0) & (i < Hl) & (j >= 0) & (j < Wl) & (hi >= 0) & (lo <= lo_max)
            # float -> int only where the values are in range
            lo_i = tl.where(inside, tl.maximum(lo, 0), 0).to(tl.int32)
            hi_i = tl.where(inside, tl.minimum(hi, lo_max), 0).to(tl.int32)
            ii = tl.where(inside, i, 0)
            jj = tl.where(inside, j, 0)
            if PYRAMID:  # row off[lv] + (b Hl + i) Wl + j of the flat levels, its NW words contiguous
                row = tl.load(off_ptr + lv, mask=inside, other=0) + (b64 * Hl + ii) * Wl + jj
                wp = tab_ptr + row * NW
                w_stride = 1
            else:
                wp = vox + ii * W + jj
                w_stride = HW
            w0 = lo_i >> 5
            w1 = hi_i >> 5
            # every word an interval of the tile spans (as many as it takes, up to all NW)
            w_first = tl.min(tl.where(inside, w0, NW), axis=0)
            w_last = tl.max(tl.where(inside, w1, -1), axis=0)
            wp += w_first.to(tl.int64) * w_stride
            occupied = zero_i != 0
            for w in range(w_first, w_last + 1):
                use = inside & (w >= w0) & (w <= w1)
                a_bit = tl.minimum(tl.maximum(lo_i - 32 * w, 0), 31).to(tl.int64)
                b_bit = tl.minimum(tl.maximum(hi_i - 32 * w + 1, 0), 32).to(tl.int64)
                mask = ((one << b_bit) - 1) - ((one << a_bit) - 1)  # bits a_bit .. b_bit - 1
                word = tl.load(wp, mask=use, other=0).to(tl.int64)
                occupied = occupied | (use & ((word & mask) != 0))
                wp += w_stride  # pointer arithmetic: no int32 product w * H * W
            step_u = t_u <= t_v  # both at a corner
            step_v = t_v <= t_u
            if PYRAMID:
                down = occupied & (lv > 0)
                blocked = blocked | (occupied & (lv == 0))
                # into the half-by-half child the ray is in at t, without moving
                mid = S * 0.5
                Um = j.to(DT) * S + mid
                Vm = i.to(DT) * S + mid
                t_um = _cross_u(Um, su, fx, cx, z0, o0, wx, wz)
                t_vm = _cross_v(Vm, sv, fy, cy, z0, o1, wy, wz)
                right = _past(j0f >= Um, t_um <= t, su)
                below = _past(i0f >= Vm, t_vm <= t, sv)
                # the child's next line: the mid line if it is on the near half, else the parent's
                t_u = tl.where(down & (right != (su > 0)), t_um, t_u)
                t_v = tl.where(down & (below != (sv > 0)), t_vm, t_v)
                j = tl.where(down, 2 * j + right.to(tl.int32), j + tl.where(step_u, su, 0))
                i = tl.where(down, 2 * i + below.to(tl.int32), i + tl.where(step_v, sv, 0))
                lv = lv - down.to(tl.int32)
                exits_known = down
                was_empty = ~occupied
            else:
                down = zero_i != 0
                blocked = blocked | occupied
                j = j + tl.where(step_u, su, 0)
                i = i + tl.where(step_v, sv, 0)
            # the stop rules (empty cells; a line off the image never comes back)
            gone = ((j < 0) & (su <= 0)) | ((j >= Wl) & (su >= 0)) | ((i < 0) & (sv <= 0)) | ((i >= Hl) & (sv >= 0))
            tests += 1
            alive = alive & (down | (~occupied & (t_out < te) & ~gone))
            t = tl.where(down, t, t_out)
            b_in = tl.where(down, b_in, b_out)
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
    return _traverse_kernel


@functools.lru_cache(maxsize=32)
def _tables(directions: int, dtype: torch.dtype, device: str):
    """Direction disk (16, M, 3) and Bayer ranks (16,) on ``device``: built on
    the CPU in float64 with torch's ops (bitwise the oracle's values), then
    rounded to ``dtype``; cached, so a repeated call copies nothing."""
    from .march_cpu import direction_table

    dtab = direction_table(directions, torch.float64).to(device=device, dtype=dtype).contiguous()
    return dtab, torch.tensor(_BAYER4, dtype=torch.int32, device=device)


def traverse_triton(voxels, near, far, depth, normals, K, radius, directions, traversal="dda", pyramid=None,
                    dtype=torch.float32, tile=TILE) -> torch.Tensor:
    """The exact traversals: same contract as
    :func:`vsao_torch.methods.vsao.march_voxels_dda_torch` (``"dda"``) and
    :func:`vsao_torch.methods.pyramid.march_voxels_pyramid_torch` (``"pyramid"``),
    the visible fraction of ``directions`` rays per foreground pixel.

    CUDA tensors (or CPU tensors with ``TRITON_INTERPRET=1`` set before triton
    is first imported: the Triton interpreter, for tests).

    Args:
        voxels: (B, NW, H, W) int32 packed voxels; near, far: (B,) (or
            numbers) their depth range.
        depth: (B, 1, H, W); normals: (B, 3, H, W); K: (B, 3, 3) or (3, 3).
        radius: float; directions: int.
        traversal: "dda" or "pyramid".
        pyramid: for "pyramid", ``(table, offsets)`` of
            :func:`vsao_torch.voxel.pyramid.flatten_pyramid` over these voxels'
            levels 0 .. L, on the same device (the caller builds them).
        dtype: compute dtype, torch.float32 (default) or torch.float64.
        tile: (rows, columns) of pixels per program; powers of two.

    Returns:
        (B, 1, H, W) float64 on ``depth``'s device, k / directions, NaN on background.
    """
    if dtype not in _DTYPES:
        raise TypeError(f"`dtype` must be torch.float32 or torch.float64, got {dtype}")
    if traversal not in _TRAVERSALS:
        raise ValueError(f"`traversal` must be 'dda' or 'pyramid', got {traversal!r}")
    if not isinstance(voxels, torch.Tensor) or voxels.dim() != 4 or voxels.dtype != torch.int32:
        raise ValueError("`voxels` must be a (B, NW, H, W) int32 tensor"
                         + (f", got {tuple(voxels.shape)} {voxels.dtype}" if isinstance(voxels, torch.Tensor) else ""))
    B, NW, H, W = voxels.shape
    dev = depth.device
    if voxels.device != dev or normals.device != dev:
        raise ValueError(f"`voxels` and `normals` must be on depth's device {dev}, got {voxels.device} and "
                         f"{normals.device}")
    if tuple(depth.shape) != (B, 1, H, W) or tuple(normals.shape) != (B, 3, H, W):
        raise ValueError(f"`depth` must be (B, 1, H, W) = {(B, 1, H, W)} and `normals` (B, 3, H, W), got "
                         f"{tuple(depth.shape)} and {tuple(normals.shape)}")
    if traversal == "pyramid":
        if pyramid is None:
            raise ValueError("traversal 'pyramid' needs `pyramid`: (table, offsets) of voxel.pyramid.flatten_pyramid")
        table, offsets = pyramid
        if table.dtype != torch.int32 or offsets.dtype != torch.int64 or table.device != dev or \
                offsets.device != dev:
            raise ValueError(f"`pyramid` must be (int32 table, int64 offsets) on {dev}, got ({table.dtype} on "
                             f"{table.device}, {offsets.dtype} on {offsets.device})")
        L = offsets.numel() - 2  # levels 0 .. L, then the zero row's index
    else:
        table, offsets, L = voxels, voxels, 0  # unused by the DDA (PYRAMID off)
    if dev.type != "cuda" and os.environ.get("TRITON_INTERPRET") != "1":
        raise ValueError(f"traverse_triton needs CUDA tensors (or TRITON_INTERPRET=1 for CPU ones), got {dev}")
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
    par = torch.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], near_t.reshape(-1).expand(B).double(),
                       bin_size] + [torch.full((B,), c, dtype=torch.float64, device=dev)
                                    for c in (float(radius), IN_FRONT)], 1)
    par = par.to(dtype).contiguous()
    dtab, bayer = _tables(int(directions), dtype, str(dev))
    out = torch.empty(B, 1, H, W, dtype=torch.float64, device=dev)
    if B * H * W == 0:
        return out
    grid = (((H + th - 1) // th) * ((W + tw - 1) // tw), B)
    kernel[grid](voxels.detach().contiguous(), table.detach().contiguous(), offsets.contiguous(),
                 depth.detach().contiguous(), normals.detach().contiguous(), par, dtab, bayer, out,
                 H, W, NW, int(directions), L,
                 DT=tl.float32 if dtype == torch.float32 else tl.float64, TILE_H=th, TILE_W=tw,
                 PYRAMID=traversal == "pyramid", CLAMP=_INDEX_CLAMP, enable_fp_fusion=False)
    return out
