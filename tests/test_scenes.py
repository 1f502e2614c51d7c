"""The evaluation suite covers the hard cases it claims to: thin parts,
grazing cameras, meshes that are not watertight, clutter, interiors, CAD
parts, isolated meshes, close-ups; every view sees its scene."""
import numpy as np
import pytest

import vsao_torch as vs

#: The module-scoped suite and its renders are built once: one worker runs this module.
pytestmark = pytest.mark.xdist_group("test_scenes")


@pytest.fixture(scope="module")
def suite_list():
    return vs.scene_suite(64, 48)


@pytest.fixture(scope="module")
def suite(suite_list):
    return {name: (mesh, cams, radius) for name, mesh, cams, radius in suite_list}


@pytest.fixture(scope="module")
def depths(suite):
    """name -> depth (3, 1, H, W) of every view, by the Embree G-buffer (a ray through each pixel centre:
    what a view sees does not depend on the rasterizer, which tests/test_render.py compares with it;
    GL's offscreen context per scene costs about five times as much here)."""
    return {name: vs.render_gbuffer(mesh, cams, backend="embree").depth for name, (mesh, cams, _) in suite.items()}


def test_names_and_views(suite, suite_list):
    names = [s[0] for s in suite_list]
    assert len(names) == len(set(names)) >= 26
    for name, (mesh, cams, radius) in suite.items():
        assert len(cams) == 3, name  # all three views are scored; whole scenes are held out
        eyes = np.stack([c.cam_to_world[:3, 3] for c in cams])
        assert np.linalg.norm(eyes[:, None] - eyes[None], axis=-1)[np.triu_indices(3, 1)].min() > 0, name
        assert radius > 0 and np.isfinite(radius)


def test_every_scene_has_a_kind_and_the_kinds_cover_the_hard_cases(suite):
    from vsao_torch.scenes import REQUIRED_KINDS, SCENE_KINDS

    assert set(SCENE_KINDS) == set(suite)
    kinds = list(SCENE_KINDS.values())
    assert REQUIRED_KINDS <= set(kinds)
    # Four folds each get a thin, a cluttered and a scanned scene.
    for kind in ("thin", "clutter", "scanned"):
        assert kinds.count(kind) >= 4, kind


def test_the_first_sixteen_scenes_stay_as_they_were(suite_list):
    """Cached references and other tests use them: new scenes are appended."""
    first = ["open_plane", "box_on_plane", "sphere_on_plane", "room_corner", "stairs", "city_block",
             "torus_on_plane", "samurai_monastery", "kiva_shelf", "stadium", "husky_robot", "thin_chair",
             "duck_grazing", "mug_on_plane", "terrain_scan", "floor_grazing"]
    assert [s[0] for s in suite_list[:16]] == first
    name, mesh, cams, radius = suite_list[0]
    assert radius == 1.0 and len(mesh.faces) == 12
    np.testing.assert_array_equal(cams[0].cam_to_world, vs.scenes._orbit((0, 0, 0), 6.0, (30,), 35, 64, 48)[0]
                                  .cam_to_world)


def test_names_builds_only_those_scenes_as_the_full_suite_builds_them(suite_list):
    """``names=`` (what smoke runs and tests that need one scene use) gives the full suite's entries."""
    few = vs.scene_suite(64, 48, names=["thin_chair", "open_plane"])
    assert [s[0] for s in few] == ["open_plane", "thin_chair"]  # the suite's order, not the request's
    full = {s[0]: s for s in suite_list}
    for name, mesh, cams, radius in few:
        np.testing.assert_array_equal(mesh.vertices, full[name][1].vertices)
        np.testing.assert_array_equal(mesh.faces, full[name][1].faces)
        assert radius == full[name][3] and len(cams) == 3
        for c, d in zip(cams, full[name][2]):
            np.testing.assert_array_equal(c.cam_to_world, d.cam_to_world)
            assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (d.width, d.height, d.fx, d.fy, d.cx, d.cy)
    with pytest.raises(ValueError, match="no_such_scene"):
        vs.scene_suite(8, 6, names=["open_plane", "no_such_scene"])


def test_hard_cases_are_there(suite, depths):
    open_meshes = [n for n, (m, _, _) in suite.items() if not m.is_watertight]
    assert {"duck_grazing", "terrain_scan", "rock_scan"} <= set(open_meshes)
    # Grazing: the view axis meets the floor (y = 0) at under 5 degrees.
    for name in ("duck_grazing", "floor_grazing", "laikago_grazing"):
        for cam in suite[name][1]:
            forward = -cam.cam_to_world[:3, 2]
            assert 0 < -forward[1] < np.sin(np.radians(5)), name
    # Thin: the chair's legs are under a tenth of R across.
    mesh, _, radius = suite["thin_chair"]
    legs = [b for b in mesh.split(only_watertight=False) if b.extents[1] > 0.5 and max(b.extents[[0, 2]]) < 0.1]
    assert len(legs) >= 4 and max(max(b.extents[[0, 2]]) for b in legs) < radius / 10
    # Isolated: no floor, so the background shows around the mesh.
    for name in ("soccerball_isolated", "a1_trunk_isolated"):
        assert ((depths[name] > 0).float().mean((1, 2, 3)) < 0.9).all(), name
    # Interior: seen from inside a closed room, every pixel is geometry.
    assert (depths["room_interior"] > 0).all()


def test_every_view_sees_foreground(suite, depths):
    assert set(depths) == set(suite)
    for name, depth in depths.items():
        share = (depth > 0).float().mean((1, 2, 3))
        assert (share > 0.3).all(), (name, share.tolist())


def test_import_does_not_load_trimesh_until_a_mesh_is_needed():
    """`import vsao_torch` skips trimesh's 0.45 s import (scipy.spatial) until a scene needs it."""
    import subprocess
    import sys

    code = ("import sys, vsao_torch; print('scipy.spatial' in sys.modules); "
            "m, cam = vsao_torch.demo_scene(8, 6); print(type(m).__name__, 'scipy.spatial' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "Trimesh", "True"]
