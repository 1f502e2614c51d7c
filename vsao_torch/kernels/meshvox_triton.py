"""Single-pass rasterized mesh voxelization on the GPU (Triton); the same
contract and rules as :mod:`vsao_torch.kernels.meshvox_cpu` (read its notes:
the coverage test, the ownership rule and the oracle's resolve rules are
those), whose oracle is the Embree multi-hit voxelizer
:func:`vsao_torch.voxel.mesh.voxelize_mesh`.

Three kernels per call, every camera of the batch in each launch:

1. ``_setup_kernel`` (a lane per triangle and camera, always float64): the
   view transform of its vertices (``meshvox_cpu._view_vertices``' operation
   order), its pixel bounding box (clipped to ``z <= -step``, the CPU kernel's
   box bit for bit), the edge vectors ``g`` and ownership flags, the plane
   ``n``, ``n . a``; and the box's pixel count. A device ``cumsum`` of the counts
   lays every (camera, triangle, box pixel) out on one line.
2. ``_raster_kernel`` (a fixed number of programs striding over that line,
   so a floor's two screen-sized triangles cost what 10^5 small ones do):
   each lane finds its triangle by binary search, tests its pixel centre with
   the edge functions in the coverage dtype (``F = gx * x + (gy * y - gz)``,
   no FMA, so a shared edge still gives exactly negated ``F``), and appends the
   crossing (float64 depth ``t = n.a / n.d``, tag ``2 * triangle + entry``)
   to its pixel's list: a slot from an atomic counter, lists slot-major
   ``(B, capacity, H*W)`` so that a warp's stores are coalesced.
3. ``_resolve_kernel`` (a lane per pixel, float64): walks its list in (depth, triangle)
   order -- the CPU kernel's stable depth sort, ties in triangle order -- by
   repeated selection of the next larger key (lists are short; reads only),
   applies the oracle's step collapse, ``max_layers`` and ``coincident`` rule
   on the way, keeps the kept layers in a slot-major scratch, then walks them
   backwards for the solid fill (entry to the nearest exit behind it;
   ``thickness`` elsewhere) and writes each packed word the ranges touch once.

Capacity. A pixel's list has ``capacity`` slots (:data:`CAPACITY` unless the
:class:`DeviceMesh` learned more). The counter keeps counting past it, so an
overflow is seen: the call reads the largest count back (its one host
synchronisation) and, if it is over, rasterizes again with exactly that many
slots; nothing is dropped. The mesh remembers the capacity for later calls.

Precision. ``dtype`` is that of the coverage test, the bulk of the work
(every pixel of every box). ``torch.float64`` does every step in the CPU
kernel's float64 operations and order: bitwise its voxels (tested).
``torch.float32`` (the default) rounds the setup's float64 edge vectors to
float32 (rounding keeps ``-g`` the exact negation of ``g``, so the ownership
rule still counts a shared edge's pixel once) and tests pixel centres in
float32; a centre within float32's rounding of an edge may fall to the
neighbouring triangle or, on an outline, in or out. Depths, their order
and bins stay float64 whatever ``dtype``: computed in float32, coincident
faces (a box on a floor, touching steps) sorted in another order and 7 % of
the columns of the suite's ``stairs`` changed, interiors filled through or
not. tests/test_kernels_triton_meshvox.py states and tests the tolerance.
No FMA is contracted (``enable_fp_fusion=False``) and float64 ``/`` is IEEE.

Working memory per pixel: ``capacity`` x 12 bytes of lists (float64 depth,
int32 tag), 8 bytes per kept layer (at most ``min(capacity, max_layers)``)
and a 4-byte counter: 324 bytes at the default capacity and ``max_layers``
32; plus 17 values per triangle and camera.

triton is imported on first launch, never when this module is imported
(see :mod:`vsao_torch.kernels.triton_common`).
"""
from __future__ import annotations

import math
import os

import numpy as np
import torch

from ..camera import Camera
from ..checks import check_bins, check_count, per_image
from . import triton_common as tc
from .shared import prepare_mesh

__all__ = ["voxelize_mesh_raster", "DeviceMesh", "device_mesh", "CAPACITY"]

