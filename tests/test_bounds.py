"""Issue 21's bounds on the dataset tools: one input never stops or slows the others.

1-pixel and 1 x N images are images (they used to stop the whole run); view planning is linear in the
views and an absurd ``--views`` is refused at once; pixels, triangles and coordinates past the
documented limits (:mod:`vsao_torch.constants`) get one failed line each while the other inputs go on;
a mesh far from the origin bakes what it bakes at the origin (re-centred before float32 rendering)."""
import json
import os
import time

import numpy as np
import pytest
import trimesh

from vsao_torch.constants import MAX_VIEWS
from vsao_torch.dataset import views
from vsao_torch.dataset.bake import BakeSpec, MeshTask, render_mesh

from helpers import manifest_lines, run_vsao


def _vsao_in_process(capsys, *args):
    """``vsao ARGS...`` through cli.main in this process (what ``python -m vsao_torch`` calls and exits
    with): (exit status, stderr). For refusals before any work; each test of one keeps a real process too."""
    from vsao_torch.cli import main

    capsys.readouterr()
    try:
        code = main(list(map(str, args)))
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


def _by(lines, key):
    return {(os.path.basename(r[key]), r["view"]): r for r in lines}


def _scene(offset=(0.0, 0.0, 0.0), scale=1.0):
    """A sphere resting over a floor slab: contact occlusion to compare, not the 1.0 of a lone convex body."""
    box = trimesh.creation.box((3.0, 0.2, 3.0))
    box.apply_translation((0.0, -1.1, 0.0))
    m = trimesh.util.concatenate([trimesh.creation.icosphere(2), box])
    m.apply_scale(scale)
    m.apply_translation(offset)
    return m


def test_odd_map_shapes_each_get_their_line(tmp_path):
    # a 1 x 64 map in --batch 1 stopped the maps after it, unrecorded; one past the pixel limit fails alone
    shapes = {"a_1x64": (1, 64), "b_1x1": (1, 1), "c_64x1": (64, 1), "d_40x30": (30, 40), "e_3x24": (24, 3)}
    for name, (h, w) in shapes.items():
        np.save(tmp_path / f"{name}.npy", np.full((h, w), 2.0, np.float32))
    p = run_vsao("ao", tmp_path, "--out", tmp_path / "o", "--radius", "0.3", "--fx", "40", "--fy", "40", "--cx", "0",
                 "--cy", "0", "--batch", "1", "--write-normals", check=False,
                 env={**os.environ, "VSAO_MAX_PIXELS": "1000"})
    assert p.returncode == 1, p.stderr  # one map failed, the run went on to the end
    recs = _by(manifest_lines(tmp_path / "o"), "depth")
    assert len(recs) == len(shapes)
    big = recs[("d_40x30.npy", 0)]
    assert big["status"] == "failed" and "1200 pixels" in big["error"] and "VSAO_MAX_PIXELS" in big["error"]
    for name, (h, w) in shapes.items():
        if name == "d_40x30":
            continue
        r = recs[(name + ".npy", 0)]
        assert r["status"] == "ok", r["error"]
        assert np.load(tmp_path / "o" / r["files"]["ao"][0]).shape == (h, w)
        assert np.load(tmp_path / "o" / r["files"]["normals"][0]).shape == (h, w, 3)  # a width of 3 is no channel axis


def test_view_planning_places_only_the_chunks_views(tmp_path, monkeypatch):
    # each 16-view chunk of --views 100000 placed all 100000 cameras again: quadratic in the views
    placed = []
    real = views.look_at
    monkeypatch.setattr(views, "look_at", lambda *a, **k: placed.append(1) or real(*a, **k))
    trimesh.creation.box((1.0, 1.0, 1.0)).export(tmp_path / "box.obj")
    spec = BakeSpec(radius=0.5, views=100_000, width=8, height=6)
    chunk = [99_996, 99_997, 99_998, 99_999]
    r = render_mesh(MeshTask(str(tmp_path / "box.obj"), "box", chunk), spec)
    assert r["error"] is None
    assert len(placed) == len(chunk)
    # and they are the chunk's cameras of view_cameras(views=chunk) ...
    box = [[-0.5] * 3, [0.5] * 3]
    assert all(np.array_equal(np.asarray(c["cam_to_world"]), w.cam_to_world)
               for c, w in zip(r["cameras"], views.view_cameras(box, 100_000, 8, 6, views=chunk)))
    # ... which are the cameras the whole list holds there, bit for bit: the whole list at 10 000 views
    # (100 000 take 15 s to place; test_a_chunks_cameras_are_the_whole_lists_whatever_its_size: small lists)
    every = views.view_cameras(box, 10_000, 8, 6)
    tail = [9_996, 9_997, 9_998, 9_999]
    assert all(np.array_equal(c.cam_to_world, every[v].cam_to_world)
               for c, v in zip(views.view_cameras(box, 10_000, 8, 6, views=tail), tail))


