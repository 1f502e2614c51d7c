"""Single-pass rasterized mesh voxelization on the CPU (numba).

A drop-in for :func:`vsao_torch.voxel.mesh.voxelize_mesh` (the Embree
oracle, which re-traces every pixel ray past each hit): instead of tracing,
every triangle is rasterized once over the pixel centres it covers, after
Eisemann and Decoret 2008 ("Single-pass GPU solid voxelization"). Each
covered pixel centre gets one *crossing* (depth of the ray / triangle-plane
intersection, and whether the face turns toward the camera: an entry). Per
pixel the crossings are then sorted by depth and run through exactly the
oracle's rules to set the packed bins.

Pipeline per camera (serial compiled kernels called from Python, no
fastmath, so the shared-edge arithmetic stays exactly antisymmetric, see
below; the two big ones run on a thread pool, see "Threads"):

1. ``_view_vertices``: float32-rounded world vertices (what Embree stores)
   to view space in float64 with the inverse pose (any invertible pose, as
   the oracle's rays allow).
2. ``_raster_chunk`` (one call per triangle chunk, as many chunks as
   threads): scanline rasterization of the chunk's triangles, appending
   records (row, column, depth, entry) to the chunk's own slice of flat
   buffers and counting them per row (atomic-free). A chunk that runs out of
   room is redone alone with exactly the room it needs.
3. ``_bucket_rows`` (serial: memory bound, a few ms): counting sort of the
   records by image row (small tables); deterministic (chunk, then triangle
   order).
4. ``_resolve_rows`` (one call per block of rows): a row-local counting sort
   by column, then per pixel a stable sort by depth, the oracle's re-trace
   visibility (drop crossings within ``step`` of the previous kept one, see
   "Oracle mirroring"), the first ``max_layers``, and the oracle's set / fill
   rules into the packed words, written in place into the (B, NW, H, W)
   output.

Coverage test and fill rule
---------------------------
A pixel ray ``d = ((u-cx)/fx, -(v-cy)/fy, -1)`` passes through triangle
(a, b, c) iff the three triple products ``E_ab = d . (a x b)``,
``E_bc = d . (b x c)``, ``E_ca = d . (c x a)`` share the sign of
``D = a . (b x c)`` (homogeneous rasterization, Olano and Greer 1997); then the
hit lies in front of the camera, so triangles behind the camera or crossing
its plane need no clipping for the test itself (only for the bounding box).
With ``g = sign(D) (a x b)`` the edge function is ``F = g . d``; a pixel is
inside when every ``F > 0``, and on an edge (``F == 0``) only when the edge
*owns* it: ``g.x > 0``, or ``g.x == 0 and g.y > 0`` -- the 2D top-left rule
written on the edge function's gradient (in normalized image coordinates,
+y up). Two triangles sharing an edge with consistent winding, both facing
the same way, get exactly negated ``g`` and exactly negated ``F`` (products
commute, ``fl(x - y) == -fl(y - x)``, no FMA contraction without fastmath),
so a pixel centre exactly on the edge is counted by exactly one of them. At
a silhouette edge (one front, one back face) the two ``g`` are equal, so
both or neither count: the entry / exit pair survives together.

Oracle mirroring (see ``vsao_torch/voxel/mesh.py``)
---------------------------------------------------
* The oracle traces from ``o + step * d`` and then from ``t_prev + step``
  (``step = 1e-6 * |extents|``) with ``tnear = 0``: a crossing is seen only
  if its depth is ``>= last seen + step`` (starting from 0). Mirrored on the
  sorted list, so coincident faces and crossings closer than ``step``
  collapse to the nearest one just as there; then the first ``max_layers``.
* Entry = geometric normal ``(b - a) x (c - a)`` (Embree's Ng orientation,
  checked) dotted with the ray < 0.
* ``k = floor((z - near) / (far - near) * bins)`` in float64; solid: every
  entry fills to the bin of the *nearest exit behind it* when that bin is
  >= 0, every exit gets its own bin only, other crossings
  ``k .. k + thickness - 1``; then ``lo = max(k, 0)``, ``hi = hi if hi >= 0
  else 0`` and the range is clipped to ``bins - 1``. (So a crossing in front
  of ``near`` whose range ends before bin 0 still sets bin 0 -- an oracle
  quirk, mirrored.)

What cannot be mirrored: Embree works in float32 (vertices, ray origin
offset by ``t_prev + step``, direction), so bins can flip where a depth sits
on a bin boundary, and next to a shared edge Embree now and then hits the
second triangle again more than ``step`` behind the first (a doubled
crossing). Above all, where two faces coincide (a box standing on a floor:
its bottom and the floor's top; touching steps) the oracle keeps whichever
of the two its float32 rounding and BVH order put first -- its own output
changes on up to 7 % of the pixels of the suite's ``stairs`` when only the
face order is shuffled. Here such groups keep the crossing nearest in
float64 (ties: lower triangle index), the oracle's own rule evaluated
exactly (``coincident="nearest"``); ``"entry"`` / ``"exit"`` let the group
count as an entry / exit if any member is one (``"entry"`` fills touching
solids as their union).

Threads and first-call cost: the kernels are plain serial ``nogil``
functions, run on a ``ThreadPoolExecutor`` (kept between calls) with torch's
thread count (``torch.set_num_threads``; see :mod:`vsao_torch.kernels.threads`), not
``prange``. A ``parallel=True`` function costs up to a second more to
compile and, called from another compiled function, recompiles its callees
into itself: the earlier single compiled call per view took 14 s of CPU to
compile in a fresh process, these kernels about 4 s. Pool threads also do not
spin-wait between passes as OpenMP's do, which made the parallel version
several times slower on a busy machine. Compiled code is cached on disk
(``cache=True``); each kernel compiles one type signature (float64 / int64 /
C-contiguous arrays, as the front end builds them), so a later call never
compiles again.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from ..camera import Camera
from ..checks import check_bins, check_count, per_image
from .shared import PreparedMesh, prepare_mesh  # shared with meshvox_triton (importable from here, as before)
from .threads import num_threads, run_jobs, thread_pool

__all__ = ["voxelize_mesh_raster", "prepare_mesh", "PreparedMesh", "crossing_lists"]


# ---------------------------------------------------------------------------
# numba kernels
# ---------------------------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _view_vertices(Vw, M):
    """(N, 3) world points -> view space with the 4x4 world_to_cam ``M``.
    Scalar loops (not BLAS) so equal input rows give bitwise equal output
    rows; compiled: numpy's strided column arithmetic is 20x slower."""
    n = Vw.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        x, y, z = Vw[i, 0], Vw[i, 1], Vw[i, 2]
        for r in range(3):
            out[i, r] = ((M[r, 0] * x + M[r, 1] * y) + M[r, 2] * z) + M[r, 3]
    return out


