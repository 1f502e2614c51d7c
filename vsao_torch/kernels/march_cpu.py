"""Fused numba CPU kernels for the oriented VSAO march; their oracle is
:func:`vsao_torch.methods.vsao.march_voxels_torch`.

Per foreground pixel, one kernel does everything the torch oracle does for
it in (N, S, 3)-shaped temporaries: the pixel frame (view-space position,
view vector, normal turned toward the camera), the lift ``eps`` off the
surface, the per-pixel Bayer rotation and jitter, the Fibonacci cosine
directions, and per direction the step loop with its half-step bin range
and the masked AND against at most 3 packed words, stopping at the first
hit. Nothing of size pixels x rays x steps is ever stored.

About 96 % of steps run anyway (few rays hit), so all M x S steps of a
pixel are computed in one branch-free loop that LLVM vectorises
(_pixel_codes: 4-wide SIMD divisions), then each ray is scanned to its first
hit. Measured 1.8-2.8x faster than a literal per-step port of the oracle
(also bitwise equal; not kept), which was itself 10-12x the torch march.

``traversal="dda"`` (_march_exact_rows with the voxels: _dda_blocked) walks each ray through the pixel
columns it crosses instead, as
:func:`vsao_torch.methods.vsao.march_voxels_dda_torch` (bitwise in float64):
a scalar loop per ray, each column's exit time from one division (the
boundary crossed), its entry bin carried from the last column's exit. Its
cost grows with R in pixels (about 44 columns per ray against 16 steps at
240x180, R = 0.3 on the grazing duck: 6x the step march's time on one
thread, 359 against 54 ms); the loop is bound by the division on its
critical path, not by the voxel reads (259 ms without them).

``traversal="pyramid"`` (_march_exact_rows with the pyramid: _pyramid_blocked) walks the same rays through
the OR-reduced column pyramid, as
:func:`vsao_torch.methods.pyramid.pyramid_rays` (bitwise in float64), the
levels built before the kernel by :mod:`vsao_torch.voxel.pyramid` (one
table of pixel-major rows). A test costs about 2.2x a DDA column (both
exits recomputed at every level change, two mid-line crossings per
descent), so it beats the DDA from R of about 0.5 and grows slowly with R
(balanced rays, 2 threads, 320x240: R = 0.25, 1, 4 in 55, 79, 105 ms
against the DDA's 70, 217, 520), but the step march stays faster (28 ms
at every R; benchmarks/results/pyramid.md).

Threads and compile cost. The kernels are serial ``nogil`` functions, each
called on a set of interleaved image rows (job c of C takes the rows
c, c + C, ...) from the shared pool of :mod:`vsao_torch.kernels.threads`
(``torch.set_num_threads`` sets the count), not
``parallel=True`` functions over ``prange``: a parallel function compiles
its whole call tree again into its parfor, which was most of the first
call's cost (cold cache, process CPU: step march 5.0-5.8 -> 2.6 s, exact
traversal 6.4-6.7 -> 1.7-2.1 s; a cached load takes 0.03 s). Interleaved rows give every job about the same mix of
foreground, background and costly rays wherever they lie in the image;
:data:`_JOBS_PER_THREAD` jobs per thread let a thread that finishes early
(the other core busy) take more.

Memory. The kernels read depth, normals and voxels in the dtype they come
in (float32 or float64; no copy when contiguous) and widen each value in
registers to the compute dtype, as the oracle's ``.double()`` does to the
same values. Background pixels are skipped in the kernels, so no index
list of the foreground is made. The only array of image size is the
output: pass 1 writes each foreground pixel's slope radicand into it,
``torch.sqrt_`` takes the roots in place (NaN background stays NaN), and
the march reads its pixel's root there before writing its AO over it.
Per job: one pixel's M x S step scratch.

Bitwise identity with the oracle (float64) needs every operation done in
the oracle's order with the oracle's roundings. Three things in torch (CPU,
this build: MKL, AVX512) are not what plain IEEE scalar code gives:

* ``Tensor.norm(dim=1)`` of a (N, 3) tensor equals
  ``sqrt(fma(z, z, fma(y, y, x * x)))`` (all of 20000 random rows; the plain
  ``sqrt((x*x + y*y) + z*z)`` differs on 13 %): torch's scalar tail loop
  ``acc += v * v`` is compiled with FMA contraction. Reproduced with llvm.fma.
* ``torch.sqrt`` / ``torch.cos`` / ``torch.sin`` go through MKL VML
  (``vmdSqrt`` etc. with ``VML_HA``, see ATen/cpu/vml.h), which is not
  correctly rounded: 1 ulp off glibc on ~0.9 % (sqrt) and ~0.2 % (cos, sin)
  of inputs. The results are elementwise (independent of tensor size,
  position, stride, thread count: checked), so
    - the direction disk (r cos phi, r sin phi, sqrt(1 - r^2)) depends only
      on the Bayer rank (16 values) and the ray index: a (16, M, 3) table is
      built with torch's own ops, as ``methods.screen.cosine_directions``
      does them (``kernels.shared.direction_table``);
    - the one per-pixel transcendental, ``sqrt(1 - n_z^2)`` in the lift's
      slope term, is taken by ``torch.sqrt_`` between two numba passes
      (pass 1, _slope_radicand_rows, writes the radicand per pixel).
  (A ``libm`` variant, numba's math.sqrt/cos/sin in one fused pass, was
  dropped: no caller or benchmark used it and no test compared it with anything.)
* ``fastmath=False`` keeps LLVM from contracting ``a + b * c`` anywhere
  else (torch computes those as separate tensor ops, two roundings).
Everything else (+ - * /, floor, comparisons, int conversion after the
range checks) is IEEE in both and done in the oracle's order; division by
zero gives IEEE inf/NaN as in torch (``error_model="numpy"``).

float32 (``dtype=torch.float32``) runs the same kernels with a float32
output: every constant is cast with ``T = out.dtype.type`` (the compute
dtype) so that numba's typing rules never promote an operation to float64.
It is compared with the float64 oracle in tests/test_kernels.py within the
tolerance stated for float32 compute in tests/test_kernels_triton.py (a
few rays of a few pixels), and is the CPU reference of the Triton kernels'
float32 operation order.
One compiled version per kernel and combination of input and compute
dtypes met, each cached on disk.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
import torch
from llvmlite import ir
from numba import njit, types
from numba.core.extending import intrinsic, overload

from ..constants import BAYER4, IN_FRONT, LIFT_BINS, LIFT_PIXELS, LIFT_PULLBACK, NORMAL_LENGTH_FLOOR, NORMAL_MIN_LENGTH, STEP_SPAN
from .shared import direction_table, step_table  # the tables (importable from here, as before)
from .threads import num_threads, run_jobs, thread_pool

__all__ = ["oriented_ao_numba", "direction_table", "step_table"]

# The oracles' constants (vsao_torch.constants), as numba reads them: module-level numbers are frozen
# into the compiled code as literals would be, and each is cast as its literal was (T(LIFT_BINS)).
BAYER4_TABLE = np.array(BAYER4, dtype=np.int64)
# Jobs per pool thread: enough that a thread whose core is taken by another
# process leaves at most about a quarter of its share to the others at the end.
_JOBS_PER_THREAD = 4

# Named structures the kernels pass instead of long positional lists (numba types a namedtuple as a
# struct, which LLVM takes apart again in the inlined helpers: measured no slower, see the closing note
# of the change in git log). The row kernels take the first two from the host:
#: The pixels' inputs every pass reads: image size, depth (flat), normals, intrinsics (B, 4: fx, fy,
#: cx, cy), each image's near and bin size (B,), the radius R, the direction table (16, M, 3) and the
#: Bayer ranks (4, 4).
_Pixels = namedtuple("_Pixels", "H W z nrm cam near_b bin_size radius dtab bayer")
#: The packed voxels, flat: word w of pixel pix of image b at b * H * W * NW + pix * ps + w * ws.
_Voxels = namedtuple("_Voxels", "NW tabf ps ws")
#: One pixel's frame (:func:`vsao_torch.methods.screen.pixel_frame`): image, row, column,
#: intrinsics, view-space position x and |x|, unit normal facing the camera.
_Frame = namedtuple("_Frame", "b i j fx fy cx cy x0 x1 x2 xn n0 n1 n2")
#: Everything per pixel before its rays: image, intrinsics, near and bin size, the lifted ray origin
#: o, unit normal n, tangent t and bitangent c (``tangent_frames``' t, b), rotation and jitter ranks.
#: The flat column pyramid (voxel.pyramid.flatten_pyramid): rows of NW words, level l's first row at
#: offsets[l], dims[l] = (ceil(H / 2^l), ceil(W / 2^l)), levels 0 .. L.
_Pyramid = namedtuple("_Pyramid", "table offsets dims NW L")
_Setup = namedtuple("_Setup", "b fx fy cx cy nb bs o0 o1 o2 n0 n1 n2 t0 t1 t2 c0 c1 c2 rank jrank x0 x1 x2 eps")

_KERNEL = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")  # the row kernels
_HELPER = dict(cache=True, inline="always", error_model="numpy")  # inlined in numba's IR, then optimised with the caller
# _dda_blocked is called, not inlined: its first compile costs 0.85 s less
# CPU (1.6 against 2.4 s), and the traversal runs as fast (measured).
_CALLEE = dict(cache=True, fastmath=False, error_model="numpy")


# --------------------------------------------------------------------------
# scalar helpers with torch's semantics
# --------------------------------------------------------------------------

@intrinsic
def _fma(typingctx, a, b, c):
    """fma(a, b, c) = a * b + c with one rounding (llvm.fma)."""
    if not (isinstance(a, types.Float) and a == b == c):
        return None

    def codegen(context, builder, sig, args):
        ty = args[0].type
        fn = builder.module.declare_intrinsic("llvm.fma", [ty], ir.FunctionType(ty, [ty, ty, ty]))
        return builder.call(fn, args)

    return a(a, b, c), codegen


@njit(**_HELPER)
def clamp_min(v, lo):  # torch.clamp(v, min=lo): NaN stays NaN
    return lo if v < lo else v


@njit(**_HELPER)
def clamp_max(v, hi):  # torch.clamp(v, max=hi)
    return hi if v > hi else v


@njit(**_HELPER)
def maximum(a, b):  # torch.maximum: NaN if either is NaN
    if a != a or b != b:
        return a + b
    return a if a > b else b


@njit(**_HELPER)
def minimum(a, b):  # torch.minimum
    if a != a or b != b:
        return a + b
    return a if a < b else b


@njit(**_HELPER)
def norm3(a, b, c):
    """Tensor.norm(dim=1) of a (N, 3) row, as torch's CPU kernel computes it."""
    return math.sqrt(_fma(c, c, _fma(b, b, a * a)))