#: Crossing slots per pixel at first: covers every pixel of 13 of the 16
#: suite scenes (their most crossings on one pixel ray at 160 x 120: 1 to 12);
#: the scanned and modelled meshes with more (samurai_monastery 34,
#: kiva_shelf 38) take one more raster pass at their count, once per
#: DeviceMesh. Each slot costs 12 bytes per pixel.
CAPACITY = 16
#: Lanes per program: triangles of the setup, box pixels of the raster, pixels of the resolve. Not tuned on a GPU yet.
SETUP_BLOCK = 128
RASTER_BLOCK = 256
RESOLVE_BLOCK = 128
#: Raster programs per streaming multiprocessor (they stride over all box pixels).
PROGRAMS_PER_SM = 8
#: Pixel-space slack of the bounding box, as meshvox_cpu's ``_SLACK``: the box bitwise the CPU kernel's.
_SLACK = 1e-3
#: Faces a mesh may have: tags 2 f + entry are int32.
_MAX_FACES = 2 ** 30
_COINCIDENT = {"nearest": 0, "entry": 1, "exit": 2}
_DTYPES = (torch.float32, torch.float64)

tl = None  # triton.language, bound by tc.bind() at the first launch (importing this module must not import triton)


@tc.lazy_jit
def _view(par, x, y, z, r):
    """Row r of world_to_cam applied to (x, y, z), in meshvox_cpu._view_vertices' order."""
    return ((tl.load(par + 4 * r) * x + tl.load(par + 4 * r + 1) * y) + tl.load(par + 4 * r + 2) * z) \
        + tl.load(par + 4 * r + 3)


@tc.lazy_jit
def _view_vertex(par, v_ptr, iv, live):
    """World vertex at ``v_ptr + iv`` (three float64) in view space: (x, y, z)."""
    wx = tl.load(v_ptr + iv, mask=live, other=0)
    wy = tl.load(v_ptr + iv + 1, mask=live, other=0)
    wz = tl.load(v_ptr + iv + 2, mask=live, other=0)
    return _view(par, wx, wy, wz, 0), _view(par, wx, wy, wz, 1), _view(par, wx, wy, wz, 2)


@tc.lazy_jit
def _grow(box0, box1, box2, box3, add, x, y, z, fx, fy, cx, cy):
    """The box (umin, umax, vmin, vmax) grown by the projection of view point (x, y, z), z < 0, where ``add``
    (meshvox_cpu._bbox_add: comparisons, so a NaN never enters)."""
    w = -z
    u = cx + fx * x / w
    v = cy - fy * y / w
    box0 = tl.where(add & (u < box0), u, box0)
    box1 = tl.where(add & (u > box1), u, box1)
    box2 = tl.where(add & (v < box2), v, box2)
    box3 = tl.where(add & (v > box3), v, box3)
    return box0, box1, box2, box3


