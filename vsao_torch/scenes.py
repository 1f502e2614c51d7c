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

__all__ = ["as_mesh", "demo_scene", "scene_suite", "pybullet_data_path", "SCENE_KINDS", "REQUIRED_KINDS"]


#: Each suite scene's kind, so reports can group them and the hold-out by scene
#: can stratify its folds (:func:`vsao_torch.bench.scene_folds`). "thin": thin
#: parts standing over a surface; "clutter": many small objects; "interior": seen
#: from inside a room; "scanned": scanned or not watertight meshes; "cad":
#: machined or robot parts; "isolated": one mesh, no floor, background around;
#: "grazing": cameras 2-5 degrees above a floor; "closeup": cameras near a
#: surface; "simple": primitives on a plane; "large": buildings and stadiums.
SCENE_KINDS = {
    "open_plane": "simple", "box_on_plane": "simple", "sphere_on_plane": "simple", "room_corner": "interior",
    "stairs": "simple", "city_block": "clutter", "torus_on_plane": "simple", "samurai_monastery": "large",
    "kiva_shelf": "cad", "stadium": "large", "husky_robot": "cad", "thin_chair": "thin", "duck_grazing": "grazing",
    "mug_on_plane": "thin", "terrain_scan": "scanned", "floor_grazing": "grazing",
    "bones_over_floor": "thin", "bicycle_on_floor": "thin", "square_tables": "thin", "lattice_over_floor": "thin",
    "tabletop_clutter": "clutter", "floor_clutter": "clutter", "domino_clutter": "clutter",
    "room_interior": "interior", "teddy_on_floor": "scanned", "bunny_near_floor": "scanned", "rock_scan": "scanned",
    "differential_parts": "cad", "laikago_grazing": "grazing", "soccerball_isolated": "isolated",
    "a1_trunk_isolated": "isolated", "lego_closeup": "closeup", "panel_closeup": "closeup",
}

#: The scenes whose views the rays of the oriented presets were tuned on and `fitted` was fitted on
#: before scenes were held out (0.1): a fair test of those settings leaves them out.
SEEN_BY_0_1 = tuple(list(SCENE_KINDS)[:16])

#: The kinds the suite must hold (the issue's list of what a hold-out by scene needs).
REQUIRED_KINDS = frozenset({"thin", "clutter", "interior", "scanned", "cad", "isolated", "grazing", "closeup"})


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


def _load(*parts):
    """A pybullet_data mesh without its materials: the appended scenes need only
    geometry, and decoding (and, on copy, hashing) textures tripled their build time."""
    return as_mesh(trimesh.load(pybullet_data_path(*parts), force=None, skip_materials=True))


def _bar(p0, p1, radius, sections=8):
    """A thin cylinder from ``p0`` to ``p1`` (a bone, a rib, a rod)."""
    return trimesh.creation.cylinder(radius, segment=np.array([p0, p1], float), sections=sections)


def _arc(center, r, a0, a1, axis_z, radius, n=6):
    """Cylinders along a circular arc in the plane x = ``center[0]`` (a rib),
    from angle a0 to a1 (radians, 0 = up)."""
    t = np.linspace(a0, a1, n + 1)
    pts = np.stack([np.full_like(t, center[0]), center[1] + r * np.cos(t), center[2] + r * np.sin(t) * axis_z], 1)
    return [_bar(pts[i], pts[i + 1], radius) for i in range(n)]


def _bones():
    """A skeleton-like set of thin bones standing over a floor: four leg bones,
    a spine 0.55 above the floor, ribs hanging from it that stop short of the
    floor, a skull. The gaps beneath thin parts are what a constant slab closes."""
    parts = [_floor(6)]
    parts += [_bar((x, 0.0, z), (x + 0.03, 0.52, z), 0.022) for x in (-0.45, 0.45) for z in (-0.14, 0.14)]
    parts += [trimesh.creation.icosphere(1, radius=0.04).apply_translation((x + 0.03, 0.52, z))
              for x in (-0.45, 0.45) for z in (-0.14, 0.14)]
    parts.append(_bar((-0.6, 0.55, 0), (0.55, 0.58, 0), 0.028))
    for k in range(8):
        x = -0.3 + 0.085 * k
        for side in (-1, 1):
            parts += _arc((x, 0.4, 0), 0.17, 0.15, 2.6, side, 0.011)
    parts.append(trimesh.creation.icosphere(2, radius=0.13).apply_translation((0.72, 0.62, 0)))
    parts.append(_bar((-0.6, 0.55, 0), (-0.95, 0.3, 0.05), 0.015))  # tail
    return trimesh.util.concatenate(parts)


