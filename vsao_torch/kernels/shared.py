"""What the numba and the Triton kernels share, importing neither (so that
a Triton module never loads numba, nor a numba module triton): the march's
direction and step tables, built with torch's own CPU ops (bitwise the
values the oracles compute; the kernels read them per Bayer rank), and the
mesh voxelizers' prepared mesh."""
from __future__ import annotations

import math

import numpy as np
import torch

from ..constants import GOLDEN_ANGLE
from ..scenes import as_mesh

__all__ = ["direction_table", "step_table", "slice_table", "radius_table", "length_table", "per_pixel", "PreparedMesh",
           "prepare_mesh"]


def per_pixel(thickness, B: int, H: int, W: int) -> torch.Tensor:
    """A pack's thickness in bins as a (B, H, W) int64 view: an int or a one-element tensor (every
    pixel), (B,) values (one per image, broadcast with stride 0: no copy) or (B, 1, H, W) (one per pixel)."""
    t = torch.as_tensor(thickness, dtype=torch.int64)
    if t.dim() == 4:
        return t[:, 0].expand(B, H, W)
    return t.reshape(-1).expand(B).view(B, 1, 1).expand(B, H, W)


# --------------------------------------------------------------------------
# the march's tables, built with torch's own ops (bitwise what
# methods.screen.cosine_directions and methods.vsao.march_voxels_torch use)
# --------------------------------------------------------------------------

def direction_table(count: int, dtype=torch.float64) -> torch.Tensor:
    """(16, count, 3): for Bayer rank k and ray m, (r cos phi, r sin phi,
    sqrt(1 - r^2)) with rot = 2 pi (k + 0.5) / 16, as
    :func:`vsao_torch.methods.screen.cosine_directions` computes them."""
    m = torch.arange(count, dtype=dtype)
    r = torch.sqrt((m + 0.5) / count)
    rot = 2 * math.pi * ((torch.arange(16, dtype=dtype) + 0.5) / 16)
    phi = m[None] * GOLDEN_ANGLE + rot[:, None]
    rc = r[None] * torch.cos(phi)
    rs = r[None] * torch.sin(phi)
    sz = torch.sqrt((1 - r * r).clamp(min=0))[None].expand(16, count)
    return torch.stack([rc, rs, sz], -1).contiguous()


def step_table(steps: int, radius: float, dtype=torch.float64) -> torch.Tensor:
    """(16, steps): step distances for jitter rank k, as
    :func:`vsao_torch.methods.vsao.march_voxels_torch`'s ``ts``."""
    jitter = (torch.arange(16, dtype=dtype) + 0.5) / 16
    return (radius * (torch.arange(steps, dtype=dtype)[None] + jitter[:, None]) / steps).contiguous()


# --------------------------------------------------------------------------
# the peers' tables (methods.ssao, hbao, gtao, vbao), per Bayer rank, built
# with the oracles' own torch ops: the per-pixel noise takes 16 values only
# --------------------------------------------------------------------------

def _ranks(dtype):
    """(16,) the per-pixel offset of Bayer rank k, (k + 0.5) / 16 (methods.screen.pixel_noise)."""
    return (torch.arange(16, dtype=dtype) + 0.5) / 16


def slice_table(directions: int, full_circle: bool, dtype=torch.float64) -> torch.Tensor:
    """(16, directions, 2): (cos phi, sin phi) of slice k for rotation rank r, phi =
    2 pi (k + rot) / D (HBAO's directions over the circle) or pi (k + rot) / D
    (methods.slices.over_slices), as the oracles compute phi."""
    rot = _ranks(dtype)
    turn = 2 * math.pi if full_circle else math.pi
    phi = torch.stack([turn * (k + rot) / directions for k in range(directions)], 1)
    return torch.stack([torch.cos(phi), torch.sin(phi)], -1).contiguous()


def radius_table(steps: int, power: int, dtype=torch.float64) -> torch.Tensor:
    """(16, steps): ((s + jitter) / S) ** power for jitter rank k (methods.slices.sample_radii)."""
    s = (torch.arange(steps, dtype=dtype)[None] + _ranks(dtype)[:, None]) / steps
    return (s ** power).contiguous()


def length_table(samples: int, inv_phi: float, dtype=torch.float64) -> torch.Tensor:
    """(16, samples): SSAO's kernel-length variable u = frac(m / phi + jitter) for jitter rank k
    (methods.ssao.ssao_per_pixel)."""
    m = torch.arange(samples, dtype=dtype)
    return torch.frac(m[None] * inv_phi + _ranks(dtype)[:, None]).contiguous()


# --------------------------------------------------------------------------
# the mesh voxelizers' input (meshvox_cpu, meshvox_triton)
# --------------------------------------------------------------------------

class PreparedMesh:
    """Vertices rounded to float32 (as Embree stores them) back in float64,
    int64 faces, and the oracle's ``step`` scale; reusable across calls."""

    def __init__(self, mesh):
        from ..embree import EmbreeScene  # only for the isinstance check
        if isinstance(mesh, EmbreeScene):
            mesh = mesh.mesh
        m = as_mesh(mesh)
        self.vertices = np.ascontiguousarray(np.asarray(m.vertices, np.float32), np.float64)
        faces = np.ascontiguousarray(m.faces, np.int64)
        # A read-only array is another numba type: it would compile the raster again.
        self.faces = faces if faces.flags.writeable else faces.copy()
        self.scale = float(np.linalg.norm(m.extents))  # what EmbreeScene.scale is


def prepare_mesh(mesh) -> PreparedMesh:
    """``mesh`` as a :class:`PreparedMesh` (one already prepared as it is)."""
    return mesh if isinstance(mesh, PreparedMesh) else PreparedMesh(mesh)