@tc.lazy_jit
def _setup_kernel(v_ptr, f_ptr, par_ptr, recg_ptr, recn_ptr, reci_ptr, cnt_ptr, T, H, W, DT: tl.constexpr,
                  BLOCK: tl.constexpr):
    """Triangles ``BLOCK`` of camera ``program_id(1)``: record q = b * T + f and its box pixel count (0: culled).
    par (B, 18) float64: world_to_cam rows 0-2, fx, fy, cx, cy, zclip, the box's slack (in pixels)."""
    b = tl.program_id(1).to(tl.int64)
    f = tl.program_id(0).to(tl.int64) * BLOCK + tl.arange(0, BLOCK)
    live = f < T
    par = par_ptr + b * 18
    fx = tl.load(par + 12)
    fy = tl.load(par + 13)
    cx = tl.load(par + 14)
    cy = tl.load(par + 15)
    zclip = tl.load(par + 16)
    slack = tl.load(par + 17)
    ia = tl.load(f_ptr + 3 * f, mask=live, other=0).to(tl.int64) * 3
    ib = tl.load(f_ptr + 3 * f + 1, mask=live, other=0).to(tl.int64) * 3
    ic = tl.load(f_ptr + 3 * f + 2, mask=live, other=0).to(tl.int64) * 3
    ax, ay, az = _view_vertex(par, v_ptr, ia, live)
    bx, by, bz = _view_vertex(par, v_ptr, ib, live)
    qx, qy, qz = _view_vertex(par, v_ptr, ic, live)

    # Box of the projection of the part at z <= -zclip (Sutherland-Hodgman against that plane), edge by edge.
    box0 = tl.full(ax.shape, float("inf"), tl.float64)
    box1 = tl.full(ax.shape, float("-inf"), tl.float64)
    box2 = tl.full(ax.shape, float("inf"), tl.float64)
    box3 = tl.full(ax.shape, float("-inf"), tl.float64)
    nin = tl.zeros(ax.shape, tl.int32)
    for r in tl.static_range(3):
        if r == 0:
            px, py, pz, sx, sy, sz = ax, ay, az, bx, by, bz
        elif r == 1:
            px, py, pz, sx, sy, sz = bx, by, bz, qx, qy, qz
        else:
            px, py, pz, sx, sy, sz = qx, qy, qz, ax, ay, az
        pin = pz <= -zclip
        sin = sz <= -zclip
        nin += pin.to(tl.int32)
        box0, box1, box2, box3 = _grow(box0, box1, box2, box3, pin, px, py, pz, fx, fy, cx, cy)
        cross = pin != sin
        tt = (-zclip - pz) / tl.where(cross, sz - pz, 1.0)
        box0, box1, box2, box3 = _grow(box0, box1, box2, box3, cross, px + tt * (sx - px), py + tt * (sy - py),
                                       tl.zeros(ax.shape, tl.float64) - zclip, fx, fy, cx, cy)
    # Pixel rows and columns whose centres lie in the box (Python's max / min, so a NaN culls).
    ilo = tl.ceil(box2 - 0.5 - slack)
    ilo = tl.where(0.0 > ilo, 0.0, ilo)
    ihi = tl.floor(box3 - 0.5 + slack)
    ihi = tl.where(H - 1.0 < ihi, H - 1.0, ihi)
    jlo = tl.ceil(box0 - 0.5 - slack)
    jlo = tl.where(0.0 > jlo, 0.0, jlo)
    jhi = tl.floor(box1 - 0.5 + slack)
    jhi = tl.where(W - 1.0 < jhi, W - 1.0, jhi)
    # Plane normal (Embree's Ng orientation) and n . a.
    e1x = bx - ax
    e1y = by - ay
    e1z = bz - az
    e2x = qx - ax
    e2y = qy - ay
    e2z = qz - az
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    nd = nx * ax + ny * ay + nz * az
    keep = live & (nin > 0) & (jlo <= jhi) & (ilo <= ihi) & (nd != 0.0) & (tl.abs(nd) < float("inf"))
    s = tl.where(nd > 0.0, 1.0, -1.0)
    g0x = s * (ay * bz - az * by)
    g0y = s * (az * bx - ax * bz)
    g0z = s * (ax * by - ay * bx)
    g1x = s * (by * qz - bz * qy)
    g1y = s * (bz * qx - bx * qz)
    g1z = s * (bx * qy - by * qx)
    g2x = s * (qy * az - qz * ay)
    g2y = s * (qz * ax - qx * az)
    g2z = s * (qx * ay - qy * ax)
    own = ((g0x > 0.0) | ((g0x == 0.0) & (g0y > 0.0))).to(tl.int32) \
        + 2 * ((g1x > 0.0) | ((g1x == 0.0) & (g1y > 0.0))).to(tl.int32) \
        + 4 * ((g2x > 0.0) | ((g2x == 0.0) & (g2y > 0.0))).to(tl.int32)
    q = b * T + f
    rg = recg_ptr + q * 9  # the edge vectors in the coverage dtype (rounding keeps -g the negation of g)
    tl.store(rg, g0x.to(DT), mask=live)
    tl.store(rg + 1, g0y.to(DT), mask=live)
    tl.store(rg + 2, g0z.to(DT), mask=live)
    tl.store(rg + 3, g1x.to(DT), mask=live)
    tl.store(rg + 4, g1y.to(DT), mask=live)
    tl.store(rg + 5, g1z.to(DT), mask=live)
    tl.store(rg + 6, g2x.to(DT), mask=live)
    tl.store(rg + 7, g2y.to(DT), mask=live)
    tl.store(rg + 8, g2z.to(DT), mask=live)
    rn = recn_ptr + q * 4  # the plane, float64
    tl.store(rn, nx, mask=live)
    tl.store(rn + 1, ny, mask=live)
    tl.store(rn + 2, nz, mask=live)
    tl.store(rn + 3, nd, mask=live)
    i0 = tl.where(keep, ilo, 0.0).to(tl.int32)
    j0 = tl.where(keep, jlo, 0.0).to(tl.int32)
    bh = tl.where(keep, ihi - ilo + 1.0, 0.0).to(tl.int64)
    bw = tl.where(keep, jhi - jlo + 1.0, 1.0).to(tl.int32)
    ri = reci_ptr + q * 4
    tl.store(ri, i0, mask=live)
    tl.store(ri + 1, j0, mask=live)
    tl.store(ri + 2, bw, mask=live)
    tl.store(ri + 3, own, mask=live)
    tl.store(cnt_ptr + q, bh * bw.to(tl.int64), mask=live)


