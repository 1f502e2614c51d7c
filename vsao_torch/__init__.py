"""vsao_torch: voxel-space ambient occlusion in PyTorch.

Data flow, one module a stage, each usable alone:
render (G-buffers) -> voxelize (packed bitmask voxels) -> ao (VSAO), peers
(SSAO, HBAO, GTAO, VBAO) -> reference (Embree ray tracing) -> metrics (SSIM,
MAE) -> bench (the speed/accuracy trade) -> cli.
"""
from .ao import PRESETS, VoxelAO, box_counts, fit_voxel_range, mesh_voxel_ao, voxel_ao
from .camera import Camera, load_camera, look_at, pixel_rays, save_camera
from .metrics import contact_mae, mae, score, ssim
from .peers import GTAO, HBAO, PEERS, SSAO, VBAO, gtao, hbao, ssao, vbao
from .reference import ReferenceAO, reference_ao
from .render import GBuffer, normals_from_depth, render_gbuffer
from .scenes import as_mesh, demo_scene, scene_suite
from .voxelize import depth_bins, popcount, unpack_voxels, voxelize_depth, voxelize_mesh

__version__ = "0.1.0"

__all__ = [
    "voxel_ao", "mesh_voxel_ao", "VoxelAO", "PRESETS", "box_counts", "fit_voxel_range",
    "ssao", "hbao", "gtao", "vbao", "SSAO", "HBAO", "GTAO", "VBAO", "PEERS",
    "voxelize_depth", "voxelize_mesh", "depth_bins", "unpack_voxels", "popcount",
    "render_gbuffer", "normals_from_depth", "GBuffer",
    "reference_ao", "ReferenceAO",
    "ssim", "mae", "contact_mae", "score",
    "Camera", "load_camera", "save_camera", "look_at", "pixel_rays",
    "as_mesh", "demo_scene", "scene_suite",
]
