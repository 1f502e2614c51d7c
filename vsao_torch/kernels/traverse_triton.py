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
tangent frame) is :mod:`vsao_torch.kernels.march_triton`'s, from
:mod:`vsao_torch.kernels.triton_common`.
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

import torch

from ..constants import IN_FRONT
from . import triton_common as tc

__all__ = ["traverse_triton", "TILE"]

#: Pixels per program, (rows, columns): 128 lanes, 4 warps, as march_triton. Not tuned on a GPU yet.
TILE = (8, 16)
#: |origin column or row| kept before int32 conversion: 2^30, far beyond what a ray can walk back
#: within the oracle's bound on tests ((H + W + 8) (2 L + 1) cells of at most 2^L pixels).
_INDEX_CLAMP = float(2 ** 30)
_DTYPES = (torch.float32, torch.float64)
_TRAVERSALS = ("dda", "pyramid")

tl = None  # triton.language, bound by tc.bind() at the first launch (importing this module must not import triton)


@tc.lazy_jit
def _sign(a):
    """torch.sign as int32 (0 for +-0)."""
    return tl.where(a > 0, 1, tl.where(a < 0, -1, 0)).to(tl.int32)


@tc.lazy_jit
def _cross_u(U, su, fx, cx, z0, o0, wx, wz):
    """The t where a ray crosses the vertical line u = U moving as su says (inf: never),
    as the oracles' t_u: fx x(t) = (U - cx) z(t). ``su * slope > 0`` without the product."""
    slope = fx * wx + (U - cx) * wz
    crosses = ((su > 0) & (slope > 0)) | ((su < 0) & (slope < 0))
    return tl.where(crosses, tc.div((U - cx) * z0 - fx * o0, tl.where(crosses, slope, 1)), float("inf"))


@tc.lazy_jit
def _cross_v(V, sv, fy, cy, z0, o1, wy, wz):
    """The t where a ray crosses the horizontal line v = V, as the oracles' t_v (``sv * slope < 0``)."""
    slope = fy * wy + (cy - V) * wz
    crosses = ((sv > 0) & (slope < 0)) | ((sv < 0) & (slope > 0))
    return tl.where(crosses, tc.div((cy - V) * z0 - fy * o1, tl.where(crosses, slope, 1)), float("inf"))


@tc.lazy_jit
def _past(origin_past, crossed, sign):
    """methods.pyramid._past: whether the ray is past a mid line at t on one axis."""
    return tl.where(sign > 0, origin_past | crossed, tl.where(sign < 0, origin_past & ~crossed, origin_past))