# Pixel-space slack on every bound computed from projected points or solved
# edge equations (their float64 error is ~1e-9 px at worst, see _COND), so no
# centre the exact edge test accepts is left out of the loops.
_SLACK = 1e-3
# An edge narrows a row's span only if |gx| is not tiny against |g|: then the
# solved column's error stays far below _SLACK.
_COND = 1e-7

# The small helpers below are ordinary compiled functions (LLVM inlines them);
# numba's IR-level ``inline="always"`` only made the compile slower.


@njit(cache=True, error_model="numpy")
def _owns(gx, gy):
    """Tie rule for a pixel centre exactly on an edge (F == 0): top-left-like,
    on the edge function's gradient. Exactly one of g and -g owns the edge."""
    return gx > 0.0 or (gx == 0.0 and gy > 0.0)


@njit(cache=True, error_model="numpy")
def _bbox_add(x, y, z, fx, fy, cx, cy, box):
    """Grow the pixel-space box (umin, umax, vmin, vmax) by the projection of a view point (z < 0)."""
    w = -z
    u = cx + fx * x / w
    v = cy - fy * y / w
    if u < box[0]:
        box[0] = u
    if u > box[1]:
        box[1] = u
    if v < box[2]:
        box[2] = v
    if v > box[3]:
        box[3] = v


