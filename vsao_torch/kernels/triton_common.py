"""What the Triton kernels (``vsao_torch.kernels.*_triton``) share: the lazy
binding of triton, the correctly rounded division and square root, the tile
prologue, the per-pixel set-up of the oriented marches (pixel frame, lift,
tangent frame, Bayer ranks, ray directions) and the host-side argument checks.

Importing this module (or a kernel module) must not import triton: importing
triton after an OpenGL render in the same process crashes unless
``vsao_torch.render`` preloaded it. So ``tl`` is None until :func:`bind`, and
the functions marked :func:`lazy_jit` stay plain Python functions until then;
a kernel module's ``_kernel()`` (made by :func:`kernel_loader`) calls
``bind(globals())`` on its first launch.

The jitted helpers are called from the kernels as module attributes
(``tc.div(a, b)``, ``from . import triton_common as tc``), never imported by
name: Triton resolves ``tc.div`` when it compiles (or, under
``TRITON_INTERPRET=1``, when it runs), after :func:`bind` has replaced it by
its ``triton.jit`` version, whereas a name imported before the binding would
stay the plain function. The helpers are inlined (Triton's default), so a
kernel compiles to what it did with the lines written out; each helper is the
oracle's operations in the oracle's order.
"""
from __future__ import annotations

import functools
import os
import threading

import torch

from .. import constants as C  # read as module attributes in the jitted code: folded as literals

__all__ = ["lazy_jit", "bind", "kernel_loader", "BAYER4", "div", "sqrt", "tile_pixels", "load_march_params",
           "pixel_frame", "ray_lift", "pulled_back", "tangent_frame", "bayer_rank", "ray_direction", "word_bits", "store_ao",
           "direction_tables", "check_tile", "check_device", "check_march_inputs", "march_params"]

#: 4x4 ordered-dither ranks, row-major, as the oracles' per-pixel rotation and jitter
#: (screen.pixel_noise; defined in vsao_torch.constants).
BAYER4 = C.BAYER4_FLAT

tl = None  # triton.language, bound by bind()
# Functions marked lazy_jit, by module name, until bind() jits them in their module.
_PENDING: dict[str, list] = {}
_BIND_LOCK = threading.Lock()  # two first launches on two threads bind once


def lazy_jit(fn):
    """Mark ``fn`` to be replaced by ``triton.jit(fn)`` in its module when
    :func:`bind` binds that module; until then it is the plain function."""
    _PENDING.setdefault(fn.__module__, []).append(fn)
    return fn


def bind(namespace: dict):
    """Import triton; in this module and in ``namespace`` (a kernel module's
    ``globals()``) set ``tl`` to triton.language and replace the functions
    marked :func:`lazy_jit` by their jitted versions (once per module).

    Returns:
        triton.language.
    """
    import triton
    import triton.language

    with _BIND_LOCK:
        for ns in (globals(), namespace):
            ns["tl"] = triton.language
            for fn in _PENDING.pop(ns["__name__"], ()):
                ns[fn.__name__] = triton.jit(fn)
    return triton.language


def kernel_loader(namespace: dict, *names: str):
    """The ``_kernel()`` of a kernel module: a function that, on its first call, runs
    ``bind(namespace)`` (importing triton) and returns the jitted functions ``names`` of
    ``namespace`` (one, or a tuple of several); later calls return the same."""

    @functools.cache
    def load():
        bind(namespace)
        jitted = tuple(namespace[n] for n in names)
        return jitted if len(jitted) > 1 else jitted[0]

    return load


# --------------------------------------------------------------------------
# jitted helpers
# --------------------------------------------------------------------------

@lazy_jit
def div(a, b):
    """a / b correctly rounded (float32 ``/`` is approximate on CUDA; float64's is IEEE)."""
    if a.dtype == tl.float32:
        r = tl.math.div_rn(a, b)
    else:
        r = a / b
    return r


@lazy_jit
def sqrt(a):
    """sqrt(a) correctly rounded."""
    if a.dtype == tl.float32:
        r = tl.math.sqrt_rn(a)
    else:
        r = tl.sqrt(a)
    return r