# --------------------------------------------------------------------------
# per-pixel setup, shared by every pass
# --------------------------------------------------------------------------

@njit(**_HELPER)
def depth_at(z, p, like):
    """Pixel p's depth in the compute dtype of ``like``, or 0 where it is
    background (not finite and positive, as checks.foreground)."""
    T = like.dtype.type
    zz = T(z[p])
    return zz if zz > T(0) and zz < T(np.inf) else T(0)


@njit(**_HELPER)
def frame_at(p, zz, H, W, nrm, cam):
    """``pixel_frame`` for flat pixel ``p`` of depth ``zz``: image, row,
    column, intrinsics, view-space position x (and |x|), unit normal facing
    the camera. Values of ``nrm`` are widened to cam's dtype (the compute dtype)."""
    T = cam.dtype.type
    HW = H * W
    b = p // HW
    rem = p - b * HW
    i = rem // W
    j = rem - i * W
    fx = cam[b, 0]
    fy = cam[b, 1]
    cx = cam[b, 2]
    cy = cam[b, 3]
    # torch: (j + 0.5) is a float32 tensor (int64 + python float), exact for j < 2^23.
    x0 = (T(j) + T(0.5) - cx) / fx * zz
    x1 = -(T(i) + T(0.5) - cy) / fy * zz
    x2 = -zz
    xn = norm3(x0, x1, x2)
    v0 = -x0 / xn
    v1 = -x1 / xn
    v2 = -x2 / xn
    n0 = T(nrm[b, 0, i, j])
    n1 = T(nrm[b, 1, i, j])
    n2 = T(nrm[b, 2, i, j])
    nl = norm3(n0, n1, n2)
    if nl > T(NORMAL_MIN_LENGTH):
        d = clamp_min(nl, T(NORMAL_LENGTH_FLOOR))
        n0 = n0 / d
        n1 = n1 / d
        n2 = n2 / d
    else:  # no normal (zero or NaN): face the camera
        n0 = v0
        n1 = v1
        n2 = v2
    # (n * view).sum(1): products rounded, summed left to right
    if n0 * v0 + n1 * v1 + n2 * v2 < T(0):
        n0 = -n0
        n1 = -n1
        n2 = -n2
    return _Frame(b, i, j, fx, fy, cx, cy, x0, x1, x2, xn, n0, n1, n2)


