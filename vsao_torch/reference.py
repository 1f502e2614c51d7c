"""Ray-traced reference AO with Embree (``embreex``), per the conventions::

    A_R(x) = (1/pi) * integral over the hemisphere of (1 - V_R(x, w)) (w . n) dw

estimated per pixel from cosine-weighted directions: with pdf ``(w . n) / pi``
the estimator is simply the fraction of rays that escape within ``R``.
Primary rays go through pixel centres; ``n`` is the hit triangle's geometric
normal turned toward the camera; shadow rays start ``eps`` along ``n`` to skip
the surface they leave.

Directions come from randomized quasi-Monte Carlo: ``replicates`` independently
scrambled Sobol sets of ``spp / replicates`` points, each shifted per pixel
(Cranley-Patterson rotation). The spread of the replicate means gives the
standard error; QMC makes the error fall faster than 1/sqrt(spp).

Speed (the output is bit for bit what a plain per-chunk numpy loop gives,
tests/test_reference.py): chunks of pixels are traced on a thread pool
(embreex's ``run`` loops over its rays inside ``with nogil``, and numpy's
ufunc loops release the GIL); directions are built per component in reused
float64 buffers with the last addition written straight into the float32
array Embree reads; ``x % 1.0`` is ``x - floor(x)`` (the same bits for
x >= 0, 20x cheaper); the scrambled Sobol sets are cached per (seed, n).
"""
from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from .camera import Camera, world_rays
from .checks import check_count, check_radius
from .embree import EmbreeScene
from .geometry import tangent_frames

__all__ = ["reference_ao", "primary_hits", "ReferenceAO"]


@dataclass
class ReferenceAO:
    """ao and stderr: (B, 1, H, W) float32 (background: ao 1, stderr 0);
    depth: (B, 1, H, W) primary-hit view depth (0 = background)."""

    ao: torch.Tensor
    stderr: torch.Tensor
    depth: torch.Tensor

    @property
    def mean_stderr(self) -> float:
        fg = self.depth > 0
        return float(self.stderr[fg].mean()) if fg.any() else 0.0


def _check_args(radius, spp, replicates):
    check_radius(radius, "reference_ao")
    check_count(spp, "spp")
    if replicates is not None and (not isinstance(replicates, int) or replicates < 1 or spp % replicates):
        raise ValueError(f"`replicates` must be a positive divisor of spp={spp}, got {replicates!r}")


TWO_PI = 2 * np.pi  # the original writes ``2 * np.pi * u``: this product, then times u
DEFAULT_RAYS_PER_CHUNK = 1 << 16


def _default_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


@lru_cache(maxsize=64)
def _sobol_set(seed: int, n: int) -> np.ndarray:
    """The scrambled Sobol set of ``reference_ao`` as (2, n) contiguous float64 rows."""
    s = torch.quasirandom.SobolEngine(2, scramble=True, seed=seed).draw(n).double().numpy()
    out = np.ascontiguousarray(s.T)
    out.flags.writeable = False
    return out


def _split(n: int, parts: int):
    edges = np.linspace(0, n, parts + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def primary_hits(scene: EmbreeScene, camera: Camera, pool=None, threads: int = 1):
    """Trace one ray per pixel centre (split over ``threads`` of ``pool``). Returns (depth (H, W), points
    (H, W, 3) world, normals (H, W, 3) world, unit, facing the camera; NaN where missed)."""
    o, d_world = world_rays(camera)
    N = d_world.shape[0]
    o32 = np.empty((N, 3), np.float32)
    o32[:] = o
    d32 = d_world.astype(np.float32)
    tfar = np.empty(N, np.float32)
    geom = np.empty(N, np.int32)
    ng32 = np.empty((N, 3), np.float32)

    def work(ab):
        a, b = ab
        r = scene.embree.run(o32[a:b], d32[a:b], output=1)
        tfar[a:b], geom[a:b], ng32[a:b] = r["tfar"], r["geomID"], r["Ng"]

    parts = _split(N, threads if pool is not None else 1)
    if pool is None or len(parts) == 1:
        for ab in parts:
            work(ab)
    else:
        list(pool.map(work, parts))
    t = np.where(geom >= 0, tfar.astype(np.float64), np.inf)
    ng = ng32.astype(np.float64)
    hit = np.isfinite(t)
    ng = ng / np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-30)
    ng = np.where((np.sum(ng * d_world, axis=1) > 0)[:, None], -ng, ng)
    pts = o + t[:, None] * d_world
    pts[~hit] = np.nan
    ng[~hit] = np.nan
    H, W = camera.height, camera.width
    return np.where(hit, t, 0.0).reshape(H, W), pts.reshape(H, W, 3), ng.reshape(H, W, 3)


