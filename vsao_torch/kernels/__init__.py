"""Fused kernels for the hot paths of VSAO, each tested against the readable
oracle it replaces (tests/test_kernels.py):

- :func:`march`: the oriented march, per pixel, all rays and steps fused,
  stopping at a ray's first hit (``march_cpu``, numba ``prange``); bitwise
  equal to :func:`vsao_torch.methods.vsao.march_voxels_torch` in float64.
- :func:`voxelize_mesh`: every surface layer of a mesh by rasterizing its
  triangles once per view (Eisemann and Decoret's single pass, crossings
  resolved by the Embree voxelizer's own rules; ``meshvox_cpu``), against
  :func:`vsao_torch.voxel.mesh.voxelize_mesh` (Embree multi-hit).
- :func:`pack_bins`: bin indices into voxel words, no temporaries
  (``pack_cpu``), bitwise :func:`vsao_torch.voxel.pack.pack_bins_torch`.

The backend is chosen once, at import (as trimesh picks Embree for rays):
numba for CPU tensors when numba is importable, else the torch oracles; the
environment variable ``VSAO_KERNELS=torch`` forces the oracles. CUDA
tensors take the torch path. Compiled code is cached on disk by numba
(``cache=True``: beside the package, or under ``~/.cache/numba`` where the
package folder is read-only; ``NUMBA_CACHE_DIR`` moves it).
"""
from __future__ import annotations

import importlib.util
import os

__all__ = ["BACKEND", "available", "march", "voxelize_mesh", "pack_bins"]

#: "numba" or "torch" (the oracles).
BACKEND = "torch" if os.environ.get("VSAO_KERNELS", "").lower() == "torch" or \
    importlib.util.find_spec("numba") is None else "numba"


def available(device) -> bool:
    """Whether a fused kernel serves tensors on ``device``."""
    return BACKEND == "numba" and str(device) == "cpu"


def march(voxels, near, far, depth, normals, K, radius, directions, steps):
    """The oriented march (contract of ``march_voxels_torch``): (B, 1, H, W) float64, NaN on background."""
    from .march_cpu import oriented_ao_numba  # numba loads (and compiles, once) on first use

    return oriented_ao_numba(voxels, near, far, depth, normals, K, radius, directions, steps)


def voxelize_mesh(mesh, cameras, near, far, bins, solid=True, thickness=1):
    """Every surface layer of ``mesh`` seen from ``cameras`` (contract of
    :func:`vsao_torch.voxel.mesh.voxelize_mesh`)."""
    from .meshvox_cpu import voxelize_mesh_raster

    return voxelize_mesh_raster(mesh, cameras, near, far, bins, solid=solid, thickness=thickness)


def pack_bins(k, bins, thickness):
    """Bin indices packed into voxel words (contract of :func:`vsao_torch.voxel.pack.pack_bins`)."""
    from .pack_cpu import pack_bins_numba

    return pack_bins_numba(k, bins, thickness)
