"""Scene inputs: any mesh or scene trimesh reads, flattened to one world-space mesh,
and the built-in procedural scenes used by the demo and the tests."""
from __future__ import annotations

import os

import numpy as np
import trimesh

from .camera import Camera, look_at

__all__ = ["as_mesh", "demo_scene", "pybullet_data_path"]


def as_mesh(scene) -> trimesh.Trimesh:
    """One world-space triangle mesh from a path, a ``trimesh.Trimesh``, a
    ``trimesh.Scene`` or a list of meshes. Errors name the file."""
    if isinstance(scene, (str, os.PathLike)):
        path = os.fspath(scene)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"mesh file not found: {path}")
        try:
            scene = trimesh.load(path, force=None)
        except Exception as e:  # trimesh raises many types for bad files
            raise ValueError(f"mesh file {path} could not be read by trimesh: {e}") from None
        where = f"mesh file {path}"
    else:
        where = "scene"
    if isinstance(scene, (list, tuple)):
        scene = trimesh.Scene(list(scene))
    if isinstance(scene, trimesh.Scene):
        meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh)]
        mesh = trimesh.util.concatenate(meshes) if meshes else None
    else:
        mesh = scene if isinstance(scene, trimesh.Trimesh) else None
    if mesh is None or len(mesh.faces) == 0:
        raise ValueError(f"{where}: expected triangle geometry, got {type(scene).__name__} with no triangles")
    return mesh


def pybullet_data_path(*parts: str) -> str:
    """Path to a file shipped in PyPI's ``pybullet`` wheel (its ``pybullet_data`` folder)."""
    import pybullet_data

    return os.path.join(pybullet_data.getDataPath(), *parts)


def demo_scene(width: int = 320, height: int = 240) -> tuple[trimesh.Trimesh, Camera]:
    """The built-in scene: a room corner (floor and two walls) with a box, a
    sphere resting on the floor and a low step, seen from above and in front.
    It has the features AO is for: creases, contact shadows, open floor."""
    parts = [
        trimesh.creation.box((6.0, 0.1, 6.0), trimesh.transformations.translation_matrix((0, -0.05, 0))),
        trimesh.creation.box((6.0, 3.0, 0.1), trimesh.transformations.translation_matrix((0, 1.5, -3.05))),
        trimesh.creation.box((0.1, 3.0, 6.0), trimesh.transformations.translation_matrix((-3.05, 1.5, 0))),
        trimesh.creation.box((1.0, 1.0, 1.0), trimesh.transformations.translation_matrix((-1.6, 0.5, -1.6))),
        trimesh.creation.icosphere(4, radius=0.6).apply_translation((0.6, 0.6, -0.6)),
        trimesh.creation.box((1.6, 0.3, 0.8), trimesh.transformations.translation_matrix((-0.6, 0.15, 1.0))),
    ]
    mesh = trimesh.util.concatenate(parts)
    cam = Camera.from_fov(width, height, 55.0, look_at((3.2, 3.0, 4.2), (-0.6, 0.5, -0.8)), znear=0.1, zfar=30.0)
    return mesh, cam