class _Scratch:
    """Per-thread buffers for one chunk: float64 (n, m) work arrays, the float32
    rays and the float32 tfar array."""

    def __init__(self, n: int, m: int, tfar: np.float32):
        self.n, self.m = n, m
        # u0, u1, the disk radius, cos, and two temporaries
        for name in ("u0", "u1", "rad", "cos", "t1", "t2"):
            setattr(self, name, np.empty((n, m)))
        self.dirs = np.empty((n, m, 3), np.float32)
        self.orgs = np.empty((n, m, 3), np.float32)
        self.tfar = np.full(n * m, tfar, np.float32)


def _trace_chunk(scene, sets, shifts, org32, nrm, rep_means, a, b, scratch: _Scratch):
    n, m = b - a, scratch.m
    U0, U1, R, C = scratch.u0[:n], scratch.u1[:n], scratch.rad[:n], scratch.cos[:n]
    T1, T2 = scratch.t1[:n], scratch.t2[:n]
    D = scratch.dirs[:n]
    O = scratch.orgs[:n]
    O[:] = org32[a:b, None, :]
    O2, D2, tf = O.reshape(-1, 3), D.reshape(-1, 3), scratch.tfar[: n * m]
    nn = nrm[a:b]
    t, bt = tangent_frames(nn)
    for r, S in enumerate(sets):
        # u = (S + shift) % 1.0 with x = S + shift >= 0: x % 1.0 == x - floor(x), bit for bit
        # (both exact; +0.0 on integers); measured <1 ns vs ~21 ns per value for np.remainder.
        np.add(S[0][None, :], shifts[a:b, r, 0][:, None], out=U0)
        np.floor(U0, out=T1)
        U0 -= T1
        np.add(S[1][None, :], shifts[a:b, r, 1][:, None], out=U1)
        np.floor(U1, out=T1)
        U1 -= T1
        np.sqrt(U0, out=R)                  # rad = sqrt(u0)
        np.subtract(1.0, U0, out=U0)        # 1 - u0, in (0, 1]: the clip is a no-op
        np.sqrt(U0, out=U0)                 # lz
        np.multiply(TWO_PI, U1, out=U1)     # phi
        np.cos(U1, out=C)
        np.sin(U1, out=U1)
        np.multiply(R, C, out=C)            # lx
        np.multiply(R, U1, out=U1)          # ly
        for k in range(3):                  # d_k = (lx t_k + ly b_k) + lz n_k, rounded once to float32
            np.multiply(C, t[:, k, None], out=T1)
            np.multiply(U1, bt[:, k, None], out=T2)
            np.add(T1, T2, out=T1)
            np.multiply(U0, nn[:, k, None], out=T2)
            np.add(T1, T2, out=D[..., k])
        occ = scene.embree.run(O2, D2, dists=tf, query="OCCLUDED")  # 0 where occluded, -1 where not
        hits = m + occ.reshape(n, m).sum(1)  # rays that hit: exact integers
        rep_means[a:b, r] = 1 - hits / m    # == 1 - mean of the boolean hits, bit for bit


