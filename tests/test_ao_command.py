"""`vsao ao`: AO for depth maps that already exist, on depth that looks like
a sensor's (a rendered scene quantised to millimetres, with holes at
silhouettes and grazing angles and Kinect-like noise), through the real
command in subprocesses: the library's AO on the decoded maps, a stated
tolerance against the clean render, OpenCV intrinsics and normals giving the
OpenGL ones' bytes, resuming after a SIGKILL to the same bytes, bad maps
failing alone; and the intrinsics readers."""
import json
import os
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from PIL import Image

from vsao_torch import Camera, demo_scene, look_at, normals_from_depth, pixel_rays, render_gbuffer
from vsao_torch.dataset.depthmaps import (AoSpec, Intrinsics, depth_inputs, intrinsics_from_args, load_intrinsics,
                                          parse_ao_radius, read_map)
from vsao_torch.io import read_ao, read_depth, write_normals
from vsao_torch.methods.registry import METHODS, Inputs

from helpers import folder_bytes, manifest_lines, run_vsao

#: The module-scoped fixtures run once: every test of this module on one xdist worker (--dist loadgroup).
pytestmark = pytest.mark.xdist_group("test_ao_command")

W, H = 96, 72
RADIUS = 0.3  # metres: the scene is a room corner about 2 m across, 1.2-3.4 m away
SCENE_SCALE = 0.35  # the demo room (about 6 m) to a size a depth camera sees whole
MAPS = [f"seq_{s}/depth/{k:04d}" for s in "ab" for k in range(3)]  # two views, three noise draws each
#: A silhouette: a neighbour this much nearer or farther (a share of the depth) leaves a hole, as a
#: Kinect's projector shadow does at depth edges.
EDGE_JUMP = 0.1
#: Grazing: the sensor returns nothing where the surface is seen at below acos(0.2), about 78 degrees.
MIN_COS = 0.2


def kinect_sigma(z):
    """Depth noise of a Kinect-like sensor, metres (axial, after Nguyen et al. 2012)."""
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


def sensor_depth(depth, normals, K, seed):
    """A rendered depth map (H, W) as a sensor records it: uint16 millimetres, 0 at holes."""
    z = depth.astype(np.float64)
    fg = z > 0
    pad = np.pad(np.where(fg, z, np.inf), 1, constant_values=np.inf)
    edge = np.zeros_like(fg)
    for dy, dx in ((0, 1), (1, 0), (2, 1), (1, 2)):  # the four neighbours
        edge |= np.abs(pad[dy:dy + z.shape[0], dx:dx + z.shape[1]] - z) > EDGE_JUMP * z
    ray = pixel_rays(K, *z.shape)[0].numpy()
    grazing = -(normals * ray / np.linalg.norm(ray, axis=0)).sum(0) < MIN_COS
    noisy = z + np.random.default_rng(seed).standard_normal(z.shape) * kinect_sigma(z)
    holes = ~fg | edge | grazing
    return np.where(holes, 0, np.clip(np.round(noisy * 1000), 1, 65535)).astype(np.uint16)


def vsao(*args, **kw):
    return run_vsao("ao", *args, **kw)


def vsao_here(capsys, *args):
    """``vsao ao ARGS...`` through the command's own ``main`` in this process: (exit code, stderr). The
    same parser, dispatch and error handling without a process's ~2 s of imports; each test keeps its
    real subprocesses for what is about the process (the kill, the resume after it)."""
    from vsao_torch.cli import main

    capsys.readouterr()
    code = main(["ao", *map(str, args)])
    return code, capsys.readouterr().err



