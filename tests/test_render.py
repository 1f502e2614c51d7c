import importlib.util
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import trimesh

import vsao_torch as vs
from vsao_torch import Camera, look_at, normals_from_depth, render_gbuffer, save_camera
from vsao_torch.embree import EmbreeScene
from vsao_torch.reference import primary_hits
from vsao_torch.render import import_pyrender
from vsao_torch.scenes import demo_scene


def test_pyrender_mesh_bounds_under_numpy2():
    # pyrender 0.1.45 reads np.infty (removed in NumPy 2) in Mesh.bounds.
    pyrender = import_pyrender()
    box = trimesh.creation.box((1, 2, 3))
    assert np.allclose(pyrender.Mesh.from_trimesh(box).bounds, box.bounds)


def test_depth_matches_embree_primary_hits():
    mesh, cam = demo_scene(96, 72)
    gb = render_gbuffer(mesh, cam)
    d_embree, _, _ = primary_hits(EmbreeScene(mesh), cam)
    d = gb.depth[0, 0].numpy()
    both = (d > 0) & (d_embree > 0)
    assert both.sum() > 0.6 * d.size
    # Silhouettes may differ by a pixel's coverage rule; nowhere else.
    assert ((d > 0) != (d_embree > 0)).mean() < 0.01
    rel = np.abs(d - d_embree)[both] / d_embree[both]
    assert np.median(rel) < 1e-4 and np.quantile(rel, 0.99) < 1e-3


def _sphere_view(w=128, h=96):
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    cam = Camera.from_fov(w, h, 45, look_at((0.3, 0.5, 3.0), (0, 0, 0)), znear=0.5, zfar=10)
    return sphere, cam


def test_normal_buffer_on_sphere_under_one_degree():
    sphere, cam = _sphere_view()
    gb = render_gbuffer(sphere, cam)
    # Analytic normals: intersect each pixel ray with the true unit sphere.
    from vsao_torch.camera import pixel_rays

    d = pixel_rays(cam.K.double(), cam.height, cam.width)[0].permute(1, 2, 0).numpy()
    V = np.linalg.inv(cam.cam_to_world)
    c = V[:3, 3]  # sphere centre in view space
    a, b, cc = (d * d).sum(-1), -2 * (d * c).sum(-1), c @ c - 1
    disc = b * b - 4 * a * cc
    t = (-b - np.sqrt(np.clip(disc, 0, None))) / (2 * a)
    n_true = (t[..., None] * d - c)
    fg = (gb.depth[0, 0].numpy() > 0) & (disc > 0)
    # Leave out the rim, where a mesh and a sphere disagree about coverage.
    rim = np.abs((n_true * d).sum(-1)) / np.linalg.norm(d, axis=-1) < 0.2
    n = gb.normals[0].permute(1, 2, 0).numpy().astype(np.float64)
    cosang = np.clip((n * n_true).sum(-1), -1, 1)[fg & ~rim]
    ang = np.degrees(np.arccos(cosang))
    assert len(ang) > 3000
    assert ang.max() < 1.0, ang.max()
    assert np.allclose(np.linalg.norm(n[fg], axis=-1), 1, atol=1e-4)


def test_batch_of_cameras_and_camera_files(tmp_path):
    mesh, cam = demo_scene(48, 36)
    cam2 = Camera(48, 36, cam.fx, cam.fy, cam.cx, cam.cy, cam.znear, cam.zfar,
                  look_at((2.0, 2.5, 3.5), (0, 0.5, 0)))
    path = tmp_path / "cam.json"
    save_camera(cam2, path)
    gb = render_gbuffer(mesh, [cam, str(path)])
    assert gb.depth.shape == (2, 1, 36, 48) and gb.normals.shape == (2, 3, 36, 48) and gb.K.shape == (2, 3, 3)
    one = render_gbuffer(mesh, cam2)
    assert torch.equal(gb.depth[1:], one.depth) and torch.equal(gb.normals[1:], one.normals)
    gk = render_gbuffer(mesh, K=cam.K, poses=np.stack([cam.cam_to_world]), width=48, height=36,
                        znear=cam.znear, zfar=cam.zfar)
    assert torch.equal(gk.depth, gb.depth[:1])
    with pytest.raises(ValueError, match="width and height"):
        render_gbuffer(mesh, [cam, Camera.from_fov(10, 10)])


