"""Datasets: the AO channel for mesh datasets (``vsao bake``) and depth-map
datasets (``vsao ao``), resumable, sharded, on one machine or on Ray; and
AO on the fly inside a torch ``DataLoader``.

::

    views -> bake.render_mesh (G-buffers, worker processes)
          -> bake.shade_and_write (AO, files) -> manifest (what is done)
    depth maps -> depthmaps (AO, files) -> manifest

``bake_ray`` (Ray Data) is imported from :mod:`.ray_engine` on first use:
Ray is an optional dependency (``pip install vsao_torch[dataset]``).
"""
from .bake import BAKE_METHODS, BakeSpec, bake
from .depthmaps import AoSpec, ao_depth_maps
from .loader import AddAO, WithAO
from .manifest import Manifest
from .views import fibonacci_directions, load_cameras, orbit_directions, parse_radius, view_cameras

__all__ = ["bake", "BakeSpec", "BAKE_METHODS", "ao_depth_maps", "AoSpec", "bake_ray", "AddAO", "WithAO", "Manifest", "view_cameras", "fibonacci_directions",
           "orbit_directions", "load_cameras", "parse_radius"]


def __getattr__(name):
    if name == "bake_ray":
        from .ray_engine import bake_ray

        return bake_ray
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
