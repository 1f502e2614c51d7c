"""`vsao bake`: view placement, input expansion, and the real command in
subprocesses: outputs equal the library's own pipeline, resuming (after a
SIGKILL too) gives the bytes of an uninterrupted run, shards share a folder,
bad inputs fail alone, WebDataset shards hold the views."""
import json
import os
import signal
import subprocess
import sys
import tarfile
import time

import numpy as np
import pytest
import torch
import trimesh

from vsao_torch import mesh_voxel_ao, render_gbuffer
from vsao_torch.camera import load_camera
from vsao_torch.dataset import Manifest, parse_radius, view_cameras
from vsao_torch.dataset.inputs import expand_inputs, parse_shard, select_shard
from vsao_torch.dataset.views import fibonacci_directions, orbit_directions, resolve_radius
from vsao_torch.io import read_ao
from vsao_torch.scenes import pybullet_data_path

from helpers import folder_bytes, manifest_lines, run_vsao

pytestmark = pytest.mark.xdist_group("test_bake")  # one worker makes the module's full_run

DUCK = pybullet_data_path("duck.obj")
TEDDY = pybullet_data_path("teddy2_VHACD_CHs.obj")
SMALL = ["--views", "3", "--width", "64", "--height", "48", "--radius", "0.05x", "--up", "z", "--quiet"]


# ---- views and inputs ---------------------------------------------------------------------------

def test_fibonacci_directions_are_unit_spread_and_seeded():
    d = fibonacci_directions(64, seed=3)
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    assert np.abs(d.mean(0)).max() < 0.05  # equal-area points balance out
    assert np.array_equal(d, fibonacci_directions(64, seed=3))
    assert not np.allclose(d, fibonacci_directions(64, seed=4))
    near = np.sort(d @ d.T, axis=1)[:, -2]  # each point's nearest neighbour
    assert near.max() < 0.98  # no two nearly coincide


def test_orbit_directions_keep_their_elevation():
    up = np.array([0.0, 0.0, 1.0])
    d = orbit_directions(8, elevation_deg=30, up=up, seed=1)
    assert np.allclose(d @ up, 0.5)
    az = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    assert np.allclose(np.diff(az), 2 * np.pi / 8)


@pytest.mark.parametrize("mode", ["sphere", "orbit"])
@pytest.mark.parametrize("size", [(64, 48), (48, 64)])
def test_view_cameras_frame_the_bounds(mode, size):
    bounds = np.array([[-1.0, -2.0, 0.5], [3.0, 1.0, 1.5]])
    cams = view_cameras(bounds, 6, *size, mode=mode, up=(0, 0, 1))
    corners = np.array([[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1] for z in bounds[:, 2]])
    for c in cams:
        p = (np.linalg.inv(c.cam_to_world) @ np.c_[corners, np.ones(8)].T)[:3].T
        z = -p[:, 2]
        assert (z > c.znear).all() and (z < c.zfar).all()
        u = c.fx * p[:, 0] / z + c.cx
        v = -c.fy * p[:, 1] / z + c.cy
        assert (u >= 0).all() and (u <= c.width).all() and (v >= 0).all() and (v <= c.height).all()


def test_radius_in_units_or_fraction_of_the_diagonal():
    assert parse_radius("0.3") == (0.3, False)
    assert parse_radius("0.05x") == (0.05, True)
    assert resolve_radius("0.5x", [[0, 0, 0], [3, 4, 0]]) == pytest.approx(2.5)
    for bad in ("", "x", "-1", "0", "nan", "1y"):
        with pytest.raises(ValueError, match="^radius "):  # the argument's name; the CLI says --radius
            parse_radius(bad)


