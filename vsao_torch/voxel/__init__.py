"""Screen-space voxels: the range and bins a scene needs (``grid``), depth
packed into int32 bitmask columns (``pack``), and every surface layer of a
mesh (``mesh``: rasterized, with the Embree voxelizer as its oracle), and how
thick a depth-only surface is taken to be (``thickness``).

Units: ``thickness`` is scene units wherever it appears; a count of bins is
named ``thickness_bins`` (:func:`thickness_bins` converts)."""
from .grid import bins_for_span, depth_bins, fit_depth_range, fit_voxel_range, resolve_grid, thickness_bins
from .mesh import voxelize_mesh, voxelize_mesh_embree
from .pack import as_int32_bits, bin_range_masks, pack_bins, popcount, unpack_voxels, voxelize_depth
from .thickness import depth_thickness, surface_extent

__all__ = ["fit_voxel_range", "fit_depth_range", "depth_bins", "bins_for_span", "thickness_bins",
           "voxelize_depth", "pack_bins", "popcount", "bin_range_masks", "as_int32_bits", "unpack_voxels",
           "voxelize_mesh", "voxelize_mesh_embree", "resolve_grid", "surface_extent", "depth_thickness"]