@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Sensor-like PNG16 maps of two views of a room, their intrinsics (OpenCV and OpenGL) and normals."""
    root = tmp_path_factory.mktemp("rgbd")
    mesh, cam = demo_scene(W, H)
    mesh = mesh.copy().apply_scale(SCENE_SCALE)
    pose = cam.cam_to_world.copy()
    pose[:3, 3] *= SCENE_SCALE
    cams = [Camera(W, H, cam.fx, cam.fy, cam.cx, cam.cy, 0.05, 20.0, pose),  # from above: creases, contact
            Camera(W, H, cam.fx, cam.fy, cam.cx, cam.cy, 0.05, 20.0,
                   look_at((1.0, 0.3, 1.4), (-0.4, 0.1, -0.6)))]  # low: grazing floor, many holes
    gb = render_gbuffer(mesh, cams)
    K = cams[0].K
    for i, name in enumerate(MAPS):
        v = i // 3
        mm = sensor_depth(gb.depth[v, 0].numpy(), gb.normals[v].numpy(), K, seed=i)
        for sub, arr in (("depth", None), ("normals_gl", gb.normals[v]), ("normals_cv", gb.normals[v])):
            p = root / sub / (name + (".png" if arr is None else ".npy"))
            p.parent.mkdir(parents=True, exist_ok=True)
            if arr is None:
                Image.fromarray(mm).save(p)
            else:  # OpenCV camera axes are OpenGL's with Y and Z flipped
                n = arr.permute(1, 2, 0).numpy() * (np.array([1, -1, -1], np.float32) if sub == "normals_cv" else 1)
                np.save(p, n.astype(np.float32))
    cv = root / "intrinsics_cv.json"  # pixel centres at integers: cx, cy half a pixel less
    cv.write_text(json.dumps({"fx": cam.fx, "fy": cam.fy, "cx": cam.cx - 0.5, "cy": cam.cy - 0.5,
                              "width": W, "height": H}))
    gl = root / "camera.json"
    gl.write_text(json.dumps(cams[0].to_dict()))
    return SimpleNamespace(root=root, depth=root / "depth", cams=cams, gb=gb, K=K, cv=cv, gl=gl)


@pytest.fixture(scope="module")
def full_run(data, tmp_path_factory):
    """One uninterrupted run over the six maps: the bytes every other run must reproduce."""
    out = tmp_path_factory.mktemp("full")
    vsao(data.depth, "--out", out, "--intrinsics", data.cv, "--radius", RADIUS, "--formats", "npy,png",
         "--write-normals", "--quiet")
    return out


def library_ao(depth, K, normals=None, **kw):
    d = torch.from_numpy(depth)[None, None]
    n = normals_from_depth(d, K) if normals is None else normals
    return METHODS["vsao"](Inputs(d, n, K[None]), RADIUS, **({"preset": "balanced"} | kw))[0, 0].numpy()


def test_sensor_depth_has_holes_and_noise(data):
    mm = np.asarray(Image.open(data.depth / (MAPS[3] + ".png")))
    clean = data.gb.depth[1, 0].numpy()
    assert mm.dtype == np.uint16
    holes = (mm == 0) & (clean > 0)
    assert 0.05 < holes.sum() / (clean > 0).sum() < 0.3  # silhouettes and the grazing floor
    err = (mm / 1000.0 - clean)[mm > 0]
    assert 0.002 < np.abs(err).mean() < 0.02  # millimetres and Kinect-like noise


def test_ao_of_sensor_depth(data, full_run):
    recs = {r["depth"]: r for r in manifest_lines(full_run)}
    assert len(recs) == 6 and all(r["status"] == "ok" and r["error"] is None and r["view"] == 0 for r in recs.values())
    # the tree mirrors the input tree; nothing but AO (and the asked-for normals) is written
    expect = {f"{m}_{c}.{f}" for m in MAPS for c in ("ao", "normals") for f in ("npy", "png")}
    assert set(folder_bytes(full_run)) == expect
    r = recs[os.path.normpath(data.depth / (MAPS[0] + ".png"))]
    assert r["files"] == {"ao": [f"{MAPS[0]}_ao.npy", f"{MAPS[0]}_ao.png"],
                          "normals": [f"{MAPS[0]}_normals.npy", f"{MAPS[0]}_normals.png"]}
    assert r["method"] == "vsao" and r["settings"]["preset"] == "balanced" and r["radius"] == RADIUS
    assert r["settings"]["intrinsics"]["cx"] == data.cams[0].cx and r["version"] and set(r["timings_ms"]) == {
        "read", "ao", "write"}
    assert json.load(open(full_run / "run.json")) == r["settings"]
    for i, name in enumerate(MAPS):
        ao = np.load(full_run / f"{name}_ao.npy")
        depth = read_depth(data.depth / (name + ".png"))
        # exactly the library on the decoded map (the command batched all six; this runs one)
        assert np.array_equal(ao, library_ao(depth, data.K))
        assert np.abs(read_ao(full_run / f"{name}_ao.png") - ao).max() <= 0.5 / 65535 + 1e-7
        assert (ao[depth == 0] == 1).all()  # holes are background
    # Against VSAO on the clean float depth with the rendered normals, view 0 (from above). Measured
    # with the sensor lift (sensor_bias 3, the default; issue 22): MAE 0.037 over the pixels with depth
    # (flat floor 0.992-0.994 against 0.998; mean AO 0.96 against 0.93), 0.167-0.175 over the occluded
    # pixels (clean AO < 0.8: the averaged normals and the lift brighten contact shadows), where AO
    # that missed the occluders (all 1) is 0.35 off; correlation 0.92. Without it (sensor_bias=0):
    # MAE 0.060-0.062 (the noise darkened the flat floor: 0.935, mean AO 0.89), occluded 0.071-0.076,
    # correlation 0.73-0.74. Asserted with margin:
    clean = library_ao(data.gb.depth[0, 0].numpy(), data.K, data.gb.normals[:1])
    for name in MAPS[:3]:
        ao = np.load(full_run / f"{name}_ao.npy")
        has = read_depth(data.depth / (name + ".png")) > 0
        occluded = has & (clean < 0.8)
        assert np.abs(ao - clean)[has].mean() < 0.05
        assert np.abs(ao - clean)[occluded].mean() < 0.2 < 0.3 < np.abs(1 - clean)[occluded].mean()
        assert np.corrcoef(ao[has], clean[has])[0, 1] > 0.85


def test_opencv_intrinsics_and_normals_give_the_opengl_bytes(data, tmp_path, capsys):
    cam = data.cams[0]
    a, b = tmp_path / "cv", tmp_path / "gl"
    vsao(data.depth, "--out", a, "--fx", cam.fx, "--fy", cam.fy, "--cx", cam.cx - 0.5, "--cy", cam.cy - 0.5,
         "--radius", RADIUS, "--normals", data.root / "normals_cv", "--quiet")  # --convention opencv: the default
    code, err = vsao_here(capsys, data.depth, "--out", b, "--intrinsics", data.gl, "--radius", RADIUS, "--normals",
                          data.root / "normals_gl", "--quiet")  # a camera.json is the conventions' own: opengl
    assert code == 0, err
    assert folder_bytes(a) == folder_bytes(b) and len(folder_bytes(a)) == 6
    assert json.load(open(a / "run.json"))["convention"] == "opencv"
    assert json.load(open(b / "run.json"))["convention"] == "opengl"
    # the given normals were used: unit rendered normals in the conventions' axes
    depth = read_depth(data.depth / (MAPS[0] + ".png"))
    n = data.gb.normals[:1]
    n = torch.where(torch.from_numpy(depth > 0), n / n.norm(dim=1, keepdim=True), 0)
    assert np.array_equal(np.load(a / f"{MAPS[0]}_ao.npy"), library_ao(depth, data.K, n))


def test_a_killed_run_resumes_to_the_same_bytes(data, full_run, tmp_path, capsys):
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "vsao_torch", "ao", str(data.depth), "--out", str(out), "--intrinsics", str(data.cv),
            "--radius", str(RADIUS), "--formats", "npy,png", "--write-normals", "--quiet", "--batch", "1"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    manifest = out / "manifest.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if manifest.exists() and manifest.read_text().count("\n") >= 1:
            break
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before = manifest.read_text().count("\n")
    assert 1 <= n_before < 6, "the kill should land mid-run"
    # resumed with the default batch: what is left goes through as one batch, to the same bytes
    p = vsao(data.depth, "--out", out, "--intrinsics", data.cv, "--radius", RADIUS, "--formats", "npy,png",
             "--write-normals", "--quiet")
    assert f"{6 - n_before} maps processed" in p.stderr
    assert folder_bytes(out) == folder_bytes(full_run)
    assert not [f for f in folder_bytes(out) if ".tmp-" in f]
    # again: nothing to do, nothing touched; other settings into the folder: refused
    before = {q: os.stat(out / q).st_mtime_ns for q in folder_bytes(out)}
    # (these two through the command's main in this process: the kill and the resume above are the real ones)
    code, err = vsao_here(capsys, data.depth, "--out", out, "--intrinsics", data.cv, "--radius", RADIUS, "--formats",
                          "npy,png", "--write-normals", "--quiet")
    assert code == 0 and "0 maps processed" in err and "6 already done" in err
    code, err = vsao_here(capsys, data.depth, "--out", out, "--intrinsics", data.cv, "--radius", 0.2, "--quiet")
    assert code == 2 and "other settings" in err and "radius" in err
    assert {q: os.stat(out / q).st_mtime_ns for q in folder_bytes(out)} == before


def test_bad_maps_fail_alone_and_the_run_goes_on(data, tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    good = np.asarray(Image.open(data.depth / (MAPS[0] + ".png")))
    Image.fromarray(good).save(d / "good.png")
    (d / "garbage.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not a PNG")
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(d / "rgb.png")  # a colour image in the depth folder
    Image.fromarray(np.zeros((H, W), np.uint16)).save(d / "holes.png")
    Image.fromarray(good[:48, :64]).save(d / "small.png")  # not the size the intrinsics are for
    np.save(d / "nan.npy", np.full((H, W), np.nan, np.float32))
    partial = (good / 1000.0).astype(np.float32)
    partial[10:20, 10:20] = np.nan  # NaN is background (the conventions): this map is fine
    np.save(d / "partial_nan.npy", partial)
    (d / "empty.exr").write_bytes(b"")
    out = tmp_path / "out"
    p = vsao(d, "--out", out, "--intrinsics", data.cv, "--radius", RADIUS, "--quiet", check=False)
    assert p.returncode == 1
    recs = {os.path.basename(r["depth"]): r for r in manifest_lines(out)}
    assert recs["good.png"]["status"] == "ok" and recs["partial_nan.npy"]["status"] == "ok"
    ao = np.load(out / "partial_nan_ao.npy")
    assert (ao[10:20, 10:20] == 1).all() and np.array_equal(ao, library_ao(np.nan_to_num(partial, nan=0), data.K))
    reasons = {"garbage.png": "not a readable PNG", "rgb.png": "grayscale", "holes.png": "all holes",
               "small.png": "64x48 pixels, but the intrinsics are for 96x72", "nan.npy": "all holes",
               "empty.exr": "not a readable OpenEXR"}
    for name, reason in reasons.items():
        r = recs[name]
        assert r["status"] == "failed" and name in r["error"] and reason in r["error"] and "\n" not in r["error"]
        assert name in p.stderr
    assert "2 ok, 6 failed" in p.stderr


# ---- intrinsics, radius, inputs, normals: the readers ---------------------------------------------

def test_intrinsics_files_in_either_convention(tmp_path):
    (tmp_path / "k.txt").write_text("525 0 319.5\n0 525 239.5\n0 0 1\n")  # TUM fr1-like, OpenCV
    assert load_intrinsics(tmp_path / "k.txt") == (Intrinsics(525, 525, 320, 240), "opencv")
    assert load_intrinsics(tmp_path / "k.txt", "opengl")[0] == Intrinsics(525, 525, 319.5, 239.5)
    # ScanNet's intrinsic_depth.txt: a 4x4
    (tmp_path / "k4.txt").write_text("577.6 0 318.9 0\n0 578.7 242.7 0\n0 0 1 0\n0 0 0 1\n")
    assert load_intrinsics(tmp_path / "k4.txt")[0] == Intrinsics(577.6, 578.7, 319.4, 243.2)
    cam = Camera.from_fov(64, 48, 50)
    (tmp_path / "camera.json").write_text(json.dumps(cam.to_dict()))
    assert load_intrinsics(tmp_path / "camera.json") == (Intrinsics(cam.fx, cam.fy, 32, 24, 64, 48), "opengl")
    args = SimpleNamespace(intrinsics=None, fx=500.0, fy=500.0, cx=99.5, cy=None, convention=None)
    with pytest.raises(ValueError, match="missing --cy"):
        intrinsics_from_args(args)
    args.cy = 79.5
    assert intrinsics_from_args(args) == (Intrinsics(500, 500, 100, 80), "opencv")
    args.intrinsics = str(tmp_path / "k.txt")
    with pytest.raises(ValueError, match="not both"):
        intrinsics_from_args(args)
    for text, match in (("1 0.1 2\n0 1 2\n0 0 1\n", "no skew"), ("1 2\n3 4\n", "3x3"), ('{"fx": 1, "fy": 1}', "cx, cy"),
                        ('{"fx": -1, "fy": 1, "cx": 1, "cy": 1}', "'fx'"), ("hello", "neither JSON")):
        (tmp_path / "bad.txt").write_text(text)
        with pytest.raises(ValueError, match=match):
            load_intrinsics(tmp_path / "bad.txt")
    with pytest.raises(FileNotFoundError, match="missing.json"):
        load_intrinsics(tmp_path / "missing.json")
    # a map the intrinsics were not made for
    with pytest.raises(ValueError, match="principal point"):
        Intrinsics(500, 500, 320, 240).check_size(48, 64, "map")


def test_radius_is_in_scene_units_only():
    assert parse_ao_radius("0.25") == 0.25
    with pytest.raises(ValueError, match="not a fraction"):
        parse_ao_radius("0.05x")
    with pytest.raises(ValueError, match="^radius '-1'"):
        parse_ao_radius("-1")


def test_outputs_inside_the_input_folder_are_no_inputs(tmp_path):
    for rel in ("a/0.png", "a/1.npy", "out/a/0_ao.png", "normals/a/0.png"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    spec = AoSpec(0.1, Intrinsics(1, 1, 0.5, 0.5), normals=str(tmp_path / "normals"))
    got = depth_inputs([tmp_path], str(tmp_path / "out"), spec)
    assert [n for _, n in got] == ["a/0", "a/1"]
    assert [n for _, n in depth_inputs([tmp_path], str(tmp_path / "out"), spec, shard=(1, 2))] == ["a/1"]


def test_normals_in_the_wrong_convention_or_missing_are_named(data, tmp_path):
    name = MAPS[0]
    path = str(data.depth / (name + ".png"))
    intr = Intrinsics(data.cams[0].fx, data.cams[0].fy, data.cams[0].cx, data.cams[0].cy, W, H)
    depth, n = read_map(path, name, AoSpec(RADIUS, intr, "opengl", normals=str(data.root / "normals_gl")))
    assert n.shape == (3, H, W) and np.allclose(np.linalg.norm(n[:, depth > 0], axis=0), 1, atol=1e-6)
    with pytest.raises(ValueError, match="face away from the camera"):
        read_map(path, name, AoSpec(RADIUS, intr, "opengl", normals=str(data.root / "normals_cv")))
    with pytest.raises(FileNotFoundError, match="no normals file"):
        read_map(path, name, AoSpec(RADIUS, intr, "opengl", normals=str(tmp_path)))
    # a 16-bit RGB PNG of n * 0.5 + 0.5 serves as well, within its quantisation (1/65535 a component)
    write_normals(tmp_path / (name + ".png"), np.load(data.root / "normals_gl" / (name + ".npy")))
    _, n_png = read_map(path, name, AoSpec(RADIUS, intr, "opengl", normals=str(tmp_path)))
    assert np.abs(n_png - n).max() < 1e-4
    write_normals(tmp_path / (name + ".png"), np.zeros((H, W // 2, 3), np.float32))
    with pytest.raises(ValueError, match=r"expected \(72, 96, 3\)"):
        read_map(path, name, AoSpec(RADIUS, intr, "opengl", normals=str(tmp_path)))


def test_bad_arguments_are_named_and_nothing_is_written(data, tmp_path, capsys):
    from vsao_torch.cli import main

    out = tmp_path / "o"
    base = [str(data.depth), "--out", str(out), "--quiet"]
    cases = {("--radius", "0.3"): "give --intrinsics FILE, or all of --fx",
             ("--intrinsics", str(data.cv), "--radius", "0.05x"): "not a fraction",
             ("--intrinsics", str(data.cv), "--fx", "50", "--radius", "0.3"): "not both",
             ("--intrinsics", str(tmp_path / "none.json"), "--radius", "0.3"): "none.json",
             ("--intrinsics", str(data.cv), "--radius", "0.3", "--normals", str(tmp_path / "nd")): "--normals",
             ("--intrinsics", str(data.cv), "--radius", "0.3", "--formats", "jpg"): "--formats"}
    for extra, message in cases.items():
        assert main(["ao", *base, *extra]) == 2
        assert message in capsys.readouterr().err
    assert main(["ao", str(tmp_path / "missing.png"), "--out", str(out), "--intrinsics", str(data.cv),
                 "--radius", "0.3"]) == 2
    assert "missing.png" in capsys.readouterr().err
    assert not out.exists()