def test_normals_from_depth_match_rendered_on_planes():
    mesh, cam = demo_scene(96, 72)
    gb = render_gbuffer(mesh, cam)
    n = normals_from_depth(gb.depth, gb.K)
    fg = gb.depth[0, 0] > 0
    # interior of flat regions: rendered normals equal to their 3x3 neighbours
    cos = (n * gb.normals).sum(1)[0][fg]
    assert torch.quantile(cos, 0.5) > np.cos(np.radians(0.5))
    assert (n[0, :, ~fg] == 0).all()


# One OSMesa process for the OSMesa tests: it renders the demo view (saved for the comparison with this
# process's renderer), asks for a size past the driver's limits, then renders the view again.
_OSMESA = ("import sys, numpy as np, torch; from vsao_torch import Camera, render_gbuffer, demo_scene; "
           "m, c = demo_scene(48, 36); g = render_gbuffer(m, c)\n"
           "np.save(sys.argv[1] + '/d.npy', g.depth.numpy()); np.save(sys.argv[1] + '/n.npy', g.normals.numpy())\n"
           "try:\n    render_gbuffer(m, Camera.from_fov(40000, 40000, 40, c.cam_to_world))\n"
           "except ValueError as e:\n    print(e)\n"
           "g2 = render_gbuffer(m, c); assert torch.equal(g.depth, g2.depth) and torch.equal(g.normals, g2.normals)\n"
           "print('ok')")


@pytest.fixture(scope="module")
def osmesa_run(tmp_path_factory):
    """(the finished process, the folder holding its depth d.npy and normals n.npy)."""
    out = tmp_path_factory.mktemp("osmesa")
    r = subprocess.run([sys.executable, "-c", _OSMESA, str(out)], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYOPENGL_PLATFORM="osmesa"))
    return r, out


@pytest.mark.xdist_group("test_render_osmesa")
def test_osmesa_fallback_renders_the_same_depth(osmesa_run):
    r, out = osmesa_run
    assert r.returncode == 0, r.stderr[-2000:]
    mesh, cam = demo_scene(48, 36)
    gb = render_gbuffer(mesh, cam)
    d, n = gb.depth.numpy(), gb.normals.numpy()
    d_os, n_os = np.load(out / "d.npy"), np.load(out / "n.npy")
    fg = (d > 0) & (d_os > 0)
    assert ((d > 0) != (d_os > 0)).mean() < 0.01
    assert np.allclose(d_os[fg], d[fg], rtol=1e-4)
    cos = (n * n_os).sum(1)[fg[:, 0]]
    assert np.median(cos) > 0.99999


def test_real_scene_samurai_monastery_depth_matches_embree():
    from vsao_torch import as_mesh
    from vsao_torch.scenes import pybullet_data_path

    mesh = as_mesh(pybullet_data_path("samurai_monastry.obj"))
    assert len(mesh.faces) > 100_000
    c = mesh.bounds.mean(0)
    cam = Camera.from_fov(80, 60, 60, look_at(c + np.array([30.0, 20.0, 40.0]), c + np.array([0, -5, 0])),
                          znear=1.0, zfar=500.0)
    gb = render_gbuffer(mesh, cam)
    d_embree, _, n_embree = primary_hits(EmbreeScene(mesh), cam)
    d = gb.depth[0, 0].numpy()
    both = (d > 0) & (d_embree > 0)
    assert both.mean() > 0.5
    assert ((d > 0) != (d_embree > 0)).mean() < 0.02
    rel = np.abs(d - d_embree)[both] / d_embree[both]
    assert np.median(rel) < 1e-4
    # rendered (crease-aware smooth) normals agree with Embree's face normals on most pixels
    n_view = n_embree @ np.linalg.inv(cam.cam_to_world)[:3, :3].T
    cos = (gb.normals[0].permute(1, 2, 0).numpy() * n_view).sum(-1)[both]
    assert np.median(cos) > np.cos(np.radians(2))


