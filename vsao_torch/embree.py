"""Embree (through ``embreex``): a mesh loaded once for many ray queries.
Shared by the reference tracer and the mesh-layer voxelizer."""
from __future__ import annotations

import numpy as np

from .scenes import as_mesh

__all__ = ["EmbreeScene"]


class EmbreeScene:
    """A mesh loaded into Embree once, for many queries.

    Args:
        mesh: a path, ``trimesh`` mesh or scene, or a list of meshes.
    """

    def __init__(self, mesh):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.mesh = as_mesh(mesh)
        #: The embreex scene itself, for callers that hand it ready float32 rays.
        self.embree = rtcore_scene.EmbreeScene()
        TriangleMesh(self.embree, np.ascontiguousarray(self.mesh.triangles, dtype=np.float32))
        self.scale = float(np.linalg.norm(self.mesh.extents))

    @classmethod
    def of(cls, mesh) -> "EmbreeScene":
        """``mesh`` itself if it is already an EmbreeScene, else a new one."""
        return mesh if isinstance(mesh, cls) else cls(mesh)

    def intersect(self, origins, dirs):
        """Closest hits: (t, geometric normal); t = inf where the ray misses."""
        r = self.embree.run(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(dirs, np.float32),
                            output=1)
        t = np.where(r["geomID"] >= 0, r["tfar"].astype(np.float64), np.inf)
        return t, r["Ng"].astype(np.float64)

    def occluded(self, origins, dirs, tfar):
        """True where a ray hits anything within ``tfar``."""
        r = self.embree.run(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(dirs, np.float32),
                            dists=np.ascontiguousarray(tfar, np.float32), query="OCCLUDED")
        return np.asarray(r) >= 0