@njit(cache=True, error_model="numpy")
def _span(tilted, c, gx, jl, jh, fx, cx):
    """Narrow the column span [jl, jh] of a scanline to the side of one edge
    where its function F = gx * x + c is positive (edges too steep to solve
    for x, ``tilted`` False, leave the span alone)."""
    if tilted:
        jb = (-c / gx) * fx + cx - 0.5
        if gx > 0.0:
            jl = max(jl, np.ceil(jb - _SLACK))
        else:
            jh = min(jh, np.floor(jb + _SLACK))
    return jl, jh


@njit(cache=True, nogil=True, error_model="numpy")
def _raster_chunk(V, F, f0, f1, xs, ys, fx, fy, cx, cy, zclip, rec_i, rec_j, rec_z, rec_e, row_cnt):
    """Rasterize triangles f0..f1-1 over the pixel centres, appending one
    record (row, column, depth, entry flag) per covered centre while there is
    room in ``rec_*``, and counting records per row in ``row_cnt``. Returns
    the number of records (more than the room means: call again with bigger
    buffers).

    ``xs[j] = (j + 0.5 - cx) / fx``, ``ys[i] = -(i + 0.5 - cy) / fy``: the
    pixel rays' x, y (their z is -1), computed as ``camera.pixel_rays`` does.
    ``zclip``: crossings nearer than this depth are never needed (the oracle
    cannot see them), so the bounding box only covers the part of the
    triangle at view z <= -zclip.
    """
    cap = rec_i.shape[0]
    n = 0
    H = ys.shape[0]
    W = xs.shape[0]
    box = np.empty(4)
    P = np.empty((3, 3))
    for f in range(f0, f1):
        for r in range(3):
            vi = F[f, r]
            P[r, 0] = V[vi, 0]
            P[r, 1] = V[vi, 1]
            P[r, 2] = V[vi, 2]
        ax, ay, az = P[0, 0], P[0, 1], P[0, 2]
        bx, by, bz = P[1, 0], P[1, 1], P[1, 2]
        qx, qy, qz = P[2, 0], P[2, 1], P[2, 2]
        # Bounding box of the projection of the part with z <= -zclip
        # (Sutherland-Hodgman against that plane, accumulating the box).
        box[0] = np.inf
        box[1] = -np.inf
        box[2] = np.inf
        box[3] = -np.inf
        nin = 0
        for r in range(3):
            pz = P[r, 2]
            qz2 = P[(r + 1) % 3, 2]
            pin = pz <= -zclip
            qin = qz2 <= -zclip
            if pin:
                nin += 1
                _bbox_add(P[r, 0], P[r, 1], pz, fx, fy, cx, cy, box)
            if pin != qin:
                q = (r + 1) % 3
                tt = (-zclip - pz) / (qz2 - pz)
                _bbox_add(P[r, 0] + tt * (P[q, 0] - P[r, 0]), P[r, 1] + tt * (P[q, 1] - P[r, 1]), -zclip,
                          fx, fy, cx, cy, box)
        if nin == 0:
            continue  # wholly behind (or at) the camera
        # Rows whose centres v = i + 0.5 lie in [vmin, vmax], with a sliver of
        # slack for the projection's rounding (the exact test decides).
        ilo = max(np.ceil(box[2] - 0.5 - _SLACK), 0.0)
        ihi = min(np.floor(box[3] - 0.5 + _SLACK), H - 1.0)
        jlo0 = max(np.ceil(box[0] - 0.5 - _SLACK), 0.0)
        jhi0 = min(np.floor(box[1] - 0.5 + _SLACK), W - 1.0)
        if not (jlo0 <= jhi0 and ilo <= ihi):
            continue  # off screen (or NaN)
        # Plane normal (Embree's Ng orientation) and n . a (= D = a . (b x c)).
        e1x, e1y, e1z = bx - ax, by - ay, bz - az
        e2x, e2y, e2z = qx - ax, qy - ay, qz - az
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        nd = nx * ax + ny * ay + nz * az
        if nd == 0.0 or not math.isfinite(nd):
            continue  # degenerate, or its plane passes through the eye (seen edge-on)
        s = 1.0 if nd > 0.0 else -1.0
        # Edge functions' vectors g = s * (v_i x v_{i+1}); inside: every g . d >= 0.
        g0x = s * (ay * bz - az * by)
        g0y = s * (az * bx - ax * bz)
        g0z = s * (ax * by - ay * bx)
        g1x = s * (by * qz - bz * qy)
        g1y = s * (bz * qx - bx * qz)
        g1z = s * (bx * qy - by * qx)
        g2x = s * (qy * az - qz * ay)
        g2y = s * (qz * ax - qx * az)
        g2z = s * (qx * ay - qy * ax)
        o0 = _owns(g0x, g0y)
        o1 = _owns(g1x, g1y)
        o2 = _owns(g2x, g2y)
        # Edges well enough conditioned to narrow a row's span (solving F = 0
        # for x); the others only go through the exact test.
        t0 = abs(g0x) > _COND * (abs(g0x) + abs(g0y) + abs(g0z))
        t1 = abs(g1x) > _COND * (abs(g1x) + abs(g1y) + abs(g1z))
        t2 = abs(g2x) > _COND * (abs(g2x) + abs(g2y) + abs(g2z))
        for i in range(int(ilo), int(ihi) + 1):
            y = ys[i]
            # d = (x, y, -1): F = g . d = gx * x + (gy * y - gz); the row part is
            # hoisted, still exactly antisymmetric between neighbours.
            c0 = g0y * y - g0z
            c1 = g1y * y - g1z
            c2 = g2y * y - g2z
            # Scanline span: pixel column of each edge's F = 0 on this row.
            jl, jh = _span(t0, c0, g0x, jlo0, jhi0, fx, cx)
            jl, jh = _span(t1, c1, g1x, jl, jh, fx, cx)
            jl, jh = _span(t2, c2, g2x, jl, jh, fx, cx)
            if not (jl <= jh):
                continue
            for j in range(int(jl), int(jh) + 1):
                x = xs[j]
                F0 = g0x * x + c0
                if F0 < 0.0 or (F0 == 0.0 and not o0):
                    continue
                F1 = g1x * x + c1
                if F1 < 0.0 or (F1 == 0.0 and not o1):
                    continue
                F2 = g2x * x + c2
                if F2 < 0.0 or (F2 == 0.0 and not o2):
                    continue
                ndir = (nx * x + ny * y) - nz  # n . d
                t = nd / ndir  # ray parameter = view depth (d.z = -1)
                if not (t > 0.0) or not math.isfinite(t):
                    continue  # numerically inconsistent (ray in the plane)
                if n < cap:
                    rec_i[n] = i
                    rec_j[n] = j
                    rec_z[n] = t
                    rec_e[n] = 1 if ndir < 0.0 else 0  # faces the camera: an entry
                    row_cnt[i] += 1
                n += 1
    return n