def reference_ao(mesh, camera, radius: float, spp: int = 256, seed: int = 0, *, replicates: int | None = None,
                      eps: float | None = None, rays_per_chunk: int = DEFAULT_RAYS_PER_CHUNK, threads: int | None = None,
                      progress=None) -> ReferenceAO:
    """Ray-traced ambient occlusion (accessibility) of a mesh seen from camera(s).

    Args:
        mesh: a path, ``trimesh`` mesh or scene, or an :class:`~vsao_torch.embree.EmbreeScene`.
        camera: a :class:`~vsao_torch.camera.Camera` or a list of them (same size).
        radius: occlusion distance R in scene units.
        spp: hemisphere rays per pixel.
        seed: fixes every random number: same seed, same image.
        replicates: independent randomizations for the error estimate
            (default 4 when 4 divides spp and spp >= 16, else 1, which
            reports the binomial error sqrt(A (1 - A) / spp) instead).
        eps: self-hit offset (default 1e-5 of the scene's diagonal).
        rays_per_chunk: hemisphere rays (all replicates) per chunk of pixels;
            only speed depends on it (64k-256k measured best: cache-resident).
        threads: Python threads tracing chunks in parallel (default: the CPUs
            this process may run on); only speed depends on it.
        progress: optional callable ``progress(done_pixels, total_pixels)``.

    Returns:
        :class:`ReferenceAO` with ``ao``, ``stderr`` and ``depth``, each (B, 1, H, W).
    """
    _check_args(radius, spp, replicates)
    if replicates is None:
        replicates = 4 if spp % 4 == 0 and spp >= 16 else 1
    threads = _default_threads() if threads is None else int(threads)
    if threads < 1:
        raise ValueError(f"`threads` must be a positive integer, got {threads!r}")
    scene = EmbreeScene.of(mesh)
    cams = [camera] if isinstance(camera, Camera) else list(camera)
    eps = 1e-5 * scene.scale if eps is None else eps
    n_rep = spp // replicates
    rng = np.random.default_rng(seed)
    sets = [_sobol_set(int(rng.integers(2**31)), n_rep) for _ in range(replicates)]
    tfar32 = np.full(1, radius).astype(np.float32)[0]  # as np.full(n, radius) -> float32 in the original
    step = max(1, rays_per_chunk // spp)
    local = threading.local()

    def scratch():
        s = getattr(local, "s", None)
        if s is None:
            s = local.s = _Scratch(step, n_rep, tfar32)
        return s

    aos, errs, depths = [], [], []
    total = sum(c.width * c.height for c in cams)
    done = 0
    pool = ThreadPoolExecutor(threads) if threads > 1 else None
    try:
        for cam in cams:
            depth, pts, nrm = primary_hits(scene, cam, pool, threads)
            H, W = depth.shape
            fg = np.flatnonzero(depth.reshape(-1) > 0)
            p_fg, n_fg = pts.reshape(-1, 3)[fg], nrm.reshape(-1, 3)[fg]
            shifts = rng.random((len(fg), replicates, 2))
            rep_means = np.zeros((len(fg), replicates))
            if radius > 0:
                org32 = (p_fg + eps * n_fg).astype(np.float32)
                chunks = [(a, min(a + step, len(fg))) for a in range(0, len(fg), step)]

                def work(ab):
                    _trace_chunk(scene, sets, shifts, org32, n_fg, rep_means, *ab, scratch())
                    return ab[1]

                for b in (pool.map(work, chunks) if pool is not None else map(work, chunks)):
                    if progress is not None:
                        progress(done + b, total)
            else:  # nothing lies within distance 0: every ray escapes
                rep_means[:] = 1.0
                if progress is not None:
                    for a in range(0, len(fg), step):
                        progress(done + min(a + step, len(fg)), total)
            ao = np.ones(H * W)
            err = np.zeros(H * W)
            a_fg = rep_means.mean(1)
            ao[fg] = a_fg
            if replicates > 1:
                err[fg] = rep_means.std(1, ddof=1) / math.sqrt(replicates)
            else:
                err[fg] = np.sqrt(a_fg * (1 - a_fg) / spp)
            done += H * W
            if progress is not None:
                progress(done, total)
            aos.append(ao.reshape(H, W))
            errs.append(err.reshape(H, W))
            depths.append(depth)
    finally:
        if pool is not None:
            pool.shutdown(wait=True)

    def stack(x):
        return torch.from_numpy(np.stack(x).astype(np.float32))[:, None]

    return ReferenceAO(stack(aos), stack(errs), stack(depths))