def test_inputs_mirror_folders_and_globs(tmp_path):
    for rel in ("a/duck.obj", "a/duck.stl", "b/c/cube.obj", "b/readme.txt"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x")
    ext = {".obj", ".stl"}
    got = expand_inputs([str(tmp_path)], ext)
    assert [n for _, n in got] == ["a/duck-obj", "a/duck-stl", "b/c/cube"]
    assert [n for _, n in expand_inputs([str(tmp_path / "**" / "*.obj")], ext)] == ["a/duck", "b/c/cube"]
    assert [n for _, n in expand_inputs([str(tmp_path / "b/c/cube.obj")], ext)] == ["cube"]
    with pytest.raises(FileNotFoundError, match="nothing.obj"):
        expand_inputs([str(tmp_path / "nothing.obj")], ext, "mesh")
    with pytest.raises(FileNotFoundError, match="matches no file"):
        expand_inputs([str(tmp_path / "*.ply")], ext, "mesh")


def test_shards_partition_the_inputs():
    items = list(range(11))
    parts = [select_shard(items, (i, 3)) for i in range(3)]
    assert sorted(sum(parts, [])) == items
    assert parse_shard("2/3") == (2, 3)
    for bad in ("3/3", "a/b", "1", "-1/2"):
        with pytest.raises(ValueError, match="--shard"):
            parse_shard(bad)


def test_manifest_skips_a_line_cut_by_a_kill(tmp_path):
    m = Manifest(tmp_path)
    m.append({"mesh": "a", "view": 0, "status": "ok", "files": {}})
    with open(m.path, "ab") as f:
        f.write(b'{"mesh": "a", "view": 1, "sta')  # what a kill mid-write leaves
    m.append({"mesh": "a", "view": 2, "status": "ok", "files": {}})
    assert sorted(k[1] for k in m.records()) == [0, 2]


# ---- the command ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """One uninterrupted bake of two real meshes: the bytes every other run must reproduce."""
    out = tmp_path_factory.mktemp("full")
    run_vsao("bake", DUCK, TEDDY, "--out", out, *SMALL, "--formats", "npy,png", "--workers", "1")  # a render process
    return out


def test_bake_writes_every_view_as_the_library_computes_it(full_run):
    recs = manifest_lines(full_run)
    assert len(recs) == 6 and all(r["status"] == "ok" and r["error"] is None for r in recs)
    r = next(r for r in recs if r["mesh"] == DUCK and r["view"] == 1)
    assert r["method"] == "vsao mesh" and r["settings"]["preset"] == "balanced" and r["version"]
    assert set(r["files"]) == {"ao", "depth", "normals", "camera"}
    assert r["files"]["ao"] == ["duck/0001_ao.npy", "duck/0001_ao.png"]
    # the same view through the public API: render, then VSAO over the mesh's layers
    cam = load_camera(full_run / r["files"]["camera"])
    mesh = trimesh.load(DUCK, force="mesh")
    assert r["radius"] == pytest.approx(0.05 * np.linalg.norm(mesh.extents))
    gb = render_gbuffer(mesh, cam)
    ao = mesh_voxel_ao(mesh, [cam], gb.depth, gb.normals, gb.K, r["radius"], "balanced")
    assert np.array_equal(np.load(full_run / "duck/0001_depth.npy"), gb.depth[0, 0].numpy())
    assert np.array_equal(np.load(full_run / "duck/0001_ao.npy"), ao[0, 0].numpy())
    assert np.abs(read_ao(full_run / "duck/0001_ao.png") - ao[0, 0].numpy()).max() <= 0.5 / 65535 + 1e-7
    fg = gb.depth[0, 0] > 0
    assert fg.float().mean() > 0.05 and ao[0, 0][fg].min() < 0.9  # it sees the duck, and some occlusion


def test_running_again_skips_what_is_done(full_run, tmp_path, capsys):
    before = {p: os.stat(full_run / p).st_mtime_ns for p in folder_bytes(full_run)}
    p = run_vsao("bake", DUCK, TEDDY, "--out", full_run, *SMALL, "--formats", "npy,png")
    assert "0 views processed" in p.stderr and "6 already done" in p.stderr
    assert {q: os.stat(full_run / q).st_mtime_ns for q in folder_bytes(full_run)} == before
    # other settings into the same folder: refused, nothing touched
    other = [a if a != "0.05x" else "0.1x" for a in SMALL]
    code, err = _vsao_in_process(capsys, "bake", DUCK, TEDDY, "--out", full_run, *other, "--formats", "npy,png")
    assert code == 2 and "other settings" in err and "radius" in err  # (test_bad_arguments_are_named: a process's 2)
    assert {q: os.stat(full_run / q).st_mtime_ns for q in folder_bytes(full_run)} == before


def test_a_killed_run_resumes_to_the_same_bytes(full_run, tmp_path):
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "vsao_torch", "bake", DUCK, TEDDY, "--out", str(out), *SMALL, "--formats", "npy,png",
            "--batch", "2", "--workers", "1"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    manifest = out / "manifest.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if manifest.exists() and manifest.read_text().count("\n") >= 1:
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)  # the run and its render worker, mid-run
    proc.wait()
    n_before = manifest.read_text().count("\n")
    assert 1 <= n_before < 6, "the kill should land mid-run"
    run_vsao("bake", DUCK, TEDDY, "--out", out, *SMALL, "--formats", "npy,png")
    assert folder_bytes(out) == folder_bytes(full_run)
    assert not [f for f in folder_bytes(out) if ".tmp-" in f]
    assert len({(r["mesh"], r["view"]) for r in manifest_lines(out)}) == 6