def _urdf_pose(xyz, rpy):
    """A URDF <origin>: fixed-axis roll, pitch, yaw then a translation."""
    m = trimesh.transformations.euler_matrix(*rpy, axes="sxyz")
    m[:3, 3] = xyz
    return m


def _bicycle():
    """pybullet's bike.urdf assembled (frame, handlebar, wheels at their joints), Z-up."""
    def part(f, pose):
        return _load("bicycle", "files", f).apply_transform(pose)
    upright = _urdf_pose((0, 0, 0), (1.57, 0, 0))
    bar = _urdf_pose((0.70, 0, 0.22), (0, -0.261799387799149, 0))
    bar_visual = _urdf_pose((-0.03313875198364258, 0.0, -0.23958677053451538),
                            (-1.5089523943366046, 0.017064611667450248, -1.57454489647697))
    front = bar @ _urdf_pose((0.07, 0, -0.69), (0, 0, 0)) @ upright
    back = _urdf_pose((-0.69, 0, -0.42), (0, 0, 0)) @ upright
    return trimesh.util.concatenate([part("frame_scaled.stl", upright), part("handlebar_scaled.stl", bar @ bar_visual),
                                     part("wheel_scaled.stl", front), part("wheel_scaled.stl", back)])


def _table(top=(1.5, 0.05, 1.0), height=0.6, leg=0.1, inset=(0.65, 0.4), at=(0, 0)):
    """A table of boxes as pybullet's table.urdf builds it (top slab, four legs)."""
    x0, z0 = at
    parts = [_box(top, (x0, height, z0))]
    h = height - top[1] / 2
    parts += [_box((leg, h, leg), (x0 + sx * inset[0], h / 2, z0 + sz * inset[1])) for sx in (-1, 1) for sz in (-1, 1)]
    return parts


def _tables():
    """pybullet's table_square (5 cm legs) twice and two stools of 2.5 cm legs, on a floor."""
    parts = [_floor(6)]
    parts += _table((0.6, 0.08, 0.6), 0.6, 0.05, (0.25, 0.25), (-0.45, 0))
    parts += _table((0.6, 0.08, 0.6), 0.6, 0.05, (0.25, 0.25), (0.4, -0.35))
    parts += _table((0.3, 0.03, 0.3), 0.42, 0.025, (0.12, 0.12), (0.35, 0.45))
    parts += _table((0.3, 0.03, 0.3), 0.42, 0.025, (0.12, 0.12), (-0.5, 0.6))
    return trimesh.util.concatenate(parts)


def _lattice():
    """A lattice of 2 cm bars, 4 x 3 x 2 cells of 0.3, on four posts 0.4 above a floor."""
    parts, s, w, y0 = [_floor(6)], 0.3, 0.02, 0.4
    nx, ny, nz = 4, 2, 3
    xs, ys, zs = (np.arange(nx + 1) - nx / 2) * s, y0 + np.arange(ny + 1) * s, (np.arange(nz + 1) - nz / 2) * s
    for y in ys:
        for z in zs:
            parts.append(_box((nx * s + w, w, w), (0, y, z)))
        for x in xs:
            parts.append(_box((w, w, nz * s + w), (x, y, z)))
    for x in xs:
        for z in zs:
            parts.append(_box((w, ny * s, w), (x, y0 + ny * s / 2, z)))
    parts += [_box((0.04, y0, 0.04), (x, y0 / 2, z)) for x in xs[[0, -1]] for z in zs[[0, -1]]]
    return trimesh.util.concatenate(parts)