@tc.lazy_jit
def _traverse_kernel(vox_ptr, tab_ptr, off_ptr, depth_ptr, nrm_ptr, par_ptr, dtab_ptr, bayer_ptr, out_ptr,
                     H, W, NW, M, L,
                     DT: tl.constexpr, TILE_H: tl.constexpr, TILE_W: tl.constexpr, PYRAMID: tl.constexpr,
                     CLAMP: tl.constexpr):
    """AO of one tile of image ``program_id(1)``. par (B, 8): fx, fy, cx, cy, near, bin size, R, IN_FRONT;
    dtab (16, M, 3); bayer (16,). PYRAMID: words from tab_ptr (flattened levels 0 .. L, level l's
    first row at off_ptr[l]), else from vox_ptr (B, NW, H, W) and L unused."""
    b64 = tl.program_id(1).to(tl.int64)
    lane, i_px, j_px, in_img, pix = tc.tile_pixels(H, W, TILE_H, TILE_W)
    HW = H * W
    par = par_ptr + b64 * 8
    fx, fy, cx, cy, nb, bs = tc.load_march_params(par)  # nb: near, bs: bin size
    radius = tl.load(par + 6)
    in_front_rel = tl.load(par + 7)

    # ---- pixel frame (screen.pixel_frame) and the lift (methods.screen.ray_lift, steps=None), as march_triton
    fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view = tc.pixel_frame(depth_ptr, nrm_ptr, b64, i_px, j_px, in_img, pix,
                                                                  HW, fx, fy, cx, cy, DT)
    eps, _, _ = tc.ray_lift(zz, xn, bs, fx, cos_view, n2)
    # LIFT_PULLBACK of it where the origin lies in a set bin of its column (screen.pull_back_lift)
    if PYRAMID:
        eps = tc.pulled_back(eps, fg, zz, x0, x1, x2, n0, n1, n2, fx, fy, cx, cy, nb, bs, in_front_rel, tab_ptr, b64,
                             H, W, NW, PIXEL_MAJOR=True)
    else:
        eps = tc.pulled_back(eps, fg, zz, x0, x1, x2, n0, n1, n2, fx, fy, cx, cy, nb, bs, in_front_rel, vox_ptr, b64,
                             H, W, NW, PIXEL_MAJOR=False)
    o0 = x0 + eps * n0
    o1 = x1 + eps * n1
    o2 = x2 + eps * n2
    z0 = -o2
    zmin = in_front_rel * zz  # as column_rays: behind the camera below this depth
    start = fg & (z0 > zmin)  # a ray starting behind the camera sees nothing
    z_safe = tl.where(start, z0, 1)
    # the origin's column and row (geometry.project), kept for the pyramid's descents
    j0f = tl.floor(tc.div(fx * o0, z_safe) + cx)
    i0f = tl.floor(cy - tc.div(fy * o1, z_safe))
    # clamped before the int conversion (see _INDEX_CLAMP); the pyramid compares the float
    j0f = tl.minimum(tl.maximum(tl.where(start, j0f, 0), -CLAMP), CLAMP)
    i0f = tl.minimum(tl.maximum(tl.where(start, i0f, 0), -CLAMP), CLAMP)
    j0 = j0f.to(tl.int32)
    i0 = i0f.to(tl.int32)

    # ---- tangent frame (geometry.tangent_frames, Duff et al. 2017), rotation rank (screen.pixel_noise)
    t0, t1, t2, c0, c1, c2 = tc.tangent_frame(n0, n1, n2, DT)
    rank = tc.bayer_rank(bayer_ptr, i_px, j_px)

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
        # ray m (screen.cosine_directions)
        wx, wy, wz = tc.ray_direction(dtab_ptr, rank, M, m, t0, t1, t2, c0, c1, c2, n0, n1, n2)
        # ---- column_rays: where the ray stops, which way it moves on screen
        te = tl.where(wz > 0, tl.minimum(tc.div(z0 - zmin, tl.where(wz > 0, wz, 1)), radius), radius)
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
        b_in = tl.floor(tc.div(z0 - t * wz - nb, bs))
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
            b_out = tl.floor(tc.div(z0 - t_out * wz - nb, bs))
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
                mask = tc.word_bits(lo_i, hi_i, w, one)  # the interval's bits in word w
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
    tc.store_ao(out_ptr, b64, HW, pix, fg, in_img, visible, M)  # k / M


#: The jitted kernel; imports triton (first call only).
_kernel = tc.kernel_loader(globals(), "_traverse_kernel")


def traverse_triton(voxels, near, far, depth, normals, K, radius, directions, traversal="dda", pyramid=None,
                    dtype=torch.float32, tile=TILE) -> torch.Tensor:
    """The exact traversals: same contract as
    :func:`vsao_torch.methods.vsao.march_voxels_dda_torch` (``"dda"``) and
    :func:`vsao_torch.methods.pyramid.march_voxels_pyramid_torch` (``"pyramid"``),
    the visible fraction of ``directions`` rays per foreground pixel. Devices,
    arguments, ``dtype``, ``tile`` and the result as
    :func:`~vsao_torch.kernels.march_triton.march_triton`'s (no ``steps``), and:

    Args:
        traversal: "dda" or "pyramid".
        pyramid: for "pyramid", ``(table, offsets)`` of
            :func:`vsao_torch.voxel.pyramid.flatten_pyramid` over these voxels'
            levels 0 .. L, on the same device (the caller builds them).
    """
    if dtype not in _DTYPES:
        raise TypeError(f"`dtype` must be torch.float32 or torch.float64, got {dtype}")
    if traversal not in _TRAVERSALS:
        raise ValueError(f"`traversal` must be 'dda' or 'pyramid', got {traversal!r}")
    B, NW, H, W = tc.check_march_inputs(voxels, depth, normals)
    dev = depth.device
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
    tc.check_device(dev, "traverse_triton")
    th, tw = tc.check_tile(tile)
    kernel = _kernel()
    par = tc.march_params(K, near, far, B, NW, dev, (float(radius), IN_FRONT), dtype)
    dtab, bayer = tc.direction_tables(int(directions), dtype, str(dev))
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