def test_a_deleted_file_is_redone_and_webdataset_shards_hold_every_view(full_run, tmp_path):
    """A copy of the full run with one file gone, resumed with --webdataset: that view alone is redone, to
    the full run's bytes, and the shard holds every view (the five skipped ones too)."""
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(full_run, out)
    os.unlink(out / "duck/0002_normals.npy")
    p = run_vsao("bake", DUCK, TEDDY, "--out", out, *SMALL, "--formats", "npy,png", "--webdataset", "--workers", "0")
    assert "1 views processed" in p.stderr and "5 already done" in p.stderr
    made = folder_bytes(out)
    assert {f: b for f, b in made.items() if not f.startswith("webdataset" + os.sep)} == folder_bytes(full_run)
    tars = sorted((out / "webdataset").glob("*.tar"))
    assert [t.name for t in tars] == ["shard-000000.tar"]
    assert [f for f in made if f.startswith("webdataset" + os.sep)] == [os.path.join("webdataset", tars[0].name)]
    with tarfile.open(tars[0]) as tar:
        names = tar.getnames()
        assert len([n for n in names if n.endswith(".ao.npy")]) == 6
        member = tar.extractfile("duck/0001.ao.npy").read()
        assert member == (out / "duck/0001_ao.npy").read_bytes()
        assert tar.extractfile("duck/0002.normals.npy").read() == (full_run / "duck/0002_normals.npy").read_bytes()
        meta = json.loads(tar.extractfile("duck/0001.meta.json").read())
        assert meta["mesh"] == DUCK and meta["view"] == 1
    first = tars[0].read_bytes()
    p = run_vsao("bake", DUCK, TEDDY, "--out", out, *SMALL, "--formats", "npy,png", "--webdataset", "--workers", "0")
    assert "0 views processed" in p.stderr
    assert tars[0].read_bytes() == first  # rebuilt to the same bytes
    wds = pytest.importorskip("webdataset")
    samples = list(wds.WebDataset(str(tars[0]), shardshuffle=False))
    assert len(samples) == 6 and {"ao.npy", "depth.png", "normals.npy", "camera.json"} <= set(samples[0])


def test_two_shards_share_a_folder(full_run, tmp_path):
    out = tmp_path / "sharded"
    procs = [subprocess.Popen([sys.executable, "-m", "vsao_torch", "bake", DUCK, TEDDY, "--out", str(out), *SMALL,
                               "--formats", "npy,png", "--shard", f"{i}/2", "--workers", "0"],
                              stderr=subprocess.PIPE) for i in range(2)]
    assert [p.wait(timeout=300) for p in procs] == [0, 0]
    assert folder_bytes(out) == folder_bytes(full_run)
    assert sorted((r["mesh"], r["view"]) for r in manifest_lines(out)) == sorted((r["mesh"], r["view"]) for r in manifest_lines(full_run))


def _write_obj(path, vertices, faces):
    with open(path, "w") as f:
        f.writelines(f"v {x} {y} {z}\n" for x, y, z in vertices)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)


