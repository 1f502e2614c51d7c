"""Single-pass rasterized mesh voxelization on the CPU (numba).

A drop-in for :func:`vsao_torch.voxel.mesh.voxelize_mesh` (the Embree
oracle, which re-traces every pixel ray past each hit): instead of tracing,
every triangle is rasterized once over the pixel centres it covers, after
Eisemann and Decoret 2008 ("Single-pass GPU solid voxelization"). Each
covered pixel centre gets one *crossing* (depth of the ray / triangle-plane
intersection, and whether the face turns toward the camera: an entry). Per
pixel the crossings are then sorted by depth and run through exactly the
oracle's rules to set the packed bins.

Pipeline per camera (one compiled call, ``_voxelize_view``; no fastmath, so
the shared-edge arithmetic stays exactly antisymmetric, see below):

1. ``_to_view``: float32-rounded world vertices (what Embree stores) to view
   space in float64 with the inverse pose (any invertible pose, as the
   oracle's rays allow).
2. ``_raster`` (parallel over as many triangle chunks as threads): scanline
   rasterization of every triangle; each chunk appends records (row, column,
   depth, entry) to its own slice of flat buffers and counts them per row
   (atomic-free). A chunk that runs out of room is redone alone with exactly
   the room it needs.
3. ``_bucket_rows`` (parallel over chunks): counting sort of the records by
   image row (small tables); deterministic (chunk, then triangle order).
4. ``_resolve_rows`` (parallel over rows): a row-local counting sort by
   column, then per pixel a stable sort by depth, the oracle's re-trace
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

Threads: on a busy machine numba's default OpenMP layer spin-waits in its
barriers and can be several times slower with 2 threads than with 1; run
with ``OMP_WAIT_POLICY=PASSIVE`` (set before Python starts: torch loads
libgomp at import) or ``NUMBA_THREADING_LAYER=workqueue``.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch
from numba import njit, prange

from ..camera import Camera
from ..checks import check_bins, check_count, per_image
from ..scenes import as_mesh

__all__ = ["voxelize_mesh_raster", "prepare_mesh", "crossing_lists"]


# ---------------------------------------------------------------------------
# numba kernels
# ---------------------------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _to_view(Vw, M):
    """(N, 3) world points -> view space with the 4x4 world_to_cam ``M``.
    Scalar loops (not BLAS) so equal input rows give bitwise equal output rows.
    Serial: it is cheap, and every parallel region costs a barrier, which is
    slow on an oversubscribed machine."""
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


@njit(cache=True, inline="always", error_model="numpy")
def _owns(gx, gy):
    """Tie rule for a pixel centre exactly on an edge (F == 0): top-left-like,
    on the edge function's gradient. Exactly one of g and -g owns the edge."""
    return gx > 0.0 or (gx == 0.0 and gy > 0.0)


@njit(cache=True, inline="always", error_model="numpy")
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


@njit(cache=True, inline="always", error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, parallel=True, error_model="numpy")
def _raster_into(V, F, bounds, xs, ys, fx, fy, cx, cy, zclip, todo, off, caps, rec_i, rec_j, rec_z, rec_e,
                 nrec, row_cnt):
    """Rasterize the triangle chunks ``todo`` (chunk c: triangles
    ``bounds[c]..bounds[c+1]``), in parallel, chunk c into its own slice
    ``off[c] : off[c] + caps[c]`` of the flat record buffers (atomic-free).
    Sets ``nrec[c]`` (> caps[c]: the slice was too small) and ``row_cnt[c]``
    (records written per image row)."""
    for t in prange(todo.shape[0]):
        c = todo[t]
        o = off[c]
        e = o + caps[c]
        row_cnt[c, :] = 0
        nrec[c] = _raster_chunk(V, F, bounds[c], bounds[c + 1], xs, ys, fx, fy, cx, cy, zclip,
                                rec_i[o:e], rec_j[o:e], rec_z[o:e], rec_e[o:e], row_cnt[c])


@njit(cache=True, error_model="numpy")
def _record_buffers(caps):
    """Offsets of each chunk's records and the record buffers (row, column,
    depth, entry flag) with ``caps[c]`` records of room for chunk c."""
    nch = caps.shape[0]
    off = np.zeros(nch + 1, np.int64)
    off[1:] = np.cumsum(caps)
    return (off, np.empty(off[nch], np.int32), np.empty(off[nch], np.int32), np.empty(off[nch]),
            np.empty(off[nch], np.uint8))