@pytest.mark.parametrize("mode", ["sphere", "orbit"])
def test_a_chunks_cameras_are_the_whole_lists_whatever_its_size(mode):
    # a resume redoes single views: each must be the camera the whole list holds, bit for bit
    # (a BLAS product over all rows rounded view 0 of 8 otherwise than over one row)
    box = [[-0.3, -0.2, -0.1], [0.5, 0.4, 0.7]]
    for n in (1, 2, 7, 8, 33):
        every = [c.cam_to_world for c in views.view_cameras(box, n, 8, 6, mode=mode, seed=3)]
        for chunk in [[k] for k in range(n)] + [list(range(n // 2, n))]:
            some = views.view_cameras(box, n, 8, 6, mode=mode, seed=3, views=chunk)
            assert all(np.array_equal(c.cam_to_world, every[k]) for c, k in zip(some, chunk)), (n, chunk)


@pytest.mark.parametrize("args, flag", [(("--views", "1000000000"), "--views"),
                                        (("--width", "8000", "--height", "8000"), "--width")])
def test_absurd_sizes_are_refused_at_once(tmp_path, capsys, args, flag):
    # --views 1e9 ran out of memory after 46 s; an 8000 x 8000 view would need several GB a view
    # (--views in a real process, its exit status and stderr; --width through cli.main in this one)
    trimesh.creation.box((1.0, 1.0, 1.0)).export(tmp_path / "box.obj")
    cmd = ("bake", tmp_path / "box.obj", "--radius", "0.5", *args, "--out", tmp_path / "o")
    t0 = time.perf_counter()
    if flag == "--views":
        p = run_vsao(*cmd, check=False)
        code, err = p.returncode, p.stderr
    else:
        code, err = _vsao_in_process(capsys, *cmd)
    assert time.perf_counter() - t0 < 10
    assert code == 2
    (line,) = [s for s in err.splitlines() if "error" in s]
    assert flag in line and ("VSAO_MAX_PIXELS" in line if flag == "--width" else str(MAX_VIEWS) in line)
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def limits_run(tmp_path_factory):
    """One bake of 1 x 1 views of a box beside a mesh past the triangle limit and one reaching 1e30 from
    the origin: (the process, its output folder)."""
    d = tmp_path_factory.mktemp("limits")
    trimesh.creation.box((1.0, 1.0, 1.0)).export(d / "a_box.obj")
    trimesh.creation.icosphere(2).export(d / "b_many.obj")  # 320 triangles
    huge = trimesh.creation.box((1.0, 1.0, 1.0))
    huge.apply_scale(1e30)
    huge.export(d / "c_huge.obj")
    p = run_vsao("bake", d, "--radius", "0.1x", "--views", "2", "--width", "1", "--height", "1",
                 "--out", d / "o", check=False, env={**os.environ, "VSAO_MAX_TRIANGLES": "100"})
    return p, d / "o"


@pytest.mark.xdist_group("test_bounds_limits")
def test_one_pixel_views_bake(limits_run):
    # a 1 x 1 view used to stop the run with exit 2 ("got shape ()": the writer squeezed it to a scalar)
    p, out = limits_run
    assert p.returncode == 1, p.stderr  # (the two meshes past the limits fail: the next test)
    recs = _by(manifest_lines(out), "mesh")
    for v in range(2):
        r = recs[("a_box.obj", v)]
        assert r["status"] == "ok", r["error"]
        assert np.load(out / r["files"]["ao"][0]).shape == (1, 1)
        assert np.load(out / r["files"]["normals"][0]).shape == (1, 1, 3)


@pytest.mark.xdist_group("test_bounds_limits")
def test_meshes_past_the_limits_fail_alone(limits_run):
    # a mesh past the triangle limit, or reaching 1e30 from the origin ("ok" with no foreground before),
    # gets its own failed line; the box beside them bakes
    p, out = limits_run
    assert p.returncode == 1, p.stderr
    recs = _by(manifest_lines(out), "mesh")
    assert {k: r["status"] for k, r in recs.items()} == {
        ("a_box.obj", 0): "ok", ("a_box.obj", 1): "ok", ("b_many.obj", 0): "failed", ("b_many.obj", 1): "failed",
        ("c_huge.obj", 0): "failed", ("c_huge.obj", 1): "failed"}
    many = recs[("b_many.obj", 0)]["error"]
    assert "320 triangles" in many and "VSAO_MAX_TRIANGLES" in many
    assert "from the origin" in recs[("c_huge.obj", 0)]["error"] and "1e+10" in recs[("c_huge.obj", 0)]["error"]


def test_far_from_the_origin_bakes_as_at_it(tmp_path):
    # 1e7 from the origin the float32 render and voxels lost the geometry (mean AO 0.29 / 0.65 for 1.00)
    offset = np.array([1e7, -1e7, 1e7])
    _scene().export(tmp_path / "a.obj")
    _scene(offset).export(tmp_path / "b.obj")
    run_vsao("bake", tmp_path / "a.obj", tmp_path / "b.obj", "--radius", "0.1x", "--views", "2", "--width", "32",
             "--height", "24", "--out", tmp_path / "o")
    recs = _by(manifest_lines(tmp_path / "o"), "mesh")
    shadowed = 0
    for v in range(2):
        a, b = recs[("a.obj", v)]["files"], recs[("b.obj", v)]["files"]
        ao_a, ao_b = (np.load(tmp_path / "o" / f["ao"][0]) for f in (a, b))
        depth_a = np.load(tmp_path / "o" / a["depth"][0])
        shadowed += int((ao_a[depth_a > 0] < 0.9).sum())
        np.testing.assert_allclose(ao_b, ao_a, atol=1e-4)
        np.testing.assert_allclose(np.load(tmp_path / "o" / b["depth"][0]), depth_a, rtol=1e-5)
        # camera.json stays in the world frame: the same view, moved with the mesh
        cam_a, cam_b = (np.array(json.load(open(tmp_path / "o" / f["camera"]))["cam_to_world"]) for f in (a, b))
        np.testing.assert_allclose(cam_b[:3, 3], cam_a[:3, 3] + offset, rtol=0, atol=1e-6)
        np.testing.assert_allclose(cam_b[:3, :3], cam_a[:3, :3], rtol=0, atol=1e-8)
    assert shadowed > 20  # the floor's contact shadow is there to compare, not only the 1.0 of open surfaces


def test_a_depth_scale_or_focal_length_past_float32_is_refused(tmp_path, capsys):
    # --depth-scale 1e-300 made an all-inf depth reported "ok"; --fx 1e300 an inf K failing every map
    from PIL import Image

    Image.fromarray(np.full((24, 32), 1500, np.uint16)).save(tmp_path / "d.png")
    intr = ("--fx", "30", "--fy", "30", "--cx", "16", "--cy", "12")
    p = run_vsao("ao", tmp_path / "d.png", "--out", tmp_path / "o", *intr, "--radius", "0.5",
                 "--depth-scale", "1e-300", "--quiet", check=False)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    (rec,) = manifest_lines(tmp_path / "o")
    assert rec["status"] == "failed" and "depth_scale 1e-300" in rec["error"] and "float32" in rec["error"]
    # a refusal before any work, through cli.main in this process (exit 2 from a real process: test_absurd_sizes)
    code, err = _vsao_in_process(capsys, "ao", tmp_path / "d.png", "--out", tmp_path / "o2", "--fx", "1e300",
                                 "--fy", "1e300", "--cx", "16", "--cy", "12", "--radius", "0.5", "--quiet")
    assert code == 2 and "Traceback" not in err and "'fx' must lie in" in err, err
    assert not (tmp_path / "o2").exists()