def test_bad_inputs_fail_alone_and_the_run_goes_on(tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    (d / "garbage.obj").write_text("this is not a mesh\n\x00\x01")
    (d / "empty.obj").write_text("")
    (d / "points.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n")
    _write_obj(d / "nan.obj", [(0, 0, 0), (1, 0, 0), (float("nan"), 1, 0)], [(0, 1, 2)])
    _write_obj(d / "flat.obj", [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(0, 1, 2)])
    os.symlink(DUCK, d / "duck.obj")
    out = tmp_path / "out"
    p = run_vsao("bake", d, "--out", out, *SMALL, "--workers", "0", check=False)
    assert p.returncode == 1
    recs = {(os.path.basename(r["mesh"]), r["view"]): r for r in manifest_lines(out)}
    assert all(recs[("duck.obj", v)]["status"] == "ok" for v in range(3))
    reasons = {"garbage.obj": "", "empty.obj": "", "points.xyz": "no triangles", "nan.obj": "no triangles",
               "flat.obj": "zero area"}  # trimesh drops NaN faces on load: nan.obj has none left
    for name, reason in reasons.items():
        for v in range(3):
            r = recs[(name, v)]
            assert r["status"] == "failed" and name in r["error"] and reason in r["error"]
            assert "\n" not in r["error"]
        assert name in p.stderr
    assert "3 ok, 15 failed" in p.stderr


def test_a_view_that_sees_nothing_fails_alone(tmp_path):
    from vsao_torch import Camera, look_at

    cams = [Camera.from_fov(64, 48, 50, look_at((0, 0, 0.3), (0, 0, 0), up=(0, 1, 0)), znear=0.01, zfar=10),
            Camera.from_fov(64, 48, 50, look_at((0, 0, 0.3), (0, 0, 1), up=(0, 1, 0)), znear=0.01, zfar=10)]
    (tmp_path / "cams.jsonl").write_text("".join(json.dumps(c.to_dict()) + "\n" for c in cams))
    out = tmp_path / "out"
    p = run_vsao("bake", DUCK, "--out", out, "--cameras", tmp_path / "cams.jsonl", "--radius", "0.05", "--quiet",
             "--workers", "0", check=False)
    assert p.returncode == 1
    recs = sorted(manifest_lines(out), key=lambda r: r["view"])
    assert [r["status"] for r in recs] == ["ok", "failed"]
    assert "view 1" in recs[1]["error"] and "sees no geometry" in recs[1]["error"]


def test_a_size_the_gl_driver_cannot_render_is_one_line_per_view(tmp_path):
    out = tmp_path / "out"
    p = run_vsao("bake", DUCK, "--out", out, "--views", "2", "--width", "40000", "--height", "64", "--radius", "0.1",
             "--quiet", "--workers", "0", check=False)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    for r in manifest_lines(out):
        assert r["status"] == "failed" and DUCK in r["error"] and "40000x64" in r["error"] and "at most" in r["error"]


def _vsao_in_process(capsys, *args):
    """``vsao ARGS...`` through cli.main in this process (what ``python -m vsao_torch`` calls and exits
    with): (exit status, stderr). For refusals, which stop before any work; a real process checks one."""
    from vsao_torch.cli import main

    capsys.readouterr()
    try:
        code = main(list(map(str, args)))
    except SystemExit as e:  # argparse's refusals
        code = e.code
    return code, capsys.readouterr().err


def test_bad_arguments_are_named(tmp_path, capsys):
    device = "cuda" if not torch.cuda.is_available() else "nonsense"
    p = run_vsao("bake", DUCK, "--out", tmp_path / "o", "--radius", "0.1", "--device", device, check=False)
    assert p.returncode == 2 and "--device" in p.stderr and "Traceback" not in p.stderr  # the real process
    code, err = _vsao_in_process(capsys, "bake", DUCK, "--out", tmp_path / "o", "--views", "2")
    assert code == 2 and "--radius" in err
    code, err = _vsao_in_process(capsys, "bake", DUCK, "--out", tmp_path / "o", "--radius", "0.1", "--formats", "jpg")
    assert code == 2 and "--formats" in err
    code, err = _vsao_in_process(capsys, "bake", tmp_path / "missing.obj", "--out", tmp_path / "o", "--radius", "0.1")
    assert code == 2 and "missing.obj" in err
    assert not (tmp_path / "o").exists()  # nothing written for a run that cannot start


@pytest.mark.parametrize("method", ["reference", "hbao"])
def test_other_methods_bake_too(method, tmp_path):
    out = tmp_path / method
    run_vsao("bake", DUCK, "--out", out, *SMALL, "--method", method, "--spp", "16", "--workers", "0")
    recs = manifest_lines(out)
    assert [r["status"] for r in recs] == ["ok"] * 3 and recs[0]["method"] == method
    ao = np.stack([np.load(out / r["files"]["ao"][0]) for r in recs])
    depth = np.stack([np.load(out / r["files"]["depth"][0]) for r in recs])
    assert ao.shape == (3, 48, 64) and ao.min() >= 0 and ao.max() <= 1
    assert (ao[depth == 0] == 1).all() and ao[depth > 0].mean() < 0.99  # the duck from below sees nothing


def test_leftovers_of_dead_writers_are_swept(tmp_path):
    from vsao_torch.dataset.manifest import STALE_TEMP_S, sweep_temporaries
    from vsao_torch.io import temp_prefix

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / f"{temp_prefix(pid=dead.pid)}x.npy").write_bytes(b"half")  # this host, process gone
    live = [f"{temp_prefix()}y.npy", f"{temp_prefix(host='other-host', pid=dead.pid)}z.npy"]  # alive / not ours
    for name in live:
        (tmp_path / name).write_bytes(b"live")
    old = tmp_path / f"{temp_prefix(host='other-host', pid=1)}w.npy"
    old.write_bytes(b"old")
    os.utime(old, (time.time() - STALE_TEMP_S - 60,) * 2)  # another host's, but long stale
    assert sweep_temporaries(tmp_path) == 2
    assert sorted(p.name for p in tmp_path.rglob(".tmp-*")) == sorted(live)