@njit(cache=True, error_model="numpy")
def _bucket_rows(rec_i, rec_j, rec_z, rec_e, off, nrec, cursor, col, dep, ent):
    """Scatter the records into row order: chunk c's records of row i go to
    ``cursor[c, i]`` on, in triangle order."""
    for c in range(cursor.shape[0]):
        cur = cursor[c]
        for r in range(off[c], off[c] + nrec[c]):
            i = rec_i[r]
            k = cur[i]
            col[k] = rec_j[r]
            dep[k] = rec_z[r]
            ent[k] = rec_e[r]
            cur[i] = k + 1


@njit(cache=True, error_model="numpy")
def _insertion_sort(zs, es, lo, hi):
    """Stable in-place sort of ``zs[lo:hi]`` (and ``es`` along) by depth."""
    for a in range(lo + 1, hi):
        z = zs[a]
        e = es[a]
        b = a
        while b > lo and zs[b - 1] > z:
            zs[b] = zs[b - 1]
            es[b] = es[b - 1]
            b -= 1
        zs[b] = z
        es[b] = e


# Lists up to this long are sorted by insertion; longer ones by a bottom-up
# merge of insertion-sorted runs of this length.
_RUN = 64


@njit(cache=True, error_model="numpy")
def _merge_sort(zs, es, lo, hi):
    """Stable in-place sort of ``zs[lo:hi]`` (``es`` along) for long lists:
    insertion-sorted runs merged bottom-up. Depths are finite, so any stable
    sort gives the same order (ties keep triangle order)."""
    n = hi - lo
    for s in range(lo, hi, _RUN):
        _insertion_sort(zs, es, s, min(s + _RUN, hi))
    az = zs[lo:hi]
    ae = es[lo:hi]
    bz = np.empty(n)
    be = np.empty(n, np.uint8)
    width = _RUN
    flip = False  # the current runs are in b
    while width < n:
        sz, se, dz, de = (bz, be, az, ae) if flip else (az, ae, bz, be)
        for s in range(0, n, 2 * width):
            m = min(s + width, n)
            e = min(s + 2 * width, n)
            p = s
            q = m
            for k in range(s, e):
                if q >= e or (p < m and sz[p] <= sz[q]):
                    dz[k] = sz[p]
                    de[k] = se[p]
                    p += 1
                else:
                    dz[k] = sz[q]
                    de[k] = se[q]
                    q += 1
        flip = not flip
        width *= 2
    if flip:
        for k in range(n):  # a loop: a slice assignment compiles a shape check costing seconds
            az[k] = bz[k]
            ae[k] = be[k]