def _scattered(indices, size, spread, height_of, seed):
    """random_urdfs objects (scanned-like clutter), each scaled to ``size``, turned
    at random and set on the surface ``height_of(x, z)`` within ``spread``."""
    rng = np.random.default_rng(seed)
    out = []
    n = len(indices)
    cols = int(np.ceil(np.sqrt(n)))
    for j, i in enumerate(indices):
        m = _y_up(_load("random_urdfs", f"{i:03d}", f"{i:03d}.obj"))
        m.apply_translation(-m.bounds.mean(0))
        m.apply_scale(size * rng.uniform(0.7, 1.2) / max(m.extents))
        m.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), (0, 1, 0)))
        x = ((j % cols) + 0.5) / cols * 2 - 1 + rng.uniform(-0.3, 0.3) / cols
        z = ((j // cols) + 0.5) / cols * 2 - 1 + rng.uniform(-0.3, 0.3) / cols
        x, z = x * spread[0], z * spread[1]
        m.apply_translation((x, height_of(x, z) - m.bounds[0, 1], z))
        out.append(m)
    return out


def _tabletop():
    """Ten random_urdfs objects on pybullet's table (1.5 x 1, top at 0.625), on a floor."""
    parts = [_floor(6)] + _table()
    parts += _scattered(range(10), 0.24, (0.6, 0.38), lambda x, z: 0.625, seed=3)
    return trimesh.util.concatenate(parts)


def _floor_clutter():
    """Sixteen random_urdfs objects strewn on a floor, some touching."""
    return trimesh.util.concatenate([_floor(8)] + _scattered(range(10, 26), 0.45, (0.9, 0.9), lambda x, z: 0.0, 5))


def _dominoes():
    """pybullet's domino (scaled 8x: 20 x 5 x 41 cm slabs) standing along an S curve,
    every fifth one fallen against its neighbour, and lego bricks, on a floor."""
    domino = _load("domino", "domino.obj")
    domino = _y_up(domino.apply_scale(8.0))
    domino.apply_translation((-domino.bounds.mean(0)[0], -domino.bounds[0, 1], -domino.bounds.mean(0)[2]))
    parts = [_floor(6)]
    for k in range(22):
        t = k / 21
        x, z = 2.0 * t - 1.0, 0.45 * np.sin(2 * np.pi * t)
        yaw = np.arctan2(2.0, 0.45 * 2 * np.pi * np.cos(2 * np.pi * t))
        m = domino.copy()
        if k % 5 == 4:
            m.apply_transform(trimesh.transformations.rotation_matrix(np.radians(25), (1, 0, 0), (0, 0, 0)))
        m.apply_transform(trimesh.transformations.rotation_matrix(yaw, (0, 1, 0)))
        parts.append(m.apply_translation((x, 0, z)))
    lego = _load("lego", "lego.obj")  # already Y-up
    for k, (x, z) in enumerate([(-0.6, 0.55), (-0.35, 0.6), (0.5, -0.6), (0.75, -0.5)]):
        m = lego.copy().apply_scale(0.5)
        m.apply_translation((x - m.bounds.mean(0)[0], -m.bounds[0, 1], z - m.bounds.mean(0)[2]))
        parts.append(m)
    return trimesh.util.concatenate(parts)


def _room():
    """A closed room (5 x 2.8 x 4) with a table, two chairs, a shelf and a sofa:
    seen from inside, every pixel is geometry and the walls occlude from behind."""
    parts = [_floor(5.2), _box((5.2, 0.1, 4.2), (0, 2.85, 0)),
             _box((5.2, 2.8, 0.1), (0, 1.4, -2.05)), _box((5.2, 2.8, 0.1), (0, 1.4, 2.05)),
             _box((0.1, 2.8, 4.2), (-2.55, 1.4, 0)), _box((0.1, 2.8, 4.2), (2.55, 1.4, 0))]
    parts += _table((1.2, 0.05, 0.8), 0.75, 0.06, (0.52, 0.32), (0.3, -0.6))
    for x, flip in ((-0.2, 1), (0.8, -1)):
        chair = _chair().split(only_watertight=False)[1:]  # without its floor
        c = trimesh.util.concatenate(list(chair)).apply_scale(0.55)
        c.apply_transform(trimesh.transformations.rotation_matrix(np.pi * (flip < 0), (0, 1, 0)))
        parts.append(c.apply_translation((x, 0, -0.6 + 0.55 * flip)))
    shelf = [_box((1.4, 0.03, 0.35), (-1.6, y, -1.8)) for y in (0.02, 0.5, 1.0, 1.5, 1.98)]
    shelf += [_box((0.03, 2.0, 0.35), (x, 1.0, -1.8)) for x in (-2.3, -1.6, -0.9)]
    shelf += [_box((0.06, 0.3, 0.22), (-2.2 + 0.09 * k, 0.68, -1.8)) for k in range(6)]
    sofa = [_box((1.8, 0.4, 0.8), (1.4, 0.2, 1.4)), _box((1.8, 0.5, 0.2), (1.4, 0.65, 1.75)),
            _box((0.2, 0.25, 0.8), (0.6, 0.525, 1.4)), _box((0.2, 0.25, 0.8), (2.2, 0.525, 1.4))]
    return trimesh.util.concatenate(parts + shelf + sofa)


def _rock(seed=11):
    """A scanned-rock-like mesh: a noisy displaced sphere, its underside cut open
    (a scan sees no bottom: not watertight), sunk into a floor, with pebbles."""
    rng = np.random.default_rng(seed)
    rock = trimesh.creation.icosphere(4, radius=0.5)
    v = rock.vertices
    bump = sum(a * np.sin(v @ rng.normal(size=3) * f + rng.uniform(0, 6)) for a, f in ((0.08, 3), (0.04, 7), (0.02, 13)))
    rock.vertices = v * (1 + bump)[:, None] * np.array([1.3, 0.75, 1.0])
    rock.update_faces(rock.vertices[rock.faces].mean(1)[:, 1] > -0.2)
    rock.remove_unreferenced_vertices()
    rock.apply_translation((0, 0.12, 0))
    parts = [_floor(6), rock]
    for k in range(6):
        a = k * 1.05 + 0.3
        parts.append(trimesh.creation.icosphere(2, radius=0.06 + 0.03 * (k % 3)).apply_translation(
            (0.95 * np.cos(a), 0.02, 0.85 * np.sin(a))))
    return trimesh.util.concatenate(parts)


def _differential():
    """CAD parts of pybullet's differential (mm, scaled by 1/100) laid out on a plane."""
    files = ("diff_carrier.stl", "diff_carrier_cover.stl", "diff_pinion.stl", "diff_spider.stl", "diff_side.stl",
             "diff_leftshaft.stl", "diff_rightshaft.stl", "diff_arm.stl", "diff_motor_cover.stl",
             "diff_spider_shaft.stl")
    parts = [_floor(6)]
    for k, f in enumerate(files):
        m = _load("differential", f).apply_scale(0.01)
        if m.extents[2] > 2 * max(m.extents[:2]):  # shafts lie down
            m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
        m = _y_up(m)
        x, z = (k % 4 - 1.5) * 0.6, (k // 4 - 1) * 0.6
        m.apply_translation((x - m.bounds.mean(0)[0], -m.bounds[0, 1], z - m.bounds.mean(0)[2]))
        parts.append(m)
    return trimesh.util.concatenate(parts)


def _laikago():
    """pybullet's laikago chassis lying on a floor with its four hip motors beside it."""
    chassis = _y_up(_load("laikago", "chassis_zup.obj"))
    chassis.apply_translation((-chassis.bounds.mean(0)[0], -chassis.bounds[0, 1], -chassis.bounds.mean(0)[2]))
    parts = [_floor(4), chassis]
    hip = _y_up(_load("laikago", "hip_motor.obj"))
    for x, z in ((-0.45, 0.35), (0.45, 0.35), (-0.2, -0.4), (0.4, -0.38)):
        m = hip.copy()
        m.apply_translation((x - m.bounds.mean(0)[0], -m.bounds[0, 1], z - m.bounds.mean(0)[2]))
        parts.append(m)
    return trimesh.util.concatenate(parts)


def _isolated(mesh):
    """A mesh centred at the origin, no floor: seen from outside, background around it."""
    mesh = mesh.copy()
    return mesh.apply_translation(-mesh.bounds.mean(0))


def _lego_closeup():
    """Lego bricks (pybullet's lego, 32 x 23 x 32 cm with its studs) stacked on a plate."""
    lego = _load("lego", "lego.obj")  # already Y-up
    lego.apply_translation((-lego.bounds.mean(0)[0], -lego.bounds[0, 1], -lego.bounds.mean(0)[2]))
    parts = [_floor(4)]
    h = lego.extents[1] * 0.7  # studs sink into the brick above
    for x, y, z in ((0, 0, 0), (0.32, 0, 0), (0.16, h, 0), (-0.05, 0, 0.34), (0.5, 0, 0.4), (0.3, 0, 0.34)):
        parts.append(lego.copy().apply_translation((x, y, z)))
    return trimesh.util.concatenate(parts)


def _panel():
    """A machined panel: rows of bolt heads, grooves and a raised rib, for close-up views."""
    parts = [_floor(3)]
    parts += [trimesh.creation.cylinder(0.03, 0.025, sections=16).apply_transform(
        trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0))).apply_translation((x, 0.0125, z))
        for x in np.arange(-0.4, 0.41, 0.16) for z in (-0.3, 0.3)]
    parts += [_box((1.0, 0.04, 0.03), (0, 0.02, z)) for z in (-0.12, 0.0, 0.12)]
    parts += [_box((0.06, 0.12, 0.9), (0.5, 0.06, 0)), _box((0.3, 0.2, 0.2), (-0.3, 0.1, 0.5))]
    return trimesh.util.concatenate(parts)


def scene_suite(width: int = 240, height: int = 180, names=None):
    """The evaluation suite: (name, mesh, cameras, radius) per scene, three
    views each; :data:`SCENE_KINDS` names each scene's kind. Tuning and scoring
    hold out whole scenes (k-fold cross-validation over scenes,
    :func:`vsao_torch.bench.scene_folds`), never views of a scene seen in tuning.
    New scenes are appended: the earlier ones and their cameras stay as they were.

    ``names``: only these scenes (in the suite's order), and only their meshes
    are built or loaded; an unknown name is a ``ValueError`` naming it and the suite."""
    out = []
    wanted = None if names is None else set(names)
    seen = set()

    def add(name, make, target, dist, elev, radius, az=(30, 135, 250)):
        seen.add(name)
        if wanted is None or name in wanted:
            out.append((name, make(), _orbit(target, dist, az, elev, width, height), radius))

    add("open_plane", lambda: _floor(40.0), (0, 0, 0), 6.0, 35, 1.0)
    add("box_on_plane", lambda: trimesh.util.concatenate([_floor(), _box((1, 1, 1), (0, 0.5, 0))]),
        (0, 0.4, 0), 4.0, 30, 0.8)
    add("sphere_on_plane", lambda: trimesh.util.concatenate([_floor(), trimesh.creation.icosphere(4, radius=0.7)
                                                     .apply_translation((0, 0.7, 0))]), (0, 0.5, 0), 4.0, 25, 0.8)
    def corner():
        return [_floor(), _box((4, 3, 0.1), (0, 1.5, -2.05)), _box((0.1, 3, 4), (-2.05, 1.5, 0))]
    add("room_corner", lambda: trimesh.util.concatenate(corner()), (-1, 0.8, -1), 4.5, 30, 1.0, az=(45, 20, 70))
    def stairs():
        return [_floor()] + [_box((2.0, 0.25 * (k + 1), 0.5), (0, 0.125 * (k + 1), -0.5 * k)) for k in range(6)]
    add("stairs", lambda: trimesh.util.concatenate(stairs()), (0, 0.7, -1.2), 4.5, 30, 0.6, az=(40, 320, 80))
    def blocks():
        rng = np.random.default_rng(7)
        return [_floor(12)] + [_box((0.8, h, 0.8), (1.2 * i, h / 2, 1.2 * k))
                               for i in range(-2, 3) for k in range(-2, 3) for h in [float(rng.uniform(0.5, 2.5))]]
    add("city_block", lambda: trimesh.util.concatenate(blocks()), (0, 0.5, 0), 6.5, 40, 1.0)
    def torus():
        return trimesh.creation.torus(0.8, 0.3, major_sections=64, minor_sections=32).apply_transform(
            trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0))).apply_translation((0, 0.3, 0))
    add("torus_on_plane", lambda: trimesh.util.concatenate([_floor(), torus()]), (0, 0.2, 0), 3.5, 40, 0.6)
    add("samurai_monastery", lambda: as_mesh(pybullet_data_path("samurai_monastry.obj")), (-7, 4, 0), 55.0, 35, 4.0,
        az=(30, 120, 210))  # already Y-up
    add("kiva_shelf",
        lambda: _on_floor(_y_up(as_mesh(pybullet_data_path("kiva_shelf", "meshes", "pod_lowres.stl"))), 2.4),
        (0, 1.1, 0), 3.5, 20, 0.4)
    def stadium():
        return trimesh.util.concatenate([as_mesh(pybullet_data_path("roboschool", "models_outdoor", "stadium", f))
                                         for f in ("part0.obj", "part1.obj", "part2.obj")])
    add("stadium", lambda: _y_up(stadium()), (0, 0, 0), 40.0, 30, 3.0)
    add("husky_robot", lambda: _on_floor(_y_up(as_mesh(pybullet_data_path("husky", "meshes", "base_link.stl"))), 1.2),
        (0, 0.2, 0), 2.0, 30, 0.3)
    # The hard cases: thin parts (chair legs and rails 3.5 cm across at R = 0.4,
    # a mug's wall and handle), grazing cameras (2-3 degrees above a floor),
    # and meshes that are not watertight (a scanned duck, an open terrain).
    add("thin_chair", lambda: _chair(), (0, 0.7, 0), 3.2, 25, 0.4, az=(30, 150, 260))
    add("duck_grazing", lambda: _on_floor(as_mesh(pybullet_data_path("duck.obj")), 1.0), (0, 0.25, 0), 2.6, 3, 0.3,
        az=(20, 140, 250))
    add("mug_on_plane", lambda: _on_floor(_y_up(as_mesh(pybullet_data_path("objects", "mug.obj"))), 0.6), (0, 0.15, 0),
        1.2, 30, 0.15, az=(60, 170, 290))
    def terrain():
        t = _y_up(as_mesh(pybullet_data_path("terrain.obj")))
        t.apply_scale((1.0, 12.0, 1.0))  # relief 0.2 -> 2.4 over 29 units
        return t
    add("terrain_scan", terrain, (0, 0, 0), 14.0, 30, 1.5, az=(0, 120, 240))
    add("floor_grazing", lambda: trimesh.util.concatenate([_floor(20), _box((1, 1, 1), (0, 0.5, 0)),
                                                   _box((0.3, 1.4, 0.3), (1.2, 0.7, 0.6))]),
        (0, 0.3, 0), 5.0, 2, 0.8, az=(35, 160, 280))
    # Appended for the hold-out by scene (issue 22); the sixteen above stay bit for
    # bit (tests and cached references use them). SCENE_KINDS names each one's kind.
    add("bones_over_floor", lambda: _bones(), (0, 0.35, 0), 2.0, 20, 0.3, az=(40, 150, 300))
    add("bicycle_on_floor", lambda: _on_floor(_y_up(_bicycle()), 1.8), (0, 0.5, 0), 2.4, 15, 0.3, az=(70, 200, 320))
    add("square_tables", lambda: _tables(), (0, 0.35, 0.05), 2.2, 22, 0.25, az=(30, 160, 270))
    add("lattice_over_floor", lambda: _lattice(), (0, 0.55, 0), 2.2, 30, 0.25, az=(25, 120, 230))
    add("tabletop_clutter", lambda: _tabletop(), (0, 0.65, 0), 1.2, 40, 0.1, az=(20, 130, 250))
    add("floor_clutter", lambda: _floor_clutter(), (0, 0.1, 0), 2.2, 35, 0.15, az=(10, 140, 260))
    add("domino_clutter", lambda: _dominoes(), (0, 0.15, 0), 2.4, 30, 0.15, az=(15, 110, 220))
    add("room_interior", lambda: _room(), (0, 0.8, 0), 1.5, 15, 0.4, az=(0, 120, 240))
    add("teddy_on_floor", lambda: _on_floor(_load("teddy2_VHACD_CHs.obj"), 1.0), (0, 0.4, 0), 2.0,
        20, 0.25, az=(10, 140, 250))
    add("bunny_near_floor", lambda: _on_floor(_y_up(_load("bunny.obj")), 1.0), (0, 0.3, 0), 1.6, 8,
        0.25, az=(30, 150, 270))
    add("rock_scan", lambda: _rock(), (0, 0.2, 0), 2.4, 25, 0.3, az=(0, 120, 240))
    add("differential_parts", lambda: _differential(), (0, 0.1, 0), 2.4, 40, 0.15, az=(20, 150, 250))
    add("laikago_grazing", lambda: _laikago(), (0, 0.08, 0), 0.9, 3, 0.12, az=(30, 160, 280))
    add("soccerball_isolated", lambda: _isolated(_load("soccerball.obj")), (0, 0, 0), 1.25, 20, 0.25,
        az=(0, 120, 240))
    add("a1_trunk_isolated", lambda: _isolated(_load("a1", "meshes", "trunk.obj")), (0, 0, 0), 0.38,
        25, 0.08, az=(30, 150, 215))
    add("lego_closeup", lambda: _lego_closeup(), (0.15, 0.12, 0.15), 0.9, 35, 0.08, az=(20, 130, 250))
    add("panel_closeup", lambda: _panel(), (0, 0.02, 0), 0.6, 30, 0.06, az=(10, 130, 240))
    missing = (wanted or set()) - seen
    if missing:
        raise ValueError(f"names: no such scene in the suite: {sorted(missing)}; it has {sorted(seen)}")
    return out