@njit(**_HELPER)
def _pixel_setup(p, zz, px, n_xy, steps):
    """The :data:`_Setup` of flat pixel ``p`` of depth ``zz`` (``px``: the
    :data:`_Pixels`). n_xy: torch.sqrt of the slope radicand (pass 1);
    steps: the step march's step count, or 0 for the exact traversal."""
    cam = px.cam
    T = cam.dtype.type
    M = px.dtab.shape[1]
    radius = px.radius
    f = frame_at(p, zz, px.H, px.W, px.nrm, cam)
    nb = px.near_b[f.b]
    bs = px.bin_size[f.b]
    # ---- the lift eps (methods.screen.ray_lift): one bin plus the tangent plane's slope
    # across 0.71 pixel, in depth on the pixel's own ray, as a lift along n;
    # plus, for the step march, the half step of its lowest ray
    rz = zz / f.xn
    # (n * view).sum(1): products rounded, summed left to right; view = -x / |x|
    cos_view = f.n0 * (-f.x0 / f.xn) + f.n1 * (-f.x1 / f.xn) + f.n2 * (-f.x2 / f.xn)
    eps = T(LIFT_BINS) * bs * cos_view / rz + T(LIFT_PIXELS) * (zz / f.fx) * n_xy
    if steps > 0:
        # math.sqrt is correctly rounded, as Python's in the oracle
        mu = math.sqrt(T(0.5) / T(M))
        w_z = mu * f.n2 + math.sqrt(T(1) - mu * mu) * n_xy
        eps = eps + clamp_min(T(0.5) * w_z * cos_view / rz - mu, T(0)) * (radius / T(steps))
    o0 = f.x0 + eps * f.n0
    o1 = f.x1 + eps * f.n1
    o2 = f.x2 + eps * f.n2
    # ---- tangent frame (Duff et al. 2017), as geometry.tangent_frames
    s = T(1) if f.n2 >= T(0) else T(-1)
    a = T(-1) / (s + f.n2)
    bxy = f.n0 * f.n1 * a
    t0 = T(1) + s * (f.n0 * f.n0) * a
    t1 = s * bxy
    t2 = -s * f.n0
    c0 = bxy
    c1 = s + (f.n1 * f.n1) * a
    c2 = -f.n1
    i = f.i
    j = f.j
    rank = px.bayer[i % 4, j % 4]  # rotation rank (methods.screen.pixel_noise)
    jrank = px.bayer[(i + 2) % 4, (j + 1) % 4]  # jitter rank
    return _Setup(f.b, f.fx, f.fy, f.cx, f.cy, nb, bs, o0, o1, o2, f.n0, f.n1, f.n2, t0, t1, t2, c0, c1, c2, rank,
                  jrank, f.x0, f.x1, f.x2, eps)


