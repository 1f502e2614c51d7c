"""vsao_torch: voxel-space ambient occlusion in PyTorch.

Data flow, one stage a module or folder, each usable alone:

    render (G-buffers) -> voxel (grid, packed bitmask voxels, mesh layers)
    -> methods (VSAO presets; SSAO, HBAO, GTAO, VBAO; the registry)
    -> reference (Embree ray tracing), metrics (SSIM, MAE) -> bench, cli

``camera``, ``checks``, ``geometry``, ``io`` and ``embree`` are shared by the
stages; ``testing`` holds the slow oracles the fast paths are tested against.
The names below are the public API.

Threads: torch's OpenMP threads and numba's kernel threads take turns on
the same cores, and OpenMP's default is to spin-wait after each parallel
region, which starves the other pool (2 cores: the range fit 17 -> 168 ms
after a numba kernel). Imported before torch, this package sets
``OMP_WAIT_POLICY=PASSIVE`` unless the environment already sets it; imported
after torch it cannot (OpenMP reads it once, at load): set it yourself.
"""
import os as _os
import sys as _sys

if "torch" not in _sys.modules:
    _os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
from .camera import Camera, load_camera, look_at, pixel_rays, save_camera
from .geometry import normals_from_depth
from .methods import (GTAO, HBAO, METHODS, PEERS, PRESETS, SSAO, VBAO, VoxelAO, box_counts, gtao, hbao,
                      mesh_voxel_ao, ssao, vbao, voxel_ao)
from .metrics import contact_mae, mae, score, ssim
from .reference import ReferenceAO, reference_ao
from .render import GBuffer, render_gbuffer
from .scenes import as_mesh, demo_scene, scene_suite
from .voxel import depth_bins, fit_voxel_range, popcount, unpack_voxels, voxelize_depth, voxelize_mesh

__version__ = "0.1.0"

__all__ = [
    "voxel_ao", "mesh_voxel_ao", "VoxelAO", "PRESETS", "box_counts", "fit_voxel_range",
    "ssao", "hbao", "gtao", "vbao", "SSAO", "HBAO", "GTAO", "VBAO", "PEERS", "METHODS",
    "voxelize_depth", "voxelize_mesh", "depth_bins", "unpack_voxels", "popcount",
    "render_gbuffer", "normals_from_depth", "GBuffer",
    "reference_ao", "ReferenceAO",
    "ssim", "mae", "contact_mae", "score",
    "Camera", "load_camera", "save_camera", "look_at", "pixel_rays",
    "as_mesh", "demo_scene", "scene_suite",
]