def test_crease_normals_sharp_on_box_smooth_on_sphere():
    from vsao_torch.render import crease_normals

    box = trimesh.creation.box((1, 2, 3))
    pos, n = crease_normals(box, 30.0)
    assert np.allclose(n, np.repeat(box.face_normals, 3, axis=0), atol=1e-12)
    sphere = trimesh.creation.icosphere(3)
    pos, n = crease_normals(sphere, 30.0)
    radial = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    # area-weighted face normals of an icosphere stray up to ~0.7 degrees from radial
    assert np.degrees(np.arccos(np.clip((n * radial).sum(1), -1, 1))).max() < 1.0


@pytest.mark.skipif(importlib.util.find_spec("triton") is None, reason="triton is not installed")
@pytest.mark.parametrize("platform", ["egl", "osmesa"])
def test_render_then_triton_does_not_crash(platform):
    """triton's static LLVM loaded after Mesa's llvmpipe segfaulted: render,
    then torch.optim (which imports triton through dynamo) or torch.compile,
    died with SIGSEGV. A fresh process per platform, as a user's would be."""
    code = ("import torch, vsao_torch as vs; m, c = vs.demo_scene(32, 24); g = vs.render_gbuffer(m, c); "
            "import triton; p = torch.zeros(1, requires_grad=True); torch.optim.Adam([p]).step(); "
            "f = torch.compile(lambda x: x * 2 + 1, backend='aot_eager'); assert f(torch.ones(2)).sum() == 6; "
            "g2 = vs.render_gbuffer(m, c); assert torch.equal(g.depth, g2.depth); print('ok', triton.__version__)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYOPENGL_PLATFORM=platform))
    assert r.returncode == 0 and "ok" in r.stdout, (r.returncode, r.stderr[-2000:])


def _limit_from(message):
    import re

    m = re.search(r"at most (\d+)x(\d+)$", message)
    assert m, message
    return int(m.group(1)), int(m.group(2))


def test_camera_beyond_gl_limits_is_a_clear_error_and_the_next_render_works():
    mesh, cam = demo_scene(48, 36)
    before = render_gbuffer(mesh, cam)
    with pytest.raises(ValueError, match=r"camera size 40000x40000 exceeds what the GL driver \(.+\) can render") as e:
        render_gbuffer(mesh, Camera.from_fov(40000, 40000, 40, cam.cam_to_world))
    max_w, max_h = _limit_from(str(e.value))
    # the limit is inclusive on each axis: one more pixel is refused, the limit itself renders
    with pytest.raises(ValueError, match=f"camera size {max_w + 1}x1 exceeds"):
        render_gbuffer(mesh, Camera.from_fov(max_w + 1, 1, 40, cam.cam_to_world))
    with pytest.raises(ValueError, match=f"camera size 1x{max_h + 1} exceeds"):
        render_gbuffer(mesh, Camera.from_fov(1, max_h + 1, 40, cam.cam_to_world))
    assert render_gbuffer(mesh, Camera.from_fov(max_w, 2, 40, cam.cam_to_world)).depth.shape == (1, 1, 2, max_w)
    # the failed calls left no context behind that changes the next render
    after = render_gbuffer(mesh, cam)
    assert torch.equal(after.depth, before.depth) and torch.equal(after.normals, before.normals)


@pytest.mark.xdist_group("test_render_osmesa")
def test_camera_beyond_gl_limits_under_osmesa(osmesa_run):
    r, _ = osmesa_run
    assert r.returncode == 0, r.stderr[-2000:]
    msg, ok = r.stdout.strip().splitlines()[-2:]
    assert ok == "ok" and msg.startswith("camera size 40000x40000 exceeds what the GL driver (")
    _limit_from(msg)


def test_renderer_deleted_after_a_failure_inside_its_framebuffer_setup():
    """A GL failure while pyrender makes its framebuffer (here: a size past the
    driver's limit, set behind render_gbuffer's check) leaves some framebuffer
    ids None; pyrender's own delete raised on them and leaked the context.

    A render first, whatever ran before: PyOpenGL 4 checked a later context's
    calls against the first context's debug callback, so the failure was
    raised calls later, by glEnable or glCreateShader (issue 21)."""
    from vsao_torch.errors import one_line
    from vsao_torch.render import _delete_renderer

    pyrender = import_pyrender()
    if os.environ.get("PYOPENGL_PLATFORM") != "egl":
        pytest.skip("OSMesa renders without framebuffer objects")
    mesh, cam = demo_scene(48, 36)
    assert (render_gbuffer(mesh, cam).depth > 0).float().mean() > 0.5
    scene = pyrender.Scene()
    scene.add(pyrender.Mesh.from_trimesh(trimesh.creation.box()))
    scene.add(pyrender.IntrinsicsCamera(8, 8, 4, 4), pose=look_at((0, 0, 3), (0, 0, 0)))
    renderer = pyrender.OffscreenRenderer(8, 8)
    renderer.viewport_width = 1 << 20
    with pytest.raises(Exception) as e:
        renderer.render(scene)
    assert "\n" not in one_line(e.value, typed=True) and "glRenderbufferStorage" in one_line(e.value, typed=True)
    assert renderer._renderer._main_cb is not None and renderer._renderer._main_cb_ms is None
    _delete_renderer(renderer)
    assert renderer._platform is None and renderer._renderer is None  # pyrender clears these last, after the context
    assert (render_gbuffer(mesh, cam).depth > 0).float().mean() > 0.5


def _gl_and_embree(mesh, cam):
    from vsao_torch.render import render_gbuffer_embree

    return render_gbuffer(mesh, cam, backend="gl"), render_gbuffer_embree(mesh, cam)


def test_embree_gbuffer_matches_the_gl_one():
    """Without OpenGL the G-buffer comes from Embree rays through the pixel centres: the same images up
    to the 24-bit depth buffer's rounding and the few edge pixels where a ray and the rasterizer pick
    different triangles (tolerances stated below; measured: no foreground mismatch, depth within 2e-5
    relative on all but one pixel, normals within 2 degrees on all but 0.12% of pixels)."""
    cases = [demo_scene(96, 72)]
    cases += [(m, cams[0]) for name, m, cams, _ in vs.scene_suite(96, 72) if name in ("thin_chair", "terrain_scan")]
    for mesh, cam in cases:
        a, b = _gl_and_embree(mesh, cam)
        fa, fb = a.depth > 0, b.depth > 0
        assert (fa ^ fb).float().mean() <= 0.005
        both = fa & fb
        rel = ((a.depth - b.depth).abs() / a.depth.clamp_min(1e-9))[both]
        assert (rel <= 1e-4).float().mean() >= 0.995
        cos = (a.normals * b.normals).sum(1, keepdim=True)[both]
        assert (cos >= math.cos(math.radians(2))).float().mean() >= 0.995
        assert torch.equal(b.normals[~fb.expand_as(b.normals)], torch.zeros_like(b.normals[~fb.expand_as(b.normals)]))
        assert torch.allclose(b.normals.norm(dim=1, keepdim=True)[fb], torch.ones(1), atol=1e-5)


def test_gbuffer_backend_is_chosen_by_argument_or_environment(tmp_path):
    mesh, cam = demo_scene(32, 24)
    with pytest.raises(ValueError, match="backend"):
        render_gbuffer(mesh, cam, backend="vulkan")
    code = ("import sys, torch, vsao_torch as vs\n"
            "from vsao_torch.render import render_gbuffer_embree\n"
            "m, c = vs.demo_scene(32, 24)\n"
            "assert torch.equal(vs.render_gbuffer(m, c).depth, render_gbuffer_embree(m, c).depth)\n"
            "print('pyrender' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, VSAO_GBUFFER="embree"))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False"  # no GL touched at all