@njit(**_HELPER)
def _pull_back(q, zz, H, W, vx, like):
    """The step march's setup ``q`` with LIFT_PULLBACK of its lift where the lifted origin lies in
    a set bin of the column it projects into (methods.vsao.march_voxels_torch: a concave spot)."""
    T = like.dtype.type
    qz = -q.o2
    in_front = qz > T(IN_FRONT) * zz  # geometry.project
    qz_safe = qz if in_front else T(1)
    jj = np.floor(q.fx * q.o0 / qz_safe + q.cx)
    ii = np.floor(q.cy - q.fy * q.o1 / qz_safe)
    bo = np.floor((qz - q.nb) / q.bs)
    if not (in_front and ii >= 0 and ii < H and jj >= 0 and jj < W and bo >= 0 and bo <= T(vx.NW * 32 - 1)):
        return q
    k = np.int64(bo)
    base = q.b * H * W * vx.NW + (np.int64(ii) * W + np.int64(jj)) * vx.ps
    if (np.int64(vx.tabf[base + (k >> 5) * vx.ws]) >> (k & 31)) & 1 == 0:
        return q
    eps = q.eps * T(LIFT_PULLBACK)
    return _Setup(q.b, q.fx, q.fy, q.cx, q.cy, q.nb, q.bs, q.x0 + eps * q.n0, q.x1 + eps * q.n1, q.x2 + eps * q.n2,
                  q.n0, q.n1, q.n2, q.t0, q.t1, q.t2, q.c0, q.c1, q.c2, q.rank, q.jrank, q.x0, q.x1, q.x2, eps)


@njit(**_HELPER)
def _direction(dtab, q, m):
    """Ray m of pixel setup ``q`` (methods.screen.cosine_directions):
    (r cos phi) t + (r sin phi) c + sqrt(1 - r^2) n, the disk read from ``dtab``."""
    rc = dtab[q.rank, m, 0]
    rs = dtab[q.rank, m, 1]
    sz = dtab[q.rank, m, 2]
    return rc * q.t0 + rs * q.c0 + sz * q.n0, rc * q.t1 + rs * q.c1 + sz * q.n1, rc * q.t2 + rs * q.c2 + sz * q.n2


@njit(**_HELPER)
def _hit_words_strided(tabf, base, ws, lo, hi):
    """Whether any bin lo..hi is set in the pixel whose word w is
    tabf[base + w * ws] (flat voxels in either layout)."""
    w0 = lo >> 5
    w1 = hi >> 5
    for w in range(w0, w1 + 1):
        a_bit = lo - (w << 5) if w == w0 else 0
        b_bit = hi - (w << 5) + 1 if w == w1 else 32
        mask = ((np.int64(1) << b_bit) - 1) - ((np.int64(1) << a_bit) - 1)
        if np.int64(tabf[base + w * ws]) & mask:
            return True
    return False


# --------------------------------------------------------------------------
# pass 1: the radicand of the slope term, for torch.sqrt_
# --------------------------------------------------------------------------