# A writer as the shade stage is one: a temporary file from io.atomic_path, held for HOLD seconds,
# then either SIGKILLed on itself (mid-write, as Ray kills a killed driver's actor) or renamed.
# It loads io.py alone: importing the package (torch) takes seconds on a busy machine.
_HOLDER = """
import os, sys, time
sys.path.insert(0, sys.argv[4])  # the checkout under test
from vsao_torch.io import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    open(tmp, "wb").write(b"half")
    print(tmp, flush=True)
    time.sleep(float(sys.argv[2]))
    if sys.argv[3] == "die":
        os.kill(os.getpid(), 9)
    open(tmp, "wb").write(b"done")
"""


def test_sweep_waits_for_live_writers_to_finish_or_die(tmp_path):
    """Issue 21: a killed driver's Ray actor was alive at the resume's sweep, kept its file, then died
    holding it. With wait_s the sweep deletes such a file once its writer is gone, leaves a finishing
    writer's file to its rename, and never deletes a writer's file while it lives."""
    import vsao_torch.io
    from vsao_torch.dataset.manifest import sweep_temporaries

    def holder(name, hold, end):
        root = os.path.dirname(os.path.dirname(vsao_torch.io.__file__))
        p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(tmp_path / name), str(hold), end, root],
                             stdout=subprocess.PIPE, text=True)
        return p, p.stdout.readline().strip()  # once its temporary file exists

    (dies, dies_tmp), (ends, ends_tmp) = holder("a.npy", 1.0, "die"), holder("b.npy", 1.0, "rename")
    t0 = time.monotonic()
    # the killed one is not reaped before the sweep ends: a zombie counts as gone
    assert sweep_temporaries(tmp_path, wait_s=30) == 1
    assert time.monotonic() - t0 < 20  # returned when both were settled, not at the deadline
    assert ends.wait(10) == 0 and dies.wait(10) == -9
    assert not os.path.exists(dies_tmp) and not os.path.exists(ends_tmp)
    assert (tmp_path / "b.npy").read_bytes() == b"done" and not (tmp_path / "a.npy").exists()
    slow, slow_tmp = holder("c.npy", 60.0, "rename")
    try:
        assert sweep_temporaries(tmp_path, wait_s=0.5) == 0 and os.path.exists(slow_tmp)  # alive: kept
    finally:
        slow.kill()
        slow.wait()
    assert sweep_temporaries(tmp_path) == 1 and not os.path.exists(slow_tmp)