@tc.lazy_jit
def _edge(rf, k, own, bit, x, y):
    """Whether pixel ray (x, y, -1) is on the inner side of edge k (F > 0, or F == 0 and the edge owns it);
    meshvox_cpu's test verbatim, so a NaN F counts as inside there and here."""
    gx = tl.load(rf + 3 * k)
    gy = tl.load(rf + 3 * k + 1)
    gz = tl.load(rf + 3 * k + 2)
    F = gx * x + (gy * y - gz)
    return ~(F < 0.0) & ~((F == 0.0) & ((own & bit) == 0))


@tc.lazy_jit
def _raster_kernel(recg_ptr, recn_ptr, reci_ptr, cum_ptr, cnt_ptr, xs_ptr, ys_ptr, xd_ptr, yd_ptr, zbuf_ptr,
                   tbuf_ptr, count_ptr, N, T, H, W, CAP, SEARCH, NPROG, BLOCK: tl.constexpr):
    """Program ``program_id(0)`` of ``NPROG`` takes every NPROG-th block of the line of all box pixels
    (``cum``: inclusive prefix sums of the N = B * T box sizes ``cnt``). Pixel rays: xs, ys in the coverage
    dtype, xd, yd in float64."""
    total = tl.load(cum_ptr + N - 1)
    HW = H * W
    lane = tl.arange(0, BLOCK).to(tl.int64)
    for base in range(tl.program_id(0).to(tl.int64) * BLOCK, total, NPROG * BLOCK):
        w = base + lane
        live = w < total
        # The record whose box holds w: the first q with cum[q] > w (SEARCH = ceil(log2 N) + 1 halvings).
        lo = tl.zeros(lane.shape, tl.int64)
        hi = tl.zeros(lane.shape, tl.int64) + (N - 1)
        for _ in range(SEARCH):
            mid = (lo + hi) // 2
            right = tl.load(cum_ptr + mid) <= w
            lo = tl.where(right, mid + 1, lo)
            hi = tl.where(right, hi, mid)
        q = tl.where(live, lo, 0)
        local = (w - (tl.load(cum_ptr + q) - tl.load(cnt_ptr + q))).to(tl.int32)  # < a box's size <= H * W
        ri = reci_ptr + q * 4
        bw = tl.load(ri + 2)
        i = tl.load(ri) + local // bw  # int32 divisions: int64's are a slow PTX sequence
        j = tl.load(ri + 1) + local % bw
        own = tl.load(ri + 3)
        f = q.to(tl.int32) % T  # N < 2**31
        b = (q.to(tl.int32) // T).to(tl.int64)
        i = tl.where(live, i, 0)
        j = tl.where(live, j, 0)
        x = tl.load(xs_ptr + b * W + j)
        y = tl.load(ys_ptr + b * H + i)
        rg = recg_ptr + q * 9
        inside = live & _edge(rg, 0, own, 1, x, y) & _edge(rg, 1, own, 2, x, y) & _edge(rg, 2, own, 4, x, y)
        x = tl.load(xd_ptr + b * W + j)
        y = tl.load(yd_ptr + b * H + i)
        rn = recn_ptr + q * 4
        ndir = (tl.load(rn) * x + tl.load(rn + 1) * y) - tl.load(rn + 2)  # n . d
        t = tl.load(rn + 3) / ndir  # ray parameter = view depth (d.z = -1), float64
        hit = inside & (t > 0.0) & (t < float("inf"))
        pix = b * HW + i * W + j
        slot = tl.atomic_add(count_ptr + pix, 1, mask=hit, sem="relaxed")
        ok = hit & (slot < CAP)
        at = (b * CAP + tl.where(ok, slot, 0)) * HW + i * W + j
        tl.store(zbuf_ptr + at, t, mask=ok)
        tl.store(tbuf_ptr + at, 2 * f + (ndir < 0.0).to(tl.int32), mask=ok)


@tc.lazy_jit
def _resolve_kernel(zbuf_ptr, tbuf_ptr, count_ptr, rpar_ptr, scr_ptr, out_ptr, HW, CAP, LCAP, NW, thickness,
                    max_layers, COINCIDENT: tl.constexpr, SOLID: tl.constexpr, BLOCK: tl.constexpr):
    """Words of ``BLOCK`` pixels of image ``program_id(1)``, in float64. rpar (B, 5): near, far, step, the
    lowest bin index that matters (-thickness - 1) and bins."""
    b = tl.program_id(1).to(tl.int64)
    p = tl.program_id(0) * BLOCK + tl.arange(0, BLOCK)
    in_img = p < HW
    n = tl.minimum(tl.load(count_ptr + b * HW + p, mask=in_img, other=0), CAP)
    nmax = tl.max(n, 0)
    rpar = rpar_ptr + b * 5
    near = tl.load(rpar)
    far = tl.load(rpar + 1)
    step = tl.load(rpar + 2)
    kmin = tl.load(rpar + 3)
    nbins = tl.load(rpar + 4)
    zb = zbuf_ptr + b * CAP * HW + p
    tb = tbuf_ptr + b * CAP * HW + p
    scr = scr_ptr + b * LCAP * HW + p

    # ---- forward: crossings in (depth, triangle) order; what the oracle's re-tracing keeps
    pz = tl.zeros(p.shape, tl.float64)  # the key last visited (below every crossing: depths are > 0)
    pt = tl.full(p.shape, -1, tl.int32)
    last = tl.zeros(p.shape, tl.float64)  # depth of the last kept crossing
    L = tl.zeros(p.shape, tl.int32)
    done = p < 0  # hit max_layers
    cur = tl.zeros(p.shape, tl.int64)  # the last kept layer, 2 k + entry (flushed to scr when the next is kept)
    for e in range(nmax):
        bz = tl.full(p.shape, float("inf"), tl.float64)
        bt = tl.full(p.shape, 2147483647, tl.int32)
        for s in range(nmax):
            m = s < n
            z = tl.load(zb + s * HW, mask=m, other=float("inf"))
            t = tl.load(tb + s * HW, mask=m, other=2147483647)
            take = m & ((z > pz) | ((z == pz) & (t > pt))) & ((z < bz) | ((z == bz) & (t < bt)))
            bz = tl.where(take, z, bz)
            bt = tl.where(take, t, bt)
        pz = bz
        pt = bt
        ent = (bt & 1).to(tl.int64)
        act = (e < n) & ~done
        keep = act & (bz >= last + step)
        stop = keep & (L >= max_layers)
        done = done | stop
        keep = keep & ~stop
        tl.store(scr + tl.where(keep & (L > 0), L - 1, 0) * HW, cur, mask=keep & (L > 0))
        # Within `step` of the kept crossing: the oracle sees one of the group.
        merge = act & ~keep & ~stop & (L > 0)
        if COINCIDENT == 1:
            cur = tl.where(merge & (ent == 1), cur | 1, cur)
        if COINCIDENT == 2:
            cur = tl.where(merge & (ent == 0), cur & -2, cur)
        kf = tl.floor((bz - near) / (far - near) * nbins)  # the oracle's order of operations
        kf = tl.where(kmin > kf, kmin, kf)
        kf = tl.where(nbins < kf, nbins, kf)
        cur = tl.where(keep, tl.where(keep, kf, 0.0).to(tl.int64) * 2 + ent, cur)
        last = tl.where(keep, bz, last)
        L += keep.to(tl.int32)
    tl.store(scr + tl.where(L > 0, L - 1, 0) * HW, cur, mask=L > 0)
    # Each lane reads back only what it wrote; the barrier orders that even if the compiler gave the loads
    # another thread layout than the stores (cheap: twice per program).
    tl.debug_barrier()

    # ---- backward: each layer's bin range (solid: entry to the nearest exit behind it), as [lo, hi] packed
    Lmax = tl.max(L, 0)
    next_exit = tl.full(p.shape, -1, tl.int64)
    wlo = tl.full(p.shape, 2147483647, tl.int32)
    whi = tl.full(p.shape, -1, tl.int32)
    for r in range(Lmax):
        layer = Lmax - 1 - r
        m = layer < L
        v = tl.load(scr + layer * HW, mask=m, other=0)
        k = v >> 1
        entry = (v & 1) == 1
        hi = k + thickness - 1
        if SOLID:
            hi = tl.where(entry, tl.where(next_exit >= 0, next_exit, hi), k)
            next_exit = tl.where(m & ~entry, k, next_exit)
        lo = tl.maximum(k, 0)
        hi = tl.minimum(tl.where(hi >= 0, hi, 0), NW * 32 - 1)
        some = m & (lo <= hi)
        wlo = tl.where(some, tl.minimum(wlo, (lo >> 5).to(tl.int32)), wlo)
        whi = tl.where(some, tl.maximum(whi, (hi >> 5).to(tl.int32)), whi)
        tl.store(scr + layer * HW, tl.where(some, lo + (hi << 32), 1), mask=m)  # 1: lo 1, hi 0, empty
    wlo_b = tl.min(wlo, 0)
    whi_b = tl.max(whi, 0)
    tl.debug_barrier()

    # ---- each word some range of the block touches, once (``out`` starts zeroed)
    one = tl.full(p.shape, 1, tl.int64)
    out = out_ptr + b * NW * HW + p
    for w in range(wlo_b, whi_b + 1):
        word = tl.zeros(p.shape, tl.int64)
        for layer in range(Lmax):
            v = tl.load(scr + layer * HW, mask=layer < L, other=1)
            a = tl.minimum(tl.maximum((v & 0xFFFFFFFF) - 32 * w, 0), 32)  # first bit of the range in word w
            z = tl.minimum(tl.maximum((v >> 32) - 32 * w + 1, 0), 32)  # one past its last
            word = word | tl.where(z > a, ((one << z) - 1) - ((one << a) - 1), 0)
        word = tl.where(word >= 2147483648, word - 4294967296, word)  # the same 32 bits as int32
        tl.store(out + w * HW, word.to(tl.int32), mask=in_img)


#: (setup, raster, resolve) jitted; imports triton (first call only).
_kernels = tc.kernel_loader(globals(), "_setup_kernel", "_raster_kernel", "_resolve_kernel")


class DeviceMesh:
    """A :class:`~vsao_torch.kernels.shared.PreparedMesh` on a device:
    float64 vertices (rounded to float32 first, as Embree stores them), int32
    faces, the oracle's ``step`` scale, and the list capacity its views needed
    so far (grown by each call that overflows). Reuse it across frames."""

    def __init__(self, mesh, device):
        pm = prepare_mesh(mesh.prepared if isinstance(mesh, DeviceMesh) else mesh)
        if len(pm.faces) >= _MAX_FACES:
            raise ValueError(f"`mesh` may have fewer than 2**30 faces (a crossing's tag, 2 f + entry, is an int32), "
                             f"got {len(pm.faces)}")
        self.prepared = pm
        self.device = torch.device(device)
        self.vertices = torch.from_numpy(pm.vertices).to(self.device)
        self.faces = torch.from_numpy(pm.faces.astype(np.int32)).to(self.device)
        self.scale = pm.scale
        self.capacity = CAPACITY


def device_mesh(mesh, device) -> DeviceMesh:
    """``mesh`` (a path, trimesh, EmbreeScene, PreparedMesh or DeviceMesh) as a DeviceMesh on ``device``."""
    device = torch.device(device)
    if isinstance(mesh, DeviceMesh) and mesh.device == device:
        return mesh
    return DeviceMesh(mesh, device)


def _num_programs(device: torch.device) -> int:
    if device.type != "cuda":
        return 1  # the interpreter: its cost is per operation per program
    return PROGRAMS_PER_SM * torch.cuda.get_device_properties(device).multi_processor_count


def _camera_tables(cams, step, device):
    """par (B, 18) for the setup; pixel-ray x (B, W) and y (B, H), as meshvox_cpu builds them; float64."""
    H, W = cams[0].height, cams[0].width
    par, xs, ys = [], [], []
    for cam in cams:
        # Intrinsics as the oracle's rays get them: Camera.K is float32.
        fx, fy, cx, cy = (float(np.float32(v)) for v in (cam.fx, cam.fy, cam.cx, cam.cy))
        M = np.linalg.inv(cam.cam_to_world)
        par.append(np.concatenate([M[:3].ravel(), [fx, fy, cx, cy, step, _SLACK]]))
        xs.append(((np.arange(W, dtype=np.float64) + 0.5) - cx) / fx)
        ys.append(-(((np.arange(H, dtype=np.float64) + 0.5) - cy) / fy))
    par = torch.from_numpy(np.stack(par)).to(device)
    return par, torch.from_numpy(np.stack(xs)).to(device), torch.from_numpy(np.stack(ys)).to(device)


def voxelize_mesh_raster(mesh, cameras, near, far, bins: int = 128, solid: bool = False, max_layers: int = 32,
                         thickness: int = 1, coincident: str = "nearest", *, dtype=torch.float32, device=None,
                         capacity: int | None = None, programs: int | None = None, block: int = RASTER_BLOCK,
                         resolve_block: int = RESOLVE_BLOCK) -> torch.Tensor:
    """Same contract as :func:`vsao_torch.kernels.meshvox_cpu.voxelize_mesh_raster`, on the GPU.

    CUDA tensors (or CPU ones with ``TRITON_INTERPRET=1`` set before triton
    is first imported: the Triton interpreter, for tests).

    Args:
        mesh: a path, trimesh mesh/scene, EmbreeScene, PreparedMesh or
            :class:`DeviceMesh` (keep one across frames: no upload, and it
            remembers the list capacity its views need).
        cameras: a Camera or a list (one size).
        near, far: numbers or one per camera (device tensors are not read back).
        bins: a multiple of 32. solid, max_layers, thickness, coincident: as
            the CPU kernel.
        dtype: of the coverage test (depths and bins are float64): torch.float32
            (default) or torch.float64 (bitwise the CPU kernel).
        device: where to compute; default: near's device if it is a tensor, else "cuda".
        capacity: crossing slots per pixel to start with (default: the mesh's learned capacity).
        programs: raster programs (default: PROGRAMS_PER_SM per multiprocessor).
        block: box pixels per raster program step; resolve_block: pixels per
            resolve program (powers of two; the interpreter runs fastest with few programs).

    Returns:
        (B, bins // 32, H, W) int32 voxels on ``device``.
    """
    if coincident not in _COINCIDENT:
        raise ValueError(f"`coincident` must be one of {sorted(_COINCIDENT)}, got {coincident!r}")
    if dtype not in _DTYPES:
        raise TypeError(f"`dtype` must be torch.float32 or torch.float64, got {dtype}")
    check_bins(bins)
    check_count(thickness, "thickness", " of bins")
    if not isinstance(max_layers, int) or isinstance(max_layers, bool):
        raise ValueError(f"`max_layers` must be an integer, got {max_layers!r}")
    for name, v in (("capacity", capacity), ("programs", programs)):
        if v is not None:
            check_count(v, name)
    for name, v in (("block", block), ("resolve_block", resolve_block)):
        if not isinstance(v, int) or v < 1 or v & (v - 1):
            raise ValueError(f"`{name}` must be a power of two, got {v!r}")
    if device is None:
        device = next((v.device for v in (near, far) if isinstance(v, torch.Tensor)), torch.device("cuda"))
    dev = torch.device(device)
    if dev.type != "cuda" and os.environ.get("TRITON_INTERPRET") != "1":
        raise ValueError(f"the Triton voxelizer needs a CUDA device (or TRITON_INTERPRET=1 for the CPU), got {dev}")
    cams = [cameras] if isinstance(cameras, Camera) else list(cameras)
    B = len(cams)
    H, W = cams[0].height, cams[0].width
    if any((c.height, c.width) != (H, W) for c in cams):
        raise ValueError("all cameras must have the same image size")
    dm = device_mesh(mesh, dev)
    near_t = per_image(near, B, dev, "near")
    far_t = per_image(far, B, dev, "far")
    NW, HW, T = bins // 32, H * W, len(dm.faces)
    out = torch.zeros(B, NW, H, W, dtype=torch.int32, device=dev)
    if B * HW * T == 0 or max_layers <= 0:
        return out
    setup, raster, resolve = _kernels()
    DT = tl.float32 if dtype == torch.float32 else tl.float64
    step = 1e-6 * dm.scale  # the oracle's re-trace offset
    par, xs, ys = _camera_tables(cams, step, dev)

    N = B * T
    if N >= 2 ** 31:
        raise ValueError(f"cameras x faces must be under 2**31 (the raster indexes triangles in int32), got {N}")
    recg = torch.empty(N, 9, dtype=dtype, device=dev)
    recn = torch.empty(N, 4, dtype=torch.float64, device=dev)
    reci = torch.empty(N, 4, dtype=torch.int32, device=dev)
    cnt = torch.empty(N, dtype=torch.int64, device=dev)
    setup[(_cdiv(T, SETUP_BLOCK), B)](dm.vertices, dm.faces, par, recg, recn, reci, cnt, T, H, W, DT=DT,
                                      BLOCK=SETUP_BLOCK, enable_fp_fusion=False)
    cum = torch.cumsum(cnt, 0)
    nprog = int(programs or _num_programs(dev))
    search = math.ceil(math.log2(N)) + 1
    cap = int(capacity or dm.capacity)
    while True:
        count = torch.zeros(B, HW, dtype=torch.int32, device=dev)
        zbuf = torch.empty(B, cap, HW, dtype=torch.float64, device=dev)
        tbuf = torch.empty(B, cap, HW, dtype=torch.int32, device=dev)
        raster[(nprog,)](recg, recn, reci, cum, cnt, xs.to(dtype), ys.to(dtype), xs, ys, zbuf, tbuf, count, N, T, H,
                         W, cap, search, nprog, BLOCK=block, enable_fp_fusion=False)
        most = int(count.max())  # the one host synchronisation: an overflow must be seen, never dropped
        if most <= cap:
            break
        cap = most  # again, with room for every crossing
    dm.capacity = max(dm.capacity, cap)

    rpar = torch.stack([near_t, far_t, torch.full_like(near_t, step), torch.full_like(near_t, -thickness - 1.0),
                        torch.full_like(near_t, float(bins))], 1).contiguous()
    lcap = max(1, min(cap, max_layers))
    scratch = torch.empty(B, lcap, HW, dtype=torch.int64, device=dev)
    resolve[(_cdiv(HW, resolve_block), B)](zbuf, tbuf, count, rpar, scratch, out, HW, cap, lcap, NW, int(thickness),
                                           int(max_layers), COINCIDENT=_COINCIDENT[coincident], SOLID=bool(solid),
                                           BLOCK=resolve_block, enable_fp_fusion=False)
    return out


def _cdiv(a: int, b: int) -> int:
    return -(-a // b)
