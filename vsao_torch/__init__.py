"""vsao_torch: voxel-space ambient occlusion in PyTorch.

Data flow, one stage a module or folder, each usable alone::

    render (G-buffers) -> voxel (grid, packed bitmask voxels, mesh layers)
    -> methods (VSAO presets; SSAO, HBAO, GTAO, VBAO; the registry)
    -> reference (Embree ray tracing), metrics (SSIM, MAE) -> bench, cli

``camera``, ``checks``, ``geometry``, ``io`` and ``embree`` are shared by the
stages; ``testing`` holds the slow oracles the fast paths are tested against.
The names below are the public API.

Threads: the CPU kernels run on their own pool (``vsao_torch.kernels.threads``)
whose threads sleep between calls, so torch's OpenMP settings are left as
they are (``OMP_WAIT_POLICY=PASSIVE``, which an earlier version set, halved
torch's own speed on 2 cores: HBAO 414 -> 724 ms).
"""
from .camera import Camera, load_camera, look_at, pixel_rays, save_camera
from .dataset import AddAO, BakeSpec, Manifest, WithAO, bake, view_cameras
from .geometry import normals_from_depth
from .io import read_depth, write_ao
from .methods import (DEFAULT_PRESET, GTAO, HBAO, METHODS, PEERS, PRESETS, SSAO, VBAO, OrientedPreset, PosterPreset,
                      VoxelAO, box_counts, gtao, hbao, mesh_voxel_ao, poster_ao, ssao, vbao, voxel_ao)
from .metrics import contact_mae, mae, score, ssim
from .reference import ReferenceAO, reference_ao
from .render import GBuffer, render_gbuffer
from .scenes import as_mesh, demo_scene, scene_suite
from .voxel import depth_bins, fit_voxel_range, popcount, unpack_voxels, voxelize_depth, voxelize_mesh

__version__ = "0.2.0"

__all__ = [
    "voxel_ao", "mesh_voxel_ao", "poster_ao", "VoxelAO", "PRESETS", "DEFAULT_PRESET", "OrientedPreset",
    "PosterPreset", "box_counts", "fit_voxel_range",
    "ssao", "hbao", "gtao", "vbao", "SSAO", "HBAO", "GTAO", "VBAO", "PEERS", "METHODS",
    "voxelize_depth", "voxelize_mesh", "depth_bins", "unpack_voxels", "popcount",
    "render_gbuffer", "normals_from_depth", "GBuffer",
    "reference_ao", "ReferenceAO",
    "ssim", "mae", "contact_mae", "score",
    "Camera", "load_camera", "save_camera", "look_at", "pixel_rays",
    "as_mesh", "demo_scene", "scene_suite",
    "read_depth", "write_ao", "view_cameras", "bake", "BakeSpec", "Manifest", "AddAO", "WithAO",
]