@njit(cache=True, nogil=True, error_model="numpy")
def _resolve_rows(i0, i1, rstart, col, dep, ent_in, near, far, thickness, solid, max_layers, step, coincident, out):
    """Rows ``i0 .. i1 - 1``: per pixel sort its crossings, keep what the
    oracle sees, set / fill the bins into ``out[:, i]`` ((bins // 32, H, W)
    uint32, zeroed); each row first sorts its records by column (a counting
    sort over W columns)."""
    NW, _, W = out.shape
    bins = 32 * NW
    # Any k >= bins acts as bins, any k <= -thickness - 1 as -thickness - 1 (see the rules).
    kmin = -thickness - 1.0
    ML = max(max_layers, 1)
    kk = np.empty(ML, np.int64)
    ent = np.empty(ML, np.uint8)
    hi = np.empty(ML, np.int64)
    words = np.zeros(NW, np.uint32)
    for i in range(i0, i1):
        r0 = rstart[i]
        nr = rstart[i + 1] - r0
        if nr == 0 or max_layers <= 0:
            continue
        # Row-local counting sort by column.
        cst = np.zeros(W + 1, np.int64)
        for r in range(nr):
            cst[col[r0 + r] + 1] += 1
        for j in range(W):
            cst[j + 1] += cst[j]
        cur = cst[:W].copy()
        zs = np.empty(nr)
        es = np.empty(nr, np.uint8)
        for r in range(nr):
            j = col[r0 + r]
            k = cur[j]
            zs[k] = dep[r0 + r]
            es[k] = ent_in[r0 + r]
            cur[j] = k + 1
        for j in range(W):
            s0 = cst[j]
            n = cst[j + 1] - s0
            if n == 0:
                continue
            # Stable sort by depth, in place: insertion sort (lists are short;
            # ties keep triangle order), long lists by a merge of such runs.
            if n <= _RUN:
                _insertion_sort(zs, es, s0, s0 + n)
            else:
                _merge_sort(zs, es, s0, s0 + n)
            # What the oracle's re-tracing sees: each next hit at >= previous + step.
            L = 0
            last = 0.0
            for a in range(s0, s0 + n):
                if zs[a] >= last + step:
                    if L >= max_layers:
                        break
                    last = zs[a]
                    kf = np.floor((zs[a] - near) / (far - near) * bins)  # the oracle's order of operations
                    kf = min(max(kf, kmin), float(bins))
                    kk[L] = int(kf)
                    ent[L] = es[a]
                    L += 1
                elif L > 0:
                    # Within `step` of the kept crossing: the oracle sees only one
                    # of the group; which one is up to Embree's float32 rounding.
                    if coincident == 1 and es[a] == 1:
                        ent[L - 1] = 1
                    elif coincident == 2 and es[a] == 0:
                        ent[L - 1] = 0
            if L == 0:
                continue
            for l in range(L):
                hi[l] = kk[l] + thickness - 1
            if solid:
                next_exit = -1
                for l in range(L - 1, -1, -1):
                    if ent[l] == 1:
                        if next_exit >= 0:
                            hi[l] = next_exit
                    else:
                        hi[l] = kk[l]
                        next_exit = kk[l]
            # Clip each range as the oracle does, [max(k, 0), hi >= 0 ? hi : 0]
            # and to the column; only the words the ranges span are touched
            # (``out`` starts zeroed).
            wlo = NW
            whi = -1
            for l in range(L):
                lo = max(kk[l], 0)
                h = min(hi[l] if hi[l] >= 0 else 0, bins - 1)
                kk[l] = lo
                hi[l] = h
                if lo <= h:
                    wlo = min(wlo, lo >> 5)
                    whi = max(whi, h >> 5)
            for w in range(wlo, whi + 1):
                words[w] = 0
            for l in range(L):
                lo = kk[l]
                h = hi[l]
                if lo > h:
                    continue  # wholly behind far
                for w in range(lo >> 5, (h >> 5) + 1):
                    a = max(lo - 32 * w, 0)
                    b = min(h - 32 * w, 31)  # bits a..b of word w
                    one = np.uint64(1)
                    m = ((one << np.uint64(b + 1)) - one) - ((one << np.uint64(a)) - one)
                    words[w] |= np.uint32(m)
            for w in range(wlo, whi + 1):
                out[w, i, j] = words[w]