@lazy_jit
def tile_pixels(H, W, TILE_H: tl.constexpr, TILE_W: tl.constexpr):
    """The pixels of tile ``program_id(0)`` of an H x W image, tiles row-major, one lane a pixel.

    Returns:
        ``(lane, i, j, in_img, pix)``: lane index, pixel row and column, whether the pixel is in the
        image, its offset ``i * W + j``; each (TILE_H * TILE_W,).
    """
    tiles_w = tl.cdiv(W, TILE_W)
    lane = tl.arange(0, TILE_H * TILE_W)
    i = (tl.program_id(0) // tiles_w) * TILE_H + lane // TILE_W
    j = (tl.program_id(0) % tiles_w) * TILE_W + lane % TILE_W
    in_img = (i < H) & (j < W)
    pix = i * W + j
    return lane, i, j, in_img, pix


@lazy_jit
def load_march_params(par):
    """The first six per-image constants of :func:`march_params` at ``par``.

    Returns:
        ``(fx, fy, cx, cy, near, bin size)``.
    """
    return tl.load(par), tl.load(par + 1), tl.load(par + 2), tl.load(par + 3), tl.load(par + 4), tl.load(par + 5)


@lazy_jit
def pixel_frame(depth_ptr, nrm_ptr, b64, i, j, in_img, pix, HW, fx, fy, cx, cy, DT: tl.constexpr):
    """The foreground test and the pixel frame (screen.pixel_frame) of pixels (i, j) of image ``b64``.

    Returns:
        ``(fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view)``: foreground, depth (1 on background),
        view-space position x and |x|, the unit normal facing the camera (0, 0, 1 on background lanes:
        finite garbage, never stored) and n . v, v = -x / |x|.
    """
    zr = tl.load(depth_ptr + b64 * HW + pix, mask=in_img, other=0)
    fg = in_img & (zr > 0) & (zr < float("inf"))  # finite and positive (NaN compares False)
    zz = tl.where(fg, zr, 1).to(DT)
    x0 = div(j.to(DT) + 0.5 - cx, fx) * zz
    x1 = div(-(i.to(DT) + 0.5 - cy), fy) * zz
    x2 = -zz
    xn = sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    v0 = div(-x0, xn)
    v1 = div(-x1, xn)
    v2 = div(-x2, xn)
    nrm = nrm_ptr + b64 * 3 * HW + pix
    n0 = tl.load(nrm, mask=fg, other=0).to(DT)
    n1 = tl.load(nrm + HW, mask=fg, other=0).to(DT)
    n2 = tl.load(nrm + 2 * HW, mask=fg, other=0).to(DT)
    nl = sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    has_n = nl > C.NORMAL_MIN_LENGTH  # False for a zero or NaN normal: then face the camera
    nd = tl.maximum(nl, C.NORMAL_LENGTH_FLOOR)
    n0 = tl.where(has_n, div(n0, nd), v0)
    n1 = tl.where(has_n, div(n1, nd), v1)
    n2 = tl.where(has_n, div(n2, nd), v2)
    flip = n0 * v0 + n1 * v1 + n2 * v2 < 0
    n0 = tl.where(flip, -n0, n0)
    n1 = tl.where(flip, -n1, n1)
    n2 = tl.where(flip, -n2, n2)
    cos_view = n0 * v0 + n1 * v1 + n2 * v2  # n . r >= 0
    n0 = tl.where(fg, n0, 0)  # background lanes: finite garbage, never stored
    n1 = tl.where(fg, n1, 0)
    n2 = tl.where(fg, n2, 1)
    return fg, zz, x0, x1, x2, xn, n0, n1, n2, cos_view


@lazy_jit
def ray_lift(zz, xn, bs, fx, cos_view, n2):
    """The lift off the surface without the step march's half-step term (methods.screen.ray_lift,
    steps=None): LIFT_BINS bin (n . r) / rz + LIFT_PIXELS (depth / fx) |n_xy| (vsao_torch.constants).

    Returns:
        ``(eps, rz, n_xy)``: the lift, r's z (depth / |x|) and |n_xy|, which the half-step term reuses.
    """
    rz = div(zz, xn)
    n_xy = sqrt(tl.maximum(1 - n2 * n2, 0.0))
    eps = div(C.LIFT_BINS * bs * cos_view, rz) + C.LIFT_PIXELS * div(zz, fx) * n_xy
    return eps, rz, n_xy


@lazy_jit
def pulled_back(eps, fg, zz, x0, x1, x2, n0, n1, n2, fx, fy, cx, cy, nb, bs, in_front_rel, word_ptr, b64, H, W, NW,
                PIXEL_MAJOR: tl.constexpr):
    """``eps`` times LIFT_PULLBACK where the lifted origin lies in a set bin of the column it projects
    into (methods.screen.pull_back_lift: a concave spot). word_ptr: level-0 words, (B, NW, H, W)
    planes, or PIXEL_MAJOR rows of NW words (the flattened pyramid)."""
    oz = -(x2 + eps * n2)
    front = oz > in_front_rel * zz
    oz_safe = tl.where(front, oz, 1)
    jo = tl.floor(div(fx * (x0 + eps * n0), oz_safe) + cx)
    io = tl.floor(cy - div(fy * (x1 + eps * n1), oz_safe))
    bo = tl.floor(div(oz - nb, bs))
    inside = fg & front & (io >= 0) & (io < H) & (jo >= 0) & (jo < W) & (bo >= 0) & (bo <= NW * 32 - 1)
    k = tl.where(inside, bo, 0).to(tl.int32)
    pix = (tl.where(inside, io, 0).to(tl.int32) * W + tl.where(inside, jo, 0).to(tl.int32)).to(tl.int64)
    w = (k >> 5).to(tl.int64)
    if PIXEL_MAJOR:
        addr = (b64 * H * W + pix) * NW + w
    else:
        addr = b64 * NW * H * W + w * H * W + pix
    word = tl.load(word_ptr + addr, mask=inside, other=0)
    return tl.where(inside & (((word >> (k & 31)) & 1) != 0), eps * C.LIFT_PULLBACK, eps)


@lazy_jit
def tangent_frame(n0, n1, n2, DT: tl.constexpr):
    """The tangent t and bitangent c of unit normal n (geometry.tangent_frames, Duff et al. 2017).

    Returns:
        ``(t0, t1, t2, c0, c1, c2)``.
    """
    sg = tl.where(n2 >= 0, 1.0, -1.0).to(DT)
    a = div(tl.full(n2.shape, -1.0, DT), sg + n2)
    bxy = n0 * n1 * a
    t0 = 1 + sg * (n0 * n0) * a
    t1 = sg * bxy
    t2 = -sg * n0
    c0 = bxy
    c1 = sg + (n1 * n1) * a
    c2 = -n1
    return t0, t1, t2, c0, c1, c2


@lazy_jit
def bayer_rank(bayer_ptr, i, j):
    """Rank of pixel (i, j) in the 4x4 ordered dither :data:`BAYER4` at ``bayer_ptr`` (screen.pixel_noise)."""
    return tl.load(bayer_ptr + (i % 4) * 4 + j % 4)


@lazy_jit
def ray_direction(dtab_ptr, rank, M, m, t0, t1, t2, c0, c1, c2, n0, n1, n2):
    """Ray m of M of a pixel of Bayer rank ``rank`` (screen.cosine_directions):
    (r cos phi) t + (r sin phi) c + sqrt(1 - r^2) n, the disk read from dtab (16, M, 3).

    Returns:
        ``(d0, d1, d2)``.
    """
    drow = dtab_ptr + (rank * M + m) * 3
    rc = tl.load(drow)
    rs = tl.load(drow + 1)
    sz = tl.load(drow + 2)
    d0 = rc * t0 + rs * c0 + sz * n0
    d1 = rc * t1 + rs * c1 + sz * n1
    d2 = rc * t2 + rs * c2 + sz * n2
    return d0, d1, d2


@lazy_jit
def word_bits(lo_i, hi_i, w, one):
    """The bits of bins lo_i .. hi_i (int32) that fall in word w, as an int64 mask (bits a .. b - 1 of the
    word; int64, where a shift by 32 is safe); ``one``: int64 ones of the lanes' shape."""
    a_bit = tl.minimum(tl.maximum(lo_i - 32 * w, 0), 31).to(tl.int64)
    b_bit = tl.minimum(tl.maximum(hi_i - 32 * w + 1, 0), 32).to(tl.int64)
    return ((one << b_bit) - 1) - ((one << a_bit) - 1)


@lazy_jit
def store_ao(out_ptr, b64, HW, pix, fg, in_img, visible, M):
    """Store k / M for the k ``visible`` of M rays (NaN on background), in float64 as the oracles:
    equal counts give equal bits."""
    ao = visible.to(tl.float64) / M
    tl.store(out_ptr + b64 * HW + pix, tl.where(fg, ao, float("nan")), mask=in_img)


# --------------------------------------------------------------------------
# host side (no triton)
# --------------------------------------------------------------------------

@functools.lru_cache(maxsize=32)
def direction_tables(directions: int, dtype: torch.dtype, device: str):
    """The march kernels' direction disk (16, M, 3) and Bayer ranks (16,) on ``device``: built on the
    CPU in float64 with torch's ops (bitwise the oracle's values), then rounded to ``dtype``; cached,
    so a repeated call copies nothing to the device."""
    from .shared import direction_table

    dtab = direction_table(directions, torch.float64).to(device=device, dtype=dtype).contiguous()
    return dtab, torch.tensor(BAYER4, dtype=torch.int32, device=device)


# --------------------------------------------------------------------------
# host-side checks (no triton)
# --------------------------------------------------------------------------

def check_tile(tile, name: str = "tile") -> tuple[int, int]:
    """``tile`` as (rows, columns), both powers of two, else a ValueError naming ``name``."""
    th, tw = tile
    if th < 1 or tw < 1 or th & (th - 1) or tw & (tw - 1):
        raise ValueError(f"`{name}` must be two powers of two, got {tile}")
    return th, tw


def check_device(device: torch.device, kernel: str) -> None:
    """A ValueError unless ``device`` is CUDA or the Triton interpreter is on (``TRITON_INTERPRET=1``)."""
    if device.type != "cuda" and os.environ.get("TRITON_INTERPRET") != "1":
        raise ValueError(f"{kernel} needs CUDA tensors (or TRITON_INTERPRET=1 for CPU ones), got {device}")


def check_march_inputs(voxels, depth, normals) -> tuple[int, int, int, int]:
    """The march kernels' inputs: (B, NW, H, W) int32 ``voxels``, (B, 1, H, W) ``depth`` and
    (B, 3, H, W) ``normals``, all on depth's device; a ValueError naming the argument otherwise.

    Returns:
        ``(B, NW, H, W)``.
    """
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
    return B, NW, H, W


def march_params(K, near, far, B: int, NW: int, device, extra, dtype) -> torch.Tensor:
    """The march kernels' per-image constants (B, 6 + len(extra)) in ``dtype``: fx, fy, cx, cy, near,
    bin size, then the numbers ``extra``. As the oracles: near and (far - near) / bins in their own
    dtype (float64), then rounded once to the compute dtype; built on ``device`` (no host copy)."""
    K = K.detach().to(device=device, dtype=torch.float64)
    K = K.expand(B, 3, 3) if K.dim() == 2 else K
    near_t = torch.as_tensor(near, device=device)
    far_t = torch.as_tensor(far, device=device)
    bin_size = ((far_t - near_t) / (NW * 32)).reshape(-1).expand(B).double()
    par = torch.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], near_t.reshape(-1).expand(B).double(),
                       bin_size] + [torch.full((B,), c, dtype=torch.float64, device=device) for c in extra], 1)
    return par.to(dtype).contiguous()
