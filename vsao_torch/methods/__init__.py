"""The AO methods, all on the same inputs and outputs: depth (B, 1, H, W),
normals (B, 3, H, W) or None, K and a radius -> accessibility (B, 1, H, W).

``vsao`` (the oriented VSAO presets; ``poster``, the poster's box count), the
screen-space peers ``ssao``, ``hbao``, ``gtao``, ``vbao``; ``screen`` and
``slices`` hold what they share; ``registry`` names them all (with the
reference) for the command line and the benchmarks.
"""
from .gtao import GTAO, gtao
from .hbao import HBAO, hbao
from .poster import box_counts, poster_ao
from .presets import DEFAULT_PRESET, PRESETS, OrientedPreset, PosterPreset, configure
from .registry import METHODS, PEERS, Inputs, Method
from .ssao import SSAO, ssao
from .vbao import VBAO, vbao
from .vsao import VoxelAO, mesh_voxel_ao, oriented_ao, voxel_ao

__all__ = ["voxel_ao", "mesh_voxel_ao", "oriented_ao", "poster_ao", "box_counts", "VoxelAO", "PRESETS",
           "DEFAULT_PRESET", "configure",
           "OrientedPreset", "PosterPreset", "ssao", "hbao", "gtao", "vbao", "SSAO", "HBAO", "GTAO", "VBAO",
           "PEERS", "METHODS", "Inputs", "Method"]