@njit(cache=True, error_model="numpy")
def _raster(V, F, bounds, xs, ys, fx, fy, cx, cy, zclip, cap):
    """All triangle chunks with ``cap`` records of room each; a chunk that
    needed more is redone alone with exactly the room it needs (the others'
    records are copied over). Returns the flat record buffers, per-chunk
    offsets and counts, and records per (chunk, row)."""
    nch = bounds.shape[0] - 1
    H = ys.shape[0]
    caps = np.full(nch, cap, np.int64)
    off, rec_i, rec_j, rec_z, rec_e = _record_buffers(caps)
    nrec = np.zeros(nch, np.int64)
    row_cnt = np.zeros((nch, H), np.int64)
    _raster_into(V, F, bounds, xs, ys, fx, fy, cx, cy, zclip, np.arange(nch), off, caps,
                 rec_i, rec_j, rec_z, rec_e, nrec, row_cnt)
    redo = np.flatnonzero(nrec > caps)
    if redo.shape[0] == 0:
        return rec_i, rec_j, rec_z, rec_e, off, nrec, row_cnt
    caps2 = np.maximum(caps, nrec)
    off2, ri, rj, rz, re = _record_buffers(caps2)
    for c in range(nch):
        if nrec[c] <= caps[c]:
            n, o, o2 = nrec[c], off[c], off2[c]
            ri[o2:o2 + n] = rec_i[o:o + n]
            rj[o2:o2 + n] = rec_j[o:o + n]
            rz[o2:o2 + n] = rec_z[o:o + n]
            re[o2:o2 + n] = rec_e[o:o + n]
    _raster_into(V, F, bounds, xs, ys, fx, fy, cx, cy, zclip, redo, off2, caps2, ri, rj, rz, re, nrec, row_cnt)
    return ri, rj, rz, re, off2, nrec, row_cnt


@njit(cache=True, parallel=True, error_model="numpy")
def _bucket_rows(rec_i, rec_j, rec_z, rec_e, off, nrec, row_cnt):
    """Group the records by image row (a counting sort over H rows: small
    tables, cache friendly), parallel over the chunks. Returns ``rstart``
    (H + 1,) and the grouped columns, depths and entry flags. Within a row,
    records stay in chunk then triangle order (deterministic)."""
    nch, H = row_cnt.shape
    rstart = np.zeros(H + 1, np.int64)
    cursor = np.empty((nch, H), np.int64)
    s = 0
    for i in range(H):
        rstart[i] = s
        for c in range(nch):
            cursor[c, i] = s
            s += row_cnt[c, i]
    rstart[H] = s
    col = np.empty(s, np.int32)
    dep = np.empty(s)
    ent = np.empty(s, np.uint8)
    for c in prange(nch):
        cur = cursor[c]
        for r in range(off[c], off[c] + nrec[c]):
            i = rec_i[r]
            k = cur[i]
            col[k] = rec_j[r]
            dep[k] = rec_z[r]
            ent[k] = rec_e[r]
            cur[i] = k + 1
    return rstart, col, dep, ent


@njit(cache=True, parallel=True, error_model="numpy")
def _resolve_rows(rstart, col, dep, ent_in, near, far, thickness, solid, max_layers, step, coincident, out):
    """Per pixel: sort its crossings, keep what the oracle sees, set / fill the
    bins into ``out`` ((bins // 32, H, W) uint32, zeroed). Parallel over rows;
    each row first sorts its records by column (a counting sort over W
    columns)."""
    H = rstart.shape[0] - 1
    NW, _, W = out.shape
    bins = 32 * NW
    # Any k >= bins acts as bins, any k <= -thickness - 1 as -thickness - 1 (see the rules).
    kmin = -thickness - 1.0
    ML = max(max_layers, 1)
    for i in prange(H):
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
        kk = np.empty(ML, np.int64)
        ent = np.empty(ML, np.uint8)
        hi = np.empty(ML, np.int64)
        words = np.zeros(NW, np.uint32)
        for j in range(W):
            s0 = cst[j]
            n = cst[j + 1] - s0
            if n == 0:
                continue
            # Stable sort by depth, in place (insertion sort: lists are short;
            # ties keep triangle order); long lists by a stable mergesort.
            if n <= 64:
                for a in range(s0 + 1, s0 + n):
                    z = zs[a]
                    e = es[a]
                    b = a
                    while b > s0 and zs[b - 1] > z:
                        zs[b] = zs[b - 1]
                        es[b] = es[b - 1]
                        b -= 1
                    zs[b] = z
                    es[b] = e
            else:
                order = np.argsort(zs[s0:s0 + n], kind="mergesort")
                zt = zs[s0:s0 + n][order]
                et = es[s0:s0 + n][order]
                zs[s0:s0 + n] = zt
                es[s0:s0 + n] = et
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
                    m = ((np.uint64(1) << np.uint64(b + 1)) - np.uint64(1)) - ((np.uint64(1) << np.uint64(a)) - np.uint64(1))
                    words[w] |= np.uint32(m)
            for w in range(wlo, whi + 1):
                out[w, i, j] = words[w]
    return out