@njit(**_KERNEL)
def _slope_radicand_rows(r0, rstep, px, out):
    """out[p] = clamp(1 - n_z^2, min=0) for the foreground pixels of rows
    r0, r0 + rstep, ... (rows of all images, b * H + i; px: the :data:`_Pixels`)."""
    T = out.dtype.type
    W = px.W
    for r in range(r0, out.shape[0] // W, rstep):
        for p in range(r * W, r * W + W):
            zz = depth_at(px.z, p, out)
            if zz > T(0):
                n2 = frame_at(p, zz, px.H, W, px.nrm, px.cam).n2
                out[p] = clamp_min(T(1) - n2 * n2, T(0))


# --------------------------------------------------------------------------
# pass 2: the step march
# --------------------------------------------------------------------------

@njit(**_HELPER)
def _pixel_codes(zz, dtab, q, tsr, tsp, first, H, W, bins, dscr, code):
    """All M x S steps of one pixel (depth ``zz``, :data:`_Setup` ``q``) into
    ``code`` (see _march_steps_rows): the ray directions into dscr (3, M * S),
    then one branch-free loop over u = m * S + s."""
    T = dscr.dtype.type
    M = dtab.shape[1]
    S = tsr.shape[0] // M
    lo_max = T(bins - 1)
    D0 = dscr[0]
    D1 = dscr[1]
    D2 = dscr[2]
    for m in range(M):
        d0, d1, d2 = _direction(dtab, q, m)
        for st in range(S):
            D0[m * S + st] = d0
            D1[m * S + st] = d1
            D2[m * S + st] = d2
    for u in range(M * S):  # branch-free: vectorised
        ts = tsr[u]
        d2 = D2[u]
        q0 = q.o0 + ts * D0[u]
        q1 = q.o1 + ts * D1[u]
        qz = -(q.o2 + ts * d2)
        pz = -(q.o2 + tsp[u] * d2)  # the previous step's qz, recomputed from its ts: same bits
        prev_z = -q.o2 if first[u] else pz
        in_front = qz > T(IN_FRONT) * zz  # relative to the pixel's depth, as geometry.project
        qz_safe = qz if in_front else T(1)
        jj = np.floor(q.fx * q0 / qz_safe + q.cx)
        ii = np.floor(q.cy - q.fy * q1 / qz_safe)
        bq = np.floor((qz - q.nb) / q.bs)
        bh = np.floor((T(0.5) * (prev_z + qz) - q.nb) / q.bs)
        lo = minimum(bh, bq)
        hi = maximum(bh, bq)
        lo = clamp_min(maximum(lo, hi - T(STEP_SPAN - 1)), T(0))
        ok = in_front & (ii >= 0) & (ii < H) & (jj >= 0) & (jj < W) & (hi >= 0) & (lo <= lo_max)
        lo_i = np.int64(lo if ok else T(0))
        hi_i = np.int64(clamp_max(hi, lo_max) if ok else T(0))
        pix = np.int64(ii if ok else T(0)) * W + np.int64(jj if ok else T(0))
        code[u] = ((pix << 32) | (lo_i << 6) | (hi_i - lo_i)) if ok else np.int64(-1)


@njit(**_KERNEL)
def _march_steps_rows(r0, rstep, px, vx, tsflat, tspflat, first, out):
    """The step march over rows r0, r0 + rstep, ...: out[p] (holding the
    pixel's slope root from pass 1) becomes its visible fraction.

    ~96 % of steps run anyway (few rays hit, on the demo scene), so all
    M x S steps of a pixel are first computed in one branch-free loop that
    LLVM vectorises (4-wide SIMD divisions), into scratch: one int64 code
    per step; then a scalar scan per ray tests the columns up to its first hit.

    Every value is the oracle's expression: selects replace the branches
    (qz_safe; the first step's previous depth -o2; the previous step's qz is
    recomputed from its ts, same bits), and a float is selected to 0 before
    its int conversion where the step is not inside. Code: -1 = not inside,
    else pix << 32 | lo << 6 | (hi - lo) (hi - lo <= 63; pix = ii * W + jj).

    px: the :data:`_Pixels`; vx: the :data:`_Voxels`, pixel-major (ps = NW,
    ws = 1) or the (B, NW, H, W) planes (ps = 1, ws = H * W).
    tsflat, tspflat: (16, M * S) ts and the previous step's ts per jitter rank;
    first: (M * S,) step index 0."""
    T = out.dtype.type
    W = px.W
    M = px.dtab.shape[1]
    S = tsflat.shape[1] // M
    dscr = np.empty((3, M * S), out.dtype)
    code = np.empty(M * S, np.int64)
    for r in range(r0, out.shape[0] // W, rstep):
        for p in range(r * W, r * W + W):
            zz = depth_at(px.z, p, out)
            if not zz > T(0):
                continue
            q = _pull_back(_pixel_setup(p, zz, px, out[p], S), zz, px.H, W, vx, out)
            _pixel_codes(zz, px.dtab, q, tsflat[q.jrank], tspflat[q.jrank], first, px.H, W, vx.NW * 32, dscr, code)
            img0 = q.b * px.H * W * vx.NW
            visible = 0
            for m in range(M):
                hit = False
                for st in range(S):
                    c = code[m * S + st]
                    if c >= 0:
                        lo_i = (c >> 6) & 0x3FFFFFF
                        if _hit_words_strided(vx.tabf, img0 + (c >> 32) * vx.ps, vx.ws, lo_i, lo_i + (c & 63)):
                            hit = True
                            break  # the first hit ends the ray
                if not hit:
                    visible += 1
            out[p] = T(visible) / T(M)


# --------------------------------------------------------------------------
# pass 2, exact traversal: each ray walks the pixel columns it crosses
# --------------------------------------------------------------------------

@njit(**_HELPER)
def _sign(v):  # torch.sign as an int (0 for +-0)
    return 1 if v > 0 else (-1 if v < 0 else 0)


@njit(**_HELPER)
def _cross_u(U, su, fx, cx, z0, o0, wx, wz):
    """The t where a ray crosses the vertical line u = U moving as su says
    (inf: never): fx x(t) = (U - cx) z(t), as the oracles' t_u."""
    T = type(fx)
    slope = fx * wx + (U - cx) * wz
    return ((U - cx) * z0 - fx * o0) / slope if su * slope > T(0) else T(np.inf)


@njit(**_HELPER)
def _cross_v(V, sv, fy, cy, z0, o1, wy, wz):
    """The t where a ray crosses the horizontal line v = V, as the oracles' t_v."""
    T = type(fy)
    slope = fy * wy + (cy - V) * wz
    return ((cy - V) * z0 - fy * o1) / slope if sv * slope < T(0) else T(np.inf)


@njit(**_HELPER)
def _dda_exit(j, su, fx, cx, z0, o0, wx, wz):
    """The t where a ray in column j leaves it through its next boundary in u
    (inf: never), as march_voxels_dda_torch's t_u."""
    T = type(fx)
    return _cross_u(T(j + 1) if su > 0 else T(j), su, fx, cx, z0, o0, wx, wz)


@njit(**_HELPER)
def _dda_exit_v(i, sv, fy, cy, z0, o1, wy, wz):
    """The t where a ray in row i leaves it through its next boundary in v
    (inf: never), as march_voxels_dda_torch's t_v."""
    T = type(fy)
    return _cross_v(T(i + 1) if sv > 0 else T(i), sv, fy, cy, z0, o1, wy, wz)


#: Where an exact traversal's ray starts (methods.screen.column_rays): its
#: depth z0, where it stops (t_end: R, or in front of the camera), the
#: origin's column j and row i, and its directions su, sv on screen.
_RayStart = namedtuple("_RayStart", "live z0 te j i su sv")


@njit(**_HELPER)
def _ray_start(q, radius, zmin, wx, wy, wz):
    """The :data:`_RayStart` of the ray (wx, wy, wz) of pixel setup ``q``
    (live False: it starts behind the camera and sees nothing; the rest 0)."""
    T = type(q.fx)
    o0 = q.o0
    o1 = q.o1
    z0 = -q.o2
    if not z0 > zmin:  # starts behind the camera
        return _RayStart(False, z0, radius, np.int64(0), np.int64(0), 0, 0)
    te = radius
    if wz > T(0):
        te = clamp_max((z0 - zmin) / wz, radius)
    j = np.int64(np.floor(q.fx * o0 / z0 + q.cx))
    i = np.int64(np.floor(q.cy - q.fy * o1 / z0))
    su = _sign(wx * z0 + o0 * wz)
    sv = -_sign(wy * z0 + o1 * wz)
    return _RayStart(True, z0, te, j, i, su, sv)


@njit(**_CALLEE)
def _dda_blocked(vx, q, H, W, radius, zmin, wx, wy, wz):
    """One ray of march_voxels_dda_torch: whether it meets a set bin in the
    depth interval it spans in a column it crosses, up to distance R (vx:
    the :data:`_Voxels`; q: the pixel's :data:`_Setup`). The same values in the same order; what the oracle
    recomputes per column is carried here where its inputs did not change
    (the exit time through a boundary not crossed, the entry bin = the last
    column's exit bin)."""
    T = type(q.fx)
    st = _ray_start(q, radius, zmin, wx, wy, wz)
    if not st.live:  # starts behind the camera
        return False
    img0 = q.b * H * W * vx.NW  # the image's first word
    j = st.j
    i = st.i
    bins = vx.NW * 32
    t = T(0)
    lo_max = T(bins - 1)
    t_u = _dda_exit(j, st.su, q.fx, q.cx, st.z0, q.o0, wx, wz)
    t_v = _dda_exit_v(i, st.sv, q.fy, q.cy, st.z0, q.o1, wy, wz)
    b_in = np.floor((st.z0 - t * wz - q.nb) / q.bs)
    for _ in range(H + W + 8):
        t_out = maximum(minimum(minimum(t_u, t_v), st.te), t)
        b_out = np.floor((st.z0 - t_out * wz - q.nb) / q.bs)
        lo = minimum(b_in, b_out)
        hi = maximum(b_in, b_out)
        if i >= 0 and i < H and j >= 0 and j < W and hi >= T(0) and lo <= lo_max:
            if _hit_words_strided(vx.tabf, img0 + (i * W + j) * vx.ps, vx.ws, np.int64(clamp_min(lo, T(0))),
                                  np.int64(clamp_max(hi, lo_max))):
                return True
        step_u = t_u <= t_v
        step_v = t_v <= t_u
        if step_u:
            j += st.su
            t_u = _dda_exit(j, st.su, q.fx, q.cx, st.z0, q.o0, wx, wz)
        if step_v:
            i += st.sv
            t_v = _dda_exit_v(i, st.sv, q.fy, q.cy, st.z0, q.o1, wy, wz)
        if not t_out < st.te or (j < 0 and st.su <= 0) or (j >= W and st.su >= 0) or (i < 0 and st.sv <= 0) or \
                (i >= H and st.sv >= 0):
            return False
        t = t_out
        b_in = b_out
    return False


# --------------------------------------------------------------------------
# pass 2, pyramid traversal: the DDA's walk, a whole empty coarse cell at a time
# --------------------------------------------------------------------------

@njit(**_HELPER)
def _past(origin_past, crossed, sign):
    """methods.pyramid._past: whether the ray is past a mid line at t on one axis."""
    if sign > 0:
        return origin_past or crossed
    if sign < 0:
        return origin_past and not crossed
    return origin_past


@njit(**_CALLEE)
def _pyramid_blocked(pyr, q, H, W, radius, zmin, wx, wy, wz):
    """One ray of methods.pyramid.pyramid_rays: whether it meets a set bin
    (the DDA's hit), walking the flat pyramid ``table`` (rows of NW words,
    level l's first row at offsets[l]; dims[l] = (ceil(H / 2^l), ceil(W / 2^l))).
    The oracle's values in its order; what it recomputes is carried where
    the inputs are the same: the entry bin (after an empty cell it is the
    last exit bin, after a descent t has not moved) and, after a descent,
    the child's exits: each is through the parent's line or the mid line
    (the same U in float: integers times powers of two), already computed.
    pyr: the :data:`_Pyramid`; q: the pixel's :data:`_Setup`."""
    T = type(q.fx)
    st = _ray_start(q, radius, zmin, wx, wy, wz)
    if not st.live:  # starts behind the camera
        return False
    dims = pyr.dims
    bins = pyr.NW * 32
    lo_max = T(bins - 1)
    t = T(0)
    j = st.j
    i = st.i
    lv = 0
    was_empty = False
    exits_known = False
    t_u = t_v = T(np.inf)
    b_in = np.floor((st.z0 - t * wz - q.nb) / q.bs)
    for _ in range((H + W + 8) * (2 * pyr.L + 1)):  # the oracle's bound on tests
        if was_empty and lv < pyr.L:  # one level up: the parent of the cell entered
            j >>= 1  # floor(j / 2), negative j included
            i >>= 1
            lv += 1
        cell = T(np.int64(1) << lv)  # the cell's size in pixels: an exact power of two
        Hl = dims[lv, 0]
        Wl = dims[lv, 1]
        if not exits_known:
            t_u = _cross_u(T(j + 1) * cell if st.su > 0 else T(j) * cell, st.su, q.fx, q.cx, st.z0, q.o0, wx, wz)
            t_v = _cross_v(T(i + 1) * cell if st.sv > 0 else T(i) * cell, st.sv, q.fy, q.cy, st.z0, q.o1, wy, wz)
        exits_known = False
        t_out = maximum(minimum(minimum(t_u, t_v), st.te), t)
        b_out = np.floor((st.z0 - t_out * wz - q.nb) / q.bs)
        lo = minimum(b_in, b_out)
        hi = maximum(b_in, b_out)
        occupied = False
        if i >= 0 and i < Hl and j >= 0 and j < Wl and hi >= T(0) and lo <= lo_max:
            row = pyr.offsets[lv] + (q.b * Hl + i) * Wl + j
            occupied = _hit_words_strided(pyr.table, row * pyr.NW, 1, np.int64(clamp_min(lo, T(0))),
                                          np.int64(clamp_max(hi, lo_max)))
        if occupied:
            if lv == 0:
                return True
            # into the half-by-half child the ray is in at t, without moving
            mid = cell / T(2)
            Um = T(j) * cell + mid
            Vm = T(i) * cell + mid
            t_um = _cross_u(Um, st.su, q.fx, q.cx, st.z0, q.o0, wx, wz)
            t_vm = _cross_v(Vm, st.sv, q.fy, q.cy, st.z0, q.o1, wy, wz)
            right = _past(T(st.j) >= Um, t_um <= t, st.su)
            below = _past(T(st.i) >= Vm, t_vm <= t, st.sv)
            # the child's next line: the mid line if it is on the near half, else the parent's (st.su = 0: inf)
            if right != (st.su > 0):
                t_u = t_um
            if below != (st.sv > 0):
                t_v = t_vm
            j = 2 * j + (1 if right else 0)
            i = 2 * i + (1 if below else 0)
            lv -= 1
            was_empty = False
            exits_known = True
            continue
        # empty: the DDA's step into the next cell of this level, and its stop rules there
        if t_u <= t_v:
            j += st.su
        if t_v <= t_u:
            i += st.sv
        if not t_out < st.te or (j < 0 and st.su <= 0) or (j >= Wl and st.su >= 0) or (i < 0 and st.sv <= 0) or \
                (i >= Hl and st.sv >= 0):
            return False
        t = t_out
        b_in = b_out
        was_empty = True
    return False


# --------------------------------------------------------------------------
# pass 2 of both exact traversals: one row kernel, one compiled version per walk
# --------------------------------------------------------------------------

def _ray_blocked(grid, q, H, W, radius, zmin, wx, wy, wz):
    """Whether ray (wx, wy, wz) of pixel setup ``q`` meets a set bin:
    :func:`_pyramid_blocked` where ``grid`` is a :data:`_Pyramid`, else
    :func:`_dda_blocked` (``grid`` the :data:`_Voxels`). Chosen when numba
    types the call, so each traversal's row kernel compiles its walk alone."""
    raise NotImplementedError("numba only")


@overload(_ray_blocked, jit_options=dict(error_model="numpy"))
def _ray_blocked_typed(grid, q, H, W, radius, zmin, wx, wy, wz):
    if isinstance(grid, types.NamedTuple) and grid.instance_class is _Pyramid:
        return lambda grid, q, H, W, radius, zmin, wx, wy, wz: _pyramid_blocked(grid, q, H, W, radius, zmin, wx, wy,
                                                                                wz)
    return lambda grid, q, H, W, radius, zmin, wx, wy, wz: _dda_blocked(grid, q, H, W, radius, zmin, wx, wy, wz)


@njit(**_KERNEL)
def _march_exact_rows(r0, rstep, px, grid, vx0, out):
    """An exact traversal over rows r0, r0 + rstep, ... (out and px as
    _march_steps_rows'): the DDA through the voxels where ``grid`` is the
    :data:`_Voxels`, the pyramid walk where it is the :data:`_Pyramid`; vx0: the
    :data:`_Voxels` of level 0, where the lift's origin is tested (_pull_back)."""
    T = out.dtype.type
    W = px.W
    M = px.dtab.shape[1]
    for r in range(r0, out.shape[0] // W, rstep):
        for p in range(r * W, r * W + W):
            zz = depth_at(px.z, p, out)
            if not zz > T(0):
                continue
            q = _pull_back(_pixel_setup(p, zz, px, out[p], 0), zz, px.H, W, vx0, out)
            zmin = T(IN_FRONT) * zz
            visible = 0
            for m in range(M):
                wx, wy, wz = _direction(px.dtab, q, m)
                if not _ray_blocked(grid, q, px.H, W, px.radius, zmin, wx, wy, wz):
                    visible += 1
            out[p] = T(visible) / T(M)


# --------------------------------------------------------------------------
# pass setup and the public entry
# --------------------------------------------------------------------------

def as_read(t: torch.Tensor, name: str) -> np.ndarray:
    """A C-contiguous float32 or float64 numpy view of CPU tensor ``t``, as
    the kernels read it: no copy when it is contiguous; float16 and bfloat16
    are widened to float32 (exactly, so widening further in the kernel gives
    the oracle's float64 values)."""
    if not t.is_floating_point():
        raise TypeError(f"`{name}` must be a floating-point tensor, got {t.dtype}")
    t = t.detach()
    if t.dtype not in (torch.float32, torch.float64):
        t = t.to(torch.float32)
    return t.contiguous().numpy()


def row_jobs(rows: int, threads: int) -> list[tuple[int, int]]:
    """(first row, row step) of each job: interleaved row sets, one job on
    one thread, else :data:`_JOBS_PER_THREAD` per thread."""
    n = 1 if threads < 2 else max(1, min(rows, _JOBS_PER_THREAD * threads))
    return [(c, n) for c in range(n)]


def oriented_ao_numba(voxels, near, far, depth, normals, K, radius, directions, steps, dtype=torch.float64,
                      traversal: str = "steps", pyramid=None) -> torch.Tensor:
    """Same contract as :func:`vsao_torch.methods.vsao.march_voxels_torch`:
    accessibility of every foreground pixel, (B, 1, H, W) of ``dtype``
    (float64 or float32), NaN on background. CPU tensors in, CPU tensor out.
    Threads: ``torch.set_num_threads`` (see :mod:`vsao_torch.kernels.threads`).

    Args:
        voxels: (B, NW, H, W) int32 packed voxels; near, far: (B,) their range.
        depth: (B, 1, H, W); normals: (B, 3, H, W), each float32 or float64
            (read as they are), float16 or bfloat16 (widened to float32 first);
            K: (B, 3, 3) (or (3, 3)).
        radius: float; directions, steps: ints.
        dtype: compute dtype, torch.float64 (bitwise the oracle) or float32.
        traversal: "steps" (the step march), "dda" (the exact column
            traversal, ``steps`` unused; bitwise march_voxels_dda_torch) or
            "pyramid" (the same hits through the column pyramid; bitwise
            march_voxels_pyramid_torch).
        pyramid: "pyramid" only: ``(table, offsets)`` of
            :func:`vsao_torch.voxel.pyramid.flatten_pyramid` over these voxels'
            levels 0 .. L (the caller builds them: the voxel stage owns them).
    """
    if dtype not in (torch.float64, torch.float32):
        raise TypeError(f"`dtype` must be torch.float64 or torch.float32, got {dtype}")
    if traversal not in ("steps", "dda", "pyramid"):
        raise ValueError(f"`traversal` must be 'steps', 'dda' or 'pyramid', got {traversal!r}")
    B, NW, H, W = voxels.shape
    bins = NW * 32
    npdt = np.float64 if dtype == torch.float64 else np.float32
    z = as_read(depth, "depth").reshape(-1)
    nrm = as_read(normals, "normals")
    tabf = voxels.detach().contiguous().numpy().reshape(-1)  # the (B, NW, H, W) planes: ps = 1, ws = H * W
    if K.dim() == 2:
        K = K.expand(B, 3, 3)
    Kd = K.detach().double()
    cam = torch.stack([Kd[:, 0, 0], Kd[:, 1, 1], Kd[:, 0, 2], Kd[:, 1, 2]], 1).to(dtype).contiguous().numpy()
    # As the oracle: near[b_img] and ((far - near) / bins)[b_img] in their own dtype, then promoted.
    near_t = torch.as_tensor(near)
    far_t = torch.as_tensor(far)
    near_b = near_t.reshape(-1).expand(B).to(dtype).contiguous().numpy()
    bin_size = ((far_t - near_t) / bins).reshape(-1).expand(B).to(dtype).contiguous().numpy()
    dtab = direction_table(directions, dtype).numpy()
    out_t = torch.full((B * H * W,), math.nan, dtype=dtype)
    out = out_t.numpy()
    if out.size == 0:
        return out_t.view(B, 1, H, W)
    threads = num_threads()
    pool = thread_pool(threads)
    jobs = row_jobs(B * H, threads)
    px = _Pixels(H, W, z, nrm, cam, near_b, bin_size, npdt(radius), dtab, BAYER4_TABLE)
    # pass 1 + torch.sqrt_: the slope term's root exactly as the oracle takes it, in out
    run_jobs(pool, _slope_radicand_rows, [(r0, rs, px, out) for r0, rs in jobs])
    out_t.sqrt_()
    vx = _Voxels(NW, tabf, 1, H * W)
    if traversal == "dda":
        run_jobs(pool, _march_exact_rows, [(r0, rs, px, vx, vx, out) for r0, rs in jobs])
    elif traversal == "pyramid":
        if pyramid is None:
            raise ValueError("traversal 'pyramid' needs `pyramid`: (table, offsets) of voxel.pyramid.flatten_pyramid")
        table, offsets = pyramid  # pixel-major rows, levels 0 .. L
        L = offsets.numel() - 2
        dims = np.array([[-(-H // 2 ** lv), -(-W // 2 ** lv)] for lv in range(L + 1)], dtype=np.int64)
        pyr = _Pyramid(table.numpy(), offsets.numpy(), dims, NW, L)
        run_jobs(pool, _march_exact_rows, [(r0, rs, px, pyr, _Voxels(NW, pyr.table, NW, 1), out) for r0, rs in jobs])
    else:
        tstab = step_table(steps, float(radius), dtype).numpy()
        M, S = directions, steps
        tsflat = np.tile(tstab, (1, M))  # (16, M * S): u = m * S + s
        tsprev = np.zeros_like(tstab)
        tsprev[:, 1:] = tstab[:, :-1]
        tspflat = np.tile(tsprev, (1, M))
        first = np.tile(np.arange(S) == 0, M)
        run_jobs(pool, _march_steps_rows, [(r0, rs, px, vx, tsflat, tspflat, first, out) for r0, rs in jobs])
    return out_t.view(B, 1, H, W)