# ---------------------------------------------------------------------------
# Python front end
# ---------------------------------------------------------------------------

_COINCIDENT = {"nearest": 0, "entry": 1, "exit": 2}
# Row blocks per thread in the resolve pass, taken as threads free up (rows
# differ in crossings, so equal shares would leave a thread idle).
_ROW_BLOCKS = 4


def _chunk_bounds(nf: int, nch: int) -> np.ndarray:
    return np.linspace(0, nf, nch + 1).round().astype(np.int64)


def _record_buffers(caps):
    """Offsets of each chunk's records and the record buffers (row, column,
    depth, entry flag) with ``caps[c]`` records of room for chunk c."""
    off = np.zeros(len(caps) + 1, np.int64)
    np.cumsum(caps, out=off[1:])
    n = int(off[-1])
    return off, (np.empty(n, np.int32), np.empty(n, np.int32), np.empty(n), np.empty(n, np.uint8))


def _rasterize_view(pm, cam, nch, pool=None):
    """Every crossing of the pixel rays of ``cam`` with ``pm``, grouped by
    image row: ``(rstart (H + 1,), column, depth, entry flag, step)``; within
    a row in chunk then triangle order (deterministic). ``nch`` triangle
    chunks, rasterized on ``pool`` (or here)."""
    H, W = cam.height, cam.width
    # Intrinsics as the oracle's rays get them: Camera.K is float32.
    fx, fy, cx, cy = (float(np.float32(v)) for v in (cam.fx, cam.fy, cam.cx, cam.cy))
    xs = ((np.arange(W, dtype=np.float64) + 0.5) - cx) / fx
    ys = -(((np.arange(H, dtype=np.float64) + 0.5) - cy) / fy)
    V = _view_vertices(pm.vertices, np.ascontiguousarray(np.linalg.inv(cam.cam_to_world), np.float64))
    bounds = _chunk_bounds(len(pm.faces), nch)
    step = 1e-6 * pm.scale
    # A few crossings per pixel per chunk; a chunk that needs more is redone
    # alone with exactly the room it needs (the others' records copied over).
    caps = np.full(nch, max(1024, (4 * H * W) // nch), np.int64)
    off, rec = _record_buffers(caps)
    nrec = np.zeros(nch, np.int64)
    row_cnt = np.zeros((nch, H), np.int64)

    def raster(todo, off, caps, rec):  # chunks ``todo`` into their slices off[c] : off[c] + caps[c]
        row_cnt[todo] = 0
        jobs = [(V, pm.faces, bounds[c], bounds[c + 1], xs, ys, fx, fy, cx, cy, step,
                 *(a[off[c]:off[c] + caps[c]] for a in rec), row_cnt[c]) for c in todo]
        nrec[todo] = run_jobs(pool, _raster_chunk, jobs)

    raster(np.arange(nch), off, caps, rec)
    redo = np.flatnonzero(nrec > caps)
    if len(redo):
        caps2 = np.maximum(caps, nrec)
        off2, rec2 = _record_buffers(caps2)
        for c in np.flatnonzero(nrec <= caps):
            for a, a2 in zip(rec, rec2):
                a2[off2[c]:off2[c] + nrec[c]] = a[off[c]:off[c] + nrec[c]]
        raster(redo, off2, caps2, rec2)
        off, rec = off2, rec2
    # Where each (chunk, row) group of records goes: rows in order, chunks in
    # order within a row.
    flat = row_cnt.T.ravel()
    start = np.cumsum(flat) - flat
    rstart = np.append(start[::nch], flat.sum())
    cursor = np.ascontiguousarray(start.reshape(H, nch).T)
    s = int(rstart[-1])
    col, dep, ent = np.empty(s, np.int32), np.empty(s), np.empty(s, np.uint8)
    _bucket_rows(*rec, off, nrec, cursor, col, dep, ent)
    return rstart, col, dep, ent, step


def crossing_lists(mesh, cam, chunks: int = 1):
    """Debug / test view of the raster's crossings before the oracle's rules:
    ``(start (H*W + 1,), depth, entry, step)`` with pixel p's crossings (in
    triangle order, unsorted by depth) at ``start[p]:start[p + 1]``."""
    rstart, col, dep, ent, step = _rasterize_view(prepare_mesh(mesh), cam, chunks)
    row = np.repeat(np.arange(cam.height), np.diff(rstart))
    p = row * cam.width + col
    order = np.argsort(p, kind="stable")
    start = np.zeros(cam.height * cam.width + 1, np.int64)
    np.cumsum(np.bincount(p, minlength=cam.height * cam.width), out=start[1:])
    return start, dep[order], ent[order], step


def voxelize_mesh_raster(mesh, cameras, near, far, bins: int = 128, solid: bool = False, max_layers: int = 32,
                         thickness: int = 1, chunks: int | None = None, coincident: str = "nearest") -> torch.Tensor:
    """Same contract as :func:`vsao_torch.voxel.mesh.voxelize_mesh`, by rasterizing.

    Args:
        mesh: a path, trimesh mesh/scene, EmbreeScene or :class:`PreparedMesh`.
        cameras: a Camera or a list (one size).
        near, far: numbers or one per camera. bins: a multiple of 32.
        solid: fill from each entry to the nearest exit behind it (the oracle's rule).
        max_layers: crossings followed per ray (the nearest ones the oracle would see).
        thickness: bins set behind each crossing that is not filled.
        chunks: triangle chunks rasterized in parallel (default: numba's thread count).
        coincident: which crossing a group closer than the oracle's ``step``
            keeps (see the module notes): ``"nearest"`` (default, the oracle's
            rule in float64), ``"entry"`` or ``"exit"``.

    Returns:
        (B, bins // 32, H, W) int32 voxels on the CPU.
    """
    if coincident not in _COINCIDENT:
        raise ValueError(f"`coincident` must be one of {sorted(_COINCIDENT)}, got {coincident!r}")
    check_bins(bins)
    check_count(thickness, "thickness", " of bins")
    pm = prepare_mesh(mesh)
    cams = [cameras] if isinstance(cameras, Camera) else list(cameras)
    B = len(cams)
    near_t = per_image(near, B, "cpu", "near")
    far_t = per_image(far, B, "cpu", "far")
    nch = max(1, int(chunks or num_threads()))
    H, W = cams[0].height, cams[0].width
    if any((c.height, c.width) != (H, W) for c in cams):
        raise ValueError("all cameras must have the same image size")
    words = np.zeros((B, bins // 32, H, W), np.uint32)  # written in place (no stacking copy)
    threads = num_threads()
    rows = np.linspace(0, H, min(H, _ROW_BLOCKS * threads) + 1).round().astype(np.int64)
    pool = thread_pool(threads)
    for b, cam in enumerate(cams):
        rstart, col, dep, ent, step = _rasterize_view(pm, cam, nch, pool)
        rest = (rstart, col, dep, ent, float(near_t[b]), float(far_t[b]), int(thickness), bool(solid),
                int(max_layers), step, _COINCIDENT[coincident], words[b])
        run_jobs(pool, _resolve_rows, [(rows[k], rows[k + 1], *rest) for k in range(len(rows) - 1)])
    return torch.from_numpy(words.view(np.int32))