@njit(cache=True, error_model="numpy")
def _rasterize_view(Vw, M, F, bounds, xs, ys, fx, fy, cx, cy, step, cap):
    """View transform, raster (one exact retry if the record buffers were too
    small) and row bucketing in one compiled call."""
    V = _to_view(Vw, M)
    ri, rj, rz, re, off, nrec, row_cnt = _raster(V, F, bounds, xs, ys, fx, fy, cx, cy, step, cap)
    return _bucket_rows(ri, rj, rz, re, off, nrec, row_cnt)


@njit(cache=True, error_model="numpy")
def _voxelize_view(Vw, M, F, bounds, xs, ys, fx, fy, cx, cy, step, cap, near, far, thickness, solid, max_layers,
                   coincident, out):
    """One camera, start to end, in one compiled call: no Python between the
    parallel regions (on a busy machine OpenMP workers spin-waiting through
    Python glue cost more than the work)."""
    rstart, col, dep, ent = _rasterize_view(Vw, M, F, bounds, xs, ys, fx, fy, cx, cy, step, cap)
    _resolve_rows(rstart, col, dep, ent, near, far, thickness, solid, max_layers, step, coincident, out)


# ---------------------------------------------------------------------------
# Python front end
# ---------------------------------------------------------------------------

class PreparedMesh:
    """Vertices rounded to float32 (as Embree stores them) back in float64,
    int64 faces, and the oracle's ``step`` scale; reusable across calls."""

    def __init__(self, mesh):
        from ..embree import EmbreeScene  # only for the isinstance check
        if isinstance(mesh, EmbreeScene):
            mesh = mesh.mesh
        m = as_mesh(mesh)
        self.vertices = np.ascontiguousarray(np.asarray(m.vertices, np.float32), np.float64)
        self.faces = np.ascontiguousarray(m.faces, np.int64)
        self.scale = float(np.linalg.norm(m.extents))  # what EmbreeScene.scale is


def prepare_mesh(mesh) -> PreparedMesh:
    return mesh if isinstance(mesh, PreparedMesh) else PreparedMesh(mesh)


_COINCIDENT = {"nearest": 0, "entry": 1, "exit": 2}


def _chunk_bounds(nf: int, nch: int) -> np.ndarray:
    return np.linspace(0, nf, nch + 1).round().astype(np.int64)


def _view_args(pm, cam, nch):
    """Arguments of the compiled per-view kernels: pixel ray coordinates as
    the oracle's rays have them, the world_to_cam matrix, triangle chunks and
    the record buffer size."""
    H, W = cam.height, cam.width
    # Intrinsics as the oracle's rays get them: Camera.K is float32.
    fx, fy, cx, cy = (float(np.float32(v)) for v in (cam.fx, cam.fy, cam.cx, cam.cy))
    xs = ((np.arange(W, dtype=np.float64) + 0.5) - cx) / fx
    ys = -(((np.arange(H, dtype=np.float64) + 0.5) - cy) / fy)
    M = np.ascontiguousarray(np.linalg.inv(cam.cam_to_world))
    bounds = _chunk_bounds(len(pm.faces), nch)
    cap = max(1024, (4 * H * W) // nch)  # a few crossings per pixel per chunk; too small -> exact retry
    return (pm.vertices, M, pm.faces, bounds, xs, ys, fx, fy, cx, cy, 1e-6 * pm.scale, cap)


def crossing_lists(mesh, cam, chunks: int = 1):
    """Debug / test view of the raster's crossings before the oracle's rules:
    ``(start (H*W + 1,), depth, entry, step)`` with pixel p's crossings (in
    triangle order, unsorted by depth) at ``start[p]:start[p + 1]``."""
    pm = prepare_mesh(mesh)
    step = 1e-6 * pm.scale
    rstart, col, dep, ent = _rasterize_view(*_view_args(pm, cam, chunks))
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
    nch = max(1, int(chunks or nb.get_num_threads()))
    H, W = cams[0].height, cams[0].width
    if any((c.height, c.width) != (H, W) for c in cams):
        raise ValueError("all cameras must have the same image size")
    words = np.zeros((B, bins // 32, H, W), np.uint32)  # written in place (no stacking copy)
    for b, cam in enumerate(cams):
        _voxelize_view(*_view_args(pm, cam, nch), float(near_t[b]), float(far_t[b]), thickness, bool(solid),
                       int(max_layers), _COINCIDENT[coincident], words[b])
    return torch.from_numpy(words.view(np.int32))
