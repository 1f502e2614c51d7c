"""Scene inputs: any mesh or scene trimesh reads, flattened to one world-space mesh,
and the built-in procedural scenes used by the demo and the tests."""
from __future__ import annotations

import importlib.util
import os
import sys

import numpy as np

from .camera import Camera, look_at


def _lazy_module(name):
    """``name`` imported on its first attribute access (the stdlib's LazyLoader)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


# trimesh costs 0.45 s to import (scipy.spatial): loaded at first use, so an
# `import vsao_torch` that needs no mesh (a DataLoader worker) does not pay it.
trimesh = _lazy_module("trimesh")

__all__ = ["as_mesh", "demo_scene", "scene_suite", "pybullet_data_path"]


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
    """Path to a file shipped in PyPI's ``pybullet`` wheel (its ``pybullet_data`` folder).

    Raises:
        ModuleNotFoundError: pybullet is not installed (a plain ``pip install``
            leaves it out: it is the ``bench`` and ``test`` extras').
    """
    try:
        import pybullet_data
    except ModuleNotFoundError:
        raise ModuleNotFoundError(
            "the scene suite's real meshes ship in PyPI's pybullet wheel, which is not installed: "
            "pip install 'vsao_torch[bench]' (or pip install pybullet)", name="pybullet_data") from None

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


def _box(extents, center):
    return trimesh.creation.box(extents, trimesh.transformations.translation_matrix(center))


def _floor(size=8.0, y=0.0):
    return _box((size, 0.1, size), (0, y - 0.05, 0))


def _orbit(target, distance, azimuths_deg, elevation_deg, width, height, fov=55.0):
    """Cameras on a circle around ``target`` (Y up), one per azimuth."""
    t = np.asarray(target, float)
    cams = []
    for az in azimuths_deg:
        a, e = np.radians(az), np.radians(elevation_deg)
        eye = t + distance * np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])
        cams.append(Camera.from_fov(width, height, fov, look_at(eye, t), znear=0.05 * distance,
                                    zfar=10.0 * distance))
    return cams


def _y_up(mesh):
    """pybullet meshes are Z-up; the suite is Y-up."""
    return mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))


def _on_floor(mesh, size):
    """Scale a mesh to ``size`` across, stand it on y = 0 and add a floor."""
    mesh = mesh.copy()
    mesh.apply_translation(-mesh.bounds.mean(0))
    mesh.apply_scale(size / max(mesh.extents))
    mesh.apply_translation((0, -mesh.bounds[0, 1], 0))
    return trimesh.util.concatenate([mesh, _floor(4 * size)])


def _chair(leg: float = 0.035):
    """A chair of thin bars on a floor: legs, a slatted back, stretchers."""
    parts = [_floor(6)]
    parts += [_box((leg, 0.9, leg), (x, 0.45, z)) for x in (-0.35, 0.35) for z in (-0.35, 0.35)]
    parts.append(_box((0.8, 0.04, 0.8), (0, 0.9, 0)))
    parts += [_box((leg, 0.8, leg), (x, 1.3, -0.35)) for x in (-0.35, 0.35)]
    parts += [_box((0.72, leg, leg), (0, y, -0.35)) for y in (1.2, 1.45, 1.68)]
    parts += [_box((0.72, 0.025, 0.025), (0, 0.25, 0.35)), _box((0.025, 0.025, 0.72), (-0.35, 0.25, 0))]
    return trimesh.util.concatenate(parts)


def scene_suite(width: int = 240, height: int = 180):
    """The evaluation suite: (name, mesh, cameras, radius) per scene, three
    views each. By convention views 0 and 1 may be used for tuning and view 2
    is held out."""
    out = []

    def add(name, mesh, target, dist, elev, radius, az=(30, 135, 250)):
        out.append((name, mesh, _orbit(target, dist, az, elev, width, height), radius))

    add("open_plane", _floor(40.0), (0, 0, 0), 6.0, 35, 1.0)
    add("box_on_plane", trimesh.util.concatenate([_floor(), _box((1, 1, 1), (0, 0.5, 0))]), (0, 0.4, 0), 4.0, 30, 0.8)
    add("sphere_on_plane", trimesh.util.concatenate([_floor(), trimesh.creation.icosphere(4, radius=0.7)
                                                     .apply_translation((0, 0.7, 0))]), (0, 0.5, 0), 4.0, 25, 0.8)
    corner = [_floor(), _box((4, 3, 0.1), (0, 1.5, -2.05)), _box((0.1, 3, 4), (-2.05, 1.5, 0))]
    add("room_corner", trimesh.util.concatenate(corner), (-1, 0.8, -1), 4.5, 30, 1.0, az=(45, 20, 70))
    stairs = [_floor()] + [_box((2.0, 0.25 * (k + 1), 0.5), (0, 0.125 * (k + 1), -0.5 * k)) for k in range(6)]
    add("stairs", trimesh.util.concatenate(stairs), (0, 0.7, -1.2), 4.5, 30, 0.6, az=(40, 320, 80))
    rng = np.random.default_rng(7)
    blocks = [_floor(12)] + [_box((0.8, h, 0.8), (1.2 * i, h / 2, 1.2 * k))
                             for i in range(-2, 3) for k in range(-2, 3) for h in [float(rng.uniform(0.5, 2.5))]]
    add("city_block", trimesh.util.concatenate(blocks), (0, 0.5, 0), 6.5, 40, 1.0)
    torus = trimesh.creation.torus(0.8, 0.3, major_sections=64, minor_sections=32).apply_transform(
        trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0))).apply_translation((0, 0.3, 0))
    add("torus_on_plane", trimesh.util.concatenate([_floor(), torus]), (0, 0.2, 0), 3.5, 40, 0.6)
    add("samurai_monastery", as_mesh(pybullet_data_path("samurai_monastry.obj")), (-7, 4, 0), 55.0, 35, 4.0,
        az=(30, 120, 210))  # already Y-up
    add("kiva_shelf", _on_floor(_y_up(as_mesh(pybullet_data_path("kiva_shelf", "meshes", "pod_lowres.stl"))), 2.4),
        (0, 1.1, 0), 3.5, 20, 0.4)
    stadium = trimesh.util.concatenate([as_mesh(pybullet_data_path("roboschool", "models_outdoor", "stadium", f))
                                        for f in ("part0.obj", "part1.obj", "part2.obj")])
    add("stadium", _y_up(stadium), (0, 0, 0), 40.0, 30, 3.0)
    add("husky_robot", _on_floor(_y_up(as_mesh(pybullet_data_path("husky", "meshes", "base_link.stl"))), 1.2),
        (0, 0.2, 0), 2.0, 30, 0.3)
    # The hard cases: thin parts (chair legs and rails 3.5 cm across at R = 0.4,
    # a mug's wall and handle), grazing cameras (2-3 degrees above a floor),
    # and meshes that are not watertight (a scanned duck, an open terrain).
    add("thin_chair", _chair(), (0, 0.7, 0), 3.2, 25, 0.4, az=(30, 150, 260))
    add("duck_grazing", _on_floor(as_mesh(pybullet_data_path("duck.obj")), 1.0), (0, 0.25, 0), 2.6, 3, 0.3,
        az=(20, 140, 250))
    add("mug_on_plane", _on_floor(_y_up(as_mesh(pybullet_data_path("objects", "mug.obj"))), 0.6), (0, 0.15, 0),
        1.2, 30, 0.15, az=(60, 170, 290))
    terrain = _y_up(as_mesh(pybullet_data_path("terrain.obj")))
    terrain.apply_scale((1.0, 12.0, 1.0))  # relief 0.2 -> 2.4 over 29 units
    add("terrain_scan", terrain, (0, 0, 0), 14.0, 30, 1.5, az=(0, 120, 240))
    add("floor_grazing", trimesh.util.concatenate([_floor(20), _box((1, 1, 1), (0, 0.5, 0)),
                                                   _box((0.3, 1.4, 0.3), (1.2, 0.7, 0.6))]),
        (0, 0.3, 0), 5.0, 2, 0.8, az=(35, 160, 280))
    return out
