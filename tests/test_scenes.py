"""The evaluation suite covers the hard cases it claims to: thin parts,
grazing cameras, meshes that are not watertight; every view sees its scene."""
import numpy as np
import pytest

import vsao_torch as vs


@pytest.fixture(scope="module")
def suite():
    return {name: (mesh, cams, radius) for name, mesh, cams, radius in vs.scene_suite(64, 48)}


def test_names_and_views(suite):
    assert len(suite) == len(set(suite)) >= 16
    for name, (mesh, cams, radius) in suite.items():
        assert len(cams) == 3, name  # views 0, 1 tune; view 2 is held out
        eyes = np.stack([c.cam_to_world[:3, 3] for c in cams])
        assert np.linalg.norm(eyes[:, None] - eyes[None], axis=-1)[np.triu_indices(3, 1)].min() > 0, name
        assert radius > 0 and np.isfinite(radius)


def test_hard_cases_are_there(suite):
    open_meshes = [n for n, (m, _, _) in suite.items() if not m.is_watertight]
    assert {"duck_grazing", "terrain_scan"} <= set(open_meshes)
    # Grazing: the view axis meets the floor (y = 0) at under 5 degrees.
    for name in ("duck_grazing", "floor_grazing"):
        for cam in suite[name][1]:
            forward = -cam.cam_to_world[:3, 2]
            assert 0 < -forward[1] < np.sin(np.radians(5)), name
    # Thin: the chair's legs are under a tenth of R across.
    mesh, _, radius = suite["thin_chair"]
    legs = [b for b in mesh.split(only_watertight=False) if b.extents[1] > 0.5 and max(b.extents[[0, 2]]) < 0.1]
    assert len(legs) >= 4 and max(max(b.extents[[0, 2]]) for b in legs) < radius / 10


def test_every_view_sees_foreground(suite):
    for name in ("thin_chair", "duck_grazing", "mug_on_plane", "terrain_scan", "floor_grazing"):
        mesh, cams, _ = suite[name]
        for cam in cams:
            depth = vs.render_gbuffer(mesh, cam).depth
            assert (depth > 0).float().mean() > 0.3, name


def test_import_does_not_load_trimesh_until_a_mesh_is_needed():
    """`import vsao_torch` skips trimesh's 0.45 s import (scipy.spatial) until a scene needs it."""
    import subprocess
    import sys

    code = ("import sys, vsao_torch; print('scipy.spatial' in sys.modules); "
            "m, cam = vsao_torch.demo_scene(8, 6); print(type(m).__name__, 'scipy.spatial' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "Trimesh", "True"]
