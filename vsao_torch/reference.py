"""Ray-traced reference AO with Embree (``embreex``), per the conventions:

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
"""
from __future__ import annotations

import math
from dataclasses import dataclass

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


def primary_hits(scene: EmbreeScene, camera: Camera):
    """Trace one ray per pixel centre. Returns (depth (H, W), points (H, W, 3)
    world, normals (H, W, 3) world, unit, facing the camera; NaN where missed)."""
    o, d_world = world_rays(camera)  # the hit's t is its view depth
    origins = np.broadcast_to(o, d_world.shape)
    t, ng = scene.intersect(origins, d_world)
    hit = np.isfinite(t)
    ng = ng / np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-30)
    ng = np.where((np.sum(ng * d_world, axis=1) > 0)[:, None], -ng, ng)
    pts = o + t[:, None] * d_world
    pts[~hit] = np.nan
    ng[~hit] = np.nan
    H, W = camera.height, camera.width
    return np.where(hit, t, 0.0).reshape(H, W), pts.reshape(H, W, 3), ng.reshape(H, W, 3)


def _check_args(radius, spp, replicates):
    check_radius(radius, "reference_ao")
    check_count(spp, "spp")
    if replicates is not None and (not isinstance(replicates, int) or replicates < 1 or spp % replicates):
        raise ValueError(f"`replicates` must be a positive divisor of spp={spp}, got {replicates!r}")


def reference_ao(mesh, camera, radius: float, spp: int = 256, seed: int = 0, *, replicates: int | None = None,
                 eps: float | None = None, rays_per_chunk: int = 1 << 21, progress=None) -> ReferenceAO:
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
        rays_per_chunk: memory bound; rays traced per Embree call.
        progress: optional callable ``progress(done_pixels, total_pixels)``.

    Returns:
        :class:`ReferenceAO` with ``ao``, ``stderr`` and ``depth``, each (B, 1, H, W).
    """
    _check_args(radius, spp, replicates)
    if replicates is None:
        replicates = 4 if spp % 4 == 0 and spp >= 16 else 1
    scene = EmbreeScene.of(mesh)
    cams = [camera] if isinstance(camera, Camera) else list(camera)
    eps = 1e-5 * scene.scale if eps is None else eps
    n_rep = spp // replicates
    rng = np.random.default_rng(seed)
    # One scrambled Sobol set per replicate, shared by all pixels and shifted per pixel.
    sets = [torch.quasirandom.SobolEngine(2, scramble=True, seed=int(rng.integers(2**31))).draw(n_rep)
            .double().numpy() for _ in range(replicates)]
    aos, errs, depths = [], [], []
    total = sum(c.width * c.height for c in cams)
    done = 0
    for cam in cams:
        depth, pts, nrm = primary_hits(scene, cam)
        H, W = depth.shape
        fg = np.flatnonzero(depth.reshape(-1) > 0)
        p_fg, n_fg = pts.reshape(-1, 3)[fg], nrm.reshape(-1, 3)[fg]
        shifts = rng.random((len(fg), replicates, 2))
        rep_means = np.zeros((len(fg), replicates))
        step = max(1, rays_per_chunk // spp)
        for a in range(0, len(fg), step):
            b = min(a + step, len(fg))
            t, bt = (x.numpy() for x in tangent_frames(torch.from_numpy(n_fg[a:b])))
            org = p_fg[a:b] + eps * n_fg[a:b]
            for r in range(replicates):
                u = (sets[r][None] + shifts[a:b, r][:, None]) % 1.0  # (n, n_rep, 2)
                rad, phi = np.sqrt(u[..., 0]), 2 * np.pi * u[..., 1]
                lx, ly, lz = rad * np.cos(phi), rad * np.sin(phi), np.sqrt(np.clip(1 - u[..., 0], 0, 1))
                dirs = (lx[..., None] * t[:, None] + ly[..., None] * bt[:, None] + lz[..., None] * n_fg[a:b, None])
                o = np.broadcast_to(org[:, None], dirs.shape).reshape(-1, 3)
                occ = (scene.occluded(o, dirs.reshape(-1, 3), np.full(o.shape[0], radius)) if radius > 0
                       else np.zeros(o.shape[0], bool))  # nothing lies within distance 0
                rep_means[a:b, r] = 1 - occ.reshape(b - a, n_rep).mean(1)
            if progress is not None:
                progress(done + b, total)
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

    def stack(x):
        return torch.from_numpy(np.stack(x)).float()[:, None]

    return ReferenceAO(stack(aos), stack(errs), stack(depths))
